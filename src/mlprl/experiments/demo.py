"""``mlprl demo``: progressive SAC against plain SAC (equal wall time) and PID, evaluated and reported.

The demo file (``configs/demo.yaml``; the package ships a copy as
``mlprl/experiments/defaults/demo.yaml`` for installs without a checkout) has two sections: ``demo`` (:class:`DemoSettings`, the
planner) and ``experiment`` (an :class:`ExperimentConfig` shared by every method; ``method`` and
the budgets are set by the planner).

Plan. The demo first measures, on this machine, the simulation cost of one control step at each
level used and the cost of one SAC gradient update with the config's sizes. From these it
predicts the fixed costs (suite evaluations: three policies of the progressive run for Table III,
one per other method; periodic evaluations; the PID gain search; start-up) and gives each learning
method the same training wall-time budget with what is left of ``minutes``:

- progressive: ``base_share`` of the budget at the coarsest level, ``filter_share`` per filter
  stage, the rest split evenly over the residual stages;
- sac: the whole budget at the finest level (``schedule.sac_seconds``).

Step budgets are set out of reach, so the wall budgets decide. With ``parallel: 2`` (default) the
jobs run as two concurrent ``mlprl train`` processes with one thread each (one core each on a
2-core machine): progressive in one lane, sac then pid in the other, so both learners see the same
machine load. The report states the plan, the measured costs and the concurrency.
"""

from __future__ import annotations

import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from mlprl.experiments.config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    build_config,
    dump_config,
    parse_yaml,
)
from mlprl.experiments.envs import make_env, plan_ladder, task_suite
from mlprl.experiments.runfolder import atomic_write_json, atomic_write_text


class Fallback(BaseModel):
    """One cheaper variant of the demo (an entry of ``demo.fallbacks``)."""

    model_config = ConfigDict(extra="forbid", strict=True, use_attribute_docstrings=True)

    name: str = Field(min_length=1)
    """Short label for the report (e.g. ``tiny ladder 32x64 -> 64x128``)."""
    set: list[str] = Field(default_factory=list)
    """``key=value`` overrides as for ``--set``: experiment keys, or ``demo.*`` planner keys."""


class DemoSettings(BaseModel):
    """The demo planner (section ``demo`` of the demo file)."""

    model_config = ConfigDict(extra="forbid", strict=True, use_attribute_docstrings=True)

    minutes: float = Field(15.0, gt=0.0, le=24 * 60.0)
    """Target total duration (training, evaluations, report); ``--minutes`` overrides it."""
    methods: list[Literal["progressive", "sac", "sac-mr", "pid"]] = Field(
        default_factory=lambda: ["progressive", "sac", "pid"]
    )
    """Methods to run; the learning ones get equal training wall time."""
    parallel: int = Field(2, ge=1, le=64)
    """Concurrent training processes (lanes); 2 on a 2-core machine, 1 = one after the other."""
    base_share: float = Field(0.6, gt=0.0, lt=1.0)
    """Progressive: share of the training budget spent at the coarsest level."""
    filter_share: float = Field(0.08, ge=0.0, lt=1.0)
    """Progressive: share of the training budget of each filter stage."""
    periodic_evals: int = Field(5, ge=1, le=1000)
    """Periodic evaluations (Fig. 4 points) planned per learning run, besides those at stage ends."""
    startup_s: float = Field(45.0, ge=0.0, le=3600.0)
    """Predicted start-up seconds per job (imports, env construction, kernel compilation)."""
    report_s: float = Field(45.0, ge=0.0, le=3600.0)
    """Predicted seconds of the report (figures, the Fig. 1 episode)."""
    min_train_s: float = Field(20.0, gt=0.0, le=1e6)
    """Smallest acceptable training budget per learning method; less is an error."""
    probe_steps: int = Field(4, ge=1, le=1000)
    """Control steps timed per level to measure the simulation cost (after one warm-up step)."""
    snapshot_task: str = "25"
    """Task of the Fig. 1 snapshot (as ``mlprl render --task``)."""
    fallbacks: list[Fallback] = Field(default_factory=list)
    """Cheaper variants tried in order when the experiment as configured does not fit ``minutes``
    on this machine (each one's ``set`` is applied to the demo file's experiment, not to the
    previous variant); the first that fits runs, and the report says which and why the others
    did not."""
    rollout: Literal["auto", "serial", "async"] = "auto"
    """Rollout of the learning jobs (``devices.rollout``): ``auto`` = ``async`` when the machine
    has two cores per lane (simulation worker beside the learner), else ``serial``."""
    overrun: Literal["run", "error"] = "run"
    """When not even the last variant fits: ``run`` it anyway with ``min_train_s`` of training per
    method and say by how many minutes the demo exceeds ``minutes`` and why; ``error`` stops with
    the minutes it would need."""


PACKAGED_DEMO = "defaults/demo.yaml"
"""The demo's default config inside :mod:`mlprl.experiments` (package data; a copy of
``configs/demo.yaml``, kept equal by ``tests/test_custom_env.py``)."""


def default_demo_file() -> Path:
    """``configs/demo.yaml`` of the source checkout this package runs from, if there is one."""
    import mlprl

    return Path(mlprl.__file__).resolve().parents[2] / "configs" / "demo.yaml"


def default_demo_text() -> tuple[str, str]:
    """(text, where) of the default demo config: the checkout's ``configs/demo.yaml`` when the
    package runs from a source checkout, else the copy shipped inside the package."""
    checkout = default_demo_file()
    if checkout.is_file():
        return checkout.read_text(), str(checkout)
    from importlib.resources import files

    packaged = files("mlprl.experiments").joinpath(PACKAGED_DEMO)
    if not packaged.is_file():
        raise ConfigError(
            "the packaged demo config mlprl/experiments/defaults/demo.yaml is missing from this "
            "installation (give --config FILE)"
        )
    return packaged.read_text(), f"mlprl.experiments/{PACKAGED_DEMO}"


def _read_demo_file(path: str | Path | None) -> tuple[dict[str, Any], dict[str, Any], str]:
    if path is None:
        text, where = default_demo_text()
    else:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"demo config {str(path)!r} does not exist (give --config FILE)")
        text, where = path.read_text(), str(path)
    data = parse_yaml(text, where) or {}
    if not isinstance(data, dict) or set(data) - {"demo", "experiment"}:
        raise ConfigError(f"{where}: the demo file has two sections, demo and experiment")
    return dict(data.get("demo") or {}), dict(data.get("experiment") or {}), where


def _validate_demo(demo_data: dict[str, Any]) -> DemoSettings:
    try:
        return DemoSettings.model_validate(demo_data)
    except ValidationError as exc:
        msgs = [
            f"config field 'demo.{'.'.join(str(p) for p in e['loc'])}': {e['msg']}"
            + (f" (got {e['input']!r})" if e["type"] != "extra_forbidden" else " (unknown key)")
            for e in exc.errors()
        ]
        raise ConfigError("; ".join(msgs)) from None


def load_demo_variants(
    path: str | Path | None, overrides: list[str]
) -> list[tuple[str, DemoSettings, ExperimentConfig]]:
    """The demo as configured, then each of its ``demo.fallbacks``: ``(name, settings, config)``.

    A variant's ``set`` is applied to the file's sections first and the command line's
    ``--set`` overrides last, so what the user sets holds in every variant. ``--set demo.x=...``
    goes to the planner, other keys to the experiment."""
    demo_file, exp_file, where = _read_demo_file(path)
    user_demo = [o[len("demo."):] for o in overrides if o.startswith("demo.")]
    user_exp = [o for o in overrides if not o.startswith("demo.")]
    base_data = dict(demo_file)
    apply_overrides(base_data, list(user_demo))
    base = _validate_demo(base_data)
    variants = [("as configured", [])] + [(f.name, list(f.set)) for f in base.fallbacks]
    out = []
    for name, rung in variants:
        demo_data = dict(demo_file)
        apply_overrides(demo_data, [o[len("demo."):] for o in rung if o.startswith("demo.")] + user_demo)
        exp_over = [o for o in rung if not o.startswith("demo.")] + user_exp
        label = where if not rung else f"{where} (fallback {name!r})"
        out.append((name, _validate_demo(demo_data), build_config(dict(exp_file), exp_over, where=label)))
    return out


def load_demo(path: str | Path | None, overrides: list[str]) -> tuple[DemoSettings, ExperimentConfig]:
    """Read a demo file: the planner settings and the experiment as configured (no fallback)."""
    _, demo, cfg = load_demo_variants(path, overrides)[0]
    return demo, cfg


# ---------------------------------------------------------------------------------- measuring
class CostProbe:
    """Measures, on this machine and under the training jobs' thread counts, the wall seconds of
    one control step at a ladder level and of one learner step (SAC gradient update plus the
    action selection and replay insertion of a control step), and caches each measurement so
    that the demo's fallback variants share what they have in common."""

    def __init__(self, probe_steps: int, update_repeats: int = 15) -> None:
        self.probe_steps = probe_steps
        self.update_repeats = update_repeats
        self._levels: dict[str, dict[str, Any]] = {}
        self._updates: dict[str, float] = {}

    def costs(self, cfg: ExperimentConfig) -> dict[str, Any]:
        """``{"levels": [...], "update_s": s, "horizon": n}`` for the levels ``cfg`` uses."""
        from mlprl.experiments.runner import apply_devices

        apply_devices(cfg)
        plan = plan_ladder(cfg.env, cfg.devices.sim_device)
        levels = []
        for i in range(len(plan.make_kwargs)):
            key = json.dumps([cfg.env.model_dump(mode="json", exclude={"levels"}),
                              plan.ladder_levels[i], cfg.devices.sim_device, cfg.eval.suite],
                             sort_keys=True)
            if key not in self._levels:
                self._levels[key] = self._measure_level(cfg, plan, i)
            levels.append(dict(self._levels[key], level=i))
        obs_dim, action_dim, horizon = levels[-1]["obs_dim"], levels[-1]["action_dim"], levels[-1]["horizon"]
        key = json.dumps([obs_dim, action_dim, cfg.sac.model_dump(mode="json"),
                          cfg.devices.learner_device, cfg.devices.learner_threads], sort_keys=True)
        if key not in self._updates:
            self._updates[key] = self._measure_update(cfg, obs_dim, action_dim)
        return {"levels": levels, "update_s": self._updates[key], "horizon": horizon}

    def _measure_level(self, cfg: ExperimentConfig, plan: Any, i: int) -> dict[str, Any]:
        env = make_env(plan, i, cfg.env)
        try:
            obs_dim = sum(int(np.prod(s.shape)) for s in env.observation_space.spaces.values())
            action_dim = int(env.action_space.shape[0])
            horizon = env.spec.max_episode_steps if env.spec is not None else None
            tasks = task_suite(cfg.env, cfg.eval.suite)
            options = tasks[len(tasks) // 2].options
            env.reset(seed=0, options=options)
            action = np.full(action_dim, 0.3, dtype=np.float32)
            env.step(action)  # warm-up (compilation, caches)
            times = []
            lattice = 0
            for _ in range(self.probe_steps):
                t0 = time.perf_counter()
                _, _, term, trunc, info = env.step(action)
                times.append(time.perf_counter() - t0)
                lattice = int(info.get("lattice_updates", 0))
                if term or trunc:
                    env.reset(seed=0, options=options)
        finally:
            env.close()
        return {"make_kwargs": dict(plan.make_kwargs[i]), "step_s": statistics.median(times),
                "lattice_updates_per_step": lattice, "obs_dim": obs_dim,
                "action_dim": action_dim, "horizon": int(horizon or 200)}

    def _measure_update(self, cfg: ExperimentConfig, obs_dim: int, action_dim: int) -> float:
        """Median seconds of what training does per control step besides simulating, once past
        ``learning_starts``: one action from the actor, one replay insertion, and
        ``gradient_steps / train_freq`` SAC updates on a batch of the config's size."""
        import torch

        from mlprl.rl.buffer import ReplayBuffer
        from mlprl.rl.config import SACConfig
        from mlprl.rl.sac import SAC

        n = 4 * cfg.sac.batch_size
        with torch.random.fork_rng(devices=[]):
            sac = SAC(obs_dim, action_dim, SACConfig(
                batch_size=cfg.sac.batch_size, hidden_sizes=tuple(cfg.sac.hidden_sizes),
                learning_rate=cfg.sac.learning_rate, device=cfg.devices.learner_device))
            buf = ReplayBuffer(obs_dim, action_dim, 2 * n, seed=0)
            rng = np.random.default_rng(0)
            buf.add_batch(rng.standard_normal((n, obs_dim)).astype(np.float32),
                          rng.uniform(-1, 1, (n, action_dim)).astype(np.float32),
                          rng.standard_normal(n).astype(np.float32),
                          rng.standard_normal((n, obs_dim)).astype(np.float32),
                          np.zeros(n, dtype=np.float32))
            obs = rng.standard_normal(obs_dim).astype(np.float32)
            per_step = cfg.sac.gradient_steps / cfg.sac.train_freq

            def control_step() -> None:
                a = sac.act(obs)
                buf.add_batch(obs[None], a[None].astype(np.float32), np.zeros(1, np.float32),
                              obs[None], np.zeros(1, np.float32))
                for _ in range(max(1, round(per_step))):
                    sac.update(buf.sample(cfg.sac.batch_size))

            for _ in range(5):  # warm-up: optimiser state, allocator, thread pools
                control_step()
            times = []
            for _ in range(self.update_repeats):
                t0 = time.perf_counter()
                control_step()
                times.append(time.perf_counter() - t0)
        return statistics.median(times) * per_step / max(1, round(per_step))


def measure_costs(cfg: ExperimentConfig, probe_steps: int) -> dict[str, Any]:
    """Median wall seconds per control step at each level used, and per learner step."""
    return CostProbe(probe_steps).costs(cfg)


# ---------------------------------------------------------------------------------- planning
def _fixed_and_lanes(demo: DemoSettings, cfg: ExperimentConfig, costs: dict[str, Any]):
    """Predicted fixed seconds per method (start-up, evaluations, PID search), the lanes, and
    per lane (its fixed seconds, its number of learning jobs)."""
    levels = costs["levels"]
    n_levels = len(levels)
    t_fine = levels[-1]["step_s"]
    t_upd = costs["update_s"]
    horizon = costs["horizon"]
    n_tasks = len(task_suite(cfg.env, cfg.eval.suite))
    act_s = 0.1 * t_upd  # a forward pass of the actor, roughly
    episode_fine = horizon * (t_fine + act_s)
    suite_s = n_tasks * episode_fine
    periodic_one = len(cfg.train.eval_tasks) * episode_fine
    n_stages = {"progressive": 2 * n_levels - 1, "sac": 1, "sac-mr": n_levels, "pid": 1}
    fixed: dict[str, float] = {}
    for m in demo.methods:
        f = demo.startup_s
        if m == "pid":
            f += cfg.pid.search_evaluations * len(cfg.pid.tuning_goals_deg) * horizon * t_fine
            f += periodic_one + suite_s
        else:
            f += (demo.periodic_evals + n_stages[m]) * periodic_one
            f += (3 if (m == "progressive" and n_levels > 1) else 1) * suite_s
        fixed[m] = f
    lanes = _assign_lanes(demo.methods, fixed, demo.parallel)
    per_lane = []
    for lane in lanes:
        n_learn = sum(1 for m in lane if m != "pid")
        per_lane.append((sum(fixed[m] for m in lane), n_learn))
    return fixed, lanes, per_lane, suite_s


def demo_rollout(demo: DemoSettings, n_lanes: int, cores: int | None = None) -> str:
    """``async`` when every lane can have two cores (its simulation worker and its learner),
    else ``serial``. On 2 cores two serial lanes beat one async lane: overlapping simulation and
    learning gains at most 2x per job, running two jobs at once gains 2x in total."""
    if demo.rollout != "auto":
        return demo.rollout
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            cores = os.cpu_count() or 1
    return "async" if cores >= 2 * n_lanes else "serial"


def minutes_needed(demo: DemoSettings, cfg: ExperimentConfig, costs: dict[str, Any]) -> float:
    """Smallest ``minutes`` whose plan gives each learning method ``min_train_s`` of training."""
    _, _, per_lane, _ = _fixed_and_lanes(demo, cfg, costs)
    return (demo.report_s + max(f + n * demo.min_train_s for f, n in per_lane)) / 60.0


def plan_demo(demo: DemoSettings, cfg: ExperimentConfig, costs: dict[str, Any]) -> dict[str, Any]:
    """Budgets and per-method configs from measured costs (see the module docstring)."""
    total_s = demo.minutes * 60.0
    levels = costs["levels"]
    n_levels = len(levels)
    t_fine = levels[-1]["step_s"]
    t_upd = costs["update_s"]
    learners = [m for m in demo.methods if m != "pid"]
    fixed, lanes, per_lane, suite_s = _fixed_and_lanes(demo, cfg, costs)
    # each lane: its fixed costs + T_train per learning job in it; the slowest lane sets T_train
    budget = total_s - demo.report_s
    candidates = [(budget - f) / n for f, n in per_lane if n > 0]
    train_s = min(candidates) if candidates else 0.0
    if learners and train_s < demo.min_train_s - 1e-6:
        need = minutes_needed(demo, cfg, costs)
        raise ConfigError(
            f"demo.minutes: {demo.minutes:g} min leaves {max(train_s, 0):.0f} s of training per "
            f"method on this machine (finest level {1e3 * t_fine:.1f} ms per control step, "
            f"learner step {1e3 * t_upd:.1f} ms, one suite evaluation {suite_s:.0f} s); "
            f"give --minutes {math.ceil(need)} or more, or a cheaper variant (a coarser "
            f"ladder, shorter episodes, fewer evaluation tasks: see demo.fallbacks)"
        )
    # progressive stage seconds and step estimate (for the periodic-eval spacing)
    base_s = demo.base_share * train_s
    filt_s = demo.filter_share * train_s if n_levels > 1 else 0.0
    resid_s = (train_s - base_s - filt_s * (n_levels - 1)) / max(1, n_levels - 1) if n_levels > 1 else 0.0
    if n_levels > 1 and resid_s <= 0:
        raise ConfigError("demo.base_share + demo.filter_share * (levels - 1) must be < 1")
    level_seconds = [base_s] + [resid_s] * (n_levels - 1) if n_levels > 1 else [train_s]
    rollout = demo_rollout(demo, len(lanes))

    def per_step(t_sim: float) -> float:  # async: simulation and updates overlap
        return max(t_sim, t_upd) if rollout == "async" else t_sim + t_upd

    est_steps = {
        "progressive": base_s / per_step(levels[0]["step_s"])
        + sum((filt_s + resid_s) / per_step(levels[k]["step_s"]) for k in range(1, n_levels)),
        "sac": train_s / per_step(t_fine),
        "sac-mr": sum(train_s / n_levels / per_step(lv["step_s"]) for lv in levels),
    }
    eval_every = {
        m: max(50, int(round(est_steps[m] / demo.periodic_evals, -1))) for m in est_steps
    }
    big = 100_000_000
    configs: dict[str, ExperimentConfig] = {}
    for m in demo.methods:
        data = cfg.model_dump(mode="json")
        data["method"] = m
        sch = data["schedule"]
        sch["wall_budget_s"] = None
        sch["level_seconds"] = None
        sch["filter_seconds"] = None
        sch["sac_seconds"] = None
        if m == "progressive":
            sch["level_steps"] = [big] * n_levels
            sch["filter_steps"] = big if n_levels > 1 else sch["filter_steps"]
            sch["level_seconds"] = [round(s, 1) for s in level_seconds]
            sch["filter_seconds"] = round(filt_s, 1) if n_levels > 1 else None
        elif m == "sac":
            sch["sac_steps"] = big
            sch["sac_seconds"] = round(train_s, 1)
        elif m == "sac-mr":
            sch["level_steps"] = [big] * n_levels
            sch["level_seconds"] = [round(train_s / n_levels, 1)] * n_levels
        if m != "pid":
            # evaluation points evenly in training time (the step rate under load is uncertain)
            data["train"]["eval_every_steps"] = 0
            data["train"]["eval_every_seconds"] = round(train_s / (demo.periodic_evals + 1), 1)
            data["train"]["checkpoint_every_steps"] = eval_every[m]
        data["devices"]["sim_threads"] = 1
        data["devices"]["learner_threads"] = 1
        if m != "pid":
            data["devices"]["rollout"] = rollout
        configs[m] = build_config(data, where=f"demo plan ({m})")
    return {
        "minutes": demo.minutes,
        "train_s_per_method": train_s,
        "progressive_level_seconds": level_seconds,
        "progressive_filter_seconds": filt_s,
        "eval_every_steps": {m: eval_every[m] for m in demo.methods if m in eval_every},
        "predicted_steps": {m: est_steps[m] for m in demo.methods if m in est_steps},
        "predicted_fixed_s": fixed,
        "lanes": lanes,
        "rollout": rollout,
        "suite_eval_s": suite_s,
        "costs": costs,
        "configs": configs,
    }


def choose_plan(
    variants: list[tuple[str, DemoSettings, ExperimentConfig]],
    probe: CostProbe | Any,
) -> tuple[dict[str, Any], DemoSettings, ExperimentConfig, list[str]]:
    """Plan the first variant (the demo as configured, then its fallbacks) that fits its
    ``minutes`` on this machine; ``probe.costs(cfg)`` measures (and caches) each variant's costs.

    If none fits and ``overrun`` is ``run``, the last (cheapest) variant is planned with the
    minutes it needs and a line says by how much the demo exceeds its target and why. Returns
    ``(plan, settings, config, notes)``; the notes say which variants did not fit."""
    notes: list[str] = []
    error: ConfigError | None = None
    for name, demo, cfg in variants:
        costs = probe.costs(cfg)
        levels = ", ".join(
            f"L{lv['level']} {lv['make_kwargs']} {1e3 * lv['step_s']:.2f} ms" for lv in costs["levels"]
        )
        print(f"  {name}: {levels} per control step; learner step "
              f"{1e3 * costs['update_s']:.2f} ms", flush=True)
        try:
            return plan_demo(demo, cfg, costs), demo, cfg, notes
        except ConfigError as exc:
            error = exc
            notes.append(f"Demo variant '{name}' did not fit: {exc}")
            print(f"  -> did not fit: {exc}", flush=True)
    assert error is not None
    name, demo, cfg = variants[-1]
    if demo.overrun == "error":
        raise error
    costs = probe.costs(cfg)
    need = math.ceil(minutes_needed(demo, cfg, costs) * 10.0) / 10.0
    line = (
        f"Not even the cheapest demo variant ('{name}') fits {demo.minutes:g} min on this machine "
        f"(finest level {1e3 * costs['levels'][-1]['step_s']:.1f} ms per control step, learner "
        f"step {1e3 * costs['update_s']:.1f} ms): running it for {need:g} min instead, "
        f"{need - demo.minutes:.1f} min over the target, with {demo.min_train_s:g} s of training "
        f"per learning method (demo.min_train_s)."
    )
    print(f"  {line}", flush=True)
    notes.append(line)
    demo = demo.model_copy(update={"minutes": need})
    return plan_demo(demo, cfg, costs), demo, cfg, notes


def _assign_lanes(methods: list[str], fixed: dict[str, float], parallel: int) -> list[list[str]]:
    """Greedy: learning jobs first (equal training time), then pid, each to the lightest lane."""
    n = max(1, min(parallel, len(methods)))
    lanes: list[list[str]] = [[] for _ in range(n)]
    loads = [0.0] * n
    for m in [m for m in methods if m != "pid"] + [m for m in methods if m == "pid"]:
        weight = fixed[m] + (1e9 if m != "pid" else 0.0)  # a learning job weighs its training
        i = int(np.argmin(loads))
        lanes[i].append(m)
        loads[i] += weight
    return [lane for lane in lanes if lane]


# ---------------------------------------------------------------------------------- running
def _launch(config_path: Path, out_dir: Path, log_path: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "mlprl.cli", "train", str(config_path), "--out", str(out_dir), "--quiet"]
    log = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed when the job ends
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)


def _last_line(path: Path) -> str:
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1][-110:] if lines else ""


def run_jobs(lanes: list[list[str]], cfg_files: dict[str, Path], root: Path, quiet: bool) -> dict[str, Path]:
    """Run each lane's jobs in order, lanes concurrently; returns method -> run folder."""
    queue = [list(lane) for lane in lanes]
    running: dict[int, tuple[str, subprocess.Popen, Path]] = {}
    run_dirs: dict[str, Path] = {}
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        _run_lanes(queue, running, run_dirs, cfg_files, root, quiet)
    finally:
        signal.signal(signal.SIGTERM, previous)
        for _, proc, _ in running.values():  # an interrupted demo stops its jobs (they checkpoint)
            if proc.poll() is None:
                proc.terminate()
        for _, proc, _ in running.values():
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
    return run_dirs


def _raise_interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def _run_lanes(queue, running, run_dirs, cfg_files, root, quiet) -> None:
    last_status = 0.0
    while any(queue) or running:
        for i, lane in enumerate(queue):
            if i not in running and lane:
                m = lane.pop(0)
                out_dir = root / m
                log = root / f"{m}.log"
                running[i] = (m, _launch(cfg_files[m], out_dir, log), log)
                print(f"{time.strftime('%H:%M:%S')} started {m} (lane {i}), log: {log}", flush=True)
        for i, (m, proc, log) in list(running.items()):
            rc = proc.poll()
            if rc is None:
                continue
            del running[i]
            if rc != 0:
                raise RuntimeError(f"demo job {m} failed (exit {rc}); see {log}:\n{_last_line(log)}")
            dirs = sorted(p for p in (root / m).iterdir() if p.is_dir())
            run_dirs[m] = dirs[-1]
            print(f"{time.strftime('%H:%M:%S')} finished {m}: {dirs[-1]}", flush=True)
        now = time.monotonic()
        if running and now - last_status > (30.0 if quiet else 10.0):
            last_status = now
            for m, _, log in running.values():
                print(f"{time.strftime('%H:%M:%S')}   [{m}] {_last_line(log)}", flush=True)
        time.sleep(0.5)


def planned_against_measured(plan: dict[str, Any], run_dirs: dict[str, Path]) -> str:
    """One line comparing the planner's per-step costs with what the training jobs then spent
    (``run.json``'s cost split: simulation and everything else per control step, per level)."""
    from mlprl.experiments.runfolder import read_json

    costs = plan["costs"]
    parts = []
    for m, run_dir in run_dirs.items():
        path = Path(run_dir) / "run.json"
        if m == "pid" or not path.is_file():
            continue
        for row in read_json(path).get("cost_by_level", []):
            if not row.get("steps"):
                continue
            lvl = int(row["level"])
            sim_ms = 1e3 * row["sim_s"] / row["steps"]
            other_ms = 1e3 * row["other_s"] / row["steps"]
            plan_sim = 1e3 * costs["levels"][lvl]["step_s"] if lvl < len(costs["levels"]) else float("nan")
            parts.append(f"{m} L{lvl} simulation {sim_ms:.3g} ms (planned {plan_sim:.3g}), "
                         f"rest {other_ms:.3g} ms (planned {1e3 * costs['update_s']:.3g})")
    return ("Planner against training, per control step: " + "; ".join(parts)
            + " (rest = updates, acting, bookkeeping; steps before learning_starts have no update)")


def run_demo(
    out: str | Path = "reports/demo",
    runs: str | Path = "runs/demo",
    minutes: float | None = None,
    config: str | Path | None = None,
    overrides: list[str] | None = None,
    quiet: bool = False,
    dry_run: bool = False,
) -> Path:
    """Measure, plan, train (concurrently), evaluate and report; returns ``report.md``
    (with ``dry_run``: measure and plan only, returns ``plan.json``)."""
    from mlprl.experiments.machine import machine_info, machine_label
    from mlprl.experiments.report import write_report

    t_start = time.perf_counter()
    variants = load_demo_variants(config, list(overrides or []))
    if minutes is not None:
        variants = [(n, d.model_copy(update={"minutes": float(minutes)}), c) for n, d, c in variants]
    print(f"{time.strftime('%H:%M:%S')} measuring costs on {machine_label(machine_info())} ...", flush=True)
    plan, demo, cfg, tried = choose_plan(variants, CostProbe(variants[0][1].probe_steps))
    costs = plan["costs"]
    root = Path(runs) / time.strftime("%Y%m%d-%H%M%S")
    root.mkdir(parents=True, exist_ok=True)
    cfg_files = {}
    for m, c in plan["configs"].items():
        cfg_files[m] = root / f"{m}.yaml"
        atomic_write_text(cfg_files[m], dump_config(c))
    atomic_write_json(root / "plan.json", {k: v for k, v in plan.items() if k != "configs"})
    if dry_run:
        print(f"dry run: plan and configs in {root}", flush=True)
        return root / "plan.json"
    print(
        f"{time.strftime('%H:%M:%S')} plan: {plan['train_s_per_method']:.0f} s of training per "
        f"learning method, lanes {plan['lanes']}, periodic evaluation every "
        f"{plan['train_s_per_method'] / (demo.periodic_evals + 1):.0f} s of training",
        flush=True,
    )
    run_dirs = run_jobs(plan["lanes"], cfg_files, root, quiet)
    lv = costs["levels"]
    notes = [*tried,
        f"Demo (`mlprl demo`, {demo.minutes:g} min target): equal training wall-time budget of "
        f"{plan['train_s_per_method']:.0f} s per learning method; progressive = "
        + ", ".join(f"{s:.0f} s" for s in plan["progressive_level_seconds"][:1])
        + " at the coarsest level"
        + (f", {plan['progressive_filter_seconds']:.0f} s per filter stage, "
           f"{plan['progressive_level_seconds'][-1]:.0f} s per residual stage" if len(lv) > 1 else ""),
        f"Jobs ran as {len(plan['lanes'])} concurrent process(es) with one thread each "
        f"({plan['rollout']} rollout"
        + (": each learner's simulation in a worker process beside it" if plan["rollout"] == "async"
           else ": simulation and updates alternate in each process")
        + "): lanes " + "; ".join(" then ".join(lane) for lane in plan["lanes"]),
        "Measured before training: "
        + ", ".join(f"L{x['level']} {1e3 * x['step_s']:.3g} ms/control step" for x in lv)
        + f"; learner step (action, replay insertion, SAC update) {1e3 * costs['update_s']:.3g} ms "
        f"(batch {cfg.sac.batch_size}, hidden {cfg.sac.hidden_sizes}, one thread)",
        planned_against_measured(plan, run_dirs),
    ]
    order = [m for m in demo.methods if m in run_dirs]
    report = write_report(
        [run_dirs[m] for m in order], out, snapshot_task=demo.snapshot_task,
        title="mlprl demo: progressive SAC vs SAC vs PID", notes=notes,
    )
    print(f"{time.strftime('%H:%M:%S')} demo done in {(time.perf_counter() - t_start) / 60:.1f} min", flush=True)
    return report
