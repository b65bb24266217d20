"""Hand-written backwards of the SAC networks against autograd on the module-by-module and
formula-by-formula graphs (float64: summation order is the only difference, so 1e-12), the
direct (no-autograd) critic and Adam paths against the autograd / ``step()`` ones (bit-exact:
same kernels in the same order), and the networks' plain forwards (``fast=False``: no custom
autograd Function anywhere in their graphs) against their fused ones."""

from __future__ import annotations

import copy

import pytest
import torch

from mlprl.rl.actor import SquashedGaussianActor
from mlprl.rl.config import SACConfig
from mlprl.rl.critic import TwinQ
from mlprl.rl.distributions import LOG_SQRT_2PI, tanh_log_det
from mlprl.rl.fast_kernels import (
    actor_param_grads,
    actor_sample_saved,
    critic_forward_saved,
    critic_input_grads,
    critic_min_action_grads,
    critic_param_grads,
    fused_squashed_gaussian_sample,
)
from mlprl.rl.multilevel import MultiLevelPolicy
from mlprl.rl.obs import ObsLayout
from mlprl.rl.sac import SAC
from mlprl.rl.sac_fast import adam_step

CUSTOM_FUNCTION_NODES = {"_ReLUMLPBackward", "_SquashedSampleBackward", "_StackedMLPBackward"}
"""The backward nodes of :mod:`mlprl.rl.fast_kernels`' autograd Functions."""


def graph_node_names(*outputs: torch.Tensor) -> set[str]:
    """Class names of every autograd node reachable from ``outputs`` (walking ``grad_fn``)."""
    stack = [t.grad_fn for t in outputs if t.grad_fn is not None]
    seen: set[int] = set()
    names: set[str] = set()
    while stack:
        node = stack.pop()
        if node is None or id(node) in seen:
            continue
        seen.add(id(node))
        names.add(type(node).__name__)
        assert not (
            isinstance(node, torch.autograd.function.BackwardCFunction)
            and type(node).__name__ not in CUSTOM_FUNCTION_NODES
        ), f"unexpected custom autograd Function node {type(node).__name__}"
        stack.extend(fn for fn, _ in node.next_functions)
    return names


def custom_function_nodes(*outputs: torch.Tensor) -> set[str]:
    """The custom autograd Function nodes (``BackwardCFunction``) in the outputs' graph."""
    return graph_node_names(*outputs) & CUSTOM_FUNCTION_NODES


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
    action, log_prob = fused_squashed_gaussian_sample(mean, log_std, g)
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
    q_direct, saved = critic_forward_saved(twin, obs, act.detach())
    grads = critic_param_grads(twin, saved, grad_q)
    assert torch.equal(q.detach(), q_direct)
    for p, g in zip(twin.parameters(), grads, strict=True):
        assert torch.equal(p.grad, g)
    _, saved = critic_forward_saved(twin, obs, act.detach())
    d_obs, d_act = critic_input_grads(twin, saved, grad_q)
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
    action, log_prob, saved = actor_sample_saved(actor, obs, eps)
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
    ours = actor_param_grads(actor, saved, w_a, w_lp, rows=rows)
    assert len(ours) == len(ref)
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    # a scalar log-prob weight (SAC's alpha / B) broadcasts over the rows
    ours = actor_param_grads(
        actor,
        actor_sample_saved(actor, obs, eps)[2],
        w_a,
        torch.tensor(0.3, dtype=torch.float64),
        rows,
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
    _, saved = critic_forward_saved(twin, obs, act.detach())
    ours = critic_min_action_grads(twin, saved, argmin, -0.25)
    torch.testing.assert_close(ours, ref, rtol=1e-12, atol=1e-12)
    _, saved = critic_forward_saved(twin, obs, act.detach())
    grad_q = torch.zeros_like(q).scatter_(0, argmin.unsqueeze(0), -0.25)
    torch.testing.assert_close(
        ours, critic_input_grads(twin, saved, grad_q)[1], rtol=1e-12, atol=1e-12
    )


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


def _learner_networks(fast: bool) -> tuple[SAC, torch.Tensor, torch.Tensor]:
    sac = SAC(5, 2, SACConfig(hidden_sizes=(8, 8), seed=3), fast=fast)
    obs = torch.randn(6, 5, requires_grad=True)
    act = torch.randn(6, 2, requires_grad=True)
    return sac, obs, act


def test_reference_networks_create_no_custom_autograd_function_nodes():
    """SAC(fast=False) sets its networks to their plain forwards: the actor's Gaussian, sample
    and deterministic action and the critics' values (with and without weight gradients) are
    built from built-in autograd nodes only. The fast learner's graphs do hold the fused nodes
    (a check of the graph walk)."""
    sac, obs, act = _learner_networks(fast=False)
    assert not sac.actor.fast and not sac.critic.fast and not sac.critic_target.fast
    action, log_pi = sac.actor.sample(obs)
    mean, log_std = sac.actor.gaussian_params(obs)
    outputs = [
        action,
        log_pi,
        mean,
        log_std,
        sac.actor.deterministic(obs),
        sac.critic(obs, act),
        sac.critic(obs, action, param_grads=False),
    ]
    assert "AddmmBackward0" in graph_node_names(*outputs)
    assert custom_function_nodes(*outputs) == set()

    fast, obs, act = _learner_networks(fast=True)
    assert fast.actor.fast and fast.critic.fast and fast.critic_target.fast
    assert custom_function_nodes(*fast.actor.sample(obs)) == {
        "_ReLUMLPBackward",
        "_SquashedSampleBackward",
    }
    assert custom_function_nodes(fast.critic(obs, act)) == {"_StackedMLPBackward"}


def test_reference_learner_sets_plain_forwards_on_a_composite_actor():
    """A multi-level policy given to SAC(fast=False) (filters, base and residual modules, a
    critic-input hook) gets the plain forward on itself and on every module: no custom node in
    its sample or in the critic's value of its filtered state; SAC(fast=True) sets them back."""
    torch.manual_seed(0)
    layout = ObsLayout(proprio_dim=6, task_dim=2)
    policy = MultiLevelPolicy(layout, 2, 2, (8,), bottleneck_dim=3, filter_hidden_sizes=(4,))
    policy.set_active(1, 1)
    sac = SAC(
        8,
        2,
        SACConfig(hidden_sizes=(8,)),
        actor=policy,
        critic_obs_fn=policy.filtered_obs,
        fast=False,
    )
    modules = [m for m in policy.modules() if hasattr(m, "fast")]
    assert len(modules) == 3 and not any(m.fast for m in modules)
    obs = torch.randn(5, 8)
    action, log_pi = sac._sample(obs, sac.generator)
    q = sac.critic(sac._critic_obs(obs), action)
    assert custom_function_nodes(action, log_pi, q) == set()
    SAC(8, 2, SACConfig(hidden_sizes=(8,)), actor=policy, fast=True)
    assert all(m.fast for m in modules)
    assert custom_function_nodes(*policy.sample(obs)) == {
        "_ReLUMLPBackward",
        "_SquashedSampleBackward",
    }


@pytest.mark.parametrize("hidden", [(7,), (7, 6)])
def test_plain_and_fused_actor_forwards_agree(hidden):
    """The actor's plain forward (nn.Linear modules, distribution formulas) and its fused one
    (float64, |u| < 10, summation order only): the same Gaussian without gradient, and the same
    sample, log-probability and parameter gradients from the same noise, to 1e-12."""
    torch.manual_seed(6)
    actor = SquashedGaussianActor(5, 3, hidden, (-1.0, 0.5)).double()
    obs = torch.randn(10, 5, dtype=torch.float64)
    results = {}
    for fast in (True, False):
        actor.fast = fast
        with torch.no_grad():
            results[fast, "no_grad"] = actor.gaussian_params(obs)
        action, log_prob = actor.sample(obs, torch.Generator().manual_seed(1))
        loss = (action * torch.linspace(-1, 1, 3, dtype=torch.float64)).sum() + log_prob.sum()
        results[fast] = (action, log_prob, *torch.autograd.grad(loss, list(actor.parameters())))
    pairs = [*zip(results[True, "no_grad"], results[False, "no_grad"], strict=True)]
    for a, b in pairs + [*zip(results[True], results[False], strict=True)]:
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_plain_and_fused_critic_forwards_agree():
    """The critic's plain forward (h @ W + b, ReLU) and its fused one: values and gradients
    (weights, obs, action; and the action gradient alone with param_grads=False) to 1e-12 in
    float64."""
    torch.manual_seed(7)
    twin = TwinQ(5, 2, (7, 6), n_critics=3).double()
    obs = torch.randn(9, 5, dtype=torch.float64, requires_grad=True)
    act = torch.randn(9, 2, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(3, 9, dtype=torch.float64)
    results = {}
    for fast in (True, False):
        twin.fast = fast
        q = twin(obs, act)
        grads = torch.autograd.grad((q * weights).sum(), [obs, act, *twin.parameters()])
        q_pi = twin(obs, act, param_grads=False)
        (d_act,) = torch.autograd.grad((q_pi * weights).sum(), [act])
        results[fast] = (q, *grads, d_act)
    for a, b in zip(results[True], results[False], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
