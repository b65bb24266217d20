"""Solver-independent parts of the jet task: box integrator, rasterisation, ladders, reward, tasks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mlprl.bodies.box import BoxParams, PinnedBox
from mlprl.envs.jfc.geometry import body_geometry_lu, rasterise_body, rasterise_body_reference
from mlprl.envs.jfc.ladders import LADDERS, level_spec, resolve_grid
from mlprl.envs.jfc.params import JetFlowParams, RewardParams
from mlprl.envs.jfc.reward import REWARD_TERM_NAMES, reward_terms, update_integral_error
from mlprl.envs.jfc.tasks import TASK_SETS


def test_box_inertia_and_constant_torque_motion():
    """Solid rectangle I = m (L² + H²)/12; under constant torque τ from rest, semi-implicit Euler
    gives ω_N = N dt τ/I exactly and θ_N = τ/I dt² N(N+1)/2 (analytic θ = τ t²/(2I) plus the
    scheme's O(dt) offset τ t dt/(2I)); tolerance 1e-12 relative (round-off only)."""
    params = BoxParams(length_m=0.2, height_m=0.1, mass_per_depth_kg_m=2.0)
    assert params.inertia_kgm2_per_m == pytest.approx(2.0 * (0.04 + 0.01) / 12.0, rel=1e-15)
    box = PinnedBox(params)
    tau, dt, n = 0.05, 1e-3, 400
    for _ in range(n):
        box.advance(tau, dt)
    alpha = tau / params.inertia_kgm2_per_m
    assert box.angular_velocity_rad_s == pytest.approx(alpha * n * dt, rel=1e-12)
    assert box.angle_rad == pytest.approx(alpha * dt**2 * n * (n + 1) / 2, rel=1e-12)
    state = box.state_dict()
    other = PinnedBox(params)
    other.load_state_dict(state)
    assert other.state_dict() == state


def test_box_rejects_bad_parameters():
    with pytest.raises(ValueError, match="mass_per_depth_kg_m"):
        BoxParams(mass_per_depth_kg_m=0.0)
    with pytest.raises(ValueError, match="dt_s"):
        PinnedBox(BoxParams()).advance(1.0, 0.0)


@pytest.mark.parametrize("angle", [0.0, 0.3, -0.7, 1.2, math.pi / 4])
def test_rasterisation_kernel_matches_reference_and_area(angle):
    """The region kernel equals the full-grid NumPy reference exactly (the region contains the body
    at every angle), and the solid and nozzle areas match L x H and depth x w to within their
    perimeter bands (|error| below perimeter x 0.5 cells, centre-sampling a convex shape)."""
    shape = (128, 256)
    spec = level_spec(shape)
    p = JetFlowParams()
    g = body_geometry_lu(
        shape, spec.dx_m, p.box.length_m, p.box.height_m, p.nozzle_depth_m, p.nozzle_width_m
    )
    r = g.region(shape)
    solid = np.zeros(shape, dtype=bool)
    solid[r.slices] = True  # stale values inside the region must be overwritten
    wall = np.zeros((2, *shape))
    wall[(slice(None), *r.slices)] = 7.0
    nozzle = np.ones(shape, dtype=bool)
    nozzle[r.slices] = True
    n_solid, n_nozzle = rasterise_body(
        solid, wall, nozzle, r.i0, r.i1, r.j0, r.j1, g.cx, g.cy, angle, 0.01,
        g.half_length, g.half_height, g.nozzle_depth, g.nozzle_half_width,
    )
    ref_solid, ref_nozzle = rasterise_body_reference(shape, g, angle)
    np.testing.assert_array_equal(solid, ref_solid)
    np.testing.assert_array_equal(nozzle[r.slices], ref_nozzle[r.slices])
    assert not ref_nozzle[~np.pad(np.ones(r.shape, bool), ((r.i0, shape[0] - r.i1),
                                                          (r.j0, shape[1] - r.j1)))].any()
    assert n_solid == ref_solid.sum() and n_nozzle == ref_nozzle.sum()
    area = 4 * g.half_length * g.half_height
    perimeter = 4 * (g.half_length + g.half_height)
    assert abs(n_solid - area) < 0.5 * perimeter
    nozzle_area = g.nozzle_depth * 2 * g.nozzle_half_width
    assert abs(n_nozzle - nozzle_area) < (g.nozzle_depth + 2 * g.nozzle_half_width)
    # wall velocity = omega x r at solid nodes, zero elsewhere in the region
    i, j = np.nonzero(solid)
    np.testing.assert_allclose(wall[0, i, j], -0.01 * (j - g.cy), rtol=0, atol=1e-14)
    np.testing.assert_allclose(wall[1, i, j], 0.01 * (i - g.cx), rtol=0, atol=1e-14)
    region_wall = wall[:, r.i0 : r.i1, r.j0 : r.j1]
    assert np.all(region_wall[:, ~solid[r.slices]] == 0.0)


def test_step_region_covers_body_at_both_angles():
    """The per-step region contains every solid and nozzle node at the old and the new angle
    (so one pass clears the old mask and writes the new one), and is smaller than the fixed one."""
    shape = (256, 512)
    spec = level_spec(shape)
    p = JetFlowParams()
    g = body_geometry_lu(
        shape, spec.dx_m, p.box.length_m, p.box.height_m, p.nozzle_depth_m, p.nozzle_width_m
    )
    rng = np.random.default_rng(0)
    for old in rng.uniform(-math.pi, math.pi, size=12):
        new = old + rng.uniform(-0.05, 0.05)
        r = g.step_region(shape, old, new)
        inside = np.zeros(shape, dtype=bool)
        inside[r.slices] = True
        for angle in (old, new):
            solid, nozzle = rasterise_body_reference(shape, g, angle)
            assert not np.any((solid | nozzle) & ~inside)
        full = g.region(shape)
        assert r.shape[0] * r.shape[1] < full.shape[0] * full.shape[1]


@pytest.mark.parametrize("grid", [(32, 64), (64, 128), (100, 200), (250, 500)])
def test_rasterisation_is_exactly_mirror_symmetric(grid):
    """Mask at -θ equals the mask at θ mirrored about the horizontal line through the pivot
    (j -> ny - 1 - j), bit for bit, for grids of both parities (the mirror test's premise)."""
    spec = level_spec(grid)
    p = JetFlowParams()
    g = body_geometry_lu(
        grid, spec.dx_m, p.box.length_m, p.box.height_m, p.nozzle_depth_m, p.nozzle_width_m
    )
    for angle in (0.0, 0.2, 0.5, 1.0, -0.35):
        solid_p, nozzle_p = rasterise_body_reference(grid, g, angle)
        solid_m, nozzle_m = rasterise_body_reference(grid, g, -angle)
        np.testing.assert_array_equal(solid_p[:, ::-1], solid_m)
        np.testing.assert_array_equal(nozzle_p[:, ::-1], nozzle_m)
    solid0, nozzle0 = rasterise_body_reference(grid, g, 0.0)
    assert nozzle0.sum() > 0 and solid0.sum() > 0


def test_ladders_acoustic_scaling_and_cost():
    """32/64/128 LBM steps per control step on the cpu ladder (dt halves with dx), jet at 0.1 lu,
    cost ratio exactly 8 between consecutive levels; tau = 0.5 + 3 ν dt/dx² (0.50006 to 0.50023)."""
    specs = [level_spec(g) for g in LADDERS["cpu"]]
    assert [s.lbm_steps_per_control_step for s in specs] == [32, 64, 128]
    for s in specs:
        assert s.jet_velocity_lu == pytest.approx(0.1, rel=1e-12)
        nu = 1.81e-5 / 1.225
        assert s.tau == pytest.approx(0.5 + 3 * nu * s.dt_s / s.dx_m**2, rel=1e-12)
        assert 0.5 < s.tau < 0.5003  # nu_lu grows as 1/dx under acoustic scaling
    costs = [s.lattice_updates_per_control_step for s in specs]
    assert costs == [64 * 128 * 32, 128 * 256 * 64, 256 * 512 * 128]
    assert costs[1] / costs[0] == 8 and costs[2] / costs[1] == 8
    assert [level_spec(g).lbm_steps_per_control_step for g in LADDERS["paper"]] == [125, 250, 500]
    assert resolve_grid(None, "tiny", 0) == (32, 64)
    assert resolve_grid(None, "cpu", None) == (256, 512)
    assert resolve_grid((128, 256), None, None) == (128, 256)


def test_ladder_errors_name_the_parameter():
    with pytest.raises(ValueError, match="ny"):
        level_spec((64, 100))
    with pytest.raises(ValueError, match="level"):
        resolve_grid(None, "tiny", 2)
    with pytest.raises(ValueError, match="ladder"):
        resolve_grid(None, "huge", 0)
    with pytest.raises(ValueError, match="nx"):
        level_spec((8, 16))


def test_reward_terms_eq12_and_integral():
    """Eq. 12 by hand: e = 0.1, I = 0.95*0.2 + 0.1 = 0.29, v = 2.5, Δa = (0.5, 0.5)."""
    rp = RewardParams()
    integral = update_integral_error(0.2, 0.1, rp)
    assert integral == pytest.approx(0.29, abs=1e-15)
    terms = reward_terms(0.1, integral, 2.5, np.array([0.5, 0.0]), np.array([0.0, -0.5]), rp)
    assert tuple(terms) == REWARD_TERM_NAMES
    expected = {
        "alive": 1.0,
        "attitude": -20 * 0.01,
        "integral": -0.06 * 0.29**2,
        "energy": -0.002 * 6.25,
        "smooth": -0.5,
        "stable": 0.0,
    }
    for key, value in expected.items():
        assert terms[key] == pytest.approx(value, abs=1e-14)
    near = reward_terms(math.radians(0.5), 0.0, 0.0, np.zeros(2), np.zeros(2), rp)
    assert near["stable"] == 1.0


def test_task_set_jfc21():
    goals = TASK_SETS["jfc21"]
    assert len(goals) == 21
    np.testing.assert_allclose(np.degrees(goals), np.arange(-50, 51, 5), atol=1e-12)


def test_jet_reaction_torque_sign_and_magnitude():
    """Steady estimate: thrust ρ v² (w cos φ + d |sin φ|) through the strip centre l = L/2 + d/2,
    τ = -l T sin φ."""
    p = JetFlowParams()
    tau = p.jet_reaction_torque(5.0, -math.radians(30))
    width = 0.04 * math.cos(math.radians(30)) + 0.04 * 0.5
    assert tau == pytest.approx(0.12 * 1.225 * width * 25 * 0.5, rel=1e-12)
    assert p.jet_reaction_torque(5.0, 0.0) == 0.0
