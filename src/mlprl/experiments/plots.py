"""The report's figures (PNG, matplotlib Agg): per-task bars (Fig. 3) and training curves (Fig. 4).

Inputs are plain data prepared by :mod:`mlprl.experiments.report`, so the plots can be tested and
reused without run folders.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

COLORS = {"progressive": "tab:red", "sac": "tab:blue", "sac-mr": "tab:green", "pid": "tab:gray"}


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def color_of(label: str, index: int) -> str:
    for key in sorted(COLORS, key=len, reverse=True):
        if label == key or label.endswith(" " + key) or label.startswith(key + " "):
            return COLORS[key]
    return f"C{index % 10}"


def task_bars(
    tasks: Sequence[str],
    groups: dict[str, dict[str, np.ndarray]],
    path: str | Path,
    title: str = "Per-task evaluation (Fig. 3)",
) -> Path:
    """Grouped bars per task: average reward per step (top) and stable duration (bottom).

    ``groups[label]["avg_reward_per_step"]`` / ``["stable_steps"]``: arrays (seeds x tasks); bars
    show the mean over seeds, error bars the spread (min..max) when there are several seeds.
    """
    fig = _figure(max(8.0, 0.45 * len(tasks) * max(1, len(groups)) / 2 + 4), 6.0)
    axes = fig.subplots(2, 1, sharex=True)
    x = np.arange(len(tasks))
    n = max(1, len(groups))
    width = 0.8 / n
    for metric, ax, ylabel in (
        ("avg_reward_per_step", axes[0], "avg. reward per step"),
        ("stable_steps", axes[1], "stable duration (steps)"),
    ):
        for i, (label, data) in enumerate(groups.items()):
            values = data.get(metric)
            if values is None:
                continue
            values = np.atleast_2d(np.asarray(values, dtype=np.float64))
            mean = values.mean(axis=0)
            err = None
            if values.shape[0] > 1:
                err = np.vstack([mean - values.min(axis=0), values.max(axis=0) - mean])
            ax.bar(x - 0.4 + width * (i + 0.5), mean, width, yerr=err, label=label,
                   color=color_of(label, i), capsize=2)
        ax.set_ylabel(ylabel)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    axes[1].set_xticks(x, tasks, rotation=90 if len(tasks) > 12 else 0, fontsize=8)
    axes[1].set_xlabel("task (goal)")
    path = Path(path)
    fig.savefig(path)
    return path


def training_curves(
    runs: Sequence[dict[str, Any]],
    path: str | Path,
    title: str = "Evaluation reward during training (Fig. 4)",
) -> Path:
    """Eval reward per step against training wall time (left) and lattice updates (right).

    ``runs``: dicts with ``label``, ``wall_s``, ``lattice_updates``, ``reward`` (arrays of the
    periodic evaluations, in order) and ``switches``: list of ``(wall_s, lattice_updates, text)``
    at every stage start after the first (resolution switch or module addition), drawn as markers
    and dotted lines.
    """
    fig = _figure(12.0, 4.5)
    axes = fig.subplots(1, 2, sharey=True)
    seen: set[str] = set()
    labels = sorted({r["label"] for r in runs})
    for r in runs:
        color = color_of(r["label"], labels.index(r["label"]))
        legend = r["label"] if r["label"] not in seen else None
        seen.add(r["label"])
        for ax, xkey, sw_index in ((axes[0], "wall_s", 0), (axes[1], "lattice_updates", 1)):
            x = np.asarray(r[xkey], dtype=np.float64)
            y = np.asarray(r["reward"], dtype=np.float64)
            if x.size:
                ax.plot(x, y, "-o", ms=3, color=color, label=legend, alpha=0.9)
            for sw in r.get("switches", []):
                ax.axvline(sw[sw_index], color=color, ls=":", lw=1, alpha=0.7)
                if x.size:
                    yi = float(np.interp(sw[sw_index], x, y)) if x.size > 1 else float(y[0])
                    ax.plot([sw[sw_index]], [yi], marker="v", ms=8, color=color)
                    ax.annotate(sw[2], (sw[sw_index], yi), textcoords="offset points",
                                xytext=(2, 6), fontsize=7, color=color)
    axes[0].set_xlabel("training wall time (s)")
    axes[1].set_xlabel("lattice-node updates")
    axes[1].ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    axes[0].set_ylabel("eval. avg. reward per step")
    for ax in axes:
        ax.grid(alpha=0.3)
    if runs:
        axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(title + "; ▼ = resolution switch / module addition")
    path = Path(path)
    fig.savefig(path)
    return path


def cost_split_bars(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Stacked bars per (run group, level): simulation seconds vs the rest (updates, acting)."""
    fig = _figure(max(6.0, 0.9 * len(rows) + 2), 4.0)
    ax = fig.subplots()
    x = np.arange(len(rows))
    sim = np.array([r["sim_s"] for r in rows], dtype=np.float64)
    other = np.array([r["other_s"] for r in rows], dtype=np.float64)
    ax.bar(x, sim, label="simulation", color="tab:orange")
    ax.bar(x, other, bottom=sim, label="updates + acting", color="tab:purple")
    ax.set_xticks(x, [f"{r['group']}\n{r['label']}" for r in rows], fontsize=7)
    ax.set_ylabel("training wall seconds")
    ax.legend(fontsize=8)
    ax.set_title("Cost split per level")
    path = Path(path)
    fig.savefig(path)
    return path
