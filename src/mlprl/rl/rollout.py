"""Where a training loop's environment runs: in the learner's process, or in a worker process
beside it so that simulation and gradient updates overlap.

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


@dataclass(frozen=True)
class RolloutConfig:
    """Where the training environment runs (``devices`` section of a run config)."""

    mode: Literal["serial", "async"] = "serial"
    """``serial``: the environment steps in the learner's process, between updates; ``async``:
    in a worker process, overlapped with the updates (same update-to-data ratio)."""
    sim_threads: int = 1
    """Threads of the worker's simulation kernels (numba). Allowed: >= 1."""
    learner_threads: int = 1
    """torch threads of the learner (pinning reserves this many cores for it). Allowed: >= 1."""
    pin_threads: bool = True
    """Async only: pin the learner and the worker to disjoint cores when there are enough."""
    worker_timeout_s: float = 600.0
    """Async only: a worker that answers no call for this long is taken as hung, killed and
    restarted. Allowed: > 0."""

    def __post_init__(self) -> None:
        require(self.mode in ("serial", "async"), "RolloutConfig.mode", "serial or async", self.mode)
        require(self.sim_threads >= 1, "RolloutConfig.sim_threads", ">= 1", self.sim_threads)
        require(self.learner_threads >= 1, "RolloutConfig.learner_threads", ">= 1",
                self.learner_threads)
        require(self.worker_timeout_s > 0, "RolloutConfig.worker_timeout_s", "> 0",
                self.worker_timeout_s)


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
    cpus = list(cpus)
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

    def __init__(self, env_factories: Sequence[Callable[[], Any]], config: RolloutConfig) -> None:
        self.config = config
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

    # ------------------------------------------------------------------ worker life
    def _start(self) -> None:
        learner_cpus, worker_cpus = (None, None)
        if self.config.pin_threads:
            learner_cpus, worker_cpus = core_split(self.config.learner_threads,
                                                   self.config.sim_threads)
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, name="mlprl-env-worker", daemon=True,
                           args=(child, self._payload, self.config.sim_threads, worker_cpus))
        proc.start()
        child.close()
        self._proc, self._conn, self._level = proc, parent, None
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
        deadline = time.monotonic() + self.config.worker_timeout_s
        while True:
            try:
                if self._conn.poll(0.5):
                    reply = self._conn.recv()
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


class RemoteEnv:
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

    def step(self, action):
        self.step_send(action)
        return self.step_recv()

    def close(self) -> None:
        """Nothing to do: the worker (and its environment) belongs to the rollout."""

    @property
    def unwrapped(self) -> RemoteEnv:
        return self
