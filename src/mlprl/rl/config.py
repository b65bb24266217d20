"""Typed, validated hyper-parameters of the SAC learner.

Defaults follow the paper's Table I where it gives a value (batch 256, learning rate 1e-3) and
the field's usual SAC defaults otherwise (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms
and Applications", arXiv:1812.05905: 256x256 ReLU networks, tau 0.005, gamma 0.99, automatic
entropy tuning towards -dim(A)).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters of :class:`mlprl.rl.sac.SAC` and of a plain SAC training loop."""

    batch_size: int = 256
    """Transitions per gradient update (paper Table I: 256). Allowed: >= 1."""

    learning_rate: float = 1e-3
    """Adam step size of actor, critics and entropy coefficient (paper Table I: 1e-3).
    Allowed: > 0."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Widths of the hidden ReLU layers of actor and of each critic.
    Allowed: >= 1 layer, each >= 1."""

    tau: float = 0.005
    """Polyak factor of the target critics: target <- (1 - tau) target + tau critic.
    Allowed: (0, 1]."""

    gamma: float = 0.99
    """Discount factor of the soft Bellman target. Allowed: [0, 1]."""

    learning_starts: int = 1000
    """Environment steps taken with uniform random actions before the first update.
    Allowed: >= 0."""

    train_freq: int = 1
    """Environment steps between two rounds of updates. Allowed: >= 1."""

    gradient_steps: int = 1
    """Gradient updates per round (one round every ``train_freq`` steps). Allowed: >= 1."""

    buffer_size: int = 1_000_000
    """Replay buffer capacity in transitions (oldest overwritten first). Allowed: >= 1."""

    target_entropy: float | None = None
    """Entropy target of the automatic temperature tuning; ``None`` means -dim(A).
    Allowed: finite or None."""

    init_alpha: float = 1.0
    """Initial entropy coefficient alpha (log alpha is what is optimised). Allowed: > 0."""

    autotune_alpha: bool = True
    """Tune alpha towards ``target_entropy``; if False alpha stays at ``init_alpha``."""

    log_std_bounds: tuple[float, float] = (-20.0, 2.0)
    """Clamp range of the actor's pre-squash log standard deviation. Allowed: low < high."""

    device: str = "cpu"
    """torch device of networks and sampled batches, e.g. "cpu" or "cuda"."""

    seed: int = 0
    """Seed of network initialisation and of the learner's sampling generator (loops built on
    SAC derive their buffer and environment seeds from it). Allowed: >= 0."""

    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form annotations saved with the config (run name, notes); never read by SAC."""

    def __post_init__(self) -> None:
        _check(self.batch_size >= 1, "batch_size", ">= 1", self.batch_size)
        _check(
            math.isfinite(self.learning_rate) and self.learning_rate > 0,
            "learning_rate",
            "> 0",
            self.learning_rate,
        )
        _check(
            len(self.hidden_sizes) >= 1 and all(int(h) >= 1 for h in self.hidden_sizes),
            "hidden_sizes",
            "at least one layer, each width >= 1",
            self.hidden_sizes,
        )
        _check(0.0 < self.tau <= 1.0, "tau", "(0, 1]", self.tau)
        _check(0.0 <= self.gamma <= 1.0, "gamma", "[0, 1]", self.gamma)
        _check(self.learning_starts >= 0, "learning_starts", ">= 0", self.learning_starts)
        _check(self.train_freq >= 1, "train_freq", ">= 1", self.train_freq)
        _check(self.gradient_steps >= 1, "gradient_steps", ">= 1", self.gradient_steps)
        _check(self.buffer_size >= 1, "buffer_size", ">= 1", self.buffer_size)
        _check(
            self.target_entropy is None or math.isfinite(self.target_entropy),
            "target_entropy",
            "a finite number or None",
            self.target_entropy,
        )
        _check(
            math.isfinite(self.init_alpha) and self.init_alpha > 0,
            "init_alpha",
            "> 0",
            self.init_alpha,
        )
        lo, hi = self.log_std_bounds
        _check(lo < hi, "log_std_bounds", "low < high", self.log_std_bounds)
        _check(self.seed >= 0, "seed", ">= 0", self.seed)
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))

    def resolved_target_entropy(self, action_dim: int) -> float:
        """The entropy target for an action space of ``action_dim`` dimensions."""
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        return -float(action_dim) if self.target_entropy is None else float(self.target_entropy)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (tuples become lists)."""
        out = asdict(self)
        out["hidden_sizes"] = list(self.hidden_sizes)
        out["log_std_bounds"] = list(self.log_std_bounds)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SACConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown SACConfig fields {unknown}; allowed: {sorted(known)}")
        data = dict(data)
        if "hidden_sizes" in data:
            data["hidden_sizes"] = tuple(data["hidden_sizes"])
        if "log_std_bounds" in data:
            data["log_std_bounds"] = tuple(data["log_std_bounds"])
        return cls(**data)


def _check(ok: bool, name: str, allowed: str, value: object) -> None:
    if not ok:
        raise ValueError(f"SACConfig.{name} must be {allowed}, got {value!r}")
