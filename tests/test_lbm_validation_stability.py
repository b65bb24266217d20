"""High-Reynolds-number robustness: the stable collision survives where BGK diverges.

Doubly periodic thin shear layer (Minion & Brown, J. Comput. Phys. 138 (1997) 734; kappa = 80,
delta = 0.05) on 256 x 256 cells, u0 = 0.1, Re = u0 L / nu = 1e5 (tau = 0.500768), float32 on
the numba CPU kernel. Such an under-resolved run is the textbook case where BGK goes unstable
(Coreixas, Chopard & Latt, Phys. Rev. E 100 (2019) 033305), while regularised BGK with a
Smagorinsky eddy viscosity (Latt & Chopard 2006; Hou et al. 1996) stays bounded.
"""

from __future__ import annotations

import numpy as np
import pytest

from mlprl.lbm import LBM, SimulationDiverged
from validation_utils import double_shear_layer

N = 256
U0_LU = 0.1
REYNOLDS = 1e5
TAU = 0.5 + 3.0 * U0_LU * N / REYNOLDS
STEPS = 5120  # two convective times L / u0


def _shear_layer(collision: str) -> LBM:
    sim = LBM(lattice="D2Q9", shape=(N, N), tau=TAU, collision=collision, device="cpu",
              guard_every=100)
    sim.initialize(rho=1.0, u=double_shear_layer(N, U0_LU))
    return sim


def test_stable_collision_survives_high_reynolds_shear_layer():
    """rbgk_smagorinsky: 5120 steps stay finite, kinetic energy does not grow (no energy source
    in decaying 2D flow; 1 % allowance for the acoustic exchange of a weakly compressible
    scheme) and the speed stays below 1.5 u0 (a bounded, not an exploding, flow)."""
    sim = _shear_layer("rbgk_smagorinsky")
    _, u_start = sim.macroscopic()
    energy_0 = float(np.sum(u_start.astype(np.float64) ** 2))
    sim.step(STEPS)
    rho, u = sim.macroscopic()
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(rho))
    energy_end = float(np.sum(u.astype(np.float64) ** 2))
    assert energy_end < 1.01 * energy_0
    assert np.max(np.hypot(u[0], u[1])) < 1.5 * U0_LU


def test_bgk_diverges_and_raises():
    """BGK at the same tau must fail loudly: SimulationDiverged with the step number, within the
    same 5120 steps (never a silent NaN)."""
    sim = _shear_layer("bgk")
    with pytest.raises(SimulationDiverged) as info:
        sim.step(STEPS)
    assert 0 < info.value.step <= STEPS
