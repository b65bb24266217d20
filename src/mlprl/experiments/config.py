"""Typed experiment configs: one YAML file per run, validated by pydantic in one place.

A config has sections (``env``, ``sac``, ``schedule``, ``filter``, ``progressive``, ``pid``,
``train``, ``eval``, ``devices``) and two top-level fields (``method``, ``seed``). These models are
the schema: every field's type, default, range and description is declared here once (the ``sac``
section is :class:`mlprl.rl.config.SACHyperParameters`, the schema the learner's ``SACConfig`` is
generated from), and :func:`config_reference` renders them as the table in
``docs/experiments.md`` (kept current by :mod:`mlprl.experiments.configdoc`).

Loading is strict: an unknown key, a value of the wrong type (``"5"`` for an integer, ``true`` for
a number) or a value out of range raises :class:`ConfigError` whose message names the field by its
dotted path (``sac.batch_size``) and says what is allowed. The CLI turns that into a one-line
message and exit code 2.

``--set key=value`` overrides use the same dotted paths; the value is parsed as YAML
(``--set schedule.level_steps=[200,200]``, ``--set method=sac``).

Budgets. Every stage ends on its step budget (``schedule.level_steps``, ``filter_steps``,
``sac_steps``) or on its wall-clock budget (``schedule.level_seconds``, ``filter_seconds``,
``sac_seconds``), whichever comes first; ``schedule.wall_budget_s`` caps the whole training
instead. Wall budgets count training time only (evaluation and checkpoint time excluded).
"""

from __future__ import annotations

import json
import math
import re
import types
import typing
from collections.abc import Collection
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo

from mlprl.rl.config import ConfigSection, SACHyperParameters

METHODS = ("progressive", "sac", "sac-mr", "pid")


class ConfigError(ValueError):
    """A config file or override is invalid; the message names the field and what is allowed."""


def _check_increasing_levels(levels: list[int] | None) -> list[int] | None:
    if levels is not None:
        if not levels:
            raise ValueError("must name at least one level or be null")
        if min(levels) < 0:
            raise ValueError(f"must be >= 0, got {levels}")
        if any(b <= a for a, b in zip(levels, levels[1:], strict=False)):
            raise ValueError(f"must be strictly increasing (coarse to fine), got {levels}")
    return levels


class TaskSpec(ConfigSection):
    """One evaluation task of a generic environment (``env.tasks``)."""

    options: dict[str, Any] = Field(default_factory=dict)
    """Keyword options of ``env.reset(options=...)`` that select the task; a numeric ``goal`` (radians) makes it an attitude task."""
    label: str | None = None
    """Short label in reports; ``null`` = derived from the options."""


GENERIC_LADDER = "custom"
"""Ladder name of a generic environment whose config names none (``env.level_kwargs`` route)."""


class EnvSettings(ConfigSection):
    """Which environment ladder to train on."""

    id: str = "mlprl/JetFlowControl-v0"
    """Gymnasium id of the environment: ``mlprl/JetFlowControl-v0``, ``mlprl/ToyAttitude-v0``, ``mlprl/FishCruising-v0``, or (with ``level_kwargs``) any registered Gymnasium id or a ``module:Class`` entry point (docs/custom-env.md)."""
    ladder: str = "tiny"
    """Named resolution ladder of that environment, coarse to fine (jet: ``tiny``, ``cpu``, ``paper``; toy: ``default``; fish: ``cpu``, ``paper``; generic: a free name for labels, default ``custom``)."""
    level_kwargs: list[dict[str, Any]] | None = None
    """Generic environments only: one ``gymnasium.make`` keyword dict per resolution level, coarse to fine (e.g. ``[{dt: 0.05}, {dt: 0.01}]``); ``null`` for the built-in families, whose levels come from ``ladder``."""
    tasks: list[TaskSpec] | None = None
    """Generic environments only: the evaluation tasks (suite ``tasks``); ``null`` = one task with the env's default reset."""
    levels: list[int] | None = None
    """Indices of the ladder levels to use, coarse to fine (e.g. ``[0, 2]``); ``null`` uses every level of the ladder."""
    history_length: int = Field(8, ge=1, le=64)
    """Length l of the observation window s^p_t = (o_{t-l+1}, ..., o_t) (paper: 8)."""
    max_episode_steps: int | None = Field(None, ge=1, le=1_000_000)
    """Episode horizon in control steps, in training and evaluation; ``null`` keeps the horizon set at registration (jet and toy: 200)."""
    kwargs: dict[str, Any] = Field(default_factory=dict)
    """Extra keyword arguments passed to ``gymnasium.make`` for every level."""

    _check_levels = field_validator("levels")(_check_increasing_levels)

    @model_validator(mode="before")
    @classmethod
    def _generic_ladder_name(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("level_kwargs") is not None and "ladder" not in data:
            data = {**data, "ladder": GENERIC_LADDER}
        return data

    @field_validator("level_kwargs")
    @classmethod
    def _check_level_kwargs(cls, level_kwargs: list[dict[str, Any]] | None) -> Any:
        if level_kwargs is not None:
            if not level_kwargs:
                raise ValueError("must list at least one level (coarse to fine) or be null")
            for kw in level_kwargs:
                if any(not isinstance(k, str) or not k.isidentifier() for k in kw):
                    raise ValueError(f"keys must be keyword-argument names, got {sorted(kw)}")
        return level_kwargs

    @model_validator(mode="after")
    def _check_generic(self) -> EnvSettings:
        if self.level_kwargs is None:
            if self.tasks is not None:
                raise ValueError(
                    "env.tasks is only for generic environments (give env.level_kwargs too)"
                )
            return self
        if not self.ladder:
            raise ValueError("env.ladder must be a non-empty name")
        if self.levels is not None and max(self.levels) >= len(self.level_kwargs):
            raise ValueError(
                f"env.levels must index env.level_kwargs (0..{len(self.level_kwargs) - 1}), "
                f"got {self.levels}"
            )
        if self.tasks is not None and not self.tasks:
            raise ValueError("env.tasks must list at least one task or be null")
        return self

    @property
    def is_generic(self) -> bool:
        """True for the bring-your-own-environment route (``level_kwargs`` given)."""
        return self.level_kwargs is not None

    def n_tasks(self) -> int:
        """Number of evaluation tasks of a generic environment (1 when ``tasks`` is null)."""
        return 1 if self.tasks is None else len(self.tasks)


GENERIC_SUITE = "tasks"
"""Suite name of a generic environment's ``env.tasks``."""


def _check_seconds(seconds: list[float] | None) -> list[float] | None:
    if seconds is not None and (
        not seconds or any(not math.isfinite(s) or s <= 0 or s > 1e8 for s in seconds)
    ):
        raise ValueError(f"must be a non-empty list of seconds in (0, 1e8], got {seconds}")
    return seconds


class ScheduleSettings(ConfigSection):
    """How long each stage trains: control-step budgets and optional wall-clock budgets."""

    level_steps: list[int] = Field(default_factory=lambda: [3000, 3000])
    """Control steps per ladder level, coarse to fine: progressive = base stage at level 0 and the residual stage at each finer level; sac-mr = training at each level. Its length must equal the number of levels used."""
    filter_steps: int = Field(1000, ge=0, le=100_000_000)
    """Progressive only: control steps of each filter stage (one per finer level; 0 skips filter training)."""
    sac_steps: int | None = Field(None, ge=1, le=100_000_000)
    """Plain SAC: control steps at the finest level; ``null`` = the progressive total (sum of level_steps plus the filter stages)."""
    level_seconds: list[float] | None = None
    """Wall-clock budget (training seconds) per ladder level, parallel to ``level_steps``; a stage ends on whichever budget is spent first; ``null`` = steps only. Needs ``filter_seconds`` for progressive runs with more than one level."""
    filter_seconds: float | None = Field(None, gt=0.0, le=1e8)
    """Progressive only: wall-clock budget of each filter stage (used with ``level_seconds``)."""
    sac_seconds: float | None = Field(None, gt=0.0, le=1e8)
    """Plain SAC: wall-clock budget; ``null`` = the progressive total of ``level_seconds`` and ``filter_seconds`` if those are set (equal wall time), else steps only."""
    wall_budget_s: float | None = Field(None, gt=0.0, le=1e8)
    """Wall-clock cap of the whole training (seconds, evaluation and checkpoints excluded); ``null`` = no cap. Not combinable with per-stage seconds."""

    _check_level_seconds = field_validator("level_seconds")(_check_seconds)

    @field_validator("level_steps")
    @classmethod
    def _check_level_steps(cls, steps: list[int]) -> list[int]:
        if not steps or any(s < 1 or s > 100_000_000 for s in steps):
            raise ValueError(f"must be a non-empty list of step counts in [1, 1e8], got {steps}")
        return steps

    @model_validator(mode="after")
    def _check_budgets(self) -> ScheduleSettings:
        if self.level_seconds is not None and len(self.level_seconds) != len(self.level_steps):
            raise ValueError(
                f"schedule.level_seconds has {len(self.level_seconds)} entries but "
                f"schedule.level_steps has {len(self.level_steps)}; give one per level"
            )
        per_stage = self.level_seconds is not None or self.sac_seconds is not None
        if per_stage and self.wall_budget_s is not None:
            raise ValueError(
                "schedule.wall_budget_s cannot be combined with per-stage seconds "
                "(level_seconds / sac_seconds); use one or the other"
            )
        return self


class FilterSettings(ConfigSection):
    """Progressive only: the undercomplete auto-encoder state filters and their loss J_F."""

    bottleneck_dim: int = Field(8, ge=1, le=4096)
    """Width of the auto-encoder's narrowest layer (undercomplete: smaller than the window)."""
    hidden_sizes: list[int] = Field(default_factory=lambda: [64])
    """Widths of the encoder's hidden layers (the decoder mirrors them)."""
    level_gamma: float = Field(0.5, ge=0.0, le=1.0)
    """Level discount gamma of J_F = sum_k gamma^(k-1) ||s^{p,k+1} - s^{p,k}||^2 (paper: 0.5)."""
    loss_weight: float = Field(3e3, ge=0.0, le=1e9)
    """omega_F in J_A = J_pi + omega_F J_F (paper: 3e3)."""
    critic_input_grad: bool = False
    """Let the filter also receive J_pi's gradient through the critic input (default: through the action only; see docs/method.md)."""

    @field_validator("hidden_sizes")
    @classmethod
    def _check_hidden(cls, hidden: list[int]) -> list[int]:
        if any(h < 1 or h > 65_536 for h in hidden):
            raise ValueError(f"must be a list of widths in [1, 65536], got {hidden}")
        return hidden


class PlateauSettings(ConfigSection):
    """Optional early end of a stage when its episode returns stop improving (see docs/method.md)."""

    enabled: bool = False
    """Use the plateau rule; ``false`` = stages end on their budgets only."""
    window: int = Field(10, ge=1, le=100_000)
    """Episodes in the moving average of returns."""
    patience: int = Field(20, ge=1, le=100_000)
    """Episodes without improvement before the stage ends."""
    min_delta: float = Field(0.01, ge=0.0, le=1e6)
    """Relative improvement that counts as progress."""
    min_fraction: float = Field(0.3, ge=0.0, le=1.0)
    """Share of the stage's step budget always trained before the rule may fire."""


PUBLISHED_ALGORITHM_1 = {
    "residual_bound": None,
    "residual_bc_weight": 0.0,
    "residual_gate_episodes": 0,
    "stage_gate_episodes": 0,
    "residual_conservative_weight": 0.0,
    "residual_data_warmup": 0.0,
    "residual_critic_reset": False,
    "residual_critic_warmup_gradient_steps": None,
    "residual_prior_fraction": 0.0,
}
"""The progressive settings of Algorithm 1 as published (``progressive.published: true``): no
bound, pull, gate, conservative term, data warm-up, critic reset or extra burn-in updates in the
residual stages, and no prior-level data in their critic batches."""


class ProgressiveSettings(ConfigSection):
    """Progressive only: residual modules, critic input and the plateau rule."""

    published: bool = False
    """Algorithm 1 exactly as published: residual_bound null, residual_bc_weight 0, residual_gate_episodes 0, stage_gate_episodes 0, residual_conservative_weight 0, residual_data_warmup 0, residual_critic_reset false, residual_critic_warmup_gradient_steps null and residual_prior_fraction 0 (setting any of them to another value beside it is an error)."""

    residual_init_log_std: float = Field(-5.0, ge=-20.0, le=2.0)
    """Initial pre-squash log std of a new residual module (its mean starts at exactly 0)."""
    residual_critic_warmup: float = Field(0.25, ge=0.0, lt=1.0)
    """Share of each residual stage (steps, or wall time under wall budgets) in which only the critics train before the residual module and alpha do (critic burn-in)."""
    residual_learning_rate: float | None = Field(None, gt=0.0, le=1.0)
    """Adam step size of each residual module; null = sac.learning_rate (critic and alpha keep sac.learning_rate)."""
    stage_gate_episodes: int = Field(0, ge=0, le=1000)
    """Stage gate: deterministic episodes comparing the policy with and without each filter / residual stage's new module at its end; a module that lowers the mean return is dropped (not in the paper; 0 = off)."""
    residual_gate_episodes: int | None = Field(10, ge=0, le=1000)
    """Stage gate after each residual stage only: deterministic episodes at the stage's level comparing the policy with and without the new residual module (paired reset seeds); a module that lowers the mean return is reset to its no-op start, so step 3 never falls below step 2 on these episodes (not in the paper; costs 2 x this many episodes per residual stage, counted as training time); null = stage_gate_episodes, 0 = off (Algorithm 1 as published)."""
    residual_input: Literal["filter_residual", "window"] = "filter_residual"
    """What each residual module sees besides s^i: what the filter below removed (the paper's eq. 9) or the window at its own level (the raw window at the finest level)."""
    residual_bound: float | None = Field(1.5, gt=0.0, le=100.0)
    """Bound of each residual module's pre-squash mean offset, in units of the base module's std at that state (offset = bound * std_base * tanh(m)); null = unbounded (Algorithm 1 as published; see docs/method.md, "Residual stage")."""
    residual_bc_weight: float = Field(0.01, ge=0.0, le=1e6)
    """Weight of the residual stage's pull towards the frozen base: weight * mean|Q| * mean squared offset in base stds, added to the actor loss (TD3+BC's normalisation; 0 = off, Algorithm 1 as published)."""
    residual_data_warmup: float = Field(0.0, ge=0.0, lt=1.0)
    """Share of each residual stage's steps that only collects data with the frozen policy before any update (WSRL warm-up; 0 = off); the critic burn-in follows."""
    residual_conservative_weight: float = Field(0.0, ge=0.0, le=1e6)
    """Weight of the residual stage's conservative critic term: weight * mean|Q| * (mean Q at the policy's sampled actions - mean Q at the buffer's actions), added to the critic loss (CQL with the policy as proposal; 0 = off, Algorithm 1 as published)."""
    residual_train_alpha: bool = True
    """Tune the entropy coefficient in residual stages (the paper); false keeps the base stage's value."""
    residual_critic_reset: bool = False
    """At the start of each residual stage replace the critics with freshly initialised ones shaped by sac.n_critics, sac.critic_subset and sac.critic_layer_norm (e.g. a LayerNorm ensemble), trained from the new level's buffer during the critic burn-in; false keeps the earlier stages' critics (the paper)."""
    residual_critic_warmup_gradient_steps: int | None = Field(None, ge=1, le=10_000)
    """Gradient updates per round during a residual stage's critic burn-in (critic only); null = sac.gradient_steps."""
    residual_prior_fraction: float = Field(0.0, ge=0.0, lt=1.0)
    """Share of each residual-stage critic batch drawn from the previous resolution's buffer, kept instead of freed at the resolution change (RLPD's symmetric sampling with the coarser level's transitions as prior data; their TD target takes the previous level's policy's action); the actor and alpha use fine-level states only; 0 = off (Algorithm 1 as published)."""
    critic_input: Literal["filtered", "raw"] = "filtered"
    """What the critic sees: the fully filtered state (the paper) or the raw window."""
    plateau: PlateauSettings = Field(default_factory=PlateauSettings)
    """Plateau early stop of each stage (all learning methods)."""

    @model_validator(mode="after")
    def _check_published(self) -> ProgressiveSettings:
        if self.published:
            for name, value in PUBLISHED_ALGORITHM_1.items():
                if name in self.model_fields_set and getattr(self, name) != value:
                    raise ValueError(
                        f"progressive.{name} must be {value if value is not None else 'null'} "
                        f"with progressive.published: true (Algorithm 1 as published), got "
                        f"{getattr(self, name)!r}"
                    )
        return self

    def method_fields(self) -> dict:
        """The fields :class:`~mlprl.rl.method_config.MethodConfig` takes, with Algorithm 1's
        values when ``published``."""
        out = self.model_dump(exclude={"plateau", "published"})
        if self.published:
            out.update(PUBLISHED_ALGORITHM_1)
        return out


class PIDSettings(ConfigSection):
    """The PID baseline's automatic gain search."""

    tuning_goals_deg: list[float] = Field(default_factory=lambda: [-30.0, 15.0, 45.0])
    """Goal angles (degrees) of the episodes the gain search scores candidate gains on."""
    search_evaluations: int = Field(40, ge=1, le=100_000)
    """Number of candidate gain sets evaluated by the search (grid + Nelder-Mead)."""
    tuning_level: Literal["finest", "coarsest"] | int = "finest"
    """Ladder level (index into the levels used, or finest/coarsest) of the tuning episodes."""
    direction_band: float = Field(0.05, gt=0.0, le=1e6)
    """|PID output| at which the jet direction saturates (a0 = clip(u / band, -1, 1))."""
    gains: list[float] | None = None
    """Fixed gains [Kp, Ki, Kd]; when given no search is run."""

    @field_validator("tuning_goals_deg")
    @classmethod
    def _check_goals(cls, goals: list[float]) -> list[float]:
        if not goals or any(not math.isfinite(g) or abs(g) >= 80.0 for g in goals):
            raise ValueError(f"must be a non-empty list of angles in (-80, 80) degrees, got {goals}")
        return goals

    @field_validator("gains")
    @classmethod
    def _check_gains(cls, gains: list[float] | None) -> list[float] | None:
        if gains is not None and (len(gains) != 3 or not all(math.isfinite(g) for g in gains)):
            raise ValueError(f"must be three finite numbers [Kp, Ki, Kd] or null, got {gains}")
        return gains


class TrainSettings(ConfigSection):
    """Checkpointing, periodic evaluation and logging during training."""

    checkpoint_every_steps: int = Field(1000, ge=1, le=100_000_000)
    """Write a checkpoint every this many control steps (and always at each stage boundary); a killed run loses at most this many steps."""
    keep_checkpoints: int = Field(2, ge=1, le=1000)
    """How many periodic checkpoints to keep (stage-boundary checkpoints are always kept)."""
    eval_every_steps: int = Field(1000, ge=0, le=100_000_000)
    """Evaluate the deterministic policy every this many control steps (0 = only at stage ends); feeds the Fig. 4 curves."""
    eval_every_seconds: float | None = Field(None, gt=0.0, le=1e8)
    """Also evaluate each time this many more seconds of training wall time have passed (``null`` = steps only); robust spacing of the Fig. 4 points when the step rate is not known in advance."""
    eval_tasks: list[int] = Field(default_factory=lambda: [2, 6, 10, 14, 18])
    """Indices into the ``eval.suite`` tasks of the periodic evaluation (jfc21 default: -40, -20, 0, +20, +40 degrees; generic envs: all of ``env.tasks``): a cheap subset of the suite."""
    eval_level: Literal["finest", "current"] = "finest"
    """Level of the periodic evaluation: the finest level (comparable across methods) or the level being trained."""
    log_every_steps: int = Field(50, ge=1, le=1_000_000)
    """Write training scalars (losses, alpha, counters) every this many control steps."""

    @field_validator("eval_tasks")
    @classmethod
    def _check_tasks(cls, tasks: list[int]) -> list[int]:
        if not tasks or any(t < 0 for t in tasks) or len(set(tasks)) != len(tasks):
            raise ValueError(f"must be a non-empty list of distinct task indices >= 0, got {tasks}")
        return tasks


class EvalSettings(ConfigSection):
    """The task-suite evaluation (Table II) and its metrics."""

    suite: str = "jfc21"
    """Task suite: ``jfc21`` = 21 goals from -50 to +50 degrees in 5-degree steps (jet and toy); fish: a name of ``mlprl.envs.fish.tasks.TASK_SETS``; generic envs: ``tasks`` (``env.tasks``, the default there)."""
    level: Literal["finest", "coarsest"] | int = "finest"
    """Ladder level the policy is evaluated at (index into the levels used, or finest/coarsest)."""
    stable_tolerance_deg: float = Field(1.0, gt=0.0, le=90.0)
    """A control step is stable when the attitude error is within this many degrees (paper: 1)."""
    success_consecutive_steps: int = Field(10, ge=1, le=1_000_000)
    """An episode succeeds when it is stable for at least this many consecutive control steps (paper: 10)."""
    seed: int = Field(12345, ge=0, le=2**31 - 1)
    """Seed of the evaluation episodes' resets (task i uses seed + i)."""


class DeviceSettings(ConfigSection):
    """Where the simulation and the learner run, and how many threads each gets."""

    sim_device: Literal["cpu", "cuda"] = "cpu"
    """Device of the environment's simulation (the paper simulated on the GPU)."""
    learner_device: Literal["cpu", "cuda"] = "cpu"
    """Device of the networks and updates (the paper trained on the CPU)."""
    sim_threads: int = Field(1, ge=1, le=1024)
    """CPU threads of the simulation kernels (``numba.set_num_threads``; at most the cores numba sees)."""
    learner_threads: int = Field(1, ge=1, le=1024)
    """CPU threads of torch (``torch.set_num_threads``)."""
    rollout: Literal["serial", "async", "subprocess", "ray"] = "serial"
    """Where the training environments step (docs/scaling.md): ``serial`` = in the learner's process, between updates; ``subprocess`` = one worker process per environment copy, overlapped with the updates (same update-to-data ratio; with one worker, one update of policy lag); ``async`` = ``subprocess`` under its earlier name; ``ray`` = one Ray actor per copy (optional extra ``mlprl[ray]``)."""
    workers: int = Field(1, ge=1, le=1024)
    """Environment copies stepped per round, each with its own reset seeds from the run's seed; the policy acts on all of them in one forward pass and a round of N steps is followed by N x UTD updates."""
    pin_threads: bool = True
    """``subprocess`` only: pin each worker to its own ``sim_threads`` cores, and the learner to ``learner_threads`` others when the machine has that many."""
    worker_timeout_s: float = Field(600.0, gt=0.0, le=86400.0)
    """``subprocess`` and ``ray``: a worker that answers no call for this many seconds is taken as hung, killed and restarted (its episode dropped)."""
    ray_address: str | None = None
    """``ray`` only: address of a running Ray cluster (``auto``, ``host:6379``, ``ray://host:10001``); null starts a local Ray instance for the run."""
    ray_max_restarts: int = Field(10, ge=-1, le=1_000_000)
    """``ray`` only: Ray's ``max_restarts`` of each environment actor (-1: no limit)."""


class ExperimentConfig(ConfigSection):
    """One training run: method, environment ladder, budgets, evaluation, devices."""

    method: Literal["progressive", "sac", "sac-mr", "pid"] = "progressive"
    """Training method: multi-level progressive SAC, plain SAC at the finest level, SAC w/ multi-resolution (coarse to fine), or the PID baseline."""
    seed: int = Field(0, ge=0, le=2**31 - 1)
    """Seed of every random number generator of the run."""
    env: EnvSettings = Field(default_factory=EnvSettings)
    """Environment ladder."""
    sac: SACHyperParameters = Field(default_factory=SACHyperParameters)
    """SAC hyper-parameters."""
    schedule: ScheduleSettings = Field(default_factory=ScheduleSettings)
    """Stage budgets."""
    filter: FilterSettings = Field(default_factory=FilterSettings)
    """State filters (progressive)."""
    progressive: ProgressiveSettings = Field(default_factory=ProgressiveSettings)
    """Residual modules, critic input, plateau rule."""
    pid: PIDSettings = Field(default_factory=PIDSettings)
    """PID baseline gain search."""
    train: TrainSettings = Field(default_factory=TrainSettings)
    """Checkpoints, periodic evaluation, logging."""
    eval: EvalSettings = Field(default_factory=EvalSettings)
    """Task-suite evaluation."""
    devices: DeviceSettings = Field(default_factory=DeviceSettings)
    """Devices and threads."""

    @model_validator(mode="before")
    @classmethod
    def _generic_defaults(cls, data: Any) -> Any:
        """Generic envs: ``eval.suite`` defaults to ``tasks`` and ``train.eval_tasks`` to all tasks."""
        if not isinstance(data, dict) or not isinstance(data.get("env"), dict):
            return data
        env = data["env"]
        if env.get("level_kwargs") is None:
            return data
        tasks = env.get("tasks")
        n = len(tasks) if isinstance(tasks, list) and tasks else 1
        data = dict(data)
        for section, key, value in (("eval", "suite", GENERIC_SUITE), ("train", "eval_tasks", list(range(n)))):
            sec = data.get(section)
            if sec is None:
                data[section] = {key: value}
            elif isinstance(sec, dict) and key not in sec:
                data[section] = {**sec, key: value}
        return data

    @model_validator(mode="after")
    def _check_generic_suite(self) -> ExperimentConfig:
        if self.env.is_generic and self.eval.suite != GENERIC_SUITE:
            raise ValueError(
                f"eval.suite must be {GENERIC_SUITE!r} for a generic environment "
                f"(its tasks are env.tasks), got {self.eval.suite!r}"
            )
        return self

# ----------------------------------------------------------------------------------------------
# loading


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` as a float (YAML 1.1 insists on ``1.0e-3``)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str, where: str) -> Any:
    """Parse YAML text; a syntax error becomes a :class:`ConfigError` naming ``where``."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: not valid YAML ({exc})".replace("\n", " ")) from None


def _format_loc(loc: tuple) -> str:
    return ".".join(str(p) for p in loc) or "<root>"


def _section_fields(loc: tuple) -> list[str]:
    """Allowed keys of the section that ``loc`` points into (for unknown-key messages)."""
    model: type[BaseModel] = ExperimentConfig
    for part in loc[:-1]:
        field = model.model_fields.get(str(part))
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return []
        model = field.annotation
    return sorted(model.model_fields)


def _field_loc(loc: tuple) -> tuple:
    """The part of an error location that names fields (drops union-member tags like ``int``)."""
    model: Any = ExperimentConfig
    out: list[Any] = []
    for part in loc:
        if isinstance(part, int):  # a list index
            out.append(part)
            continue
        fields = getattr(model, "model_fields", None)
        if fields is None or str(part) not in fields:
            if fields is None and not out:
                out.append(part)
            elif fields is not None:
                out.append(part)  # an unknown key: keep it, it is the field the user wrote
            break
        out.append(part)
        ann = fields[str(part)].annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return tuple(out)


def format_validation_error(exc: ValidationError) -> str:
    """One line per problem: ``config field 'sac.batch_size': <what is wrong> (got <value>)``.

    Errors of the alternatives of one union field (e.g. ``finest``/``coarsest`` or an integer)
    are merged into one message.
    """
    merged: dict[str, list[str]] = {}
    inputs: dict[str, Any] = {}
    for err in exc.errors():
        loc = _field_loc(tuple(err["loc"]))
        name = _format_loc(loc)
        if err["type"] == "extra_forbidden":
            allowed = _section_fields(loc)
            hint = f" (allowed keys: {', '.join(allowed)})" if allowed else ""
            merged.setdefault(name, []).append(f"unknown key{hint}")
        elif err["type"] == "value_error":
            msg = str(err.get("ctx", {}).get("error", err["msg"]))
            merged.setdefault(name, []).append(msg)
        else:
            msg = err["msg"]
            if merged.get(name) and msg.startswith("Input should be "):
                msg = msg[len("Input should be ") :]
            merged.setdefault(name, []).append(msg)
            inputs[name] = err["input"]
    lines = []
    for name, msgs in merged.items():
        unique = list(dict.fromkeys(msgs))
        text = " or ".join(unique)
        got = f" (got {inputs[name]!r})" if name in inputs else ""
        where = f"config field '{name}'" if name != "<root>" else "config"
        lines.append(f"{where}: {text}{got}")
    return "; ".join(lines)


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (value parsed as YAML) to a nested dict, in place."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value, e.g. sac.batch_size=64")
        key, raw = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p for p in parts):
            raise ConfigError(f"--set {item!r}: empty key part in {key!r}")
        value = parse_yaml(raw, f"--set {key}") if raw.strip() else ""
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = {}
                node[part] = child
            if not isinstance(child, dict):
                raise ConfigError(
                    f"--set {key}: '{'.'.join(parts[: i + 1])}' is a value, not a section"
                )
            node = child
        node[parts[-1]] = value
    return data


def build_config(data: Any, overrides: list[str] | None = None, where: str = "config") -> ExperimentConfig:
    """Validate a parsed config (dict) with optional overrides into an :class:`ExperimentConfig`."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: the top level must be a mapping of sections, got {type(data).__name__}")
    data = apply_overrides(data, list(overrides or []))
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc)) from None


def load_config(path: str | Path, overrides: list[str] | None = None) -> ExperimentConfig:
    """Read a YAML config file, apply overrides and validate it."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config file {str(path)!r} is a directory, not a YAML file")
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    data = parse_yaml(path.read_text(), str(path))
    if data is None:
        raise ConfigError(f"config file {str(path)!r} is empty (give at least method: and env:)")
    return build_config(data, overrides, where=str(path))


def dump_config(config: ExperimentConfig) -> str:
    """The resolved config as YAML (every field, defaults included); loads back identically."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)


def _type_name(annotation: Any) -> str:
    """``int``, ``list[int] | None``, ``Literal['finest', 'coarsest'] | int`` (no module paths)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is type(None):
        return "None"
    if annotation is Ellipsis:
        return "..."
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in args)
    if origin is Literal:
        return f"Literal[{', '.join(repr(a) for a in args)}]"
    if origin is not None:
        return f"{getattr(origin, '__name__', origin)}[{', '.join(_type_name(a) for a in args)}]"
    return getattr(annotation, "__name__", str(annotation))


def _number(value: float) -> str:
    """``65536``, ``0.005``, ``1e8`` (exact: the bound as validated)."""
    if isinstance(value, float) and float(f"{value:g}") == value:
        return f"{value:g}".replace("e+0", "e").replace("e+", "e")
    return str(value)


def _range(field: FieldInfo) -> str:
    """The numeric bounds of a field as an interval: ``[1, 65536]``, ``(0, 1]``, ``>= 0``."""
    low = high = None
    for meta in field.metadata:
        for attr, bracket in (("ge", "["), ("gt", "(")):
            if getattr(meta, attr, None) is not None:
                low = (bracket, _number(getattr(meta, attr)))
        for attr, bracket in (("le", "]"), ("lt", ")")):
            if getattr(meta, attr, None) is not None:
                high = (bracket, _number(getattr(meta, attr)))
    if low and high:
        return f"{low[0]}{low[1]}, {high[1]}{high[0]}"
    if low:
        return f"{'>=' if low[0] == '[' else '>'} {low[1]}"
    if high:
        return f"{'<=' if high[0] == ']' else '<'} {high[1]}"
    return ""


def _yaml_value(value: Any) -> str:
    """A default as it is written in a YAML config (``null``, ``true``, ``[256, 256]``)."""
    return value if isinstance(value, str) else json.dumps(value)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def config_reference(
    model: type[BaseModel] = ExperimentConfig, prefix: str = "", exclude: Collection[str] = ()
) -> str:
    """Markdown table of every field of ``model`` (default: a run config), sections flattened:
    dotted key (after ``prefix``), type, default (as written in YAML), allowed range and
    description. ``exclude`` names top-level fields to leave out."""
    rows = ["| key | type | default | range | description |", "|---|---|---|---|---|"]

    def walk(section: type[BaseModel], path: str) -> None:
        for name, field in section.model_fields.items():
            if section is model and name in exclude:
                continue
            ann = field.annotation
            if isinstance(ann, type) and issubclass(ann, BaseModel):
                walk(ann, f"{path}{name}.")
                continue
            default = _yaml_value(field.get_default(call_default_factory=True))
            rng = _range(field)
            rows.append(
                f"| `{path}{name}` | `{_cell(_type_name(ann))}` | `{_cell(default)}` | "
                f"{f'`{rng}`' if rng else ''} | {_cell(field.description or '')} |"
            )

    walk(model, prefix)
    return "\n".join(rows)
