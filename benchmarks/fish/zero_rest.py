"""Zero torque in still water at one level: one episode, how far anything moved, its return.

The zero-torque policy is the baseline of the reward checks (``reward_check.py``): with the
fish at its spring rest pose and the water at equilibrium, the immersed-boundary force
``2 rho (V - U)`` is zero, so nothing should move and the return is 0 at any action-cost
weight. Prints one JSON line: steps, return, the largest |progress| term, the largest change of
any joint/root coordinate, the largest joint/root velocity and the largest lattice velocity.

    flock /tmp/mlprl-cpu.lock .venv/bin/python benchmarks/fish/zero_rest.py --level 2
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from mlprl.envs.fish.env import FishCruisingEnv


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ladder", default="cpu3")
    p.add_argument("--level", type=int, default=None, help="default: the finest")
    p.add_argument("--steps", type=int, default=50)
    a = p.parse_args(argv)
    env = FishCruisingEnv(ladder=a.ladder, level=a.level)
    env.reset(seed=0, options={"target": (1.0, 0.0)})
    q0 = env.data.qpos.copy()
    ret, progress, steps = 0.0, [0.0], 0
    while steps < a.steps:
        _, r, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
        steps += 1
        ret += r
        progress.append(info["reward_terms"]["progress"])
        if terminated:
            break
    u = env.coupling.sim.macroscopic()[1] if env.coupling is not None else np.zeros(1)
    print(json.dumps({
        "policy": "zero", "ladder": a.ladder, "level": env.level, "steps": steps, "return": ret,
        "max_abs_progress": float(np.max(np.abs(progress))),
        "max_abs_dqpos": float(np.abs(env.data.qpos - q0).max()),
        "max_abs_qvel": float(np.abs(env.data.qvel).max()),
        "max_abs_u_lattice": float(np.abs(u).max())}))
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
