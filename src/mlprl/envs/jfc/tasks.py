"""Named task sets of the jet task: goal angles in radians."""

from __future__ import annotations

import math

TASK_SETS: dict[str, tuple[float, ...]] = {
    "jfc21": tuple(math.radians(deg) for deg in range(-50, 51, 5)),
}
"""``jfc21``: the paper's 21 attitude-tracking tasks, goals -50 deg to +50 deg by 5 deg (radians)."""

DEFAULT_TASK_SET = "jfc21"
"""Task set that ``reset()`` draws a goal from when no goal is given."""
