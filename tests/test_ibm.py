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
