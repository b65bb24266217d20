"""Soft Actor-Critic (Haarnoja et al. 2018, arXiv:1812.05905) with explicit parameter freezing.

API notes for code built on this class (stable: the constructor, ``update``, ``act``,
``set_actor_params``, ``actor_params``, ``state_dict``/``load_state_dict``):

- the actor may implement ``sample``/``deterministic`` (:class:`~mlprl.rl.networks.Actor`) or
  only ``gaussian_params(obs) -> (mean, log_std)`` (pre-squash); SAC then squashes it itself;
- optimisers are ``torch.optim.Adam(fused=True)`` (one kernel per tensor; the same algorithm as
  the loop and foreach Adams, floating-point rounding may differ in the last bit);
- the temperature step uses the closed-form gradient ``dJ/dlog_alpha = -mean(log pi + H)``
  (no autograd pass); the critic step and the critics' part of the actor loss are
  differentiated by hand (:meth:`TwinQ.forward_saved`, ``param_grads``, ``input_grads``), and
  autograd only takes the actor loss's gradient from the action, ``log pi`` (and ``c(s)`` and
  the extra loss, where they carry one) through the actor.

One :meth:`SAC.update` on a batch ``(s, a, r, s', d)`` (``d`` = terminated) does, in order:

1. ``a~, log pi(a~|s) = actor.sample(s)`` (reparameterised, kept for steps 2 and 4);
2. temperature (if ``train_alpha``): ``J(alpha) = -mean(log_alpha * (log pi(a~|s) + H))``,
   ``H`` the target entropy (-dim(A) by default);
3. critics (if ``train_critic``): with ``a' ~ pi(.|s')`` and the target critics ``Q'``,
   ``y = r + gamma (1 - d) (min_j Q'_j(c(s'), a') - alpha log pi(a'|s'))`` and
   ``J(Q) = 0.5 sum_j mean((Q_j(c(s), a) - y)^2)``;
4. actor (if ``train_actor``): ``J(pi) = mean(alpha log pi(a~|s) - min_j Q_j(c(s), a~))``
   ``+ extra(s)``, through the critics as they are after step 3 (the order of SB3 and CleanRL);
5. target critics (if ``train_critic``): ``Q' <- Q' + tau (Q - Q')`` (one foreach lerp).

``alpha`` in steps 3 and 4 is the value before step 2's Adam step. ``c`` is the critic-input
hook (``critic_obs_fn``, identity by default): the multi-level method feeds its critic the
filtered state. In step 3, ``c(s)`` and ``c(s')`` are evaluated without gradient; in step 4
with gradient, so a trainable hook (a filter in ``actor_params``) also receives the actor
loss's gradient through the critic input.

Freezing is explicit. Each optimiser steps only its own parameters and each backward pass
computes only the gradients of the parameters being trained (``backward(inputs=...)``):
the critics' parameters get no gradient from the actor loss, and an actor parameter outside
``actor_params`` never receives a gradient or an Adam step, so it stays unchanged bit for bit;
with ``train_critic=False`` neither critics nor target critics move, with ``train_alpha=False``
alpha stays. ``actor_params`` (a list of the actor's parameters, by default all of them) says
which actor parameters the actor optimiser trains; changing the set (``set_actor_params`` or
the ``actor_params`` argument of ``update``) builds a fresh Adam for the new set.

Termination: ``d`` is Gymnasium's ``terminated`` only; a truncated transition (time limit)
bootstraps like any other (see :mod:`mlprl.rl.buffer`).

Speed (docs/performance-sac.md): stacked twin critics with a hand-written backward, called
directly (no autograd engine) in the critic step and the actor loss; no critic weight gradients
in the actor loss, and its action gradient taken through each sample's minimising critic only
(:meth:`~mlprl.rl.networks.TwinQ.min_action_grads`); the actor trunk, heads and squashed sample
as single autograd nodes with hand-written backwards; fused Adam stepped through
:func:`adam_step` (same kernels, without ``Optimizer.step``'s Python bookkeeping); foreach
Polyak; closed-form temperature gradient; actor parameters outside ``actor_params`` enter the
actor forward as constants (so frozen modules cost no backward); one host sync per update (the
metrics). For the default actor with every part trained (no critic-input hook, no extra loss)
the whole update runs without autograd (:meth:`SAC._update_direct`): the actor is evaluated
once on ``cat(s, s')`` (steps 1 and 3 use the same actor, before step 4's Adam step) and
differentiated by hand (:meth:`~mlprl.rl.networks.SquashedGaussianActor.param_grads`); the
noise is drawn in the same order as in the general path, so both give the same values (tests
compare them in float64).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from mlprl.rl.buffer import Batch
from mlprl.rl.config import SACConfig
from mlprl.rl.networks import (
    Actor,
    GaussianParamsActor,
    SquashedGaussianActor,
    TwinQ,
    squashed_gaussian_sample,
)

CriticObsFn = Callable[[torch.Tensor], torch.Tensor]
ExtraActorLoss = Callable[[torch.Tensor], torch.Tensor]


def _torch_minor(version: str) -> tuple[int, int]:
    major, minor = version.split("+")[0].split(".")[:2]
    return int(major), int(minor)


_FAST_ADAM = _torch_minor(torch.__version__) >= (2, 13) and hasattr(torch, "_fused_adam_")
"""The direct fused-Adam call below uses a private torch op whose signature is the one of torch
2.13-2.14 (the versions tested); other versions use ``Optimizer.step()``."""


def _step_block(
    optimizer: torch.optim.Adam, params: list[torch.Tensor], steps: list[torch.Tensor]
) -> torch.Tensor | None:
    """One tensor whose elements are the step counts ``steps`` of ``params`` (a param group),
    so that one ``add_`` advances them all (a foreach add on CPU scalars is a loop of
    per-tensor adds, ~15 per SAC update).

    On first use (or when the state was replaced, e.g. by ``load_state_dict``) the counts are
    copied into one 1-D tensor and each ``state[p]["step"]`` becomes a 0-d view of it: the
    same values, dtype and device, so ``step()``, ``state_dict`` and checkpoints see ordinary
    step tensors. Returns None (caller adds per tensor) if the counts differ or are not 0-d."""
    cache = optimizer.__dict__.setdefault("_mlprl_step_blocks", {})
    key = tuple(id(p) for p in params)
    entry = cache.get(key)
    if entry is not None and all(a is b for a, b in zip(entry[1], steps, strict=True)):
        return entry[0]
    first = steps[0]
    if any(t.ndim != 0 or t.dtype != first.dtype or t.device != first.device for t in steps):
        return None
    if len(steps) > 1 and not bool((torch.stack(steps) == first).all()):
        return None
    block = torch.full((len(steps),), float(first), dtype=first.dtype, device=first.device)
    views = [block[i] for i in range(len(steps))]
    for p, view in zip(params, views, strict=True):
        optimizer.state[p]["step"] = view
    steps[:] = views
    cache[key] = (block, views)
    return block


def adam_step(*optimizers: torch.optim.Adam) -> None:
    """``optimizer.step()`` of each given ``fused=True`` Adam, without its Python bookkeeping.

    Calls the same kernels as ``torch.optim.Adam.step`` (an add on the step counts, then
    ``torch._fused_adam_``) on the optimisers' own state tensors, so the result is bit for bit
    that of ``step()`` and each optimiser's ``state_dict`` stays valid. The kernel treats every
    tensor on its own, so the groups of several optimisers with the same hyper-parameters are
    stepped in one call. ``step()`` itself is used for an optimiser whenever the fast path does
    not apply: the first step (state not created yet), a parameter without gradient,
    non-float32 or non-CPU tensors, or options other than plain Adam (amsgrad, maximize, weight
    decay, tensor learning rates, step hooks).
    """
    merged: dict[tuple[float, float, float, float], list[list[torch.Tensor]]] = {}
    for optimizer in optimizers:
        calls = _fast_adam_calls(optimizer)
        if calls is None:
            optimizer.step()
            continue
        for group, params, grads, exp_avgs, exp_avg_sqs, steps in calls:
            beta1, beta2 = group["betas"]
            block = _step_block(optimizer, params, steps)
            if block is None:
                torch._foreach_add_(steps, 1)
            else:
                block.add_(1)
            lists = merged.setdefault(
                (group["lr"], beta1, beta2, group["eps"]), [[], [], [], [], []]
            )
            for acc, part in zip(lists, (params, grads, exp_avgs, exp_avg_sqs, steps), strict=True):
                acc.extend(part)
    for (lr, beta1, beta2, eps), (params, grads, exp_avgs, exp_avg_sqs, steps) in merged.items():
        torch._fused_adam_(
            params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            amsgrad=False,
            lr=lr,
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=eps,
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )


def _fast_adam_calls(optimizer: torch.optim.Adam) -> list[tuple[Any, ...]] | None:
    """Per param group ``(group, params, grads, exp_avgs, exp_avg_sqs, steps)`` for
    :func:`adam_step`'s direct kernel call, or None where ``step()`` must be used."""
    if (
        not _FAST_ADAM
        or optimizer._optimizer_step_pre_hooks
        or optimizer._optimizer_step_post_hooks
    ):
        return None
    calls = []
    for group in optimizer.param_groups:
        if (
            not group.get("fused")
            or group["amsgrad"]
            or group["maximize"]
            or group["weight_decay"] != 0
            or group["capturable"]
            or group["differentiable"]
            or isinstance(group["lr"], torch.Tensor)
        ):
            return None
        params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
        for p in group["params"]:
            state = optimizer.state.get(p)
            grad = p.grad
            if grad is None or not state or p.dtype != torch.float32 or p.device.type != "cpu":
                return None
            params.append(p)
            grads.append(grad)
            exp_avgs.append(state["exp_avg"])
            exp_avg_sqs.append(state["exp_avg_sq"])
            steps.append(state["step"])
        calls.append((group, params, grads, exp_avgs, exp_avg_sqs, steps))
    return calls


class SAC:
    """Soft Actor-Critic learner in the normalised action space [-1, 1]^A.

    Args:
        obs_dim: size of the (flat) observation given to ``act``, ``update`` and the actor.
        action_dim: size of the action.
        config: hyper-parameters; ``config.seed`` seeds network initialisation and sampling.
        actor: an :class:`~mlprl.rl.networks.Actor` module; by default a
            :class:`~mlprl.rl.networks.SquashedGaussianActor` with ``config.hidden_sizes``.
        critic_obs_dim: size of what the critics see, ``c(s)``; defaults to ``obs_dim``.
        critic_obs_fn: the hook ``c``, mapping a batch of observations (B, obs_dim) to critic
            inputs (B, critic_obs_dim); identity if None.
        actor_params: the actor parameters the actor optimiser trains (default: all).

    Attributes:
        actor, critic, critic_target: the networks (``critic_target`` never takes gradients).
        log_alpha: scalar tensor, the log entropy coefficient.
        actor_optimizer, critic_optimizer, alpha_optimizer: Adam optimisers.
        generator: the torch generator of every action sample the learner draws.
        num_updates: number of ``update`` calls so far.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        config: SACConfig | None = None,
        *,
        actor: nn.Module | None = None,
        critic_obs_dim: int | None = None,
        critic_obs_fn: CriticObsFn | None = None,
        actor_params: Iterable[nn.Parameter] | None = None,
    ) -> None:
        if obs_dim < 1:
            raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        self.config = config if config is not None else SACConfig()
        cfg = self.config
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.critic_obs_dim = int(critic_obs_dim) if critic_obs_dim is not None else self.obs_dim
        if self.critic_obs_dim < 1:
            raise ValueError(f"critic_obs_dim must be >= 1, got {critic_obs_dim}")
        self.critic_obs_fn = critic_obs_fn
        self.device = torch.device(cfg.device)
        self.target_entropy = cfg.resolved_target_entropy(action_dim)

        # nn.Linear initialises from torch's global CPU generator: seed it from config.seed
        # inside a fork so that the caller's global RNG state is left as it was.
        with torch.random.fork_rng(devices=[]):
            torch.default_generator.manual_seed(cfg.seed)
            if actor is None:
                actor = SquashedGaussianActor(
                    obs_dim, action_dim, cfg.hidden_sizes, cfg.log_std_bounds
                )
            self.critic = TwinQ(self.critic_obs_dim, action_dim, cfg.hidden_sizes, n_critics=2)
        if not isinstance(actor, nn.Module):
            raise ValueError(f"actor must be a torch.nn.Module, got {type(actor).__name__}")
        if isinstance(actor, Actor):
            self._sample = actor.sample
            self._deterministic = actor.deterministic
        elif isinstance(actor, GaussianParamsActor):
            self._sample = lambda obs, gen: squashed_gaussian_sample(
                *actor.gaussian_params(obs), gen
            )
            self._deterministic = lambda obs: torch.tanh(actor.gaussian_params(obs)[0])
        else:
            raise ValueError(
                "actor must implement sample(obs, generator) and deterministic(obs), "
                "or gaussian_params(obs) -> (mean, log_std)"
            )
        self.actor = actor.to(self.device)
        self.critic = self.critic.to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.tensor(
            float(np.log(cfg.init_alpha)),
            dtype=torch.float32,
            device=self.device,
            requires_grad=True,
        )
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed + 1)

        self._critic_params = list(self.critic.parameters())
        self._target_params = list(self.critic_target.parameters())
        self.critic_optimizer = self._adam(self._critic_params)
        self.alpha_optimizer = self._adam([self.log_alpha])
        self._actor_names = {id(p): n for n, p in self.actor.named_parameters()}
        self._actor_params: list[nn.Parameter] = []
        self.actor_optimizer: torch.optim.Adam
        self.set_actor_params(self.actor.parameters() if actor_params is None else actor_params)
        self.num_updates = 0
        self.direct_actor = True
        """Use the autograd-free update (:meth:`_update_direct`) where it applies: the default
        actor with all its parameters trained, no critic-input hook, no extra loss, actor and
        critics both trained. False forces the general path (same values; tests compare)."""

    # ------------------------------------------------------------------ parameters and optimisers
    def _adam(self, params: Sequence[torch.Tensor]) -> torch.optim.Adam:
        return torch.optim.Adam(params, lr=self.config.learning_rate, fused=True)

    @property
    def alpha(self) -> float:
        """The current entropy coefficient ``exp(log_alpha)``."""
        return float(self.log_alpha.detach().exp())

    @property
    def actor_params(self) -> list[nn.Parameter]:
        """The actor parameters the actor optimiser currently trains."""
        return list(self._actor_params)

    def actor_param_names(self) -> list[str]:
        """Names (as in ``actor.named_parameters()``) of the trained actor parameters."""
        return [self._actor_names[id(p)] for p in self._actor_params]

    def set_actor_params(self, params: Iterable[nn.Parameter]) -> None:
        """Train exactly ``params`` (a subset of the actor's parameters) with a fresh Adam.

        The actor's module set is re-read first, so modules added to a composite actor after
        construction (a new residual policy, a new filter) are accepted.
        """
        self._actor_names = {id(p): n for n, p in self.actor.named_parameters()}
        params = list(params)
        seen: set[int] = set()
        for p in params:
            if id(p) not in self._actor_names:
                raise ValueError(
                    "actor_params must be parameters of the actor (actor.named_parameters())"
                )
            if id(p) in seen:
                raise ValueError("actor_params must not repeat a parameter")
            seen.add(id(p))
        if not params:
            raise ValueError(
                "actor_params must name at least one parameter; use train_actor=False instead"
            )
        self._actor_params = params
        self._all_actor_params = list(self.actor.parameters())
        self._frozen_actor = [p for p in self._all_actor_params if id(p) not in seen]
        self.actor_optimizer = self._adam(params)

    @contextlib.contextmanager
    def _frozen_actor_params_constant(self) -> Iterator[None]:
        """Within the block, actor parameters outside ``actor_params`` enter as constants
        (``requires_grad`` off, restored on exit), so no graph is recorded for them and no
        gradient is computed for them: the hand-written network backwards
        (:mod:`mlprl.rl.networks`) skip what their inputs do not need."""
        switched = [p for p in self._frozen_actor if p.requires_grad]
        for p in switched:
            p.requires_grad_(False)
        try:
            yield
        finally:
            for p in switched:
                p.requires_grad_(True)

    def _same_actor_params(self, params: Iterable[nn.Parameter]) -> bool:
        return [id(p) for p in params] == [id(p) for p in self._actor_params]

    # ------------------------------------------------------------------ acting
    def _critic_obs(self, obs: torch.Tensor) -> torch.Tensor:
        return obs if self.critic_obs_fn is None else self.critic_obs_fn(obs)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Action(s) in [-1, 1]^A for one observation (obs_dim,) or a batch (B, obs_dim)."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        single = x.ndim == 1
        if single:
            x = x.unsqueeze(0)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(
                f"obs must have last dimension {self.obs_dim}, got shape {tuple(x.shape)}"
            )
        if not torch.isfinite(x).all():
            raise ValueError("obs must be finite")
        if deterministic:
            action = self._deterministic(x)
        else:
            action = self._sample(x, self.generator)[0]
        out = action.cpu().numpy()
        return out[0] if single else out

    # ------------------------------------------------------------------ learning
    @torch.no_grad()
    def td_target(self, batch: Batch, alpha: torch.Tensor | float | None = None) -> torch.Tensor:
        """Soft Bellman target ``y = r + gamma (1 - terminated) (min_j Q'_j(c(s'), a')
        - alpha log pi(a'|s'))``, shape (B,), with ``a' ~ pi(.|s')`` drawn from the learner's
        generator; ``alpha`` defaults to the current entropy coefficient. A terminated
        transition's target is exactly ``r``; a truncated one bootstraps like any other."""
        if alpha is None:
            alpha = self.log_alpha.detach().exp()
        next_action, next_log_pi = self._sample(batch.next_obs, self.generator)
        next_q = self.critic_target(self._critic_obs(batch.next_obs), next_action).min(0).values
        soft_v = next_q - alpha * next_log_pi
        # where() rather than a product: an exact r at terminal states, whatever soft_v is.
        return batch.rewards + torch.where(batch.terminated > 0.5, 0.0, self.config.gamma * soft_v)

    def _finish_update(self, metrics: dict[str, torch.Tensor]) -> dict[str, float]:
        """Count the update and return its metrics as floats (one host sync); a non-finite
        metric raises FloatingPointError naming the update and the metric."""
        self.num_updates += 1
        out = dict(zip(metrics, torch.stack(list(metrics.values())).tolist(), strict=True))
        for k, v in out.items():
            if not np.isfinite(v):
                raise FloatingPointError(f"SAC update {self.num_updates}: {k} is {v}")
        return out

    def update(
        self,
        batch: Batch,
        *,
        train_actor: bool = True,
        train_critic: bool = True,
        train_alpha: bool = True,
        actor_params: Iterable[nn.Parameter] | None = None,
        extra_actor_loss: ExtraActorLoss | None = None,
    ) -> dict[str, float]:
        """One gradient step of each trained part (see the module docstring for the equations).

        Args:
            batch: transitions on ``config.device``.
            train_actor: step the actor optimiser (on ``actor_params``).
            train_critic: step the critics and move the target critics.
            train_alpha: step log alpha (ignored when ``config.autotune_alpha`` is False).
            actor_params: if given and different from the current set, the actor optimiser is
                rebuilt for this set first (fresh Adam moments).
            extra_actor_loss: ``f(batch.obs) -> scalar tensor`` added to the actor loss (the
                filter stage's ``w_F * J_F``).

        Returns:
            Metrics as floats: ``losses/critic``, ``losses/actor``, ``losses/actor_extra``,
            ``losses/alpha``, ``values/q`` (mean Q of the batch actions), ``values/log_pi``,
            ``charts/alpha`` (alpha used in this update); only those of the trained parts.
        """
        if actor_params is not None and not self._same_actor_params(actor_params):
            self.set_actor_params(actor_params)
        train_alpha = train_alpha and self.config.autotune_alpha
        if (
            train_actor
            and train_critic
            and extra_actor_loss is None
            and self.critic_obs_fn is None
            and self.direct_actor
            and type(self.actor) is SquashedGaussianActor
            and not self._frozen_actor
        ):
            return self._update_direct(batch, train_alpha)
        cfg = self.config
        metrics: dict[str, torch.Tensor] = {}
        log_alpha = self.log_alpha.detach().clone()  # the value before this update's step
        alpha = log_alpha.exp()
        metrics["charts/alpha"] = alpha

        need_pi = train_actor or train_alpha
        if need_pi:
            with torch.set_grad_enabled(train_actor), self._frozen_actor_params_constant():
                pi_action, log_pi = self._sample(batch.obs, self.generator)
            metrics["values/log_pi"] = log_pi.detach().mean()

        if train_alpha:
            # J(alpha) = -mean(log_alpha (log pi + H)): its gradient is -mean(log pi + H).
            shifted = log_pi.detach().mean() + self.target_entropy
            self.log_alpha.grad = -shifted
            adam_step(self.alpha_optimizer)
            alpha_loss = -log_alpha * shifted
            metrics["losses/alpha"] = alpha_loss.detach()

        if train_critic:
            target = self.td_target(batch, alpha)
            with torch.no_grad():
                # Nothing upstream of the critics needs this loss's gradient (c(s) is taken
                # without gradient), so the critic step is computed directly, without the
                # autograd engine: dJ/dQ_j = (Q_j - y) / B, then the stacked backward.
                critic_obs = self._critic_obs(batch.obs)
                q, saved = self.critic.forward_saved(critic_obs, batch.actions)
                td_error = q - target.unsqueeze(0)
                critic_loss = 0.5 * td_error.square().mean(1).sum()
                grads = self.critic.param_grads(saved, td_error / td_error.shape[1])
                del saved
            for param, grad in zip(self._critic_params, grads, strict=True):
                param.grad = grad
            adam_step(self.critic_optimizer)
            metrics["losses/critic"] = critic_loss.detach()
            metrics["values/q"] = q.detach().mean()

        if train_actor:
            with self._frozen_actor_params_constant():
                critic_obs = self._critic_obs(batch.obs)
                extra = None
                if extra_actor_loss is not None:
                    extra = extra_actor_loss(batch.obs)
                    if extra.ndim != 0:
                        raise ValueError(
                            f"extra_actor_loss must return a scalar, got shape {tuple(extra.shape)}"
                        )
            # J(pi) = mean(alpha log pi - min_j Q_j(c(s), a~)) + extra. The critics' part is
            # differentiated by hand (their weights are constants here): dJ/dQ_j = -1/B where
            # critic j is the minimum, back through the stacked critic to a~ (and to c(s) if
            # it carries a gradient); dJ/dlog pi = alpha / B. autograd then takes these
            # gradients through the actor (and the hook and the extra loss) in one pass.
            with torch.no_grad():
                q_pi, saved = self.critic.forward_saved(critic_obs, pi_action)
                q_min, argmin = q_pi.min(0)
                n = q_min.shape[0]
                actor_loss = (alpha * log_pi - q_min).mean()
                if critic_obs.requires_grad:
                    grad_q = torch.zeros_like(q_pi).scatter_(0, argmin.unsqueeze(0), -1.0 / n)
                    grad_obs, grad_action = self.critic.input_grads(saved, grad_q, obs=True)
                else:  # each sample through its minimising critic only
                    grad_obs = None
                    grad_action = self.critic.min_action_grads(saved, argmin, -1.0 / n)
                del saved
            pairs = [(pi_action, grad_action), (log_pi, (alpha / n).expand_as(log_pi))]
            if grad_obs is not None:
                pairs.append((critic_obs, grad_obs))
            if extra is not None:
                metrics["losses/actor_extra"] = extra.detach()
                actor_loss = actor_loss + extra.detach()
                pairs.append((extra, torch.ones_like(extra)))
            pairs = [(t, g) for t, g in pairs if t.requires_grad]
            if not pairs:
                raise RuntimeError(
                    "the actor loss does not depend on any trained actor parameter "
                    "(nothing in it requires grad)"
                )
            for param in self._actor_params:
                param.grad = None
            torch.autograd.backward(
                [t for t, _ in pairs], [g for _, g in pairs], inputs=self._actor_params
            )
            adam_step(self.actor_optimizer)
            metrics["losses/actor"] = actor_loss

        if train_critic:
            with torch.no_grad():
                torch._foreach_lerp_(self._target_params, self._critic_params, cfg.tau)

        return self._finish_update(metrics)

    def _update_direct(self, batch: Batch, train_alpha: bool) -> dict[str, float]:
        """:meth:`update` of the default actor with every part trained, without autograd.

        The same steps and values as the general path (tests compare them): the actor is
        evaluated once on ``cat(s, s')`` (it is the same actor for the actor loss and the
        target, both taken before the actor step), with the noise drawn as the general path
        draws it (``s`` rows first, then ``s'`` rows, from the learner's generator), and its
        gradient is taken by :meth:`SquashedGaussianActor.param_grads` on the ``s`` rows.
        """
        cfg = self.config
        actor = self.actor
        metrics: dict[str, torch.Tensor] = {}
        log_alpha = self.log_alpha.detach().clone()
        alpha = log_alpha.exp()
        metrics["charts/alpha"] = alpha
        obs, next_obs = batch.obs, batch.next_obs
        n = obs.shape[0]
        eps = torch.empty((2 * n, self.action_dim), dtype=obs.dtype, device=obs.device)
        eps[:n].normal_(generator=self.generator)
        eps[n:].normal_(generator=self.generator)
        with torch.no_grad():
            both = torch.cat((obs, next_obs))
            actions, log_probs, actor_saved = actor.sample_saved(both, eps)
            pi_action, next_action = actions[:n], actions[n:]
            log_pi, next_log_pi = log_probs[:n], log_probs[n:]
            metrics["values/log_pi"] = log_pi.mean()

            if train_alpha:  # its Adam step is taken with the actor's (one kernel call)
                shifted = metrics["values/log_pi"] + self.target_entropy
                self.log_alpha.grad = -shifted
                metrics["losses/alpha"] = -log_alpha * shifted

            # critics: y = r + gamma (1 - d) (min_j Q'_j(s', a') - alpha log pi(a'|s'))
            next_q = self.critic_target(next_obs, next_action).min(0).values
            soft_v = next_q - alpha * next_log_pi
            target = batch.rewards + torch.where(batch.terminated > 0.5, 0.0, cfg.gamma * soft_v)
            q, saved = self.critic.forward_saved(obs, batch.actions)
            td_error = q - target.unsqueeze(0)
            metrics["losses/critic"] = 0.5 * td_error.square().mean(1).sum()
            metrics["values/q"] = q.mean()
            grads = self.critic.param_grads(saved, td_error / td_error.shape[1])
            del saved
            for param, grad in zip(self._critic_params, grads, strict=True):
                param.grad = grad
            adam_step(self.critic_optimizer)

            # actor: J = mean(alpha log pi - min_j Q_j(s, a~)) through the updated critics
            q_pi, saved = self.critic.forward_saved(obs, pi_action)
            q_min, argmin = q_pi.min(0)
            metrics["losses/actor"] = (alpha * log_pi - q_min).mean()
            grad_action = self.critic.min_action_grads(saved, argmin, -1.0 / n)
            del saved
            grads = actor.param_grads(actor_saved, grad_action, alpha / n, rows=n)
            del actor_saved
            for param, grad in zip(self._all_actor_params, grads, strict=True):
                param.grad = grad
            if train_alpha:
                adam_step(self.actor_optimizer, self.alpha_optimizer)
            else:
                adam_step(self.actor_optimizer)

            torch._foreach_lerp_(self._target_params, self._critic_params, cfg.tau)

        return self._finish_update(metrics)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything the learner holds, as explicit tensors/dicts (no pickled objects)."""
        return {
            "config": self.config.to_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_param_names": self.actor_param_names(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "alpha_optimizer": self.alpha_optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output into a learner built with the same shapes.

        The trained actor-parameter set is restored by name before its optimiser state.
        """
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        by_name = dict(self.actor.named_parameters())
        missing = [n for n in state["actor_param_names"] if n not in by_name]
        if missing:
            raise ValueError(f"checkpoint trains actor parameters this actor lacks: {missing}")
        self.set_actor_params([by_name[n] for n in state["actor_param_names"]])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.generator.set_state(state["generator"])
        self.num_updates = int(state["num_updates"])
