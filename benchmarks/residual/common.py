"""Shared pieces of the residual-stage experiments (issue 15): open a run's checkpoint at the start
of a residual stage with changed method options, evaluate policy variants, diagnostics of the
residual module on buffer states, and exact save/restore of a windowed env's simulation state."""

from __future__ import annotations

import copy
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from mlprl.experiments.evaluate import evaluate_policy
from mlprl.experiments.runner import open_run_checkpoint


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``key=value`` (value parsed as YAML) -> dict; keys are MethodConfig fields, dotted for
    a nested section (``sac.n_critics=10``)."""
    out: dict[str, Any] = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key.strip()] = yaml.safe_load(value)
    return out


def residual_start_checkpoint(run_dir: Path) -> str:
    """Name of the run's checkpoint written when its first filter stage ended (the start of the
    following residual stage)."""
    best = None
    for d in sorted((run_dir / "checkpoints").iterdir()):
        man = d / "method" / "manifest.json"
        if not man.is_file():
            continue
        m = json.loads(man.read_text())
        c = m["counters"]
        plan = m["stage_plan"]
        i = int(c["stage_index"])
        if not c["stage_started"] and i < len(plan) and plan[i]["kind"] == "residual":
            best = d.name
            break
    if best is None:
        raise SystemExit(f"{run_dir}: no checkpoint at the start of a residual stage")
    return best


def open_with_options(run_dir: Path, checkpoint: str | None, options: dict[str, Any]):
    """(run view, method) loaded from ``checkpoint`` (default: the residual-stage start) with the
    manifest's method config entries replaced by ``options``."""
    run_dir = Path(run_dir)
    name = checkpoint or residual_start_checkpoint(run_dir)
    run, info, _ = open_run_checkpoint(run_dir, name)
    tmp = Path(tempfile.mkdtemp(prefix="res_ckpt_"))
    src = info.path / "method"
    dst = tmp / "method"
    shutil.copytree(src, dst)
    man_path = dst / "manifest.json"
    man = json.loads(man_path.read_text())
    for key, value in options.items():
        section = man["config"]
        *path, leaf = key.split(".")  # "sac.n_critics" sets the manifest's sac section
        for part in path:
            section = section.setdefault(part, {})
        section[leaf] = value
    man_path.write_text(json.dumps(man))
    from mlprl.rl.api import load_method

    method = load_method(dst, run._factories())
    shutil.rmtree(tmp, ignore_errors=True)
    return run, method, name


def base_end_checkpoint(run_dir: Path) -> str:
    """Name of the run's checkpoint written when its base stage ended (its buffer holds the
    base stage's level-0 transitions, before the resolution change clears it)."""
    for d in sorted((Path(run_dir) / "checkpoints").iterdir()):
        man = d / "method" / "manifest.json"
        if not man.is_file():
            continue
        m = json.loads(man.read_text())
        c, plan = m["counters"], m["stage_plan"]
        i = int(c["stage_index"])
        if (not c["stage_started"] and 0 < i < len(plan) and plan[i - 1]["kind"] == "base"
                and plan[i]["level"] != plan[i - 1]["level"]):
            return d.name
    raise SystemExit(f"{run_dir}: no checkpoint at the end of the base stage")


def attach_prior_buffer(run_dir: Path, method) -> str | None:
    """For ``residual_prior_fraction`` > 0 on a checkpoint written without a prior buffer: the
    prior buffer a run with the option would have kept at the resolution change, built the same
    way (``_keep_prior_buffer``) from the buffer of the run's base-stage end checkpoint (the
    base stage's own level-0 transitions, all of them). Returns that checkpoint's name."""
    from mlprl.rl.buffer import ReplayBuffer
    from mlprl.rl.checkpoint import read_arrays, read_manifest

    if method.config.residual_prior_fraction <= 0.0 or method.prior_buffer is not None:
        return None
    name = base_end_checkpoint(run_dir)
    d = Path(run_dir) / "checkpoints" / name / "method"
    man = read_manifest(d)
    state = dict(man["buffer"])
    state.update(read_arrays(d, "buffer"))
    base = ReplayBuffer(tuple(state["obs_shape"]), int(state["action_dim"]), int(state["capacity"]))
    base.load_state_dict(state)
    plan = man["stage_plan"]
    i = int(man["counters"]["stage_index"])
    fine = method.buffer
    method.buffer = base
    try:
        method._keep_prior_buffer(int(plan[i - 1]["level"]), int(plan[i]["level"]))
    finally:
        method.buffer = fine
    return name


def eval_variant(run, method, variant: str, task_indices=None, level: int | None = None):
    """Table III metrics of one policy variant (``step1``/``step2``/``step3``) at ``level``
    (default finest) on the suite (or a subset of it)."""
    from mlprl.experiments.envs import make_env

    level = run.n_levels - 1 if level is None else level
    env = make_env(run.plan, level, run.config.env)
    try:
        policy = method.policy_variants()[variant]
        res = evaluate_policy(
            env, policy, run.tasks, run.config.eval, run.family.kind,
            seed=run.config.eval.seed, task_indices=task_indices,
        )
    finally:
        env.close()
    return res


def term_sums(result: dict[str, Any]) -> dict[str, float]:
    """Per-term reward sums over all tasks of one evaluation, divided by the total steps."""
    tot: dict[str, float] = {}
    steps = 0
    for t in result["tasks"]:
        steps += int(t.get("steps", 0) or 0)
        for k, v in (t.get("reward_terms") or {}).items():
            tot[k] = tot.get(k, 0.0) + float(v)
    return {k: v / max(steps, 1) for k, v in tot.items()}


@torch.no_grad()
def diagnostics(method, n: int = 1024) -> dict[str, float]:
    """The residual module on ``n`` buffer states: entropy, shift from the base in base stds,
    correlation of its mean with minus the base's mean, critic preference, filter correction."""
    pol, learner = method.policy, method.learner
    if method.buffer.size == 0:
        return {}
    batch = method.buffer.sample(min(n, method.buffer.size), learner.device)
    obs = batch.obs
    f, r = pol.active
    out: dict[str, float] = {"alpha": learner.alpha, "log_alpha": float(learner.log_alpha)}
    mean0, log_std0 = pol.gaussian_params(obs, f, 0)
    mean, log_std = pol.gaussian_params(obs, f, r)
    _, logp = pol.sample(obs, learner.generator)
    out["entropy_est"] = float(-logp.mean())
    out["base_std"] = float(log_std0.exp().mean())
    if r > 0:
        res = pol.residuals[r - 1]
        hats = pol.windows(obs, f)
        task = obs[..., pol.layout.proprio_dim:]
        seen = hats[r] - hats[r - 1] if pol.residual_input == "filter_residual" else hats[r]
        _, ls_r = res.gaussian_params(torch.cat((seen, task), -1))
        out["residual_log_std"] = float(ls_r.mean())
    shift = (mean - mean0) / log_std0.exp()
    out["shift_std_mean_abs"] = float(shift.abs().mean())
    out["shift_beyond_2std"] = float((shift.abs() > 2.0).float().mean())
    out["offset_mean_abs"] = float((mean - mean0).abs().mean())
    corrs = []
    for d in range(mean.shape[-1]):
        x = (mean - mean0)[:, d].cpu().numpy()
        y = -mean0[:, d].cpu().numpy()
        if x.std() > 1e-12 and y.std() > 1e-12:
            corrs.append(float(np.corrcoef(x, y)[0, 1]))
    out["corr_offset_minus_base"] = float(np.mean(corrs)) if corrs else 0.0
    c_obs = obs if learner.critic_obs_fn is None else learner.critic_obs_fn(obs)
    q_c = learner.actor_q_value(learner.critic(c_obs, torch.tanh(mean)))
    q_b = learner.actor_q_value(learner.critic(c_obs, torch.tanh(mean0)))
    out["critic_prefers_composite"] = float((q_c > q_b).float().mean())
    out["q_composite"] = float(q_c.mean())
    out["q_base"] = float(q_b.mean())
    if f > 0:
        hats = pol.windows(obs, f)
        diff = (hats[f] - hats[f - 1]).norm(dim=-1)
        out["filter_correction_rel"] = float(diff.mean() / hats[f].norm(dim=-1).mean())
        out["filter_correction_abs"] = float(diff.mean())
    return out


# ---------------------------------------------------------------------------------- env state
def _chain(env):
    e = env
    while True:
        yield e
        if not hasattr(e, "env"):
            return
        e = e.env


def snapshot(env) -> dict[str, Any]:
    """Exact state of a windowed, time-limited env: simulation, window and elapsed steps."""
    from mlprl.envs.wrappers import HistoryWindow

    snap: dict[str, Any] = {"sim": copy.deepcopy(env.unwrapped.get_state())}
    for e in _chain(env):
        if isinstance(e, HistoryWindow):
            snap["window"] = e._window.copy()
        if hasattr(e, "_elapsed_steps"):
            snap["elapsed"] = e._elapsed_steps
    return snap


def restore(env, snap: dict[str, Any]) -> None:
    from mlprl.envs.wrappers import HistoryWindow

    env.unwrapped.set_state(copy.deepcopy(snap["sim"]))
    for e in _chain(env):
        if isinstance(e, HistoryWindow):
            e._window[:] = snap["window"]
        if hasattr(e, "_elapsed_steps") and "elapsed" in snap:
            e._elapsed_steps = snap["elapsed"]
