"""Momentum-exchange torque on a rotating disc: moving-wall bounce-back + momentum exchange.

The disc is a fixed circular solid mask whose nodes carry the rigid-rotation velocity
omega x (x - centre) (moving-wall bounce-back on every link). Grids are centred between nodes,
so the set-up is mirror symmetric. BGK, tau = 1 (nu = 1/6), float64, numba CPU kernel.
"""

from __future__ import annotations

import numpy as np
import pytest

from mlprl.lbm import LBM
from validation_utils import couette_cylinder_torque

TAU = 1.0
NU_LU = (TAU - 0.5) / 3.0
R_INNER_LU = 12.0
R_OUTER_LU = 24.0


def _rotating_disc(n: int, radius_lu: float, omega_lu: float, outer_radius_lu: float | None):
    """Solver with a disc (r < radius) rotating at omega; solid outside outer_radius if given."""
    c = (n - 1) / 2.0
    x, y = np.meshgrid(np.arange(n) - c, np.arange(n) - c, indexing="ij")
    r = np.hypot(x, y)
    disc = r < radius_lu
    solid = disc.copy()
    outer = np.zeros_like(disc) if outer_radius_lu is None else r > outer_radius_lu
    solid |= outer
    wall_velocity = np.zeros((2, n, n))
    wall_velocity[0][disc] = -omega_lu * y[disc]
    wall_velocity[1][disc] = omega_lu * x[disc]
    sim = LBM(lattice="D2Q9", shape=(n, n), tau=TAU, collision="bgk", dtype=np.float64,
              device="cpu")
    if outer_radius_lu is None:
        for face in ("x0", "x1", "y0", "y1"):
            sim.set_face(face, "wall")
    sim.set_solid(solid, wall_velocity=wall_velocity)
    sim.initialize(rho=1.0)
    return sim, disc, outer, np.array([c, c])


def _steady_torques(omega_lu: float) -> tuple[float, float]:
    n = int(2 * R_OUTER_LU) + 6
    sim, disc, outer, centre = _rotating_disc(n, R_INNER_LU, omega_lu, R_OUTER_LU)
    sim.step(8000)  # ~9 diffusion times (R2 - R1)^2 / nu
    _, t_inner = sim.momentum_exchange(disc, centre)
    _, t_outer = sim.momentum_exchange(outer, centre)
    return float(t_inner), float(t_outer)


def test_rotating_disc_couette_torque():
    """Disc of radius 12 rotating inside a fixed concentric cylinder of radius 24 (cells).

    Reference: steady circular Couette flow, torque per unit depth on the inner cylinder
    T = -4 pi mu omega R1^2 R2^2 / (R2^2 - R1^2) (opposes the rotation). Tolerance 3 %: the
    staircase masks place each wall within a fraction of a cell of the nominal radius, and
    dT/T = (2/R1 + 2 R1/(R2^2 - R1^2)) dR1 = 0.22 per cell of radius error (measured: 0.05 %).
    Also: the fixed outer cylinder receives the opposite torque (steady angular momentum
    balance; 0.1 %, the lattice conserves angular momentum only up to discretisation error;
    measured 2e-6), and reversing omega reverses both torques exactly (mirror symmetry of the
    grid; 1e-10, round-off).
    """
    omega_lu = 0.01 / R_INNER_LU  # surface speed 0.01
    t_inner, t_outer = _steady_torques(omega_lu)
    expected = couette_cylinder_torque(NU_LU, omega_lu, R_INNER_LU, R_OUTER_LU)
    assert t_inner < 0.0
    assert t_inner == pytest.approx(expected, rel=0.03)
    assert -t_outer == pytest.approx(t_inner, rel=1e-3)
    t_inner_rev, t_outer_rev = _steady_torques(-omega_lu)
    assert t_inner_rev == pytest.approx(-t_inner, rel=1e-10)
    assert t_outer_rev == pytest.approx(-t_outer, rel=1e-10)


def test_rotating_disc_in_still_fluid_opposing_torque():
    """Disc (radius R = 12) started impulsively in still fluid inside a closed 80^2 box.

    Reference: the impulsively rotated cylinder (small-time expansion of the Laplace-transform
    solution u = omega R K1(r sqrt(s/nu)) / (s K1(R sqrt(s/nu))), Stokes' first problem plus
    the curvature term): wall stress -mu omega R (1 / sqrt(pi nu t) + 3 / (2 R)), so the torque
    per unit depth is T(t) = -2 pi mu omega R^3 (1 / sqrt(pi nu t) + 3 / (2 R)). At t = 40 and
    100 steps (Stokes layer 2.6 and 4 cells thick, far from the box walls) the measured torque
    must oppose the rotation and match T(t) within 10 % (the neglected terms are of relative
    order sqrt(nu t) / R ~ 0.2 times a small coefficient; measured 1.5 % and 3 %).
    """
    omega_lu = 0.01 / R_INNER_LU
    sim, disc, _, centre = _rotating_disc(80, R_INNER_LU, omega_lu, None)
    for t in (40, 100):
        sim.step(t - sim.time_step)
        _, torque = sim.momentum_exchange(disc, centre)
        estimate = -2 * np.pi * NU_LU * omega_lu * R_INNER_LU**3 * (
            1 / np.sqrt(np.pi * NU_LU * t) + 1.5 / R_INNER_LU)
        assert torque < 0.0
        assert torque == pytest.approx(estimate, rel=0.10)
