"""``mlprl report``: compare runs the way the paper does (Tables II and III, Figs. 1, 3, 4).

Runs are grouped by method (and by environment/ladder when several are given); a group with
several seeds shows the mean and the half width of the Student-t 95% interval of the mean
(``mean ± h``), which the paper did not do. Every number comes from a run folder: the final
evaluation ``eval/final.json`` (written at the end of ``mlprl train`` or by ``mlprl eval``), the
counters in ``run.json`` and the periodic evaluations in ``metrics.csv``.

Outputs in the report folder: ``report.md``, ``summary.json`` (the same numbers, machine
readable), ``fig3_tasks.png``, ``fig4_curves.png``, ``fig1_snapshot.png`` (first progressive run,
else the first run), ``cost_split.png``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mlprl.experiments.config import ExperimentConfig, load_config
from mlprl.experiments.machine import machine_label
from mlprl.experiments.metrics import mean_ci95
from mlprl.experiments.plots import cost_split_bars, task_bars, training_curves
from mlprl.experiments.runfolder import (
    atomic_write_json,
    atomic_write_text,
    read_json,
    read_metrics,
)

VARIANT_LABELS = {
    "step1": "Step 1 (base only)",
    "step2": "Step 2 (+filter)",
    "step3": "Step 3 (+filter +residual)",
}


@dataclass
class RunRecord:
    """What the report reads from one run folder."""

    path: Path
    """The run folder."""
    info: dict[str, Any]
    """``run.json``."""
    config: ExperimentConfig
    """The resolved config."""
    evaluation: dict[str, Any]
    """The final evaluation (``eval/final.json`` or the newest matching eval file)."""
    label: str = ""
    """Group label (set by :func:`group_runs`)."""


def find_final_eval(run_dir: Path, config: ExperimentConfig, n_levels: int) -> dict[str, Any]:
    """``eval/final.json``, else the newest ``eval/*__L<finest>__<suite>.json``."""
    final = run_dir / "eval" / "final.json"
    if final.is_file():
        return read_json(final)
    pattern = f"*__L{n_levels - 1}__{config.eval.suite}.json"
    files = sorted((run_dir / "eval").glob(pattern), key=lambda p: p.stat().st_mtime)
    if files:
        return read_json(files[-1])
    raise ValueError(
        f"{run_dir}: no final evaluation at the finest level; run: mlprl eval {run_dir}"
    )


def load_run(run_dir: str | Path) -> RunRecord:
    """Read one run folder (``ValueError`` naming what is missing)."""
    run_dir = Path(run_dir)
    for name in ("config.yaml", "run.json"):
        if not (run_dir / name).is_file():
            raise ValueError(f"{str(run_dir)!r} is not a run folder (no {name})")
    info = read_json(run_dir / "run.json")
    config = load_config(run_dir / "config.yaml")
    evaluation = find_final_eval(run_dir, config, len(info.get("ladder_levels") or [0]))
    return RunRecord(run_dir, info, config, evaluation)


def group_runs(records: Sequence[RunRecord]) -> dict[str, list[RunRecord]]:
    """Group by method; prefix env/ladder when the records span several."""
    envs = {(r.info["env_family"], r.info["ladder"], tuple(r.info["ladder_levels"])) for r in records}
    groups: dict[str, list[RunRecord]] = {}
    for r in records:
        label = r.info["method"]
        if len(envs) > 1:
            label = f"{r.info['env_family']}/{r.info['ladder']}{r.info['ladder_levels']} {label}"
        r.label = label
        groups.setdefault(label, []).append(r)
    return groups


def fmt_stat(
    values: Sequence[float | None], digits: int = 3, sci: bool = False, integer: bool = False
) -> str:
    """``mean`` (one value; an integer as such with ``integer``) or ``mean ± h`` (95% t
    interval); ``-`` when missing."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return "-"
    if len(vals) == 1 and integer and float(vals[0]).is_integer():
        return str(int(vals[0]))
    mean, half = mean_ci95(vals)
    f = (lambda v: f"{v:.{digits}e}") if sci else (lambda v: f"{v:.{digits}f}")
    return f(mean) if half is None else f"{f(mean)} ± {f(half)}"


def _summary(rec: RunRecord, policy: str = "final") -> dict[str, Any] | None:
    pol = rec.evaluation.get("policies", {}).get(policy)
    return None if pol is None else pol["summary"]


def table_ii(groups: dict[str, list[RunRecord]]) -> tuple[list[str], list[dict[str, Any]]]:
    """Markdown lines and rows of the Table II layout."""
    lines = [
        "| Method | seeds | Avg. reward per step | # Pre-exits | Stable duration (steps) | Success ratio | Training wall time (s) | Lattice updates |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = []
    for label, recs in groups.items():
        sums = [_summary(r) for r in recs]
        row = {
            "method": label,
            "seeds": [r.info["seed"] for r in recs],
            "avg_reward_per_step": [s["avg_reward_per_step"] for s in sums],
            "pre_exits": [s["pre_exits"] for s in sums],
            "stable_duration": [s["stable_duration"] for s in sums],
            "success_ratio": [s["success_ratio"] for s in sums],
            "train_wall_s": [r.info["train_wall_s"] for r in recs],
            "lattice_updates": [r.info["lattice_updates"] for r in recs],
            "n_tasks": sums[0]["n_tasks"],
        }
        rows.append(row)
        lines.append(
            f"| {label} | {len(recs)} | {fmt_stat(row['avg_reward_per_step'])} | "
            f"{fmt_stat(row['pre_exits'], 1, integer=True)} | {fmt_stat(row['stable_duration'], 1)} | "
            f"{fmt_stat(row['success_ratio'], 2)} | {fmt_stat(row['train_wall_s'], 1)} | "
            f"{fmt_stat(row['lattice_updates'], 2, sci=True)} |"
        )
    return lines, rows


def table_iii(groups: dict[str, list[RunRecord]]) -> tuple[list[str], list[dict[str, Any]]]:
    """The ablation of progressive runs: each step's policy evaluated at the finest level."""
    lines: list[str] = []
    rows = []
    for label, recs in groups.items():
        if recs[0].info["method"] != "progressive":
            continue
        lines += [
            f"**{label}** ({len(recs)} seed{'s' if len(recs) > 1 else ''})",
            "",
            "| Step | Avg. reward per step | # Pre-exits | Stable duration (steps) | Success ratio |",
            "|---|---|---|---|---|",
        ]
        for key, name in VARIANT_LABELS.items():
            sums = [_summary(r, key) for r in recs]
            sums = [s for s in sums if s is not None]
            if not sums:
                lines.append(f"| {name} | - | - | - | - |")
                continue
            row = {
                "group": label,
                "step": key,
                "avg_reward_per_step": [s["avg_reward_per_step"] for s in sums],
                "pre_exits": [s["pre_exits"] for s in sums],
                "stable_duration": [s["stable_duration"] for s in sums],
                "success_ratio": [s["success_ratio"] for s in sums],
            }
            rows.append(row)
            lines.append(
                f"| {name} | {fmt_stat(row['avg_reward_per_step'])} | {fmt_stat(row['pre_exits'], 1, integer=True)} | "
                f"{fmt_stat(row['stable_duration'], 1)} | {fmt_stat(row['success_ratio'], 2)} |"
            )
        lines.append("")
    return lines, rows


def cost_table(groups: dict[str, list[RunRecord]]) -> tuple[list[str], list[dict[str, Any]]]:
    """Per group and level: control steps, simulation s, the rest (updates, acting) s, lattice updates."""
    lines = [
        "| Method | Level | Control steps | Simulation (s) | Updates + acting (s) | Simulation share | Sim. ms per control step (resets incl.) | Lattice updates |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = []
    for label, recs in groups.items():
        n_levels = len(recs[0].info.get("cost_by_level", []))
        for lvl in range(n_levels):
            per = [r.info["cost_by_level"][lvl] for r in recs if len(r.info.get("cost_by_level", [])) > lvl]
            steps = float(np.mean([c["steps"] for c in per]))
            if steps == 0:
                continue
            sim = float(np.mean([c["sim_s"] for c in per]))
            other = float(np.mean([c["other_s"] for c in per]))
            lat = float(np.mean([c["lattice_updates"] for c in per]))
            share = sim / (sim + other) if sim + other > 0 else float("nan")
            rows.append({"group": label, "level": lvl, "label": per[0]["label"], "steps": steps,
                         "sim_s": sim, "other_s": other, "lattice_updates": lat})
            lines.append(
                f"| {label} | {per[0]['label']} | {steps:.0f} | {sim:.3g} | {other:.3g} | "
                f"{100 * share:.0f}% | {1e3 * sim / steps:.2f} | {lat:.3e} |"
            )
    return lines, rows


def curve_data(rec: RunRecord) -> dict[str, Any]:
    """Periodic evaluations and stage switches of one run (for Fig. 4)."""
    path = rec.path / "metrics.csv"
    rows = read_metrics(path, ["eval/avg_reward_per_step", "stage/start"]) if path.is_file() else []
    ev = [r for r in rows if r["key"] == "eval/avg_reward_per_step"]
    timeline = {int(t["stage"]): t for t in rec.info.get("stage_timeline", [])}
    switches = []
    for r in rows:
        if r["key"] == "stage/start" and int(r["value"]) > 0:
            t = timeline.get(int(r["value"]), {})
            text = f"{t.get('kind', '?')} L{t.get('level', '?')}"
            switches.append((r["wall_s"], r["lattice_updates"], text))
    return {
        "label": rec.label,
        "steps": [r["step"] for r in ev],
        "wall_s": [r["wall_s"] for r in ev],
        "lattice_updates": [r["lattice_updates"] for r in ev],
        "reward": [r["value"] for r in ev],
        "switches": switches,
    }


def time_to_reference(
    groups: dict[str, list[RunRecord]],
    reference: str = "sac",
    curves: dict[Path, dict[str, Any]] | None = None,
) -> tuple[list[str], list[dict[str, Any]]]:
    """Training time each run needs to reach the reference method's final return.

    The reference return R* is the mean over the reference group's runs of their last periodic
    evaluation (``eval/avg_reward_per_step`` in ``metrics.csv``: the ``train.eval_tasks`` subset
    at the level of ``train.eval_level``). For every run, the first periodic evaluation with a
    value >= R* gives its training wall time and lattice updates; the saving is
    ``1 - t / t_ref`` with ``t_ref`` the reference group's mean wall time at its last evaluation
    (the paper's training-time saving). Empty when there is no reference group or no curve.
    ``curves``: :func:`curve_data` per run folder, if already read.
    """
    ref = groups.get(reference)
    if not ref:
        return [], []
    curves = {} if curves is None else curves
    for rec in (r for recs in groups.values() for r in recs):
        if rec.path not in curves:
            curves[rec.path] = curve_data(rec)
    ref_curves = [curves[r.path] for r in ref]
    ref_curves = [c for c in ref_curves if c["reward"]]
    if not ref_curves:
        return [], []
    target = float(np.mean([c["reward"][-1] for c in ref_curves]))
    t_ref = float(np.mean([c["wall_s"][-1] for c in ref_curves]))
    lat_ref = float(np.mean([c["lattice_updates"][-1] for c in ref_curves]))
    lines = [
        f"Reference: {reference}'s final periodic evaluation, R* = {target:.3f} average reward per "
        f"step, reached after {t_ref:.1f} s of training and {lat_ref:.3e} lattice updates.",
        "",
        "| Method | Run | Reaches R* at step | Training wall time (s) | Lattice updates | Time saving vs "
        f"{reference} | Best periodic return |",
        "|---|---|---|---|---|---|---|",
    ]
    rows = []
    for label, recs in groups.items():
        for rec in recs:
            c = curves[rec.path]
            hit = next((i for i, v in enumerate(c["reward"]) if v >= target), None)
            best = max(c["reward"]) if c["reward"] else float("nan")
            row = {"group": label, "run": rec.path.name, "target": target, "reference_wall_s": t_ref,
                   "best": best, "step": None, "wall_s": None, "lattice_updates": None, "saving": None}
            if hit is not None:
                row.update(step=c["steps"][hit], wall_s=c["wall_s"][hit],
                           lattice_updates=c["lattice_updates"][hit],
                           saving=1.0 - c["wall_s"][hit] / t_ref
                           if t_ref > 0 and label != reference else None)
                saving = "-" if row["saving"] is None else f"{100 * row['saving']:.1f}%"
                lines.append(f"| {label} | {rec.path.name} | {row['step']} | {row['wall_s']:.1f} | "
                             f"{row['lattice_updates']:.3e} | {saving} | {best:.3f} |")
            else:
                lines.append(f"| {label} | {rec.path.name} | not reached | - | - | - | {best:.3f} |")
            rows.append(row)
    return lines, rows


def _task_groups(groups: dict[str, list[RunRecord]]) -> tuple[list[str], dict[str, dict[str, np.ndarray]]]:
    tasks: list[str] = []
    data: dict[str, dict[str, np.ndarray]] = {}
    for label, recs in groups.items():
        per_seed = [r.evaluation["policies"]["final"]["tasks"] for r in recs]
        if not tasks:
            tasks = [t["task"] for t in per_seed[0]]
        if [t["task"] for t in per_seed[0]] != tasks:
            continue  # a different suite: not comparable task by task
        data[label] = {
            "avg_reward_per_step": np.array([[t["avg_reward_per_step"] for t in s] for s in per_seed]),
        }
        if all("stable_steps" in t for s in per_seed for t in s):
            data[label]["stable_steps"] = np.array([[t["stable_steps"] for t in s] for s in per_seed])
    return tasks, data


def write_report(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    snapshot_task: str | None = "25",
    title: str = "mlprl report",
    notes: Sequence[str] = (),
) -> Path:
    """Write the report folder; returns the path of ``report.md``."""
    if not run_dirs:
        raise ValueError("give at least one run folder")
    records = [load_run(d) for d in run_dirs]
    groups = group_runs(records)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    t2, t2_rows = table_ii(groups)
    t3, t3_rows = table_iii(groups)
    ct, ct_rows = cost_table(groups)
    curves = {r.path: curve_data(r) for r in records}
    tr, tr_rows = time_to_reference(groups, curves=curves)
    tasks, task_data = _task_groups(groups)
    figures = {}
    if tasks and task_data:
        figures["fig3"] = task_bars(tasks, task_data, out / "fig3_tasks.png").name
    figures["fig4"] = training_curves([curves[r.path] for r in records], out / "fig4_curves.png").name
    if ct_rows:
        figures["cost"] = cost_split_bars(ct_rows, out / "cost_split.png").name
    snap_note = ""
    if snapshot_task is not None:
        from mlprl.experiments.render import snapshot

        chosen = next((r for r in records if r.info["method"] == "progressive"), records[0])
        try:
            figures["fig1"] = snapshot(chosen.path, snapshot_task, out / "fig1_snapshot.png").name
            snap_note = f"{chosen.label} ({chosen.path.name}), task {snapshot_task}"
        except (ValueError, NotImplementedError) as exc:
            snap_note = f"not drawn: {exc}"

    machines = sorted({machine_label(r.info.get("machine", {})) for r in records})
    ev0 = records[0].evaluation
    suite = ev0.get("suite", "?")
    level_label = ev0.get("level_label", "finest")
    n_tasks = len(ev0["policies"]["final"]["tasks"])
    lines = [
        f"# {title}",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} from {len(records)} run(s) with `mlprl report`.",
        "",
        f"- Trained on: {'; '.join(machines)}",
        f"- Environment: {records[0].info['env_id']}, ladder `{records[0].info['ladder']}` levels "
        f"{records[0].info['ladder_levels']} (per-level `gymnasium.make` arguments in each run.json)",
        f"- Evaluation: suite `{suite}` ({n_tasks} tasks), deterministic policy, at {level_label}; "
        + (
            "stable = attitude error within "
            f"{records[0].config.eval.stable_tolerance_deg:g}°, success = stable for at least "
            f"{records[0].config.eval.success_consecutive_steps} consecutive control steps."
            if any("stable_steps" in t for t in ev0["policies"]["final"]["tasks"])
            else "success as the environment reports it (`info[\"success\"]`)."
        ),
        "- Training time: wall seconds of training on the machine above (evaluation and checkpoints "
        "excluded) and lattice-node updates spent (machine independent).",
        "- Several seeds of one method: mean ± half width of the 95% Student-t interval of the mean.",
        *[f"- {n}" for n in notes],
        "",
        "## Table II: comparison of methods",
        "",
        *t2,
        "",
    ]
    if t3:
        lines += ["## Table III: ablation of the progressive method (evaluated at the finest level)", "", *t3]
    if tr:
        lines += ["## Training time to reach plain SAC's final return", "", *tr, ""]
    lines += [
        "## Cost split per level (training)",
        "",
        "Simulation = wall time inside the environments' `reset`/`step`; updates + acting = the rest "
        "of the stage wall time (gradient updates, action selection, bookkeeping).",
        "",
        *ct,
        "",
    ]
    if "cost" in figures:
        lines += [f"![cost split]({figures['cost']})", ""]
    lines += ["## Figures", ""]
    if "fig3" in figures:
        lines += ["Fig. 3: per-task results of the final policies.", "", f"![per-task]({figures['fig3']})", ""]
    lines += [
        "Fig. 4: periodic evaluation (subset of the suite, see each run's config `train.eval_tasks`) "
        "against training wall time and lattice updates; ▼ marks every resolution switch or module "
        "addition (stage start).",
        "",
        f"![curves]({figures['fig4']})",
        "",
    ]
    if "fig1" in figures:
        lines += [f"Fig. 1: final state of one episode of the final policy: {snap_note}.", "",
                  f"![snapshot]({figures['fig1']})", ""]
    elif snap_note:
        lines += [f"Fig. 1: {snap_note}", ""]
    lines += ["## Runs", "", "| Run | Method | Seed | Status | Steps | Checkpoint evaluated |", "|---|---|---|---|---|---|"]
    for r in records:
        lines.append(
            f"| {r.path.name} | {r.info['method']} | {r.info['seed']} | {r.info['status']} | "
            f"{r.info['global_step']} | {r.evaluation.get('checkpoint')} |"
        )
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    atomic_write_json(
        out / "summary.json",
        {"table_ii": t2_rows, "table_iii": t3_rows, "cost_split": ct_rows,
         "time_to_reference": tr_rows, "machines": machines,
         "runs": [str(r.path) for r in records], "figures": figures},
    )
    return report
