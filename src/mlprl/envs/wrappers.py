"""Observation wrappers shared by every mlprl environment.

Every mlprl environment returns a ``Dict(proprio=Box, task=Box)`` observation of float32 arrays:
``proprio`` is the resolution-relevant proprioceptive observation o_t, ``task`` the
resolution-irrelevant part s^i_t (goal, integral error, previous action, ...).
:class:`HistoryWindow` turns ``proprio`` into the sliding window s^p_t = (o_{t-l+1}, ..., o_t) used
by the multi-level method (Wu et al., ICRA 2024; l = 8 in the paper; docs/method.md).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class HistoryWindow(gym.Wrapper):
    """Replace ``proprio`` = o_t by the flattened window (o_{t-l+1}, ..., o_t), oldest first.

    The new ``proprio`` has dimension ``length * dim(o)`` and layout
    ``[o_{t-l+1}[0], ..., o_{t-l+1}[d-1], ..., o_t[0], ..., o_t[d-1]]``, so its last ``dim(o)``
    entries are always the current observation. At reset the window is padded by repeating o_0
    ``length`` times (the state before the episode is taken to be the rest state it starts in).
    ``task`` passes through untouched.

    Args:
        env: an environment whose observation space is ``Dict`` with Box keys ``proprio`` (1-D)
            and ``task`` (1-D).
        length: window length l >= 1 (the paper uses 8).
    """

    def __init__(self, env: gym.Env, length: int = 8) -> None:
        super().__init__(env)
        if isinstance(length, bool) or not isinstance(length, int | np.integer) or length < 1:
            raise ValueError(f"length must be an integer >= 1, got {length!r}")
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or set(space.spaces) != {"proprio", "task"}:
            raise ValueError(
                f"env.observation_space must be Dict(proprio=Box, task=Box), got {space!r}"
            )
        proprio = space["proprio"]
        if not isinstance(proprio, spaces.Box) or len(proprio.shape) != 1:
            raise ValueError(f"observation_space['proprio'] must be a 1-D Box, got {proprio!r}")
        self.length = int(length)
        self._obs_dim = int(proprio.shape[0])
        self.observation_space = spaces.Dict(
            proprio=spaces.Box(
                low=np.tile(proprio.low, self.length).astype(np.float32),
                high=np.tile(proprio.high, self.length).astype(np.float32),
                dtype=np.float32,
            ),
            task=space["task"],
        )
        self._window = np.zeros((self.length, self._obs_dim), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._window[:] = np.asarray(obs["proprio"], dtype=np.float32)[None, :]
        return self._pack(obs), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._window[:-1] = self._window[1:]
        self._window[-1] = np.asarray(obs["proprio"], dtype=np.float32)
        return self._pack(obs), reward, terminated, truncated, info

    def _pack(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {
            "proprio": self._window.reshape(-1).copy(),
            "task": np.asarray(obs["task"], dtype=np.float32).copy(),
        }
