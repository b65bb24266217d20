"""Named task sets of the jet task: goal angles in radians."""

from __future__ import annotations

import math

TASK_SETS: dict[str, tuple[float, ...]] = {
    "jfc21": tuple(math.radians(deg) for deg in range(-50, 51, 5)),
    "jfc11": tuple(math.radians(deg) for deg in range(-50, 51, 10)),
}
"""``jfc21``: the paper's 21 attitude-tracking tasks, goals -50 deg to +50 deg by 5 deg (radians).
``jfc11``: every other one of them, -50 deg to +50 deg by 10 deg (a cheaper evaluation for slow
machines; the demo's last fallbacks use it, and its report says so)."""

DEFAULT_TASK_SET = "jfc21"
"""Task set that ``reset()`` draws a goal from when no goal is given."""
