"""``mlprl bench soak``: kill a real training run at random instants, resume it, check the result.

One soak (docs/reliability.md):

1. **Plain reference.** The config is trained once without interruption (``mlprl train``, a
   subprocess); its wall time sets the time scale of the kills and its final policy is the
   uninterrupted result.
2. **Soak.** The same config (same seed) is trained again in a fresh folder and SIGKILLed
   ``kills`` times. The kill instants are drawn uniformly over the reference's training time
   (its first to its last logged step, checkpoint writes and level switches included) and
   mapped to (step, seconds after that step was logged); kill ``i`` comes that long after the
   soaked process logs that step, whichever process (first or resumed) gets there. Each checkpoint file write sleeps
   ``delay_s`` first (``MLPRL_CHECKPOINT_FILE_DELAY_S``), so that kills land inside checkpoint
   writes, and inside the stage-end checkpoints of level switches, often. After every kill the
   run is resumed with ``mlprl train --resume``; the last process runs to the end.
3. **Cut reference.** A resume starts a fresh episode (a simulation state is not saved), so the
   soaked run's data differ from the plain reference from the first resume on. The config is
   trained once more without interruption, abandoning its running episode at exactly the steps
   the soak resumed from (``MLPRL_SOAK_EPISODE_CUTS``): everything else a resume restores
   (networks, optimisers, entropy coefficient, replay buffer, every RNG, counters) must then give
   a bit-identical policy.

Checks: the run finishes with the planned step count; every checkpoint on disk passes its
checksums and loads; the newest good checkpoint never moves back from one kill to the next and
every resume loads it; each kill loses at most one checkpoint interval (steps logged before the
kill minus the step resumed from); ``metrics.csv`` has no duplicated (step, key) row and exactly
the rows of the cut reference, and TensorBoard the same steps per tag as ``metrics.csv``; the
final policy equals the cut reference's bit for bit (and, for information, the plain
reference's).

The children run with ``train.log_every_steps=1`` so that every step leaves a row and the loss
per kill is measured to the step.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SOAK_OVERRIDES = ("train.log_every_steps=1",)
"""Overrides every soak child gets (a metrics row per step: exact loss figures)."""

CLOCK_KEYS = ("charts/sps", "charts/train_wall_s")
"""Metric keys that measure wall time (differ between runs; compared by (step, key) only)."""


def _train_cmd(config: str, overrides: list[str], out: Path) -> list[str]:
    cmd = [sys.executable, "-m", "mlprl.cli", "train", config, "--out", str(out), "--quiet",
           "--no-final-eval"]
    for o in [*overrides, *SOAK_OVERRIDES]:
        cmd += ["--set", o]
    return cmd


def _resume_cmd(run_dir: Path) -> list[str]:
    return [sys.executable, "-m", "mlprl.cli", "train", "--resume", str(run_dir), "--quiet",
            "--no-final-eval"]


def _child_env(extra: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("MLPRL_CHECKPOINT_FILE_DELAY_S", "MLPRL_SOAK_EPISODE_CUTS")}
    env.update(PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env.update(extra)
    return env


def _run_dir(out: Path) -> Path | None:
    found = [p for p in out.glob("*") if p.is_dir() and not p.name.startswith(".")]
    return found[0] if found else None


def _last_step(metrics: Path) -> int | None:
    """Step of the last complete row of ``metrics.csv`` (read from its tail)."""
    try:
        with open(metrics, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            tail = fh.read().decode("utf-8", errors="replace")
    except OSError:
        return None
    lines = tail.split("\n")
    complete = lines[:-1]  # the text after the last newline may be a cut line
    for line in reversed(complete):
        head = line.split(",", 1)[0]
        if head.isdigit():
            return int(head)
    return None


def _last_keys(metrics: Path) -> set[str]:
    """Keys of the rows of the last logged step (from the file's tail)."""
    try:
        with open(metrics, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - 4096))
            lines = fh.read().decode("utf-8", errors="replace").split("\n")[:-1]
    except OSError:
        return set()
    rows = [p for p in (line.split(",") for line in lines) if len(p) == 7 and p[0].isdigit()]
    return {p[5] for p in rows if p[0] == rows[-1][0]} if rows else set()


def _wait(proc: subprocess.Popen, timeout_s: float) -> int:
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise RuntimeError(f"a soak child ran past {timeout_s:.0f} s: {' '.join(proc.args)}") from None


def _timeline(proc: subprocess.Popen, out: Path, timeout_s: float) -> tuple[list[tuple[float, int]], float]:
    """Run ``proc`` to its end, polling its ``metrics.csv``: ([(seconds since start, step first
    seen then)], total seconds)."""
    t0 = time.monotonic()
    seen: list[tuple[float, int]] = []
    run = None
    while proc.poll() is None:
        run = run or _run_dir(out)
        step = _last_step(run / "metrics.csv") if run is not None else None
        if step is not None and (not seen or step > seen[-1][1]):
            seen.append((time.monotonic() - t0, step))
        if time.monotonic() - t0 > timeout_s:
            proc.kill()
            proc.wait()
            raise RuntimeError(f"the reference run ran past {timeout_s:.0f} s")
        time.sleep(0.01)
    return seen, time.monotonic() - t0


def _reference(config: str, overrides: list[str], out: Path, env: dict[str, str],
               timeout_s: float, log: Any) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    with open(out.parent / f"{out.name}.log", "w") as fh:
        proc = subprocess.Popen(_train_cmd(config, overrides, out), stdout=fh, stderr=fh,
                                env=_child_env(env))
        seen, total = _timeline(proc, out, timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"the reference run {out} exited with {proc.returncode}")
    run = _run_dir(out)
    info = json.loads((run / "run.json").read_text())
    startup = seen[0][0] if seen else total
    log(f"{out.name}: {info['global_step']} steps in {total:.1f} s (start-up {startup:.1f} s)")
    return {"run_dir": run, "wall_s": total, "startup_s": startup, "steps": int(info["global_step"]),
            "timeline": seen}


def kill_targets(timeline: list[tuple[float, int]], kills: int, rng: random.Random) -> list[tuple[int, float]]:
    """``kills`` instants drawn uniformly over the reference's training (from its step 1 to its
    last logged step), each as (step reached, seconds after reaching it), in time order. The
    time to step 1 is left out: it holds the one-time compilation of the simulation kernels
    (a minute on a fresh cache), which the resumed processes do not repeat."""
    timeline = [p for p in timeline if p[1] >= 1] or timeline
    t_first, t_last = timeline[0][0], timeline[-1][0]
    targets = []
    for t in sorted(rng.uniform(t_first, t_last) for _ in range(kills)):
        when, step = max((p for p in timeline if p[0] <= t), key=lambda p: p[0])
        targets.append((step, t - when))
    return targets


def _stat(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _classify(run: Path | None, started_step: int, before: tuple | None) -> dict[str, Any]:
    """What the killed process was doing (from what it left on disk; ``before``: the stat of
    ``metrics.csv`` when the process started: unchanged means it logged nothing yet)."""
    if run is None:
        return {"phase": "before the run folder existed", "progress_step": 0, "in_checkpoint_write": False,
                "at_stage_switch": False}
    ck = run / "checkpoints"
    writing = any(ck.glob(".tmp-*")) if ck.is_dir() else False
    metrics = run / "metrics.csv"
    fresh = before is None or _stat(metrics) != before
    progress = _last_step(metrics) if fresh else started_step
    keys = _last_keys(metrics) if fresh else set()
    switch = bool(keys & {"stage/end", "stage/start"})
    if writing:
        phase = "checkpoint write at a stage switch" if switch else "checkpoint write"
    elif switch:
        phase = "stage switch"
    elif progress is None or progress <= started_step:
        phase = "start-up or resume"
    else:
        phase = "training"
    return {"phase": phase, "progress_step": progress or 0, "in_checkpoint_write": writing,
            "at_stage_switch": switch}


def _newest_good(run: Path | None) -> int | None:
    from mlprl.experiments.runfolder import CheckpointStore

    if run is None or not (run / "checkpoints").is_dir():
        return None
    store = CheckpointStore.__new__(CheckpointStore)  # read-only view: no mkdir, no pruning
    store.root, store.keep_periodic = run / "checkpoints", 1
    info, _ = store.newest_good()
    return None if info is None else info.step


def _soak(config: str, overrides: list[str], out: Path, kills: int, rng: random.Random,
          ref: dict[str, Any], env: dict[str, str], interval: int, timeout_s: float,
          log: Any) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    targets = kill_targets(ref["timeline"], kills, rng)
    records: list[dict[str, Any]] = []
    run: Path | None = None
    resumed_step = 0
    logf = open(out.parent / f"{out.name}.log", "w")  # noqa: SIM115
    t_soak = time.monotonic()
    try:
        for i in range(kills + 1):
            if run is None:
                cmd = _train_cmd(config, overrides, out)
            else:
                cmd = _resume_cmd(run)
            expected = _newest_good(run) if run is not None else 0
            before = _stat(run / "metrics.csv") if run is not None else None
            proc = subprocess.Popen(cmd, stdout=logf, stderr=logf, env=_child_env(env))
            t0 = time.monotonic()
            if i == kills:  # the last process runs to the end
                code = _wait(proc, timeout_s)
                records.append({"process": i, "expected_resume_step": expected, "exit_code": code})
                break
            target, delay = targets[i]
            ready = None  # when the process has logged the target step (fresh rows only)
            while proc.poll() is None and (ready is None or time.monotonic() - ready < delay):
                if ready is None:
                    where = run or _run_dir(out)
                    if where is not None and (run is None or _stat(where / "metrics.csv") != before):
                        step = _last_step(where / "metrics.csv") or 0
                        if step >= target and step > (expected or 0):
                            ready = time.monotonic()
                time.sleep(0.005)
            if proc.poll() is not None:  # finished before its kill came: nothing left to kill
                records.append({"process": i, "expected_resume_step": expected,
                                "exit_code": proc.returncode, "finished_before_kill": True})
                break
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            killed_at = time.monotonic() - t0
            run = run or _run_dir(out)
            rec = {"process": i, "expected_resume_step": expected, "kill_after_s": killed_at,
                   "target_step": target, "delay_after_target_s": delay, **_classify(run, resumed_step, before)}
            good = _newest_good(run)
            rec["newest_good_after_kill"] = good
            rec["lost_steps"] = max(0, rec["progress_step"] - (good or 0))
            records.append(rec)
            resumed_step = good or 0
            log(f"kill {i + 1}/{kills} after {killed_at:.2f} s: {rec['phase']}, step "
                f"{rec['progress_step']}, newest good checkpoint {good}, lost {rec['lost_steps']}")
    finally:
        logf.close()
    return {"run_dir": run or _run_dir(out), "records": records,
            "wall_s": time.monotonic() - t_soak, "interval": interval}


def _metric_rows(run: Path) -> list[dict[str, Any]]:
    from mlprl.experiments.runfolder import read_metrics

    return read_metrics(run / "metrics.csv")


def _tb_steps(run: Path) -> dict[str, list[int]]:
    import logging

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logging.getLogger("tensorboard").setLevel(logging.ERROR)  # the purge after each resume is expected
    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0}, purge_orphaned_data=True)
    acc.Reload()
    return {tag: sorted(e.step for e in acc.Scalars(tag)) for tag in acc.Tags()["scalars"]}


def _final_tensors(run: Path) -> dict[str, Any]:
    from mlprl.experiments.runfolder import read_json
    from mlprl.rl.checkpoint import read_tensors

    name = read_json(run / "checkpoints" / "latest.json")["name"]
    return read_tensors(run / "checkpoints" / name / "method", "learner")


def _flatten(state: Any, prefix: str = "") -> dict[str, Any]:
    import torch

    out: dict[str, Any] = {}
    if isinstance(state, dict):
        for k, v in state.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(state, (list, tuple)):
        for k, v in enumerate(state):
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(state, torch.Tensor):
        out[prefix[:-1]] = state
    else:
        out[prefix[:-1]] = state
    return out


def compare_policies(a: Path, b: Path) -> dict[str, Any]:
    """Compare the learner state (networks, optimisers, entropy) of two runs' final checkpoints."""
    import torch

    fa, fb = _flatten(_final_tensors(a)), _flatten(_final_tensors(b))
    if set(fa) != set(fb):
        return {"identical": False, "entries": len(fa), "differing": sorted(set(fa) ^ set(fb))[:5],
                "max_abs_diff": None}
    differing, worst = [], 0.0
    for k in sorted(fa):
        x, y = fa[k], fb[k]
        if isinstance(x, torch.Tensor):
            same = x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y)
            if not same:
                differing.append(k)
                if x.shape == y.shape and x.is_floating_point():
                    worst = max(worst, float((x.double() - y.double()).abs().max()))
        elif x != y:
            differing.append(k)
    return {"identical": not differing, "entries": len(fa), "differing": differing[:5],
            "n_differing": len(differing), "max_abs_diff": worst}


def _check_checkpoints(run: Path) -> dict[str, Any]:
    """Every checkpoint folder on disk: checksums, then a full load of the method."""
    from mlprl.experiments.runner import open_run_checkpoint

    names = sorted(p.name for p in (run / "checkpoints").glob("step-*") if p.is_dir())
    bad = []
    for name in names:
        try:
            _, info, method = open_run_checkpoint(run, name)
            method.close()
        except Exception as exc:  # noqa: BLE001 - every failure is a finding
            bad.append(f"{name}: {type(exc).__name__}: {exc}")
    leftovers = sorted(p.name for p in (run / "checkpoints").glob(".tmp-*"))
    return {"checkpoints_on_disk": len(names), "unreadable": len(bad), "unreadable_list": bad,
            "temporary_leftovers": leftovers}


def _check_metrics(soak: Path, ref: Path) -> dict[str, Any]:
    rows = _metric_rows(soak)
    pairs = [(r["step"], r["key"]) for r in rows]
    seen: set[tuple[int, str]] = set()
    dups = []
    for p in pairs:
        if p in seen:
            dups.append(p)
        seen.add(p)
    ref_rows = _metric_rows(ref)
    ref_pairs = {(r["step"], r["key"]) for r in ref_rows}
    missing = sorted(ref_pairs - seen)
    extra = sorted(seen - ref_pairs)
    ref_values = {(r["step"], r["key"]): r["value"] for r in ref_rows}
    values = {(r["step"], r["key"]): r["value"] for r in rows}
    value_diffs = [p for p in seen & ref_pairs if p[1] not in CLOCK_KEYS and ref_values[p] != values[p]]
    steps = sorted(r["step"] for r in rows if r["key"] == "charts/train_wall_s")
    top = max(steps) if steps else 0
    step_gaps = sorted(set(range(1, top + 1)) - set(steps))
    backwards = sum(1 for a, b in zip(pairs, pairs[1:], strict=False) if b[0] < a[0])
    tb = _tb_steps(soak)
    by_key: dict[str, list[int]] = {}
    for r in rows:
        by_key.setdefault(r["key"], []).append(r["step"])
    tb_dups = sum(len(v) - len(set(v)) for v in tb.values())
    tb_mismatch = sorted(k for k in set(by_key) | set(tb) if sorted(by_key.get(k, [])) != tb.get(k, []))
    return {
        "rows": len(rows), "duplicated_rows": len(dups), "duplicated_examples": dups[:5],
        "rows_missing_vs_reference": len(missing), "missing_examples": missing[:5],
        "rows_extra_vs_reference": len(extra), "extra_examples": extra[:5],
        "values_differing_vs_reference": len(value_diffs),
        "value_diff_examples": sorted(value_diffs)[:5],
        "steps_logged": len(steps), "steps_missing": len(step_gaps), "step_rows_backwards": backwards,
        "tb_tags": len(tb), "tb_duplicated_steps": tb_dups, "tb_tags_differing_from_csv": tb_mismatch[:5],
        "n_tb_tags_differing": len(tb_mismatch),
    }


def run_soak(
    config: str,
    overrides: list[str] | None = None,
    kills: int = 20,
    seed: int = 0,
    out: str | Path = "soak",
    delay_s: float = 0.2,
    timeout_s: float = 1800.0,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run one soak (see the module docstring); writes ``summary.json`` and ``summary.md``
    under ``out`` and returns the summary."""
    from mlprl.errors import require
    from mlprl.experiments.config import load_config
    from mlprl.experiments.machine import machine_info

    require(kills >= 1, "--kills", "an integer >= 1", kills)
    require(math.isfinite(delay_s) and 0.0 <= delay_s <= 10.0, "--delay", "in [0, 10] seconds", delay_s)
    overrides = list(overrides or [])
    cfg = load_config(config, [*overrides, *SOAK_OVERRIDES])  # fail early on a bad config
    interval = int(cfg.train.checkpoint_every_steps)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {str(out)!r} exists and is not empty; give a fresh folder")
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)

    def log(msg: str) -> None:
        if not quiet:
            print(f"soak: {msg}", file=sys.stderr, flush=True)

    delay_env = {"MLPRL_CHECKPOINT_FILE_DELAY_S": repr(float(delay_s))}
    t_start = time.monotonic()
    plain = _reference(config, overrides, out / "reference-plain", delay_env, timeout_s, log)
    soak = _soak(config, overrides, out / "soak", kills, rng, plain, delay_env, interval,
                 timeout_s, log)
    run = soak["run_dir"]
    records = soak["records"]
    kill_recs = [r for r in records if "kill_after_s" in r]
    resume_steps = sorted({int(r["newest_good_after_kill"] or 0) for r in kill_recs})
    cuts = {"MLPRL_SOAK_EPISODE_CUTS": ",".join(str(s) for s in resume_steps)}
    cut = _reference(config, overrides, out / "reference-cut", cuts, timeout_s, log)

    info = json.loads((run / "run.json").read_text())
    last = records[-1]
    resumes = info.get("resumes", [])
    loaded = [int(r["step"]) for r in resumes]
    expected = [int(r["expected_resume_step"]) for r in records[1:]]
    goods = [int(r["newest_good_after_kill"] or 0) for r in kill_recs]
    regressions = sum(1 for a, b in zip(goods, goods[1:], strict=False) if b < a)
    regressions += sum(1 for a, b in zip(loaded, loaded[1:], strict=False) if b < a)
    lost = [int(r["lost_steps"]) for r in kill_recs]
    phases: dict[str, int] = {}
    for r in kill_recs:
        phases[r["phase"]] = phases.get(r["phase"], 0) + 1
    ckpts = _check_checkpoints(run)
    metrics = _check_metrics(run, cut["run_dir"])
    vs_cut = compare_policies(run, cut["run_dir"])
    vs_plain = compare_policies(run, plain["run_dir"])
    plain_vs_cut = compare_policies(plain["run_dir"], cut["run_dir"])
    finished = last.get("exit_code") == 0 and info.get("status") == "finished" and int(
        info["global_step"]) == plain["steps"]
    summary = {
        "config": config,
        "overrides": overrides + list(SOAK_OVERRIDES),
        "seed": seed,
        "kills_planned": kills,
        "kills_done": len(kill_recs),
        "checkpoint_interval_steps": interval,
        "checkpoint_file_delay_s": delay_s,
        "total_steps": plain["steps"],
        "reference_timeline": {"points": len(plain["timeline"]), "first": plain["timeline"][0],
                               "last": plain["timeline"][-1]},
        "kill_targets": [list(t) for t in kill_targets(plain["timeline"], kills, random.Random(seed))],
        "reference_wall_s": plain["wall_s"],
        "soak_wall_s": soak["wall_s"],
        "total_wall_s": time.monotonic() - t_start,
        "finished": bool(finished),
        "final_status": info.get("status"),
        "final_global_step": int(info["global_step"]),
        "kill_phases": phases,
        "lost_steps_per_kill": lost,
        "max_lost_steps": max(lost) if lost else 0,
        "mean_lost_steps": (sum(lost) / len(lost)) if lost else 0.0,
        "kills_losing_more_than_one_interval": sum(1 for x in lost if x > interval),
        "step_counter_regressions": regressions,
        "resumes_recorded": len(resumes),
        "resumes_loading_newest_good": sum(
            1 for a, b in zip(loaded, [e for e in expected if e is not None], strict=False) if a == b
        ),
        "resume_steps": loaded,
        "checkpoints": ckpts,
        "metrics": metrics,
        "policy_vs_cut_reference": vs_cut,
        "policy_vs_plain_reference": vs_plain,
        "plain_vs_cut_reference": plain_vs_cut,
        "kills": records,
        "machine": machine_info(),
        "run_dirs": {"soak": str(run), "plain": str(plain["run_dir"]), "cut": str(cut["run_dir"])},
    }
    summary["passed"] = bool(
        finished
        and summary["kills_done"] == kills
        and ckpts["unreadable"] == 0
        and regressions == 0
        and summary["kills_losing_more_than_one_interval"] == 0
        and metrics["duplicated_rows"] == 0
        and metrics["rows_missing_vs_reference"] == 0
        and metrics["rows_extra_vs_reference"] == 0
        and metrics["steps_missing"] == 0
        and metrics["tb_duplicated_steps"] == 0
        and metrics["n_tb_tags_differing"] == 0
        and vs_cut["identical"]
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    (out / "summary.md").write_text(summary_markdown(summary))
    return summary


def summary_markdown(s: dict[str, Any]) -> str:
    """The soak's figures as a markdown table."""
    m, c = s["metrics"], s["checkpoints"]
    rows = [
        ("config", f"`{s['config']}` " + " ".join(f"`--set {o}`" for o in s["overrides"])),
        ("kills (done / planned)", f"{s['kills_done']} / {s['kills_planned']}"),
        ("kill phases", ", ".join(f"{k}: {v}" for k, v in sorted(s["kill_phases"].items()))),
        ("run finished", f"{s['finished']} ({s['final_global_step']} of {s['total_steps']} steps)"),
        ("checkpoints on disk / unreadable", f"{c['checkpoints_on_disk']} / {c['unreadable']}"),
        ("step-counter regressions", str(s["step_counter_regressions"])),
        ("steps lost per kill (max, mean; interval)",
         f"{s['max_lost_steps']}, {s['mean_lost_steps']:.1f}; {s['checkpoint_interval_steps']}"),
        ("kills losing more than one interval", str(s["kills_losing_more_than_one_interval"])),
        ("metrics.csv rows: duplicated / missing / extra vs cut reference",
         f"{m['duplicated_rows']} / {m['rows_missing_vs_reference']} / {m['rows_extra_vs_reference']}"),
        ("steps without a row", str(m["steps_missing"])),
        ("TensorBoard: duplicated steps / tags differing from metrics.csv",
         f"{m['tb_duplicated_steps']} / {m['n_tb_tags_differing']}"),
        ("final policy = cut reference (bit for bit)", str(s["policy_vs_cut_reference"]["identical"])),
        ("final policy = plain reference (bit for bit)",
         f"{s['policy_vs_plain_reference']['identical']} (max abs diff "
         f"{s['policy_vs_plain_reference']['max_abs_diff']})"),
        ("wall time: reference run / soak / all", f"{s['reference_wall_s']:.0f} s / {s['soak_wall_s']:.0f} s / "
         f"{s['total_wall_s']:.0f} s"),
        ("machine", f"{s['machine'].get('cpu', '?')}, {s['machine'].get('cores', '?')} cores"),
        ("passed", str(s["passed"])),
    ]
    lines = ["| figure | value |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines) + "\n"
