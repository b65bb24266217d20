"""The SAC actor: its interface and the default tanh-squashed Gaussian MLP policy.

Actor interface (:class:`Actor`): an ``nn.Module`` with

- ``sample(obs, generator=None) -> (action, log_prob)``: a reparameterised sample ``a = tanh(u)``,
  ``u ~ N(mean, std^2)``, in [-1, 1]^A, and its exact log density (shape (B,)), differentiable;
- ``deterministic(obs) -> action``: ``tanh(mean)``, the evaluation action;

is a SAC actor; so is a module with only ``gaussian_params(obs) -> (mean, log_std)``
(:class:`GaussianParamsActor`), which SAC squashes with
:func:`~mlprl.rl.distributions.squashed_gaussian_sample`. The multi-level policy sums its
modules' Gaussians in pre-squash space (means add, variances add) and squashes the sum, so
:class:`mlprl.rl.sac.SAC` trains it like the plain :class:`SquashedGaussianActor`.

A network with a boolean attribute ``fast`` has two forwards computing the same function: the
plain PyTorch one (``fast=False``: ``nn.Linear`` modules and the formulas of
:mod:`mlprl.rl.distributions`, differentiated by autograd) and the fused one of
:mod:`mlprl.rl.fast_kernels` (``fast=True``, the default: one autograd node per MLP and one per
squashed sample, with hand-written backwards). :class:`mlprl.rl.sac.SAC` sets ``fast`` on every
such module of its actor and critics to its own ``fast``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from mlprl.rl import fast_kernels
from mlprl.rl.distributions import squashed_gaussian_sample
from mlprl.rl.mlp import mlp


@runtime_checkable
class Actor(Protocol):
    """What :class:`mlprl.rl.sac.SAC` needs from an actor (see the module docstring)."""

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]: ...

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor: ...


@runtime_checkable
class GaussianParamsActor(Protocol):
    """The other actor form SAC accepts: the pre-squash Gaussian, squashed by SAC itself."""

    def gaussian_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


class SquashedGaussianActor(nn.Module):
    """``obs -> MLP -> (mean, log_std)``; actions ``tanh(u)``, ``u ~ N(mean, std^2)``, in [-1, 1]^A.

    Parameters (the checkpoint layout): ``trunk`` (``Linear -> ReLU`` per hidden width),
    ``mean_head`` and ``log_std_head`` (one ``Linear`` each on the last hidden layer).

    Args:
        obs_dim: size of the (flat) observation.
        action_dim: size of the action.
        hidden_sizes: widths of the hidden ReLU layers of the trunk.
        log_std_bounds: clamp range of the pre-squash log standard deviation.
        fast: evaluate with the fused kernels (see the module docstring); same values.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        log_std_bounds: tuple[float, float] = (-20.0, 2.0),
        fast: bool = True,
    ) -> None:
        super().__init__()
        if len(hidden_sizes) < 1:
            raise ValueError("hidden_sizes must have at least one layer")
        if not log_std_bounds[0] < log_std_bounds[1]:
            raise ValueError(
                f"log_std_bounds must be (low, high) with low < high, got {log_std_bounds}"
            )
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.log_std_bounds = (float(log_std_bounds[0]), float(log_std_bounds[1]))
        self.fast = bool(fast)
        trunk = mlp(obs_dim, hidden_sizes[-1], hidden_sizes[:-1])
        self.trunk = nn.Sequential(*trunk, nn.ReLU())
        self.mean_head = nn.Linear(hidden_sizes[-1], action_dim)
        self.log_std_head = nn.Linear(hidden_sizes[-1], action_dim)

    def gaussian_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-squash ``(mean, log_std)``, each (B, action_dim); log_std clamped to the bounds."""
        if self.fast:
            return fast_kernels.actor_gaussian_params(self, obs)
        h = self.trunk(obs)
        return self.mean_head(h), self.log_std_head(h).clamp(*self.log_std_bounds)

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action in [-1, 1]^A and its log-probability (B,)."""
        mean, log_std = self.gaussian_params(obs)
        if self.fast:
            return fast_kernels.fused_squashed_gaussian_sample(mean, log_std, generator)
        return squashed_gaussian_sample(mean, log_std, generator)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """``tanh(mean)``: the evaluation action."""
        return torch.tanh(self.gaussian_params(obs)[0])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.deterministic(obs)
