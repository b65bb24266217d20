"""The staged SAC loop shared by every SAC method (progressive, sac, sac-mr).

:class:`StagedSACTrainer` runs a plan of stages (:class:`mlprl.rl.method.StagePlan`), each a number
of environment steps at one ladder level, with one SAC learner and one replay buffer:

- at a stage start, the buffer is cleared if the stage's level differs from the previous stage's
  (the buffer is kept between consecutive stages at one resolution); the entropy coefficient,
  networks and optimisers carry on; a subclass that samples prior data
  (:meth:`StagedSACTrainer._keeps_prior_buffer`) first moves the old buffer's transitions into
  ``prior_buffer`` (saved in checkpoints; replaced at the next resolution change);
- the very first stage collects ``sac.learning_starts`` transitions with uniform random actions
  before its first update; a later stage that starts with an empty buffer (a resolution change)
  collects ``min(sac.learning_starts, sac.batch_size)`` transitions with the current stochastic
  policy first (the point of coarse pre-training is not to start again from scratch, and a
  filter stage may be short);
- after every environment step, ``sac.gradient_steps`` updates every ``sac.train_freq`` steps,
  with the stage's update flags (:meth:`StagedSACTrainer._update_kwargs`);
- a stage ends on its step budget, on its wall budget (``stage_wall_fractions``), on the total
  wall budget, or on the optional plateau rule (:class:`mlprl.rl.plateau.PlateauTracker`).

Where the environment steps is the rollout config's choice (``config.rollout``,
:mod:`mlprl.rl.rollout`): one environment in this process (``serial``, one worker), one worker
process overlapped with the updates (``subprocess``/``async``, one worker), or a pool of N
copies (:mod:`mlprl.rl.rollout_pool`: ``workers`` > 1, or ``ray``). With a pool, each round
sends one action to every copy (one batched forward pass of the policy), runs the updates owed
so far while the copies simulate, then stores the N transitions in copy order; every stored
transition owes the round of ``sac.gradient_steps`` updates that the one-environment loop would
run after it (``train_freq`` and the warm-up thresholds counted per transition), paid in the
next round, or before the stage ends. So the update count stays UTD x stored transitions (the
updates lag the data by one round: ``rollout/policy_lag_updates``), and a stage's step budget
is met exactly (its last round steps only the copies it still needs). A copy whose worker dies,
hangs or diverges loses only its own episode (``dropped_episodes`` / ``diverged_episodes``).
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from mlprl.rl.buffer import ReplayBuffer
from mlprl.rl.checkpoint import (
    buffer_arrays,
    read_arrays,
    read_manifest,
    read_tensors,
    rng_from_json,
    rng_state_to_json,
    write_checkpoint,
)
from mlprl.rl.method import (
    API_VERSION,
    Callback,
    EnvFactory,
    EpisodeEvent,
    Event,
    Method,
    StageEvent,
    StagePlan,
    StepEvent,
)
from mlprl.rl.method_config import MethodConfig
from mlprl.rl.obs import ObsLayout
from mlprl.rl.plateau import PlateauTracker
from mlprl.rl.rollout import AsyncRollout, EnvPool, RemoteEnv, WorkerLost
from mlprl.rl.rollout_pool import make_pool
from mlprl.rl.sac import SAC


class StagedSACTrainer(Method):
    """A plan of SAC stages over a ladder of environments (see the module docstring).

    Subclasses define the plan (:meth:`_make_plan`), the learner (:meth:`_make_learner`), what a
    stage start changes (:meth:`_configure_stage`) and the update flags (:meth:`_update_kwargs`).
    """

    def __init__(self, env_factories: Sequence[EnvFactory], config: MethodConfig) -> None:
        self.env_factories = list(env_factories)
        if not self.env_factories:
            raise ValueError("env_factories must hold at least one factory")
        self.config = config
        self._plan = self._make_plan()
        if config.stage_wall_fractions is not None and len(config.stage_wall_fractions) != len(
            self._plan
        ):
            raise ValueError(
                f"stage_wall_fractions must have one entry per stage ({len(self._plan)} for "
                f"{self.name}), got {len(config.stage_wall_fractions)}"
            )
        level0 = self._plan[0].level
        env = self.env_factories[level0]()
        self.layout, self.action_dim = check_spaces(env)
        self._rollout: AsyncRollout | None = None
        self._pool: EnvPool | None = None
        rc = config.rollout
        if rc.single_worker:
            env.close()  # the worker process builds its own
            env, level0 = None, None
            self._rollout = AsyncRollout(self.env_factories, rc)
        elif rc.workers > 1 or rc.mode == "ray":
            env.close()  # every copy is built by its pool
            env, level0 = None, None
            self._pool = make_pool(self.env_factories, rc)
        n = rc.workers if self._pool is not None else 0
        self._obs_w: list[np.ndarray | None] = [None] * n
        """Per copy of a pool: the running episode's observation (None: reset it)."""
        self._ep_w: list[list[float]] = [[0.0, 0] for _ in range(n)]
        """Per copy of a pool: [return, length] of the running episode."""
        self._env_w: list[Any] = [None] * n
        self._env_level_w: list[int | None] = [None] * n
        self._updates_owed = 0
        """Pool: rounds of ``sac.gradient_steps`` updates owed to stored transitions."""
        self._env: gym.Env | RemoteEnv | None = env
        self._env_level: int | None = level0
        self.dropped_episodes = 0
        self.diverged_episodes = 0
        """Episodes ended by a diverged simulation (``info["diverged"]``)."""
        """Episodes lost with a worker that died or hung (subprocess and ray rollouts)."""
        self._restarts_before = 0
        self.learner = self._make_learner()
        sac = config.sac
        self.buffer = ReplayBuffer(
            self.layout.flat_dim, self.action_dim, sac.buffer_size, seed=sac.seed + 2
        )
        self.prior_buffer: ReplayBuffer | None = None
        """The previous resolution's transitions, kept at the last resolution change when
        :meth:`_keeps_prior_buffer` says so (None otherwise)."""
        self.prior_level: int | None = None
        """The level of ``prior_buffer``'s transitions."""
        self.rng = np.random.default_rng(config.seed)
        self.global_step = 0
        self.stage_index = 0
        self.stage_step = 0
        self.lattice_updates_total = 0
        self.stage_timeline: list[dict[str, Any]] = []
        self._stage_started = False
        self._update_after = 0
        self._random_until = 0
        self._train_wall_s = 0.0
        self._plateau = PlateauTracker(config.plateau)
        self._obs: np.ndarray | None = None
        self._ep_return = 0.0
        self._ep_len = 0
        self._ckpt_every: int | None = None
        self._ckpt_fn = None
        self._callback: Callback | None = None
        self._stop = False
        self._last_metrics: dict[str, float] = {}

    # ------------------------------------------------------------------ subclass hooks
    @abc.abstractmethod
    def _make_plan(self) -> list[StagePlan]: ...

    @abc.abstractmethod
    def _make_learner(self) -> SAC: ...

    def _configure_stage(self, plan: StagePlan) -> None:
        """Set active modules / trained parameters for the stage (also called on resume)."""

    def _update_kwargs(self, plan: StagePlan) -> dict[str, Any]:
        """Keyword arguments of :meth:`SAC.update` for the stage."""
        return {}

    def _stage_end_note(self, plan: StagePlan) -> str | None:
        """Work done when a stage ends, before its end event (a one-line note for it, or None)."""
        return None

    def _keeps_prior_buffer(self) -> bool:
        """Whether a resolution change keeps the old buffer's transitions as ``prior_buffer``
        (instead of freeing them)."""
        return False

    def _update_once(self, plan: StagePlan, kwargs: dict[str, Any]) -> dict[str, float]:
        """One gradient update of the stage: :meth:`SAC.update` on a batch of the buffer."""
        sac = self.config.sac
        return self.learner.update(self.buffer.sample(sac.batch_size, sac.device), **kwargs)

    _method_names: tuple[str, ...] = ()
    """Manifest method names :meth:`load` accepts."""

    def _init_kwargs(self) -> dict[str, Any]:
        """Extra constructor arguments saved in the manifest."""
        return {}

    # ------------------------------------------------------------------ public interface
    @property
    def stage_plan(self) -> list[StagePlan]:
        return list(self._plan)

    @property
    def last_metrics(self) -> dict[str, float]:
        """Metrics of the most recent gradient update."""
        return dict(self._last_metrics)

    def act(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        return self.learner.act(self.layout.flatten(obs), deterministic=deterministic)

    def policy_variants(self) -> dict[str, Callable[[dict[str, np.ndarray]], np.ndarray]]:
        return {"final": lambda obs: self.act(obs, deterministic=True)}

    def close(self) -> None:
        self._close_env()
        if self._rollout is not None:
            self._rollout.close()  # a later train() starts a new worker
        if self._pool is not None:
            self._pool.close()  # a later train() starts new workers

    def _close_env(self) -> None:
        if self._env is not None:
            self._env.close()
        if self._rollout is not None:
            self._rollout.discard()  # a worker's environment is rebuilt on the next use
        self._env = None
        self._env_level = None
        self._obs = None
        if self._pool is not None:
            for i in range(self._pool.n_workers):
                self._pool.discard(i)
                self._env_w[i] = self._env_level_w[i] = self._obs_w[i] = None

    def train(self, callback: Callback | None = None) -> None:
        self._callback = callback
        self._stop = False
        try:
            while not self.finished and not self._stop:
                if not self._stage_started:
                    self._begin_stage()
                    continue
                plan = self._plan[self.stage_index]
                reason = self._stage_end_reason(plan)
                if reason is not None:
                    self._end_stage(reason)
                    continue
                if self._pool is not None:
                    self._step_round(plan)
                else:
                    self._step_once(plan)
        finally:
            self._callback = None

    # ------------------------------------------------------------------ stage logic
    def _stage_end_reason(self, plan: StagePlan) -> str | None:
        if self.stage_step >= plan.steps:
            return "budget"
        if (
            self.config.wall_budget_s is not None
            and self._train_wall_s >= self.config.wall_budget_s
        ):
            return "wall"
        if plan.wall_s is not None and self.stage_timeline[-1]["wall_s"] >= plan.wall_s:
            return "wall"
        if self._plateau.fired(self.stage_step, plan.steps):
            return "plateau"
        return None

    def _begin_stage(self) -> None:
        i = self.stage_index
        plan = self._plan[i]
        prev_level = self._plan[i - 1].level if i > 0 else None
        if prev_level is not None and prev_level != plan.level:
            if self._keeps_prior_buffer():
                self._keep_prior_buffer(prev_level, plan.level)
            self.buffer.clear()
        self._prepare_stage_counters(plan)
        self._configure_stage(plan)
        self._plateau.reset()
        self.stage_step = 0
        self._stage_started = True
        self.stage_timeline.append(
            {
                "stage": i,
                "kind": plan.kind,
                "level": plan.level,
                "start_step": self.global_step,
                "end_step": None,
                "wall_s": 0.0,
                "lattice_updates": 0,
                "end_reason": None,
            }
        )
        self._emit(StageEvent(self.global_step, i, plan.kind, plan.level, "stage_start"))

    def _keep_prior_buffer(self, prev_level: int, level: int) -> None:
        """Copy the buffer's transitions (of ``prev_level``) into ``prior_buffer``, a buffer
        holding exactly them with its own sampling generator (seeded from ``sac.seed`` and
        ``level``); an empty buffer keeps none."""
        n = self.buffer.size
        if n == 0:
            self.prior_buffer, self.prior_level = None, None
            return
        old = self.buffer
        prior = ReplayBuffer(
            old.obs_shape, old.action_dim, n, seed=self.config.sac.seed + 3 + 1000 * level
        )
        prior.add_batch(old.obs[:n], old.actions[:n], old.rewards[:n], old.next_obs[:n],
                        old.terminated[:n])
        self.prior_buffer, self.prior_level = prior, int(prev_level)

    def _prepare_stage_counters(self, plan: StagePlan) -> None:
        """Warm-up thresholds (buffer sizes) of a starting stage."""
        sac = self.config.sac
        empty = self.buffer.size == 0
        first = self.stage_index == 0
        warmup = sac.learning_starts if first else min(sac.learning_starts, sac.batch_size)
        self._update_after = max(1, warmup) if empty else 1
        self._random_until = sac.learning_starts if (empty and first) else 0

    def _end_stage(self, reason: str) -> None:
        i = self.stage_index
        plan = self._plan[i]
        if self._updates_owed:  # pool: the stage's last transitions get their updates
            t0 = time.perf_counter()
            self._pay_owed_updates(plan)
            dt = time.perf_counter() - t0
            self._train_wall_s += dt
            self.stage_timeline[-1]["wall_s"] += dt
        entry = self.stage_timeline[-1]
        entry["end_step"] = self.global_step
        entry["end_reason"] = reason
        note = self._stage_end_note(plan)
        shown = reason if note is None else f"{reason}; {note}"
        self._emit(StageEvent(self.global_step, i, plan.kind, plan.level, "stage_end", shown))
        if (
            reason == "wall"
            and self.config.wall_budget_s is not None
            and self._train_wall_s >= self.config.wall_budget_s
        ):
            self.stage_index = len(self._plan)  # the total budget is spent: no further stage
        else:
            self.stage_index += 1
        self.stage_step = 0
        self._stage_started = False
        if self.finished or self._plan[self.stage_index].level != plan.level:
            self._obs = None  # the running episode is abandoned at a resolution change
            self._close_env()
        if self._ckpt_fn is not None:
            self._ckpt_fn(self, "stage_end")

    def _ensure_env(self, level: int) -> gym.Env | RemoteEnv:
        if self._env is None or self._env_level != level:
            self._close_env()
            if self._rollout is not None:
                self._env = self._rollout.make(level)
            else:
                self._env = self.env_factories[level]()
            check_same_spaces(self._env, self.layout, self.action_dim, level)
            self._env_level = level
        return self._env

    def _updates_due(self, in_flight: int) -> bool:
        """Whether a round of updates is due after this step; ``in_flight`` = 1 when the step's
        transition is still being simulated (async rollout) and not in the buffer yet."""
        size = self.buffer.size + in_flight
        step = self.global_step + in_flight
        return (self.buffer.size >= 1 and size >= self._update_after
                and step % self.config.sac.train_freq == 0)

    def _gradient_steps(self, plan: StagePlan) -> int:
        """Updates per round now (``sac.gradient_steps``; subclasses may change it per stage)."""
        return self.config.sac.gradient_steps

    def _update_round(self, plan: StagePlan) -> dict[str, float]:
        kwargs = self._update_kwargs(plan)
        metrics: dict[str, float] = {}
        for _ in range(self._gradient_steps(plan)):
            metrics = self._update_once(plan, kwargs)
        self._last_metrics = metrics
        return metrics

    def _lost_step(self, t0: float) -> None:
        """The worker died or hung during this step (async rollout): it has been restarted;
        the partial episode is dropped and counted, the step is not."""
        self.dropped_episodes += 1
        self._obs = None
        self._env = None
        self._env_level = None
        dt = time.perf_counter() - t0
        self._train_wall_s += dt
        self.stage_timeline[-1]["wall_s"] += dt

    def _diverged_step(self, next_flat: np.ndarray, reward: float,
                       copy: int | None = None) -> tuple[bool, np.ndarray, float]:
        """The simulation diverged in this step (``info["diverged"]``): the episode ends
        (stored as terminal, so the transition is never bootstrapped from the broken state),
        non-finite entries of the stored observation and reward become 0, the environment (of
        a pool: that copy's) is rebuilt for the next episode, and ``diverged_episodes`` counts
        it."""
        self.diverged_episodes += 1
        if copy is None:
            self._close_env()  # the next reset builds a fresh environment
        else:
            self._pool.discard(copy)
            self._env_w[copy] = self._env_level_w[copy] = None
        next_flat = np.nan_to_num(next_flat, nan=0.0, posinf=0.0, neginf=0.0)
        return True, next_flat, reward if np.isfinite(reward) else 0.0

    def _step_once(self, plan: StagePlan) -> None:
        t0 = time.perf_counter()
        entry = self.stage_timeline[-1]
        env = self._ensure_env(plan.level)
        if self._obs is None:
            try:
                obs, info = env.reset(seed=int(self.rng.integers(2**31 - 1)))
            except WorkerLost:
                self._lost_step(t0)
                return
            lat = int(info.get("lattice_updates", 0))
            self.lattice_updates_total += lat
            entry["lattice_updates"] += lat
            self._obs = self.layout.flatten(obs)
            self._ep_return, self._ep_len = 0.0, 0
        if self.buffer.size < self._random_until:
            action = self.rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)
        else:
            action = self.learner.act(self._obs, deterministic=False).astype(np.float32)
        metrics: dict[str, float] = {}
        overlap = self._rollout is not None
        if overlap:  # the worker simulates while the learner updates on the data so far
            env.step_send(action)
            if self._updates_due(in_flight=1):
                metrics = self._update_round(plan)
            try:
                next_obs, reward, terminated, truncated, info = env.step_recv()
            except WorkerLost:
                self._lost_step(t0)
                return
        else:
            next_obs, reward, terminated, truncated, info = env.step(action)
        next_flat = self.layout.flatten(next_obs)
        reward = float(reward)
        obs_t = self._obs  # a divergence closes the environment (and forgets the episode)
        if info.get("diverged"):
            terminated, next_flat, reward = self._diverged_step(next_flat, reward)
        self.buffer.add(obs_t, action, reward, next_flat, bool(terminated))
        self.global_step += 1
        self.stage_step += 1
        lat = int(info.get("lattice_updates", 0))
        self.lattice_updates_total += lat
        entry["lattice_updates"] += lat
        if not overlap and self._updates_due(in_flight=0):
            metrics = self._update_round(plan)
        if overlap:
            metrics = dict(metrics)
            if metrics:  # the step's action came from the weights before this round of updates
                metrics["rollout/policy_lag_updates"] = float(self.config.sac.gradient_steps)
            restarts = self._rollout.restarts
            if restarts != self._restarts_before:
                metrics["rollout/worker_restarts"] = float(restarts)
                metrics["rollout/dropped_episodes"] = float(self.dropped_episodes)
                self._restarts_before = restarts
        self._ep_return += reward
        self._ep_len += 1
        dt = time.perf_counter() - t0
        self._train_wall_s += dt
        entry["wall_s"] += dt
        i = self.stage_index
        self._emit(
            StepEvent(
                self.global_step,
                i,
                plan.kind,
                plan.level,
                reward,
                bool(terminated),
                bool(truncated),
                info,
                metrics,
            )
        )
        if terminated or truncated:
            self._emit(
                EpisodeEvent(
                    self.global_step,
                    i,
                    plan.kind,
                    plan.level,
                    self._ep_return,
                    self._ep_len,
                    bool(terminated),
                )
            )
            self._plateau.add(self._ep_return)
            self._obs = None
        else:
            self._obs = next_flat
        if (
            self._ckpt_fn is not None
            and self._ckpt_every is not None
            and self.global_step % self._ckpt_every == 0
        ):
            self._ckpt_fn(self, "periodic")

    # ------------------------------------------------------------------ pool rounds
    def _copy_env(self, i: int, level: int):
        """Handle of pool copy ``i`` at ``level``; its spaces are checked when it is built."""
        if self._env_w[i] is None or self._env_level_w[i] != level:
            h = self._pool.env(i, level)
            check_same_spaces(h, self.layout, self.action_dim, level)
            self._env_w[i], self._env_level_w[i] = h, level
        return self._env_w[i]

    def _drop_copy(self, i: int) -> None:
        """Copy ``i``'s worker was lost (and restarted): its partial episode is dropped."""
        self.dropped_episodes += 1
        self._obs_w[i] = None
        self._env_w[i] = self._env_level_w[i] = None

    def _pay_owed_updates(self, plan: StagePlan) -> dict[str, float]:
        metrics: dict[str, float] = {}
        while self._updates_owed:
            metrics = self._update_round(plan)
            self._updates_owed -= 1
        return metrics

    def _step_round(self, plan: StagePlan) -> None:
        """One round of a pool: an action to each copy the stage still needs, the owed updates
        while they simulate, then their transitions (see the module docstring)."""
        t0 = time.perf_counter()
        entry = self.stage_timeline[-1]
        pool = self._pool
        k = min(pool.n_workers, plan.steps - self.stage_step)
        handles: dict[int, Any] = {}
        for i in range(k):
            try:
                h = self._copy_env(i, plan.level)
                if self._obs_w[i] is None:
                    obs, info = h.reset(seed=int(self.rng.integers(2**31 - 1)))
                    lat = int(info.get("lattice_updates", 0))
                    self.lattice_updates_total += lat
                    entry["lattice_updates"] += lat
                    self._obs_w[i] = self.layout.flatten(obs)
                    self._ep_w[i] = [0.0, 0]
                handles[i] = h
            except WorkerLost:
                self._drop_copy(i)
        active = list(handles)
        n_random = min(len(active), max(0, self._random_until - self.buffer.size))
        actions = np.empty((len(active), self.action_dim), dtype=np.float32)
        if n_random:
            actions[:n_random] = self.rng.uniform(-1.0, 1.0, (n_random, self.action_dim))
        if n_random < len(active):  # one forward pass for every copy
            batch = np.stack([self._obs_w[i] for i in active[n_random:]])
            actions[n_random:] = self.learner.act(batch, deterministic=False)
        sent: list[tuple[int, int]] = []
        for j, i in enumerate(active):
            try:
                handles[i].step_send(actions[j])
                sent.append((j, i))
            except WorkerLost:
                self._drop_copy(i)
        lag = self._updates_owed * self.config.sac.gradient_steps
        metrics = self._pay_owed_updates(plan)  # while the copies simulate
        if metrics:
            metrics = dict(metrics)
            metrics["rollout/policy_lag_updates"] = float(lag)
        events: list[Event] = []
        i_stage = self.stage_index
        step_before = self.global_step
        for j, i in sent:
            try:
                next_obs, reward, terminated, truncated, info = handles[i].step_recv()
            except WorkerLost:
                self._drop_copy(i)
                continue
            next_flat = self.layout.flatten(next_obs)
            reward = float(reward)
            obs_t = self._obs_w[i]
            if info.get("diverged"):
                terminated, next_flat, reward = self._diverged_step(next_flat, reward, copy=i)
            self.buffer.add(obs_t, actions[j], reward, next_flat, bool(terminated))
            self.global_step += 1
            self.stage_step += 1
            lat = int(info.get("lattice_updates", 0))
            self.lattice_updates_total += lat
            entry["lattice_updates"] += lat
            if self._updates_due(in_flight=0):
                self._updates_owed += 1
            ep = self._ep_w[i]
            ep[0] += reward
            ep[1] += 1
            events.append(StepEvent(self.global_step, i_stage, plan.kind, plan.level, reward,
                                    bool(terminated), bool(truncated), info, {}))
            if terminated or truncated:
                events.append(EpisodeEvent(self.global_step, i_stage, plan.kind, plan.level,
                                           ep[0], int(ep[1]), bool(terminated)))
                self._plateau.add(ep[0])
                self._obs_w[i] = None
            else:
                self._obs_w[i] = next_flat
        restarts = pool.restarts
        if restarts != self._restarts_before:
            metrics = dict(metrics)
            metrics["rollout/worker_restarts"] = float(restarts)
            metrics["rollout/dropped_episodes"] = float(self.dropped_episodes)
            self._restarts_before = restarts
        dt = time.perf_counter() - t0
        self._train_wall_s += dt
        entry["wall_s"] += dt
        steps = [e for e in events if isinstance(e, StepEvent)]
        if steps and metrics:
            steps[-1].metrics.update(metrics)
        for ev in events:
            self._emit(ev)
        every = self._ckpt_every
        if (self._ckpt_fn is not None and every is not None
                and self.global_step // every > step_before // every):
            self._ckpt_fn(self, "periodic")

    def _emit(self, event: Event) -> None:
        if self._callback is not None and self._callback(event) is False:
            self._stop = True

    # ------------------------------------------------------------------ checkpoints
    def _manifest(self) -> dict[str, Any]:
        _, buffer_scalars = buffer_arrays(self.buffer.state_dict())
        return {
            "method": self.name,
            "api_version": API_VERSION,
            "config": self.config.to_dict(),
            "init_kwargs": self._init_kwargs(),
            "layout": {"proprio_dim": self.layout.proprio_dim, "task_dim": self.layout.task_dim},
            "action_dim": self.action_dim,
            "n_levels": len(self.env_factories),
            "counters": {
                "global_step": self.global_step,
                "stage_index": self.stage_index,
                "stage_step": self.stage_step,
                "lattice_updates_total": self.lattice_updates_total,
                "train_wall_s": self._train_wall_s,
                "stage_started": self._stage_started,
                "update_after": self._update_after,
                "random_until": self._random_until,
                "dropped_episodes": self.dropped_episodes,
                "diverged_episodes": self.diverged_episodes,
                "updates_owed": self._updates_owed,
            },
            "stage_plan": [asdict(p) for p in self._plan],
            "stage_timeline": self.stage_timeline,
            "plateau": self._plateau.state_dict(),
            "rng": rng_state_to_json(self.rng),
            "buffer": buffer_scalars,
            **self._prior_manifest(),
        }

    def _prior_manifest(self) -> dict[str, Any]:
        """The prior buffer's scalars and level for the manifest (nothing when there is none)."""
        if self.prior_buffer is None:
            return {}
        _, scalars = buffer_arrays(self.prior_buffer.state_dict())
        return {"prior_buffer": {**scalars, "level": self.prior_level}}

    def save(self, directory: str | Path) -> Path:
        arrays, _ = buffer_arrays(self.buffer.state_dict())
        groups = {"buffer": arrays}
        if self.prior_buffer is not None:
            groups["prior_buffer"] = buffer_arrays(self.prior_buffer.state_dict())[0]
        tensors = {
            "learner": self.learner.state_dict(),
            "torch_rng": {"cpu": torch.get_rng_state()},
        }
        return write_checkpoint(directory, self._manifest(), tensors, groups)

    @classmethod
    def load(cls, directory: str | Path, env_factories: Sequence[EnvFactory]) -> StagedSACTrainer:
        manifest = read_manifest(directory)
        if manifest.get("method") not in cls._method_names:
            raise ValueError(
                f"checkpoint holds method {manifest.get('method')!r},"
                f" not one of {cls._method_names}"
            )
        if int(manifest.get("n_levels", -1)) != len(env_factories):
            raise ValueError(
                f"checkpoint was trained on {manifest.get('n_levels')} levels,"
                f" got {len(env_factories)} env factories"
            )
        config = MethodConfig.from_dict(manifest["config"])
        method = cls(env_factories, config, **manifest.get("init_kwargs", {}))
        method._restore(directory, manifest)
        return method

    def _restore(self, directory: str | Path, manifest: dict[str, Any]) -> None:
        layout = manifest["layout"]
        if (layout["proprio_dim"], layout["task_dim"]) != (
            self.layout.proprio_dim,
            self.layout.task_dim,
        ):
            raise ValueError(
                f"checkpoint observation layout {layout} differs from the envs' {self.layout}"
            )
        self.learner.load_state_dict(read_tensors(directory, "learner"))
        torch.set_rng_state(read_tensors(directory, "torch_rng")["cpu"])
        buf = dict(manifest["buffer"])
        buf.update(read_arrays(directory, "buffer"))
        self.buffer.load_state_dict(buf)
        prior = manifest.get("prior_buffer")
        if prior is None:
            self.prior_buffer, self.prior_level = None, None
        else:
            prior = dict(prior)
            level = prior.pop("level")
            prior.update(read_arrays(directory, "prior_buffer"))
            self.prior_buffer = ReplayBuffer(
                tuple(prior["obs_shape"]), int(prior["action_dim"]), int(prior["capacity"])
            )
            self.prior_buffer.load_state_dict(prior)
            self.prior_level = None if level is None else int(level)
        c = manifest["counters"]
        self.global_step = int(c["global_step"])
        self.stage_index = int(c["stage_index"])
        self.stage_step = int(c["stage_step"])
        self.lattice_updates_total = int(c["lattice_updates_total"])
        self._train_wall_s = float(c["train_wall_s"])
        self._stage_started = bool(c["stage_started"])
        self._update_after = int(c["update_after"])
        self._random_until = int(c["random_until"])
        self.dropped_episodes = int(c.get("dropped_episodes", 0))
        self.diverged_episodes = int(c.get("diverged_episodes", 0))
        self._updates_owed = int(c.get("updates_owed", 0))
        self.stage_timeline = list(manifest["stage_timeline"])
        self._plateau.load_state_dict(manifest["plateau"])
        self.rng = rng_from_json(manifest["rng"])
        if self._stage_started and not self.finished:
            self._configure_stage(self._plan[self.stage_index])
        self._obs = None


def with_walls(plan: list[StagePlan], config: MethodConfig) -> list[StagePlan]:
    """``plan`` with each stage's wall budget ``stage_wall_fractions[i] * wall_budget_s`` (as
    is when the config sets no per-stage fractions, or a wrong number of them)."""
    if config.stage_wall_fractions is None or config.wall_budget_s is None:
        return plan
    if len(config.stage_wall_fractions) != len(plan):
        return plan  # reported by StagedSACTrainer.__init__
    return [
        StagePlan(p.kind, p.level, p.steps, f * config.wall_budget_s)
        for p, f in zip(plan, config.stage_wall_fractions, strict=True)
    ]


def check_spaces(env: gym.Env) -> tuple[ObsLayout, int]:
    """The observation layout and the action size of ``env``; raises ValueError unless the
    observation follows the windowed Dict convention and the action space is [-1, 1]^A."""
    layout = ObsLayout.from_space(env.observation_space)
    act = env.action_space
    if not isinstance(act, spaces.Box) or len(act.shape) != 1:
        raise ValueError(f"action space must be a 1-D Box, got {act!r}")
    if not (np.allclose(act.low, -1.0) and np.allclose(act.high, 1.0)):
        raise ValueError(
            f"action space must be [-1, 1]^A (the learner's squashed range), got {act!r}"
        )
    return layout, int(act.shape[0])


def check_same_spaces(env: gym.Env, layout: ObsLayout, action_dim: int, level: int) -> None:
    """Raise ValueError unless ``env`` (of ladder level ``level``) has the given spaces."""
    lay, a = check_spaces(env)
    if lay != layout or a != action_dim:
        raise ValueError(
            f"env factory {level} gives observation layout {lay} and action dim {a}; "
            f"level 0 gave {layout} and {action_dim} (every level must share the spaces)"
        )
