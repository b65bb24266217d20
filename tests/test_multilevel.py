"""Unit tests of the multi-level policy and the state filters (mlprl.rl.multilevel, .filters)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from mlprl.rl.distributions import gaussian_log_prob, tanh_log_det
from mlprl.rl.filters import AutoEncoderFilter, filter_chain, filter_loss
from mlprl.rl.multilevel import MultiLevelPolicy
from mlprl.rl.obs import ObsLayout

LAYOUT = ObsLayout(proprio_dim=6, task_dim=2)


def _policy(
    n_levels: int = 3, seed: int = 0, randomize_residuals: bool = False
) -> MultiLevelPolicy:
    torch.manual_seed(seed)
    pol = MultiLevelPolicy(
        LAYOUT, 2, n_levels, hidden_sizes=(16, 16), bottleneck_dim=3, filter_hidden_sizes=(8,)
    )
    if randomize_residuals:
        with torch.no_grad():
            for res in pol.residuals:
                res.mean_head.weight.normal_(0.0, 0.3)
                res.mean_head.bias.normal_(0.0, 0.3)
                res.log_std_head.weight.normal_(0.0, 0.1)
                res.log_std_head.bias.fill_(-1.0)
    return pol


def _log_density(a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log pi(a) of tanh(N(mean, std^2)) at given actions (change of variables)."""
    u = torch.atanh(a)
    return gaussian_log_prob(u, mean, log_std) - tanh_log_det(u).sum(-1)


def test_summed_policy_log_prob_matches_monte_carlo() -> None:
    """log pi of the summed policy is the density of tanh(sum of independent module Gaussians).

    Reference: the modules' pre-squash samples u_k ~ N(mu_k, std_k^2) drawn independently and
    summed (the definition of the multi-level policy), squashed by tanh. Check, by importance
    sampling with a wider squashed-Gaussian proposal q, that E_q[pi/q f] equals the mean of f over
    the independent-sum samples for f in {1, a0, a1, a0 a1, 1[a0 > 0]} (N = 4e5 each; the MC
    standard errors are < 0.004, tolerance 0.02). Also check that ``sample``'s returned log-prob
    equals the density formula at its own sample (float32 round-off, atol 2e-3).
    """
    pol = _policy(randomize_residuals=True)
    pol.set_active(2, 2)
    gen = torch.Generator().manual_seed(3)
    obs = torch.randn(1, LAYOUT.flat_dim, generator=gen).double()
    pol = pol.double()
    n = 400_000
    with torch.no_grad():
        mean, log_std = pol.gaussian_params(obs)
        # independent modules, summed in pre-squash space
        f = pol.active[0]
        hats = pol.windows(obs, f)
        task = obs[:, LAYOUT.proprio_dim :]
        parts = [pol.base.gaussian_params(torch.cat((hats[0], task), -1))]
        parts += [
            pol.residuals[k - 1].gaussian_params(torch.cat((hats[k] - hats[k - 1], task), -1))
            for k in (1, 2)
        ]
        u = sum(
            m + ls.exp() * torch.randn(n, 2, generator=gen, dtype=torch.float64) for m, ls in parts
        )
        a_ref = torch.tanh(u)
        # the residuals contribute: the summed distribution differs from the base's
        assert (mean - parts[0][0]).abs().max() > 0.05
        # proposal q: squashed Gaussian, twice the std
        q_ls = log_std + math.log(2.0)
        uq = mean + q_ls.exp() * torch.randn(n, 2, generator=gen, dtype=torch.float64)
        aq = torch.tanh(uq)
        keep = aq.abs().max(-1).values < 1 - 1e-12
        aq = aq[keep]
        w = torch.exp(_log_density(aq, mean, log_std) - _log_density(aq, mean, q_ls))
    fs = {
        "1": (torch.ones(len(aq), dtype=torch.float64), torch.ones(n, dtype=torch.float64)),
        "a0": (aq[:, 0], a_ref[:, 0]),
        "a1": (aq[:, 1], a_ref[:, 1]),
        "a0a1": (aq[:, 0] * aq[:, 1], a_ref[:, 0] * a_ref[:, 1]),
        "a0>0": ((aq[:, 0] > 0).double(), (a_ref[:, 0] > 0).double()),
    }
    for name, (fq, fr) in fs.items():
        is_est = float((w * fq).sum() / n)
        assert is_est == pytest.approx(float(fr.mean()), abs=0.02), name
    # sample()'s log-prob is the density at its own sample
    pol = pol.float()
    obs32 = obs.float().repeat(512, 1)
    a, logp = pol.sample(obs32, torch.Generator().manual_seed(5))
    m32, ls32 = pol.gaussian_params(obs32)
    ok = a.abs().max(-1).values < 0.999
    ref = _log_density(a.double()[ok], m32.double()[ok], ls32.double()[ok])
    assert torch.allclose(logp.double()[ok], ref, atol=2e-3)


def test_zero_initialised_residual_leaves_actions_unchanged() -> None:
    """Activating a new (untrained) residual module keeps the policy's behaviour.

    The deterministic action tanh(sum of means) must be bit-for-bit identical (the residual's mean
    head is exactly zero). A stochastic sample drawn with the same noise may change only through
    the residual's variance exp(2 * -5): |delta u| <= |eps| * var_r / (2 std_0); with std_0 >=
    e^-2 here and |eps| < 6 that is < 6 * 4.6e-5 / (2 * 0.135) = 1e-3, the tolerance used.
    """
    pol = _policy()
    with torch.no_grad():
        pol.base.log_std_head.bias.fill_(-1.0)
        pol.base.log_std_head.weight.zero_()
    obs = torch.randn(256, LAYOUT.flat_dim, generator=torch.Generator().manual_seed(1))
    for level in (1, 2):
        pol.set_active(level, level - 1)
        det_before = pol.deterministic(obs)
        a_before, lp_before = pol.sample(obs, torch.Generator().manual_seed(7))
        pol.set_active(level, level)
        det_after = pol.deterministic(obs)
        a_after, lp_after = pol.sample(obs, torch.Generator().manual_seed(7))
        assert torch.equal(det_before, det_after)
        assert (a_before - a_after).abs().max() < 1e-3
        assert (lp_before - lp_after).abs().max() < 1e-2


def test_filter_loss_matches_hand_computation_m3() -> None:
    """J_F = ||s2 - s1||^2 + gamma ||s3 - s2||^2 for m = 3 levels (gamma = 0.5), by hand.

    Filters with known maps: F_2(x) = x / 2 (level 3 -> 2), F_1(x) = x + 1 (level 2 -> 1).
    For the window s3 = (1, 2, 3): s2 = (0.5, 1, 1.5), s1 = (1.5, 2, 2.5);
    ||s2 - s1||^2 = 3, ||s3 - s2||^2 = 0.25 + 1 + 2.25 = 3.5, J_F = 3 + 0.5 * 3.5 = 4.75.
    A second batch row (0, 0, 0) gives s2 = 0, s1 = 1: 3 + 0.5 * 0 = 3; batch mean 3.875.
    Exact in float64 (all numbers are dyadic), so equality is required.
    """

    class Lam(nn.Module):
        def __init__(self, fn):
            super().__init__()
            self.fn = fn

        def forward(self, x):
            return self.fn(x)

    filters = [Lam(lambda x: x + 1.0), Lam(lambda x: x / 2.0)]  # filters[0]: level 1 <- 2
    x = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    hats = filter_chain(x, filters)
    assert torch.equal(hats[2], x)
    assert torch.equal(hats[1][0], torch.tensor([0.5, 1.0, 1.5], dtype=torch.float64))
    assert torch.equal(hats[0][0], torch.tensor([1.5, 2.0, 2.5], dtype=torch.float64))
    assert float(filter_loss(hats, 0.5)) == 3.875
    assert float(filter_loss(hats[:1] + hats[1:2], 0.5)) == pytest.approx(
        3.0
    )  # one filter: no discount


def test_policy_filter_loss_equals_numpy_of_its_chain() -> None:
    """MultiLevelPolicy.filter_loss with m = 3 real auto-encoders against a numpy evaluation of
    the same chain and formula (float32, rtol 1e-5)."""
    pol = _policy()
    pol.set_active(2, 1)
    obs = torch.randn(5, LAYOUT.flat_dim, generator=torch.Generator().manual_seed(2))
    s3 = obs[:, : LAYOUT.proprio_dim]
    with torch.no_grad():
        s2 = pol.filters[1](s3)
        s1 = pol.filters[0](s2)
        got = float(pol.filter_loss(obs, 0.5))
    s1, s2, s3 = (t.numpy().astype(np.float64) for t in (s1, s2, s3))
    want = np.mean(np.sum((s2 - s1) ** 2, 1)) + 0.5 * np.mean(np.sum((s3 - s2) ** 2, 1))
    assert got == pytest.approx(want, rel=1e-5)


def test_filter_is_undercomplete_and_shape_preserving() -> None:
    """Same dimension in and out, code narrower than the input; invalid sizes raise ValueError."""
    f = AutoEncoderFilter(16, 8, (32,))
    assert f(torch.zeros(4, 16)).shape == (4, 16)
    assert f.encoder(torch.zeros(4, 16)).shape == (4, 8)
    with pytest.raises(ValueError, match="bottleneck_dim"):
        AutoEncoderFilter(16, 16)


def test_eq9_inputs_and_active_modules() -> None:
    """The base sees the fully filtered window; residual k sees hats[k] - hats[k-1] (eq. 9).

    Changing the raw window only through what filter 0 discards must not change the base input
    when filters are active; checked by replacing the filters by constant maps.
    """
    pol = _policy(n_levels=2, randomize_residuals=True)

    class Const(nn.Module):
        def forward(self, x):
            return torch.zeros_like(x)

    pol.filters[0] = Const()
    pol.set_active(1, 0)
    obs = torch.randn(8, LAYOUT.flat_dim, generator=torch.Generator().manual_seed(4))
    obs2 = obs.clone()
    obs2[:, : LAYOUT.proprio_dim] += 1.0  # only the raw window changes
    assert torch.equal(pol.deterministic(obs), pol.deterministic(obs2))
    pol.set_active(1, 1)  # the residual sees s^p - F(s^p) = s^p: now the window matters
    assert not torch.equal(pol.deterministic(obs), pol.deterministic(obs2))
    with pytest.raises(ValueError, match="n_residuals"):
        pol.set_active(0, 1)
