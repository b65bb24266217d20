"""Typed, validated settings of a training method (everything but the environments).

:class:`MethodConfig` holds the SAC hyper-parameters (:class:`mlprl.rl.config.SACConfig`), the
stage budgets and the settings of the state filters (:class:`FilterConfig`), of the optional
plateau early stop (:class:`PlateauConfig`) and of the PID baseline (:class:`PIDConfig`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from mlprl.errors import require
from mlprl.rl.config import SACConfig
from mlprl.rl.rollout import RolloutConfig


@dataclass(frozen=True)
class FilterConfig:
    """The state filters F(. | delta_k) and their loss J_F."""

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
        require(
            self.bottleneck_dim >= 1, "FilterConfig.bottleneck_dim", ">= 1", self.bottleneck_dim
        )
        require(
            all(int(h) >= 1 for h in self.hidden_sizes),
            "FilterConfig.hidden_sizes",
            "widths >= 1",
            self.hidden_sizes,
        )
        require(
            0.0 <= self.level_gamma <= 1.0, "FilterConfig.level_gamma", "[0, 1]", self.level_gamma
        )
        require(self.loss_weight >= 0.0, "FilterConfig.loss_weight", ">= 0", self.loss_weight)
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
        require(self.window >= 1, "PlateauConfig.window", ">= 1", self.window)
        require(self.patience >= 1, "PlateauConfig.patience", ">= 1", self.patience)
        require(self.min_delta >= 0, "PlateauConfig.min_delta", ">= 0", self.min_delta)
        require(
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
        require(
            len(self.tuning_goals_rad) >= 1,
            "PIDConfig.tuning_goals_rad",
            "non-empty",
            self.tuning_goals_rad,
        )
        require(
            self.search_evaluations >= 1,
            "PIDConfig.search_evaluations",
            ">= 1",
            self.search_evaluations,
        )
        require(self.direction_band > 0, "PIDConfig.direction_band", "> 0", self.direction_band)
        require(
            self.episode_steps_cap >= 1,
            "PIDConfig.episode_steps_cap",
            ">= 1",
            self.episode_steps_cap,
        )
        if self.gains is not None:
            require(
                len(self.gains) == 3 and all(np.isfinite(self.gains)),
                "PIDConfig.gains",
                "three finite numbers (Kp, Ki, Kd) or None",
                self.gains,
            )
        object.__setattr__(self, "tuning_goals_rad", tuple(float(g) for g in self.tuning_goals_rad))


LEGACY_RESIDUAL_OPTIONS: dict[str, Any] = {
    "residual_input": "filter_residual",
    "residual_bound": None,
    "residual_bc_weight": 0.0,
    "residual_data_warmup": 0.0,
    "residual_conservative_weight": 0.0,
    "residual_gate_episodes": None,
    "residual_train_alpha": True,
    "residual_critic_reset": False,
    "residual_critic_warmup_gradient_steps": None,
    "residual_prior_fraction": 0.0,
}
"""The residual-stage options' values before they existed (Algorithm 1 as published): what
:meth:`MethodConfig.from_dict` fills in for a manifest that lacks them, so that an old run loads
and continues exactly as it was trained, whatever the current defaults are."""


def gate_episodes(kind: str, stage_gate_episodes: int, residual_gate_episodes: int | None) -> int:
    """Episodes of the stage gate at the end of a stage of ``kind`` (0 = no gate):
    ``stage_gate_episodes`` for filter stages; for residual stages ``residual_gate_episodes``
    when it is set (None follows ``stage_gate_episodes``); base stages are never gated."""
    if kind == "residual" and residual_gate_episodes is not None:
        return int(residual_gate_episodes)
    return int(stage_gate_episodes) if kind in ("filter", "residual") else 0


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
    residual_gate_episodes: int | None = 10
    """Progressive only: episodes of the stage gate at the end of each residual stage (the
    policy with and without the new residual module, paired reset seeds; the module is reset to
    its no-op start when it lowers the mean return), independently of the filter stages' gate.
    On by default: the bound and the pull keep the residual near the base, but only a check on
    the true return keeps step 3 from falling below step 2 on every seed (docs/method.md,
    "Residual stage", third round); it costs 2 x this many episodes at the stage's level,
    counted as training time. None = ``stage_gate_episodes``; 0 = no gate after residual stages
    (Algorithm 1 as published). Allowed: >= 0 or None."""
    residual_input: Literal["filter_residual", "window"] = "filter_residual"
    """What each residual module sees besides s^i: ``filter_residual`` = what the filter below it
    removed, hats[k] - hats[k-1] (the paper's eq. 9), or ``window`` = the window at its own level
    hats[k] (at the finest level: the raw window), so that it can condition on the state."""
    residual_bound: float | None = 1.5
    """Bounded residual anchored to the base: the residual module's pre-squash mean offset is
    ``residual_bound * std_base(s) * tanh(m(s))`` (at most this many of the base's own standard
    deviations) instead of the unbounded ``m(s)``; the policy stays one Gaussian and one tanh,
    so log pi stays exact. The unbounded residual follows the critic's extrapolation error to
    actions 4 base stds away that the buffer never holds (docs/method.md, "Residual stage").
    None = unbounded (Algorithm 1 as published). Allowed: > 0 or None."""
    residual_bc_weight: float = 0.01
    """Weight of the pull of each residual module towards the frozen base (behaviour cloning
    towards it): ``residual_bc_weight * mean|Q| * mean(sum_d (offset_d / std_base_d)^2)`` is added
    to the actor loss of a residual stage, with ``mean|Q|`` the batch's critic scale at the base
    actions (TD3+BC's normalisation, Fujimoto & Gu 2021), so the residual moves only as far as
    the critic's gain pays for. 0 = off (Algorithm 1 as published). Allowed: >= 0."""
    residual_data_warmup: float = 0.0
    """Share of each residual stage's step budget that only collects data with the frozen
    policy, before any update (WSRL's warm-up, Zhou et al. 2024); the critic burn-in
    (``residual_critic_warmup``, counted from the stage start) follows. 0 = off. Allowed: [0, 1)."""
    residual_conservative_weight: float = 0.0
    """Weight w of the conservative critic term in each residual stage (burn-in included):
    ``w * mean|Q| * sum_j (mean Q_j(s, a~) - mean Q_j(s, a))`` is added to the critic loss, with
    ``a~`` the current policy's sample and ``a`` the buffer's action (CQL, Kumar et al. 2020, the
    policy as proposal; TD3+BC's scale), so the critic does not rate actions the buffer does not
    hold above those it holds (:meth:`mlprl.rl.sac.SAC.update`). 0 = off (Algorithm 1 as
    published). Allowed: >= 0."""
    residual_train_alpha: bool = True
    """Tune the entropy coefficient in residual stages (the paper); False keeps it at the value
    the base stage left."""
    residual_critic_reset: bool = False
    """At the start of each residual stage, replace the critics (targets and their Adam too)
    with freshly initialised ones shaped by ``sac.n_critics``, ``sac.critic_subset`` and
    ``sac.critic_layer_norm`` (e.g. RLPD's LayerNorm ensemble), trained from the new level's
    buffer during the critic burn-in; False keeps the critics the earlier stages trained (the
    paper). The reset critic is saved in checkpoints and restored with its shape."""
    residual_critic_warmup_gradient_steps: int | None = None
    """Gradient updates per round during a residual stage's critic burn-in (critic only); None =
    ``sac.gradient_steps``. A higher update-to-data ratio lets a reset critic back up its values
    before the residual module trains (REDQ and RLPD use 20). Allowed: >= 1 or None."""
    residual_prior_fraction: float = 0.0
    """Share of each residual-stage *critic* batch drawn from the previous resolution's buffer,
    which is then kept (not freed) when the resolution changes: RLPD's symmetric sampling (Ball
    et al. 2023) with the coarser level's transitions as the prior data. ``floor(fraction *
    sac.batch_size)`` rows come from that buffer, the rest are the first rows of the fine-level
    batch; a prior row's critic input and TD-target action are the previous level's policy's
    (for level 1: the frozen base alone on the raw coarse window). The actor, alpha and the pull
    use the fine-level batch only. 0 = off (the buffer is freed, Algorithm 1 as published).
    Allowed: [0, 1)."""
    critic_input: Literal["filtered", "raw"] = "filtered"
    """What the critic's state input is: the fully filtered state s^1 = F(...F(s^p)) + s^i (the
    paper) or the raw window + s^i. See docs/method.md."""
    plateau: PlateauConfig | None = None
    """Optional plateau early stop of each stage; None = stages end on their budgets."""
    pid: PIDConfig = field(default_factory=PIDConfig)
    """PID baseline."""
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    """Where the training environment runs: in the learner's process (serial) or in a worker
    process overlapped with the updates (async; :mod:`mlprl.rl.rollout`)."""
    seed: int = 0
    """Seed of the method's generators (env resets, random actions); networks use sac.seed.
    Allowed: >= 0."""

    def __post_init__(self) -> None:
        require(
            len(self.level_steps) >= 1 and all(int(s) >= 1 for s in self.level_steps),
            "MethodConfig.level_steps",
            "a non-empty list of step counts >= 1",
            self.level_steps,
        )
        require(self.filter_steps >= 0, "MethodConfig.filter_steps", ">= 0", self.filter_steps)
        require(
            self.sac_steps is None or self.sac_steps >= 1,
            "MethodConfig.sac_steps",
            ">= 1 or None",
            self.sac_steps,
        )
        require(
            self.wall_budget_s is None or self.wall_budget_s > 0,
            "MethodConfig.wall_budget_s",
            "> 0 or None",
            self.wall_budget_s,
        )
        if self.stage_wall_fractions is not None:
            fr = self.stage_wall_fractions
            require(
                len(fr) >= 1 and all(f > 0 for f in fr) and abs(sum(fr) - 1.0) < 1e-6,
                "MethodConfig.stage_wall_fractions",
                "positive fractions summing to 1",
                fr,
            )
            require(
                self.wall_budget_s is not None,
                "MethodConfig.stage_wall_fractions",
                "set only together with wall_budget_s",
                fr,
            )
            object.__setattr__(self, "stage_wall_fractions", tuple(float(f) for f in fr))
        require(
            0.0 <= self.residual_critic_warmup < 1.0,
            "MethodConfig.residual_critic_warmup",
            "[0, 1)",
            self.residual_critic_warmup,
        )
        require(
            self.residual_learning_rate is None
            or (math.isfinite(self.residual_learning_rate) and self.residual_learning_rate > 0),
            "MethodConfig.residual_learning_rate",
            "> 0 or None",
            self.residual_learning_rate,
        )
        require(
            self.stage_gate_episodes >= 0,
            "MethodConfig.stage_gate_episodes",
            ">= 0",
            self.stage_gate_episodes,
        )
        require(
            self.residual_gate_episodes is None or self.residual_gate_episodes >= 0,
            "MethodConfig.residual_gate_episodes",
            ">= 0 or None",
            self.residual_gate_episodes,
        )
        lo, hi = self.sac.log_std_bounds
        require(
            lo <= self.residual_init_log_std <= hi,
            "MethodConfig.residual_init_log_std",
            f"in sac.log_std_bounds [{lo}, {hi}]",
            self.residual_init_log_std,
        )
        require(
            self.residual_input in ("filter_residual", "window"),
            "MethodConfig.residual_input",
            "'filter_residual' or 'window'",
            self.residual_input,
        )
        require(
            self.residual_bound is None
            or (math.isfinite(self.residual_bound) and self.residual_bound > 0),
            "MethodConfig.residual_bound",
            "> 0 or None",
            self.residual_bound,
        )
        require(
            math.isfinite(self.residual_bc_weight) and self.residual_bc_weight >= 0,
            "MethodConfig.residual_bc_weight",
            ">= 0",
            self.residual_bc_weight,
        )
        require(
            math.isfinite(self.residual_conservative_weight)
            and self.residual_conservative_weight >= 0,
            "MethodConfig.residual_conservative_weight",
            ">= 0",
            self.residual_conservative_weight,
        )
        require(
            0.0 <= self.residual_data_warmup < 1.0,
            "MethodConfig.residual_data_warmup",
            "[0, 1)",
            self.residual_data_warmup,
        )
        require(
            self.residual_critic_warmup_gradient_steps is None
            or (isinstance(self.residual_critic_warmup_gradient_steps, int)
                and 1 <= self.residual_critic_warmup_gradient_steps <= 10_000),
            "MethodConfig.residual_critic_warmup_gradient_steps",
            "an int in [1, 10000] or None",
            self.residual_critic_warmup_gradient_steps,
        )
        require(
            math.isfinite(self.residual_prior_fraction)
            and 0.0 <= self.residual_prior_fraction < 1.0,
            "MethodConfig.residual_prior_fraction",
            "[0, 1)",
            self.residual_prior_fraction,
        )
        require(
            self.critic_input in ("filtered", "raw"),
            "MethodConfig.critic_input",
            "'filtered' or 'raw'",
            self.critic_input,
        )
        require(self.seed >= 0, "MethodConfig.seed", ">= 0", self.seed)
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
        for key, value in LEGACY_RESIDUAL_OPTIONS.items():
            data.setdefault(key, value)  # a checkpoint written before the option: old behaviour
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
        data["rollout"] = RolloutConfig(**(data.get("rollout") or {}))  # absent: serial
        data["level_steps"] = tuple(data["level_steps"])
        if data.get("stage_wall_fractions") is not None:
            data["stage_wall_fractions"] = tuple(data["stage_wall_fractions"])
        return cls(**data)
