"""Immersed-boundary kernels: partition of unity, moments, adjointness, momentum balance.

Reference: Peskin (2002), "The immersed boundary method", Acta Numerica 11, section 6 (the
discrete conditions every IB kernel is built to satisfy); Uhlmann (2005), J. Comput. Phys. 209
(direct forcing). All identities are exact algebra, so the tolerances are float64 round-off
(1e-12 relative).
"""

import numpy as np
import pytest

from mlprl.lbm.ibm import (
    DirectForcing,
    DirectForcingConfig,
    delta_1d,
    interpolate,
    kernel_half_width,
    spread,
)

KERNELS = ["peskin4", "peskin3"]


@pytest.mark.parametrize("kernel", KERNELS)
def test_partition_of_unity_and_first_moment(kernel):
    """sum_i phi(x - i) = 1 and sum_i (x - i) phi(x - i) = 0 for any x (Peskin 2002, eqs 6.5, 6.6);
    tolerance 1e-13 (round-off of a few square roots)."""
    x = np.random.default_rng(0).uniform(-0.5, 0.5, 200)
    nodes = np.arange(-4, 5)
    r = x[:, None] - nodes[None, :]
    w = delta_1d(r, kernel)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-13)
    np.testing.assert_allclose((r * w).sum(axis=1), 0.0, atol=1e-13)
    assert np.all(w[np.abs(r) >= kernel_half_width(kernel)] == 0.0)


def test_peskin4_sum_of_squares():
    """The 4-point kernel satisfies sum_i phi(x - i)^2 = 3/8 exactly (Peskin 2002, eq 6.8)."""
    x = np.linspace(0.0, 1.0, 37)
    r = x[:, None] - np.arange(-3, 4)[None, :]
    np.testing.assert_allclose((delta_1d(r, "peskin4") ** 2).sum(axis=1), 3 / 8, atol=1e-13)


@pytest.mark.parametrize("kernel", KERNELS)
def test_interpolation_reproduces_linear_fields(kernel):
    """Both moment conditions make interpolation exact for linear fields (round-off, 1e-12)."""
    shape = (12, 10, 9)
    grid = np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij")
    field = np.stack([0.3 + 0.1 * grid[0], -0.2 * grid[1] + 0.05 * grid[2], grid[2]])
    pos = np.random.default_rng(1).uniform([2.5, 2.5, 2.5], [8.5, 6.5, 5.5], (50, 3))
    u = interpolate(field, pos, kernel)
    expected = np.stack(
        [0.3 + 0.1 * pos[:, 0], -0.2 * pos[:, 1] + 0.05 * pos[:, 2], pos[:, 2]], axis=1
    )
    np.testing.assert_allclose(u, expected, atol=1e-12)


@pytest.mark.parametrize("kernel", KERNELS)
def test_spread_interpolate_adjoint_and_total(kernel):
    """<spread(F), u>_grid = <F, interp(u)>_markers and sum spread = sum dV F (round-off)."""
    rng = np.random.default_rng(2)
    shape = (11, 12, 10)
    pos = rng.uniform(2.0, 7.0, (40, 3))
    values = rng.normal(size=(40, 3))
    vol = rng.uniform(0.5, 1.5, 40)
    field = spread(values, pos, np.zeros((3, *shape)), vol, kernel)
    u = rng.normal(size=(3, *shape))
    lhs = float(np.sum(field * u))
    rhs = float(np.sum(vol[:, None] * values * interpolate(u, pos, kernel)))
    assert lhs == pytest.approx(rhs, rel=1e-12)
    np.testing.assert_allclose(field.sum(axis=(1, 2, 3)), (vol[:, None] * values).sum(0), rtol=1e-12)


def test_positions_outside_support_raise():
    with pytest.raises(ValueError, match="pos_lu"):
        interpolate(np.zeros((3, 8, 8, 8)), np.array([[1.0, 4.0, 4.0]]))
    with pytest.raises(ValueError, match="kernel"):
        delta_1d(np.zeros(3), "hat")
    with pytest.raises(ValueError, match="iterations"):
        DirectForcingConfig(iterations=0)


@pytest.mark.parametrize("iterations", [1, 3])
def test_direct_forcing_momentum_balance_and_no_slip(iterations):
    """Spread force field sums to the marker forces (round-off). For a single isolated marker the
    forced velocity u* + F/(2 rho) interpolated back matches the target within the kernel's
    self-overlap: one pass leaves a factor (1 - 27/512 dV) of the slip for peskin4 (sum phi^2 = 3/8
    per axis), more passes shrink it geometrically."""
    shape = (10, 10, 10)
    u_star = np.zeros((3, *shape))
    pos = np.array([[4.3, 5.1, 4.7]])
    vel = np.array([[0.01, -0.02, 0.0]])
    vol = np.array([1.0])
    ib = DirectForcing(DirectForcingConfig(iterations=iterations))
    field, marker_force = ib.compute(
        interpolate(u_star, pos), np.ones(1), pos, vel, vol, np.zeros((3, *shape))
    )
    np.testing.assert_allclose(field.sum(axis=(1, 2, 3)), marker_force.sum(0), rtol=1e-12)
    u_forced = u_star + field / 2.0
    slip = vel - interpolate(u_forced, pos)
    overlap = (3 / 8) ** 3
    expected = vel * (1 - overlap) ** iterations
    np.testing.assert_allclose(slip, expected, atol=1e-14)


def test_streamed_moments_from_shared_node_moments_are_bit_identical():
    """Markers of one body share their supports, so ``streamed_moments_at_markers`` computes the
    node moments once over the box holding every support when that box is smaller than the
    supports together, and per support node otherwise (``_streamed_moments``, the reference
    form). Both sum the same values in the same order: equal to the last bit, periodic and
    clamped, float64 and float32 populations, markers at the grid's edge included."""
    from mlprl.lbm import ibm

    rng = np.random.default_rng(7)
    c = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                  [1, 1, 0], [-1, -1, 0], [1, 0, 1], [-1, 0, -1], [0, 1, 1], [0, -1, -1],
                  [1, -1, 0], [-1, 1, 0], [1, 0, -1], [-1, 0, 1], [0, 1, -1], [0, -1, 1]])
    shape = (12, 9, 10)
    pos = np.concatenate([rng.uniform(2.0, 6.0, (200, 3)), [[2.0, 2.0, 2.0], [9.0, 6.0, 7.0]]])
    for dtype in (np.float64, np.float32):
        f = rng.uniform(0.02, 0.08, (19, *shape)).astype(dtype)
        for periodic in (True, False):
            rho, u = ibm.streamed_moments_at_markers(f, c, pos, periodic=periodic)
            rho_ref, u_ref = np.empty(len(pos)), np.empty((len(pos), 3))
            ibm._streamed_moments(f, c.astype(np.int64), pos, ibm._kernel_id("peskin4"),
                                  periodic, rho_ref, u_ref)
            np.testing.assert_array_equal(rho, rho_ref)
            np.testing.assert_array_equal(u, u_ref)
    # two markers far apart: the box is larger than their supports, the per-node path is used
    far = np.array([[2.5, 2.5, 2.5], [8.5, 5.5, 6.5]])
    rho, u = ibm.streamed_moments_at_markers(f, c, far)
    assert rho.shape == (2,) and np.isfinite(u).all()


def test_streamed_moments_match_streaming_then_moments():
    """Moments of upwind-gathered populations equal the moments of an explicitly streamed
    (periodic np.roll) copy, interpolated: exact algebra, round-off tolerance 1e-12."""
    from mlprl.lbm.ibm import streamed_moments_at_markers

    rng = np.random.default_rng(3)
    c = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                  [1, 1, 0], [-1, -1, 0], [1, 0, 1], [-1, 0, -1], [0, 1, 1], [0, -1, -1],
                  [1, -1, 0], [-1, 1, 0], [1, 0, -1], [-1, 0, 1], [0, 1, -1], [0, -1, 1]])
    shape = (9, 8, 10)
    f = rng.uniform(0.02, 0.08, (19, *shape))
    streamed = np.stack([np.roll(f[i], tuple(c[i]), axis=(0, 1, 2)) for i in range(19)])
    rho = streamed.sum(0)
    u = np.einsum("qd,qxyz->dxyz", c.astype(float), streamed) / rho
    pos = rng.uniform(2.0, 5.0, (20, 3))
    rho_m, u_m = streamed_moments_at_markers(f, c, pos, periodic=True)
    np.testing.assert_allclose(rho_m, interpolate(rho[None], pos)[:, 0], rtol=1e-12)
    np.testing.assert_allclose(u_m, interpolate(u, pos), rtol=1e-12, atol=1e-14)


# --- validation: Stokes drag of a periodic array of spheres -------------------------------------


def _sangani_acrivos_k(chi: float) -> float:
    """Dimensionless drag ``K = F / (6 pi mu a U)`` of a simple cubic array of spheres, ``chi =
    phi^(1/3)`` (Sangani & Acrivos 1982, Int. J. Multiphase Flow 8, eq. 4.9; the first terms are
    Hasimoto's 1959 result)."""
    inv = 1 - 1.7601 * chi + chi**3 - 1.5593 * chi**6 + 3.9799 * chi**8 - 3.0734 * chi**10
    return 1.0 / inv


def _sphere_array_effective_radius(radius, retraction, n_box=16, tau=1.0, steps=300, g=2e-7):
    """Effective hydrodynamic radius (lattice units) of an IB sphere in a periodic D3Q19 box.

    A fixed sphere (direct forcing to zero velocity, markers on the sphere of radius
    ``radius - retraction``, about one per cell of area, ``dV`` = area x one cell) in a periodic
    box driven by a uniform body force ``g``; the fluid starts at the Stokes estimate of the mean
    velocity, so the ratio of drag to mean velocity ``U`` converges in a few viscous times. The
    radius ``a`` that gives the measured drag ``F = 6 pi nu a U K(phi(a))`` is returned.
    """
    from scipy.optimize import brentq

    from mlprl.lbm import LBM, get_lattice
    from mlprl.lbm.ibm import streamed_moments_at_markers

    nu = (tau - 0.5) / 3.0
    n = n_box

    def drag(a, u_mean):
        return 6 * np.pi * nu * a * u_mean * _sangani_acrivos_k((4 / 3 * np.pi * a**3 / n**3) ** (1 / 3))

    u0 = g * n**3 / drag(radius + 0.5, 1.0)
    sim = LBM("D3Q19", (n, n, n), tau=tau, collision="bgk", dtype=np.float64, device="cpu")
    sim.initialize(rho=1.0, u=np.array([u0, 0.0, 0.0]))
    r_m = radius - retraction
    count = int(round(4 * np.pi * r_m**2))
    i = np.arange(count) + 0.5
    polar, azimuth = np.arccos(1 - 2 * i / count), np.pi * (1 + 5**0.5) * i
    unit = np.stack(
        [np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1
    )
    pos = n / 2 + 0.25 + r_m * unit  # off the node grid
    vol = np.full(count, 4 * np.pi * r_m**2 / count)
    c = np.ascontiguousarray(get_lattice("D3Q19").c, dtype=np.int64)
    ib = DirectForcing()
    field = np.zeros((3, n, n, n))
    zero = np.zeros((count, 3))
    for _ in range(steps):
        rho_m, u_m = streamed_moments_at_markers(sim.f, c, pos, "peskin4", periodic=True)
        field, marker_force = ib.compute(u_m, rho_m, pos, zero, vol, field)
        field[0] += g
        sim.force = field
        sim.step(1)
    u_mean = float(sim.macroscopic()[1][0].mean())
    force = float(-marker_force[:, 0].sum())
    return brentq(lambda a: drag(a, u_mean) - force, 0.5, n / 3)


def test_sphere_array_drag_with_and_without_retraction():
    """Stokes drag of a periodic sphere array (Sangani & Acrivos 1982) with the 4-point kernel.

    Reference: ``F = 6 pi mu a U K(phi)`` for a simple cubic array (``K`` above; 2.0 here: box
    16 cells, radius 3, tau = 1; Re = 2 a U / nu = 2e-3, so inertia is below 0.1 %). A
    direct-forcing body acts thicker than its markers (Breugem 2012, J. Comput. Phys. 231, 4469,
    section 2.3: about 0.3 cells for a 3-point kernel with multi-direct forcing). Measured here:
    with markers on the surface the effective radius is 0.5 cells larger (3.505; drag 37 % above
    the reference); markers retracted inward by 0.5 cells recover the geometric radius (3.015,
    drag +0.9 %). The same radii come out in a 20-cell box (3.504, 3.004) and in a 32-cell box
    with radius 4 (excess +0.50, +0.02), so the box's own error is small. Tolerances: with
    retraction the effective radius within 0.15 cells of the geometric one (drag within 10 %; the
    residuals are the kernel's dependence on the position in the cell, < 0.05 cells, and the
    300-step convergence, 0.017 cells against 1200 steps); without retraction the excess must lie
    in [0.3, 0.8] cells (the thickening that the fish levels' ``marker_retraction_cells``
    removes; it grows at lower viscosity, 0.7 cells at tau = 0.6, docs/fish.md).
    """
    radius = 3.0
    plain = _sphere_array_effective_radius(radius, 0.0)
    retracted = _sphere_array_effective_radius(radius, 0.5)
    print(f"effective radius: plain {plain:.3f}, retracted {retracted:.3f} (geometric {radius})")
    assert 0.3 <= plain - radius <= 0.8
    assert abs(retracted - radius) <= 0.15
