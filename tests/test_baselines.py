"""Tests of the baselines: plain SAC, SAC w/ multi-resolution, and the tuned PID."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from mlprl.envs.toy import make_toy_ladder
from mlprl.rl.api import MethodConfig, PIDConfig, load_method, make_method
from mlprl.rl.baseline_pid import LOG10_GAIN_RANGES, pid_action
from mlprl.rl.config import SACConfig

torch.set_num_threads(1)
LADDER = (6, 8, 10)


def _sac_config(**kw) -> MethodConfig:
    sac = SACConfig(
        batch_size=16, hidden_sizes=(16, 16), learning_starts=20, buffer_size=5000, seed=1
    )
    return MethodConfig(sac=sac, level_steps=(40, 30, 30), filter_steps=10, seed=2, **kw)


def _record(method):
    rec = {"sizes": {}, "levels": set(), "params": {}}

    def cb(ev):
        if ev.type == "stage_start":
            rec["sizes"][ev.stage] = method.buffer.size
            rec["params"][ev.stage] = [
                p.detach().clone() for p in method.learner.actor.parameters()
            ]
        if ev.type == "step":
            rec["levels"].add(ev.level)

    method.train(cb)
    return rec


def test_sac_trains_at_the_finest_level_only_on_the_progressive_total() -> None:
    """``sac``: one stage at the finest level; default budget = sum(level_steps) + filter stages."""
    method = make_method("sac", make_toy_ladder(LADDER, max_episode_steps=20), _sac_config())
    assert [(p.kind, p.level, p.steps) for p in method.stage_plan] == [
        ("base", 2, 40 + 30 + 30 + 2 * 10)
    ]
    rec = _record(method)
    assert rec["levels"] == {2} and method.global_step == 120 and method.finished


def test_sac_mr_one_network_coarse_to_fine_buffer_cleared_at_each_switch() -> None:
    """``sac-mr``: stages at levels 0, 1, 2 with the progressive per-level budgets; the buffer is
    empty at every switch, and the single actor keeps training (its parameters at each stage start
    differ from the previous stage's start: no re-initialisation, no freezing)."""
    method = make_method("sac-mr", make_toy_ladder(LADDER, max_episode_steps=20), _sac_config())
    assert [(p.kind, p.level, p.steps) for p in method.stage_plan] == [
        ("base", 0, 40),
        ("finetune", 1, 40),
        ("finetune", 2, 40),
    ]
    rec = _record(method)
    assert rec["sizes"] == {0: 0, 1: 0, 2: 0}
    assert rec["levels"] == {0, 1, 2}
    for s in (1, 2):
        assert any(
            not torch.equal(a, b)
            for a, b in zip(rec["params"][s], rec["params"][s - 1], strict=True)
        )
    assert method.buffer.size == 40


@pytest.mark.parametrize("name", ["sac", "sac-mr"])
def test_sac_checkpoint_round_trip(tmp_path, name) -> None:
    """save/load mid-run: identical actions and a bit-identical next update."""
    facs = make_toy_ladder(LADDER, max_episode_steps=20)
    method = make_method(name, facs, _sac_config())
    method.train(lambda ev: not (ev.type == "step" and ev.global_step >= 55))
    loaded = load_method(method.save(tmp_path / "ck"), facs)
    assert (
        loaded.name == name
        and loaded.global_step == 55
        and loaded.stage_index == method.stage_index
    )
    obs, _ = facs[-1]().reset(seed=3, options={"goal": 0.2})
    np.testing.assert_array_equal(method.act(obs), loaded.act(obs))
    np.testing.assert_array_equal(
        method.act(obs, deterministic=False), loaded.act(obs, deterministic=False)
    )
    assert method.learner.update(method.buffer.sample(16)) == loaded.learner.update(
        loaded.buffer.sample(16)
    )
    for a, b in zip(
        method.learner.actor.parameters(), loaded.learner.actor.parameters(), strict=True
    ):
        assert torch.equal(a, b)


def test_pid_action_mapping_by_hand() -> None:
    """The documented mapping: u = Kp e + Ki I - Kd omega, a0 = clip(u / band, -1, 1),
    a1 = 2 sqrt(min(|u|, 1)) - 1, from normalised observations and the env's divisors.

    angle = 0.1 * 1 = 0.1 rad, omega = -0.2 * 2 = -0.4 rad/s, goal = 0.3 rad, I = 0.1 * 5 = 0.5;
    (Kp, Ki, Kd) = (2, 0.1, 0.5): u = 0.4 + 0.05 + 0.2 = 0.65; a0 = 1 (band 0.05),
    a1 = 2 sqrt(0.65) - 1 = 0.61245. Negative error mirrors a0; u = 0 gives a jet off (a1 = -1).
    """
    scales = {"angle": 1.0, "angular_velocity": 2.0, "goal": 1.0, "integral_error": 5.0}
    obs = {
        "proprio": np.array([9.0, 9.0, 0.1, -0.2], np.float32),
        "task": np.array([0.3, 0.1, 0, 0], np.float32),
    }
    a = pid_action(obs, (2.0, 0.1, 0.5), scales, 0.05)
    assert a[0] == 1.0 and a[1] == pytest.approx(2 * math.sqrt(0.65) - 1, abs=1e-6)
    obs_small = {
        "proprio": np.array([0.0, 0.0], np.float32),
        "task": np.array([-0.01, 0, 0, 0], np.float32),
    }
    a = pid_action(obs_small, (2.0, 0.0, 0.0), scales, 0.05)
    assert a[0] == pytest.approx(-0.4, abs=1e-6) and a[1] == pytest.approx(
        2 * math.sqrt(0.02) - 1, abs=1e-6
    )
    a = pid_action({"proprio": np.zeros(2), "task": np.zeros(4)}, (2.0, 0.1, 0.5), scales, 0.05)
    assert a[0] == 0.0 and a[1] == -1.0


def _evaluate(policy, factory, goals_deg) -> float:
    env = factory()
    rets = []
    for g in goals_deg:
        obs, _ = env.reset(seed=0, options={"goal": math.radians(g)})
        ret, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(policy(obs))
            ret += r
            done = term or trunc
        rets.append(ret)
    return float(np.mean(rets))


def test_pid_gain_search_beats_untuned_gains_on_held_out_goals() -> None:
    """The automatic search (40 candidates on goals -30, 15, 45 deg) finds gains that do better on
    held-out goals (-40, -20, 10, 25 deg; 100-step episodes at the finest toy level) than
    (a) a plain proportional controller with Kp = 1 (the natural untuned guess: full jet at
    1 rad of error), by at least 60 in mean return, (b) the centre of the search box
    (Kp, Ki, Kd) = (10^0.5, 10^-2, 10^-0.5), by at least 20, and (c) the jet-off policy by at
    least 300. Measured: tuned +19, Kp = 1: -103, centre: -27, jet off: -671 (deterministic:
    the toy has no noise), so the margins leave about half of each gap. Every candidate's score
    is logged with the run."""
    facs = make_toy_ladder("tiny", max_episode_steps=100)
    method = make_method("pid", facs, MethodConfig(level_steps=(1, 1)))
    method.train()
    assert len(method.search_log) == 40 and method.finished
    best = max(method.search_log, key=lambda r: r["score"])
    assert tuple(best["gains"]) == method.gains
    held_out = (-40, -20, 10, 25)
    tuned = _evaluate(method.act, facs[-1], held_out)
    scales = method.obs_scales
    p_only = _evaluate(lambda o: pid_action(o, (1.0, 0.0, 0.0), scales, 0.05), facs[-1], held_out)
    centre = tuple(10.0 ** (0.5 * (lo + hi)) for lo, hi in LOG10_GAIN_RANGES)
    untuned = _evaluate(lambda o: pid_action(o, centre, scales, 0.05), facs[-1], held_out)
    jet_off = _evaluate(lambda o: np.array([0.0, -1.0], np.float32), facs[-1], held_out)
    assert tuned >= p_only + 60.0, (tuned, p_only)
    assert tuned >= untuned + 20.0, (tuned, untuned)
    assert tuned >= jet_off + 300.0, (tuned, jet_off)
    assert method.global_step > 0 and method.lattice_updates_total > 0


def test_pid_search_resumes_to_the_same_gains(tmp_path) -> None:
    """Stopping the search, saving and loading, then finishing gives the uninterrupted result."""
    facs = make_toy_ladder("tiny", max_episode_steps=30)
    cfg = MethodConfig(level_steps=(1, 1), pid=PIDConfig(search_evaluations=12))
    full = make_method("pid", facs, cfg)
    full.train()
    part = make_method("pid", facs, cfg)
    part.train(lambda ev: not (ev.type == "step" and ev.global_step >= 200))
    assert not part.finished and part.gains is None
    resumed = load_method(part.save(tmp_path / "p"), facs)
    resumed.train()
    assert resumed.finished and resumed.gains == full.gains
    again = load_method(resumed.save(tmp_path / "p2"), facs)
    assert again.gains == full.gains
    obs, _ = facs[-1]().reset(seed=0, options={"goal": 0.4})
    np.testing.assert_array_equal(again.act(obs), full.act(obs))


def test_pid_needs_the_observation_scales() -> None:
    """An env without ``obs_scales`` cannot drive the PID (ValueError naming the attribute)."""

    class NoScales(gym.Wrapper):
        @property
        def unwrapped(self):
            return self

    facs = [lambda: NoScales(make_toy_ladder("tiny")[-1]())]
    with pytest.raises(ValueError, match="obs_scales"):
        make_method("pid", facs, MethodConfig(level_steps=(1,)))
    with pytest.raises(ValueError, match="gains are not set"):
        make_method("pid", make_toy_ladder("tiny"), MethodConfig(level_steps=(1, 1))).act(
            {"proprio": np.zeros(16), "task": np.zeros(4)}
        )
