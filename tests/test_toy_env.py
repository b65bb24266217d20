"""Tests of the cheap multi-level environment mlprl/ToyAttitude-v0 (mlprl.envs.toy)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mlprl.envs.toy  # noqa: F401  (registers mlprl/ToyAttitude-v0)
from mlprl.envs.toy import TOY_LADDERS, ToyAttitudeEnv, ToyAttitudeParams, make_toy_ladder


def _trajectory(cells: int, steps: int = 150, **kw) -> np.ndarray:
    env = ToyAttitudeEnv(cells=cells, **kw)
    env.reset(options={"goal": 0.5})
    out = []
    for k in range(steps):
        _, _, term, _, info = env.step(np.array([math.sin(k / 15.0), 0.3 * math.cos(k / 7.0)]))
        out.append(info["angle"])
        assert not term
    return np.array(out)


def test_gymnasium_env_checker_passes_and_spaces_match_the_jet_task() -> None:
    """check_env passes; Dict(proprio 2, task 4) float32 observations; 2 actions in [-1, 1]."""
    env = gym.make("mlprl/ToyAttitude-v0")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.spec.max_episode_steps == 200
    space = env.observation_space
    assert space["proprio"].shape == (2,) and space["task"].shape == (4,)
    assert space["proprio"].dtype == np.float32 and env.action_space.shape == (2,)
    assert set(env.unwrapped.obs_scales) == {"angle", "angular_velocity", "goal", "integral_error"}


def test_levels_converge_towards_the_fine_solution() -> None:
    """Fidelity grows with resolution: the angle trajectory's max deviation from a 256-cell
    reference shrinks monotonically over 8, 16, 32, 64 cells by at least 2x per doubling (the
    wall-shear stencil is second order; measured ratios 2.5-3.9), and the coarsest level deviates
    by more than 0.5 degree (levels are genuinely different)."""
    ref = _trajectory(256)
    errs = [np.abs(_trajectory(c) - ref).max() for c in (8, 16, 32, 64)]
    assert all(a > 2.0 * b for a, b in zip(errs, errs[1:], strict=False)), errs
    assert errs[0] > math.radians(0.5)


def test_cost_per_control_step_grows_with_resolution() -> None:
    """lattice_updates = cells x sub-steps, with sub-steps = ceil(dt / (0.45 dr^2 / nu)): the
    explicit-diffusion limit makes cost grow about 6-8x per doubling of the cells."""
    p = ToyAttitudeParams()
    costs = []
    for cells in TOY_LADDERS["cpu"]:
        env = ToyAttitudeEnv(cells=cells)
        dr = (p.outer_radius_m - p.radius_m) / cells
        sub = math.ceil(p.control_dt_s / (p.stability_factor * dr**2 / p.viscosity_m2s))
        env.reset(options={"goal": 0.1})
        _, _, _, _, info = env.step(np.zeros(2))
        assert info["lattice_updates"] == cells * sub == env.lattice_updates_per_step
        costs.append(info["lattice_updates"])
    assert costs == [32, 192, 1344]


def test_reward_terms_sum_to_reward_and_observation_is_normalised() -> None:
    env = ToyAttitudeEnv(level=0)
    obs, info = env.reset(seed=0, options={"goal": 0.3})
    assert info["lattice_updates"] == 0
    s = env.obs_scales
    assert obs["task"][0] == pytest.approx(0.3 / s["goal"])
    for k in range(20):
        obs, r, _, _, info = env.step(np.array([0.8, 0.5 * (-1) ** k]))
        assert sum(info["reward_terms"].values()) == pytest.approx(r, abs=1e-12)
        assert obs["proprio"][0] == pytest.approx(info["angle"] / s["angle"], rel=1e-6)
        assert obs["proprio"][1] == pytest.approx(
            info["angular_velocity"] / s["angular_velocity"], rel=1e-6
        )
        assert info["diverged"] is False
    assert info["angular_velocity"] > 0  # positive direction gives counter-clockwise torque
    np.testing.assert_allclose(obs["task"][2:], [0.8, -0.5])  # previous action


def test_steady_spin_matches_circular_couette_torque() -> None:
    """At steady state the jet torque balances the Couette wall torque
    4 pi mu R^2 R_out^2 / (R_out^2 - R^2) omega (Landau & Lifshitz, Fluid Mechanics, par. 18):
    a full-speed jet at full deflection spins the cylinder at 10 N m / 2.68 N m s = 3.73 rad/s.
    Tolerance 2% at 64 cells (discretisation error of the wall shear)."""
    p = ToyAttitudeParams(error_bound_rad=1e9)
    env = ToyAttitudeEnv(cells=64, params=p)
    env.reset(options={"goal": 0.0})
    for _ in range(600):
        _, _, _, _, info = env.step(np.array([1.0, 1.0]))
    mu = p.density_kgm3 * p.viscosity_m2s
    c = (
        4
        * math.pi
        * mu
        * p.radius_m**2
        * p.outer_radius_m**2
        / (p.outer_radius_m**2 - p.radius_m**2)
    )
    assert info["angular_velocity"] == pytest.approx(p.jet_torque_max_nm / c, rel=0.02)


def test_early_exit_and_invalid_input() -> None:
    env = ToyAttitudeEnv(level=0)
    env.reset(options={"goal": math.radians(-70)})
    term = False
    for _ in range(200):
        _, _, term, _, info = env.step(np.array([1.0, 1.0]))
        if term:
            break
    assert term and abs(info["error"]) > math.radians(80)
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": 2.0})
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="level"):
        ToyAttitudeEnv(level=5)
    with pytest.raises(ValueError, match="ladder"):
        ToyAttitudeEnv(ladder="huge")
    with pytest.raises(ValueError, match="viscosity_m2s"):
        ToyAttitudeParams(viscosity_m2s=-1.0)
    with pytest.raises(ValueError, match="stability_factor"):
        ToyAttitudeParams(stability_factor=0.6)


def test_ladder_factories_are_windowed_and_seeded() -> None:
    """make_toy_ladder gives one windowed factory per level; random goals follow the seed."""
    facs = make_toy_ladder("tiny", window=8)
    assert len(facs) == 2
    env = facs[0]()
    assert env.observation_space["proprio"].shape == (16,)
    g1 = [env.reset(seed=s)[1]["goal"] for s in range(5)]
    g2 = [env.reset(seed=s)[1]["goal"] for s in range(5)]
    assert g1 == g2 and len(set(g1)) > 1
