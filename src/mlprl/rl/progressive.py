"""Algorithm 1: progressive multi-level SAC on top of the staged SAC loop.

:class:`ProgressiveSAC` is the paper's method on a ladder of m levels, run by
:class:`mlprl.rl.staged.StagedSACTrainer`:

1. ``base`` at level 0: the base module and the critic train (SAC, alpha tuned);
2. for each finer level L: ``filter`` — only the new filter F(. | delta_{L-1}) trains, with
   J_A = J_pi + omega_F J_F, J_pi through the frozen policy modules and frozen critic, alpha
   frozen; then ``residual`` — the new residual module and the critic (and alpha) train, every
   filter and earlier module frozen; during the first ``residual_critic_warmup`` share of the
   stage only the critic trains (critic burn-in on the new level's data, see docs/method.md);
   the residual module's Adam uses ``residual_learning_rate`` when one is set. Options against
   the critic's extrapolation error off the buffer's actions (docs/method.md, "Residual
   stage"): the bounded residual (``residual_bound``), the pull towards the base
   (``residual_bc_weight``) and the conservative critic term (``residual_conservative_weight``,
   through the whole stage, burn-in included); a freshly initialised critic for each residual
   stage (``residual_critic_reset``: e.g. a LayerNorm ensemble, ``sac.n_critics``,
   ``sac.critic_subset``, ``sac.critic_layer_norm``) with more updates during its burn-in
   (``residual_critic_warmup_gradient_steps``); prior-level data in the critic's batches
   (``residual_prior_fraction``: RLPD's symmetric sampling, the previous resolution's buffer
   kept at the resolution change; the actor and alpha see fine-level states only).

Optional stage gate (``stage_gate_episodes`` > 0; not in the paper, off by default): when a filter
or residual stage ends, the policy with and without its new module is evaluated on a few
deterministic episodes at that level, and a module that lowers the mean return is dropped (a
filter bypassed, a residual module reset to its no-op start), so a stage cannot leave the policy
worse than it found it on those episodes (docs/method.md).

What the critic sees (``MethodConfig.critic_input``): by default, as in the paper, the fully
filtered state ``s^1 = F_0(...F_{L-1}(s^p)) + s^i``. At level 0 this is the raw coarse window,
and at finer levels the filters map the window back into the coarse space the critic was
trained on, so the critic trained at level 0 stays valid as Q_old in the filter stage and its
training continues on the same input distribution in the residual stage. By default the filter
gets J_pi's gradient only through the action (``FilterConfig.critic_input_grad``): letting it
move the frozen critic's input would reward it for making states *look* valuable rather than for
making the base policy act well.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mlprl.rl.method import StagePlan
from mlprl.rl.method_config import gate_episodes
from mlprl.rl.multilevel import MultiLevelPolicy
from mlprl.rl.sac import SAC
from mlprl.rl.staged import StagedSACTrainer, with_walls

GATE_MAX_EPISODE_STEPS = 10_000
"""Step cap of one stage-gate episode (for environments without a time limit)."""


class ProgressiveSAC(StagedSACTrainer):
    """Multi-level progressive SAC (Algorithm 1; see the module docstring)."""

    name = "progressive"
    _method_names = ("progressive",)

    def _make_plan(self) -> list[StagePlan]:
        c = self.config
        m = len(self.env_factories)
        if len(c.level_steps) != m:
            raise ValueError(
                f"level_steps must have one entry per level ({m}), got {len(c.level_steps)}"
            )
        if m > 1 and c.filter_steps < 1:
            raise ValueError(
                f"filter_steps must be >= 1 for the progressive method on {m} levels (an untrained"
                f" filter would feed the base policy arbitrary windows), got {c.filter_steps}"
            )
        plan = [StagePlan("base", 0, c.level_steps[0])]
        for level in range(1, m):
            plan.append(StagePlan("filter", level, c.filter_steps))
            plan.append(StagePlan("residual", level, c.level_steps[level]))
        return with_walls(plan, c)

    def _make_learner(self) -> SAC:
        c = self.config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(c.sac.seed + 10)
            self.policy = MultiLevelPolicy(
                self.layout,
                self.action_dim,
                len(self.env_factories),
                c.sac.hidden_sizes,
                c.sac.log_std_bounds,
                c.filter.bottleneck_dim,
                c.filter.hidden_sizes,
                c.residual_init_log_std,
                residual_input=c.residual_input,
                residual_bound=c.residual_bound,
            )
        policy = self.policy
        critic_fn = None
        if c.critic_input == "filtered":
            if c.filter.critic_input_grad:
                critic_fn = policy.filtered_obs
            else:

                def critic_fn(obs: torch.Tensor) -> torch.Tensor:
                    with torch.no_grad():
                        return policy.filtered_obs(obs)

        return SAC(
            self.layout.flat_dim,
            self.action_dim,
            c.sac,
            actor=policy,
            critic_obs_dim=self.layout.flat_dim,
            critic_obs_fn=critic_fn,
            actor_params=policy.base_parameters(),
        )

    def _configure_stage(self, plan: StagePlan) -> None:
        if plan.kind == "base":
            self.policy.set_active(0, 0)
            params = self.policy.base_parameters()
        elif plan.kind == "filter":
            self.policy.set_active(plan.level, plan.level - 1)
            params = self.policy.filter_parameters(plan.level - 1)
        elif plan.kind == "residual":
            self.policy.set_active(plan.level, plan.level)
            params = self.policy.residual_parameters(plan.level)
        else:
            raise ValueError(f"unknown stage kind {plan.kind!r} for the progressive method")
        if [id(p) for p in params] != [id(p) for p in self.learner.actor_params]:
            self.learner.set_actor_params(params)
            if plan.kind == "residual" and self.config.residual_learning_rate is not None:
                # a fresh Adam per stage: its lr is saved in its state dict for resumes
                for group in self.learner.actor_optimizer.param_groups:
                    group["lr"] = self.config.residual_learning_rate

    def _prepare_stage_counters(self, plan: StagePlan) -> None:
        super()._prepare_stage_counters(plan)
        if plan.kind == "residual" and self.config.residual_critic_reset:
            # a fresh critic for the new level (not on a resume: this runs at a stage's start)
            sac = self.config.sac
            self.learner.reset_critic(
                sac.n_critics, sac.critic_subset, sac.critic_layer_norm,
                seed=sac.seed + 1000 + self.stage_index,
            )
        share = self.config.residual_data_warmup
        if plan.kind == "residual" and share > 0.0:
            # data-only warm-up (WSRL): no update of any kind until the frozen policy has added
            # this many transitions of the new level (capped at the buffer's capacity)
            n = math.ceil(share * plan.steps)
            self._update_after = max(
                self._update_after, min(self.buffer.size + n, self.buffer.capacity)
            )

    def _keeps_prior_buffer(self) -> bool:
        return self.config.residual_prior_fraction > 0.0

    def _update_once(self, plan: StagePlan, kwargs: dict[str, Any]) -> dict[str, float]:
        """One update; in a residual stage with ``residual_prior_fraction`` > 0 and a prior
        buffer, the critic's batch mixes the two resolutions (see :meth:`_mixed_update`)."""
        f = self.config.residual_prior_fraction
        prior = self.prior_buffer
        if plan.kind != "residual" or f <= 0.0 or prior is None or prior.size == 0:
            return super()._update_once(plan, kwargs)
        return self._mixed_update(plan, kwargs)

    def prior_rows(self) -> int:
        """Rows of each residual-stage critic batch drawn from the prior buffer:
        ``floor(residual_prior_fraction * sac.batch_size)`` (< batch_size, as the fraction < 1)."""
        return int(math.floor(self.config.residual_prior_fraction * self.config.sac.batch_size))

    def _mixed_update(self, plan: StagePlan, kwargs: dict[str, Any]) -> dict[str, float]:
        """RLPD's symmetric sampling with the previous resolution's transitions as prior data.

        The fine-level batch of ``sac.batch_size`` rows is drawn as without prior data; the
        critic's batch is its first ``batch_size - n`` rows followed by ``n`` =
        :meth:`prior_rows` rows of the prior buffer. The prior rows are states of the previous
        level, so their critic input and their TD target's next action are the previous level's
        policy's (``MultiLevelPolicy.rows_at``; for level 1 the frozen base alone on the raw
        coarse window). The critic steps first on the mixed batch (alpha and the actor frozen),
        then the actor and alpha on the whole fine-level batch through the updated critic: the
        order and the alpha of one SAC update, with the actor loss, the pull and alpha's loss on
        fine-level states only. Counts as one update (``learner.num_updates``)."""
        sac = self.config.sac
        fine = self.buffer.sample(sac.batch_size, sac.device)
        n = self.prior_rows()
        train_critic = kwargs.get("train_critic", True)
        train_actor = kwargs.get("train_actor", True)
        train_alpha = kwargs.get("train_alpha", True) and sac.autotune_alpha
        metrics: dict[str, float] = {}
        calls = 0
        if train_critic:
            old = self.prior_buffer.sample(n, sac.device)
            k = sac.batch_size - n
            mixed = type(fine)(*(torch.cat((a[:k], b)) for a, b in zip(fine, old, strict=True)))
            mask = torch.cat((torch.zeros(k, dtype=torch.bool), torch.ones(n, dtype=torch.bool)))
            level = self.prior_level if self.prior_level is not None else plan.level - 1
            ckw = {}
            if "conservative_weight" in kwargs:
                ckw["conservative_weight"] = kwargs["conservative_weight"]
            with self.policy.rows_at(mask, level, level):
                metrics.update(self.learner.update(
                    mixed, train_actor=False, train_alpha=False, train_critic=True, **ckw
                ))
            calls += 1
        if train_actor or train_alpha:
            akw = {k: v for k, v in kwargs.items() if k == "extra_actor_loss"}
            metrics.update(self.learner.update(
                fine, train_actor=train_actor, train_alpha=train_alpha, train_critic=False, **akw
            ))
            calls += 1
        if calls == 2:
            self.learner.num_updates -= 1
        return metrics

    def _in_critic_warmup(self, plan: StagePlan) -> bool:
        """True while a residual stage is in its critic-only share (``residual_critic_warmup``)."""
        share = self.config.residual_critic_warmup
        if plan.kind != "residual" or share <= 0.0:
            return False
        # over as soon as either share is spent (as a stage ends on whichever budget is first)
        if plan.wall_s is not None and self.stage_timeline[-1]["wall_s"] >= share * plan.wall_s:
            return False
        return self.stage_step < share * plan.steps

    def _gradient_steps(self, plan: StagePlan) -> int:
        n = self.config.residual_critic_warmup_gradient_steps
        if n is not None and self._in_critic_warmup(plan):
            return int(n)
        return self.config.sac.gradient_steps

    def _update_kwargs(self, plan: StagePlan) -> dict[str, Any]:
        conservative = self.config.residual_conservative_weight
        if self._in_critic_warmup(plan):
            kwargs = {"train_actor": False, "train_alpha": False}
            if conservative > 0.0:
                kwargs["conservative_weight"] = conservative
            return kwargs
        if plan.kind == "residual":
            kwargs = {}
            if conservative > 0.0:
                kwargs["conservative_weight"] = conservative
            if not self.config.residual_train_alpha:
                kwargs["train_alpha"] = False
            if self.config.residual_bc_weight > 0.0:
                kwargs["extra_actor_loss"] = self._residual_bc_loss
            return kwargs
        if plan.kind != "filter":
            return {}
        f = self.config.filter
        policy = self.policy

        def extra(obs: torch.Tensor) -> torch.Tensor:
            return f.loss_weight * policy.filter_loss(obs, f.level_gamma)

        return {"train_critic": False, "train_alpha": False, "extra_actor_loss": extra}

    def _residual_bc_loss(self, obs: torch.Tensor) -> torch.Tensor:
        """``residual_bc_weight * mean|Q| * mean_b sum_d (offset_d / std_base_d)^2``: the pull of
        the residual modules towards the frozen base (behaviour cloning towards it), scaled by
        the critic's magnitude at the base's actions as TD3+BC normalises its Q term, so that
        the weight does not depend on the reward's scale."""
        offset, std = self.policy.residual_offset(obs)
        with torch.no_grad():
            base_action = self.policy.deterministic(obs, n_residuals=0)
            c_obs = obs if self.learner.critic_obs_fn is None else self.learner.critic_obs_fn(obs)
            q_base = self.learner.critic(c_obs, base_action)
            q_scale = self.learner.actor_q_value(q_base).abs().mean()
        penalty = (offset / std).square().sum(-1).mean()
        return self.config.residual_bc_weight * q_scale * penalty

    # ------------------------------------------------------------------ stage gate
    def _gate_episodes(self, plan: StagePlan) -> int:
        """Episodes of the stage gate at the end of ``plan`` (0 = no gate): ``stage_gate_episodes``
        for filter stages; for residual stages ``residual_gate_episodes`` when it is set."""
        c = self.config
        return gate_episodes(plan.kind, c.stage_gate_episodes, c.residual_gate_episodes)

    def _stage_end_note(self, plan: StagePlan) -> str | None:
        n = self._gate_episodes(plan)
        if n <= 0 or plan.kind not in ("filter", "residual"):
            return None
        return self._gate(plan, n)

    def _gate(self, plan: StagePlan, episodes: int) -> str:
        """The stage gate (``MethodConfig.stage_gate_episodes``): compare the policy with and
        without the module this stage trained on ``episodes`` deterministic episodes at the
        stage's level (the same reset seeds for both: common random numbers) and drop the module
        when it lowers the mean return: a filter is bypassed, a residual module reset to its
        initial no-op. Its simulation cost counts as training (wall time, lattice updates)."""
        level, policy = plan.level, self.policy
        entry = self.stage_timeline[-1]
        t0 = time.perf_counter()
        env = self._ensure_env(level)
        seeds = np.random.default_rng([self.config.seed, 7919, self.stage_index]).integers(
            2**31 - 1, size=episodes
        )
        n_f, n_r = policy.active
        if plan.kind == "filter":
            new, lat_new = self._gate_return(env, seeds, n_f, n_r)
            policy.set_filter_bypassed(level - 1, True)
            old, lat_old = self._gate_return(env, seeds, n_f, n_r)
            keep = new >= old
            policy.set_filter_bypassed(level - 1, not keep)
            what = "filter"
        else:
            new, lat_new = self._gate_return(env, seeds, n_f, n_r)
            old, lat_old = self._gate_return(env, seeds, n_f, n_r - 1)
            keep = new >= old
            if not keep:
                policy.reset_residual(level)
            what = "residual module"
        lattice = lat_new + lat_old
        self._obs = None  # the training episode in this env was interrupted
        dt = time.perf_counter() - t0
        self._train_wall_s += dt
        entry["wall_s"] += dt
        entry["lattice_updates"] += lattice
        self.lattice_updates_total += lattice
        entry["gate"] = {
            "episodes": int(episodes),
            "return_with": new,
            "return_without": old,
            "kept": bool(keep),
            "wall_s": dt,
            "lattice_updates": lattice,
        }
        verdict = "kept" if keep else ("bypassed" if plan.kind == "filter" else "reset")
        return (
            f"gate: {what} {verdict}, mean return {new:.4g} with vs {old:.4g} without"
            f" over {episodes} episodes"
        )

    @torch.no_grad()
    def _gate_return(
        self, env: gym.Env, seeds: np.ndarray, n_f: int, n_r: int
    ) -> tuple[float, int]:
        """Mean return of the deterministic policy with ``n_f`` filters and ``n_r`` residual
        modules over one episode per seed, and the lattice updates spent. An episode ends on
        termination or truncation, or after ``GATE_MAX_EPISODE_STEPS`` steps."""
        device = self.learner.device
        returns, lattice = [], 0
        for seed in seeds:
            obs, info = env.reset(seed=int(seed))
            lattice += int(info.get("lattice_updates", 0))
            total = 0.0
            for _ in range(GATE_MAX_EPISODE_STEPS):
                x = torch.as_tensor(self.layout.flatten(obs), device=device).unsqueeze(0)
                action = self.policy.deterministic(x, n_f, n_r)[0].cpu().numpy()
                obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
                lattice += int(info.get("lattice_updates", 0))
                total += float(reward)
                if terminated or truncated:
                    break
            returns.append(total)
        return float(np.mean(returns)), lattice

    def policy_variants(self) -> dict[str, Callable[[dict[str, np.ndarray]], np.ndarray]]:
        n_f, n_r = self.policy.active
        layout, device = self.layout, self.learner.device

        def variant(f: int, r: int) -> Callable[[dict[str, np.ndarray]], np.ndarray]:
            @torch.no_grad()
            def act(obs: dict[str, np.ndarray]) -> np.ndarray:
                x = torch.as_tensor(layout.flatten(obs), device=device).unsqueeze(0)
                return self.policy.deterministic(x, f, r)[0].cpu().numpy()

            return act

        out = {"step1": variant(0, 0)}
        if n_f > 0:
            out["step2"] = variant(n_f, 0)
        if n_r > 0:
            out["step3"] = variant(n_f, n_r)
        return out
