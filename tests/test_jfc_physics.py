"""Physics of the jet task with numbers: rest, jet direction, mirror symmetry, angular momentum,
convergence with resolution. All runs are short (0.03-0.16 s of physical time)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mlprl.envs.jfc.env import JetFlowControlEnv
from mlprl.envs.jfc.ladders import LADDERS


def _run(env, actions, options=None):
    env.reset(seed=0, options={"goal": 0.0, **(options or {})})
    infos = [env.step(np.asarray(a, dtype=np.float64))[-1] for a in actions]
    return np.array([i["angle"] for i in infos]), infos


@pytest.fixture(scope="module")
def env64():
    env = JetFlowControlEnv(grid=(64, 128))
    yield env
    env.close()


def test_jet_off_at_rest_nothing_moves(env64):
    """Air at rest, box at rest, jet off: the uniform equilibrium is a fixed point of the scheme,
    so only float32 round-off (~1e-7 lu per node per step) can move anything. Bounds: |u| < 1e-5
    lu, |ω| < 1e-5 rad/s, |θ| < 1e-7 rad after 3 control steps (96 LBM steps); any physical
    motion (e.g. a jet leaking while "off") would exceed them by orders of magnitude."""
    angles, infos = _run(env64, [(0.7, -1.0)] * 3)
    _, u = env64.coupling.sim.macroscopic()
    assert float(np.abs(u).max()) < 1e-5
    assert abs(infos[-1]["angular_velocity"]) < 1e-5
    assert float(np.abs(angles).max()) < 1e-7
    assert all(i["jet_angular_impulse"] == 0.0 for i in infos)


def test_constant_jet_turns_box_in_documented_direction(env64):
    """Positive action[0] deflects the jet clockwise and turns the box counter-clockwise (θ > 0);
    the mirrored action turns it the other way. Magnitude against the continuum estimate of the
    steady jet torque (``JetFlowParams.jet_reaction_torque``: thrust ρ v² (w cos φ + d sin φ)
    through the strip centre, 0.100 N·m/m at φ = 30°) on I = 2 kg/m (0.2² + 0.1²)/12 in still
    air, θ_est = τ t²/(2I): the nozzle's impulsive start (filling the strip) adds to it and the
    air's entrainment and drag take from it; measured 1.25 θ_est after 0.06 s at 64x128,
    asserted within [0.5, 2] (a sign or factor error in the coupling or the units falls outside)."""
    steps = 6
    angles_p, _ = _run(env64, [(0.5, 1.0)] * steps)
    angles_m, _ = _run(env64, [(-0.5, 1.0)] * steps)
    assert np.all(np.diff(angles_p) > 0) and angles_p[-1] > 0
    assert angles_m[-1] < 0
    p = env64.params
    tau = p.jet_reaction_torque(5.0, -math.radians(30.0))
    t = steps * p.control_dt_s
    estimate = tau * t**2 / (2 * p.box.inertia_kgm2_per_m)
    assert 0.5 < angles_p[-1] / estimate < 2.0


def test_mirror_symmetry(env64):
    """Mirror about the horizontal line through the pivot: from the mirrored state (angle -θ0,
    angular velocity -ω0, air at rest) the mirrored actions (-d, s) give the mirrored trajectory.
    The grid, rasterisation and nozzle are exactly symmetric (see test_jfc_parts), so the only
    difference is float32 round-off in the solver's summation order: tolerance 1e-4 of the angle
    excursion and of the largest speed (measured ~1e-6)."""
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1.0, 1.0, size=(10, 2))
    mirrored = actions * np.array([-1.0, 1.0])
    start = {"angle": 0.15, "angular_velocity": 0.8}
    start_m = {"angle": -0.15, "angular_velocity": -0.8}
    theta_p, _ = _run(env64, actions, start)
    _, u_p = env64.coupling.sim.macroscopic()
    u_p = u_p.copy()
    theta_m, _ = _run(env64, mirrored, start_m)
    _, u_m = env64.coupling.sim.macroscopic()
    excursion = float(np.abs(theta_p).max())
    assert excursion > 0.05
    assert float(np.abs(theta_p + theta_m).max()) < 1e-4 * excursion
    speed = float(np.abs(u_p).max())
    assert float(np.abs(u_p[0] - u_m[0][:, ::-1]).max()) < 1e-4 * speed
    assert float(np.abs(u_p[1] + u_m[1][:, ::-1]).max()) < 1e-4 * speed


def test_angular_momentum_balance_and_fluid_resists_spin(env64):
    """I (ω_N - ω_0) equals the integral of the total torque (fluid momentum exchange + jet
    reaction) that the env reports, to round-off (1e-9 relative): the integrator, the torque
    bookkeeping and the unit conversion agree. After the nozzle's start-up (control steps 2-4)
    the net torque per step is within [0.4, 1.4] of the continuum steady estimate
    l ρ v² (w cos φ + d sin φ) sin φ (measured 0.6-0.9 at 64x128: the lattice nozzle also resupplies
    the momentum its neighbouring wall absorbs, which returns as fluid torque). A box spun up in
    still air with the jet off is braked: every fluid impulse opposes ω."""
    inertia = env64.params.box.inertia_kgm2_per_m
    omega0 = 1.5
    actions = [(0.6, 1.0)] * 4 + [(-0.3, 0.5)] * 3
    _, infos = _run(env64, actions, {"angular_velocity": omega0})
    impulse = sum(i["fluid_angular_impulse"] + i["jet_angular_impulse"] for i in infos)
    gained = inertia * (infos[-1]["angular_velocity"] - omega0)
    assert gained == pytest.approx(impulse, rel=1e-9, abs=1e-15)
    assert all(i["jet_angular_impulse"] > 0 for i in infos[:4])
    assert all(i["jet_angular_impulse"] < 0 for i in infos[4:])

    _, infos = _run(env64, [(0.6, 1.0)] * 4)
    estimate = env64.params.jet_reaction_torque(5.0, -math.radians(36.0)) * 0.01
    for info in infos[1:4]:
        net = info["jet_angular_impulse"] + info["fluid_angular_impulse"]
        assert 0.4 < net / estimate < 1.4

    _, infos = _run(env64, [(0.0, -1.0)] * 4, {"angular_velocity": 3.0})
    assert all(i["fluid_angular_impulse"] < 0 for i in infos)
    assert 0 < infos[-1]["angular_velocity"] < 3.0


def test_angle_trajectory_converges_with_resolution():
    """Fixed open-loop actions (jet deflected one way, then the other) on the cpu ladder: the
    largest angle difference between the two finest levels is smaller than between the two
    coarsest (measured 4.6e-3 vs 1.2e-3 rad over 16 steps, ratio ~4; asserted with margin:
    finer pair below 0.7x the coarser pair)."""
    actions = [(0.8, 1.0)] * 5 + [(-0.8, 1.0)] * 5
    trajectories = []
    for grid in LADDERS["cpu"]:
        env = JetFlowControlEnv(grid=grid)
        trajectories.append(_run(env, actions)[0])
        env.close()
    coarse = float(np.abs(trajectories[0] - trajectories[1]).max())
    fine = float(np.abs(trajectories[1] - trajectories[2]).max())
    assert float(np.abs(trajectories[2]).max()) > 0.02
    assert fine < 0.7 * coarse
