"""Flattening of the windowed Dict observation into the learner's vector s_t = s^p_t + s^i_t.

The learner's flat observation is ``concat(proprio, task)``: the HistoryWindow's flattened window
s^p (oldest first, ``length * dim(o)`` entries) followed by the resolution-irrelevant part s^i.
:class:`ObsLayout` records the two sizes so that the multi-level policy can split the vector again.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces


@dataclass(frozen=True)
class ObsLayout:
    """Sizes of the two parts of the flat observation ``[s^p | s^i]``."""

    proprio_dim: int
    """Entries of the window s^p (first in the flat vector)."""
    task_dim: int
    """Entries of s^i (last in the flat vector)."""

    def __post_init__(self) -> None:
        if self.proprio_dim < 1:
            raise ValueError(f"proprio_dim must be >= 1, got {self.proprio_dim}")
        if self.task_dim < 0:
            raise ValueError(f"task_dim must be >= 0, got {self.task_dim}")

    @property
    def flat_dim(self) -> int:
        """Size of the flat observation."""
        return self.proprio_dim + self.task_dim

    @classmethod
    def from_space(cls, space: gym.Space) -> ObsLayout:
        """Layout of a ``Dict(proprio=Box, task=Box)`` observation space (1-D Boxes)."""
        if not isinstance(space, spaces.Dict) or set(space.spaces) != {"proprio", "task"}:
            raise ValueError(
                f"observation space must be Dict(proprio=Box, task=Box), got {space!r}"
            )
        p, t = space["proprio"], space["task"]
        if (
            not (isinstance(p, spaces.Box) and isinstance(t, spaces.Box))
            or len(p.shape) != 1
            or len(t.shape) != 1
        ):
            raise ValueError(f"proprio and task must be 1-D Boxes, got {p!r} and {t!r}")
        return cls(int(p.shape[0]), int(t.shape[0]))

    def flatten(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """``concat(obs["proprio"], obs["task"])`` as float32, checked against the layout."""
        p = np.asarray(obs["proprio"], dtype=np.float32).reshape(-1)
        t = np.asarray(obs["task"], dtype=np.float32).reshape(-1)
        if p.shape[0] != self.proprio_dim or t.shape[0] != self.task_dim:
            raise ValueError(
                f"observation has proprio {p.shape[0]} and task {t.shape[0]} entries, "
                f"expected {self.proprio_dim} and {self.task_dim}"
            )
        return np.concatenate((p, t))
