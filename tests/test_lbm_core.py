"""Core of the LBM solver: lattices, unit conversion, input validation, the divergence guard and
exact identities of the update (conservation, Guo forcing, momentum exchange, refill rule).

Tolerances: identities that hold exactly in real arithmetic are checked in float64 to 1e-12
relative/absolute (a few hundred round-offs of ~1e-16 each); lattice constants to 1e-15.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mlprl.errors import SimulationDiverged
from mlprl.lbm import LBM, UnitConversion, get_lattice
from mlprl.lbm.reference import equilibrium


@pytest.mark.parametrize("name,q", [("D2Q9", 9), ("D3Q19", 19), ("D3Q27", 27)])
def test_lattice_constants(name, q):
    """Weights sum to 1; odd moments vanish; 2nd and 4th moments are isotropic (cs2 = 1/3):
    sum w c_a c_b = cs2 d_ab and sum w c_a c_b c_c c_d = cs2^2 (d_ab d_cd + d_ac d_bd + d_ad d_bc)
    (Qian, d'Humieres & Lallemand 1992); opposites satisfy c[opp] = -c and opp(opp) = id."""
    lat = get_lattice(name)
    assert lat.q == q and lat.c.shape == (q, lat.d)
    c, w, d = lat.c.astype(float), lat.w, lat.d
    assert abs(w.sum() - 1) < 1e-15
    np.testing.assert_allclose(w @ c, 0, atol=1e-15)
    eye = np.eye(d)
    np.testing.assert_allclose(np.einsum("q,qa,qb->ab", w, c, c), eye / 3, atol=1e-15)
    np.testing.assert_allclose(np.einsum("q,qa,qb,qc->abc", w, c, c, c), 0, atol=1e-15)
    m4 = np.einsum("q,qa,qb,qc,qd->abcd", w, c, c, c, c)
    iso = (np.einsum("ab,cd->abcd", eye, eye) + np.einsum("ac,bd->abcd", eye, eye)
           + np.einsum("ad,bc->abcd", eye, eye)) / 9
    np.testing.assert_allclose(m4, iso, atol=1e-15)
    np.testing.assert_array_equal(lat.c[lat.opp], -lat.c)
    np.testing.assert_array_equal(lat.opp[lat.opp], np.arange(q))
    assert lat.cs2 == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="lattice"):
        get_lattice("D2Q7")


def test_unit_conversion_formulas_and_errors():
    """dx = L/N, dt = dx U_lu/U_pu, nu_lu = nu dt/dx^2, tau = 3 nu_lu + 1/2, round trips."""
    u = UnitConversion(dim=2, characteristic_length_pu=0.1, characteristic_length_lu=20,
                       characteristic_velocity_pu=1.0, characteristic_velocity_lu=0.05,
                       viscosity_pu=1e-3, density_pu=1.2)
    assert u.dx_pu == pytest.approx(0.005)
    assert u.dt_pu == pytest.approx(0.005 * 0.05)
    assert u.viscosity_lu == pytest.approx(1e-3 * u.dt_pu / u.dx_pu**2)
    assert u.tau == pytest.approx(3 * u.viscosity_lu + 0.5)
    assert u.reynolds == pytest.approx(100.0)
    assert u.mach_lu == pytest.approx(0.05 * np.sqrt(3))
    assert u.velocity_to_pu(u.velocity_to_lu(0.7)) == pytest.approx(0.7)
    assert u.length_to_lu(0.1) == pytest.approx(20)
    assert u.time_to_lu(u.dt_pu * 7) == pytest.approx(7)
    assert u.force_to_lu(u.force_to_pu(0.3)) == pytest.approx(0.3)
    # 2D force per unit depth: mass unit rho dx^2, so F_pu = F_lu rho dx^3 / dt^2
    assert u.force_to_pu(1.0) == pytest.approx(1.2 * u.dx_pu**3 / u.dt_pu**2)
    assert u.torque_to_pu(1.0) == pytest.approx(1.2 * u.dx_pu**4 / u.dt_pu**2)
    assert u.density_to_pu(1.01) == pytest.approx(1.212)
    with pytest.raises(ValueError, match="Mach"):
        UnitConversion(2, 0.1, 20, 1.0, 0.2, 1e-3)
    with pytest.raises(ValueError, match="viscosity_pu"):
        UnitConversion(2, 0.1, 20, 1.0, 0.05, -1e-3)
    with pytest.raises(ValueError, match="dim"):
        UnitConversion(4, 0.1, 20, 1.0, 0.05, 1e-3)


def test_solver_input_validation():
    with pytest.raises(ValueError, match="tau"):
        LBM("D2Q9", (8, 8), tau=0.5)
    with pytest.raises(ValueError, match="lattice"):
        LBM("D2Q5", (8, 8))
    with pytest.raises(ValueError, match="collision"):
        LBM("D2Q9", (8, 8), collision="mrt")
    with pytest.raises(ValueError, match="device"):
        LBM("D2Q9", (8, 8), device="tpu")
    with pytest.raises(ValueError, match="shape"):
        LBM("D3Q19", (8, 8))
    sim = LBM("D2Q9", (8, 6), device="numpy")
    with pytest.raises(ValueError, match="face"):
        sim.set_face("z0", "wall")
    with pytest.raises(ValueError, match="kind"):
        sim.set_face("x0", "slip")
    with pytest.raises(ValueError, match="Mach"):
        sim.set_face("x0", "velocity", velocity=(0.2, 0.0))
    with pytest.raises(ValueError, match="velocity"):
        sim.set_face("x0", "velocity", velocity=np.zeros((2, 5)))
    with pytest.raises(ValueError, match="rho"):
        sim.initialize(rho=np.ones((6, 8)))
    with pytest.raises(ValueError, match="mask"):
        sim.set_solid(np.zeros((8, 5), bool))
    with pytest.raises(ValueError, match="force"):
        sim.force = np.zeros((2, 6, 8))
    sim.set_face("x0", "wall")
    with pytest.raises(ValueError, match="periodic"):
        sim.step()


def test_divergence_guard_raises_with_step():
    """A NaN or a negative density is reported at the next guard step, never returned silently."""
    sim = LBM("D2Q9", (8, 6), guard_every=4, dtype=np.float64)
    sim.step(3)
    sim.f[:, 2, 3] = np.nan
    with pytest.raises(SimulationDiverged) as info:
        sim.step(5)
    assert info.value.step == 4
    sim = LBM("D2Q9", (8, 6), guard_every=1, dtype=np.float64)
    sim.f[:, 0:3, 0:3] = -0.2  # the node (1, 1) pulls only negative populations
    with pytest.raises(SimulationDiverged):
        sim.step(1)


def test_initialize_and_macroscopic_round_trip():
    rng = np.random.default_rng(0)
    for lattice, shape in (("D2Q9", (7, 5)), ("D3Q19", (4, 5, 3))):
        d = len(shape)
        rho = 1 + 0.05 * rng.random(shape)
        u = 0.03 * rng.uniform(-1, 1, (d,) + shape)
        sim = LBM(lattice, shape, dtype=np.float64)
        sim.initialize(rho, u)
        rho2, u2 = sim.macroscopic()
        np.testing.assert_allclose(rho2, rho, rtol=1e-13)
        np.testing.assert_allclose(u2, u, atol=1e-13)


def test_mass_conserved_in_closed_box_with_moving_lid_and_solid():
    """Bounce-back walls, a moving lid and an obstacle: total mass is exactly constant."""
    sim = LBM("D2Q9", (16, 12), tau=0.7, collision="trt", dtype=np.float64)
    for face in ("x0", "x1", "y0"):
        sim.set_face(face, "wall")
    sim.set_face("y1", "wall", velocity=(0.05, 0.0))
    mask = np.zeros((16, 12), bool)
    mask[6:9, 4:7] = True
    sim.set_solid(mask)
    fluid = ~mask
    m0 = sim.f[:, fluid].sum()
    sim.step(200)
    assert abs(sim.f[:, fluid].sum() - m0) < 1e-11 * m0


def test_guo_force_adds_exact_momentum():
    """Periodic box, uniform force density F: each step adds exactly F per node (Guo et al. 2002)."""
    shape = (8, 6)
    force = np.array([1e-4, -2e-4])
    sim = LBM("D2Q9", shape, tau=0.8, dtype=np.float64)
    sim.force = force
    sim.step(3)
    rho, u = sim.macroscopic()
    p3 = (rho * u).sum(axis=(1, 2))
    sim.step(5)
    rho, u = sim.macroscopic()
    p8 = (rho * u).sum(axis=(1, 2))
    np.testing.assert_allclose(p8 - p3, 5 * force * np.prod(shape), rtol=1e-10)


def test_momentum_exchange_equals_fluid_momentum_loss_for_resting_body():
    """Periodic box, resting obstacle, moving fluid, no force: the momentum the fluid loses in a
    step equals the momentum-exchange force on the body (momentum is conserved exactly)."""
    shape = (12, 10)
    sim = LBM("D2Q9", shape, tau=0.6, dtype=np.float64)
    sim.initialize(1.0, (0.05, 0.01))
    mask = np.zeros(shape, bool)
    mask[5:8, 4:6] = True
    sim.set_solid(mask)
    c = get_lattice("D2Q9").c.astype(float)
    sim.step(20)
    before = np.einsum("qa,qn->a", c, sim.f[:, ~mask])
    sim.step(1)
    after = np.einsum("qa,qn->a", c, sim.f[:, ~mask])
    force, torque = sim.momentum_exchange(mask, (6.0, 4.5))
    assert np.abs(force).max() > 1e-4
    np.testing.assert_allclose(before - after, force, rtol=1e-10)
    assert isinstance(torque, float)
    # region-restricted evaluation gives the same result
    f2, t2 = sim.momentum_exchange(mask[4:9, 3:7], (6.0, 4.5), region=(slice(4, 9), slice(3, 7)))
    np.testing.assert_allclose(f2, force, rtol=1e-14)
    assert t2 == pytest.approx(torque, rel=1e-14)


def test_refill_rule_for_uncovered_nodes():
    """A node a moving solid uncovers gets feq(mean density of its fluid neighbours, u_solid)."""
    shape = (6, 5)
    sim = LBM("D2Q9", shape, dtype=np.float64)
    rho = np.full(shape, 1.0)
    rho[1:4, 1:4] = 1.02
    sim.initialize(rho)
    mask = np.zeros(shape, bool)
    mask[2, 2] = True
    wall_u = np.zeros((2,) + shape)
    wall_u[:, 2, 2] = (0.04, -0.02)
    sim.set_solid(mask, wall_u)
    sim.set_solid(np.zeros(shape, bool))
    expected_rho = np.mean([rho[2 + dx, 2 + dy] for dx, dy in itertools.product((-1, 0, 1), repeat=2)
                            if (dx, dy) != (0, 0)])
    feq = equilibrium(np.array([[[[expected_rho]]]]), np.array([[[[[0.04]]], [[[0.0]]],
                                                                  [[[-0.02]]]]]),
                      get_lattice("D2Q9").c3, get_lattice("D2Q9").w)
    np.testing.assert_allclose(sim.f[:, 2, 2], feq.ravel(), rtol=1e-14)
    assert not sim.solid.any()


def test_region_update_equals_full_mask_update():
    shape = (20, 16)
    yy, xx = np.meshgrid(np.arange(16), np.arange(20))
    mask = (xx - 9.3) ** 2 + (yy - 7.6) ** 2 < 9
    full = LBM("D2Q9", shape, dtype=np.float64)
    part = LBM("D2Q9", shape, dtype=np.float64)
    full.set_solid(mask)
    part.set_solid(mask[4:15, 3:13], region=(slice(4, 15), slice(3, 13)))
    np.testing.assert_array_equal(full._ntype, part._ntype)
    np.testing.assert_array_equal(full._rowflag, part._rowflag)
    full.step(5)
    part.step(5)
    np.testing.assert_array_equal(full.f, part.f)


def test_impose_velocity_sets_masked_nodes():
    shape = (10, 8)
    sim = LBM("D2Q9", shape, dtype=np.float64)
    mask = np.zeros(shape, bool)
    mask[4:6, 0:2] = True
    sim.impose_velocity(mask, (0.0, 0.05))
    sim.step(3)
    _, u = sim.macroscopic()
    np.testing.assert_allclose(u[:, mask], np.array([[0.0], [0.05]]) * np.ones((1, 4)),
                               atol=1e-14)
    sim.impose_velocity(None)
    sim.step(1)
    _, u = sim.macroscopic()
    assert np.abs(u[1, mask] - 0.05).max() > 1e-4


def test_state_dict_round_trip_and_counters():
    sim = LBM("D2Q9", (8, 6), dtype=np.float64, batch=2)
    sim.initialize(1.0, (0.02, 0.0))
    sim.set_face("y0", "wall")
    sim.set_face("y1", "wall")
    state = sim.state_dict()
    sim.step(4)
    f4 = sim.f.copy()
    assert sim.f.shape == (2, 9, 8, 6)
    assert sim.time_step == 4 and sim.node_updates == 4 * 2 * 48
    rho, u = sim.macroscopic()
    assert rho.shape == (2, 8, 6) and u.shape == (2, 2, 8, 6)
    sim.load_state_dict(state)
    sim.step(4)
    np.testing.assert_array_equal(sim.f, f4)


@pytest.mark.parametrize("name,shape", [("D2Q9", (256, 512)), ("D3Q19", (32, 32, 32)),
                                        ("D2Q9", (5, 7))])
def test_population_buffers_have_skewed_line_aligned_planes(name, shape):
    """The CPU solver's two population buffers: each plane C-contiguous and line-aligned, plane
    stride PLANE_SKEW_LINES lines modulo 4 KiB, the second buffer BUFFER_SKEW_LINES lines after
    the first modulo 4 KiB (mlprl.lbm.stack.population_zeros), whatever the grid; the user's
    ``f`` is a view of the buffer, not a copy."""
    from mlprl.lbm.stack import BUFFER_SKEW_LINES, LINE_BYTES, PLANE_SKEW_LINES

    sim = LBM(name, shape, tau=0.8, dtype=np.float32, device="cpu")
    f, g = sim._f, sim._g
    item = f.itemsize
    assert f.strides[-1] == item and g.strides[-1] == item
    assert f.strides[1] % 4096 == PLANE_SKEW_LINES * LINE_BYTES
    assert f.strides[1] >= int(np.prod(f.shape[2:])) * item
    for buf, index in ((f, 0), (g, 1)):
        assert buf.ctypes.data % 4096 == index * BUFFER_SKEW_LINES * LINE_BYTES
        plane = buf[0, 1]
        assert plane.flags.c_contiguous and plane.ctypes.data % LINE_BYTES == 0
    sim.initialize(rho=np.full(shape, 1.01), u=np.zeros((len(shape),) + shape))
    view = sim.f
    assert np.shares_memory(view, sim._f)
    np.testing.assert_array_equal(view.reshape(-1), sim._f.copy().reshape(-1))
