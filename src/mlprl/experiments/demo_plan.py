"""The demo's planner: its settings, the cost probe, and the budgets it derives.

``mlprl demo`` (:mod:`mlprl.experiments.demo`) first measures, on this machine and under the
training jobs' thread counts, the simulation cost of one control step at each level used and the
cost of one learner step (:class:`CostProbe`). From these, :func:`plan_demo` predicts the fixed
costs (suite evaluations: three policies of the progressive run for Table III, one per other
method; periodic evaluations; the PID gain search; start-up) and gives each learning method the
same training wall-time budget with what is left of ``minutes``:

- progressive: ``base_share`` of the budget at the coarsest level, ``filter_share`` per filter
  stage, the rest, less the predicted cost of each residual stage's gate (counted as training
  time: 2 x ``progressive.residual_gate_episodes`` episodes of ``env.max_episode_steps`` control
  steps at the stage's level, :func:`residual_gate_seconds`), split evenly over the residual
  stages;
- sac: the whole budget at the finest level (``schedule.sac_seconds``).

:func:`choose_plan` tries the demo as configured, then each of its ``fallbacks`` (cheaper
variants), and plans the first that leaves ``useful_train_s`` of training per learning method;
if none does, the first that leaves ``min_train_s``; if none fits at all, the cheapest runs longer
than the target, with a note saying by how much and why.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import time
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from mlprl.experiments.config import ConfigError, ExperimentConfig, build_config
from mlprl.experiments.envs import make_env, plan_ladder, task_suite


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
    useful_train_s: float = Field(240.0, gt=0.0, le=1e6)
    """Training budget per learning method the planner aims for: the first variant (the demo as
    configured, then its fallbacks) that leaves at least this much runs; if none does, the first
    that leaves ``min_train_s``. A variant that barely fits teaches the learners nothing, so a
    cheaper one with real training time is preferred."""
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


def residual_gate_seconds(cfg: ExperimentConfig, step_s: float) -> float:
    """Predicted wall seconds of one residual stage's gate at a level costing ``step_s`` per
    control step: 2 x the gate's episodes (with and without the new module) of at most
    ``env.max_episode_steps`` control steps (0 when the gate is off)."""
    from mlprl.rl.method_config import gate_episodes

    fields = cfg.progressive.method_fields()
    episodes = gate_episodes("residual", fields["stage_gate_episodes"],
                             fields["residual_gate_episodes"])
    steps = cfg.env.max_episode_steps or 0
    return 2.0 * float(episodes) * float(steps) * float(step_s)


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
    gate_s = [residual_gate_seconds(cfg, levels[k]["step_s"]) for k in range(1, n_levels)]
    resid_s = ((train_s - base_s - filt_s * (n_levels - 1) - sum(gate_s)) / max(1, n_levels - 1)
               if n_levels > 1 else 0.0)
    if n_levels > 1 and resid_s <= 0:
        raise ConfigError("demo.base_share + demo.filter_share * (levels - 1) must be < 1, "
                          "with room left for the residual gates' episodes "
                          f"({sum(gate_s):.0f} s predicted; progressive.residual_gate_episodes)")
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
        "progressive_gate_seconds": gate_s,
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
    """Plan the first variant (the demo as configured, then its fallbacks) that leaves its
    ``useful_train_s`` of training per learning method on this machine; ``probe.costs(cfg)``
    measures (and caches) each variant's costs, once per variant.

    If no variant leaves ``useful_train_s``, the first that fits at all (``min_train_s``) runs.
    If none fits and ``overrun`` is ``run``, the last (cheapest) variant is planned with the
    minutes it needs and a line says by how much the demo exceeds its target and why. Returns
    ``(plan, settings, config, notes)``; the notes say which variants were passed over and why."""
    notes: list[str] = []
    error: ConfigError | None = None
    fitting: list[tuple[str, dict[str, Any], DemoSettings, ExperimentConfig]] = []
    for name, demo, cfg in variants:
        costs = probe.costs(cfg)
        levels = ", ".join(
            f"L{lv['level']} {lv['make_kwargs']} {1e3 * lv['step_s']:.2f} ms" for lv in costs["levels"]
        )
        print(f"  {name}: {levels} per control step; learner step "
              f"{1e3 * costs['update_s']:.2f} ms", flush=True)
        try:
            plan = plan_demo(demo, cfg, costs)
        except ConfigError as exc:
            error = exc
            notes.append(f"Demo variant '{name}' did not fit: {exc}")
            print(f"  -> did not fit: {exc}", flush=True)
            continue
        learners = [m for m in demo.methods if m != "pid"]
        if not learners or plan["train_s_per_method"] >= demo.useful_train_s - 1e-6:
            return plan, demo, cfg, notes
        line = (f"Variant '{name}' fits but leaves only {plan['train_s_per_method']:.0f} s of "
                f"training per learning method (demo.useful_train_s: {demo.useful_train_s:g} s); "
                f"trying the cheaper variants.")
        print(f"  -> {line}", flush=True)
        notes.append(line)
        fitting.append((name, plan, demo, cfg))
    if fitting:
        name, plan, demo, cfg = fitting[0]
        line = (f"No variant leaves demo.useful_train_s ({demo.useful_train_s:g} s) of training "
                f"per learning method on this machine; running '{name}', the first that fits "
                f"({plan['train_s_per_method']:.0f} s).")
        print(f"  {line}", flush=True)
        notes.append(line)
        return plan, demo, cfg, notes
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
