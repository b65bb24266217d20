"""Uniform replay buffer with typed batches.

Termination versus truncation (Gymnasium's ``terminated`` / ``truncated`` flags): the buffer
stores only ``terminated``. A terminated transition ends in a state with no future (its target
is ``r``); a truncated one (time limit, early cut of an episode for budget reasons) still has a
future, so its target bootstraps, ``r + gamma * V(s')``. The caller therefore stores
``terminated`` as given and simply ignores ``truncated``; ``next_obs`` must be the true next
observation of the step (Gymnasium returns it from ``step`` before any reset), never the first
observation of the following episode.

Storage is explicit numpy arrays (float32) so that :meth:`ReplayBuffer.state_dict` can go into a
checkpoint as plain arrays; :meth:`ReplayBuffer.sample` returns torch tensors on a chosen device.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """A batch of transitions; every field has leading dimension ``B``."""

    obs: torch.Tensor
    """Observations ``s``, shape (B, *obs_shape), float32."""
    actions: torch.Tensor
    """Actions ``a`` in the learner's action space, shape (B, action_dim), float32."""
    rewards: torch.Tensor
    """Rewards ``r``, shape (B,), float32."""
    next_obs: torch.Tensor
    """Next observations ``s'``, shape (B, *obs_shape), float32."""
    terminated: torch.Tensor
    """1.0 where ``s'`` is terminal (no bootstrap), 0.0 otherwise (incl. truncation), shape (B,)."""


class ReplayBuffer:
    """Fixed-capacity ring buffer of transitions, sampled uniformly with replacement.

    Args:
        obs_shape: shape of one observation (an int for flat vectors).
        action_dim: size of one action vector.
        capacity: maximum number of stored transitions; the oldest are overwritten first.
        seed: seed of the buffer's own sampling generator (numpy PCG64).
    """

    def __init__(
        self, obs_shape: int | tuple[int, ...], action_dim: int, capacity: int, seed: int = 0
    ) -> None:
        shape = (obs_shape,) if isinstance(obs_shape, int | np.integer) else tuple(obs_shape)
        if len(shape) == 0 or any(int(d) < 1 for d in shape):
            raise ValueError(f"obs_shape must be positive dimensions, got {obs_shape!r}")
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.obs_shape = tuple(int(d) for d in shape)
        self.action_dim = int(action_dim)
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, *self.obs_shape), dtype=np.float32)
        self.next_obs = np.zeros((self.capacity, *self.obs_shape), dtype=np.float32)
        self.actions = np.zeros((self.capacity, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=np.float32)
        self._pos = 0
        self._size = 0
        self._rng = np.random.default_rng(seed)

    @property
    def size(self) -> int:
        """Number of transitions currently stored (at most ``capacity``)."""
        return self._size

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
    ) -> None:
        """Store one transition (see the module docstring about ``terminated``)."""
        self.add_batch(
            np.asarray(obs, dtype=np.float32)[None],
            np.asarray(action, dtype=np.float32).reshape(1, -1),
            np.asarray([reward], dtype=np.float32),
            np.asarray(next_obs, dtype=np.float32)[None],
            np.asarray([terminated], dtype=np.float32),
        )

    def add_batch(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Store ``n`` transitions at once (leading dimension ``n`` on every argument)."""
        obs = np.asarray(obs, dtype=np.float32)
        next_obs = np.asarray(next_obs, dtype=np.float32)
        actions = np.asarray(actions, dtype=np.float32)
        rewards = np.asarray(rewards, dtype=np.float32).reshape(-1)
        terminated = np.asarray(terminated, dtype=np.float32).reshape(-1)
        n = obs.shape[0]
        if obs.shape[1:] != self.obs_shape or next_obs.shape != obs.shape:
            raise ValueError(
                f"obs and next_obs must have shape (n, {self.obs_shape}), "
                f"got {obs.shape} and {next_obs.shape}"
            )
        if actions.shape != (n, self.action_dim):
            raise ValueError(
                f"actions must have shape ({n}, {self.action_dim}), got {actions.shape}"
            )
        if rewards.shape != (n,) or terminated.shape != (n,):
            raise ValueError(
                f"rewards and terminated must have {n} entries, "
                f"got {rewards.shape} and {terminated.shape}"
            )
        for name, arr in (
            ("obs", obs),
            ("actions", actions),
            ("rewards", rewards),
            ("next_obs", next_obs),
        ):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite, got a non-finite value")
        if not np.all((terminated == 0.0) | (terminated == 1.0)):
            raise ValueError("terminated must be 0 or 1")
        if n > self.capacity:  # only the newest `capacity` survive
            obs, actions, rewards = (
                obs[-self.capacity :],
                actions[-self.capacity :],
                rewards[-self.capacity :],
            )
            next_obs, terminated = next_obs[-self.capacity :], terminated[-self.capacity :]
            n = self.capacity
        idx = (self._pos + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.next_obs[idx] = next_obs
        self.terminated[idx] = terminated
        self._pos = int((self._pos + n) % self.capacity)
        self._size = int(min(self._size + n, self.capacity))

    def sample(self, batch_size: int, device: str | torch.device = "cpu") -> Batch:
        """Draw ``batch_size`` stored transitions uniformly with replacement."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self._rng.integers(0, self._size, size=batch_size)
        return self._gather(idx, device)  # in range by construction: no check needed

    def batch_at(self, idx: np.ndarray, device: str | torch.device = "cpu") -> Batch:
        """The transitions at storage indices ``idx`` (each in [0, size))."""
        idx = np.asarray(idx)
        if idx.size and (idx.min() < 0 or idx.max() >= self._size):
            raise ValueError(
                f"indices must be in [0, {self._size}), got range [{idx.min()}, {idx.max()}]"
            )
        return self._gather(idx, device)

    def _gather(self, idx: np.ndarray, device: str | torch.device) -> Batch:
        on_cpu = torch.device(device).type == "cpu"

        def take(arr: np.ndarray) -> torch.Tensor:
            t = torch.from_numpy(arr.take(idx, axis=0))
            return t if on_cpu else t.to(device)

        return Batch(
            take(self.obs),
            take(self.actions),
            take(self.rewards),
            take(self.next_obs),
            take(self.terminated),
        )

    def clear(self) -> None:
        """Forget every stored transition (capacity, shapes and the generator are kept)."""
        self._pos = 0
        self._size = 0

    def state_dict(self) -> dict[str, Any]:
        """The buffer's state: numpy arrays (the ``size`` stored rows, copied) and JSON-safe
        scalars (``obs_shape``, ``action_dim``, ``capacity``, ``pos``, ``size`` and the sampling
        generator's PCG64 ``rng_state``, a dict of plain ints and strings). No pickled objects:
        the arrays go to ``.npz`` (``allow_pickle=False``), the rest to JSON."""
        n = self._size
        return {
            "obs_shape": list(self.obs_shape),
            "action_dim": self.action_dim,
            "capacity": self.capacity,
            "pos": self._pos,
            "size": n,
            "obs": self.obs[:n].copy(),
            "actions": self.actions[:n].copy(),
            "rewards": self.rewards[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "terminated": self.terminated[:n].copy(),
            "rng_state": self._rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved; shapes and capacity must match.

        Scalars may come back as Python numbers or 0-d arrays (as after an ``.npz`` round trip).
        """
        saved_shape = tuple(int(d) for d in np.asarray(state["obs_shape"]).reshape(-1))
        saved_action_dim = int(state["action_dim"])
        if saved_shape != self.obs_shape or saved_action_dim != self.action_dim:
            raise ValueError(
                f"buffer shapes differ: saved obs {saved_shape}, action {saved_action_dim}; "
                f"this buffer obs {self.obs_shape}, action {self.action_dim}"
            )
        if int(state["capacity"]) != self.capacity:
            raise ValueError(
                f"capacity differs: saved {int(state['capacity'])}, this buffer {self.capacity}"
            )
        n, pos = int(state["size"]), int(state["pos"])
        if not 0 <= n <= self.capacity:
            raise ValueError(f"size must be in [0, {self.capacity}], got {n}")
        if not 0 <= pos < self.capacity or (n < self.capacity and pos != n):
            raise ValueError(f"pos {pos} does not fit size {n} and capacity {self.capacity}")
        expected = {
            "obs": (n, *self.obs_shape),
            "actions": (n, self.action_dim),
            "rewards": (n,),
            "next_obs": (n, *self.obs_shape),
            "terminated": (n,),
        }
        for key, shape in expected.items():
            if np.shape(state[key]) != shape:
                raise ValueError(f"{key} must have shape {shape}, got {np.shape(state[key])}")
        self.clear()
        self.obs[:n] = state["obs"]
        self.actions[:n] = state["actions"]
        self.rewards[:n] = state["rewards"]
        self.next_obs[:n] = state["next_obs"]
        self.terminated[:n] = state["terminated"]
        self._size = n
        self._pos = pos
        self._rng.bit_generator.state = dict(state["rng_state"])
