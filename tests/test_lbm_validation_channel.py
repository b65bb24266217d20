"""Steady channel flows with exact solutions: Poiseuille (body force) and Couette (moving wall).

Both run in float64 to a steady state (change per 1000 steps below 1e-11 of the peak speed, above
the float64 round-off floor of about 2e-13), so that the only differences from the reference are
the model's own discretisation errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from mlprl.lbm import LBM
from validation_utils import poiseuille_bgk_bounce_back

HEIGHT_LU = 20
"""Channel height in cells (walls half a cell outside the first and last node rows)."""
TAU_MAGIC_BGK = 0.5 + np.sqrt(3.0) / 4.0
"""BGK tau with (tau - 1/2)^2 = 3/16: half-way bounce-back then sits exactly half-way."""


def _run_to_steady(sim: LBM, peak_lu: float, max_steps: int = 60_000) -> np.ndarray:
    """Step ``sim`` in chunks of 1000 until the velocity field changes by < 1e-11 peak_lu."""
    _, u_old = sim.macroscopic()
    for _ in range(max_steps // 1000):
        sim.step(1000)
        _, u = sim.macroscopic()
        if np.max(np.abs(u - u_old)) < 1e-11 * peak_lu:
            return u
        u_old = u
    raise AssertionError(f"no steady state after {max_steps} steps")


def _channel_shape(lattice: str, ny: int) -> tuple[int, ...]:
    return (4, ny) if lattice == "D2Q9" else (4, ny, 3)


@pytest.mark.parametrize("lattice", ["D2Q9", "D3Q19"])
@pytest.mark.parametrize("tau", [0.8, TAU_MAGIC_BGK])
def test_poiseuille_body_force_bgk(lattice, tau):
    """Force-driven Poiseuille flow between half-way bounce-back walls, BGK + Guo forcing.

    Reference 1 (exact): the steady discrete solution is the parabola u = F/(2 nu) y (H - y)
    plus the uniform slip 2 F ((tau - 1/2)^2 - 3/16) / (3 nu) (He, Zou, Luo & Dembo, J. Stat.
    Phys. 87 (1997) 115; Ginzburg & d'Humieres, Phys. Rev. E 68 (2003) 066614). Tolerance 1e-9
    of the peak speed: float64 round-off plus the 1e-11 steady-state criterion, nothing else.
    Reference 2 (continuum): the plain parabola; tolerance 0.5 % of the peak, above the known
    wall-slip error 16 |(tau - 1/2)^2 - 3/16| / (3 H^2) = 0.13 % at tau = 0.8, H = 20.
    """
    nu_lu = (tau - 0.5) / 3.0
    peak_lu = 0.02
    force_lu = 8.0 * nu_lu * peak_lu / HEIGHT_LU**2
    shape = _channel_shape(lattice, HEIGHT_LU)
    sim = LBM(lattice=lattice, shape=shape, tau=tau, collision="bgk", dtype=np.float64,
              device="cpu")
    sim.set_face("y0", "wall")
    sim.set_face("y1", "wall")
    force = np.zeros((len(shape), *shape))
    force[0] = force_lu
    sim.force = force
    sim.initialize(rho=1.0)
    u = _run_to_steady(sim, peak_lu)

    profile = u[0].reshape(shape[0], HEIGHT_LU, -1).mean(axis=(0, 2))
    y_lu = np.arange(HEIGHT_LU) + 0.5
    exact = poiseuille_bgk_bounce_back(y_lu, HEIGHT_LU, force_lu, nu_lu, (tau - 0.5) ** 2)
    assert np.max(np.abs(profile - exact)) < 1e-9 * peak_lu
    parabola = force_lu / (2 * nu_lu) * y_lu * (HEIGHT_LU - y_lu)
    assert np.max(np.abs(profile - parabola)) < 5e-3 * peak_lu
    # no spurious cross-flow (round-off only)
    assert np.max(np.abs(u[1:])) < 1e-10 * peak_lu


@pytest.mark.parametrize("lattice", ["D2Q9", "D3Q19"])
def test_poiseuille_trt_wall_location_independent_of_viscosity(lattice):
    """TRT with a fixed magic parameter Lambda = (tau+ - 1/2)(tau- - 1/2): the steady profile
    scaled by nu / F is the same for every tau (Ginzburg, Verhaeghe & d'Humieres, Commun.
    Comput. Phys. 3 (2008) 427: the wall slip depends on Lambda only), unlike BGK where it
    grows with (tau - 1/2)^2. Asserts: the scaled profiles at tau 0.6 and 1.4 agree to 1e-9 of
    the peak (round-off), and each is the continuum parabola within 0.5 % (the Lambda-dependent
    slip is at most 16 |Lambda - 3/16| / (3 H^2) < 0.1 % for the usual 1/12 <= Lambda <= 1/4).
    """
    shape = _channel_shape(lattice, HEIGHT_LU)
    y_lu = np.arange(HEIGHT_LU) + 0.5
    scaled = []
    for tau in (0.6, 1.4):
        nu_lu = (tau - 0.5) / 3.0
        force_lu = 8.0 * nu_lu * 0.02 / HEIGHT_LU**2
        sim = LBM(lattice=lattice, shape=shape, tau=tau, collision="trt", dtype=np.float64,
                  device="cpu")
        sim.set_face("y0", "wall")
        sim.set_face("y1", "wall")
        force = np.zeros((len(shape), *shape))
        force[0] = force_lu
        sim.force = force
        sim.initialize(rho=1.0)
        u = _run_to_steady(sim, 0.02)
        profile = u[0].reshape(shape[0], HEIGHT_LU, -1).mean(axis=(0, 2))
        scaled.append(profile * nu_lu / force_lu)
    parabola = 0.5 * y_lu * (HEIGHT_LU - y_lu)
    peak = parabola.max()
    assert np.max(np.abs(scaled[0] - scaled[1])) < 1e-9 * peak
    for profile in scaled:
        assert np.max(np.abs(profile - parabola)) < 5e-3 * peak


@pytest.mark.parametrize("lattice", ["D2Q9", "D3Q19"])
@pytest.mark.parametrize("tau", [0.6, 1.2])
def test_couette_moving_wall_profile_and_shear_force(lattice, tau):
    """Plane Couette flow: fixed wall (face y0) below, a solid row moving at U above.

    Reference: the linear profile u = U y / H, which moving-wall half-way bounce-back (Ladd,
    J. Fluid Mech. 271 (1994) 285) reproduces exactly for any tau because a linear profile has
    no second derivative; tolerance 1e-9 U (float64 round-off, steady-state criterion).
    Momentum exchange on the moving wall must give the wall shear stress exactly:
    F_x = -rho nu U / H per wall node (the fluid holds the wall back) and the normal force
    F_y = +rho cs2 per wall node (the pressure); tolerance 1e-8 relative (round-off).
    """
    wall_speed_lu = 0.05
    nu_lu = (tau - 0.5) / 3.0
    shape = _channel_shape(lattice, HEIGHT_LU + 1)
    d = len(shape)
    lid = np.zeros(shape, dtype=bool)
    lid[:, HEIGHT_LU] = True
    wall_velocity = np.zeros((d, *shape))
    wall_velocity[0][lid] = wall_speed_lu
    sim = LBM(lattice=lattice, shape=shape, tau=tau, collision="bgk", dtype=np.float64,
              device="cpu")
    sim.set_face("y0", "wall")
    sim.set_face("y1", "wall")  # behind the lid row: no periodic wrap from the lid to the bottom
    sim.set_solid(lid, wall_velocity=wall_velocity)
    sim.initialize(rho=1.0)
    u = _run_to_steady(sim, wall_speed_lu)

    fluid_u = u[0][:, :HEIGHT_LU]
    y_lu = np.arange(HEIGHT_LU) + 0.5
    expected = wall_speed_lu * y_lu / HEIGHT_LU
    assert np.max(np.abs(fluid_u - expected.reshape(1, -1, *([1] * (d - 2))))) < 1e-9 * wall_speed_lu

    rho, _ = sim.macroscopic()
    rho_wall = float(np.mean(rho[:, HEIGHT_LU - 1]))
    n_wall = int(lid.sum())
    force_lu, _ = sim.momentum_exchange(lid, center_lu=np.zeros(d))
    shear_expected = -rho_wall * nu_lu * wall_speed_lu / HEIGHT_LU * n_wall
    assert force_lu[0] == pytest.approx(shear_expected, rel=1e-8)
    assert force_lu[1] == pytest.approx(rho_wall / 3.0 * n_wall, rel=1e-8)
    if d == 3:
        assert abs(force_lu[2]) < 1e-12
