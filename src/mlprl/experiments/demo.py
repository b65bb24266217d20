"""``mlprl demo``: progressive SAC against plain SAC (equal wall time) and PID, evaluated and reported.

The demo file (``configs/demo.yaml``; the package ships a copy as
``mlprl/experiments/defaults/demo.yaml`` for installs without a checkout) has two sections: ``demo`` (:class:`DemoSettings`, the
planner) and ``experiment`` (an :class:`ExperimentConfig` shared by every method; ``method`` and
the budgets are set by the planner).

Plan (:mod:`mlprl.experiments.demo_plan`). The demo first measures this machine's costs (a
control step per level, a learner step) and gives each learning method the same training
wall-time budget with what is left of ``minutes`` after the predicted fixed costs; if the demo as
configured does not fit, it tries its cheaper ``fallbacks`` in order.

Step budgets are set out of reach, so the wall budgets decide. With ``parallel: 2`` (default) the
jobs run as two concurrent ``mlprl train`` processes with one thread each (one core each on a
2-core machine): progressive in one lane, sac then pid in the other, so both learners see the same
machine load; with two cores per lane, each learner's simulation runs in a worker process beside
it (``devices.rollout: async``). The report states the plan, the measured costs against what the
jobs then spent, and the concurrency.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from mlprl.experiments.config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    build_config,
    dump_config,
    parse_yaml,
)
from mlprl.experiments.demo_plan import (  # noqa: F401  (the planner's names, re-exported)
    CostProbe,
    DemoSettings,
    Fallback,
    choose_plan,
    demo_rollout,
    measure_costs,
    minutes_needed,
    plan_demo,
)
from mlprl.experiments.runfolder import atomic_write_json, atomic_write_text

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
           f"{plan['progressive_level_seconds'][-1]:.0f} s per residual stage"
           + (f" and {plan['progressive_gate_seconds'][-1]:.0f} s predicted for its gate"
              if plan.get("progressive_gate_seconds") and plan["progressive_gate_seconds"][-1] > 0
              else "") if len(lv) > 1 else ""),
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
