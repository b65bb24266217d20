"""Environment steps per second of a rollout backend for several worker counts
(``mlprl bench rollout``).

For each worker count N, a pool of N environment copies (:func:`mlprl.rl.rollout_pool.make_pool`,
the pools training uses) is started once; each copy resets and takes ``WARMUP_STEPS`` untimed
steps (worker start-up and the kernels' compilation or cache load). Then the worker counts
alternate sample by sample over ``rounds`` samples, so that other load on the machine hits
every count alike: a sample sends one action to every copy and collects the N transitions,
``steps`` times over (an episode that ends is reset inside the timed span, as in training).
Actions are uniform random in the action space: the policy's forward pass is not timed, only
the simulation and the transport of actions and transitions. The figure per count is the
median over samples of ``N * steps / seconds``, every copy's steps counted.

``batch`` (``--batch N``) times the batched jet environment instead (N copies in one kernel
call, in this process), through ``mlprl.bench.rollout_batched.batched_env_steps_per_s``, when
that module is installed; the worker counts are then the numba threads of that one environment,
each sample ``BATCH_SAMPLE_S`` seconds of stepping.
"""

from __future__ import annotations

import functools
import os
import statistics
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

ENVS = ("jfc", "toy")
BACKENDS = ("serial", "subprocess", "ray")
DEVICES = ("cpu", "cuda")
WARMUP_STEPS = 2
"""Untimed steps of every copy before the samples."""
BATCH_SAMPLE_S = 2.0
"""``--batch``: seconds of stepping per sample (after the batched env's own warm-up)."""
MAX_EPISODE_STEPS = 400
"""Truncation horizon of the benchmarked environments (control steps)."""


def make_bench_env(env: str, ladder: str, level: int, device: str):
    """One environment of the benchmark (module level, so that worker processes can build it)."""
    import gymnasium as gym

    if env == "jfc":
        from mlprl.envs.jfc.env import JetFlowControlEnv

        base = JetFlowControlEnv(ladder=ladder, level=level, sim_device=device)
    else:
        from mlprl.envs.toy import make_toy_ladder

        return make_toy_ladder(ladder, max_episode_steps=MAX_EPISODE_STEPS)[level]()
    return gym.wrappers.TimeLimit(base, max_episode_steps=MAX_EPISODE_STEPS)


def _levels(env: str, ladder: str) -> int:
    if env == "jfc":
        from mlprl.envs.jfc.ladders import LADDERS

        if ladder not in LADDERS:
            raise ValueError(f"--ladder must be one of {sorted(LADDERS)} for jfc, got {ladder!r}")
        return len(LADDERS[ladder])
    from mlprl.envs.toy import TOY_LADDERS

    if ladder not in TOY_LADDERS:
        raise ValueError(f"--ladder must be one of {sorted(TOY_LADDERS)} for toy, got {ladder!r}")
    return len(TOY_LADDERS[ladder])


def machine_probe() -> dict[str, Any]:
    """The project's machine description plus the last-level cache and the vector instruction
    set (``/sys`` and ``/proc/cpuinfo``; None where not readable)."""
    from mlprl.experiments.machine import machine_info

    info = machine_info()
    llc, level = None, -1
    root = "/sys/devices/system/cpu/cpu0/cache"
    try:
        for name in sorted(os.listdir(root)):
            if not name.startswith("index"):
                continue
            with open(f"{root}/{name}/level") as fh:
                lv = int(fh.read())
            with open(f"{root}/{name}/size") as fh:
                size = fh.read().strip()
            if lv > level:
                llc, level = f"L{lv} {size}", lv
    except (OSError, ValueError):
        pass
    isa = None
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    isa = ("AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags
                           else "AVX" if "avx" in flags else "SSE")
                    break
    except OSError:
        pass
    info["llc"] = llc
    info["isa"] = isa
    return info


def parse_workers(text: str) -> list[int]:
    """``"1,2"`` -> ``[1, 2]``; ValueError naming ``--workers`` unless 1..1024, distinct."""
    try:
        counts = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        counts = []
    if not counts or any(not 1 <= c <= 1024 for c in counts) or len(set(counts)) != len(counts):
        raise ValueError(f"--workers must be distinct worker counts in 1..1024 separated by "
                         f"commas (e.g. 1,2), got {text!r}")
    return counts


def _worker_cpus(pool, i: int) -> list[int] | None:
    """The cores worker ``i`` of a subprocess pool may run on (None: not a worker process, or
    not readable on this platform)."""
    pid = pool.worker_pid(i)
    if pid is None or not hasattr(os, "sched_getaffinity"):
        return None
    try:
        return sorted(os.sched_getaffinity(pid))
    except OSError:  # pragma: no cover - the worker is gone
        return None


def _sample(pool, handles: list, steps: int, rng: np.random.Generator) -> float:
    """Steps per second of one sample: ``steps`` rounds over every copy."""
    space = handles[0].action_space
    n = len(handles)
    t0 = time.perf_counter()
    for _ in range(steps):
        acts = rng.uniform(space.low, space.high, (n, *space.shape)).astype(np.float32)
        for h, a in zip(handles, acts, strict=True):
            h.step_send(a)
        for h in handles:
            _, _, terminated, truncated, _ = h.step_recv()
            if terminated or truncated:
                h.reset(seed=int(rng.integers(2**31 - 1)))
    return n * steps / (time.perf_counter() - t0)


def run_rollout_bench(env: str = "jfc", level: int = 2, backend: str = "subprocess",
                      workers: Sequence[int] = (1, 2), batch: int | None = None,
                      device: str = "cpu", ladder: str | None = None, steps: int = 4,
                      rounds: int = 5, sim_threads: int = 1, seed: int = 0,
                      pin_threads: bool = True) -> dict[str, Any]:
    """Run the benchmark (see the module docstring); returns a JSON-ready dict."""
    if env not in ENVS:
        raise ValueError(f"--env must be one of {list(ENVS)}, got {env!r}")
    if backend not in BACKENDS:
        raise ValueError(f"--backend must be one of {list(BACKENDS)}, got {backend!r}")
    if device not in DEVICES:
        raise ValueError(f"--device must be one of {list(DEVICES)}, got {device!r}")
    ladder = ladder or ("cpu" if env == "jfc" else "default")
    n_levels = _levels(env, ladder)
    if not 0 <= int(level) < n_levels:
        raise ValueError(f"--level must be in 0..{n_levels - 1} for the {env} ladder {ladder!r}, "
                         f"got {level}")
    workers = [int(w) for w in workers]
    if not workers or any(not 1 <= w <= 1024 for w in workers):
        raise ValueError(f"--workers must be worker counts in 1..1024, got {workers}")
    if steps < 1 or rounds < 1:
        raise ValueError(f"--steps and --rounds must be >= 1, got {steps} and {rounds}")
    result: dict[str, Any] = {
        "env": env, "ladder": ladder, "level": int(level), "backend": backend,
        "batch": batch, "device": device, "workers": workers, "steps_per_sample": int(steps),
        "rounds": int(rounds), "sim_threads": int(sim_threads), "actions": "uniform random",
        "pin_threads": bool(pin_threads),
    }
    if batch is not None:
        if env != "jfc":
            raise ValueError(f"--batch needs --env jfc (the batched jet environment), got {env!r}")
        if not 1 <= int(batch) <= 4096:
            raise ValueError(f"--batch must be in 1..4096, got {batch}")
        try:
            from mlprl.bench.rollout_batched import batched_env_steps_per_s
        except ImportError:
            raise ValueError("--batch needs the batched jet environment "
                             "(mlprl.bench.rollout_batched), which this installation lacks") from None
        result["backend"] = "batched (one process)"
        result["batch_workers_are"] = "numba threads of one batched environment in this process"
        samples = {w: [] for w in workers}
        for _ in range(int(rounds)):
            for w in workers:
                samples[w].append(float(batched_env_steps_per_s(
                    level=int(level), ladder=ladder, batch=int(batch), device=device,
                    seconds=BATCH_SAMPLE_S, threads=w, seed=seed)))
        result["env_steps_per_s"] = {str(w): statistics.median(samples[w]) for w in workers}
        result["samples"] = {str(w): samples[w] for w in workers}
        result["machine"] = machine_probe()
        return result
    from mlprl.rl.rollout import RolloutConfig
    from mlprl.rl.rollout_pool import make_pool

    factory = functools.partial(make_bench_env, env, ladder, int(level), device)
    pools, handles = {}, {}
    ray_started = False
    if backend == "ray":
        from mlprl.rl.rollout_ray import import_ray

        ray = import_ray()
        if not ray.is_initialized():
            # every count's actors stay alive through the samples; Ray's num_cpus are
            # scheduling units, so the instance offers one per actor (the cores stay the host's)
            ray.init(num_cpus=sum(workers) * int(sim_threads), include_dashboard=False,
                     log_to_driver=False, configure_logging=False)
            ray_started = True
    rng = np.random.default_rng(seed)
    samples: dict[int, list[float]] = {w: [] for w in workers}
    try:
        # every pool is placed before any starts: a started subprocess pool pins this process
        # to its learner cores, and a pool placed after that would see only those cores
        for w in workers:
            cfg = RolloutConfig(mode=backend, workers=w, sim_threads=sim_threads,
                                worker_timeout_s=600.0, pin_threads=pin_threads)
            pools[w] = make_pool([factory], cfg)
        cpus_of: dict[str, list] = {}
        for w in workers:
            handles[w] = [pools[w].env(i, 0) for i in range(w)]
            cpus_of[str(w)] = [_worker_cpus(pools[w], i) for i in range(w)]
            for h in handles[w]:
                h.reset(seed=int(rng.integers(2**31 - 1)))
            _sample(pools[w], handles[w], WARMUP_STEPS, rng)
        for _ in range(int(rounds)):
            for w in workers:
                samples[w].append(_sample(pools[w], handles[w], int(steps), rng))
    finally:
        for p in pools.values():
            p.close()
        if ray_started:
            ray.shutdown()
    result["env_steps_per_s"] = {str(w): statistics.median(samples[w]) for w in workers}
    result["samples"] = {str(w): samples[w] for w in workers}
    result["worker_cpus"] = cpus_of
    base = result["env_steps_per_s"][str(workers[0])]
    result["speedup_over_first"] = {str(w): result["env_steps_per_s"][str(w)] / base
                                    for w in workers}
    result["load_average_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    result["machine"] = machine_probe()
    return result
