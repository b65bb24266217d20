"""Pictures of a trained policy: episode GIFs (``mlprl render``) and the Fig. 1 snapshot.

Environments with ``render_mode="rgb_array"`` (the jet and fish tasks) draw their own frames: the
velocity-magnitude field with the body and the jet. Environments without a renderer (the toy
task) get a schematic frame drawn here from ``info``: the body at its angle, the goal direction
and the jet (direction and speed from the action); the picture says it is a schematic.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mlprl.experiments.envs import Task, make_env, resolve_level
from mlprl.experiments.evaluate import parse_task, run_episode


def schematic_frame(info: dict[str, Any], action: np.ndarray | None, title: str, size_px: int = 256) -> np.ndarray:
    """An RGB frame of an attitude task from ``info`` (angle, goal) and the last action."""
    import matplotlib.patches
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px / 64, size_px / 64), dpi=64)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-1.2, 1.2)
    ax.set_ylim(-1.2, 1.2)
    ax.set_aspect("equal")
    ax.axis("off")
    angle = float(info.get("angle", 0.0))
    goal = float(info.get("goal", 0.0))
    ax.add_patch(matplotlib.patches.Circle((0, 0), 0.45, color="#b0b0b0"))
    ax.plot([0, math.cos(goal)], [0, math.sin(goal)], "--", color="tab:green", lw=2)
    ax.plot([0, 0.45 * math.cos(angle)], [0, 0.45 * math.sin(angle)], color="black", lw=3)
    a = None if action is None else np.asarray(action, dtype=np.float64).reshape(-1)
    if a is not None and a.size >= 2:  # jet-like actions: (direction, speed)
        speed = (float(np.clip(a[1], -1, 1)) + 1.0) / 2.0
        if speed > 1e-3:
            # the jet leaves the nozzle (at the marker) deflected from the outward radius by a0 * 60°
            nx, ny = 0.45 * math.cos(angle), 0.45 * math.sin(angle)
            jet = angle + math.radians(60.0) * float(np.clip(a[0], -1, 1))
            ax.arrow(nx, ny, 0.6 * speed * math.cos(jet), 0.6 * speed * math.sin(jet),
                     width=0.03, color="tab:red", length_includes_head=True)
    ax.text(-1.15, 1.05, title, fontsize=9)
    ax.text(-1.15, -1.12, f"angle {math.degrees(angle):+.1f}°  goal {math.degrees(goal):+.1f}°  (schematic)", fontsize=8)
    canvas.draw()
    buf = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return buf


class FrameRecorder:
    """Collects one frame every ``every`` control steps during :func:`run_episode`."""

    def __init__(self, native: bool, every: int, title: str) -> None:
        self.native = native
        self.every = max(1, int(every))
        self.title = title
        self.frames: list[np.ndarray] = []
        self._count = 0
        self.last_action: np.ndarray | None = None

    def __call__(self, env: Any, info: dict[str, Any]) -> None:
        if self._count % self.every == 0:
            if self.native:
                self.frames.append(np.asarray(env.render()))
            else:
                self.frames.append(schematic_frame(info, self.last_action, self.title))
        self._count += 1


def record_episode(
    run: Any, method: Any, task: Task, level: int, every: int = 1, final_only: bool = False
) -> tuple[list[np.ndarray], Any]:
    """Frames and trace of one deterministic episode of ``method`` on ``task`` at ``level``
    (every ``every``-th control step, or only the last state with ``final_only``)."""
    native = run.family.renders
    env = make_env(run.plan, level, run.config.env, render_mode="rgb_array" if native else None)
    recorder = FrameRecorder(native, every, f"{run.config.method} {task.label}")

    def policy(obs: dict[str, np.ndarray]) -> np.ndarray:
        action = method.act(obs, deterministic=True)
        recorder.last_action = np.asarray(action)
        return action

    try:
        trace = run_episode(
            env, policy, task.options, seed=run.config.eval.seed,
            on_step=None if final_only else recorder,
        )
        if final_only:
            recorder.every = 1
            recorder(env, trace.last_info)
    finally:
        env.close()
    return recorder.frames, trace


def write_gif(frames: list[np.ndarray], path: str | Path, fps: float) -> Path:
    """Animated, looping GIF of RGB frames."""
    import imageio.v3 as iio

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.stack(frames), duration=1000.0 / fps, loop=0)
    return path


def write_png(frame: np.ndarray, path: str | Path) -> Path:
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.asarray(frame))
    return path


def open_run(run_dir: str | Path, checkpoint: str | None = None) -> tuple[Any, Any]:
    """A :class:`TrainingRun` view of a folder and its method loaded from a checkpoint."""
    from mlprl.experiments.runner import open_run_checkpoint

    run, _info, method = open_run_checkpoint(run_dir, checkpoint)
    return run, method


def render_run(
    run_dir: str | Path,
    task: str,
    out: str | Path,
    level: str | int = "finest",
    checkpoint: str | None = None,
    fps: float = 20.0,
    every: int = 1,
    final_only: bool = False,
) -> tuple[Path, str]:
    """``mlprl render``: a GIF (or, for a ``.png`` path, the last frame) of one episode."""
    run, method = open_run(run_dir, checkpoint)
    try:
        chosen = parse_task(task, run.tasks, run.family.kind)
        idx = resolve_level(level, run.n_levels, "--level")
        frames, trace = record_episode(run, method, chosen, idx, every, final_only)
    finally:
        method.close()
    out = Path(out)
    path = write_png(frames[-1], out) if out.suffix.lower() == ".png" else write_gif(frames, out, fps)
    rewards = np.asarray(trace.rewards)
    summary = (
        f"task {chosen.label}, {rewards.size} steps, reward/step {rewards.mean():.3f}, "
        f"{'pre-exit' if trace.terminated else 'full horizon'}, {len(frames)} frames"
    )
    return path, summary


def snapshot(run_dir: str | Path, task: str, out_png: str | Path) -> Path:
    """Fig. 1: the final policy's frame at the end of one episode of ``task`` at the finest
    level, titled with the run, the task and the episode's reward per step."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out_png = Path(out_png)
    raw = out_png.with_name(out_png.stem + "_raw.png")
    path, summary = render_run(run_dir, task, raw, "finest", None, final_only=True)
    import imageio.v3 as iio

    frame = iio.imread(path)
    h, w = frame.shape[:2]
    fig = Figure(figsize=(max(4.0, 6.0 * w / max(h, 1)), 6.5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.imshow(frame)
    ax.axis("off")
    ax.set_title(f"{Path(run_dir).name}\n{summary}", fontsize=8)
    fig.savefig(out_png)
    raw.unlink(missing_ok=True)
    return out_png
