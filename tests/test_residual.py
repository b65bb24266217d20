"""Tests of the residual-stage options (docs/method.md, "Residual stage"): bounded residual with an
exact log pi, the pull towards the base and its gradient, the residual's input, the data-only
warm-up, the frozen entropy coefficient, and checkpoints that keep (or, for old runs, default) them."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mlprl.envs.toy import make_toy_ladder
from mlprl.rl.api import MethodConfig, load_method, make_method
from mlprl.rl.config import SACConfig
from mlprl.rl.method_config import LEGACY_RESIDUAL_OPTIONS
from mlprl.rl.multilevel import MultiLevelPolicy
from mlprl.rl.obs import ObsLayout

torch.set_num_threads(1)


def _policy(**kw) -> MultiLevelPolicy:
    torch.manual_seed(0)
    pol = MultiLevelPolicy(ObsLayout(6, 3), 2, 2, (16, 16), (-20.0, 2.0), 3, (8,), -1.0, **kw)
    with torch.no_grad():  # a non-trivial residual module (its heads start at zero)
        for p in pol.residuals[0].parameters():
            p.add_(0.5 * torch.randn_like(p))
    pol.set_active(1, 1)
    return pol


def test_bounded_residual_offset_is_bounded_and_log_pi_exact() -> None:
    beta = 1.5
    pol = _policy(residual_bound=beta)
    with torch.no_grad():
        pol.residuals[0].mean_head.weight.mul_(50.0)  # drive tanh(m) to saturation somewhere
    obs = torch.randn(256, 9)
    mean0, log_std0 = pol.gaussian_params(obs, 1, 0)
    mean, log_std = pol.gaussian_params(obs, 1, 1)
    shift = (mean - mean0) / log_std0.exp()
    assert shift.abs().max() <= beta + 1e-5
    assert shift.abs().max() > 0.9 * beta  # the bound is reached, not just respected
    gen = torch.Generator().manual_seed(1)
    action, log_pi = pol.sample(obs, gen)
    # exact density: one Gaussian in pre-squash space (summed variances), then tanh
    a = action.double().clamp(-1 + 1e-12, 1 - 1e-12)
    u = torch.atanh(a)
    normal = torch.distributions.Normal(mean.double(), log_std.double().exp())
    expected = normal.log_prob(u).sum(-1) - torch.log1p(-a.square()).sum(-1)
    ok = a.abs().max(-1).values < 0.999  # away from the float32 edge of tanh
    assert ok.sum() > 100
    torch.testing.assert_close(log_pi.double()[ok], expected[ok], rtol=1e-3, atol=2e-3)
    expected_log_std = 0.5 * torch.logaddexp(
        2 * log_std0, 2 * pol.residuals[0].gaussian_params(
            torch.cat((pol.windows(obs)[1] - pol.windows(obs)[0], obs[:, 6:]), -1))[1]
    )
    torch.testing.assert_close(log_std, expected_log_std)


def test_bounded_residual_starts_as_a_no_op() -> None:
    pol = _policy(residual_bound=1.0)
    pol.reset_residual(1)
    obs = torch.randn(32, 9)
    assert torch.equal(pol.deterministic(obs, 1, 1), pol.deterministic(obs, 1, 0))


def test_residual_input_window_sees_the_state() -> None:
    """With the filter bypassed, ``filter_residual`` gives the residual module only ``0 + s^i``
    (it cannot see the window); ``window`` gives it the window itself."""
    obs = torch.randn(8, 9)
    other = obs.clone()
    other[:, :6] += 1.0  # a different window, same s^i
    for mode, depends in (("filter_residual", False), ("window", True)):
        pol = _policy(residual_input=mode)
        pol.set_filter_bypassed(0, True)
        d1 = pol.gaussian_params(obs, 1, 1)[0] - pol.gaussian_params(obs, 1, 0)[0]
        d2 = pol.gaussian_params(other, 1, 1)[0] - pol.gaussian_params(other, 1, 0)[0]
        assert (not torch.allclose(d1, d2)) == depends, mode


def _method(**kw):
    sac = SACConfig(
        batch_size=16, hidden_sizes=(16, 16), learning_starts=20, buffer_size=10_000, seed=3
    )
    cfg = MethodConfig(sac=sac, level_steps=(60, 80), filter_steps=30, seed=5, **kw)
    facs = make_toy_ladder((6, 8), max_episode_steps=25)
    return make_method("progressive", facs, cfg), facs


def test_bc_term_value_and_gradient() -> None:
    """The pull towards the base: ``w * mean|Q| * mean_b sum_d (offset_d / std0_d)^2``; for a
    residual whose mean head is a bias b only, d/db_d = w * mean|Q| * mean_b 2 b_d / std0_bd^2."""
    w = 0.7
    method, _ = _method(residual_bc_weight=w, residual_bound=None)
    pol = method.policy
    pol.set_active(1, 1)
    with torch.no_grad():
        pol.residuals[0].mean_head.weight.zero_()
        pol.residuals[0].mean_head.bias.copy_(torch.tensor([0.3, -0.2]))
    obs = torch.randn(64, method.layout.flat_dim)
    loss = method._residual_bc_loss(obs)
    bias = pol.residuals[0].mean_head.bias
    (grad,) = torch.autograd.grad(loss, [bias])
    with torch.no_grad():
        mean0, log_std0 = pol.gaussian_params(obs, 1, 0)
        c_obs = method.learner.critic_obs_fn(obs)
        q = method.learner.critic(c_obs, torch.tanh(mean0)).min(0).values.abs().mean()
        var0 = (2 * log_std0).exp()
        value = w * q * (bias.square() / var0).sum(-1).mean()
        expected = w * q * (2 * bias / var0).mean(0)
    torch.testing.assert_close(loss.detach(), value)
    torch.testing.assert_close(grad, expected)
    assert q > 0 and grad.abs().min() > 0


def test_data_only_warmup_then_critic_then_actor() -> None:
    """``residual_data_warmup`` 0.25 of an 80-step residual stage: no update at all for its first
    20 transitions (critic, actor, alpha unchanged; the first update follows the 20th), then the
    critic burn-in, then everything."""
    method, _ = _method(residual_data_warmup=0.25, residual_critic_warmup=0.5)
    seen: dict[int, tuple[int, torch.Tensor, torch.Tensor]] = {}

    def cb(ev):
        if ev.type == "stage_start" and ev.kind == "residual":
            seen[0] = (method.learner.num_updates, None, None)
        if type(ev).__name__ == "StepEvent" and ev.kind == "residual":
            res_w = torch.cat([p.detach().flatten() for p in method.policy.residuals[0].parameters()])
            crit = torch.cat([p.detach().flatten() for p in method.learner.critic.parameters()])
            seen[method.stage_step] = (method.learner.num_updates, crit.clone(), res_w.clone())

    method.train(cb)
    n0, c0, r0 = seen[1]
    n19, c19, r19 = seen[19]
    assert seen[0][0] == n0 == n19 and torch.equal(c19, c0) and torch.equal(r19, r0)  # data only
    n20, c20, r20 = seen[20]
    assert n20 == n19 + 1 and torch.equal(r20, r19)
    n40, c40, r40 = seen[39]
    assert n40 > n20 and not torch.equal(c40, c20) and torch.equal(r40, r20)  # critic only
    n80, _, r80 = seen[80]
    assert n80 > n40 and not torch.equal(r80, r40)  # then the residual module trains


def test_frozen_alpha_in_residual_stage() -> None:
    method, _ = _method(residual_train_alpha=False, residual_critic_warmup=0.1)
    alphas = []

    def cb(ev):
        if ev.type in ("stage_start", "stage_end") and ev.kind == "residual":
            alphas.append(method.learner.alpha)

    method.train(cb)
    assert len(alphas) == 2 and alphas[0] == alphas[1]
    free, _ = _method(residual_critic_warmup=0.1)
    alphas_free = []

    def cb2(ev):
        if ev.type in ("stage_start", "stage_end") and ev.kind == "residual":
            alphas_free.append(free.learner.alpha)

    free.train(cb2)
    assert alphas_free[0] != alphas_free[1]


def test_options_round_trip_and_old_manifests_default_to_the_paper(tmp_path) -> None:
    kw = dict(residual_input="window", residual_bound=1.5, residual_bc_weight=0.3,
              residual_data_warmup=0.1, residual_train_alpha=False)
    cfg = MethodConfig(**kw)
    back = MethodConfig.from_dict(cfg.to_dict())
    assert back == cfg
    old = cfg.to_dict()
    for key in LEGACY_RESIDUAL_OPTIONS:
        del old[key]
    legacy = MethodConfig.from_dict(old)
    for key, value in LEGACY_RESIDUAL_OPTIONS.items():
        assert getattr(legacy, key) == value

    method, facs = _method(**kw)
    method.train()
    method.save(tmp_path / "m")
    loaded = load_method(tmp_path / "m", facs)
    for key, value in kw.items():
        assert getattr(loaded.config, key) == value
    assert loaded.policy.residual_bound == 1.5 and loaded.policy.residual_input == "window"
    obs = facs[1]().reset(seed=0)[0]
    np.testing.assert_array_equal(method.act(obs), loaded.act(obs))

    # a manifest written before the options existed loads with the old behaviour
    man_path = tmp_path / "m" / "manifest.json"
    man = json.loads(man_path.read_text())
    for key in LEGACY_RESIDUAL_OPTIONS:
        man["config"].pop(key)
    man_path.write_text(json.dumps(man))
    old_loaded = load_method(tmp_path / "m", facs)
    assert old_loaded.policy.residual_bound is None
    assert old_loaded.config.residual_input == "filter_residual"


@pytest.mark.parametrize("bad", [{"residual_bound": 0.0}, {"residual_bc_weight": -1.0},
                                 {"residual_data_warmup": 1.0}, {"residual_input": "raw"}])
def test_invalid_options_rejected(bad) -> None:
    with pytest.raises(ValueError):
        MethodConfig(**bad)
