"""Cost accounting of a training run: where the wall time and the lattice updates go, per level.

:class:`MeteredEnv` wraps each training env and adds, per level, the wall seconds spent inside
``reset``/``step`` (the simulation), the control steps and the lattice-node updates
(``info["lattice_updates"]``) to a :class:`CostMeter`. The rest of the training wall time
(gradient updates, action selection, bookkeeping) is ``train_wall_s - sum(sim_s)``; the report
shows both, per level, because the split decides what progressive training can save: a coarse
control step that costs less than a gradient update saves little.

The meter is explicit state (``state_dict``/``load_state_dict``), saved with every checkpoint,
so resumed runs keep counting from where the checkpoint was taken.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym


@dataclass
class LevelCost:
    """Accumulated simulation cost at one level."""

    steps: int = 0
    """Control steps taken (``env.step`` calls)."""
    resets: int = 0
    """Episodes started (``env.reset`` calls)."""
    sim_s: float = 0.0
    """Wall seconds spent inside ``env.reset`` and ``env.step``."""
    lattice_updates: int = 0
    """Lattice-node updates reported by the env (``info["lattice_updates"]``)."""


class CostMeter:
    """Per-level simulation cost of a run (levels indexed 0 = coarsest used)."""

    def __init__(self, n_levels: int) -> None:
        if n_levels < 1:
            raise ValueError(f"n_levels must be >= 1, got {n_levels}")
        self.levels = [LevelCost() for _ in range(n_levels)]

    @property
    def lattice_updates(self) -> int:
        """Lattice updates summed over levels."""
        return sum(c.lattice_updates for c in self.levels)

    @property
    def sim_s(self) -> float:
        """Simulation wall seconds summed over levels."""
        return sum(c.sim_s for c in self.levels)

    def state_dict(self) -> dict[str, Any]:
        return {"levels": [asdict(c) for c in self.levels]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        levels = state["levels"]
        if len(levels) != len(self.levels):
            raise ValueError(
                f"cost meter state has {len(levels)} levels, this run uses {len(self.levels)}"
            )
        self.levels = [LevelCost(**c) for c in levels]

    def record(self, level: int, kind: str, sim_s: float, info: dict[str, Any]) -> None:
        """Count one ``reset`` or ``step`` (``kind``) of ``sim_s`` wall seconds at ``level``."""
        cost = self.levels[level]
        cost.sim_s += sim_s
        if kind == "reset":
            cost.resets += 1
        else:
            cost.steps += 1
        cost.lattice_updates += int(info.get("lattice_updates", 0))

    def recorder(self, level: int):
        """``record(kind, sim_s, info)`` for one level: what an environment worker's learner-side
        proxy calls after each reset or step it ran remotely."""
        if not 0 <= level < len(self.levels):
            raise ValueError(f"level must be in [0, {len(self.levels) - 1}], got {level}")
        return lambda kind, sim_s, info: self.record(level, kind, sim_s, info)


class MeteredEnv(gym.Wrapper):
    """Count the wall time, steps and lattice updates of an env into ``meter.levels[level]``."""

    def __init__(self, env: gym.Env, meter: CostMeter, level: int) -> None:
        super().__init__(env)
        if not 0 <= level < len(meter.levels):
            raise ValueError(f"level must be in [0, {len(meter.levels) - 1}], got {level}")
        self._meter = meter
        self._level = level

    def reset(self, **kwargs: Any):
        t0 = time.perf_counter()
        obs, info = self.env.reset(**kwargs)
        self._meter.record(self._level, "reset", time.perf_counter() - t0, info)
        return obs, info

    def step(self, action: Any):
        t0 = time.perf_counter()
        out = self.env.step(action)
        self._meter.record(self._level, "step", time.perf_counter() - t0, out[4])
        return out
