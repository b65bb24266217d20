"""Experiment 1 of issue 15: is the critic right about the residual's actions off its data?

    python benchmarks/residual/critic_probe.py RUN_DIR --method RUN_DIR/residual/<tag>_method
        [--states 50] [--tag NAME]

Collects ``--states`` fine-level states along stochastic episodes of the trained policy (the
distribution the residual stage's buffer holds), saves each state exactly (simulation, history
window, elapsed steps), and from each rolls out the base policy (step 2: base on the filtered
window) and the composite (step 3) deterministically to the episode horizon. Compares the sign of
the critic's ``Q(s, a_composite) - Q(s, a_base)`` with the sign of the discounted Monte-Carlo
return difference, and records the composite's pre-squash mean shift in units of the base's std.
Writes ``RUN_DIR/residual/probe_<tag>.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import restore, snapshot  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--method", type=Path, required=True)
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--per-episode", type=int, default=5)
    ap.add_argument("--tag", default="probe")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)

    from mlprl.experiments.envs import make_env
    from mlprl.experiments.runner import open_run_checkpoint
    from mlprl.rl.api import load_method

    run, _, _ = open_run_checkpoint(args.run_dir)
    method = load_method(args.method, run._factories())
    pol, learner, layout = method.policy, method.learner, method.layout
    f, r = pol.active
    gamma = learner.config.gamma
    level = run.n_levels - 1
    env = make_env(run.plan, level, run.config.env)
    rng = np.random.default_rng(args.seed)
    horizon = run.config.env.max_episode_steps or 200

    def flat(obs):
        return torch.as_tensor(layout.flatten(obs)).unsqueeze(0)

    def rollout(snap, obs, n_res):
        restore(env, snap)
        ret, disc, steps = 0.0, 1.0, 0
        while True:
            with torch.no_grad():
                a = pol.deterministic(flat(obs), f, n_res)[0].numpy()
            obs, rew, term, trunc, _ = env.step(a.astype(np.float32))
            ret += disc * float(rew)
            disc *= gamma
            steps += 1
            if term or trunc:
                return ret, steps

    rows = []
    ep = 0
    while len(rows) < args.states:
        task = run.tasks[int(rng.integers(len(run.tasks)))]
        obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)), options=task.options)
        picks = set(rng.choice(np.arange(horizon - 10), size=args.per_episode, replace=False).tolist())
        t = 0
        done = False
        while not done and len(rows) < args.states:
            if t in picks:
                snap = snapshot(env)
                x = flat(obs)
                with torch.no_grad():
                    m0, ls0 = pol.gaussian_params(x, f, 0)
                    m1, _ = pol.gaussian_params(x, f, r)
                    c = x if learner.critic_obs_fn is None else learner.critic_obs_fn(x)
                    qb = float(learner.critic(c, torch.tanh(m0)).min(0).values)
                    qc = float(learner.critic(c, torch.tanh(m1)).min(0).values)
                gb, nb = rollout(snap, obs, 0)
                gc, nc = rollout(snap, obs, r)
                restore(env, snap)
                shift = ((m1 - m0) / ls0.exp()).abs().numpy()[0]
                rows.append({"episode": ep, "t": t, "q_base": qb, "q_comp": qc, "mc_base": gb,
                             "mc_comp": gc, "steps": [nb, nc], "shift_std": shift.tolist()})
            with torch.no_grad():
                a = learner.act(layout.flatten(obs), deterministic=False)
            obs, _, term, trunc, _ = env.step(a.astype(np.float32))
            done = term or trunc
            t += 1
        ep += 1
    env.close()
    dq = np.array([x["q_comp"] - x["q_base"] for x in rows])
    dg = np.array([x["mc_comp"] - x["mc_base"] for x in rows])
    shifts = np.array([x["shift_std"] for x in rows])
    out = {
        "n": len(rows),
        "sign_agreement": float(np.mean(np.sign(dq) == np.sign(dg))),
        "critic_prefers_composite": float(np.mean(dq > 0)),
        "mc_prefers_composite": float(np.mean(dg > 0)),
        "mean_dq": float(dq.mean()),
        "mean_dmc": float(dg.mean()),
        "shift_std_mean": float(shifts.mean()),
        "shift_std_median": float(np.median(shifts)),
        "shift_beyond_2std": float(np.mean(shifts > 2.0)),
        "rows": rows,
        "argv": sys.argv[1:],
    }
    (args.run_dir / "residual").mkdir(exist_ok=True)
    (args.run_dir / "residual" / f"probe_{args.tag}.json").write_text(json.dumps(out, indent=1))
    print(json.dumps({k: v for k, v in out.items() if k not in ("rows", "argv")}, indent=1))


if __name__ == "__main__":
    main()
