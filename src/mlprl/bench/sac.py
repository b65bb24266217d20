"""SAC gradient updates per second: mlprl's SAC against stable-baselines3's, same sizes, same run.

Sizes are the jet task's (docs/method.md): observation 20, action 2, batch 256, two hidden
layers of 256 ReLU units in actor and each of the two critics, learning rate 1e-3, automatic
entropy tuning, a replay buffer pre-filled with 10 000 random transitions. One "update" is what
each library does per gradient step: sample a batch from its buffer, temperature step, critic
step, actor step, Polyak averaging of the target critics. Both run with ``torch.set_num_threads``
= ``threads`` (restored afterwards), after a warm-up, and are timed alternately in short rounds so
that load from other processes on a shared machine hits both alike; the figure reported for
each is the median over rounds.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from mlprl.experiments.machine import cpu_model

OBS_DIM = 20
ACTION_DIM = 2
BATCH_SIZE = 256
HIDDEN = (256, 256)
PREFILL = 10_000
LEARNING_RATE = 1e-3


def _random_transitions(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.standard_normal((n, OBS_DIM)).astype(np.float32),
        "next_obs": rng.standard_normal((n, OBS_DIM)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, ACTION_DIM)).astype(np.float32),
        "rewards": rng.standard_normal(n).astype(np.float32),
        "terminated": (rng.uniform(size=n) < 0.01).astype(np.float32),
    }


def make_mlprl_step(seed: int = 0) -> Callable[[int], None]:
    """A function running ``k`` mlprl SAC updates (buffer sampling included)."""
    from mlprl.rl.buffer import ReplayBuffer
    from mlprl.rl.config import SACConfig
    from mlprl.rl.sac import SAC

    cfg = SACConfig(
        batch_size=BATCH_SIZE, learning_rate=LEARNING_RATE, hidden_sizes=HIDDEN, seed=seed
    )
    sac = SAC(OBS_DIM, ACTION_DIM, cfg)
    buffer = ReplayBuffer(OBS_DIM, ACTION_DIM, capacity=PREFILL, seed=seed)
    data = _random_transitions(PREFILL, seed)
    buffer.add_batch(
        data["obs"], data["actions"], data["rewards"], data["next_obs"], data["terminated"]
    )

    def step(k: int) -> None:
        for _ in range(k):
            sac.update(buffer.sample(BATCH_SIZE))

    return step


def make_sb3_step(seed: int = 0) -> Callable[[int], None]:
    """A function running ``k`` stable-baselines3 SAC updates (``SAC.train``, sampling included)."""
    try:
        import gymnasium as gym
        from stable_baselines3 import SAC as SB3SAC
        from stable_baselines3.common.logger import Logger
    except ImportError as exc:  # the benchmark extra is optional
        raise RuntimeError(
            "stable-baselines3 is not installed (pip install 'mlprl[bench]')"
        ) from exc

    class _SizesOnly(gym.Env):
        """An environment that only declares the jet task's space sizes (never stepped)."""

        observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    model = SB3SAC(
        "MlpPolicy",
        _SizesOnly(),
        learning_rate=LEARNING_RATE,
        buffer_size=PREFILL,
        batch_size=BATCH_SIZE,
        policy_kwargs={"net_arch": list(HIDDEN)},
        device="cpu",
        seed=seed,
    )
    # A logger with no outputs (what configure(folder=None, format_strings=[]) builds, without
    # the empty log folder it would create in the temporary directory on every run).
    model.set_logger(Logger(folder=None, output_formats=[]))
    data = _random_transitions(PREFILL, seed)
    rb = model.replay_buffer
    rb.observations[:, 0] = data["obs"]
    rb.next_observations[:, 0] = data["next_obs"]
    rb.actions[:, 0] = data["actions"]
    rb.rewards[:, 0] = data["rewards"]
    rb.dones[:, 0] = data["terminated"]
    rb.full = True
    rb.pos = 0

    def step(k: int) -> None:
        model.train(gradient_steps=k, batch_size=BATCH_SIZE)

    return step


def _rate(step: Callable[[int], None], seconds: float) -> tuple[float, float]:
    """Updates per wall second and per CPU second of this thread, over >= ``seconds`` of wall time.

    The CPU-time rate counts only the time the thread actually ran, so it is less sensitive to
    other processes competing for the cores (it still feels shared caches and memory bandwidth).
    """
    n, start, cpu_start = 0, time.perf_counter(), time.thread_time()
    while True:
        step(10)
        n += 10
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            cpu = max(time.thread_time() - cpu_start, 1e-9)
            return n / elapsed, n / cpu


def run_sac_bench(
    threads: int = 1, seconds: float = 5.0, rounds: int | None = None
) -> dict[str, Any]:
    """Time both implementations; ``seconds`` of timed updates each, split into ``rounds``
    alternating between the two (so that load from other processes hits both alike).

    ``rounds`` defaults to one round per second of ``seconds`` (at least 5): on a shared
    machine the load changes within seconds, and short alternating rounds with a median are
    far less sensitive to it than a few long ones (runs of 5 rounds of 4 s gave ratios from
    1.23 to 1.46 minutes apart).

    Returns a JSON-ready dict: ``mlprl_updates_per_s``, ``sb3_updates_per_s`` (medians over the
    rounds of wall-clock rates), ``ratio`` (mlprl / sb3), ``threads``, the same three per CPU
    second of the timing thread (``*_per_cpu_s``, ``ratio_cpu``), the 1-minute load average at
    the start (a value near or above the core count means the wall numbers are contended),
    and a description of the setting and machine.
    """
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    if not seconds > 0:
        raise ValueError(f"seconds must be > 0, got {seconds}")
    if rounds is None:
        rounds = max(5, round(seconds))
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        steps = {"mlprl": make_mlprl_step(), "sb3": make_sb3_step()}
        for step in steps.values():  # warm-up: allocator, first-call dispatch, Adam state
            step(20)
        wall: dict[str, list[float]] = {name: [] for name in steps}
        cpu: dict[str, list[float]] = {name: [] for name in steps}
        for _ in range(rounds):
            for name, step in steps.items():
                per_wall, per_cpu = _rate(step, seconds / rounds)
                wall[name].append(per_wall)
                cpu[name].append(per_cpu)
    finally:
        torch.set_num_threads(previous_threads)
    ours, sb3 = statistics.median(wall["mlprl"]), statistics.median(wall["sb3"])
    ours_cpu, sb3_cpu = statistics.median(cpu["mlprl"]), statistics.median(cpu["sb3"])
    return {
        "mlprl_updates_per_s": round(ours, 2),
        "sb3_updates_per_s": round(sb3, 2),
        "ratio": round(ours / sb3, 3),
        "threads": threads,
        "mlprl_updates_per_cpu_s": round(ours_cpu, 2),
        "sb3_updates_per_cpu_s": round(sb3_cpu, 2),
        "ratio_cpu": round(ours_cpu / sb3_cpu, 3),
        "load_average_1min": round(load, 2),
        "rounds": rounds,
        "seconds_per_impl": seconds,
        "setting": (
            f"obs {OBS_DIM}, action {ACTION_DIM}, batch {BATCH_SIZE}, hidden {list(HIDDEN)}, "
            f"buffer pre-filled with {PREFILL}"
        ),
        "torch": torch.__version__,
        "machine": f"{cpu_model()}, {os.cpu_count()} logical cores",
    }
