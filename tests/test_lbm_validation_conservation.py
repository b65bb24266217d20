"""Exact mass conservation in a closed box, for every collision model, lattice and CPU device.

Collision conserves mass per node and streaming with half-way bounce-back only moves
populations, so the total mass of the fluid nodes is an invariant of the discrete scheme; in
float64 it may only drift by accumulated round-off. Tolerance 1e-12 relative: each step adds
round-off of order 1e-16 per node, a random walk over a few hundred nodes and steps stays
below 1e-13.
"""

from __future__ import annotations

import numpy as np
import pytest

from mlprl.lbm import LBM

COLLISIONS = ["bgk", "trt", "rbgk_smagorinsky"]
CASES = [("D2Q9", (24, 20), 300), ("D3Q19", (12, 10, 8), 100)]


def _smooth_field(shape: tuple[int, ...], amplitude: float, seed: int) -> np.ndarray:
    """A smooth random field: a few low Fourier modes with random phases."""
    rng = np.random.default_rng(seed)
    grids = np.meshgrid(*[np.arange(s) / s for s in shape], indexing="ij")
    field = np.zeros(shape)
    for _ in range(4):
        k = rng.integers(1, 3, size=len(shape))
        phase = sum(2 * np.pi * ki * g for ki, g in zip(k, grids, strict=True))
        field += np.sin(phase + rng.uniform(0, 2 * np.pi))
    return amplitude * field / 4.0


@pytest.mark.parametrize("device", ["numpy", "cpu"])
@pytest.mark.parametrize("collision", COLLISIONS)
@pytest.mark.parametrize("lattice,shape,steps", CASES)
def test_closed_box_conserves_mass(lattice, shape, steps, collision, device):
    """Walls on every face plus a solid block inside; a swirling, compressed initial state.

    tau = 0.51 so that the Smagorinsky model is active (its eddy viscosity changes tau per node,
    which must not break conservation). Asserts |M(t) - M(0)| / M(0) < 1e-12.
    """
    d = len(shape)
    u = np.stack([_smooth_field(shape, 0.05, seed=i) for i in range(d)])
    rho = 1.0 + _smooth_field(shape, 0.01, seed=10)
    solid = np.zeros(shape, dtype=bool)
    block = tuple(slice(s // 3, s // 3 + 3) for s in shape)
    solid[block] = True
    u[:, solid] = 0.0
    sim = LBM(lattice=lattice, shape=shape, tau=0.51, collision=collision, dtype=np.float64,
              device=device)
    for axis in "xyz"[:d]:
        sim.set_face(f"{axis}0", "wall")
        sim.set_face(f"{axis}1", "wall")
    sim.set_solid(solid)
    sim.initialize(rho=rho, u=u)
    mass_0 = float(np.sum(sim.macroscopic()[0][~solid]))
    sim.step(steps)
    rho_t, u_t = sim.macroscopic()
    mass_t = float(np.sum(rho_t[~solid]))
    assert np.all(np.isfinite(u_t))
    assert abs(mass_t - mass_0) / mass_0 < 1e-12
    # the flow really moved: the test is not passing on a frozen state
    assert np.max(np.abs(u_t[:, ~solid])) > 1e-3
