"""Swimming speed of the reference tail-beat gait per resolution and body-mass model.

Runs :func:`mlprl.envs.fish.gaits.tail_beat` open loop for ``--seconds`` (default 5 s) from rest
at each requested LBM resolution of the ``cpu3`` ladder's set-up (1.2 m x 1.2 m x 0.4 m moving
window; markers retracted by 0.5 cells from 50 cells/m on) and prints one JSON line per run:
mean speed of the head's centre of mass over seconds 2 to the end (m/s and body lengths per
second), the lateral drift, whether the run diverged, the gait's mean action cost per control
step ``S = sum_j |a_j|^0.5`` (s 2 to the end) and the break-even action-cost weight ``4 v / S``
below which swimming straight at the target at that speed pays in FishGym's cruising reward.

    flock /tmp/mlprl-cpu.lock .venv/bin/python benchmarks/fish/gait_speed.py --cells 25 50

Gait specs (``--gait``, several at once) are :func:`mlprl.envs.fish.gaits.gait_action`'s: the
amplitude is the profile or ``A`` (fractions of the 2 N m effort), the frequency ``/hold`` or
``f``. (``--body-mass fishgym`` for FishGym's 8.43 kg fish, ``--interior`` to add the interior fluid's
inertia, ``--added-mass-factor`` for the virtual-mass stabilisation's factor.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from mlprl.envs.fish.env import FishCruisingEnv
from mlprl.envs.fish.gaits import TAIL_BEAT_PROFILE, gait_action, tail_beat
from mlprl.envs.fish.ladders import MUJOCO_LEVEL, _lbm


def measure(
    cells: int | None,
    body_mass: str = "neutral",
    seconds: float = 5.0,
    interior: bool = False,
    added_mass_factor: float = 1.0,
    profile: tuple[float, float, float, float] = TAIL_BEAT_PROFILE,
    gait: str | None = None,
) -> dict:
    """Speed of the tail-beat gait at ``cells`` cells/m (None = the MuJoCo fluid model)."""
    if cells is None:
        level = MUJOCO_LEVEL
    else:
        level = dataclasses.replace(
            _lbm(cells), interior_fluid_inertia=interior, added_mass_factor=added_mass_factor
        )
    env = FishCruisingEnv(level_config=level, body_mass=body_mass)
    env.reset(seed=0)
    steps = int(round(seconds / env.control_dt_s))
    xy = [env.head_position_m.copy()]
    root_sums = []
    diverged = False
    t0 = time.perf_counter()
    for k in range(steps):
        action = tail_beat(k, profile) if gait is None else gait_action(gait, k)
        _, _, terminated, _, info = env.step(action)
        xy.append(env.head_position_m.copy())
        root_sums.append(float(np.sum(np.sqrt(np.abs(np.clip(action, -1.0, 1.0))))))
        if info["diverged"]:
            diverged = True
            break
    wall = time.perf_counter() - t0
    xy = np.asarray(xy)
    k2 = int(round(2.0 / env.control_dt_s))
    out = {
        "cells_per_m": cells,
        "body_mass": body_mass,
        "mass_kg": round(env.skeleton.total_mass_kg, 4),
        "interior_fluid_inertia": interior,
        "added_mass_factor": added_mass_factor,
        "gait": gait or f"beat:{','.join(str(v) for v in profile)}",
        "seconds": seconds,
        "diverged": diverged,
        "wall_s": round(wall, 1),
    }
    if not diverged and len(xy) > k2 + 1:
        d = xy[-1] - xy[k2]
        span = (len(xy) - 1 - k2) * env.control_dt_s
        speed = float(np.hypot(*d) / span)
        out.update(
            speed_m_s=round(speed, 4),
            body_lengths_per_s=round(speed / env.skeleton.body_length_m, 3),
            forward_m=round(float(d[0]), 4),
            lateral_m=round(float(d[1]), 4),
            x_at_1s_steps_m=[round(float(v), 4) for v in xy[:: int(1 / env.control_dt_s), 0]],
        )
        # FishGym's reward per control step is 4 (d_prev - d) / 0.2 s - w sum_j |a_j|^0.5: a
        # fish swimming straight at the target at ``speed`` earns 4 speed of progress per step
        # and pays w S, so the gait pays only below the break-even weight 4 speed / S.
        s_mean = float(np.mean(root_sums[k2:]))
        out.update(sqrt_action_sum=round(s_mean, 4),
                   break_even_cost_weight=round(4.0 * speed / s_mean, 4) if s_mean else None)
    env.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", type=int, nargs="+", default=[25, 50],
                   help="LBM resolutions in cells/m (0 = the MuJoCo fluid model)")
    p.add_argument("--body-mass", nargs="+", default=["neutral"], choices=["neutral", "fishgym"])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--interior", action="store_true")
    p.add_argument("--added-mass-factor", type=float, default=1.0)
    p.add_argument("--gait", nargs="+", default=[None],
                   help="gait specs (mlprl.envs.fish.gaits.gait_action); default the reference")
    a = p.parse_args(argv)
    if a.seconds < 3.0 or a.seconds > 60.0:
        print(f"--seconds must be in [3, 60], got {a.seconds}", file=sys.stderr)
        return 2
    for mass in a.body_mass:
        for cells in a.cells:
            for gait in a.gait:
                row = measure(cells or None, mass, a.seconds, a.interior, a.added_mass_factor,
                              gait=gait)
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
