"""The interface every training method of mlprl offers, and the factory that builds one.

API version 1 (12:00, first published). Changes after publication are listed here:

- (none yet; ``PIDConfig.episode_steps_cap`` was added before 12:05)
- ``Method.buffer_size`` (read-only counter) added; nothing else changed.

Experiments code against this module only: build a method with :func:`make_method`, run it with
:meth:`Method.train` (resumable), evaluate with :meth:`Method.act` or
:meth:`Method.policy_variants`, checkpoint with :meth:`Method.save` / :func:`load_method`.

Environments. ``env_factories`` is a list, coarse to fine (index 0 = coarsest), of zero-argument
callables, each returning a fresh environment that follows the observation convention
(``Dict(proprio=window, task=s^i)``, already wrapped in
:class:`mlprl.envs.wrappers.HistoryWindow`) and fills ``info["lattice_updates"]``. A method makes
an environment the first time a stage needs that level and closes it when it moves to another
level. Resets are seeded from the method's own numpy generator, so a run is reproducible from
``MethodConfig.seed``.

Events. ``train(callback)`` calls ``callback(event)`` with one of :class:`StepEvent`,
:class:`EpisodeEvent`, :class:`StageEvent` (``event.type`` is ``"step"``, ``"episode"``,
``"stage_start"`` or ``"stage_end"``). If the callback returns ``False`` training stops after the
current step (the method stays resumable: call ``train`` again to continue).

Checkpoints. ``save(dir)`` writes atomically (a temporary sibling folder, then a rename) a folder
with ``manifest.json`` (method name, API version, config, counters, timeline, RNG states of the
method) plus ``*.pt`` files holding only tensors / plain dicts of tensors (``torch.load`` with
``weights_only=True`` reads them) and ``*.npz`` numpy arrays (replay buffer). ``load_method(dir,
env_factories)`` restores everything (modules, optimisers, entropy coefficient, buffer, stage
index, counters, RNG states). An episode that was running at save time is not resumed (the
simulation state of an arbitrary env cannot be saved): training resumes with a fresh episode.
"""

from __future__ import annotations

import abc
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from mlprl.rl.config import SACConfig

API_VERSION = 1
"""Version of this interface; stored in every checkpoint manifest."""

METHOD_NAMES: tuple[str, ...] = ("progressive", "sac", "sac-mr", "pid")
"""Names accepted by :func:`make_method`."""

EnvFactory = Callable[[], gym.Env]
"""A zero-argument callable returning a windowed environment of one resolution level."""

StageKind = Literal["base", "filter", "residual", "finetune", "search"]
"""``base``: first SAC stage (progressive stage 1, plain SAC, first sac-mr level); ``filter``:
progressive filter stage; ``residual``: progressive residual stage; ``finetune``: sac-mr at a
finer level (same network, buffer cleared); ``search``: PID gain search."""


# ================================================================================== configs
@dataclass(frozen=True)
class FilterConfig:
    """The state filters F(. | delta_k) and their loss J_F (DESIGN.md section 1)."""

    bottleneck_dim: int = 8
    """Width of the auto-encoder's code (undercomplete: < the window size). Allowed: >= 1."""
    hidden_sizes: tuple[int, ...] = (64,)
    """Widths of the encoder's hidden layers (the decoder mirrors them). Allowed: each >= 1."""
    level_gamma: float = 0.5
    """Level discount gamma of J_F = sum_k gamma^(k-1) ||s^{p,k+1} - s^{p,k}||^2 (paper: 0.5).
    Allowed: [0, 1]."""
    loss_weight: float = 3e3
    """omega_F in J_A = J_pi + omega_F J_F (paper: 3e3). Allowed: >= 0."""
    critic_input_grad: bool = False
    """If True the filter also gets J_pi's gradient through the critic's input (the filtered state);
    by default only through the action (see docs/method.md: the filter should not move the frozen
    critic's input to where Q is high)."""

    def __post_init__(self) -> None:
        _check(self.bottleneck_dim >= 1, "FilterConfig.bottleneck_dim", ">= 1", self.bottleneck_dim)
        _check(
            all(int(h) >= 1 for h in self.hidden_sizes),
            "FilterConfig.hidden_sizes",
            "widths >= 1",
            self.hidden_sizes,
        )
        _check(
            0.0 <= self.level_gamma <= 1.0, "FilterConfig.level_gamma", "[0, 1]", self.level_gamma
        )
        _check(self.loss_weight >= 0.0, "FilterConfig.loss_weight", ">= 0", self.loss_weight)
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))


@dataclass(frozen=True)
class PlateauConfig:
    """Optional early end of a stage when its episode returns stop improving.

    Rule: after at least ``min_fraction`` of the stage's step budget, keep the moving average of
    the last ``window`` episode returns; the stage ends when that average has not exceeded its best
    value by more than ``min_delta * max(1, |best|)`` for ``patience`` consecutive episodes.
    """

    window: int = 10
    """Episodes in the moving average. Allowed: >= 1."""
    patience: int = 20
    """Episodes without improvement before the stage ends. Allowed: >= 1."""
    min_delta: float = 0.01
    """Relative improvement that counts as progress. Allowed: >= 0."""
    min_fraction: float = 0.3
    """Share of the stage budget always trained before the rule may fire. Allowed: [0, 1]."""

    def __post_init__(self) -> None:
        _check(self.window >= 1, "PlateauConfig.window", ">= 1", self.window)
        _check(self.patience >= 1, "PlateauConfig.patience", ">= 1", self.patience)
        _check(self.min_delta >= 0, "PlateauConfig.min_delta", ">= 0", self.min_delta)
        _check(
            0.0 <= self.min_fraction <= 1.0,
            "PlateauConfig.min_fraction",
            "[0, 1]",
            self.min_fraction,
        )


@dataclass(frozen=True)
class PIDConfig:
    """The PID baseline and its automatic gain search (see docs/method.md)."""

    tuning_goals_rad: tuple[float, ...] = (
        -0.5235987755982988,
        0.2617993877991494,
        0.7853981633974483,
    )
    """Goal angles (radians) of the tuning episodes (default -30, 15, 45 degrees)."""
    search_evaluations: int = 40
    """Candidate gain sets scored in total (grid + Nelder-Mead). Allowed: >= 1."""
    tuning_level: int = -1
    """Ladder level of the tuning episodes (python index; -1 = finest). Allowed: a valid index."""
    direction_band: float = 0.05
    """|PID output| at which the jet direction saturates (a0 = clip(u / band, -1, 1)).
    Allowed: > 0."""
    gains: tuple[float, float, float] | None = None
    """Fixed (Kp, Ki, Kd); if given, no search is run."""
    episode_steps_cap: int = 1000
    """Hard cap on a tuning episode's steps, and its horizon when the env has no TimeLimit.
    Allowed: >= 1."""

    def __post_init__(self) -> None:
        _check(
            len(self.tuning_goals_rad) >= 1,
            "PIDConfig.tuning_goals_rad",
            "non-empty",
            self.tuning_goals_rad,
        )
        _check(
            self.search_evaluations >= 1,
            "PIDConfig.search_evaluations",
            ">= 1",
            self.search_evaluations,
        )
        _check(self.direction_band > 0, "PIDConfig.direction_band", "> 0", self.direction_band)
        _check(
            self.episode_steps_cap >= 1,
            "PIDConfig.episode_steps_cap",
            ">= 1",
            self.episode_steps_cap,
        )
        if self.gains is not None:
            _check(
                len(self.gains) == 3 and all(np.isfinite(self.gains)),
                "PIDConfig.gains",
                "three finite numbers (Kp, Ki, Kd) or None",
                self.gains,
            )
        object.__setattr__(self, "tuning_goals_rad", tuple(float(g) for g in self.tuning_goals_rad))


@dataclass(frozen=True)
class MethodConfig:
    """Everything :func:`make_method` needs besides the environments."""

    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyper-parameters. ``learning_starts``: random-action steps before the first update of
    the first stage; a later stage that starts with an empty buffer collects
    ``min(learning_starts, batch_size)`` steps with the current policy before updating."""
    level_steps: tuple[int, ...] = (3000, 3000)
    """Control steps per level, coarse to fine: progressive = base stage at level 0 and the residual
    stage at each finer level; sac-mr = training at each level. Length = number of levels."""
    filter_steps: int = 1000
    """Progressive: control steps of each filter stage (sac-mr adds them to each finer level).
    Allowed: >= 0; the progressive method needs >= 1 when it has more than one level."""
    sac_steps: int | None = None
    """Plain SAC: control steps at the finest level; None = the progressive total (sum of
    level_steps + filter_steps per finer level). Allowed: >= 1 or None."""
    wall_budget_s: float | None = None
    """Training wall-clock budget (seconds; callback and checkpoint time excluded); None = no
    limit. Allowed: > 0."""
    stage_wall_fractions: tuple[float, ...] | None = None
    """Share of wall_budget_s per stage in order (sums to 1); None = step budgets only."""
    filter: FilterConfig = field(default_factory=FilterConfig)
    """State filters (progressive only)."""
    residual_init_log_std: float = -5.0
    """Initial pre-squash log std of a new residual module (its mean starts at exactly 0); its
    variance adds to the others', so a small value leaves the policy practically unchanged while
    keeping the variance trainable. Allowed: within sac.log_std_bounds."""
    residual_critic_warmup: float = 0.25
    """Share of each residual stage (of its step budget, or of its wall budget when it has one)
    during which only the critics train, on the new level's transitions, while the residual
    module and alpha stay frozen: critic burn-in as in residual policy learning (Silver et al.
    2018). At a resolution change the critic has only seen coarse-level data (it is frozen in the
    filter stage), and a residual actor updated at once follows its errors away from the good
    coarse policy. 0 = the residual module trains from the first update. Allowed: [0, 1)."""
    residual_learning_rate: float | None = None
    """Adam step size of each residual module (the critic and alpha keep sac.learning_rate);
    None = sac.learning_rate. The residual stage fine-tunes a good coarse policy through a critic
    that is still adapting to the new level, and Adam moves every weight by about the step size
    per update whatever the gradient's size, so a fresh residual module at the base stage's rate
    drifts the actions within a few hundred updates (docs/method.md). Allowed: > 0 or None."""
    stage_gate_episodes: int = 0
    """Progressive only: deterministic episodes of the stage gate run when each filter or residual
    stage ends (the policy with and without the stage's new module, same reset seeds; a module
    that lowers the mean return is dropped: a filter bypassed, a residual module reset to its
    no-op start). Not in the paper; 0 = off. Its simulation cost counts as training time.
    Allowed: >= 0."""
    critic_input: Literal["filtered", "raw"] = "filtered"
    """What the critic's state input is: the fully filtered state s^1 = F(...F(s^p)) + s^i (the
    paper) or the raw window + s^i. See docs/method.md."""
    plateau: PlateauConfig | None = None
    """Optional plateau early stop of each stage; None = stages end on their budgets."""
    pid: PIDConfig = field(default_factory=PIDConfig)
    """PID baseline."""
    seed: int = 0
    """Seed of the method's generators (env resets, random actions); networks use sac.seed.
    Allowed: >= 0."""

    def __post_init__(self) -> None:
        _check(
            len(self.level_steps) >= 1 and all(int(s) >= 1 for s in self.level_steps),
            "MethodConfig.level_steps",
            "a non-empty list of step counts >= 1",
            self.level_steps,
        )
        _check(self.filter_steps >= 0, "MethodConfig.filter_steps", ">= 0", self.filter_steps)
        _check(
            self.sac_steps is None or self.sac_steps >= 1,
            "MethodConfig.sac_steps",
            ">= 1 or None",
            self.sac_steps,
        )
        _check(
            self.wall_budget_s is None or self.wall_budget_s > 0,
            "MethodConfig.wall_budget_s",
            "> 0 or None",
            self.wall_budget_s,
        )
        if self.stage_wall_fractions is not None:
            fr = self.stage_wall_fractions
            _check(
                len(fr) >= 1 and all(f > 0 for f in fr) and abs(sum(fr) - 1.0) < 1e-6,
                "MethodConfig.stage_wall_fractions",
                "positive fractions summing to 1",
                fr,
            )
            _check(
                self.wall_budget_s is not None,
                "MethodConfig.stage_wall_fractions",
                "set only together with wall_budget_s",
                fr,
            )
            object.__setattr__(self, "stage_wall_fractions", tuple(float(f) for f in fr))
        _check(
            0.0 <= self.residual_critic_warmup < 1.0,
            "MethodConfig.residual_critic_warmup",
            "[0, 1)",
            self.residual_critic_warmup,
        )
        _check(
            self.residual_learning_rate is None
            or (math.isfinite(self.residual_learning_rate) and self.residual_learning_rate > 0),
            "MethodConfig.residual_learning_rate",
            "> 0 or None",
            self.residual_learning_rate,
        )
        _check(
            self.stage_gate_episodes >= 0,
            "MethodConfig.stage_gate_episodes",
            ">= 0",
            self.stage_gate_episodes,
        )
        lo, hi = self.sac.log_std_bounds
        _check(
            lo <= self.residual_init_log_std <= hi,
            "MethodConfig.residual_init_log_std",
            f"in sac.log_std_bounds [{lo}, {hi}]",
            self.residual_init_log_std,
        )
        _check(
            self.critic_input in ("filtered", "raw"),
            "MethodConfig.critic_input",
            "'filtered' or 'raw'",
            self.critic_input,
        )
        _check(self.seed >= 0, "MethodConfig.seed", ">= 0", self.seed)
        object.__setattr__(self, "level_steps", tuple(int(s) for s in self.level_steps))

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (for the checkpoint manifest)."""
        out = asdict(self)
        out["sac"] = self.sac.to_dict()
        return json.loads(json.dumps(out))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MethodConfig:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        data["sac"] = SACConfig.from_dict(data["sac"])
        f = dict(data.get("filter") or {})
        if "hidden_sizes" in f:
            f["hidden_sizes"] = tuple(f["hidden_sizes"])
        data["filter"] = FilterConfig(**f)
        data["plateau"] = None if data.get("plateau") is None else PlateauConfig(**data["plateau"])
        p = dict(data.get("pid") or {})
        p["tuning_goals_rad"] = tuple(p.get("tuning_goals_rad", PIDConfig.tuning_goals_rad))
        if p.get("gains") is not None:
            p["gains"] = tuple(p["gains"])
        data["pid"] = PIDConfig(**p)
        data["level_steps"] = tuple(data["level_steps"])
        if data.get("stage_wall_fractions") is not None:
            data["stage_wall_fractions"] = tuple(data["stage_wall_fractions"])
        return cls(**data)


# =================================================================================== events
@dataclass(frozen=True)
class StepEvent:
    """One environment step of training."""

    global_step: int
    """Environment steps taken by the method so far, this one included."""
    stage: int
    """Index of the running stage in :attr:`Method.stage_plan`."""
    kind: StageKind
    """Kind of the running stage."""
    level: int
    """Ladder level (index into env_factories) of the step."""
    reward: float
    """Reward of the step."""
    terminated: bool
    """Gymnasium ``terminated`` of the step."""
    truncated: bool
    """Gymnasium ``truncated`` of the step."""
    info: dict[str, Any]
    """The env's info dict (``lattice_updates``, ``reward_terms``, ``diverged`` ...)."""
    metrics: dict[str, float]
    """Metrics of the last gradient update after this step (empty if none): ``losses/critic``..."""
    type: Literal["step"] = "step"


@dataclass(frozen=True)
class EpisodeEvent:
    """The end (terminated or truncated) of a training episode."""

    global_step: int
    stage: int
    kind: StageKind
    level: int
    episode_return: float
    """Sum of the episode's rewards."""
    episode_length: int
    """Steps of the episode."""
    terminated: bool
    """True if it ended by termination (early exit), False if by truncation."""
    type: Literal["episode"] = "episode"


@dataclass(frozen=True)
class StageEvent:
    """Start or end of a stage."""

    global_step: int
    stage: int
    kind: StageKind
    level: int
    type: Literal["stage_start", "stage_end"]
    reason: str = ""
    """For ``stage_end``: ``budget``, ``plateau``, ``wall`` (wall budget spent)."""


Event = StepEvent | EpisodeEvent | StageEvent
Callback = Callable[[Event], bool | None]
CheckpointHook = Callable[["Method", str], None]
"""``fn(method, reason)``, reason ``"periodic"`` or ``"stage_end"``, usually saving."""


@dataclass(frozen=True)
class StagePlan:
    """One planned stage."""

    kind: StageKind
    level: int
    """Ladder level it trains at."""
    steps: int
    """Step budget (environment steps)."""
    wall_s: float | None = None
    """Wall-clock budget of the stage, if any."""


# =================================================================================== method
class Method(abc.ABC):
    """A training method: progressive SAC, SAC, SAC w/ multi-resolution, or PID.

    Counters (read-only from outside): ``global_step`` (environment steps of training),
    ``buffer_size`` (transitions in the replay buffer),
    ``stage_index`` (index into ``stage_plan`` of the running or next stage; ``len(stage_plan)``
    when finished), ``lattice_updates_total`` (sum of ``info["lattice_updates"]`` over every reset
    and step of training), ``stage_timeline`` (one dict per started stage: ``stage``, ``kind``,
    ``level``, ``start_step``, ``end_step``, ``wall_s``, ``lattice_updates``, ``end_reason``).
    """

    name: str = ""
    env_factories: list[EnvFactory]
    config: MethodConfig
    global_step: int
    stage_index: int
    lattice_updates_total: int
    stage_timeline: list[dict[str, Any]]

    @property
    @abc.abstractmethod
    def stage_plan(self) -> list[StagePlan]:
        """The stages this method runs, in order."""

    @property
    def buffer_size(self) -> int:
        """Transitions now held in the replay buffer (``buffer.size``); 0 for a method without
        one (``pid``)."""
        buffer = getattr(self, "buffer", None)
        return 0 if buffer is None else int(buffer.size)

    @property
    def finished(self) -> bool:
        """True once every stage of the plan has ended (or the wall budget is spent)."""
        return self.stage_index >= len(self.stage_plan)

    @abc.abstractmethod
    def train(self, callback: Callback | None = None) -> None:
        """Run (or resume) training until every stage budget is spent or the callback says stop."""

    @abc.abstractmethod
    def act(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        """Action in the env's action space [-1, 1]^A for one windowed Dict observation."""

    @abc.abstractmethod
    def policy_variants(self) -> dict[str, Callable[[dict[str, np.ndarray]], np.ndarray]]:
        """Deterministic policies to evaluate at the finest level.

        Progressive: ``"step1"`` (base only, no filter: the raw finest window fed to the base
        policy), ``"step2"`` (base on the filtered state), ``"step3"`` (+ residuals, the full
        policy, same as ``act``), each available once its stage has started; other methods:
        ``{"final": act}``.
        """

    @abc.abstractmethod
    def save(self, directory: str | Path) -> Path:
        """Write a complete checkpoint to ``directory`` atomically; returns the path."""

    @classmethod
    @abc.abstractmethod
    def load(cls, directory: str | Path, env_factories: Sequence[EnvFactory]) -> Method:
        """Rebuild a method from :meth:`save`'s folder (envs are not saved: pass the factories)."""

    def set_checkpoint_hook(self, every_steps: int | None, fn: CheckpointHook | None) -> None:
        """Call ``fn(self, "periodic")`` every ``every_steps`` environment steps of training and
        ``fn(self, "stage_end")`` after every stage end (``every_steps=None``: stage ends only;
        ``fn=None`` removes the hook). The hook's wall time is excluded from the wall budgets."""
        if every_steps is not None and int(every_steps) < 1:
            raise ValueError(f"every_steps must be >= 1 or None, got {every_steps}")
        self._ckpt_every = None if every_steps is None else int(every_steps)
        self._ckpt_fn = fn

    @abc.abstractmethod
    def close(self) -> None:
        """Close any environment the method holds."""


# ================================================================================== factory
def make_method(
    name: str, env_factories: Sequence[EnvFactory], config: MethodConfig | None = None
) -> Method:
    """Build the method ``name`` (one of :data:`METHOD_NAMES`) on a ladder of env factories.

    ``len(config.level_steps)`` must equal ``len(env_factories)`` for ``progressive`` and
    ``sac-mr``; ``sac`` and ``pid`` use the finest factory (``pid`` tunes at
    ``config.pid.tuning_level``).
    """
    config = config if config is not None else MethodConfig()
    factories = list(env_factories)
    if not factories or not all(callable(f) for f in factories):
        raise ValueError("env_factories must be a non-empty list of zero-argument callables")
    if name == "progressive":
        from mlprl.rl.progressive import ProgressiveSAC

        return ProgressiveSAC(factories, config)
    if name in ("sac", "sac-mr"):
        from mlprl.rl.baselines import SACBaseline

        return SACBaseline(factories, config, multi_resolution=name == "sac-mr")
    if name == "pid":
        from mlprl.rl.baselines import PIDBaseline

        return PIDBaseline(factories, config)
    raise ValueError(f"name must be one of {METHOD_NAMES}, got {name!r}")


def load_method(directory: str | Path, env_factories: Sequence[EnvFactory]) -> Method:
    """Load any method saved by :meth:`Method.save` (dispatches on the manifest's method name)."""
    from mlprl.rl.checkpoint import read_manifest

    manifest = read_manifest(directory)
    name = manifest.get("method")
    if name == "progressive":
        from mlprl.rl.progressive import ProgressiveSAC

        return ProgressiveSAC.load(directory, env_factories)
    if name in ("sac", "sac-mr"):
        from mlprl.rl.baselines import SACBaseline

        return SACBaseline.load(directory, env_factories)
    if name == "pid":
        from mlprl.rl.baselines import PIDBaseline

        return PIDBaseline.load(directory, env_factories)
    raise ValueError(f"checkpoint {directory}: unknown method {name!r} in manifest.json")


def _check(ok: bool, name: str, allowed: str, value: object) -> None:
    if not ok:
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
