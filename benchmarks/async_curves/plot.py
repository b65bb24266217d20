"""Plot the serial against the async rollout learning curves of ``run.sh`` and summarise them.

    python benchmarks/async_curves/plot.py [--runs runs/curves] [--out docs/figures/async_vs_serial]

Reads ``eval/avg_reward_per_step`` (the periodic evaluations on the configs' eval tasks) from each
run's ``metrics.csv``; plots, per ladder, each seed's curve and the per-mode mean against control
steps; writes ``<out>.png`` and ``<out>.json``. The JSON has, per ladder and evaluation step, the
mean and seed standard deviation of each mode and the difference of the means in units of its
standard error (``z``: |z| < 2 at a point means the two modes agree there within seed noise).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
from pathlib import Path


def curve(metrics: Path) -> dict[int, float]:
    out: dict[int, float] = {}
    with metrics.open() as f:
        for row in csv.DictReader(f):
            if row["key"] == "eval/avg_reward_per_step":
                out[int(row["step"])] = float(row["value"])
    return out


def load(runs: Path) -> dict[str, dict[str, dict[int, dict[int, float]]]]:
    """``{ladder: {mode: {seed: {step: value}}}}``."""
    data: dict = {}
    for metrics in sorted(runs.glob("*/*/*/metrics.csv")):
        ladder, mode, name = metrics.parts[-4], metrics.parts[-3], metrics.parts[-2]
        seed = int(name.split("__")[2])
        data.setdefault(ladder, {}).setdefault(mode, {})[seed] = curve(metrics)
    return data


def compare(modes: dict[str, dict[int, dict[int, float]]]) -> list[dict]:
    rows = []
    steps = sorted(set.intersection(*(set(c) for m in modes.values() for c in m.values())))
    for step in steps:
        row: dict = {"step": step}
        for mode, seeds in modes.items():
            vals = [c[step] for c in seeds.values()]
            row[mode] = {"mean": statistics.fmean(vals),
                         "std": statistics.stdev(vals) if len(vals) > 1 else 0.0, "n": len(vals)}
        if {"serial", "async"} <= set(row):
            a, s = row["async"], row["serial"]
            se = math.sqrt(a["std"] ** 2 / a["n"] + s["std"] ** 2 / s["n"])
            row["z"] = (a["mean"] - s["mean"]) / se if se > 0 else 0.0
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("runs/curves"))
    ap.add_argument("--out", type=Path, default=Path("docs/figures/async_vs_serial"))
    ap.add_argument("--machine", default=None, help="CPU named in the title (default: this host)")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mlprl.experiments.machine import cpu_model

    data = load(args.runs)
    if not data:
        raise SystemExit(f"--runs: no run folders under {args.runs}")
    summary = {"machine": args.machine or cpu_model(), "ladders": {}}
    fig, axes = plt.subplots(1, len(data), figsize=(5.5 * len(data), 4), squeeze=False)
    colours = {"serial": "tab:blue", "async": "tab:orange"}
    for ax, (ladder, modes) in zip(axes[0], sorted(data.items()), strict=False):
        for mode, seeds in sorted(modes.items()):
            for _seed, c in sorted(seeds.items()):
                xs = sorted(c)
                ax.plot(xs, [c[x] for x in xs], color=colours.get(mode), alpha=0.3, lw=1)
            common = sorted(set.intersection(*(set(c) for c in seeds.values())))
            ax.plot(common, [statistics.fmean(c[x] for c in seeds.values()) for x in common],
                    color=colours.get(mode), lw=2.2, label=f"{mode} (mean of {len(seeds)} seeds)")
        ax.set_title(f"{ladder} ladder, progressive SAC")
        ax.set_xlabel("control steps")
        ax.set_ylabel("eval reward per step")
        ax.grid(alpha=0.3)
        ax.legend()
        summary["ladders"][ladder] = {
            "seeds": {m: sorted(s) for m, s in modes.items()}, "points": compare(modes)}
    fig.suptitle(f"Serial against async rollout (thin: single seeds) - {summary['machine']}",
                 fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out.with_suffix(".png"), dpi=120)
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=1) + "\n")
    for ladder, s in summary["ladders"].items():
        zs = [p["z"] for p in s["points"] if "z" in p]
        if zs:
            print(f"{ladder}: {len(zs)} points, max |z| {max(abs(z) for z in zs):.2f}, "
                  f"|z| < 2 at {sum(abs(z) < 2 for z in zs)}")


if __name__ == "__main__":
    main()
