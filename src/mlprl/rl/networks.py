"""Networks of the SAC learner: MLP builder, tanh-squashed Gaussian actor, stacked twin critic.

Actor interface (:class:`Actor`): an ``nn.Module`` with

- ``sample(obs, generator=None) -> (action, log_prob)``: a reparameterised sample ``a = tanh(u)``,
  ``u ~ N(mean, std^2)``, in [-1, 1]^A, and its exact log density (shape (B,)), differentiable;
- ``deterministic(obs) -> action``: ``tanh(mean)``, the evaluation action;

is a SAC actor; so is a module with only ``gaussian_params(obs) -> (mean, log_std)``
(:class:`GaussianParamsActor`), which SAC squashes with :func:`squashed_gaussian_sample`.
The paper's multi-level policy sums its modules' Gaussians in pre-squash space (means add,
variances add) and calls :func:`squashed_gaussian_sample`, so :class:`mlprl.rl.sac.SAC` trains
it like the plain :class:`SquashedGaussianActor`.

Log-density of the squashed sample (change of variables, Haarnoja et al. 2018, appendix C):
``log pi(a) = log N(u; mean, std) - sum_i log(1 - tanh(u_i)^2)``, and the log-determinant is
evaluated in the overflow-free form ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``
(the naive form gives ``log 0 = -inf`` once ``tanh(u)`` rounds to 1, about |u| > 9 in float32).

Twin critic (:class:`TwinQ`): the ``n`` critics' weights are stacked into one tensor per layer,
``W_l`` of shape (n, in, out), and evaluated together with batched matrix products
(``torch.baddbmm``) in one autograd node with a hand-written backward (:class:`_StackedMLP`).
Mathematically this is ``n`` independent MLPs (no parameter is shared), initialised like
``torch.nn.Linear`` (uniform +-1/sqrt(fan_in) for weights and biases); tests check values and
gradients against separate ``nn.Linear`` critics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import torch
import torch.nn.functional as F
from torch import nn

LOG_2 = math.log(2.0)
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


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


def mlp(
    in_dim: int,
    out_dim: int,
    hidden_sizes: Sequence[int],
    activation: type[nn.Module] = nn.ReLU,
) -> nn.Sequential:
    """``Linear -> activation`` per hidden width, then a final ``Linear`` (no output activation)."""
    if in_dim < 1 or out_dim < 1:
        raise ValueError(f"in_dim and out_dim must be >= 1, got {in_dim} and {out_dim}")
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden_sizes:
        if width < 1:
            raise ValueError(f"hidden_sizes entries must be >= 1, got {list(hidden_sizes)}")
        layers += [nn.Linear(last, width), activation()]
        last = width
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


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

    ``eps`` is drawn from ``generator`` (the global torch generator if None).
    """
    std = torch.exp(log_std)
    eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    u = mean + std * eps
    log_prob = (-0.5 * eps.square() - log_std - LOG_SQRT_2PI).sum(-1) - tanh_log_det(u).sum(-1)
    return torch.tanh(u), log_prob


class SquashedGaussianActor(nn.Module):
    """``obs -> MLP -> (mean, log_std)``; actions ``tanh(u)``, ``u ~ N(mean, std^2)``, in [-1, 1]^A.

    Args:
        obs_dim: size of the (flat) observation.
        action_dim: size of the action.
        hidden_sizes: widths of the hidden ReLU layers of the trunk.
        log_std_bounds: clamp range of the pre-squash log standard deviation.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        log_std_bounds: tuple[float, float] = (-20.0, 2.0),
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
        trunk = mlp(obs_dim, hidden_sizes[-1], hidden_sizes[:-1])
        self.trunk = nn.Sequential(*trunk, nn.ReLU())
        self.mean_head = nn.Linear(hidden_sizes[-1], action_dim)
        self.log_std_head = nn.Linear(hidden_sizes[-1], action_dim)

    def gaussian_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-squash ``(mean, log_std)``, each (B, action_dim); log_std clamped to the bounds."""
        h = self.trunk(obs)
        log_std = self.log_std_head(h).clamp(*self.log_std_bounds)
        return self.mean_head(h), log_std

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action in [-1, 1]^A and its log-probability (B,)."""
        mean, log_std = self.gaussian_params(obs)
        return squashed_gaussian_sample(mean, log_std, generator)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """``tanh(mean)``: the evaluation action."""
        return torch.tanh(self.gaussian_params(obs)[0])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.deterministic(obs)


class TwinQ(nn.Module):
    """``n_critics`` independent MLP critics ``Q_j(s, a)`` evaluated as one stacked network.

    ``forward(obs, action)`` returns shape (n_critics, B). Parameters: ``weights[l]`` of shape
    (n, in_l, out_l) and ``biases[l]`` of shape (n, 1, out_l) for each layer ``l``.

    Args:
        obs_dim: size of the observation the critics see.
        action_dim: size of the action.
        hidden_sizes: widths of each critic's hidden ReLU layers.
        n_critics: number of critics (2 for clipped double Q).
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        n_critics: int = 2,
    ) -> None:
        super().__init__()
        if n_critics < 1:
            raise ValueError(f"n_critics must be >= 1, got {n_critics}")
        if obs_dim < 1 or action_dim < 1:
            raise ValueError(f"obs_dim and action_dim must be >= 1, got {obs_dim} and {action_dim}")
        if len(hidden_sizes) < 1 or any(h < 1 for h in hidden_sizes):
            raise ValueError(
                f"hidden_sizes must be >= 1 layer of width >= 1, got {list(hidden_sizes)}"
            )
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.n_critics = int(n_critics)
        sizes = [obs_dim + action_dim, *hidden_sizes, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(
                nn.Parameter(torch.empty(n_critics, fan_in, fan_out).uniform_(-bound, bound))
            )
            self.biases.append(
                nn.Parameter(torch.empty(n_critics, 1, fan_out).uniform_(-bound, bound))
            )

    def forward(
        self, obs: torch.Tensor, action: torch.Tensor, param_grads: bool = True
    ) -> torch.Tensor:
        """``Q_j(obs, action)`` for every critic, shape (n_critics, B).

        With ``param_grads=False`` the weights enter as constants: gradients still flow to
        ``obs`` and ``action`` (the actor loss), but no weight gradient is ever computed.
        """
        x = torch.cat((obs, action), dim=-1)
        params: list[torch.Tensor] = []
        for w, b in zip(self.weights, self.biases, strict=True):
            params += [w, b] if param_grads else [w.detach(), b.detach()]
        return _StackedMLP.apply(x, *params)

    @torch.no_grad()
    def load_from_mlps(self, critics: Sequence[nn.Sequential]) -> None:
        """Copy the weights of ``n_critics`` separate :func:`mlp` critics (same sizes) into this."""
        if len(critics) != self.n_critics:
            raise ValueError(f"expected {self.n_critics} critics, got {len(critics)}")
        for j, critic in enumerate(critics):
            linears = [m for m in critic if isinstance(m, nn.Linear)]
            if len(linears) != len(self.weights):
                raise ValueError(
                    f"critic {j} has {len(linears)} linear layers, expected {len(self.weights)}"
                )
            for layer, lin in enumerate(linears):
                self.weights[layer][j].copy_(lin.weight.T)
                self.biases[layer][j, 0].copy_(lin.bias)

    def to_mlps(self) -> list[nn.Sequential]:
        """The critics as ``n_critics`` separate :func:`mlp` networks (copies of the weights)."""
        hidden = [w.shape[2] for w in self.weights[:-1]]
        critics = []
        for j in range(self.n_critics):
            critic = mlp(self.obs_dim + self.action_dim, 1, hidden)
            linears = [m for m in critic if isinstance(m, nn.Linear)]
            with torch.no_grad():
                for layer, lin in enumerate(linears):
                    lin.weight.copy_(self.weights[layer][j].T)
                    lin.bias.copy_(self.biases[layer][j, 0])
            critics.append(critic)
        return critics


class _StackedMLP(torch.autograd.Function):
    """``n`` ReLU MLPs on one shared input with hand-written backward (see :class:`TwinQ`).

    Forward: ``h_0 = x`` (broadcast to every critic), ``h_l = relu(h_{l-1} W_l + b_l)`` for the
    hidden layers and ``q = h_{L-1} W_L + b_L``. Backward, with ``g_L = dq``:
    ``dW_l = h_{l-1}^T g_l``, ``db_l = sum_B g_l``, ``g_{l-1} = (g_l W_l^T) * [h_{l-1} > 0]``
    and ``dx = sum_j g_{1,j} W_{1,j}^T``. Weight gradients are computed only for the weights
    that require them, so the actor loss (weights passed detached) pays only for ``dx``.
    Fewer autograd nodes and no intermediate copies make this faster than the
    module-by-module graph; tests check it against ``torch.nn.Linear`` critics.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        weights, biases = params[0::2], params[1::2]
        n = weights[0].shape[0]
        h = x.unsqueeze(0).expand(n, -1, -1)
        hidden: list[torch.Tensor] = [h]
        last = len(weights) - 1
        for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = h.relu_()
                hidden.append(h)
        ctx.save_for_backward(*hidden, *weights)
        ctx.n_layers = len(weights)
        return h.squeeze(-1)

    @staticmethod
    def backward(ctx, grad_q: torch.Tensor):  # type: ignore[override]
        saved = ctx.saved_tensors
        n_layers = ctx.n_layers
        hidden, weights = saved[:n_layers], saved[n_layers:]
        needs = ctx.needs_input_grad
        grads: list[torch.Tensor | None] = [None] * (1 + 2 * n_layers)
        g = grad_q.unsqueeze(-1)
        for i in range(n_layers - 1, -1, -1):
            h_in = hidden[i]
            if needs[1 + 2 * i]:
                grads[1 + 2 * i] = torch.bmm(h_in.transpose(1, 2), g)
            if needs[2 + 2 * i]:
                grads[2 + 2 * i] = g.sum(1, keepdim=True)
            if i > 0:
                g = torch.ops.aten.threshold_backward(
                    torch.bmm(g, weights[i].transpose(1, 2)), h_in, 0.0
                )
            elif needs[0]:
                grads[0] = torch.bmm(g, weights[0].transpose(1, 2)).sum(0)
        return tuple(grads)
