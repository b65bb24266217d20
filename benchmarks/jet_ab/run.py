"""Interleaved A/B of an environment's control step: a base commit against this checkout.

    python benchmarks/jet_ab/run.py [--base 4166e3f] [--rounds 3] [--threads 1 2] [--out FILE]
        [--env jfc|fish] [--ladder cpu]

Makes a git worktree of ``--base`` in a temporary folder, then runs
``mlprl bench env --env ENV --ladder LADDER --json`` (default: the jet, ``cpu``) alternately from the base's sources and from
this checkout's (``PYTHONPATH``), each with its own numba cache, at each thread count
(``NUMBA_NUM_THREADS``; the bench's solver uses numba's threads), ``--rounds`` times, after one
untimed warm-up run per side (compilation). Prints, per thread count, the seconds per control
step at each level for every run and the ratio of medians base / new; ``--out`` writes them as
JSON. The machine and its load average are recorded with each run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def bench(src: Path, cache: Path, threads: int, env_name: str = "jfc",
          ladder: str = "cpu") -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache),
               NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, "-m", "mlprl.cli", "bench", "env", "--env", env_name,
                          "--ladder", ladder, "--json"], env=env, check=True,
                         capture_output=True, text=True).stdout
    data = json.loads(out.strip().splitlines()[-1])
    data["loadavg"] = os.getloadavg()[0]
    return data


def step_s(run: dict) -> list[float]:
    """Seconds per control step at each level (the jet bench's ``level0``, ``level1``, ... keys;
    the fish bench's ``levels`` list)."""
    if "levels" in run:
        return [row["seconds_per_control_step"] for row in run["levels"]]
    n = sum(1 for k in run if k.startswith("level") and k[5:].isdigit())
    return [run[f"level{i}"]["seconds_per_control_step"] for i in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="4166e3f")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--env", default="jfc", choices=["jfc", "fish"])
    ap.add_argument("--ladder", default="cpu")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="jet_ab_"))
    base = tmp / "base"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(base),
                    args.base], check=True)
    try:
        sides = {"base": (base / "src", tmp / "cache_base"), "new": (ROOT / "src", tmp / "cache_new")}
        result: dict = {"env": args.env, "ladder": args.ladder, "base": args.base, "new": subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
            text=True).stdout.strip(), "threads": {}}
        for src, cache in sides.values():  # warm-up: compile into each side's cache
            bench(src, cache, 1, args.env, args.ladder)
        for t in args.threads:
            runs: dict = {"base": [], "new": []}
            for _ in range(args.rounds):
                for side, (src, cache) in sides.items():
                    runs[side].append(bench(src, cache, t, args.env, args.ladder))
            med = {s: [statistics.median(step_s(r)[i] for r in runs[s])
                       for i in range(len(step_s(runs[s][0])))] for s in runs}
            result["threads"][str(t)] = {
                "s_per_control_step": {s: [step_s(r) for r in runs[s]] for s in runs},
                "loadavg": {s: [r["loadavg"] for r in runs[s]] for s in runs},
                "ratio_of_medians": [b / n for b, n in zip(med["base"], med["new"], strict=True)],
            }
            ratios = [round(r, 2) for r in result["threads"][str(t)]["ratio_of_medians"]]
            print(f"threads {t}: base {[round(x, 4) for x in med['base']]} s, "
                  f"new {[round(x, 4) for x in med['new']]} s, ratio {ratios}", flush=True)
        from mlprl.experiments.machine import cpu_model

        result["machine"] = cpu_model()
        if args.out:
            args.out.write_text(json.dumps(result, indent=1) + "\n")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)])


if __name__ == "__main__":
    main()
