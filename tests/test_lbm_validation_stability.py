"""High-Reynolds-number robustness: the stable collision survives where BGK diverges.

Doubly periodic thin shear layer (Minion & Brown, J. Comput. Phys. 138 (1997) 734; kappa = 80,
delta = 0.05) on 256 x 256 cells, u0 = 0.05, Re = u0 L / nu = 1e5 (tau = 0.500384), float32 on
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
U0_LU = 0.05
REYNOLDS = 1e5
TAU = 0.5 + 3.0 * U0_LU * N / REYNOLDS
CONVECTIVE_STEPS = int(N / U0_LU)  # 5120 steps = one convective time L / u0


def _shear_layer(collision: str) -> LBM:
    sim = LBM(lattice="D2Q9", shape=(N, N), tau=TAU, collision=collision, device="cpu",
              guard_every=100)
    sim.initialize(rho=1.0, u=double_shear_layer(N, U0_LU))
    return sim


def _energy(sim: LBM) -> float:
    rho, u = sim.macroscopic()
    return float(np.sum(rho.astype(np.float64) * np.sum(u.astype(np.float64) ** 2, axis=0)))


def test_stable_collision_survives_high_reynolds_shear_layer():
    """rbgk_smagorinsky, two convective times (10240 steps), sampled every 1280 steps: the state
    stays finite, the kinetic energy never grows between samples (no energy source in decaying
    2D flow; 0.1 % allowance for the acoustic exchange of a weakly compressible scheme) and the
    density stays within 1 +- 0.1 (pressure fluctuations are O(Ma^2) = 0.01 in a sound run;
    measured 0.97..1.006)."""
    sim = _shear_layer("rbgk_smagorinsky")
    energies = [_energy(sim)]
    for _ in range(8):
        sim.step(2 * CONVECTIVE_STEPS // 8)
        energies.append(_energy(sim))
        rho, u = sim.macroscopic()
        assert np.all(np.isfinite(u))
        assert 0.9 < float(rho.min()) and float(rho.max()) < 1.1
    energies = np.array(energies)
    assert np.all(energies[1:] < energies[:-1] * 1.001), f"energies {energies / energies[0]}"
    assert sim.time_step == 2 * CONVECTIVE_STEPS


def test_bgk_diverges_and_raises():
    """BGK at the same tau must fail loudly: SimulationDiverged carrying the step number, within
    the same two convective times (measured: step 2900), never a silent NaN."""
    sim = _shear_layer("bgk")
    with pytest.raises(SimulationDiverged) as info:
        sim.step(2 * CONVECTIVE_STEPS)
    assert 0 < info.value.step <= 2 * CONVECTIVE_STEPS
