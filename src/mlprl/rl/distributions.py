"""The tanh-squashed diagonal Gaussian of the SAC actor, in plain PyTorch formulas.

A sample is ``a = tanh(u)`` with ``u = mean + std * eps``, ``eps ~ N(0, I)`` (reparameterised,
so gradients flow to ``mean`` and ``log_std``). Its log-density follows from the change of
variables (Haarnoja et al. 2018, appendix C):

    log pi(a) = log N(u; mean, std) - sum_i log(1 - tanh(u_i)^2),

with the log-determinant evaluated in the overflow-free form
``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` (the naive form gives ``log 0 = -inf``
once ``tanh(u)`` rounds to 1, about |u| > 9 in float32).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

LOG_2 = math.log(2.0)
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def tanh_log_det(u: torch.Tensor) -> torch.Tensor:
    """``log(1 - tanh(u)^2)`` elementwise as ``2 (log 2 - u - softplus(-2u))``, finite for all u."""
    return 2.0 * (LOG_2 - u - F.softplus(-2.0 * u))


def gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Log density of the diagonal Gaussian N(mean, exp(log_std)^2) at ``u``, summed on axis -1."""
    z = (u - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - LOG_SQRT_2PI).sum(-1)


def squashed_gaussian_sample(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised ``a = tanh(mean + std * eps)`` and ``log pi(a)`` (shape (B,)).

    ``eps`` is drawn from ``generator`` (the global torch generator if None). The Gaussian term
    is written in ``eps`` (``(u - mean) / std = eps``): ``-0.5 eps^2 - log_std - log sqrt(2 pi)``.
    """
    eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    u = mean + torch.exp(log_std) * eps
    log_prob = (-0.5 * eps.square() - log_std - LOG_SQRT_2PI).sum(-1) - tanh_log_det(u).sum(-1)
    return torch.tanh(u), log_prob
