"""The SAC learner: same losses as the textbook formulation, explicit freezing, Polyak averaging,
terminal targets, entropy target, checkpoints.

The reference update below is written the straightforward way (two separate ``nn.Linear``
critics, autograd everywhere, loop Adam, Polyak by ``(1 - tau) t + tau p``), following
Haarnoja et al. 2018 (arXiv:1812.05905, Algorithm 1 with automatic temperature) in the step order
of stable-baselines3 (temperature, critics, actor through the updated critics, targets).
"""

from __future__ import annotations

import copy
import io
from dataclasses import replace

import pytest
import torch
from torch import nn

from mlprl.rl import sac_fast
from mlprl.rl.actor import SquashedGaussianActor
from mlprl.rl.buffer import Batch
from mlprl.rl.config import SACConfig
from mlprl.rl.distributions import squashed_gaussian_sample
from mlprl.rl.sac import SAC

OBS, ACT = 6, 2
CFG = SACConfig(hidden_sizes=(32, 32), learning_rate=3e-3, seed=7)


def make_batch(n: int = 64, seed: int = 0, terminated_every: int = 5) -> Batch:
    g = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(n)
    terminated[::terminated_every] = 1.0
    return Batch(
        obs=torch.randn(n, OBS, generator=g),
        actions=torch.rand(n, ACT, generator=g) * 2 - 1,
        rewards=torch.randn(n, generator=g),
        next_obs=torch.randn(n, OBS, generator=g),
        terminated=terminated,
    )


def snapshot(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def assert_bit_identical(before: dict[str, torch.Tensor], module: nn.Module) -> None:
    after = module.state_dict()
    for key, value in before.items():
        assert torch.equal(value, after[key]), f"{key} changed"


class Reference:
    """Textbook SAC on the same initial weights and the same noise as a given learner."""

    def __init__(self, sac: SAC) -> None:
        cfg = sac.config
        self.cfg = cfg
        self.actor = copy.deepcopy(sac.actor)
        self.critics = sac.critic.to_mlps()
        self.targets = sac.critic_target.to_mlps()
        self.log_alpha = sac.log_alpha.detach().clone().requires_grad_(True)
        self.generator = torch.Generator().set_state(sac.generator.get_state())
        self.target_entropy = -float(sac.action_dim)
        lr = cfg.learning_rate
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=lr, foreach=False)
        critic_params = [p for c in self.critics for p in c.parameters()]
        self.opt_critic = torch.optim.Adam(critic_params, lr=lr, foreach=False)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=lr, foreach=False)

    def q(self, nets, obs, action):
        x = torch.cat((obs, action), -1)
        return [net(x).squeeze(-1) for net in nets]

    def update(self, b: Batch) -> dict[str, float]:
        cfg = self.cfg
        alpha = self.log_alpha.detach().exp()
        pi, log_pi = self.actor.sample(b.obs, self.generator)
        alpha_loss = -(self.log_alpha * (log_pi.detach() + self.target_entropy)).mean()
        self.opt_alpha.zero_grad()
        alpha_loss.backward()
        self.opt_alpha.step()
        with torch.no_grad():
            next_a, next_log_pi = self.actor.sample(b.next_obs, self.generator)
            q1t, q2t = self.q(self.targets, b.next_obs, next_a)
            y = b.rewards + (1 - b.terminated) * cfg.gamma * (
                torch.min(q1t, q2t) - alpha * next_log_pi
            )
        q1, q2 = self.q(self.critics, b.obs, b.actions)
        critic_loss = 0.5 * (nn.functional.mse_loss(q1, y) + nn.functional.mse_loss(q2, y))
        self.opt_critic.zero_grad()
        critic_loss.backward()
        self.critic_grads = [[p.grad.clone() for p in net.parameters()] for net in self.critics]
        self.opt_critic.step()
        q1p, q2p = self.q(self.critics, b.obs, pi)
        actor_loss = (alpha * log_pi - torch.min(q1p, q2p)).mean()
        self.opt_actor.zero_grad()
        actor_loss.backward()
        self.opt_actor.step()
        with torch.no_grad():
            for net, target in zip(self.critics, self.targets, strict=True):
                for p, t in zip(net.parameters(), target.parameters(), strict=True):
                    t.mul_(1 - cfg.tau).add_(cfg.tau * p)
        return {
            "losses/alpha": alpha_loss.item(),
            "losses/critic": critic_loss.item(),
            "losses/actor": actor_loss.item(),
        }


def test_same_losses_and_weights_as_straightforward_formulation():
    """Ten updates of the stacked, fused learner and of the textbook one from the same weights and
    noise: every loss agrees to 1e-4 relative and the weights to 1e-5 absolute. The only
    differences are float32 summation order (batched vs separate matmuls, fused vs loop Adam),
    ~1e-7 relative per operation; lr 3e-3 steps of 10 updates bound weight drift far below 1e-5."""
    sac = SAC(OBS, ACT, CFG)
    ref = Reference(sac)
    for i in range(10):
        b = make_batch(seed=i)
        ours = sac.update(b)
        theirs = ref.update(b)
        for key, value in theirs.items():
            assert ours[key] == pytest.approx(value, rel=1e-4, abs=1e-6), (i, key)
    for p, q in zip(sac.actor.parameters(), ref.actor.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-5)
    for j, net in enumerate(ref.critics):
        linears = [m for m in net if isinstance(m, nn.Linear)]
        for layer, lin in enumerate(linears):
            torch.testing.assert_close(
                sac.critic.weights[layer][j], lin.weight.T, rtol=0, atol=1e-5
            )
    torch.testing.assert_close(sac.log_alpha.detach(), ref.log_alpha.detach(), rtol=0, atol=1e-6)


def test_first_update_gradients_equal_straightforward_formulation():
    """Critic and actor gradients of one update equal the textbook ones (before any step, so no
    drift: 1e-5 relative / 1e-7 absolute, float32 summation order only)."""
    sac = SAC(OBS, ACT, replace(CFG, learning_rate=1e-12))  # steps of 1e-12: grads are what count
    ref = Reference(sac)
    b = make_batch(seed=3)
    sac.update(b)
    ref.update(b)
    for p, q in zip(sac.actor.parameters(), ref.actor.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-5, atol=1e-7)
    for j, grads in enumerate(ref.critic_grads):  # nn.Sequential order: w0, b0, w1, b1, ...
        for layer in range(len(grads) // 2):
            torch.testing.assert_close(
                sac.critic.weights[layer].grad[j], grads[2 * layer].T, rtol=1e-5, atol=1e-7
            )
            torch.testing.assert_close(
                sac.critic.biases[layer].grad[j, 0], grads[2 * layer + 1], rtol=1e-5, atol=1e-7
            )


def _float64_learner(direct: bool, fast: bool = True, **kwargs) -> SAC:
    sac = SAC(OBS, ACT, CFG, fast=fast, **kwargs)
    sac.direct_actor = direct
    for net in (sac.actor, sac.critic, sac.critic_target):
        net.double()  # in place: the optimisers keep the same parameter objects
    sac.log_alpha.data = sac.log_alpha.data.double()
    return sac


def _float64_batch(seed: int) -> Batch:
    return Batch(*(t.double() for t in make_batch(seed=seed)))


def test_direct_update_equals_general_path_in_float64():
    """The autograd-free update of the default actor (one actor pass on cat(s, s'), hand-written
    actor and critic backwards, per-critic min gradient) against the general path (autograd
    through the actor) from the same weights and noise: five updates in float64, so only
    summation order differs (~1e-16 per operation): metrics, weights and Adam moments to 1e-10.
    The direct path must also leave the generator where the general one does (same draws)."""
    direct, general = _float64_learner(True), _float64_learner(False)
    for i in range(5):
        b = _float64_batch(i)
        ours, theirs = direct.update(b), general.update(b)
        assert ours.keys() == theirs.keys()
        for key, value in theirs.items():
            assert ours[key] == pytest.approx(value, rel=1e-10, abs=1e-12), (i, key)
    assert torch.equal(direct.generator.get_state(), general.generator.get_state())
    for a, b in (
        (direct.actor, general.actor),
        (direct.critic, general.critic),
        (direct.critic_target, general.critic_target),
    ):
        for p, q in zip(a.parameters(), b.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-10, atol=1e-12)
    for opt_a, opt_b in (
        (direct.actor_optimizer, general.actor_optimizer),
        (direct.critic_optimizer, general.critic_optimizer),
    ):
        params_a, params_b = opt_a.param_groups[0]["params"], opt_b.param_groups[0]["params"]
        for p, q in zip(params_a, params_b, strict=True):
            for key in ("exp_avg", "exp_avg_sq"):
                torch.testing.assert_close(
                    opt_a.state[p][key], opt_b.state[q][key], rtol=1e-9, atol=1e-14
                )
    torch.testing.assert_close(direct.log_alpha, general.log_alpha, rtol=1e-10, atol=1e-12)


def _assert_same_learners(ours: SAC, theirs: SAC) -> None:
    assert torch.equal(ours.generator.get_state(), theirs.generator.get_state())
    for a, b in (
        (ours.actor, theirs.actor),
        (ours.critic, theirs.critic),
        (ours.critic_target, theirs.critic_target),
    ):
        for p, q in zip(a.parameters(), b.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(ours.log_alpha, theirs.log_alpha, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("direct", [True, False])
def test_fast_update_equals_reference_update_in_float64(direct):
    """The fast path (direct, or general with autograd through the actor) against the reference
    update (autograd, torch.optim.Adam) from the same weights and noise: five updates in
    float64, metrics and weights to 1e-10, generators left at the same state."""
    fast, reference = _float64_learner(direct), _float64_learner(direct, fast=False)
    for i in range(5):
        b = _float64_batch(i)
        ours, theirs = fast.update(b), reference.update(b)
        assert ours.keys() == theirs.keys()
        for key, value in theirs.items():
            assert ours[key] == pytest.approx(value, rel=1e-10, abs=1e-12), (i, key)
    _assert_same_learners(fast, reference)


def test_fast_general_path_equals_reference_with_hook_extra_loss_and_frozen_part():
    """What the progressive trainer uses (a critic-input hook, an extra actor loss, part of the
    actor frozen, partial updates): fast and reference paths agree in float64."""

    def hook(obs):
        return torch.tanh(obs)

    def extra(obs):
        return 0.1 * obs.square().mean()

    fast = _float64_learner(True, critic_obs_fn=hook)
    reference = _float64_learner(True, fast=False, critic_obs_fn=hook)
    for i in range(6):
        b = _float64_batch(i)
        kwargs = [
            {"extra_actor_loss": extra},
            {"actor_params": [fast.actor.mean_head.weight]},
            {"train_critic": False},
            {"train_actor": False},
            {"train_alpha": False},
            {},
        ][i]
        ref_kwargs = dict(kwargs)
        if "actor_params" in kwargs:
            ref_kwargs["actor_params"] = [reference.actor.mean_head.weight]
        ours, theirs = fast.update(b, **kwargs), reference.update(b, **ref_kwargs)
        assert ours.keys() == theirs.keys()
        for key, value in theirs.items():
            assert ours[key] == pytest.approx(value, rel=1e-10, abs=1e-12), (i, key)
    _assert_same_learners(fast, reference)


def test_direct_update_is_used_only_where_it_applies(monkeypatch):
    """The default learner takes the direct path; the general path is kept for partial updates,
    a critic-input hook, an extra actor loss and a partly frozen actor (checked through which
    actor method runs)."""
    calls = []
    sac = SAC(OBS, ACT, CFG)
    original = sac_fast.actor_sample_saved
    monkeypatch.setattr(
        sac_fast, "actor_sample_saved", lambda *a, **k: calls.append(1) or original(*a, **k)
    )
    sac.update(make_batch())
    assert calls == [1]
    sac.update(make_batch(), train_critic=False)
    sac.update(make_batch(), train_actor=False)
    sac.update(make_batch(), extra_actor_loss=lambda obs: obs.sum() * 0.0)
    sac.update(make_batch(), actor_params=list(sac.actor.mean_head.parameters()))
    assert calls == [1]
    hooked = SAC(OBS, ACT, CFG, critic_obs_fn=lambda obs: obs * 1.0)
    monkeypatch.setattr(
        sac_fast, "actor_sample_saved", lambda *a, **k: calls.append(2) or original(*a, **k)
    )
    hooked.update(make_batch())
    assert calls == [1]


def test_target_entropy_is_minus_action_dim():
    """Automatic temperature tuning aims at -dim(A) unless the config says otherwise."""
    assert SAC(4, 3, CFG).target_entropy == -3.0
    assert SAC(4, 1, CFG).target_entropy == -1.0
    assert SAC(4, 3, replace(CFG, target_entropy=-0.5)).target_entropy == -0.5


def test_alpha_gradient_is_closed_form_of_its_loss():
    """The temperature step uses dJ/dlog_alpha = -(mean log pi + H): compare with autograd."""
    sac = SAC(OBS, ACT, replace(CFG, init_alpha=0.3))
    b = make_batch(seed=1)
    gen_state = sac.generator.get_state()
    with torch.no_grad():
        _, log_pi = sac.actor.sample(b.obs, torch.Generator().set_state(gen_state))
    log_alpha = sac.log_alpha.detach().clone().requires_grad_(True)
    (-(log_alpha * (log_pi + sac.target_entropy)).mean()).backward()
    sac.update(b, train_actor=False, train_critic=False)
    torch.testing.assert_close(sac.log_alpha.grad, log_alpha.grad, rtol=1e-6, atol=1e-7)


def test_polyak_update_is_exact():
    """After one update the target is Q' + tau (Q - Q') of the pre-update target and post-update
    critic, to float32 rounding of that formula (1 ulp: 2e-7 relative to the weights' scale);
    with tau = 1 the target equals the critic bit for bit."""
    sac = SAC(OBS, ACT, replace(CFG, tau=0.05))
    b = make_batch()
    sac.update(b)  # targets and critics now differ
    before = [t.detach().clone() for t in sac.critic_target.parameters()]
    sac.update(make_batch(seed=1))
    for t0, p, t1 in zip(
        before, sac.critic.parameters(), sac.critic_target.parameters(), strict=True
    ):
        expected = t0.double() + 0.05 * (p.detach().double() - t0.double())
        torch.testing.assert_close(t1.double(), expected, rtol=0, atol=2e-7 * float(t0.abs().max()))
    hard = SAC(OBS, ACT, replace(CFG, tau=1.0))
    hard.update(b)
    for p, t in zip(hard.critic.parameters(), hard.critic_target.parameters(), strict=True):
        assert torch.equal(p, t)


def test_terminated_target_is_reward_and_truncated_bootstraps():
    """y = r exactly where terminated; elsewhere (including time-limit truncation, stored as not
    terminated) y = r + gamma * soft V(s'), which differs from r."""
    sac = SAC(OBS, ACT, CFG)
    b = make_batch(n=40, terminated_every=2)
    y = sac.td_target(b)
    done = b.terminated == 1
    assert torch.equal(y[done], b.rewards[done])
    assert (y[~done] != b.rewards[~done]).all()


class TwoPartActor(nn.Module):
    """A composite actor: base + residual Gaussians summed in pre-squash space."""

    def __init__(self) -> None:
        super().__init__()
        self.base = SquashedGaussianActor(OBS, ACT, (16,))
        self.residual = SquashedGaussianActor(OBS, ACT, (16,))

    def gaussian_params(self, obs):
        m0, s0 = self.base.gaussian_params(obs)
        m1, s1 = self.residual.gaussian_params(obs)
        log_std = 0.5 * torch.logaddexp(2 * s0, 2 * s1)
        return m0 + m1, log_std


def test_frozen_parameters_do_not_change_by_a_single_bit():
    """Only the parts an update names as trained may move: frozen actor modules, a frozen critic
    (and its target), a frozen alpha and a frozen critic-input module stay bit-identical over
    several updates, while the trained parts do move."""
    actor = TwoPartActor()
    hook = nn.Linear(OBS, OBS)  # a trainable critic-input transform, never trained here
    sac = SAC(
        OBS,
        ACT,
        CFG,
        actor=actor,
        critic_obs_fn=lambda obs: hook(obs),
        actor_params=list(actor.residual.parameters()),
    )
    base0, res0, hook0 = snapshot(actor.base), snapshot(actor.residual), snapshot(hook)
    critic0, target0 = snapshot(sac.critic), snapshot(sac.critic_target)
    alpha0 = sac.log_alpha.detach().clone()
    for i in range(4):
        sac.update(make_batch(seed=i), train_critic=False, train_alpha=False)
    assert_bit_identical(base0, actor.base)
    assert_bit_identical(hook0, hook)
    assert_bit_identical(critic0, sac.critic)
    assert_bit_identical(target0, sac.critic_target)
    assert torch.equal(alpha0, sac.log_alpha.detach())
    assert not torch.equal(res0["mean_head.weight"], actor.residual.mean_head.weight)

    res1 = snapshot(actor.residual)
    sac.update(make_batch(seed=9), train_actor=False)  # critic and alpha only
    assert_bit_identical(res1, actor.residual)
    assert_bit_identical(base0, actor.base)
    assert_bit_identical(hook0, hook)
    assert not torch.equal(critic0["weights.1"], sac.critic.weights[1])
    assert not torch.equal(alpha0, sac.log_alpha.detach())


def test_switching_actor_params_trains_the_new_set_only():
    """update(actor_params=...) swaps the trained set (fresh Adam); the old set then freezes."""
    actor = TwoPartActor()
    sac = SAC(OBS, ACT, CFG, actor=actor, actor_params=list(actor.base.parameters()))
    sac.update(make_batch())
    base1 = snapshot(actor.base)
    res1 = snapshot(actor.residual)
    sac.update(make_batch(seed=1), actor_params=list(actor.residual.parameters()))
    assert_bit_identical(base1, actor.base)
    assert not torch.equal(res1["trunk.0.weight"], actor.residual.trunk[0].weight)
    assert sac.actor_param_names()[0].startswith("residual.")
    with pytest.raises(ValueError, match="actor_params"):
        sac.set_actor_params([nn.Parameter(torch.zeros(1))])


def test_extra_actor_loss_is_added_to_the_actor_loss():
    """A constant extra term shifts the reported actor loss by exactly that constant and leaves
    the update itself unchanged (zero gradient); a dominant term on a parameter sets the sign of
    its first Adam step (a step of exactly -lr, to 1e-6)."""
    a, b = SAC(OBS, ACT, CFG), SAC(OBS, ACT, CFG)
    batch = make_batch()
    plain = a.update(batch)
    shifted = b.update(batch, extra_actor_loss=lambda obs: torch.tensor(2.5))
    assert shifted["losses/actor_extra"] == 2.5
    assert shifted["losses/actor"] == pytest.approx(plain["losses/actor"] + 2.5, abs=1e-5)
    for p, q in zip(a.actor.parameters(), b.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    # A dominant extra term (gradient ~1e4 > 0 on the mean bias): Adam's first step is -lr there.
    c = SAC(OBS, ACT, CFG)
    bias0 = c.actor.mean_head.bias.detach().clone()
    c.update(batch, extra_actor_loss=lambda obs: 1e3 * (c.actor.mean_head.bias + 5).square().sum())
    torch.testing.assert_close(
        c.actor.mean_head.bias.detach(), bias0 - CFG.learning_rate, rtol=0, atol=1e-6
    )
    with pytest.raises(ValueError, match="scalar"):
        c.update(batch, extra_actor_loss=lambda obs: obs.sum(-1))


def test_actor_given_as_gaussian_params_only():
    """An actor offering only gaussian_params is squashed by SAC: same actions and log-probs as
    squashed_gaussian_sample on its Gaussian, deterministic action tanh(mean)."""
    actor = TwoPartActor()
    sac = SAC(OBS, ACT, CFG, actor=actor)
    obs = make_batch().obs
    state = sac.generator.get_state()
    action, log_pi = sac._sample(obs, sac.generator)
    mean, log_std = actor.gaussian_params(obs)
    ref_action, ref_log_pi = squashed_gaussian_sample(
        mean, log_std, torch.Generator().set_state(state)
    )
    assert torch.equal(action, ref_action) and torch.equal(log_pi, ref_log_pi)
    assert torch.equal(
        torch.as_tensor(sac.act(obs.numpy(), deterministic=True)), torch.tanh(mean).detach()
    )
    metrics = sac.update(make_batch())
    assert set(metrics) >= {"losses/actor", "losses/critic", "losses/alpha", "charts/alpha"}
    with pytest.raises(ValueError, match="actor"):
        SAC(OBS, ACT, CFG, actor=nn.Linear(OBS, ACT))


def test_act_shapes_range_and_determinism():
    """act() returns actions in [-1, 1]; deterministic mode repeats itself; bad input raises."""
    sac = SAC(OBS, ACT, CFG)
    obs = make_batch(n=5).obs.numpy()
    single = sac.act(obs[0])
    batch = sac.act(obs)
    assert single.shape == (ACT,) and batch.shape == (5, ACT)
    assert (abs(batch) <= 1).all()
    assert (sac.act(obs, deterministic=True) == sac.act(obs, deterministic=True)).all()
    with pytest.raises(ValueError, match="obs"):
        sac.act(obs[:, :3])
    with pytest.raises(ValueError, match="finite"):
        sac.act(obs * float("nan"))


def test_checkpoint_round_trip_gives_identical_actions_and_next_update():
    """state_dict -> torch.save -> torch.load(weights_only=True) -> a learner built with another
    seed: identical stochastic actions and an identical next update, bit for bit."""
    sac = SAC(OBS, ACT, CFG)
    for i in range(3):
        sac.update(make_batch(seed=i))
    blob = io.BytesIO()
    torch.save(sac.state_dict(), blob)
    blob.seek(0)
    other = SAC(OBS, ACT, replace(CFG, seed=123))
    other.load_state_dict(torch.load(blob, weights_only=True))
    obs = make_batch().obs.numpy()
    assert (sac.act(obs) == other.act(obs)).all()
    b = make_batch(seed=5)
    assert sac.update(b) == other.update(b)
    for p, q in zip(sac.critic_target.parameters(), other.critic_target.parameters(), strict=True):
        assert torch.equal(p, q)
    for p, q in zip(sac.actor.parameters(), other.actor.parameters(), strict=True):
        assert torch.equal(p, q)


def test_same_seed_same_learner_and_caller_rng_untouched():
    """Construction is seeded by config.seed and leaves torch's global generator as it was."""
    torch.manual_seed(0)
    before = torch.get_rng_state()
    a, b = SAC(OBS, ACT, CFG), SAC(OBS, ACT, CFG)
    assert torch.equal(torch.get_rng_state(), before)
    for p, q in zip(a.critic.parameters(), b.critic.parameters(), strict=True):
        assert torch.equal(p, q)
    batch = make_batch()
    assert a.update(batch) == b.update(batch)


def test_config_validation_names_the_field():
    """Bad hyper-parameters raise ValueError naming the field and its allowed range."""
    for field, value in [
        ("batch_size", 0),
        ("learning_rate", 0.0),
        ("tau", 1.5),
        ("gamma", -0.1),
        ("hidden_sizes", ()),
        ("init_alpha", -1.0),
        ("log_std_bounds", (2.0, -20.0)),
    ]:
        with pytest.raises(ValueError, match=field):
            replace(CFG, **{field: value})
    assert SACConfig.from_dict(CFG.to_dict()) == CFG
    with pytest.raises(ValueError, match="unknown"):
        SACConfig.from_dict({"batch": 3})
