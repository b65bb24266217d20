"""Where a training loop's environment runs: in the learner's process, or in a worker process
beside it so that simulation and gradient updates overlap.

:class:`RolloutConfig` chooses the backend (``serial``, ``subprocess`` alias ``async``, ``ray``)
and the number of environment copies (``workers``). One copy in a worker process is the
:class:`AsyncRollout` below; several copies (or Ray) are an :class:`EnvPool`
(:mod:`mlprl.rl.rollout_pool`, :mod:`mlprl.rl.rollout_ray`), whose subprocess backend is N of
these workers.

:class:`RemoteEnv` is a stand-in for a Gymnasium environment that lives in a worker process
(:func:`_worker_main`). Besides the blocking ``reset`` / ``step`` of a Gymnasium environment it
has the split-phase pair ``step_send(action)`` / ``step_recv()``: the learner sends the action,
runs its gradient updates while the worker simulates, then collects the transition. The action
is chosen by the learner with its current weights when it is sent, so the worker always steps
with the latest policy; the transitions the updates see lag by the one step in flight (policy
lag: one update, logged as ``rollout/policy_lag_updates``).

:class:`AsyncRollout` owns the worker: it starts it on first use (``spawn``, so that neither
torch's nor numba's OpenMP pool is forked), pins the worker and the learner to disjoint cores
when the machine has enough of them, rebuilds the worker's environment when the level changes,
and restarts a worker that died or hung (:class:`WorkerLost` tells the training loop, which
drops the partial episode). The environment factories are sent with ``cloudpickle``; a factory
may offer ``remote_parts() -> (make, record)``: ``make`` is what the worker calls and
``record(kind, sim_s, info)`` is called in the learner's process after each worker reset or step
(the run's cost meter uses it to count simulation time and lattice updates).
"""

from __future__ import annotations

import abc
import contextlib
import multiprocessing as mp
import os
import signal
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from mlprl.errors import require

ROLLOUT_MODES = ("serial", "async", "subprocess", "ray")
"""Rollout backends; ``async`` is ``subprocess`` under its first name (with one worker: the
learner's updates overlap the worker's step)."""


@dataclass(frozen=True)
class RolloutConfig:
    """Where the training environments run (``devices`` section of a run config)."""

    mode: Literal["serial", "async", "subprocess", "ray"] = "serial"
    """``serial``: the environment(s) step in the learner's process, between updates;
    ``subprocess`` (alias ``async``): one worker process per environment copy, overlapped with
    the updates (same update-to-data ratio); ``ray``: one Ray actor per environment copy."""
    workers: int = 1
    """Environment copies stepped per round (each in its own worker with ``subprocess`` and
    ``ray``); a round of N steps is followed by N x UTD updates. Allowed: 1..1024."""
    sim_threads: int = 1
    """Threads of each worker's simulation kernels (numba). Allowed: >= 1."""
    learner_threads: int = 1
    """torch threads of the learner (pinning reserves this many cores for it). Allowed: >= 1."""
    pin_threads: bool = True
    """``subprocess`` only: pin the workers to disjoint cores (and the learner to others, when
    there are enough)."""
    worker_timeout_s: float = 600.0
    """``subprocess`` and ``ray``: a worker that answers no call for this long is taken as hung,
    killed and restarted. Allowed: > 0."""
    ray_address: str | None = None
    """``ray`` only: address of a running Ray cluster (``auto``, ``host:6379`` or
    ``ray://host:10001``); None starts a local Ray instance for the run."""
    ray_max_restarts: int = 10
    """``ray`` only: Ray's ``max_restarts`` of each environment actor (-1: no limit).
    Allowed: >= -1."""

    def __post_init__(self) -> None:
        require(self.mode in ROLLOUT_MODES, "RolloutConfig.mode",
                "serial, async, subprocess or ray", self.mode)
        require(1 <= self.workers <= 1024, "RolloutConfig.workers", "1..1024", self.workers)
        require(self.sim_threads >= 1, "RolloutConfig.sim_threads", ">= 1", self.sim_threads)
        require(self.learner_threads >= 1, "RolloutConfig.learner_threads", ">= 1",
                self.learner_threads)
        require(self.worker_timeout_s > 0, "RolloutConfig.worker_timeout_s", "> 0",
                self.worker_timeout_s)
        require(self.ray_max_restarts >= -1, "RolloutConfig.ray_max_restarts", ">= -1",
                self.ray_max_restarts)

    @property
    def single_worker(self) -> bool:
        """One worker process overlapped with the learner (today's ``async`` path)."""
        return self.mode in ("async", "subprocess") and self.workers == 1


class EnvPool(abc.ABC):
    """``n_workers`` environment copies of a ladder of factories, each reached through a handle
    with the calls of :class:`RemoteEnv` (backends: :mod:`mlprl.rl.rollout_pool`)."""

    n_workers: int
    overlaps: bool
    """Whether the copies simulate while the learner runs its updates."""

    @abc.abstractmethod
    def env(self, i: int, level: int):
        """Handle of copy ``i`` at ``level`` (built in its worker if it holds another level)."""

    @abc.abstractmethod
    def discard(self, i: int) -> None:
        """Forget copy ``i``'s environment: the next :meth:`env` builds a fresh one."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop every worker (a later :meth:`env` starts them again)."""

    @property
    @abc.abstractmethod
    def restarts(self) -> int:
        """Workers restarted after dying, hanging or failing, over all copies."""

    def worker_pid(self, i: int) -> int | None:
        """Process id of copy ``i``'s worker (None in-process or before its first call)."""
        return None


START_GRACE_S = 120.0
"""Seconds a new worker may take to start (spawn, imports) on top of ``worker_timeout_s``
before its first answer."""


class WorkerLost(RuntimeError):
    """The environment worker died or hung; it has been restarted, its episode is lost."""


def core_split(n_learner: int, n_worker: int, cpus: Sequence[int] | None = None):
    """Disjoint core sets ``(learner, worker)`` out of this process's allowed cores, or
    ``(None, None)`` when there are not enough cores for both."""
    if cpus is None:
        try:
            cpus = sorted(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            return None, None
    cpus = sorted(cpus)
    if len(cpus) < n_learner + n_worker:
        return None, None
    return set(cpus[:n_learner]), set(cpus[n_learner:n_learner + n_worker])


def _set_parent_death_signal() -> None:
    """Linux: the worker gets SIGKILL when the learner's process dies (e.g. is SIGKILLed)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:  # pragma: no cover - no libc
        pass


THREAD_ENV = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
"""Thread-pool sizes a worker is started with (``sim_threads`` each): a pool launched with more
threads than the worker uses keeps idle threads that spin-wait after every parallel region and
take the cores other workers simulate on."""


@contextlib.contextmanager
def _thread_env(threads: int):
    """``THREAD_ENV`` set to ``threads`` in this process's environment while a worker starts
    (a spawned process takes the environment at its start)."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: str(int(threads)) for k in THREAD_ENV})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_main(conn, payload: bytes, sim_threads: int, cpus: set[int] | None) -> None:
    """The worker process: builds environments from the pickled factories, answers calls."""
    _set_parent_death_signal()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the learner's to handle
    if cpus:
        os.sched_setaffinity(0, cpus)
    import cloudpickle

    try:
        import numba

        numba.set_num_threads(min(sim_threads, int(numba.config.NUMBA_NUM_THREADS)))
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    makers = cloudpickle.loads(payload)
    env = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        cmd = msg[0]
        try:
            if cmd == "make":
                if env is not None:
                    env.close()
                env = None
                env = makers[msg[1]]()
                conn.send(("ok", (env.observation_space, env.action_space, env.spec)))
            elif cmd == "reset":
                t0 = time.perf_counter()
                obs, info = env.reset(seed=msg[1], options=msg[2])
                conn.send(("ok", (obs, info, time.perf_counter() - t0)))
            elif cmd == "step":
                t0 = time.perf_counter()
                out = env.step(msg[1])
                conn.send(("ok", (out, time.perf_counter() - t0)))
            elif cmd == "pid":
                conn.send(("ok", os.getpid()))
            elif cmd == "close":
                break
            else:  # pragma: no cover - a programming error
                conn.send(("error", RuntimeError(f"unknown worker call {cmd!r}"), ""))
        except Exception as exc:  # noqa: BLE001 - sent back and re-raised in the learner
            tb = traceback.format_exc()
            try:
                conn.send(("error", exc, tb))
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                conn.send(("error", RuntimeError(f"{type(exc).__name__}: {exc}"), tb))
    if env is not None:
        env.close()
    conn.close()


class AsyncRollout:
    """One environment worker process for a ladder of environment factories."""

    def __init__(self, env_factories: Sequence[Callable[[], Any]], config: RolloutConfig,
                 worker_cpus: set[int] | None = None, pin_learner: bool = True) -> None:
        """``worker_cpus`` / ``pin_learner=False``: a pool of workers places them itself
        (:class:`mlprl.rl.rollout_pool.SubprocessPool`) instead of :func:`core_split`."""
        self.config = config
        self._worker_cpus = worker_cpus
        self._pin_learner = pin_learner
        makers, self._records = [], []
        for f in env_factories:
            parts = getattr(f, "remote_parts", None)
            make, record = parts() if callable(parts) else (f, None)
            makers.append(make)
            self._records.append(record)
        import cloudpickle

        self._payload = cloudpickle.dumps(makers)
        self._proc: mp.process.BaseProcess | None = None
        self._conn = None
        self._level: int | None = None
        self._spaces: Any = None
        self._saved_affinity: set[int] | None = None
        self.restarts = 0
        """Workers restarted after dying or hanging."""
        self._recent_losses: list[float] = []
        self._answered = False

    # ------------------------------------------------------------------ worker life
    def _start(self) -> None:
        learner_cpus, worker_cpus = (None, self._worker_cpus)
        if self.config.pin_threads and self._pin_learner:
            # a restarted worker: this process is already pinned to the learner's cores, so
            # the split is made from the cores it had before
            learner_cpus, worker_cpus = core_split(self.config.learner_threads,
                                                   self.config.sim_threads,
                                                   cpus=self._saved_affinity)
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, name="mlprl-env-worker", daemon=True,
                           args=(child, self._payload, self.config.sim_threads, worker_cpus))
        with _thread_env(self.config.sim_threads):
            proc.start()
        child.close()
        self._proc, self._conn, self._level = proc, parent, None
        self._answered = False
        if learner_cpus and self._saved_affinity is None:
            self._saved_affinity = set(os.sched_getaffinity(0))
            os.sched_setaffinity(0, learner_cpus)

    def _stop_worker(self, kill: bool) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        self._level = None
        if conn is not None:
            if not kill:
                try:
                    conn.send(("close",))
                except (OSError, BrokenPipeError):
                    pass
            conn.close()
        if proc is not None:
            if kill:
                proc.kill()
            proc.join(timeout=10)
            if proc.is_alive():  # pragma: no cover - a worker stuck in a kernel call
                proc.kill()
                proc.join(timeout=10)

    def close(self) -> None:
        """Stop the worker and give the learner its cores back."""
        self._stop_worker(kill=False)
        if self._saved_affinity is not None:
            os.sched_setaffinity(0, self._saved_affinity)
            self._saved_affinity = None

    @property
    def worker_pid(self) -> int | None:
        """Process id of the running worker (None before the first call)."""
        return None if self._proc is None else self._proc.pid

    # ------------------------------------------------------------------ calls
    def _send(self, msg: tuple) -> None:
        if self._proc is None:
            self._start()
        try:
            self._conn.send(msg)
        except (OSError, BrokenPipeError):
            self._lost("the worker's pipe closed")

    def _recv(self) -> Any:
        # a fresh worker's first answer also waits for its start-up (interpreter, imports)
        grace = 0.0 if self._answered else START_GRACE_S
        deadline = time.monotonic() + self.config.worker_timeout_s + grace
        while True:
            try:
                if self._conn.poll(0.5):
                    reply = self._conn.recv()
                    self._answered = True
                    break
            except (EOFError, OSError):
                self._lost("the worker's pipe closed")
            if not self._proc.is_alive():
                self._lost(f"the worker exited (code {self._proc.exitcode})")
            if time.monotonic() > deadline:
                self._lost(f"the worker did not answer within {self.config.worker_timeout_s:g} s")
        if reply[0] == "error":
            exc = reply[1]
            if reply[2]:
                exc.add_note(f"in the environment worker:\n{reply[2]}")
            raise exc
        return reply[1]

    def _lost(self, why: str):
        self._stop_worker(kill=True)
        self.restarts += 1
        now = time.monotonic()
        self._recent_losses = [t for t in self._recent_losses if now - t < 60.0] + [now]
        if len(self._recent_losses) > 5:
            raise RuntimeError(f"the environment worker was lost 6 times within a minute "
                               f"(last: {why}); giving up")
        warnings.warn(f"environment worker lost ({why}); a new one starts, its episode is "
                      f"dropped", RuntimeWarning, stacklevel=3)
        raise WorkerLost(why)

    def make(self, level: int) -> RemoteEnv:
        """The worker's environment at ``level`` (built there if it holds another)."""
        if self._proc is None or self._level != level:
            self._send(("make", level))
            self._spaces = self._recv()
            self._level = level
        return RemoteEnv(self, level, *self._spaces)

    def discard(self) -> None:
        """Forget the worker's environment: the next :meth:`make` builds a fresh one (after a
        diverged simulation, or when the training loop closes its environment)."""
        self._level = None

    def record(self, level: int, kind: str, sim_s: float, info: dict) -> None:
        rec = self._records[level]
        if rec is not None:
            rec(kind, sim_s, info)


class SplitPhaseEnv:
    """The split-phase step protocol of the rollout pools' environment handles: ``step_send``
    starts a step, ``step_recv`` waits for it; ``step`` is both, and the handle is its own
    ``unwrapped`` (the environment itself lives in a worker, an actor or the pool)."""

    def step(self, action):
        self.step_send(action)
        return self.step_recv()

    @property
    def unwrapped(self):
        return self


class RemoteEnv(SplitPhaseEnv):
    """The worker's environment at one level, seen from the learner's process (the subset of
    :class:`gymnasium.Env` the training loop uses, plus ``step_send``/``step_recv``)."""

    def __init__(self, rollout: AsyncRollout, level: int, observation_space, action_space, spec):
        self._rollout = rollout
        self.level = level
        self.observation_space = observation_space
        self.action_space = action_space
        self.spec = spec
        self._in_flight = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        r = self._rollout
        r.make(self.level)
        r._send(("reset", seed, options))
        obs, info, sim_s = r._recv()
        r.record(self.level, "reset", sim_s, info)
        return obs, info

    def step_send(self, action) -> None:
        """Start a step; the worker simulates while the caller goes on."""
        if self._in_flight:
            raise RuntimeError("step_send called twice without step_recv")
        self._rollout.make(self.level)  # a no-op unless the worker was restarted
        self._rollout._send(("step", action))
        self._in_flight = True

    def step_recv(self):
        """Wait for the step started by :meth:`step_send`: ``(obs, reward, terminated,
        truncated, info)``."""
        if not self._in_flight:
            raise RuntimeError("step_recv called without step_send")
        self._in_flight = False
        out, sim_s = self._rollout._recv()  # WorkerLost: the step never happened
        self._rollout.record(self.level, "step", sim_s, out[4])
        return out

    def close(self) -> None:
        """Nothing to do: the worker (and its environment) belongs to the rollout."""
