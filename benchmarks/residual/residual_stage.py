"""Run only the residual stage of a saved progressive run, from its checkpoint at the start of that
stage, with changed method options; log diagnostics through the stage and evaluate Table III.

    python benchmarks/residual/residual_stage.py RUN_DIR --tag NAME [--set key=value ...]
        [--eval-every N] [--diag-every N] [--freeze-critic] [--no-final]

``--set`` replaces method-config entries (``mlprl.rl.method_config.MethodConfig`` fields, e.g.
``residual_bound=1.5``, ``level_steps=[8000,15000]``, ``residual_train_alpha=false``;
dotted for the SAC section: ``sac.n_critics=10``). With ``residual_prior_fraction`` > 0 and a
checkpoint without a prior buffer, the prior buffer is rebuilt from the buffer of the run's
base-stage end checkpoint (the level-0 transitions the resolution change would have kept). Writes
``RUN_DIR/residual/<tag>.json`` (options, diagnostics, periodic evaluations on the run's
``train.eval_tasks``, final step2/step3 on the whole suite; step1/step2 are cached in
``RUN_DIR/residual/start.json``, taken from the run's ``eval/final.json`` or, without it, from
``final_eval.py``'s ``RUN_DIR/residual/final_eval.json``) and the trained method in ``RUN_DIR/residual/<tag>_method``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    attach_prior_buffer,
    diagnostics,
    eval_variant,
    open_with_options,
    parse_sets,
    term_sums,
)


def summary(res: dict) -> dict:
    s = res["summary"]
    return {
        "avg_reward_per_step": s["avg_reward_per_step"],
        "success_ratio": s.get("success_ratio"),
        "terms_per_step": term_sums(res),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--tag", required=True)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--eval-every", type=int, default=0)
    ap.add_argument("--diag-every", type=int, default=250)
    ap.add_argument("--freeze-critic", action="store_true")
    ap.add_argument("--no-final", action="store_true")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    options = parse_sets(args.sets)
    run, method, ckpt = open_with_options(args.run_dir, args.checkpoint, options)
    prior_from = attach_prior_buffer(args.run_dir, method)
    if prior_from is not None:
        print(f"prior buffer: {method.prior_buffer.size} level-{method.prior_level} transitions"
              f" from {prior_from}", flush=True)
    out_dir = args.run_dir / "residual"
    out_dir.mkdir(exist_ok=True)
    start_path = out_dir / "start.json"
    final = args.run_dir / "eval" / "final.json"
    evaluated = out_dir / "final_eval.json"
    if not start_path.is_file() and final.is_file():
        # step 1 and 2 do not depend on the residual module: the run's own final evaluation
        pol = json.loads(final.read_text())["policies"]
        start_path.write_text(json.dumps({v: summary(pol[v]) for v in ("step1", "step2")}))
    elif not start_path.is_file() and evaluated.is_file():
        # a run without its own final evaluation: final_eval.py's step 2 (and step 1 if there)
        done = json.loads(evaluated.read_text())
        start = {v: done[v] for v in ("step1", "step2") if v in done}
        if "step2" in start:
            start["source"] = f"{evaluated.name} ({done.get('checkpoint')})"
            start_path.write_text(json.dumps(start, indent=1))
    if not args.no_final and not start_path.is_file():
        start = {v: summary(eval_variant(run, method, v)) for v in ("step1", "step2")}
        start_path.write_text(json.dumps(start, indent=1))

    if args.freeze_critic:
        inner = method._update_kwargs

        def frozen(plan):
            kw = dict(inner(plan))
            if plan.kind == "residual":
                kw["train_critic"] = False
            return kw

        method._update_kwargs = frozen

    record: dict = {
        "run_dir": str(args.run_dir), "checkpoint": ckpt, "options": options,
        "freeze_critic": args.freeze_critic, "diag": [], "evals": [], "argv": sys.argv[1:],
        "prior_buffer_from": prior_from,
        "prior_buffer_size": None if method.prior_buffer is None else method.prior_buffer.size,
    }
    t0 = time.perf_counter()
    eval_tasks = list(run.config.train.eval_tasks)

    def callback(event) -> bool:
        if type(event).__name__ != "StepEvent" or event.kind != "residual":
            return True
        step = method.stage_step
        if args.diag_every and step % args.diag_every == 0:
            d = diagnostics(method)
            d["stage_step"] = step
            record["diag"].append(d)
            print(f"[{time.perf_counter() - t0:6.0f}s] step {step} " + " ".join(
                f"{k}={v:.3g}" for k, v in d.items() if k != "stage_step"), flush=True)
        if args.eval_every and step % args.eval_every == 0:
            res = eval_variant(run, method, "step3", eval_tasks)
            record["evals"].append({"stage_step": step, **summary(res)})
            print(f"  eval step {step}: {res['summary']['avg_reward_per_step']:.4f}", flush=True)
        return True

    method.train(callback)
    record["train_s"] = time.perf_counter() - t0
    method.save(out_dir / f"{args.tag}_method")
    if not args.no_final:
        record["start"] = json.loads(start_path.read_text())
        record["step3"] = summary(eval_variant(run, method, "step3"))
        s2, s3 = record["start"]["step2"], record["step3"]
        print(f"FINAL {args.tag}: step2 {s2['avg_reward_per_step']:.4f} ({s2['success_ratio']})"
              f" step3 {s3['avg_reward_per_step']:.4f} ({s3['success_ratio']})", flush=True)
    (out_dir / f"{args.tag}.json").write_text(json.dumps(record, indent=1))
    method.close()


if __name__ == "__main__":
    main()
