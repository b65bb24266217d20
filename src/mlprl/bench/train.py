"""Training throughput: control steps with their gradient updates per wall second, with the
environment in the learner's process (``serial``) and in worker processes beside it.

The run is plain SAC at one ladder level of a config (default ``configs/jfc-cpu.yaml``), one
update per control step (UTD 1, the config's batch and network sizes). Each sample trains a
fresh method for 64 random steps (not timed) and then ``steps`` timed control
steps; the modes alternate sample by sample so that other load on the machine hits both alike,
and the figure per mode is the median over samples. The ratio async / serial is the speed-up of
overlapping simulation with learning; on 2 cores the ideal is
``(t_sim + t_update) / max(t_sim, t_update)``, printed beside it from the serial samples' own
split of time.

Modes (``modes``, ``--modes``): ``serial``; ``async`` (one worker process beside the learner);
``subprocess:N`` (N worker processes, one transition each per round, the learner doing the
round's N updates while they simulate the next). A suffix ``@T`` gives that mode's learner
``T`` torch threads instead of ``threads``. Every mode keeps UTD 1: one update per transition.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

MODES = ("serial", "async")
"""The default modes."""
WARMUP_STEPS = 64
"""Untimed random-action steps that start each sample."""


def parse_mode(spec: str, threads: int) -> dict[str, Any]:
    """``"serial"``, ``"async"``, ``"subprocess:2"``, ``"async@2"`` -> rollout, workers and
    learner threads; ValueError naming ``--modes`` otherwise."""
    text, _, lt = spec.strip().partition("@")
    name, _, n = text.partition(":")
    try:
        workers = int(n) if n else 1
        learner = int(lt) if lt else int(threads)
    except ValueError:
        workers = learner = 0
    if (name not in ("serial", "async", "subprocess") or not 1 <= workers <= 64
            or not 1 <= learner <= 1024 or (name != "subprocess" and workers != 1)):
        raise ValueError(f"--modes entries must be serial, async or subprocess:N (N in 1..64), "
                         f"each optionally with @T learner threads, got {spec!r}")
    return {"rollout": name, "workers": workers, "learner_threads": learner}


def _config(config: str | Path, level: int, steps: int, mode: dict, threads: int, seed: int):
    from mlprl.experiments.config import load_config

    overrides = [
        "method=sac",
        f"seed={seed}",
        f"env.levels=[{level}]",
        f"devices.rollout={mode['rollout']}",
        f"devices.workers={mode['workers']}",
        f"devices.sim_threads={threads}",
        f"devices.learner_threads={mode['learner_threads']}",
        "sac.train_freq=1",
        "sac.gradient_steps=1",
    ]
    cfg = load_config(config, overrides)
    data = cfg.model_dump(mode="json")
    warm = WARMUP_STEPS  # random steps before the timed ones (batches sample with replacement)
    data["sac"]["learning_starts"] = warm
    data["schedule"].update(sac_steps=warm + steps, wall_budget_s=None, sac_seconds=None,
                            level_seconds=None, filter_seconds=None)
    from mlprl.experiments.config import build_config

    return build_config(data, where="bench train"), warm


def _one_sample(config: str | Path, level: int, steps: int, mode: dict, threads: int,
                seed: int) -> dict[str, float]:
    from mlprl.experiments.costs import CostMeter
    from mlprl.experiments.envs import plan_ladder
    from mlprl.experiments.methodcfg import method_config
    from mlprl.experiments.runner import LevelEnvFactory, apply_devices
    from mlprl.rl.api import make_method
    from mlprl.rl.method import StepEvent

    cfg, warm = _config(config, level, steps, mode, threads, seed)
    apply_devices(cfg)
    plan = plan_ladder(cfg.env, cfg.devices.sim_device)
    meter = CostMeter(1)
    factories = [LevelEnvFactory(plan, 0, cfg.env, meter)]
    mcfg = method_config(cfg, 1, lambda m: None)
    method = make_method("sac", factories, mcfg)
    marks: dict[str, float] = {}
    sim_at_warm = [0.0]

    def callback(event) -> bool:
        if isinstance(event, StepEvent) and event.global_step >= warm and "t0" not in marks:
            marks["t0"] = time.perf_counter()
            marks["step0"] = event.global_step
            marks["updates0"] = method.learner.num_updates
            sim_at_warm[0] = meter.sim_s
        return True

    try:
        method.train(callback)
    finally:
        method.close()
    wall = time.perf_counter() - marks["t0"]
    sim = meter.sim_s - sim_at_warm[0]
    timed = method.global_step - marks["step0"]
    return {"steps_per_s": timed / wall, "sim_s_per_step": sim / timed,
            "rest_s_per_step": max(wall - sim, 0.0) / timed,
            "updates_per_step": (method.learner.num_updates - marks["updates0"]) / timed}


def run_train_bench(
    config: str | Path | None = None, level: int = 0, steps: int = 300, repeats: int = 3,
    threads: int = 1, seed: int = 0, modes: tuple[str, ...] | list[str] = MODES,
) -> dict[str, Any]:
    """Control steps per second of serial and async training (see the module docstring)."""
    from mlprl.experiments.machine import machine_info

    if config is None:
        import mlprl

        config = Path(mlprl.__file__).resolve().parents[2] / "configs" / "jfc-cpu.yaml"
    if steps < 10:
        raise ValueError(f"steps must be >= 10, got {steps}")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    specs = {m: parse_mode(m, threads) for m in modes}
    if "serial" not in specs:
        raise ValueError(f"--modes must include serial (the baseline), got {list(modes)!r}")
    samples: dict[str, list[dict[str, float]]] = {m: [] for m in specs}
    for _ in range(repeats):
        for mode, spec in specs.items():
            samples[mode].append(_one_sample(config, level, steps, spec, threads, seed))
    out: dict[str, Any] = {"config": str(config), "level": level, "steps": steps,
                           "repeats": repeats, "threads_each": threads, "update_to_data": 1,
                           "modes": specs}
    for mode in specs:
        rates = [s["steps_per_s"] for s in samples[mode]]
        out[mode] = {
            "steps_per_s": statistics.median(rates),
            "steps_per_s_samples": rates,
            "sim_ms_per_step": 1e3 * statistics.median(s["sim_s_per_step"] for s in samples[mode]),
            "rest_ms_per_step": 1e3 * statistics.median(s["rest_s_per_step"] for s in samples[mode]),
            "updates_per_step": statistics.median(s["updates_per_step"] for s in samples[mode]),
        }
    sim, rest = out["serial"]["sim_ms_per_step"], out["serial"]["rest_ms_per_step"]
    out["ratio_over_serial"] = {m: out[m]["steps_per_s"] / out["serial"]["steps_per_s"]
                                for m in specs}
    if "async" in specs:
        out["ratio_async_over_serial"] = out["ratio_over_serial"]["async"]
    out["ideal_ratio"] = (sim + rest) / max(sim, rest) if max(sim, rest) > 0 else None
    out["machine"] = machine_info()
    return out
