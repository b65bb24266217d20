"""The optional plateau rule that ends a stage early when its episode returns stop improving."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mlprl.rl.method_config import PlateauConfig


class PlateauTracker:
    """The plateau rule of :class:`mlprl.rl.method_config.PlateauConfig` over one stage's episode returns."""

    def __init__(self, config: PlateauConfig | None) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.returns: list[float] = []
        self.best = -math.inf
        self.since_best = 0

    def add(self, episode_return: float) -> None:
        if self.config is None:
            return
        self.returns.append(float(episode_return))
        self.returns = self.returns[-self.config.window :]
        if len(self.returns) < self.config.window:
            return
        avg = float(np.mean(self.returns))
        if avg > self.best + self.config.min_delta * max(
            1.0, abs(self.best) if math.isfinite(self.best) else 1.0
        ):
            self.best = avg
            self.since_best = 0
        else:
            self.since_best += 1

    def fired(self, stage_step: int, stage_budget: int) -> bool:
        """True when the stage should end early."""
        c = self.config
        return (
            c is not None
            and stage_step >= c.min_fraction * stage_budget
            and self.since_best >= c.patience
        )

    def state_dict(self) -> dict[str, Any]:
        best = self.best if math.isfinite(self.best) else None
        return {"returns": list(self.returns), "best": best, "since_best": self.since_best}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.returns = [float(x) for x in state["returns"]]
        self.best = -math.inf if state["best"] is None else float(state["best"])
        self.since_best = int(state["since_best"])
