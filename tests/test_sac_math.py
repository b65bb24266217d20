"""Numerical building blocks of the SAC learner: squashed-Gaussian log-density, twin critic.

References: the change of variables for a tanh-squashed Gaussian (Haarnoja et al. 2018,
"Soft Actor-Critic", arXiv:1801.01290, appendix C, eq. 21) and the identity
``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mlprl.rl.actor import SquashedGaussianActor
from mlprl.rl.critic import TwinQ
from mlprl.rl.distributions import gaussian_log_prob, squashed_gaussian_sample, tanh_log_det
from mlprl.rl.mlp import mlp


def squashed_log_density(a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor):
    """log pi(a) by the change of variables at an action ``a`` in (-1, 1)^A."""
    u = torch.atanh(a)
    return gaussian_log_prob(u, mean, log_std) - tanh_log_det(u).sum(-1)


def test_tanh_log_det_equals_naive_form_where_finite():
    """Stable form vs ``log(1 - tanh(u)^2)`` in float64 on |u| <= 6, where the naive form is
    still accurate: its rounding error is about eps / (1 - tanh(u)^2) <= 2.2e-16 / 2.4e-5 = 1e-11,
    so agreement to 1e-9 absolute is required."""
    u = torch.linspace(-6.0, 6.0, 2401, dtype=torch.float64)
    naive = torch.log(1.0 - torch.tanh(u) ** 2)
    assert torch.isfinite(naive).all()
    torch.testing.assert_close(tanh_log_det(u), naive, rtol=0.0, atol=1e-9)


def test_tanh_log_det_finite_where_naive_form_fails():
    """In float32 the naive form gives log(0) = -inf once tanh(u) rounds to 1 (|u| > ~9); the
    stable form stays finite and follows its asymptote 2 (log 2 - |u|) (exact up to e^{-2|u|})."""
    u = torch.tensor([-60.0, -20.0, 20.0, 60.0], dtype=torch.float32)
    assert torch.isinf(torch.log(1.0 - torch.tanh(u) ** 2)).all()
    stable = tanh_log_det(u)
    assert torch.isfinite(stable).all()
    torch.testing.assert_close(stable, 2.0 * (math.log(2.0) - u.abs()), rtol=1e-6, atol=1e-5)


def test_sample_log_prob_matches_change_of_variables():
    """The log-prob returned with a sample equals the change-of-variables density evaluated at
    that action (float64, |u| kept moderate so that atanh(tanh(u)) round-trips to 1e-8)."""
    gen = torch.Generator().manual_seed(3)
    mean = torch.tensor([[0.3, -0.5], [1.0, 0.0]], dtype=torch.float64).repeat(500, 1)
    log_std = torch.tensor([[-0.5, 0.2], [0.0, -1.0]], dtype=torch.float64).repeat(500, 1)
    action, log_prob = squashed_gaussian_sample(mean, log_std, gen)
    assert action.shape == (1000, 2) and log_prob.shape == (1000,)
    assert (action.abs() < 1).all()
    ok = action.abs().amax(-1) < 0.999  # atanh is ill-conditioned right at the edges
    expected = squashed_log_density(action[ok], mean[ok], log_std[ok])
    torch.testing.assert_close(log_prob[ok], expected, rtol=1e-7, atol=1e-7)


def test_squashed_density_matches_histogram_of_samples():
    """Monte Carlo check of the 1-D density: a histogram of 400k samples of tanh(N(0.4, 0.7^2))
    in 40 bins on [-0.96, 0.96] against the density at bin centres, per bin within 5 standard
    errors of the bin count (Poisson) plus the midpoint-rule error (curvature * width^2 / 24)."""
    n = 400_000
    gen = torch.Generator().manual_seed(0)
    mean = torch.full((n, 1), 0.4, dtype=torch.float64)
    log_std = torch.full((n, 1), math.log(0.7), dtype=torch.float64)
    action, _ = squashed_gaussian_sample(mean, log_std, gen)
    edges = np.linspace(-0.96, 0.96, 41)
    counts, _ = np.histogram(action.numpy().ravel(), bins=edges)
    width = edges[1] - edges[0]
    centres = torch.tensor(0.5 * (edges[1:] + edges[:-1]), dtype=torch.float64).unsqueeze(-1)
    pdf = torch.exp(squashed_log_density(centres, mean[:40], log_std[:40])).numpy()
    empirical = counts / (n * width)
    stderr = np.sqrt(np.maximum(counts, 1)) / (n * width)
    fine = np.linspace(-0.96, 0.96, 4001)
    fine_pdf = torch.exp(
        squashed_log_density(
            torch.tensor(fine).unsqueeze(-1), mean[:1].expand(4001, 1), log_std[:1].expand(4001, 1)
        )
    ).numpy()
    curvature = np.abs(np.gradient(np.gradient(fine_pdf, fine), fine)).max()
    tolerance = 5 * stderr + curvature * width**2 / 24
    assert np.all(np.abs(empirical - pdf) <= tolerance), np.abs(empirical - pdf) / tolerance


def test_squashed_density_integrates_to_one_in_two_dimensions():
    """Uniform Monte Carlo over [-1, 1]^2 (1M points): 4 * mean(pi(a)) = 1 within 4 standard
    errors (a check of the per-dimension sum of log-determinants)."""
    n = 1_000_000
    rng = np.random.default_rng(1)
    a = torch.tensor(rng.uniform(-1.0, 1.0, (n, 2)), dtype=torch.float64).clamp(
        -1 + 1e-12, 1 - 1e-12
    )
    mean = torch.tensor([[0.2, -0.4]], dtype=torch.float64).expand(n, 2)
    log_std = torch.log(torch.tensor([[0.5, 0.8]], dtype=torch.float64)).expand(n, 2)
    values = 4.0 * torch.exp(squashed_log_density(a, mean, log_std))
    estimate, stderr = values.mean().item(), values.std().item() / math.sqrt(n)
    assert abs(estimate - 1.0) < 4 * stderr, (estimate, stderr)


def test_actor_log_std_is_clamped_and_deterministic_action_is_tanh_mean():
    """The pre-squash log-std stays inside its bounds; the deterministic action is tanh(mean)."""
    torch.manual_seed(0)
    actor = SquashedGaussianActor(4, 3, (16,), log_std_bounds=(-2.0, 0.5))
    with torch.no_grad():
        actor.log_std_head.bias.fill_(50.0)
    obs = torch.randn(8, 4)
    mean, log_std = actor.gaussian_params(obs)
    assert torch.equal(log_std, torch.full_like(log_std, 0.5))
    assert torch.equal(actor.deterministic(obs), torch.tanh(mean))


@pytest.mark.parametrize("hidden", [(7,), (7, 6), (5, 6, 4)])
def test_twin_q_equals_separate_linear_critics(hidden):
    """Values and all gradients (weights, biases, obs, action) of the stacked critic equal those
    of two separate nn.Linear MLPs holding the same weights (float64: to 1e-12, summation order
    is the only difference)."""
    torch.manual_seed(0)
    twin = TwinQ(5, 2, hidden).double()
    separate = [m.double() for m in twin.to_mlps()]
    obs = torch.randn(9, 5, dtype=torch.float64, requires_grad=True)
    act = torch.randn(9, 2, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(2, 9, dtype=torch.float64)

    q = twin(obs, act)
    (q * weights).sum().backward()
    twin_grads = [p.grad.clone() for p in twin.parameters()]
    g_obs, g_act = obs.grad.clone(), act.grad.clone()
    obs.grad = act.grad = None

    x = torch.cat((obs, act), -1)
    q_ref = torch.stack([m(x).squeeze(-1) for m in separate])
    (q_ref * weights).sum().backward()
    torch.testing.assert_close(q, q_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g_obs, obs.grad, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g_act, act.grad, rtol=1e-12, atol=1e-12)
    n_layers = len(hidden) + 1
    for layer in range(n_layers):
        for j, m in enumerate(separate):
            lin = [mod for mod in m if isinstance(mod, torch.nn.Linear)][layer]
            torch.testing.assert_close(
                twin_grads[layer][j], lin.weight.grad.T, rtol=1e-12, atol=1e-12
            )
            torch.testing.assert_close(
                twin_grads[n_layers + layer][j, 0], lin.bias.grad, rtol=1e-12, atol=1e-12
            )


def test_twin_q_param_grads_false_gives_input_grads_only():
    """With param_grads=False the inputs get the same gradient and no weight gets any."""
    torch.manual_seed(1)
    twin = TwinQ(3, 2, (8, 8)).double()
    obs = torch.randn(4, 3, dtype=torch.float64)
    act = torch.randn(4, 2, dtype=torch.float64, requires_grad=True)
    twin(obs, act).sum().backward()
    reference = act.grad.clone()
    twin.zero_grad(set_to_none=True)
    act.grad = None
    twin(obs, act, param_grads=False).sum().backward()
    torch.testing.assert_close(act.grad, reference, rtol=0, atol=0)
    assert all(p.grad is None for p in twin.parameters())


def test_twin_q_round_trips_through_separate_mlps():
    """load_from_mlps(to_mlps()) reproduces the stacked weights exactly; wrong sizes raise."""
    torch.manual_seed(2)
    twin, other = TwinQ(4, 1, (6,)), TwinQ(4, 1, (6,))
    other.load_from_mlps(twin.to_mlps())
    for p, q in zip(twin.parameters(), other.parameters(), strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="critics"):
        other.load_from_mlps([mlp(5, 1, (6,))])
