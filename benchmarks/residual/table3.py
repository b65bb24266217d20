"""Table III rows (average reward per step and success ratio of step 1 / 2 / 3 at the finest level)
from run folders' final evaluations and from residual-stage experiments.

    python benchmarks/residual/table3.py RUN_DIR [RUN_DIR ...] [--tag TAG]

Without ``--tag``: each run's ``eval/final.json``; with it: ``RUN_DIR/residual/<tag>.json``
(step 1 / 2 from the residual-stage start, step 3 after the experiment's residual stage). Also
prints the per-step reward terms of step 2 and step 3 (experiment 2)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import term_sums  # noqa: E402


def _ratio(x) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def rows(run_dir: Path, tag: str | None):
    if tag is None:
        pol = json.loads((run_dir / "eval" / "final.json").read_text())["policies"]
        out = {}
        for v in ("step1", "step2", "step3"):
            s = pol[v]["summary"]
            out[v] = {"avg_reward_per_step": s["avg_reward_per_step"],
                      "success_ratio": s.get("success_ratio"), "terms_per_step": term_sums(pol[v])}
        return out
    rec = json.loads((run_dir / "residual" / f"{tag}.json").read_text())
    return {**rec["start"], "step3": rec["step3"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--tag", default=None)
    args = ap.parse_args()
    d3 = []
    for run in args.runs:
        r = rows(run, args.tag)
        cells = " | ".join(
            f"{r[v]['avg_reward_per_step']:.3f} ({_ratio(r[v]['success_ratio'])})"
            for v in ("step1", "step2", "step3") if v in r
        )
        diff = r["step3"]["avg_reward_per_step"] - r["step2"]["avg_reward_per_step"]
        d3.append(diff)
        print(f"| {run.name} | {cells} | {diff:+.3f} |")
        t2, t3 = r["step2"]["terms_per_step"], r["step3"]["terms_per_step"]
        print("    terms/step step2 -> step3: " + ", ".join(
            f"{k} {t2.get(k, 0):.3f}->{t3.get(k, 0):.3f}" for k in t2))
    print(f"mean step3 - step2: {sum(d3) / len(d3):+.3f}")


if __name__ == "__main__":
    main()
