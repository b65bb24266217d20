"""Cost of one control step of the jet env at each level of a ladder (``mlprl bench env --env jfc``).

Per level: a fresh env, reset, ``WARMUP_STEPS`` untimed control steps (numba compilation and the
jet's start-up), then ``repeats`` timed control steps with a fixed action (jet at full speed,
deflected by half its range, so that the box turns and its mask moves every LBM step). Reported:
median wall seconds per control step, LBM steps and lattice-node updates per control step, the
derived MLUPS (million lattice updates per second, including the coupling overhead), and the
ratios of consecutive levels' median times and lattice updates (expected near 8: 4x cells,
2x steps).
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

WARMUP_STEPS = 2
"""Untimed control steps per level before timing."""
BENCH_ACTION = (0.5, 1.0)
"""Action held during the benchmark (half deflection, full jet speed)."""


def run_env_bench(ladder: str = "cpu", device: str = "cpu", repeats: int = 5) -> dict:
    """Time the jet env on every level of ``ladder``; returns a JSON-serialisable dict."""
    import numba

    from mlprl.envs.jfc.env import JetFlowControlEnv
    from mlprl.envs.jfc.ladders import LADDERS

    if ladder not in LADDERS:
        raise ValueError(f"ladder must be one of {sorted(LADDERS)}, got {ladder!r}")
    if int(repeats) < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    result: dict = {}
    medians: list[float] = []
    updates: list[int] = []
    action = np.array(BENCH_ACTION, dtype=np.float32)
    for level, grid in enumerate(LADDERS[ladder]):
        env = JetFlowControlEnv(grid=grid, sim_device=device)
        env.reset(seed=0, options={"goal": 0.0})
        for _ in range(WARMUP_STEPS):
            env.step(action)
        times = []
        lattice_updates = 0
        for _ in range(int(repeats)):
            t0 = time.perf_counter()
            _, _, terminated, _, info = env.step(action)
            times.append(time.perf_counter() - t0)
            lattice_updates = int(info["lattice_updates"])
            if terminated:
                env.reset(seed=0, options={"goal": 0.0})
        median = statistics.median(times)
        medians.append(median)
        updates.append(lattice_updates)
        result[f"level{level}"] = {
            "grid": f"{grid[0]}x{grid[1]}",
            "seconds_per_control_step": median,
            "lbm_steps_per_control_step": env.lbm_steps_per_control_step,
            "lattice_updates_per_control_step": lattice_updates,
            "mlups": lattice_updates / median / 1e6,
        }
        env.close()
    for k in range(1, len(medians)):
        result[f"time_ratio_level{k}_over_level{k - 1}"] = medians[k] / medians[k - 1]
        result[f"updates_ratio_level{k}_over_level{k - 1}"] = updates[k] / updates[k - 1]
    result["ladder"] = ladder
    result["device"] = device
    result["repeats"] = int(repeats)
    result["numba_threads"] = numba.get_num_threads()
    result["cpu_count"] = os.cpu_count()
    result["machine"] = platform.processor() or platform.machine()
    return result
