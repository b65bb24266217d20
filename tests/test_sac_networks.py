"""Hand-written backwards of the SAC networks against autograd on the module-by-module and
formula-by-formula graphs (float64: summation order is the only difference, so 1e-12), and the
direct (no-autograd) critic and Adam paths against the autograd / ``step()`` ones (bit-exact:
same kernels in the same order)."""

from __future__ import annotations

import copy

import pytest
import torch

from mlprl.rl.networks import (
    LOG_SQRT_2PI,
    SquashedGaussianActor,
    TwinQ,
    squashed_gaussian_sample,
    tanh_log_det,
)
from mlprl.rl.sac_fast import adam_step


@pytest.mark.parametrize("hidden", [(7,), (7, 6)])
def test_actor_gaussian_params_values_and_gradients_equal_module_graph(hidden):
    """One-node actor (trunk + merged heads) = trunk modules + two nn.Linear heads + clamp."""
    torch.manual_seed(0)
    actor = SquashedGaussianActor(5, 3, hidden, (-1.0, 0.5)).double()
    obs = torch.randn(9, 5, dtype=torch.float64, requires_grad=True)
    w_mean, w_std = torch.randn(9, 3, dtype=torch.float64), torch.randn(9, 3, dtype=torch.float64)
    mean, log_std = actor.gaussian_params(obs)
    h = actor.trunk(obs)
    mean_ref, log_std_ref = actor.mean_head(h), actor.log_std_head(h).clamp(-1.0, 0.5)
    torch.testing.assert_close(mean, mean_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(log_std, log_std_ref, rtol=1e-12, atol=1e-12)
    inputs = [obs, *actor.parameters()]
    ours = torch.autograd.grad((mean * w_mean).sum() + (log_std * w_std).sum(), inputs)
    ref = torch.autograd.grad((mean_ref * w_mean).sum() + (log_std_ref * w_std).sum(), inputs)
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_squashed_sample_gradients_equal_formula_graph():
    """The one-node sample's backward = autograd through the formulas, |u| up to ~12. Tolerance
    1e-8, not 1e-12: for u < -10 torch's softplus switches to its linear branch (threshold 20 on
    -2u), so autograd's derivative of the log-determinant is -2 exactly where the true one,
    2 tanh(u) (what the node uses), differs by ~1e-9; elsewhere they agree to ~1e-15."""
    g = torch.Generator().manual_seed(1)
    mean = (4 * torch.randn(64, 2, dtype=torch.float64, generator=g)).requires_grad_()
    log_std = torch.randn(64, 2, dtype=torch.float64, generator=g).requires_grad_()
    state = g.get_state()
    action, log_prob = squashed_gaussian_sample(mean, log_std, g)
    g.set_state(state)
    eps = torch.randn(64, 2, dtype=torch.float64, generator=g)
    u = mean + torch.exp(log_std) * eps
    log_prob_ref = (-0.5 * eps.square() - log_std - LOG_SQRT_2PI).sum(-1) - tanh_log_det(u).sum(-1)
    torch.testing.assert_close(action, torch.tanh(u), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(log_prob, log_prob_ref, rtol=1e-12, atol=1e-12)
    w_a, w_lp = torch.randn(64, 2, dtype=torch.float64), torch.randn(64, dtype=torch.float64)
    ours = torch.autograd.grad((action * w_a).sum() + (log_prob * w_lp).sum(), [mean, log_std])
    loss_ref = (torch.tanh(u) * w_a).sum() + (log_prob_ref * w_lp).sum()
    ref = torch.autograd.grad(loss_ref, [mean, log_std])
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-8)


def test_direct_critic_gradients_equal_autograd_node_bit_for_bit():
    """forward_saved + param_grads / input_grads give exactly what the autograd node gives."""
    torch.manual_seed(2)
    twin = TwinQ(5, 2, (16, 16))
    obs, act = torch.randn(32, 5), torch.randn(32, 2, requires_grad=True)
    grad_q = torch.randn(2, 32)
    q = twin(obs, act)
    (q * grad_q).sum().backward()
    q_direct, saved = twin.forward_saved(obs, act.detach())
    grads = twin.param_grads(saved, grad_q)
    assert torch.equal(q.detach(), q_direct)
    for p, g in zip(twin.parameters(), grads, strict=True):
        assert torch.equal(p.grad, g)
    _, saved = twin.forward_saved(obs, act.detach())
    d_obs, d_act = twin.input_grads(saved, grad_q)
    assert d_obs is None and torch.equal(d_act, act.grad)


def test_adam_step_equals_optimizer_step_bit_for_bit():
    """adam_step (the fused kernels called directly) = torch.optim.Adam(fused=True).step()."""
    torch.manual_seed(3)
    ps = [torch.randn(5, 3, requires_grad=True), torch.randn(7, requires_grad=True)]
    qs = [p.detach().clone().requires_grad_(True) for p in ps]
    opt_ref = torch.optim.Adam(ps, lr=1e-3, fused=True)
    opt = torch.optim.Adam(qs, lr=1e-3, fused=True)
    for _ in range(5):
        for p, q in zip(ps, qs, strict=True):
            p.grad = torch.randn_like(p)
            q.grad = p.grad.clone()
        opt_ref.step()
        adam_step(opt)
    for p, q in zip(ps, qs, strict=True):
        assert torch.equal(p, q)
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(opt_ref.state[p][key], opt.state[q][key])


@pytest.mark.parametrize("hidden", [(7,), (7, 6)])
def test_actor_direct_sample_and_param_grads_equal_autograd(hidden):
    """sample_saved + param_grads (no autograd) = autograd through the module graph and the
    formulas, on the first ``rows`` rows of a batch (as SAC uses it on cat(s, s')); float64,
    |u| < 10 so softplus stays on its exact branch: summation order only, 1e-12. The bounds
    (-0.1, 0.1) make the clamp active on some entries (checked), so its mask is exercised."""
    torch.manual_seed(4)
    actor = SquashedGaussianActor(5, 3, hidden, (-0.1, 0.1)).double()
    obs = 2 * torch.randn(12, 5, dtype=torch.float64)
    eps = torch.randn(12, 3, dtype=torch.float64)
    rows = 8
    action, log_prob, saved = actor.sample_saved(obs, eps)
    h = actor.trunk(obs)
    mean, raw = actor.mean_head(h), actor.log_std_head(h)
    clamped = (raw < -0.1) | (raw > 0.1)
    assert clamped[:rows].any() and (~clamped[:rows]).any()
    log_std = raw.clamp(-0.1, 0.1)
    u = mean + torch.exp(log_std) * eps
    assert u.abs().max() < 10
    log_prob_ref = (-0.5 * eps.square() - log_std - LOG_SQRT_2PI).sum(-1) - tanh_log_det(u).sum(-1)
    torch.testing.assert_close(action, torch.tanh(u), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(log_prob, log_prob_ref, rtol=1e-12, atol=1e-12)
    w_a = torch.randn(rows, 3, dtype=torch.float64)
    w_lp = torch.randn(rows, dtype=torch.float64)
    loss = (torch.tanh(u[:rows]) * w_a).sum() + (log_prob_ref[:rows] * w_lp).sum()
    ref = torch.autograd.grad(loss, list(actor.parameters()), retain_graph=True)
    ours = actor.param_grads(saved, w_a, w_lp, rows=rows)
    assert len(ours) == len(ref)
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    # a scalar log-prob weight (SAC's alpha / B) broadcasts over the rows
    ours = actor.param_grads(
        actor.sample_saved(obs, eps)[2], w_a, torch.tensor(0.3, dtype=torch.float64), rows
    )
    loss = (torch.tanh(u[:rows]) * w_a).sum() + 0.3 * log_prob_ref[:rows].sum()
    for a, b in zip(ours, torch.autograd.grad(loss, list(actor.parameters())), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("hidden", "n_critics"), [((7,), 2), ((7, 6), 2), ((7, 6), 3)])
def test_min_action_grads_equal_autograd_of_min_q(hidden, n_critics):
    """min_action_grads (each sample through its minimising critic only) = autograd's action
    gradient of scale * sum(min_j Q_j) and input_grads with the scattered grad_q; float64,
    summation order only (the skipped critics contribute exact zeros), 1e-12."""
    torch.manual_seed(5)
    twin = TwinQ(5, 2, hidden, n_critics=n_critics).double()
    with torch.no_grad():  # equal output biases: which critic is lowest varies by sample
        twin.biases[-1].zero_()
    obs = 3 * torch.randn(40, 5, dtype=torch.float64)
    act = torch.randn(40, 2, dtype=torch.float64, requires_grad=True)
    q = twin(obs, act, param_grads=False)
    q_min, argmin = q.min(0)
    assert len(set(argmin.tolist())) == n_critics  # every critic is the minimum somewhere
    (ref,) = torch.autograd.grad(-0.25 * q_min.sum(), [act])
    _, saved = twin.forward_saved(obs, act.detach())
    ours = twin.min_action_grads(saved, argmin, -0.25)
    torch.testing.assert_close(ours, ref, rtol=1e-12, atol=1e-12)
    _, saved = twin.forward_saved(obs, act.detach())
    grad_q = torch.zeros_like(q).scatter_(0, argmin.unsqueeze(0), -0.25)
    torch.testing.assert_close(ours, twin.input_grads(saved, grad_q)[1], rtol=1e-12, atol=1e-12)


def test_adam_step_of_several_optimizers_equals_each_step_bit_for_bit():
    """adam_step(a, b, c) (groups with equal hyper-parameters merged into one kernel call, step
    counts advanced through one shared block per group) = a.step(); b.step(); c.step(), over
    several steps and through a state_dict round trip (which replaces the step tensors)."""
    torch.manual_seed(6)
    shapes = [[(5, 3), (7,)], [()], [(4, 4)]]
    lrs = [1e-3, 1e-3, 3e-4]  # two share the hyper-parameters, one does not
    ref_params = [[torch.randn(s, requires_grad=True) for s in group] for group in shapes]
    params = [[p.detach().clone().requires_grad_(True) for p in group] for group in ref_params]
    ref_opts = [
        torch.optim.Adam(g, lr=lr, fused=True) for g, lr in zip(ref_params, lrs, strict=True)
    ]
    opts = [torch.optim.Adam(g, lr=lr, fused=True) for g, lr in zip(params, lrs, strict=True)]
    for i in range(6):
        for ref_group, group in zip(ref_params, params, strict=True):
            for p, q in zip(ref_group, group, strict=True):
                p.grad = torch.randn_like(p)
                q.grad = p.grad.clone()
        for opt in ref_opts:
            opt.step()
        adam_step(*opts)
        if i == 3:
            for opt in opts:
                opt.load_state_dict(copy.deepcopy(opt.state_dict()))
    for ref_opt, opt in zip(ref_opts, opts, strict=True):
        for p, q in zip(
            ref_opt.param_groups[0]["params"], opt.param_groups[0]["params"], strict=True
        ):
            assert torch.equal(p, q)
            for key in ("step", "exp_avg", "exp_avg_sq"):
                assert torch.equal(ref_opt.state[p][key], opt.state[q][key])
