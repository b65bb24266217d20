"""Evaluation metrics of the attitude-tracking task suite (paper Table II) and multi-seed statistics.

Per task (one deterministic episode towards one goal angle):

- average reward per step: the episode's summed reward divided by its number of control steps;
- pre-exit: the episode ended early (``terminated``: attitude error beyond the env's bound, or a
  diverged solver) instead of reaching the horizon;
- stable duration: number of control steps whose attitude error |angle - goal| is within the
  tolerance (paper: 1 degree);
- success: the episode holds the goal within the tolerance for at least ``success_steps``
  (paper: 10) consecutive control steps.

Suite aggregates (one Table II row for one run): the mean over tasks of the average reward per
step (every task weighs the same, however long its episode), the number of pre-exits, the mean
stable duration over tasks, and the success ratio (successful tasks / tasks).

Across seeds, :func:`mean_ci95` gives the mean and the half width of a Student-t 95% interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TaskResult:
    """Metrics of one evaluation episode."""

    goal_deg: float
    """Goal angle of the task in degrees."""
    steps: int
    """Control steps the episode lasted."""
    total_reward: float
    """Sum of the rewards of the episode."""
    avg_reward_per_step: float
    """total_reward / steps."""
    pre_exit: bool
    """The episode terminated before its horizon (error bound exceeded or solver diverged)."""
    diverged: bool
    """The solver diverged during the episode (implies pre_exit)."""
    stable_steps: int
    """Control steps with |angle - goal| <= tolerance (the stable duration)."""
    longest_stable_run: int
    """Longest run of consecutive stable control steps."""
    success: bool
    """longest_stable_run >= the success threshold."""
    final_error_deg: float
    """|angle - goal| at the last control step, in degrees."""
    lattice_updates: int
    """Lattice-node updates the episode cost (0 for environments without a lattice)."""
    wall_s: float
    """Wall seconds the episode took (simulation and policy)."""

    def to_dict(self) -> dict:
        return asdict(self)


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Map angles to [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def longest_true_run(mask: np.ndarray) -> int:
    """Length of the longest run of consecutive True values."""
    best = run = 0
    for value in np.asarray(mask, dtype=bool):
        run = run + 1 if value else 0
        best = max(best, run)
    return best


def task_result(
    goal_rad: float,
    angles_rad: Sequence[float],
    rewards: Sequence[float],
    terminated: bool,
    *,
    diverged: bool = False,
    stable_tolerance_deg: float = 1.0,
    success_steps: int = 10,
    lattice_updates: int = 0,
    wall_s: float = 0.0,
) -> TaskResult:
    """Metrics of one episode from its per-step angles (after each action) and rewards."""
    angles = np.asarray(angles_rad, dtype=np.float64)
    rew = np.asarray(rewards, dtype=np.float64)
    if angles.shape != rew.shape or angles.ndim != 1 or angles.size == 0:
        raise ValueError(
            f"angles_rad and rewards must be equal-length non-empty 1-D sequences, got shapes "
            f"{angles.shape} and {rew.shape}"
        )
    if not (np.all(np.isfinite(rew)) and np.all(np.isfinite(angles))):
        raise ValueError("rewards and angles_rad must be finite (a NaN reached the evaluation)")
    if stable_tolerance_deg <= 0:
        raise ValueError(f"stable_tolerance_deg must be > 0, got {stable_tolerance_deg}")
    if success_steps < 1:
        raise ValueError(f"success_steps must be >= 1, got {success_steps}")
    error_deg = np.degrees(np.abs(wrap_angle(angles - goal_rad)))
    stable = error_deg <= stable_tolerance_deg
    run = longest_true_run(stable)
    return TaskResult(
        goal_deg=float(np.degrees(goal_rad)),
        steps=int(angles.size),
        total_reward=float(rew.sum()),
        avg_reward_per_step=float(rew.mean()),
        pre_exit=bool(terminated),
        diverged=bool(diverged),
        stable_steps=int(stable.sum()),
        longest_stable_run=int(run),
        success=bool(run >= success_steps),
        final_error_deg=float(error_deg[-1]),
        lattice_updates=int(lattice_updates),
        wall_s=float(wall_s),
    )


@dataclass(frozen=True)
class SuiteSummary:
    """One Table II row for one run: aggregates over the tasks of a suite."""

    n_tasks: int
    """Number of tasks evaluated."""
    avg_reward_per_step: float
    """Mean over tasks of the per-task average reward per step."""
    pre_exits: int
    """Number of tasks that ended early."""
    stable_duration: float
    """Mean over tasks of the stable duration (control steps within tolerance)."""
    success_ratio: float
    """Successful tasks / tasks."""
    lattice_updates: int
    """Lattice-node updates spent by the whole evaluation."""

    def to_dict(self) -> dict:
        return asdict(self)


def summarize(results: Sequence[TaskResult]) -> SuiteSummary:
    """Aggregate per-task results into a Table II row."""
    if not results:
        raise ValueError("results must hold at least one task")
    return SuiteSummary(
        n_tasks=len(results),
        avg_reward_per_step=float(np.mean([r.avg_reward_per_step for r in results])),
        pre_exits=int(sum(r.pre_exit for r in results)),
        stable_duration=float(np.mean([r.stable_steps for r in results])),
        success_ratio=float(np.mean([r.success for r in results])),
        lattice_updates=int(sum(r.lattice_updates for r in results)),
    )


def mean_ci95(values: Sequence[float]) -> tuple[float, float | None]:
    """Mean and half width of the two-sided 95% Student-t interval of the mean.

    The half width is ``None`` for a single value (no spread can be estimated), never NaN.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("values must hold at least one number")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"values must be finite, got {x.tolist()}")
    mean = float(x.mean())
    if x.size < 2:
        return mean, None
    from scipy.stats import t as student_t

    half = float(student_t.ppf(0.975, df=x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return mean, half
