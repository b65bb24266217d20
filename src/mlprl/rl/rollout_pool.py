"""Several copies of the training environment stepped per round, behind one interface.

An :class:`EnvPool` holds ``workers`` environment copies, each reached through a handle with
the split-phase calls of :class:`mlprl.rl.rollout.RemoteEnv` (``reset``, ``step_send``,
``step_recv``). The training loop (:class:`mlprl.rl.staged.StagedSACTrainer`) sends one action
to every copy (chosen in one batched forward pass), runs its gradient updates while the copies
simulate, then collects the N transitions. Backends (``devices.rollout``):

- :class:`SerialPool` (``serial``): the copies live in the learner's process and step one after
  the other inside ``step_send`` (no overlap; the reference behaviour of the loop);
- :class:`SubprocessPool` (``subprocess``, alias ``async``): one worker process per copy
  (:class:`mlprl.rl.rollout.AsyncRollout`), each pinned to its own cores so that N workers on N
  cores do not oversubscribe (:func:`pool_placement`), the learner pinned apart when cores are
  left over; a worker that dies or hangs is restarted (:class:`~mlprl.rl.rollout.WorkerLost`);
- :class:`mlprl.rl.rollout_ray.RayPool` (``ray``): one Ray actor per copy (optional extra).

:func:`make_pool` picks the backend from a :class:`~mlprl.rl.rollout.RolloutConfig`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from mlprl.rl.rollout import AsyncRollout, EnvPool, RolloutConfig, SplitPhaseEnv


class LocalEnv(SplitPhaseEnv):
    """An in-process environment with the split-phase calls (the step runs in ``step_send``)."""

    def __init__(self, env) -> None:
        self.env = env
        self.observation_space = env.observation_space
        self.action_space = env.action_space
        self.spec = getattr(env, "spec", None)
        self._out = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self.env.reset(seed=seed, options=options)

    def step_send(self, action) -> None:
        if self._out is not None:
            raise RuntimeError("step_send called twice without step_recv")
        self._out = self.env.step(action)

    def step_recv(self):
        if self._out is None:
            raise RuntimeError("step_recv called without step_send")
        out, self._out = self._out, None
        return out

    def close(self) -> None:
        self.env.close()


class SerialPool(EnvPool):
    """The copies in the learner's process, stepped one after the other."""

    overlaps = False

    def __init__(self, env_factories: Sequence[Callable[[], Any]], workers: int) -> None:
        self._factories = list(env_factories)
        self.n_workers = int(workers)
        self._envs: list[LocalEnv | None] = [None] * self.n_workers
        self._levels: list[int | None] = [None] * self.n_workers

    def env(self, i: int, level: int) -> LocalEnv:
        if self._envs[i] is None or self._levels[i] != level:
            self.discard(i)
            self._envs[i] = LocalEnv(self._factories[level]())
            self._levels[i] = level
        return self._envs[i]

    def discard(self, i: int) -> None:
        if self._envs[i] is not None:
            self._envs[i].close()
        self._envs[i] = None
        self._levels[i] = None

    def close(self) -> None:
        for i in range(self.n_workers):
            self.discard(i)

    @property
    def restarts(self) -> int:
        return 0


def pool_placement(
    workers: int, sim_threads: int, learner_threads: int, cpus: Sequence[int] | None = None
) -> tuple[set[int] | None, list[set[int] | None]]:
    """Cores of the learner and of each worker: ``sim_threads`` cores per worker, disjoint while
    there are enough (then shared round-robin, never more than one worker per core beyond what
    must be shared), and ``learner_threads`` cores for the learner only when the workers leave
    that many free (else the learner is not pinned)."""
    if cpus is None:
        try:
            cpus = sorted(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            return None, [None] * workers
    cpus = sorted(cpus)
    need = workers * sim_threads
    learner: set[int] | None = None
    if len(cpus) >= need + learner_threads:
        learner, cpus = set(cpus[:learner_threads]), cpus[learner_threads:]
    blocks = max(1, len(cpus) // sim_threads)
    if len(cpus) < sim_threads:
        return learner, [set(cpus) or None] * workers
    out = []
    for w in range(workers):
        b = w % blocks
        out.append(set(cpus[b * sim_threads:(b + 1) * sim_threads]))
    return learner, out


class SubprocessPool(EnvPool):
    """One worker process per copy (:class:`mlprl.rl.rollout.AsyncRollout`)."""

    overlaps = True

    def __init__(self, env_factories: Sequence[Callable[[], Any]], config: RolloutConfig) -> None:
        self.config = config
        self.n_workers = int(config.workers)
        learner_cpus, worker_cpus = (None, [None] * self.n_workers)
        if config.pin_threads:
            learner_cpus, worker_cpus = pool_placement(self.n_workers, config.sim_threads,
                                                       config.learner_threads)
        self._learner_cpus = learner_cpus
        self._saved_affinity: set[int] | None = None
        self._workers = [AsyncRollout(env_factories, config, worker_cpus=c, pin_learner=False)
                         for c in worker_cpus]

    def env(self, i: int, level: int):
        if self._learner_cpus and self._saved_affinity is None:
            self._saved_affinity = set(os.sched_getaffinity(0))
            os.sched_setaffinity(0, self._learner_cpus)
        return self._workers[i].make(level)

    def discard(self, i: int) -> None:
        self._workers[i].discard()

    def close(self) -> None:
        for w in self._workers:
            w.close()
        if self._saved_affinity is not None:
            os.sched_setaffinity(0, self._saved_affinity)
            self._saved_affinity = None

    @property
    def restarts(self) -> int:
        return sum(w.restarts for w in self._workers)

    def worker_pid(self, i: int) -> int | None:
        return self._workers[i].worker_pid


def make_pool(env_factories: Sequence[Callable[[], Any]], config: RolloutConfig) -> EnvPool:
    """The pool of ``config.workers`` copies for ``config.mode``."""
    if config.mode == "serial":
        return SerialPool(env_factories, config.workers)
    if config.mode in ("subprocess", "async"):
        return SubprocessPool(env_factories, config)
    from mlprl.rl.rollout_ray import RayPool  # Ray is optional, imported only when asked for

    return RayPool(env_factories, config)
