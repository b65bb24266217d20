"""Taylor-Green vortex decay: the viscosity the lattice actually produces, and the order of accuracy.

All runs are periodic boxes in float64 on the numba CPU kernel, initialised at equilibrium with
the analytic velocity and the matching pressure (rho = 1 + 3 p).
"""

from __future__ import annotations

import numpy as np
import pytest

from mlprl.lbm import LBM
from validation_utils import (
    fit_exponential_rate,
    mode_amplitude,
    relative_l2_error,
    taylor_green_2d,
    taylor_green_3d_initial,
)


def _decay_rate(sim: LBM, mode: np.ndarray, total_steps: int, samples: int = 20) -> float:
    """Fit the exponential decay rate of the ``mode`` amplitude over the last 80 % of the run.

    The first 20 % are skipped: equilibrium initialisation lacks the non-equilibrium part of the
    populations, which excites short acoustic transients.
    """
    chunk = total_steps // samples
    times, amps = [], []
    for i in range(samples):
        sim.step(chunk)
        if i >= samples // 5:
            _, u = sim.macroscopic()
            times.append(sim.time_step)
            amps.append(mode_amplitude(u, mode))
    return fit_exponential_rate(np.array(times), np.array(amps))


@pytest.mark.parametrize("collision", ["bgk", "trt"])
@pytest.mark.parametrize("tau", [0.56, 0.8])
def test_taylor_green_2d_recovers_viscosity(tau, collision):
    """2D Taylor-Green vortex (Taylor & Green 1937): velocity decays as exp(-2 nu k^2 t).

    64 x 64 nodes, u0 = 0.01 (the vortex is an exact nonlinear solution). The fitted nu must
    match (tau - 1/2)/3 within 0.5 %: the BGK/TRT truncation error of a shear wave is of order
    (k dx)^2 = 0.01 at this resolution with a small coefficient (measured: below 0.1 %).
    """
    n, u0 = 64, 0.01
    nu_lu = (tau - 0.5) / 3.0
    k2 = 2.0 * (2.0 * np.pi / n) ** 2
    rho, u = taylor_green_2d((n, n), u0, nu_lu, 0.0)
    mode = u / u0
    sim = LBM(lattice="D2Q9", shape=(n, n), tau=tau, collision=collision, dtype=np.float64,
              device="cpu")
    sim.initialize(rho=rho, u=u)
    steps = int(round(2.0 / (nu_lu * k2)))  # two e-foldings of the velocity
    rate = _decay_rate(sim, mode, steps)
    assert rate / k2 == pytest.approx(nu_lu, rel=0.005)


def test_taylor_green_3d_recovers_viscosity():
    """3D Taylor-Green vortex (Brachet et al., J. Fluid Mech. 130 (1983) 411) on D3Q19, 32^3.

    At Re_k = u0 / (nu k) = 0.1 the vortex decays as exp(-3 nu k^2 t) up to an O(Re_k^2) change
    of rate from the nonlinear transfer to higher modes. The fitted nu must match
    (tau - 1/2)/3 within 1.5 %: the O((k dx)^2) truncation error at 32 nodes per wavelength,
    (k dx)^2 = 0.04 (measured: +0.6 %, the same at Re_k = 0.3, so not the nonlinear term).
    """
    n, tau = 32, 0.8
    nu_lu = (tau - 0.5) / 3.0
    k = 2.0 * np.pi / n
    u0 = 0.1 * nu_lu * k
    rho, u, mode = taylor_green_3d_initial(n, u0)
    sim = LBM(lattice="D3Q19", shape=(n, n, n), tau=tau, collision="bgk", dtype=np.float64,
              device="cpu")
    sim.initialize(rho=rho, u=u)
    steps = int(round(3.0 / (nu_lu * 3 * k * k)))  # three e-foldings
    rate = _decay_rate(sim, mode, steps)
    assert rate / (3 * k * k) == pytest.approx(nu_lu, rel=0.015)


def test_taylor_green_2d_second_order_convergence():
    """Second-order convergence in space under diffusive scaling (Junk, Klar & Luo, J. Comput.
    Phys. 210 (2005) 676): dx halves, dt quarters (fixed tau, so nu_lu fixed), the lattice
    velocity halves (Ma ~ dx). Error: relative L2 velocity error against the analytic vortex
    after one e-folding time. Each halving must cut the error by a factor in [3.5, 4.5]
    (4 for exact second order; the band allows the higher-order remainder at 16 nodes).
    """
    tau = 0.8
    nu_lu = (tau - 0.5) / 3.0
    errors = []
    sizes = [16, 32, 64, 128]
    for n in sizes:
        u0 = 0.04 * 16 / n
        steps = 32 * (n // 16) ** 2  # about one e-folding, the same physical time at every level
        rho, u = taylor_green_2d((n, n), u0, nu_lu, 0.0)
        sim = LBM(lattice="D2Q9", shape=(n, n), tau=tau, collision="bgk", dtype=np.float64,
                  device="cpu")
        sim.initialize(rho=rho, u=u)
        sim.step(steps)
        _, u_num = sim.macroscopic()
        _, u_ref = taylor_green_2d((n, n), u0, nu_lu, steps)
        errors.append(relative_l2_error(u_num, u_ref))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.5) & (ratios < 4.5)), f"errors {errors}, ratios {ratios}"


def test_taylor_green_3d_second_order_convergence():
    """The same diffusive-scaling convergence study in 3D (D3Q19; 16^3, 32^3, 64^3, tau 0.8).

    Reference: the linear decay u(t) = u(0) exp(-3 nu k^2 t) of the 3D Taylor-Green vortex, which
    is exact up to the nonlinear transfer; at Re_k = u0 / (nu k) = 1e-3 (kept fixed by the
    scaling u0 ~ dx) that transfer is of relative size ~1e-6, far below the discretisation
    error (3e-3 at 64^3). Each halving of dx must cut the relative L2 error by a factor in
    [3.5, 4.5] (measured 4.0009 and 4.0001).
    """
    tau = 0.8
    nu_lu = (tau - 0.5) / 3.0
    errors = []
    for n in (16, 32, 64):
        k = 2.0 * np.pi / n
        rho, u, _ = taylor_green_3d_initial(n, 1e-3 * nu_lu * k)
        sim = LBM(lattice="D3Q19", shape=(n, n, n), tau=tau, collision="bgk", dtype=np.float64,
                  device="cpu")
        sim.initialize(rho=rho, u=u)
        steps = 22 * (n // 16) ** 2  # about one e-folding, the same physical time at every level
        sim.step(steps)
        _, u_num = sim.macroscopic()
        errors.append(relative_l2_error(u_num, u * np.exp(-3.0 * nu_lu * k * k * steps)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.5) & (ratios < 4.5)), f"errors {errors}, ratios {ratios}"
