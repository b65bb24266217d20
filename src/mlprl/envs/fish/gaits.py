"""Open-loop gaits for checks, benchmarks and demos of the fish environment.

Travelling wave: joint ``j`` (0 = ``spine`` nearest the head, 3 = ``spine03``) gets the action
``a_j(k) = amplitude * sin(2 pi f t_k - j * phase_lag)`` at control step ``k`` (``t_k = 0.2 k`` s),
held for the step. Default: amplitude 1 (full 2 N·m effort), f = 1.25 Hz (four control steps per
period, the finest wave the 0.2 s control step resolves without aliasing) and a phase lag of
pi/4 per joint, so the bending wave runs from head to tail. ``mirror=True`` negates every action
(the mirror image of the gait about the fish's vertical mid-plane).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["GAIT_AMPLITUDE", "GAIT_FREQUENCY_HZ", "GAIT_PHASE_LAG_RAD", "travelling_wave"]

GAIT_AMPLITUDE = 1.0
"""Torque amplitude as a fraction of the effort limit."""
GAIT_FREQUENCY_HZ = 1.25
"""Wave frequency, Hz."""
GAIT_PHASE_LAG_RAD = math.pi / 4
"""Phase lag between consecutive actuated joints, rad."""


def travelling_wave(
    k: int,
    amplitude: float = GAIT_AMPLITUDE,
    frequency_hz: float = GAIT_FREQUENCY_HZ,
    phase_lag_rad: float = GAIT_PHASE_LAG_RAD,
    control_dt_s: float = 0.2,
    mirror: bool = False,
) -> np.ndarray:
    """Action (4,) float32 at control step ``k`` of the travelling-wave gait (module docstring)."""
    if not 0.0 <= amplitude <= 1.0:
        raise ValueError(f"amplitude must be in [0, 1], got {amplitude}")
    t = k * control_dt_s
    a = amplitude * np.sin(2 * math.pi * frequency_hz * t - phase_lag_rad * np.arange(4))
    return (-a if mirror else a).astype(np.float32)
