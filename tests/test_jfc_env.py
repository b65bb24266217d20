"""Gymnasium contract of ``mlprl/JetFlowControl-v0``: checker, seeding, spaces, actions, info, render."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mlprl.envs  # noqa: F401  (registers the ids)
from mlprl.envs.jfc.env import JetFlowControlEnv
from mlprl.envs.jfc.ladders import LADDERS
from mlprl.envs.jfc.render import write_episode_gif
from mlprl.envs.jfc.reward import REWARD_TERM_NAMES
from mlprl.envs.jfc.tasks import TASK_SETS
from mlprl.envs.wrappers import HistoryWindow

TINY = LADDERS["tiny"]


@pytest.fixture(scope="module")
def coarse_env():
    env = JetFlowControlEnv(grid=TINY[0], render_mode="rgb_array")
    yield env
    env.close()


@pytest.mark.parametrize("level", range(len(TINY)))
def test_check_env_every_tiny_level(level):
    env = JetFlowControlEnv(ladder="tiny", level=level, render_mode="rgb_array")
    assert env.grid == TINY[level]
    check_env(env, skip_render_check=False)
    env.close()


def test_make_by_id_grid_and_ladder():
    env = gym.make("mlprl/JetFlowControl-v0", grid=(32, 64))
    assert env.spec.max_episode_steps == 200
    inner = env.unwrapped
    assert inner.grid == (32, 64) and inner.lbm_steps_per_control_step == 16
    assert inner.lattice_updates_per_control_step == 32 * 64 * 16
    assert set(inner.obs_scales) == {"angle", "angular_velocity", "goal", "integral_error"}
    env.close()
    env = gym.make("mlprl/JetFlowControl-v0", ladder="tiny", level=1)
    assert env.unwrapped.grid == (64, 128) and env.unwrapped.lbm_steps_per_control_step == 32
    env.close()
    with pytest.raises(ValueError, match="sim_device"):
        JetFlowControlEnv(grid=(32, 64), sim_device="tpu")


def _rollout(seed: int, steps: int = 4):
    env = JetFlowControlEnv(grid=TINY[0])
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs["proprio"].copy(), obs["task"].copy()]
    rewards = []
    for _ in range(steps):
        obs, reward, *_ = env.step(env.action_space.sample())
        out += [obs["proprio"].copy(), obs["task"].copy()]
        rewards.append(reward)
    env.close()
    return info["goal"], np.concatenate(out), np.array(rewards)


def test_seeding_gives_identical_trajectories():
    """Same seed: the same drawn goal and bit-identical observations and rewards (the solver has
    no randomness and no order-dependent parallel reductions); another seed draws another goal."""
    goal_a, obs_a, rew_a = _rollout(7)
    goal_b, obs_b, rew_b = _rollout(7)
    assert goal_a == goal_b and goal_a in TASK_SETS["jfc21"]
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    goals = {_rollout(s, steps=0)[0] for s in range(6)}
    assert len(goals) > 1


def test_reset_restores_the_same_start(coarse_env):
    """A second episode in the same env, after reset, repeats the first bit for bit (the box's
    previous position must leave no trace in the air)."""
    env = coarse_env
    actions = [np.array([0.7, 1.0]), np.array([-0.4, 0.3]), np.array([1.0, 1.0])]
    runs = []
    for _ in range(2):
        env.reset(seed=0, options={"goal": 0.1})
        runs.append([env.step(a)[0]["proprio"].copy() for a in actions])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


def test_state_round_trip_continues_identically(coarse_env):
    env = coarse_env
    env.reset(seed=0, options={"goal": -0.2})
    for _ in range(2):
        env.step(np.array([0.9, 1.0]))
    state = env.get_state()
    after = [env.step(np.array([-0.5, 0.5]))[0]["proprio"].copy() for _ in range(2)]
    env.reset(seed=1, options={"goal": 0.3})
    env.step(np.array([0.1, 0.1]))
    env.set_state(state)
    again = [env.step(np.array([-0.5, 0.5]))[0]["proprio"].copy() for _ in range(2)]
    np.testing.assert_array_equal(np.array(after), np.array(again))


def test_actions_validated_and_clipped(coarse_env):
    env = coarse_env
    env.reset(seed=0, options={"goal": 0.1})
    for bad in ([np.nan, 0.0], [0.0, np.inf], [0.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match="action"):
            env.step(np.array(bad))
    env.reset(seed=0, options={"goal": 0.1})
    obs_clip, r_clip, *_ , info_clip = env.step(np.array([3.0, 7.0]))
    env.reset(seed=0, options={"goal": 0.1})
    obs_one, r_one, *_, info_one = env.step(np.array([1.0, 1.0]))
    np.testing.assert_array_equal(obs_clip["proprio"], obs_one["proprio"])
    np.testing.assert_array_equal(obs_clip["task"], obs_one["task"])
    assert r_clip == r_one
    assert info_one["jet_speed"] == pytest.approx(5.0)
    assert info_one["jet_deflection"] == pytest.approx(-math.radians(60.0))
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": math.radians(85.0)})


def test_observation_info_and_reward_terms(coarse_env):
    env = coarse_env
    obs, info = env.reset(seed=0, options={"goal": 0.2})
    assert info["lattice_updates"] == 0 and info["diverged"] is False
    np.testing.assert_array_equal(obs["task"], np.array([0.2, 0.0, 0.0, -1.0], dtype=np.float32))
    action = np.array([0.5, 0.2], dtype=np.float32)
    obs, reward, terminated, truncated, info = env.step(action)
    assert obs["proprio"].dtype == np.float32 and obs["task"].dtype == np.float32
    s = env.obs_scales
    assert obs["proprio"][0] == np.float32(info["angle"] / s["angle"])
    assert obs["proprio"][1] == np.float32(info["angular_velocity"] / s["angular_velocity"])
    np.testing.assert_array_equal(obs["task"][2:], action)
    terms = info["reward_terms"]
    assert tuple(terms) == REWARD_TERM_NAMES
    assert reward == pytest.approx(sum(terms.values()), abs=1e-12)
    err = 0.2 - info["angle"]
    assert terms["attitude"] == pytest.approx(-20.0 * err**2, rel=1e-12)
    assert terms["smooth"] == pytest.approx(-(0.5**2 + 1.2**2), rel=1e-6)
    assert terms["energy"] == pytest.approx(-0.002 * (0.6 * 5.0) ** 2, rel=1e-6)
    assert info["lattice_updates"] == env.lattice_updates_per_control_step
    assert info["lbm_steps"] == env.lbm_steps_per_control_step
    assert not terminated and not truncated


def test_divergence_ends_episode_with_finite_observation(coarse_env, monkeypatch):
    """A solver divergence is a pre-exit: terminated, info["diverged"], finite observation."""
    from mlprl.errors import SimulationDiverged

    env = coarse_env
    env.reset(seed=0, options={"goal": 0.2})
    env.step(np.array([0.5, 1.0]))

    def blow_up(n=1):
        raise SimulationDiverged("forced", 0)

    monkeypatch.setattr(env.coupling.sim, "step", blow_up)
    obs, reward, terminated, truncated, info = env.step(np.array([0.5, 1.0]))
    assert terminated and info["diverged"] and info["lbm_steps"] == 0
    assert np.all(np.isfinite(obs["proprio"])) and np.all(np.isfinite(obs["task"]))
    assert math.isfinite(reward)
    monkeypatch.undo()
    env.reset(seed=0)


def test_history_window_gives_paper_state_dimension():
    env = HistoryWindow(JetFlowControlEnv(grid=TINY[0]), length=8)
    obs, _ = env.reset(seed=0)
    assert obs["proprio"].shape == (16,) and obs["task"].shape == (4,)
    env.close()


def test_render_frame_and_episode_gif(coarse_env, tmp_path):
    """Frames are portrait RGB (domain 1 m x 2 m), the box is drawn grey at the centre and the
    jet arrow white; the GIF holds one frame per control step plus the initial one."""
    import imageio.v3 as iio

    env = coarse_env
    env.reset(seed=0, options={"goal": 0.0})
    env.step(np.array([0.0, 1.0]))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] == 2 * frame.shape[1]
    h, w = frame.shape[:2]
    np.testing.assert_array_equal(frame[h // 2, w // 2 - 4], [150, 150, 150])
    assert np.any(np.all(frame == 255, axis=2))
    path = tmp_path / "episode.gif"
    result = write_episode_gif(
        env, path, policy=lambda obs: np.array([0.3, 1.0]), goal=0.1, max_steps=3
    )
    frames = iio.imread(path, index=None)
    assert result["steps"] == 3 and frames.shape[0] == 4
