"""Tests of ``residual_prior_fraction`` (issue 15, docs/method.md "Fifth round"): the previous
resolution's buffer kept at the resolution change and mixed into the residual stage's critic
batches (RLPD's symmetric sampling), the prior rows' critic input and TD-target action taken from
the previous level's policy (the base alone at level 0), the actor on fine-level states only, the
kept buffer in checkpoints, validation, and the default (0) unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mlprl.envs.toy import make_toy_ladder
from mlprl.experiments.config import PUBLISHED_ALGORITHM_1, ProgressiveSettings
from mlprl.rl.api import MethodConfig, load_method, make_method
from mlprl.rl.buffer import Batch
from mlprl.rl.config import SACConfig
from mlprl.rl.fast_kernels import fused_squashed_gaussian_sample

torch.set_num_threads(1)

BATCH = 16


def _method(fast: bool = True, **kw):
    sac = SACConfig(batch_size=BATCH, hidden_sizes=(16, 16), learning_starts=20,
                    buffer_size=10_000, seed=3, fast_update=fast)
    kw.setdefault("residual_gate_episodes", 0)
    cfg = MethodConfig(sac=sac, level_steps=(40, 60), filter_steps=20, seed=5, **kw)
    facs = make_toy_ladder((6, 8), max_episode_steps=25)
    return make_method("progressive", facs, cfg), facs


def _rows_in(buf, obs: torch.Tensor, actions: torch.Tensor) -> np.ndarray:
    """For each row, whether (obs, action) is a stored transition of ``buf``, exactly."""
    n = buf.size
    o, a = obs.numpy(), actions.numpy()
    stored = np.concatenate((buf.obs[:n], buf.actions[:n]), 1)
    rows = np.concatenate((o, a), 1)
    return np.array([bool((stored == r).all(1).any()) for r in rows])


def _train_until_residual_step(method, step: int) -> None:
    def cb(ev):
        return not (type(ev).__name__ == "StepEvent" and ev.kind == "residual"
                    and method.stage_step >= step)

    method.train(cb)


def _spy(method) -> list[dict]:
    calls: list[dict] = []
    inner = method.learner.update

    def update(batch, **kw):
        rows = method.policy._rows
        calls.append({"batch": batch, "kw": kw,
                      "mask": None if rows is None else rows[0].clone(),
                      "levels": None if rows is None else rows[1:]})
        return inner(batch, **kw)

    method.learner.update = update
    return calls


@pytest.mark.parametrize("fraction, n_prior", [(0.5, 8), (0.3, 4)])
def test_batch_composition_per_source(fraction: float, n_prior: int) -> None:
    """Critic batches hold floor(fraction * B) prior-level rows (all from the kept level-0
    buffer) after B - n fine-level rows (the first rows of the actor's batch); the actor and
    alpha see B fine-level rows only; the burn-in has only the critic call; one update per step."""
    method, _ = _method(residual_prior_fraction=fraction, residual_critic_warmup=0.5)
    _train_until_residual_step(method, 1)  # the base, filter and one residual step
    prior = method.prior_buffer
    assert method.prior_level == 0 and prior.size == 40  # the base stage's 40 transitions
    assert method.prior_rows() == n_prior
    calls = _spy(method)
    counts = []
    for _ in range(3):  # burn-in steps
        before = method.learner.num_updates
        method._update_round(method.stage_plan[method.stage_index])
        counts.append(method.learner.num_updates - before)
    method.stage_step = 31  # past the burn-in (30 of 60 steps)
    before = method.learner.num_updates
    method._update_round(method.stage_plan[method.stage_index])
    counts.append(method.learner.num_updates - before)
    assert counts == [1, 1, 1, 1]
    burn, (critic, actor) = calls[:3], calls[3:]
    for c in [*burn, critic]:
        b, kw, mask = c["batch"], c["kw"], c["mask"]
        assert kw["train_critic"] and not kw["train_actor"] and not kw["train_alpha"]
        assert b.obs.shape[0] == BATCH and c["levels"] == (0, 0)
        assert mask.tolist() == [False] * (BATCH - n_prior) + [True] * n_prior
        from_prior = _rows_in(prior, b.obs, b.actions)
        from_fine = _rows_in(method.buffer, b.obs, b.actions)
        assert from_prior[BATCH - n_prior:].all() and from_fine[: BATCH - n_prior].all()
        assert not from_prior[: BATCH - n_prior].any() and not from_fine[BATCH - n_prior:].any()
    b = actor["batch"]
    assert actor["mask"] is None and not actor["kw"]["train_critic"]
    assert actor["kw"]["train_actor"] and actor["kw"]["train_alpha"]
    assert "extra_actor_loss" in actor["kw"]  # the pull (default 0.01) on fine states
    assert b.obs.shape[0] == BATCH and _rows_in(method.buffer, b.obs, b.actions).all()
    assert torch.equal(critic["batch"].obs[: BATCH - n_prior], b.obs[: BATCH - n_prior])


@pytest.mark.parametrize("fast", [True, False])
def test_prior_rows_target_uses_the_base_action(fast: bool) -> None:
    """Inside ``rows_at``, the prior rows' critic input is the raw coarse window and their TD
    target's next action is the frozen base's sample; the fine rows keep the composite's."""
    method, _ = _method(fast=fast, residual_prior_fraction=0.5)
    _train_until_residual_step(method, 1)
    pol, learner = method.policy, method.learner
    with torch.no_grad():  # a residual that moves the action, so base and composite differ
        for p in pol.residual_parameters(1):
            p.add_(0.3 * torch.randn_like(p))
    fine = method.buffer.sample(BATCH)
    old = method.prior_buffer.sample(BATCH)
    k = BATCH // 2
    mixed = Batch(*(torch.cat((a[:k], b[k:])) for a, b in zip(fine, old, strict=True)))
    mask = torch.arange(BATCH) >= k
    sel = mask.unsqueeze(-1)
    gen_state = learner.generator.get_state()
    alpha = learner.log_alpha.detach().exp()
    with pol.rows_at(mask, 0, 0):
        got = learner.td_target(mixed, alpha)
        c_obs = learner.critic_obs_fn(mixed.obs)
    with torch.no_grad():
        m1, l1 = pol.gaussian_params(mixed.next_obs)
        m0, l0 = pol.gaussian_params(mixed.next_obs, 0, 0)
        assert not torch.allclose(m0[k:], m1[k:])  # the test can see the difference
        gen = torch.Generator().set_state(gen_state)
        mean, log_std = torch.where(sel, m0, m1), torch.where(sel, l0, l1)
        if fast:
            a, logp = fused_squashed_gaussian_sample(mean, log_std, gen)
        else:
            from mlprl.rl.distributions import squashed_gaussian_sample

            a, logp = squashed_gaussian_sample(mean, log_std, gen)
        nxt = torch.where(sel, mixed.next_obs, pol.filtered_obs(mixed.next_obs))
        q = learner._target_min(learner.critic_target(nxt, a))
        want = mixed.rewards + torch.where(
            mixed.terminated > 0.5, 0.0, learner.config.gamma * (q - alpha * logp))
        torch.testing.assert_close(got, want, rtol=0, atol=0)
        assert torch.equal(c_obs[k:], mixed.obs[k:])  # prior rows: the raw coarse window
        assert torch.equal(c_obs[:k], pol.filtered_obs(mixed.obs)[:k])
        # the same batch without rows_at (composite everywhere) gives other prior targets
        learner.generator.set_state(gen_state)
        plain = learner.td_target(mixed, alpha)
        assert torch.equal(plain[:k], got[:k]) and not torch.allclose(plain[k:], got[k:])
    with pytest.raises(ValueError, match="mask of 16 rows"), pol.rows_at(mask, 0, 0):
        pol.sample(mixed.obs[:4])


def test_kept_buffer_round_trips_through_a_checkpoint(tmp_path) -> None:
    """A checkpoint mid-stage holds the prior buffer (rows, level, sampling generator): the
    loaded method has it exactly, and its next mixed update equals the saved method's."""
    method, facs = _method(residual_prior_fraction=0.5, residual_critic_warmup=0.1)
    _train_until_residual_step(method, 20)
    method.save(tmp_path / "mid")
    assert (tmp_path / "mid" / "prior_buffer.npz").is_file()
    loaded = load_method(tmp_path / "mid", facs)
    a, b = method.prior_buffer.state_dict(), loaded.prior_buffer.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            assert np.array_equal(a[key], b[key]), key
        else:
            assert a[key] == b[key], key
    assert loaded.prior_level == method.prior_level == 0
    plan = method.stage_plan[method.stage_index]
    m1 = method._update_round(plan)
    m2 = loaded._update_round(plan)
    assert m1 == m2
    for p, q in zip(method.learner.critic.parameters(), loaded.learner.critic.parameters(),
                    strict=True):
        assert torch.equal(p, q)
    for p, q in zip(method.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    loaded.train()  # and it finishes the stage
    assert loaded.finished


def test_default_keeps_no_prior_and_changes_nothing_before_the_residual_stage(tmp_path) -> None:
    """Default 0: the level change frees the buffer (no prior buffer, none in the checkpoint);
    with the option on, everything up to the residual stage is bit for bit the default's (the
    kept copy draws nothing from any generator), and two default runs agree bit for bit."""
    runs = {}
    for name, kw in (("default", {}), ("again", {}), ("prior", {"residual_prior_fraction": 0.5})):
        method, _ = _method(**kw)
        _train_until_residual_step(method, 1)
        plan = method.stage_plan[method.stage_index]
        assert plan.kind == "residual"
        if name == "prior":
            assert method.prior_buffer is not None
            weights_at_start = [p.detach().clone() for p in method.policy.parameters()]
            critic_at_start = [p.detach().clone() for p in method.learner.critic.parameters()]
            runs[name] = (weights_at_start, critic_at_start, method.buffer.state_dict())
            continue
        assert method.prior_buffer is None and method.prior_level is None
        method.save(tmp_path / name)
        assert not (tmp_path / name / "prior_buffer.npz").exists()
        manifest = (tmp_path / name / "manifest.json").read_text()
        assert "prior_buffer" not in manifest
        runs[name] = ([p.detach().clone() for p in method.policy.parameters()],
                      [p.detach().clone() for p in method.learner.critic.parameters()],
                      method.buffer.state_dict())
        method.train()
        runs[name + "_end"] = [p.detach().clone() for p in method.policy.parameters()]
    # (one residual step has run: its single update is still the default's only when off)
    for p, q in zip(runs["default"][0], runs["again"][0], strict=True):
        assert torch.equal(p, q)
    for p, q in zip(runs["default_end"], runs["again_end"], strict=True):
        assert torch.equal(p, q)
    # before the residual stage's first update the prior run equals the default: compare the
    # buffers (identical transitions) and the base and filter modules (trained identically)
    d, pr = runs["default"][2], runs["prior"][2]
    assert np.array_equal(d["obs"], pr["obs"]) and np.array_equal(d["actions"], pr["actions"])
    n_base = len(list(_method()[0].policy.base.parameters()))
    for p, q in zip(runs["default"][0][:n_base], runs["prior"][0][:n_base], strict=True):
        assert torch.equal(p, q)


def test_validation_names_the_field_and_range() -> None:
    with pytest.raises(ValueError, match=r"MethodConfig.residual_prior_fraction.*\[0, 1\)"):
        MethodConfig(residual_prior_fraction=1.0)
    with pytest.raises(ValueError, match="residual_prior_fraction"):
        MethodConfig(residual_prior_fraction=-0.1)
    with pytest.raises(ValueError, match="residual_prior_fraction"):
        ProgressiveSettings(residual_prior_fraction=1.0)
    with pytest.raises(ValueError, match="residual_prior_fraction must be 0.0 with progressive"):
        ProgressiveSettings(published=True, residual_prior_fraction=0.5)
    assert PUBLISHED_ALGORITHM_1["residual_prior_fraction"] == 0.0
    assert ProgressiveSettings().method_fields()["residual_prior_fraction"] == 0.0
    assert MethodConfig.from_dict(
        {k: v for k, v in MethodConfig().to_dict().items() if k != "residual_prior_fraction"}
    ).residual_prior_fraction == 0.0


def test_second_resolution_change_keeps_the_middle_level() -> None:
    """On three levels, the second resolution change replaces the prior buffer by the middle
    level's transitions (its filter and residual stages), whose rows then take the middle
    level's policy (one filter, one residual module) in the critic's batch."""
    sac = SACConfig(batch_size=BATCH, hidden_sizes=(16, 16), learning_starts=20,
                    buffer_size=10_000, seed=3)
    cfg = MethodConfig(sac=sac, level_steps=(30, 30, 30), filter_steps=20, seed=5,
                       residual_gate_episodes=0, residual_prior_fraction=0.5)
    facs = make_toy_ladder((6, 8, 10), max_episode_steps=25)
    method = make_method("progressive", facs, cfg)

    def cb(ev):
        return not (type(ev).__name__ == "StepEvent" and ev.kind == "residual" and ev.level == 2)

    method.train(cb)
    assert method.prior_level == 1 and method.prior_buffer.size == 50  # 20 filter + 30 residual
    calls = _spy(method)
    method._update_round(method.stage_plan[method.stage_index])
    assert calls[0]["levels"] == (1, 1)
    n = method.prior_rows()
    assert _rows_in(method.prior_buffer, calls[0]["batch"].obs[-n:],
                    calls[0]["batch"].actions[-n:]).all()
