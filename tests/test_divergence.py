"""A simulation that diverges mid-training ends its episode and training goes on.

The jet env reports a solver divergence with ``info["diverged"]`` and a terminated step with the
last finite state. The test forces one: the first environment the trainer builds gets, after a
few steps, a maximum jet speed 400 times its design value (the lattice time step stays the one
set for 5 m/s), which blows the LBM up within one control step. The trainer must store that
transition as terminal with a finite observation, rebuild the environment, count the divergence
and finish its planned steps; the counter survives a checkpoint round trip.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np

from mlprl.envs.jfc.env import JetFlowControlEnv
from mlprl.envs.wrappers import HistoryWindow
from mlprl.rl.api import MethodConfig, load_method, make_method
from mlprl.rl.config import SACConfig

DIVERGE_AT = 6
"""Control step of the first environment at which the jet speed is blown up."""


class ForceDivergence(gym.Wrapper):
    """Test hook: from step ``at`` on, the jet env's maximum jet speed is 2000 m/s, and the jet
    runs at full speed."""

    def __init__(self, env: gym.Env, at: int) -> None:
        super().__init__(env)
        self.at, self.steps, self.diverged_infos = at, 0, 0

    def step(self, action):
        self.steps += 1
        if self.steps == self.at:
            base = self.env.unwrapped
            base.params = dataclasses.replace(base.params, jet_speed_max_m_s=2000.0)
        if self.steps >= self.at:
            action = np.array([action[0], 1.0], dtype=np.float32)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.diverged_infos += bool(info.get("diverged"))
        return obs, reward, terminated, truncated, info


def test_diverged_step_ends_episode_rebuilds_env_and_training_goes_on(tmp_path: Path) -> None:
    built: list[ForceDivergence | gym.Env] = []

    def factory():
        env = JetFlowControlEnv(ladder="tiny", level=0)
        env = gym.wrappers.TimeLimit(env, max_episode_steps=15)
        env = HistoryWindow(env, length=4)
        if not built:  # only the first environment is sabotaged
            env = ForceDivergence(env, DIVERGE_AT)
        built.append(env)
        return env

    sac = SACConfig(batch_size=8, hidden_sizes=(8, 8), learning_starts=10, buffer_size=500, seed=3)
    method = make_method("sac", [factory], MethodConfig(sac=sac, level_steps=(30,), seed=4))
    episodes = []
    method.train(lambda ev: episodes.append(ev) if ev.type == "episode" else None)

    assert built[0].diverged_infos == 1  # the env did report the divergence
    assert method.diverged_episodes == 1
    assert method.global_step == 30 and method.finished  # training went on to its budget
    assert len(built) == 2  # the diverged environment was replaced by a fresh one
    first = episodes[0]
    assert first.terminated and first.episode_length == DIVERGE_AT
    buf = method.buffer
    i = DIVERGE_AT - 1  # the diverged transition (the buffer is filled in order)
    assert bool(buf.terminated[i])  # not bootstrapped
    assert np.all(np.isfinite(buf.next_obs[: buf.size])) and np.all(np.isfinite(buf.rewards[: buf.size]))
    assert not np.any(buf.terminated[: i])  # the steps before it were ordinary
    # the next episode starts on the rebuilt env with ordinary steps
    assert episodes[1].episode_length > 1

    method.save(tmp_path / "ckpt")
    method.close()
    again = load_method(tmp_path / "ckpt", [factory])
    try:
        assert again.diverged_episodes == 1
    finally:
        again.close()
