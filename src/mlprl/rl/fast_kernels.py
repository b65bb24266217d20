"""The fused forwards and hand-written backwards behind SAC's fast path (``SAC(fast=True)``).

They compute the same functions as the plain networks of :mod:`mlprl.rl.actor`,
:mod:`mlprl.rl.critic` and :mod:`mlprl.rl.distributions` (tests check values and gradients
against them in float64), with fewer operations (docs/performance-sac.md):

- :class:`_ReLUMLP`: the actor's trunk and both heads (merged into one layer) as one autograd
  node; :class:`_SquashedSample`: the squashed-Gaussian sample as another
  (:func:`actor_gaussian_params`, :func:`fused_squashed_gaussian_sample`);
- :class:`_StackedMLP`: the stacked critics as one autograd node (:func:`critic_forward`);
- without autograd at all, what :mod:`mlprl.rl.sac_fast` calls: :func:`actor_sample_saved` /
  :func:`actor_param_grads` (the default actor's sample and parameter gradients),
  :func:`critic_forward_saved` with :func:`critic_param_grads` / :func:`critic_input_grads`,
  and :func:`critic_min_action_grads` (the action gradient of ``min_j Q_j`` through each
  sample's minimising critic only). One-unit output layers (the Q value) use matrix-vector
  products.

The actor functions take a :class:`~mlprl.rl.actor.SquashedGaussianActor`, the critic ones a
:class:`~mlprl.rl.critic.TwinQ` (read through their parameters; this module imports neither).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple, ParamSpec, TypeVar

import torch
from torch import nn

from mlprl.rl.distributions import LOG_SQRT_2PI, tanh_log_det

_P = ParamSpec("_P")
_R = TypeVar("_R")
_THRESHOLD_BACKWARD = torch.ops.aten.threshold_backward.grad_input


def _without_grad(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Like ``@torch.no_grad()``, but enters the context only when grad mode is on (the SAC
    update calls these functions inside its own ``no_grad`` block: the context manager costs
    more than the small operations it would wrap)."""

    @functools.wraps(fn)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        if not torch.is_grad_enabled():
            return fn(*args, **kwargs)
        with torch.no_grad():
            return fn(*args, **kwargs)

    return wrapper


def _bias_relu_(h: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``relu(h + bias)`` in place on ``h``: one fused pass on the CPU (``aten::_add_relu_``
    has CPU kernels only), two in-place passes elsewhere; the same values either way."""
    if h.device.type == "cpu":
        return torch.ops.aten._add_relu_(h, bias)
    return h.add_(bias).relu_()


# ---------------------------------------------------------------------- squashed Gaussian sample
def _squash(
    mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(tanh(u), log pi, std eps)`` with ``u = mean + std eps`` (no autograd graph)."""
    std_eps = torch.exp(log_std).mul_(eps)
    u = mean + std_eps
    log_prob = (-0.5 * eps.square() - log_std - LOG_SQRT_2PI).sum(-1) - tanh_log_det(u).sum(-1)
    return torch.tanh(u), log_prob, std_eps


class _SquashedSample(torch.autograd.Function):
    """``(mean, log_std, eps) -> (tanh(u), log pi)`` with ``u = mean + exp(log_std) eps``.

    One autograd node instead of about fifteen. The values are computed with the formulas of
    :mod:`mlprl.rl.distributions`; the backward uses ``d log pi / du = 2 tanh(u)`` (the
    derivative of ``-log(1 - tanh(u)^2)``), ``d tanh(u) / du = 1 - tanh(u)^2``,
    ``du/d mean = 1``, ``du/d log_std = std eps`` and ``d log pi / d log_std = -1`` for the
    Gaussian term (``eps`` is the fixed noise of the reparameterisation). Tests check it
    against autograd.
    """

    @staticmethod
    def forward(ctx, mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor):  # type: ignore[override]
        action, log_prob, std_eps = _squash(mean, log_std, eps)
        ctx.save_for_backward(action, std_eps)
        return action, log_prob

    @staticmethod
    def backward(ctx, grad_action: torch.Tensor, grad_log_prob: torch.Tensor):  # type: ignore[override]
        action, std_eps = ctx.saved_tensors
        g_lp = grad_log_prob.unsqueeze(-1)
        # tanh's own backward kernel, grad * (1 - tanh^2), as autograd would evaluate it.
        grad_u = torch.ops.aten.tanh_backward(grad_action, action)
        grad_u = grad_u.add_(action.mul(g_lp), alpha=2.0)
        grad_mean = grad_u if ctx.needs_input_grad[0] else None
        grad_log_std = None
        if ctx.needs_input_grad[1]:
            grad_log_std = (grad_u * std_eps).sub_(g_lp)
        return grad_mean, grad_log_std, None


def fused_squashed_gaussian_sample(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`mlprl.rl.distributions.squashed_gaussian_sample` (same noise draw, same values)
    as one :class:`_SquashedSample` node (no node at all without grad mode)."""
    eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    if not torch.is_grad_enabled():
        return _squash(mean, log_std, eps)[:2]
    return _SquashedSample.apply(mean, log_std, eps)


# ---------------------------------------------------------------------- ReLU MLP (nn.Linear layout)
def relu_mlp_forward(
    x: torch.Tensor, params: Sequence[torch.Tensor]
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``Linear -> ReLU -> ... -> Linear`` on ``x`` (B, in) with ``params = (W_0, b_0, W_1,
    ...)`` in ``nn.Linear`` layout; returns the output and the layer inputs (no autograd graph
    of its own: run under ``no_grad`` or inside :class:`_ReLUMLP`)."""
    weights, biases = params[0::2], params[1::2]
    h = x
    hidden: list[torch.Tensor] = [x]
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        if i < last:
            # mm then one fused in-place bias + ReLU pass (addmm copies the bias in first).
            h = _bias_relu_(torch.mm(h, w.t()), b)
            hidden.append(h)
        else:
            h = torch.addmm(b, h, w.t())
    return h, hidden


def relu_mlp_backward(
    hidden: Sequence[torch.Tensor],
    weights: Sequence[torch.Tensor],
    grad_out: torch.Tensor,
    needs: Sequence[bool],
) -> list[torch.Tensor | None]:
    """Gradients of ``sum(grad_out * out)`` for :func:`relu_mlp_forward`'s ``out``.

    ``needs`` (length ``1 + 2 L``) says which of ``(x, W_0, b_0, W_1, ...)`` need a gradient;
    returns a list of the same length (None where not needed): ``dW_l = g_l^T h_{l-1}``,
    ``db_l = sum_B g_l``, ``g_{l-1} = (g_l W_l) * [h_{l-1} > 0]`` (mask applied in place) and
    ``dx = g_1 W_1``; the backward stops at the lowest layer that still needs one.
    """
    n_layers = len(weights)
    grads: list[torch.Tensor | None] = [None] * (1 + 2 * n_layers)
    # lowest[i]: whether anything at layer i or below (or x) needs a gradient.
    lowest = [needs[0]]
    for i in range(n_layers):
        lowest.append(lowest[-1] or needs[1 + 2 * i] or needs[2 + 2 * i])
    g = grad_out
    for i in range(n_layers - 1, -1, -1):
        h_in = hidden[i]
        if needs[1 + 2 * i]:
            grads[1 + 2 * i] = torch.mm(g.t(), h_in)
        if needs[2 + 2 * i]:
            grads[2 + 2 * i] = g.sum(0)
        if not lowest[i]:
            break
        if i > 0:
            g = torch.mm(g, weights[i])
            g = _THRESHOLD_BACKWARD(g, h_in, 0.0, grad_input=g)  # ReLU mask, in place
        else:
            grads[0] = torch.mm(g, weights[0])
    return grads


class _ReLUMLP(torch.autograd.Function):
    """``Linear -> ReLU -> ... -> Linear`` (``nn.Linear`` weight layout (out, in)) in one node.

    Forward: ``h_0 = x``, ``h_l = relu(h_{l-1} W_l^T + b_l)`` for all but the last layer, whose
    output has no activation. Backward: :func:`relu_mlp_backward`; only the gradients asked for
    are computed. Same values as ``nn.Linear``/``nn.ReLU`` modules (tests check values and
    gradients), with fewer autograd nodes, no bias copy into each output and no separate ReLU
    output or mask tensors.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        weights = params[0::2]
        out, hidden = relu_mlp_forward(x, params)
        ctx.save_for_backward(*hidden, *weights)
        ctx.n_layers = len(weights)
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):  # type: ignore[override]
        saved = ctx.saved_tensors
        n_layers = ctx.n_layers
        hidden, weights = saved[:n_layers], saved[n_layers:]
        needs = ctx.needs_input_grad
        return tuple(relu_mlp_backward(hidden, weights, grad_out, needs))


# ---------------------------------------------------------------------- stacked MLPs (critics)
def stacked_mlp_forward(
    x: torch.Tensor, weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor]
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``n`` stacked ReLU MLPs (weights (n, in, out), biases (n, 1, out)) on one input ``x``.

    Returns ``q`` of shape (n, B) and the layer inputs ``[h_0, ..., h_{L-1}]`` that
    :func:`stacked_mlp_backward` needs (``h_0`` is ``x`` broadcast to (n, B, in)). No autograd
    graph is recorded by the operations themselves (callers run it under ``no_grad`` or inside
    :class:`_StackedMLP`).
    """
    n = weights[0].shape[0]
    h = x.unsqueeze(0).expand(n, -1, -1)
    hidden: list[torch.Tensor] = [h]
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        if i < last:
            # bmm then one fused in-place bias + ReLU pass: baddbmm would first copy the
            # broadcast bias into the output (an extra pass over fresh memory).
            h = _bias_relu_(torch.bmm(h, w), b)
            hidden.append(h)
        elif w.shape[2] == 1:
            # one output unit (the Q value): n matrix-vector products, cheaper than a bmm
            # with one output column
            q = torch.empty((n, h.shape[1]), dtype=h.dtype, device=h.device)
            for h_j, w_j, q_j in zip(h.unbind(), w.view(n, -1).unbind(), q.unbind(), strict=True):
                torch.mv(h_j, w_j, out=q_j)
            return q.add_(b.view(n, 1)), hidden
        else:
            h = torch.baddbmm(b, h, w)
    return h.squeeze(-1), hidden


def stacked_mlp_backward(
    hidden: Sequence[torch.Tensor],
    weights: Sequence[torch.Tensor],
    grad_q: torch.Tensor,
    param_grads: bool = True,
    x_cols: tuple[int, int] | None = None,
    consume: bool = False,
) -> tuple[torch.Tensor | None, list[torch.Tensor]]:
    """Gradients of ``sum(grad_q * q)`` for :func:`stacked_mlp_forward`'s ``q``.

    With ``g_L = grad_q``: ``dW_l = h_{l-1}^T g_l``, ``db_l = sum_B g_l``,
    ``g_{l-1} = (g_l W_l^T) * [h_{l-1} > 0]`` and ``dx = sum_j g_{1,j} W_{1,j}^T``.

    Args:
        hidden, weights: the forward's saved layer inputs and the weights it used.
        grad_q: (n, B).
        param_grads: compute ``[dW_0, ..., dW_{L-1}, db_0, ..., db_{L-1}]`` (the order of
            the critic's parameters); else return an empty list.
        x_cols: if given, ``(start, stop)`` columns of ``x`` whose gradient is wanted (B,
            stop - start); None: no input gradient.
        consume: the caller gives up ``hidden``: the last hidden layer's buffer is reused
            for its own gradient (one fresh (n, B, width) tensor fewer); ``hidden`` is
            invalid afterwards.
    """
    n_layers = len(weights)
    d_weights: list[torch.Tensor] = []
    d_biases: list[torch.Tensor] = []
    dx = None
    g = grad_q.unsqueeze(-1)
    for i in range(n_layers - 1, -1, -1):
        h_in = hidden[i]
        if param_grads:
            if g.shape[2] == 1:  # one output unit: n matrix-vector products
                n = g.shape[0]
                d_w = torch.empty((n, h_in.shape[2], 1), dtype=g.dtype, device=g.device)
                for h_j, g_j, d_j in zip(
                    h_in.transpose(1, 2).unbind(),
                    g.view(n, -1).unbind(),
                    d_w.view(n, -1).unbind(),
                    strict=True,
                ):
                    torch.mv(h_j, g_j, out=d_j)
                d_weights.append(d_w)
            else:
                d_weights.append(torch.bmm(h_in.transpose(1, 2), g))
            d_biases.append(g.sum(1, keepdim=True))
        if i > 0:
            w_t = weights[i].transpose(1, 2)
            # A one-unit layer (the Q output) makes g W^T an outer product: a broadcast
            # product is exact and far cheaper than a k=1 matrix product.
            if w_t.shape[1] == 1 and consume:
                # [h > 0] g w^T in h's own buffer (h >= 0 after the ReLU, so sign(h) is the
                # mask; 1 * g is exact, so the values equal the product below bit for bit).
                g = h_in.sign_().mul_(g).mul_(w_t)
            else:
                g = g * w_t if w_t.shape[1] == 1 else torch.bmm(g, w_t)
                g = _THRESHOLD_BACKWARD(g, h_in, 0.0, grad_input=g)  # ReLU mask, in place
        elif x_cols is not None:
            w0 = weights[0][:, x_cols[0] : x_cols[1], :]
            dx = torch.bmm(g, w0.transpose(1, 2)).sum(0)
    return dx, d_weights[::-1] + d_biases[::-1]


class _StackedMLP(torch.autograd.Function):
    """:func:`stacked_mlp_forward` / :func:`stacked_mlp_backward` as one autograd node.

    Inputs ``(obs, action, W_0, b_0, W_1, b_1, ...)``; the MLP input is ``cat(obs, action)``.
    Weight gradients are computed only when the weights require them (the actor loss passes
    them detached and pays only for the input gradient), and the input gradient only for the
    inputs that require it (usually just the action). Fewer autograd nodes and no intermediate
    copies make this faster than the module-by-module graph; tests check it against
    ``torch.nn.Linear`` critics.
    """

    @staticmethod
    def forward(
        ctx, obs: torch.Tensor, action: torch.Tensor, *params: torch.Tensor
    ) -> torch.Tensor:  # type: ignore[override]
        weights, biases = params[0::2], params[1::2]
        q, hidden = stacked_mlp_forward(torch.cat((obs, action), dim=-1), weights, biases)
        ctx.save_for_backward(*hidden, *weights)
        ctx.n_layers = len(weights)
        ctx.obs_dim = obs.shape[-1]
        return q

    @staticmethod
    def backward(ctx, grad_q: torch.Tensor):  # type: ignore[override]
        saved = ctx.saved_tensors
        n_layers = ctx.n_layers
        hidden, weights = saved[:n_layers], saved[n_layers:]
        needs = ctx.needs_input_grad
        d = ctx.obs_dim
        width = weights[0].shape[1]
        need_obs, need_action = needs[0], needs[1]
        cols = None
        if need_obs or need_action:
            cols = (0 if need_obs else d, width if need_action else d)
        param_grads = any(needs[2:])
        dx, dparams = stacked_mlp_backward(hidden, weights, grad_q, param_grads, cols)
        d_obs = d_action = None
        if dx is not None:
            if need_obs:
                d_obs = dx[:, :d]
            if need_action:
                d_action = dx[:, d - cols[0] :]
        grads: list[torch.Tensor | None] = [d_obs, d_action]
        for i in range(n_layers):
            grads.append(dparams[i] if param_grads and needs[2 + 2 * i] else None)
            grads.append(dparams[n_layers + i] if param_grads and needs[3 + 2 * i] else None)
        return tuple(grads)


# ---------------------------------------------------------------------- the actor
class ActorSaved(NamedTuple):
    """What :func:`actor_sample_saved` keeps for :func:`actor_param_grads`."""

    hidden: list[torch.Tensor]
    """The MLP's layer inputs ``[x, h_1, ...]`` (each (B, width))."""
    weights: list[torch.Tensor]
    """The weights the forward used (trunk layers, then the merged heads)."""
    raw_log_std: torch.Tensor
    """The log-std head's output before the clamp, (B, A)."""
    action: torch.Tensor
    """``tanh(u)``, (B, A)."""
    std_eps: torch.Tensor
    """``exp(log_std) * eps``, (B, A)."""


def _actor_mlp_params(actor: nn.Module) -> list[torch.Tensor]:
    """``[W_0, b_0, ..., W_head, b_head]`` of the actor's trunk layers and merged heads (the
    heads' weights and biases concatenated, mean rows first: a copy, 2A x width)."""
    params: list[torch.Tensor] = []
    for module in actor.trunk:
        if isinstance(module, nn.Linear):
            params += [module.weight, module.bias]
    params.append(torch.cat((actor.mean_head.weight, actor.log_std_head.weight)))
    params.append(torch.cat((actor.mean_head.bias, actor.log_std_head.bias)))
    return params


def actor_gaussian_params(actor: nn.Module, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The actor's ``gaussian_params(obs)`` as one :class:`_ReLUMLP` node (trunk layers, then
    both heads as one layer): the same function as ``trunk`` followed by the two heads."""
    params = _actor_mlp_params(actor)
    flat = obs.reshape(-1, obs.shape[-1])
    if torch.is_grad_enabled():
        out = _ReLUMLP.apply(flat, *params)
    else:
        out = relu_mlp_forward(flat, params)[0]
    out = out.reshape(*obs.shape[:-1], 2 * actor.action_dim)
    mean, log_std = out.split(actor.action_dim, dim=-1)
    return mean, log_std.clamp(*actor.log_std_bounds)


@_without_grad
def actor_sample_saved(
    actor: nn.Module, obs: torch.Tensor, eps: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, ActorSaved]:
    """The actor's ``sample`` with the given noise ``eps`` (B, A), without autograd: the
    action, its log-probability and what :func:`actor_param_grads` needs. The values are those
    of ``sample`` (same operations); SAC calls this once on ``cat(s, s')`` for the actor-loss
    and the target samples (the actor is the same in both)."""
    params = _actor_mlp_params(actor)
    out, hidden = relu_mlp_forward(obs, params)
    raw_log_std = out[:, actor.action_dim :]
    log_std = raw_log_std.clamp(*actor.log_std_bounds)
    action, log_prob, std_eps = _squash(out[:, : actor.action_dim], log_std, eps)
    saved = ActorSaved(hidden, params[0::2], raw_log_std, action, std_eps)
    return action, log_prob, saved


@_without_grad
def actor_param_grads(
    actor: nn.Module,
    saved: ActorSaved,
    grad_action: torch.Tensor,
    grad_log_prob: torch.Tensor,
    rows: int | None = None,
) -> list[torch.Tensor]:
    """Gradients of ``sum(grad_action * a) + sum(grad_log_prob * log pi)`` with respect to
    ``actor.parameters()`` (same order), for the first ``rows`` rows (default all) of the
    batch of :func:`actor_sample_saved`; ``grad_log_prob`` broadcasts against (rows,).

    The backward of :class:`_SquashedSample`, the clamp's (gradient passed where
    ``low <= raw <= high``, as autograd's), then :func:`relu_mlp_backward` through the merged
    heads and the trunk, the head gradient split back into the two heads. Tests check it
    against autograd."""
    n = saved.action.shape[0] if rows is None else rows
    action, std_eps, raw = saved.action[:n], saved.std_eps[:n], saved.raw_log_std[:n]
    g_lp = grad_log_prob.unsqueeze(-1)
    grad_u = torch.ops.aten.tanh_backward(grad_action, action)
    grad_u = grad_u.add_(action.mul(g_lp), alpha=2.0)
    grad_log_std = (grad_u * std_eps).sub_(g_lp)
    low, high = actor.log_std_bounds
    inside = (raw >= low).logical_and_(raw <= high)
    grad_out = torch.cat((grad_u, grad_log_std.mul_(inside)), dim=1)
    hidden = [h[:n] for h in saved.hidden]
    needs = [False] + [True] * (2 * len(saved.weights))
    grads = relu_mlp_backward(hidden, saved.weights, grad_out, needs)[1:]
    a = actor.action_dim
    d_head_w, d_head_b = grads[-2], grads[-1]
    return [
        *grads[:-2],
        d_head_w[:a],
        d_head_b[:a],
        d_head_w[a:],
        d_head_b[a:],
    ]


# ---------------------------------------------------------------------- the critics
def _critic_layers(critic: nn.Module) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    # The ParameterLists' own dicts: indexing a ParameterList goes through __getitem__ per
    # element, a measurable cost at three critic calls per update.
    return list(critic.weights._parameters.values()), list(critic.biases._parameters.values())


def critic_forward(
    critic: nn.Module, obs: torch.Tensor, action: torch.Tensor, param_grads: bool = True
) -> torch.Tensor:
    """The critic's ``forward(obs, action, param_grads)`` as one :class:`_StackedMLP` node
    (no node at all without grad mode, e.g. for the target critics)."""
    weights, biases = _critic_layers(critic)
    if not torch.is_grad_enabled():
        return stacked_mlp_forward(torch.cat((obs, action), dim=-1), weights, biases)[0]
    params: list[torch.Tensor] = []
    for w, b in zip(weights, biases, strict=True):
        params += [w, b] if param_grads else [w.detach(), b.detach()]
    return _StackedMLP.apply(obs, action, *params)


@_without_grad
def critic_forward_saved(
    critic: nn.Module, obs: torch.Tensor, action: torch.Tensor
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``Q_j(obs, action)`` (n_critics, B) without autograd, and the saved activations for
    :func:`critic_param_grads` / :func:`critic_input_grads` / :func:`critic_min_action_grads`."""
    return stacked_mlp_forward(torch.cat((obs, action), dim=-1), *_critic_layers(critic))


@_without_grad
def critic_input_grads(
    critic: nn.Module, saved: list[torch.Tensor], grad_q: torch.Tensor, obs: bool = False
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """Gradients of ``sum(grad_q * Q)`` with respect to the inputs of
    :func:`critic_forward_saved`: ``(d obs or None unless obs=True, d action)``; no weight
    gradient is computed. ``saved`` is used up (its buffers are reused)."""
    d = critic.obs_dim
    cols = (0 if obs else d, d + critic.action_dim)
    dx = stacked_mlp_backward(saved, _critic_layers(critic)[0], grad_q, False, cols, True)[0]
    return (dx[:, :d] if obs else None), dx[:, cols[1] - cols[0] - critic.action_dim :]


@_without_grad
def critic_min_action_grads(
    critic: nn.Module, saved: list[torch.Tensor], argmin: torch.Tensor, scale: float
) -> torch.Tensor:
    """``d/d action`` of ``scale * sum_b Q_{argmin_b}(obs_b, action_b)`` (B, action_dim):
    the action gradient of ``scale * sum(min_j Q_j)`` with ``argmin`` (B,) the minimising
    critic of each sample (:func:`critic_input_grads` with ``grad_q`` = ``scale`` at the
    argmin, 0 elsewhere, up to summation order).

    Each sample is taken back through its minimising critic only (its rows of the saved
    activations gathered per critic), so the backward costs one critic's matrix products
    instead of ``n_critics``': the other critics' contributions are exact zeros.
    """
    weights = _critic_layers(critic)[0]
    d, n_layers = critic.obs_dim, len(weights)
    grad = torch.empty(
        (argmin.shape[0], critic.action_dim), dtype=saved[0].dtype, device=saved[0].device
    )
    for j in range(critic.n_critics):
        rows = (argmin == j).nonzero().squeeze(1)
        if rows.numel() == 0:
            continue
        h = saved[n_layers - 1][j].index_select(0, rows)
        # output layer (one unit): g = scale w^T, through the last ReLU (h >= 0: sign(h)
        # is its mask, and sign(h) * scale * w is exact)
        g = h.sign_().mul_(weights[-1][j, :, 0].mul(scale))
        for i in range(n_layers - 2, 0, -1):
            g = torch.mm(g, weights[i][j].t())
            mask = saved[i][j].index_select(0, rows)
            g = _THRESHOLD_BACKWARD(g, mask, 0.0, grad_input=g)
        grad.index_copy_(0, rows, torch.mm(g, weights[0][j, d:, :].t()))
    return grad


@_without_grad
def critic_param_grads(
    critic: nn.Module, saved: list[torch.Tensor], grad_q: torch.Tensor
) -> list[torch.Tensor]:
    """Gradients of ``sum(grad_q * Q)`` with respect to ``critic.parameters()`` (same order:
    weights, then biases), for the activations ``saved`` by :func:`critic_forward_saved`
    (used up: its buffers are reused)."""
    return stacked_mlp_backward(saved, _critic_layers(critic)[0], grad_q, True, None, True)[1]
