"""The conservative critic term of the residual stage (``residual_conservative_weight``; CQL,
Kumar et al. 2020, "Conservative Q-Learning for Offline RL", eq. 2 with the current policy as the
proposal distribution): ``w * mean|Q(s, a)| * sum_j (mean Q_j(s, a~) - mean Q_j(s, a))`` added to
the critic loss. Checked: the fast path equals the reference path in float64 with it; it lowers
the critic's value of actions the buffer does not hold below that of the buffer's own actions;
the progressive trainer applies it in residual stages only (burn-in included); bad values are
refused naming the parameter."""

from __future__ import annotations

import pytest
import torch

from mlprl.envs.toy import make_toy_ladder
from mlprl.rl.api import MethodConfig, make_method
from mlprl.rl.buffer import Batch
from mlprl.rl.config import SACConfig
from mlprl.rl.method import StagePlan
from mlprl.rl.sac import SAC

torch.set_num_threads(1)

OBS, ACT = 6, 2
CFG = SACConfig(hidden_sizes=(32, 32), learning_rate=3e-3, seed=7)


def _batch(seed: int, n: int = 64, action_value: float | None = None) -> Batch:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, OBS, generator=g)
    if action_value is None:
        actions = torch.rand(n, ACT, generator=g) * 2 - 1
    else:
        actions = torch.full((n, ACT), action_value)
    rewards = torch.randn(n, generator=g)
    next_obs = torch.randn(n, OBS, generator=g)
    dones = (torch.arange(n) % 5 == 0).float()
    return Batch(obs, actions, rewards, next_obs, dones)


def _float64_learner(fast: bool, **kwargs) -> SAC:
    sac = SAC(OBS, ACT, CFG, fast=fast, **kwargs)
    for net in (sac.actor, sac.critic, sac.critic_target):
        net.double()
    sac.log_alpha.data = sac.log_alpha.data.double()
    return sac


def test_fast_update_equals_reference_with_the_conservative_term_in_float64() -> None:
    """Fast general path against the reference (autograd, torch.optim.Adam) with the term on,
    a critic-input hook, and critic-only / full / actor-less updates: metrics (the term's gap
    included), weights and generator state agree to 1e-10 (summation order only)."""

    def hook(obs):
        return torch.tanh(obs)

    fast = _float64_learner(True, critic_obs_fn=hook)
    reference = _float64_learner(False, critic_obs_fn=hook)
    flags = [
        {"train_actor": False, "train_alpha": False},  # the residual stage's burn-in
        {},
        {"train_actor": False},
        {"train_alpha": False},
        {},
    ]
    for i, kw in enumerate(flags):
        b = Batch(*(t.double() for t in _batch(i)))
        ours = fast.update(b, conservative_weight=0.3, **kw)
        theirs = reference.update(b, conservative_weight=0.3, **kw)
        assert "values/q_gap_policy_data" in theirs
        assert ours.keys() == theirs.keys()
        for key, value in theirs.items():
            assert ours[key] == pytest.approx(value, rel=1e-10, abs=1e-12), (i, key)
    assert torch.equal(fast.generator.get_state(), reference.generator.get_state())
    for a, b in ((fast.critic, reference.critic), (fast.actor, reference.actor),
                 (fast.critic_target, reference.critic_target)):
        for p, q in zip(a.parameters(), b.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-10, atol=1e-12)


def test_conservative_term_lowers_q_off_the_buffer_actions() -> None:
    """Critic-only updates on a buffer whose actions are all 0 while the policy samples actions
    far from 0 (its mean pushed to tanh(2) = 0.96): without the term the critic's value at the
    policy's actions is unconstrained; with it, it ends below the value at the buffer's action
    (the CQL gap Q(s, a~) - Q(s, a) < 0) and well below the plain critic's gap."""
    gaps = {}
    for w in (0.0, 0.5):
        sac = SAC(OBS, ACT, CFG)
        with torch.no_grad():
            sac.actor.mean_head.bias.fill_(2.0)
        for i in range(150):
            sac.update(_batch(i % 4, action_value=0.0), train_actor=False, train_alpha=False,
                       conservative_weight=w)
        b = _batch(99, n=256, action_value=0.0)
        with torch.no_grad():
            a_pi, _ = sac.actor.sample(b.obs, torch.Generator().manual_seed(0))
            gap = (sac.critic(b.obs, a_pi) - sac.critic(b.obs, b.actions)).mean()
        gaps[w] = float(gap)
    assert gaps[0.5] < 0.0
    assert gaps[0.5] < gaps[0.0] - 0.5


def test_update_refuses_a_bad_conservative_weight() -> None:
    sac = SAC(OBS, ACT, CFG)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="conservative_weight"):
            sac.update(_batch(0), conservative_weight=bad)
    with pytest.raises(ValueError, match="residual_conservative_weight"):
        MethodConfig(residual_conservative_weight=-1.0)


def _method(**kw):
    sac = SACConfig(batch_size=16, hidden_sizes=(16, 16), learning_starts=20, seed=3)
    cfg = MethodConfig(sac=sac, level_steps=(60, 80), filter_steps=30, seed=5, **kw)
    return make_method("progressive", make_toy_ladder((6, 8), max_episode_steps=25), cfg)


def test_progressive_applies_the_term_in_residual_stages_only() -> None:
    """Residual stage (burn-in and after): the learner gets ``conservative_weight``; base and
    filter stages never; off (0, the default) it is never passed, so the update is the plain
    SAC one."""
    on, off = _method(residual_conservative_weight=0.2), _method()
    residual = StagePlan("residual", 1, 80)
    for method, expect in ((on, 0.2), (off, None)):
        method.stage_step = 0  # burn-in (the first quarter of the stage)
        assert method._update_kwargs(residual).get("conservative_weight") == expect
        method.stage_step = 70
        assert method._update_kwargs(residual).get("conservative_weight") == expect
        for plan in (StagePlan("base", 0, 60), StagePlan("filter", 1, 30)):
            assert "conservative_weight" not in method._update_kwargs(plan)
        method.close()


def test_residual_gate_runs_after_residual_stages_only(monkeypatch) -> None:
    """``residual_gate_episodes`` gates each residual stage whatever ``stage_gate_episodes`` says
    (here 0: the filter stage is not gated); a residual module that lowers the gate's return is
    reset to its no-op start, so step 3 then acts exactly as step 2 (the gate's rollouts
    replaced by fixed returns: the new residual always worse)."""
    from mlprl.rl.progressive import ProgressiveSAC

    def fake(self, env, seeds, n_f, n_r):  # noqa: ARG001
        assert len(seeds) == 3
        return (-2.0 if n_r == 1 else -1.0), 5

    monkeypatch.setattr(ProgressiveSAC, "_gate_return", fake)
    method = _method(residual_gate_episodes=3)
    assert method.config.stage_gate_episodes == 0
    method.train()
    filt, res = method.stage_timeline[1], method.stage_timeline[2]
    assert "gate" not in filt
    assert res["gate"]["episodes"] == 3 and res["gate"]["kept"] is False
    pol = method.policy
    assert torch.count_nonzero(pol.residuals[0].mean_head.weight) == 0
    obs = torch.randn(16, method.layout.flat_dim)
    with torch.no_grad():
        assert torch.equal(pol.deterministic(obs, 1, 1), pol.deterministic(obs, 1, 0))
    method.close()
    with pytest.raises(ValueError, match="residual_gate_episodes"):
        MethodConfig(residual_gate_episodes=-1)


def test_residual_gate_is_on_by_default_and_off_reaches_algorithm_1() -> None:
    """By default each residual stage ends with a 10-episode gate and filter stages are not
    gated (``stage_gate_episodes`` stays 0); ``residual_gate_episodes=0`` together with
    ``residual_bound=None`` and ``residual_bc_weight=0`` is Algorithm 1 as published (no gate,
    no bound, no pull); ``None`` follows ``stage_gate_episodes`` as before."""
    from mlprl.experiments.config import ProgressiveSettings

    assert MethodConfig().residual_gate_episodes == 10
    assert ProgressiveSettings().residual_gate_episodes == 10
    assert MethodConfig().residual_bc_weight == ProgressiveSettings().residual_bc_weight == 0.01
    residual, filt = StagePlan("residual", 1, 80), StagePlan("filter", 1, 30)
    default = _method()
    assert default._gate_episodes(residual) == 10 and default._gate_episodes(filt) == 0
    default.close()
    paper = _method(residual_gate_episodes=0, residual_bound=None, residual_bc_weight=0.0)
    assert paper._gate_episodes(residual) == 0 and paper._gate_episodes(filt) == 0
    assert paper._stage_end_note(residual) is None
    paper.close()
    follow = _method(residual_gate_episodes=None, stage_gate_episodes=4)
    assert follow._gate_episodes(residual) == 4 and follow._gate_episodes(filt) == 4
    follow.close()
