"""Replay buffer: terminated vs truncated storage, ring wrap-around, clearing, explicit state."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from mlprl.rl.buffer import Batch, ReplayBuffer


def fill(buffer: ReplayBuffer, start: int, count: int) -> None:
    """Transition i: obs i, action -i, reward 10 i, next_obs i + 0.5, terminated if i % 3 == 0."""
    for i in range(start, start + count):
        buffer.add(
            np.full(buffer.obs_shape, i, np.float32),
            np.full(buffer.action_dim, -i, np.float32),
            10.0 * i,
            np.full(buffer.obs_shape, i + 0.5, np.float32),
            i % 3 == 0,
        )


def test_batch_is_typed_and_consistent():
    """sample() returns a Batch NamedTuple of float32 tensors whose rows belong together."""
    buffer = ReplayBuffer(3, 2, capacity=50, seed=0)
    fill(buffer, 0, 20)
    batch = buffer.sample(64)
    assert isinstance(batch, Batch)
    assert batch.obs.shape == (64, 3) and batch.next_obs.shape == (64, 3)
    assert batch.actions.shape == (64, 2) and batch.rewards.shape == (64,)
    assert all(t.dtype == torch.float32 for t in batch)
    i = batch.obs[:, 0]
    assert torch.equal(batch.actions[:, 0], -i)
    assert torch.equal(batch.rewards, 10 * i)
    assert torch.equal(batch.next_obs[:, 0], i + 0.5)
    assert torch.equal(batch.terminated, (i.long() % 3 == 0).float())


def test_wrap_around_keeps_the_newest_transitions():
    """Capacity 5 after 12 additions holds transitions 7..11, in ring order, and only those are
    sampled; a batch add larger than the capacity keeps its newest rows."""
    buffer = ReplayBuffer(2, 1, capacity=5, seed=1)
    fill(buffer, 0, 12)
    assert len(buffer) == 5
    assert sorted(buffer.obs[:, 0].tolist()) == [7, 8, 9, 10, 11]
    assert buffer.obs[:, 0].tolist() == [10, 11, 7, 8, 9]  # positions 12 % 5 = 2 is next
    drawn = set(buffer.sample(500).obs[:, 0].tolist())
    assert drawn == {7.0, 8.0, 9.0, 10.0, 11.0}

    big = ReplayBuffer(1, 1, capacity=4)
    n = 7
    big.add_batch(
        np.arange(n, dtype=np.float32)[:, None],
        np.zeros((n, 1), np.float32),
        np.arange(n, dtype=np.float32),
        np.arange(n, dtype=np.float32)[:, None],
        np.zeros(n, np.float32),
    )
    assert len(big) == 4 and sorted(big.rewards.tolist()) == [3, 4, 5, 6]


def test_clear_empties_and_restarts_at_the_front():
    """clear() forgets everything (sampling then raises), keeps the capacity, and the next add
    goes to slot 0."""
    buffer = ReplayBuffer(2, 1, capacity=4)
    fill(buffer, 0, 6)
    buffer.clear()
    assert len(buffer) == 0
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1)
    fill(buffer, 100, 1)
    assert len(buffer) == 1 and buffer.capacity == 4
    assert buffer.sample(8).obs[:, 0].tolist() == [100.0] * 8


def test_truncated_episodes_are_stored_as_not_terminated():
    """A time-limited Pendulum-v1 (never terminates; truncated here at 25 steps) collected the
    Gymnasium way stores terminated = 0 everywhere, and the last transition of each episode keeps
    the true next observation returned by step(), not the next episode's reset observation."""
    env = gym.make("Pendulum-v1", max_episode_steps=25)
    buffer = ReplayBuffer(3, 1, capacity=100)
    obs, _ = env.reset(seed=0)
    last_next, resets = [], []
    for _ in range(50):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, float(reward), next_obs, terminated)
        obs = next_obs
        if terminated or truncated:
            last_next.append(next_obs)
            obs, _ = env.reset()
            resets.append(obs)
    assert len(last_next) == 2
    assert buffer.terminated[:50].sum() == 0
    np.testing.assert_array_equal(buffer.next_obs[24], last_next[0].astype(np.float32))
    np.testing.assert_array_equal(buffer.obs[25], resets[0].astype(np.float32))
    assert not np.array_equal(buffer.next_obs[24], buffer.obs[25])


def test_state_dict_round_trip_through_npz_and_json(tmp_path):
    """Arrays to .npz (allow_pickle=False), scalars to JSON, back into a fresh buffer: same
    contents, same ring position, and the same next samples (the generator state travels)."""
    buffer = ReplayBuffer(3, 2, capacity=6, seed=5)
    fill(buffer, 0, 9)
    buffer.sample(4)
    state = buffer.state_dict()
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    scalars = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    np.savez(tmp_path / "buffer.npz", **arrays)
    (tmp_path / "buffer.json").write_text(json.dumps(scalars))

    restored = ReplayBuffer(3, 2, capacity=6, seed=99)
    loaded = json.loads((tmp_path / "buffer.json").read_text())
    with np.load(tmp_path / "buffer.npz", allow_pickle=False) as data:
        loaded.update({k: data[k] for k in data.files})
    restored.load_state_dict(loaded)
    assert len(restored) == len(buffer)
    np.testing.assert_array_equal(restored.obs, buffer.obs)
    a, b = buffer.sample(16), restored.sample(16)
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)
    fill(buffer, 50, 1)
    fill(restored, 50, 1)
    np.testing.assert_array_equal(restored.obs, buffer.obs)  # same ring position


def test_bad_input_raises_value_error_naming_the_argument():
    """Wrong shapes, non-finite values, wrong flags and mismatched states are rejected."""
    buffer = ReplayBuffer(3, 2, capacity=4)
    good = (np.zeros(3), np.zeros(2), 0.0, np.zeros(3), False)
    with pytest.raises(ValueError, match="obs"):
        buffer.add(np.zeros(4), *good[1:])
    with pytest.raises(ValueError, match="actions"):
        buffer.add(good[0], np.zeros(3), *good[2:])
    with pytest.raises(ValueError, match="rewards"):
        buffer.add(*good[:2], float("nan"), *good[3:])
    with pytest.raises(ValueError, match="terminated"):
        buffer.add_batch(
            np.zeros((1, 3)), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 3)), np.array([0.5])
        )
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(3, 2, capacity=0)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(3, 2, capacity=5).load_state_dict(buffer.state_dict())
    with pytest.raises(ValueError, match="batch_size"):
        buffer.add(*good)
        buffer.sample(0)
