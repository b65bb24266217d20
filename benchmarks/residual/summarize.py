"""One line per residual-stage experiment of a run: final step 2 / step 3 on the suite, the
periodic step-3 evaluations, and the diagnostics at the stage's end.

    python benchmarks/residual/summarize.py RUN_DIR [TAG ...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

KEYS = ("alpha", "entropy_est", "residual_log_std", "shift_std_mean_abs", "shift_beyond_2std",
        "corr_offset_minus_base", "critic_prefers_composite", "filter_correction_rel")


def main() -> None:
    run = Path(sys.argv[1])
    tags = sys.argv[2:] or sorted(p.stem for p in (run / "residual").glob("*.json")
                                  if p.stem not in ("start",) and not p.stem.startswith("probe"))
    for tag in tags:
        rec = json.loads((run / "residual" / f"{tag}.json").read_text())
        s2, s3 = rec["start"]["step2"], rec["step3"]
        evals = " ".join(f"{e['avg_reward_per_step']:.2f}" for e in rec["evals"])
        peak = {k: max(d.get(k, 0.0) for d in rec["diag"]) for k in ("shift_std_mean_abs",)}
        end = rec["diag"][-1]
        diag = " ".join(f"{k}={end[k]:.3g}" for k in KEYS if k in end)
        print(f"{tag}: step2 {s2['avg_reward_per_step']:.3f} ({s2['success_ratio']}) -> step3 "
              f"{s3['avg_reward_per_step']:.3f} ({s3['success_ratio']}); evals [{evals}]; "
              f"peak shift {peak['shift_std_mean_abs']:.2f}; end: {diag}")


if __name__ == "__main__":
    main()
