"""Tests of the observation-window wrapper (mlprl.envs.wrappers.HistoryWindow)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from mlprl.envs.wrappers import HistoryWindow


class Counter(gym.Env):
    """o_t = (t, -t), task = (7,): a transparent env to check the window's layout."""

    observation_space = spaces.Dict(
        proprio=spaces.Box(-np.inf, np.inf, (2,), np.float32),
        task=spaces.Box(-np.inf, np.inf, (1,), np.float32),
    )
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {"lattice_updates": 0}

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, False, {"lattice_updates": 3}

    def _obs(self):
        return {
            "proprio": np.array([self.t, -self.t], np.float32),
            "task": np.array([7.0], np.float32),
        }


def test_window_layout_oldest_first_and_padding_at_reset() -> None:
    """After reset the window repeats o_0; after k steps it is (o_{k-l+1}, ..., o_k), oldest first,
    flattened entry by entry; task passes through; infos pass through."""
    env = HistoryWindow(Counter(), length=3)
    assert env.observation_space["proprio"].shape == (6,)
    obs, info = env.reset()
    np.testing.assert_array_equal(obs["proprio"], [0, 0, 0, 0, 0, 0])
    assert info["lattice_updates"] == 0
    obs, _, _, _, info = env.step(np.zeros(1))
    np.testing.assert_array_equal(obs["proprio"], [0, 0, 0, 0, 1, -1])
    for _ in range(3):
        obs, *_, info = env.step(np.zeros(1))
    np.testing.assert_array_equal(obs["proprio"], [2, -2, 3, -3, 4, -4])
    np.testing.assert_array_equal(obs["task"], [7.0])
    assert info["lattice_updates"] == 3
    assert obs["proprio"].dtype == np.float32 and env.observation_space.contains(obs)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs["proprio"], np.zeros(6))


def test_returned_windows_are_copies() -> None:
    env = HistoryWindow(Counter(), length=2)
    first, _ = env.reset()
    env.step(np.zeros(1))
    np.testing.assert_array_equal(first["proprio"], np.zeros(4))


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="length"):
        HistoryWindow(Counter(), length=0)

    class Flat(Counter):
        observation_space = spaces.Box(-1, 1, (2,), np.float32)

    with pytest.raises(ValueError, match="observation_space"):
        HistoryWindow(Flat())
