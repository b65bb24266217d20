"""Tests of the progressive trainer (Algorithm 1), its checkpoints and its stage bookkeeping."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from mlprl.envs.toy import ToyAttitudeEnv, make_toy_ladder
from mlprl.rl.api import MethodConfig, PlateauConfig, load_method, make_method
from mlprl.rl.config import SACConfig
from mlprl.rl.plateau import PlateauTracker

torch.set_num_threads(1)

LADDER3 = (6, 8, 10)  # radial cells: three cheap levels


def _config(level_steps=(60, 40, 40), filter_steps=30, **kw) -> MethodConfig:
    # the stage schedule of Algorithm 1: no gate after the residual stages unless a test asks
    # for one (stage_gate_episodes); the default residual gate has its own tests
    # (tests/test_residual_conservative.py)
    kw.setdefault("residual_gate_episodes", None)
    sac = SACConfig(
        batch_size=16, hidden_sizes=(16, 16), learning_starts=20, buffer_size=10_000, seed=3
    )
    return MethodConfig(sac=sac, level_steps=level_steps, filter_steps=filter_steps, seed=5, **kw)


def _method(level_steps=(60, 40, 40), filter_steps=30, ladder=LADDER3, **kw):
    facs = make_toy_ladder(ladder, max_episode_steps=25)
    return make_method("progressive", facs, _config(level_steps, filter_steps, **kw)), facs


def _snapshot(method) -> dict[str, torch.Tensor]:
    pol, sac = method.policy, method.learner
    out = {f"policy.{k}": v.detach().clone() for k, v in pol.state_dict().items()}
    out.update({f"critic.{k}": v.detach().clone() for k, v in sac.critic.state_dict().items()})
    out.update(
        {f"target.{k}": v.detach().clone() for k, v in sac.critic_target.state_dict().items()}
    )
    out["log_alpha"] = sac.log_alpha.detach().clone()
    return out


def _changed(before: dict, after: dict) -> set[str]:
    return {k for k in before if not torch.equal(before[k], after[k])}


@pytest.fixture(scope="module")
def full_run():
    """One complete 3-level run, recording events, module snapshots, buffer sizes and alpha at
    every stage start and end (shared by the bookkeeping tests below)."""
    method, _ = _method()
    rec = {"events": [], "snaps": {}, "changed": {}, "sizes": {}, "alphas": {}}

    def cb(ev):
        rec["events"].append(ev)
        if ev.type == "stage_start":
            rec["snaps"][ev.stage] = _snapshot(method)
            rec["sizes"][ev.stage] = method.buffer.size
        if ev.type == "stage_end":
            rec["changed"][ev.stage] = _changed(rec["snaps"][ev.stage], _snapshot(method))
        if ev.type.startswith("stage"):
            rec["alphas"][(ev.stage, ev.type)] = method.learner.alpha

    method.train(cb)
    return method, rec


def test_stage_plan_events_and_cost_accounting(full_run) -> None:
    """Three levels give base, (filter, residual) x 2 at levels 0, 1, 1, 2, 2; events arrive in
    order; the lattice-update counters equal the toy's exact cost (cells x sub-steps per step)."""
    method, rec = full_run
    assert [(p.kind, p.level, p.steps) for p in method.stage_plan] == [
        ("base", 0, 60),
        ("filter", 1, 30),
        ("residual", 1, 40),
        ("filter", 2, 30),
        ("residual", 2, 40),
    ]
    events = rec["events"]
    kinds = [(e.type, e.stage) for e in events if e.type.startswith("stage")]
    assert kinds == [(t, s) for s in range(5) for t in ("stage_start", "stage_end")]
    steps = [e for e in events if e.type == "step"]
    assert [e.global_step for e in steps] == list(range(1, 201))
    assert [e.level for e in steps] == [0] * 60 + [1] * 70 + [2] * 70
    assert method.global_step == 200 and method.finished
    per_step = [ToyAttitudeEnv(cells=c).lattice_updates_per_step for c in LADDER3]
    want = 60 * per_step[0] + 70 * per_step[1] + 70 * per_step[2]
    assert method.lattice_updates_total == want == sum(e.info["lattice_updates"] for e in steps)
    tl = method.stage_timeline
    assert [t["lattice_updates"] for t in tl] == [
        60 * per_step[0],
        30 * per_step[1],
        40 * per_step[1],
        30 * per_step[2],
        40 * per_step[2],
    ]
    assert [(t["start_step"], t["end_step"]) for t in tl] == [
        (0, 60),
        (60, 90),
        (90, 130),
        (130, 160),
        (160, 200),
    ]
    assert all(t["end_reason"] == "budget" and t["wall_s"] > 0 for t in tl)
    episodes = [e for e in events if e.type == "episode"]
    assert episodes and all(e.episode_length <= 25 for e in episodes)
    assert set(method.policy_variants()) == {"step1", "step2", "step3"}


def test_frozen_parameters_unchanged_bit_for_bit(full_run) -> None:
    """Each stage changes exactly the modules it trains (Algorithm 1); everything else is
    bit-for-bit identical from the stage's start to its end.

    base: base module, critics, target critics, alpha; filter L: only filters[L-1];
    residual L: residuals[L-1], critics, target critics, alpha.
    """
    _, rec = full_run
    changed = rec["changed"]

    def group(names: set[str]) -> set[str]:
        out = set()
        for n in names:
            parts = n.split(".")
            if parts[0] == "policy":
                out.add(
                    ".".join(parts[1:3])
                    if parts[1] in ("filters", "residuals")
                    else ".".join(parts[1:2])
                )
            else:
                out.add(parts[0])
        return out

    sac_parts = {"critic", "target", "log_alpha"}
    assert group(changed[0]) == {"base"} | sac_parts
    assert group(changed[1]) == {"filters.0"}
    assert group(changed[2]) == {"residuals.0"} | sac_parts
    assert group(changed[3]) == {"filters.1"}
    assert group(changed[4]) == {"residuals.1"} | sac_parts


def test_residual_stage_critic_warmup_freezes_residual_and_alpha() -> None:
    """Critic burn-in (``residual_critic_warmup``): over the first share of a residual stage only
    the critics (and their targets) change, the residual module and alpha stay bit-for-bit
    equal; after it, the residual module trains too. 2 levels, residual stage of 40 steps with
    share 0.5: the warm-up covers its first 20 steps (updates at stage steps 1..19)."""
    method, _ = _method(level_steps=(60, 40), filter_steps=30, ladder=(6, 8),
                        residual_critic_warmup=0.5)
    snaps = {}

    def cb(ev):
        if ev.type == "stage_start" and ev.stage == 2:
            snaps["start"] = _snapshot(method)
        if ev.type == "step" and ev.stage == 2 and method.stage_step == 19:
            snaps["warm"] = _snapshot(method)
        if ev.type == "stage_end" and ev.stage == 2:
            snaps["end"] = _snapshot(method)

    method.train(cb)
    warm = {k.split(".")[0] if not k.startswith("policy.") else ".".join(k.split(".")[1:3])
            for k in _changed(snaps["start"], snaps["warm"])}
    assert warm == {"critic", "target"}
    assert any(k.startswith("policy.residuals.0") for k in _changed(snaps["warm"], snaps["end"]))
    assert "log_alpha" in _changed(snaps["warm"], snaps["end"])


def test_residual_learning_rate_sets_the_residual_modules_step_size(tmp_path) -> None:
    """``residual_learning_rate``: the residual stage's actor Adam uses it (critic and alpha keep
    sac.learning_rate), and the first residual update moves each weight by at most that step size
    (Adam's bias-corrected first step is lr * g / (|g| + eps), so |change| <= lr, and close to lr
    for any weight with |g| >> eps; tolerance 2.5e-7 = two float32 ulps at |w| = 1, the rounding
    of the stored weights). The rate survives a checkpoint round trip."""
    lr = 1e-4
    method, facs = _method(level_steps=(60, 40), filter_steps=30, ladder=(6, 8),
                           residual_critic_warmup=0.0, residual_learning_rate=lr)
    snaps, lrs = {}, {}

    def cb(ev):
        if ev.type == "stage_start":
            lrs[ev.stage] = [g["lr"] for g in method.learner.actor_optimizer.param_groups]
        if ev.type == "stage_start" and ev.stage == 2:
            snaps["start"] = _snapshot(method)
        if ev.type == "step" and ev.stage == 2 and method.stage_step == 1:
            snaps["first"] = _snapshot(method)
            return False  # stop after the residual stage's first update

    method.train(cb)
    assert lrs[1] == [1e-3] and lrs[2] == [lr]
    assert [g["lr"] for g in method.learner.critic_optimizer.param_groups] == [1e-3]
    deltas = [
        (snaps["first"][k] - snaps["start"][k]).abs().max().item()
        for k in snaps["start"]
        if k.startswith("policy.residuals.0")
    ]
    assert deltas and max(deltas) <= lr + 2.5e-7
    assert max(deltas) > 0.5 * lr
    method.save(tmp_path / "ck")
    again = load_method(tmp_path / "ck", facs)
    assert [g["lr"] for g in again.learner.actor_optimizer.param_groups] == [lr]


def test_stage_gate_keeps_or_drops_each_new_module(tmp_path) -> None:
    """Stage gate (``stage_gate_episodes``), real rollouts on the toy ladder: at the end of the
    filter and residual stages the timeline records both mean returns, the verdict follows
    ``kept == (with >= without)``, a dropped filter is bypassed (the step-2 policy then acts
    exactly as step 1) and a dropped residual module is back at its no-op start (step 3 acts
    exactly as step 2); the gate's rollouts are counted in the stage's lattice updates; the
    bypass flags survive a checkpoint round trip."""
    method, facs = _method(level_steps=(60, 40), filter_steps=30, ladder=(6, 8),
                           stage_gate_episodes=2)
    notes = []
    method.train(lambda ev: notes.append(ev.reason) if ev.type == "stage_end" else None)
    timeline = method.stage_timeline
    assert "gate" not in timeline[0]
    for entry in timeline[1:]:
        gate = entry["gate"]
        assert gate["episodes"] == 2 and gate["lattice_updates"] > 0
        assert math.isfinite(gate["return_with"]) and math.isfinite(gate["return_without"])
        assert gate["kept"] == (gate["return_with"] >= gate["return_without"])
        assert entry["lattice_updates"] > gate["lattice_updates"]
    assert notes[0] == "budget" and all(n.startswith("budget; gate: ") for n in notes[1:])
    obs = torch.as_tensor(
        np.stack([method.layout.flatten(facs[1]().reset(seed=s)[0]) for s in range(4)])
    )
    pol = method.policy
    with torch.no_grad():
        a1, a2, a3 = (pol.deterministic(obs, f, r) for f, r in ((0, 0), (1, 0), (1, 1)))
    assert bool(pol.filter_bypassed[0]) == (not timeline[1]["gate"]["kept"])
    if not timeline[1]["gate"]["kept"]:
        assert torch.equal(a1, a2)
    if not timeline[2]["gate"]["kept"]:
        assert torch.equal(a2, a3)
    method.save(tmp_path / "ck")
    again = load_method(tmp_path / "ck", facs)
    assert torch.equal(again.policy.filter_bypassed, pol.filter_bypassed)


def test_stage_gate_drops_a_module_that_lowers_the_return(monkeypatch) -> None:
    """With the gate's rollouts replaced by fixed returns (the new module always worse), the
    filter ends bypassed and the residual module reset: step 2 == step 1 and step 3 == step 2,
    bit for bit, and the reset residual's mean head is exactly zero."""
    from mlprl.rl.progressive import ProgressiveSAC

    def fake(self, env, seeds, n_f, n_r):  # noqa: ARG001
        with_new = (n_r == 1) or (n_r == 0 and not bool(self.policy.filter_bypassed[0]))
        return (-2.0 if with_new else -1.0), 7

    monkeypatch.setattr(ProgressiveSAC, "_gate_return", fake)
    method, facs = _method(level_steps=(60, 40), filter_steps=30, ladder=(6, 8),
                           stage_gate_episodes=3)
    method.train()
    pol = method.policy
    assert bool(pol.filter_bypassed[0])
    assert [e["gate"]["kept"] for e in method.stage_timeline[1:]] == [False, False]
    assert [e["gate"]["lattice_updates"] for e in method.stage_timeline[1:]] == [14, 14]
    assert torch.count_nonzero(pol.residuals[0].mean_head.weight) == 0
    obs = torch.as_tensor(
        np.stack([method.layout.flatten(facs[1]().reset(seed=s)[0]) for s in range(4)])
    )
    with torch.no_grad():
        a1, a2, a3 = (pol.deterministic(obs, f, r) for f, r in ((0, 0), (1, 0), (1, 1)))
    assert torch.equal(a1, a2) and torch.equal(a2, a3)


def test_buffer_kept_within_a_resolution_and_cleared_on_a_change(full_run) -> None:
    """At the start of a filter stage (new level) the buffer is empty; at the start of the
    following residual stage (same level) it holds exactly the filter stage's transitions."""
    method, rec = full_run
    assert rec["sizes"] == {0: 0, 1: 0, 2: 30, 3: 0, 4: 30}
    assert method.buffer.size == 70  # filter + residual stage at the finest level


def test_entropy_coefficient_carries_across_stages(full_run) -> None:
    """alpha is not reset at stage starts; it is frozen in a filter stage (only the filter
    trains)."""
    _, rec = full_run
    alphas = rec["alphas"]
    assert alphas[(1, "stage_start")] == alphas[(0, "stage_end")] != 1.0
    assert alphas[(1, "stage_end")] == alphas[(1, "stage_start")]
    assert alphas[(2, "stage_start")] == alphas[(1, "stage_end")]
    assert alphas[(2, "stage_end")] != alphas[(2, "stage_start")]


def test_critic_sees_the_filtered_state(full_run) -> None:
    """In the default 'filtered' mode the critic input is s^1 + s^i (all active filters applied),
    without gradient to the filters; 'raw' mode feeds the raw observation."""
    method, _ = full_run
    obs = torch.randn(4, method.layout.flat_dim)
    got = method.learner.critic_obs_fn(obs)
    assert torch.equal(got, method.policy.filtered_obs(obs))
    assert not torch.equal(got, obs) and not got.requires_grad
    raw, _ = _method(critic_input="raw")
    assert raw.learner.critic_obs_fn is None


def _stop_at(step: int):
    return lambda ev: not (ev.type == "step" and ev.global_step >= step)


def test_checkpoint_round_trip_identical_actions_and_next_update(tmp_path) -> None:
    """save -> load restores everything: the same deterministic and stochastic actions, the same
    counters, buffer and timeline, and the next SAC update gives bit-identical parameters."""
    method, facs = _method()
    method.train(_stop_at(110))  # inside the first residual stage
    assert method.stage_index == 2 and method.stage_step == 20
    path = method.save(tmp_path / "ckpt")
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["method"] == "progressive" and manifest["counters"]["global_step"] == 110
    for name in ("learner", "torch_rng"):  # explicit tensors only: loads with weights_only
        torch.load(path / f"{name}.pt", weights_only=True)
    loaded = load_method(path, facs)
    assert loaded.global_step == 110 and loaded.stage_index == 2 and loaded.stage_step == 20
    assert loaded.stage_timeline == method.stage_timeline
    assert loaded.lattice_updates_total == method.lattice_updates_total
    assert loaded.learner.alpha == method.learner.alpha
    assert loaded.policy.active == method.policy.active == (1, 1)
    assert loaded.learner.actor_param_names() == method.learner.actor_param_names()
    np.testing.assert_array_equal(
        loaded.buffer.obs[: loaded.buffer.size], method.buffer.obs[: method.buffer.size]
    )
    env = facs[1]()
    obs, _ = env.reset(seed=1, options={"goal": 0.3})
    for _ in range(3):
        obs, *_ = env.step(np.array([0.5, 0.2], dtype=np.float32))
        np.testing.assert_array_equal(method.act(obs), loaded.act(obs))
        np.testing.assert_array_equal(
            method.act(obs, deterministic=False), loaded.act(obs, deterministic=False)
        )
    # each learner with its own trainer's update flags (the residual stage's pull towards the
    # base is a loss on that trainer's policy and critic)
    kw = method._update_kwargs(method.stage_plan[2])
    kw_loaded = loaded._update_kwargs(loaded.stage_plan[2])
    m1 = method.learner.update(method.buffer.sample(16), **kw)
    m2 = loaded.learner.update(loaded.buffer.sample(16), **kw_loaded)
    assert m1 == m2
    a, b = _snapshot(method), _snapshot(loaded)
    assert not _changed(a, b)
    for o1, o2 in (
        (method.learner.actor_optimizer, loaded.learner.actor_optimizer),
        (method.learner.critic_optimizer, loaded.learner.critic_optimizer),
    ):
        s1, s2 = o1.state_dict()["state"], o2.state_dict()["state"]
        assert s1.keys() == s2.keys()
        for k in s1:
            assert all(torch.equal(s1[k][n], s2[k][n]) for n in s1[k])


def test_resume_is_deterministic_and_completes(tmp_path) -> None:
    """Two methods loaded from one checkpoint, each trained to the end, end bit-identical."""
    method, facs = _method(level_steps=(40, 30, 30), filter_steps=20)
    method.train(_stop_at(70))
    method.save(tmp_path / "c")
    runs = []
    for _ in range(2):
        m = load_method(tmp_path / "c", facs)
        m.train()
        assert m.finished and m.global_step == 140
        runs.append(m)
    assert not _changed(_snapshot(runs[0]), _snapshot(runs[1]))
    assert runs[0].lattice_updates_total == runs[1].lattice_updates_total
    assert [t["kind"] for t in runs[0].stage_timeline] == [
        "base",
        "filter",
        "residual",
        "filter",
        "residual",
    ]


def test_checkpoint_hook_periodic_and_stage_end(tmp_path) -> None:
    """The hook fires every N steps and after each stage end; save() overwrites atomically."""
    method, _ = _method(level_steps=(40, 30, 30), filter_steps=20)
    calls = []

    def hook(m, reason):
        calls.append((reason, m.global_step))
        m.save(tmp_path / "latest")

    method.set_checkpoint_hook(50, hook)
    method.train()
    assert [c for c in calls if c[0] == "periodic"] == [("periodic", 50), ("periodic", 100)]
    assert [c[1] for c in calls if c[0] == "stage_end"] == [40, 60, 90, 110, 140]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest"]  # no temp folders left
    with pytest.raises(ValueError, match="every_steps"):
        method.set_checkpoint_hook(0, hook)


def test_wall_budget_ends_training() -> None:
    """A spent total wall budget ends the running stage (reason 'wall') and the run."""
    method, _ = _method(level_steps=(10_000, 10, 10), wall_budget_s=0.3)
    method.train()
    assert method.finished and method.stage_timeline[-1]["end_reason"] == "wall"
    assert len(method.stage_timeline) == 1 and method.global_step < 10_000


def test_plateau_tracker_rule() -> None:
    """Flat returns fire after window + patience episodes (once min_fraction is met); steadily
    improving returns never fire."""
    tr = PlateauTracker(PlateauConfig(window=3, patience=4, min_delta=0.01, min_fraction=0.5))
    for _ in range(3 + 3):
        tr.add(-100.0)
    assert not tr.fired(
        stage_step=900, stage_budget=1000
    )  # first average sets best, 3 without gain
    tr.add(-100.0)
    assert tr.fired(stage_step=900, stage_budget=1000)
    assert not tr.fired(stage_step=400, stage_budget=1000)  # before min_fraction
    tr2 = PlateauTracker(PlateauConfig(window=3, patience=4))
    for i in range(50):
        tr2.add(-100.0 + 10.0 * i)
    assert not tr2.fired(1000, 1000)
    assert not PlateauTracker(None).fired(10**9, 1)


def test_invalid_inputs_raise_value_error() -> None:
    facs = make_toy_ladder(LADDER3)
    with pytest.raises(ValueError, match="level_steps"):
        make_method("progressive", facs, _config(level_steps=(10, 10)))
    with pytest.raises(ValueError, match="filter_steps"):
        make_method("progressive", facs, _config(filter_steps=0))
    with pytest.raises(ValueError, match="name must be one of"):
        make_method("ppo", facs, _config())
    with pytest.raises(ValueError, match="stage_wall_fractions"):
        make_method(
            "progressive", facs, _config(wall_budget_s=10.0, stage_wall_fractions=(0.5, 0.5))
        )
    with pytest.raises(ValueError, match="residual_critic_warmup"):
        _config(residual_critic_warmup=1.0)
    with pytest.raises(ValueError, match="residual_learning_rate"):
        _config(residual_learning_rate=0.0)
    with pytest.raises(ValueError, match="stage_gate_episodes"):
        _config(stage_gate_episodes=-1)
    with pytest.raises(ValueError, match="loss_weight"):
        from mlprl.rl.api import FilterConfig

        FilterConfig(loss_weight=-1.0)


def _evaluate(policy, factory, goals, seed=0) -> float:
    env = factory()
    total = []
    for g in goals:
        obs, _ = env.reset(seed=seed, options={"goal": g})
        ret, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(policy(obs))
            ret += r
            done = term or trunc
        total.append(ret)
    return float(np.mean(total))


def test_short_progressive_run_improves_over_random() -> None:
    """A short progressive run on the toy task (levels 8 and 16 cells, goal 0.5 rad, 100-step
    episodes; 1500 base + 200 filter + 500 residual steps) beats a uniformly random policy at the
    finest level by at least 150 in mean return. Measured with seeds 0, 1, 2: random -865; after
    the base stage -634, -639, -534; final (step 3) -388, -493, -397, so the threshold (-715)
    leaves a margin of more than 200 for seed-to-seed and platform variation."""
    goal = (0.5,)
    facs = make_toy_ladder("tiny", max_episode_steps=100, goals=goal)
    sac = SACConfig(batch_size=64, hidden_sizes=(64, 64), learning_starts=300, seed=0)
    method = make_method(
        "progressive",
        facs,
        MethodConfig(sac=sac, level_steps=(1500, 500), filter_steps=200, seed=0),
    )
    method.train()
    rng = np.random.default_rng(0)
    random_ret = _evaluate(lambda o: rng.uniform(-1, 1, 2), facs[-1], goal * 3)
    learned = _evaluate(method.act, facs[-1], goal)
    assert learned >= random_ret + 150.0, (learned, random_ret)
    assert math.isfinite(learned)


def _filter_grad(method, obs, critic_in):
    """d J_pi / d filters[0] with a given critic-input function (fixed sampling noise)."""
    pol, sac = method.policy, method.learner
    a, logp = pol.sample(obs, torch.Generator().manual_seed(0))
    q = sac.critic(critic_in(obs), a).min(0).values
    return torch.autograd.grad((sac.alpha * logp - q).mean(), pol.filter_parameters(0))


def test_filter_gets_actor_gradient_only_through_the_action_by_default() -> None:
    """With ``critic_input_grad=False`` (default) the filter's J_pi gradient equals the one
    computed with a detached critic input; with True it also flows through the critic's input
    (and then differs)."""
    from mlprl.rl.api import FilterConfig

    same = {}
    for flag in (False, True):
        cfg = _config(level_steps=(30, 10, 10), filter=FilterConfig(critic_input_grad=flag))
        method = make_method("progressive", make_toy_ladder(LADDER3, max_episode_steps=25), cfg)
        method.train(_stop_at(45))  # inside the first filter stage
        assert method.stage_plan[method.stage_index].kind == "filter"
        obs = method.buffer.batch_at(np.arange(8)).obs
        hooked = _filter_grad(method, obs, method.learner.critic_obs_fn)
        detached = _filter_grad(method, obs, lambda o, m=method: m.policy.filtered_obs(o).detach())
        same[flag] = all(torch.equal(h, d) for h, d in zip(hooked, detached, strict=True))
    assert same == {False: True, True: False}
