"""Lid-driven cavity at Re 100 and 1000 against Ghia, Ghia & Shin (1982).

Set-up (the one lbmpy 2.0 was measured on in issue 2): 128 x 128 fluid cells, lid speed 0.1 in
lattice units, nu = U N / Re, float64, run to a steady state. The cavity is a ring of solid
nodes around the fluid (half-way bounce-back, walls half a cell outside the outer fluid nodes);
the lid is the top solid row with wall velocity (U, 0) on its N nodes above the fluid.
Lid corner treatment: the two top corner solid nodes belong to the fixed side walls (velocity 0),
so the diagonal links from the two top corner fluid cells into the corners see a fixed wall and
the lid's momentum enters only through links ending on the moving row. This is lbmpy's
``create_lid_driven_cavity`` (no-slip set after the lid, so it wins at the corners). Giving the
corners the lid velocity instead moves BGK at Re 1000 from (u, v) deviations 0.0095 / 0.0171 to
0.0120 / 0.0095 (TRT: 0.0042 / 0.0113 to 0.0155 / 0.0112): the corner singularity alone is
worth about 0.01 U, which is why the bars below compare like with like.

Peer on exactly this set-up and post-processing (lbmpy 2.0 SRT, ``compressible=True``, i.e. the
same equilibrium as ours; 100k steps; measured while writing these tests): Re 100 u 0.0054,
v 0.0086; Re 1000 u 0.0095, v 0.0170 (with lbmpy's default incompressible equilibrium:
Re 1000 u 0.0086, v 0.0165). Ours, BGK: identical to the printed digits.
"""

from __future__ import annotations

import numpy as np
import pytest

from mlprl.lbm import LBM
from validation_utils import load_ghia_table, max_profile_deviation

N_CELLS = 128
U_LID_LU = 0.1
CHUNK_STEPS = 5000
MAX_STEPS = 200_000


def _cavity_solver(reynolds: float, collision: str) -> LBM:
    n = N_CELLS + 2
    solid = np.ones((n, n), dtype=bool)
    solid[1:-1, 1:-1] = False
    wall_velocity = np.zeros((2, n, n))
    wall_velocity[0, 1:-1, -1] = U_LID_LU
    nu_lu = U_LID_LU * N_CELLS / reynolds
    sim = LBM(lattice="D2Q9", shape=(n, n), tau=3.0 * nu_lu + 0.5, collision=collision,
              dtype=np.float64, device="cpu")
    sim.set_solid(solid, wall_velocity=wall_velocity)
    sim.initialize(rho=1.0)
    return sim


def _centre_lines(sim: LBM) -> tuple[np.ndarray, np.ndarray]:
    """u/U on x = 0.5 and v/U on y = 0.5, including the wall values at both ends."""
    _, u = sim.macroscopic()
    m = N_CELLS // 2  # fluid index m (array index m) and m + 1 straddle the centre line
    u_line = 0.5 * (u[0, m, 1:-1] + u[0, m + 1, 1:-1]) / U_LID_LU
    v_line = 0.5 * (u[1, 1:-1, m] + u[1, 1:-1, m + 1]) / U_LID_LU
    return np.concatenate([[0.0], u_line, [1.0]]), np.concatenate([[0.0], v_line, [0.0]])


def _run_cavity(reynolds: float, collision: str) -> tuple[float, float, int]:
    """Run to steady state; returns the largest centre-line deviations (u, v) and the steps."""
    sim = _cavity_solver(reynolds, collision)
    u_old, v_old = _centre_lines(sim)
    while True:
        sim.step(CHUNK_STEPS)
        u_line, v_line = _centre_lines(sim)
        change = max(np.max(np.abs(u_line - u_old)), np.max(np.abs(v_line - v_old)))
        if change < 1e-5:
            break
        if sim.time_step >= MAX_STEPS:
            raise AssertionError(f"not steady after {MAX_STEPS} steps (change {change:.2e})")
        u_old, v_old = u_line, v_line
    position = np.concatenate([[0.0], (np.arange(N_CELLS) + 0.5) / N_CELLS, [1.0]])
    key = f"re{int(reynolds)}"
    ghia_u, ghia_v = load_ghia_table("u"), load_ghia_table("v")
    dev_u = max_profile_deviation(position, u_line, ghia_u["y"], ghia_u[f"u_{key}"])
    dev_v = max_profile_deviation(position, v_line, ghia_v["x"], ghia_v[f"v_{key}"])
    return dev_u, dev_v, sim.time_step


LBMPY_SRT = {100: (0.0054, 0.0086), 1000: (0.0095, 0.0170)}
"""lbmpy 2.0 SRT (compressible equilibrium) on this set-up: largest (u, v) deviations."""


@pytest.mark.parametrize("reynolds", [100, 1000])
def test_cavity_matches_ghia_bgk(reynolds):
    """BGK cavity against Ghia, Ghia & Shin, J. Comput. Phys. 48 (1982) 387, Tables I and II.

    Largest deviation of u/U on the vertical and v/U on the horizontal centre line (cubic spline
    of the LBM profile evaluated at Ghia's points) must stay below 0.02 U (issue 2's bar; Ghia's
    129^2 multigrid solution is itself accurate to about 1 % of U), and no worse than lbmpy's
    SRT on the same set-up (module docstring) plus 5e-4, the spread from stopping at a slightly
    different point of the slow final approach to steady state. Steady state: centre lines
    change by < 1e-5 U over 5000 steps (about 35k steps at Re 100, 130k at Re 1000).
    """
    dev_u, dev_v, _ = _run_cavity(reynolds, "bgk")
    peer_u, peer_v = LBMPY_SRT[reynolds]
    assert dev_u < min(0.02, peer_u + 5e-4), f"u deviation {dev_u:.4f}"
    assert dev_v < min(0.02, peer_v + 5e-4), f"v deviation {dev_v:.4f}"


def test_cavity_re1000_trt_matches_ghia_and_lbmpy():
    """TRT (magic parameter of the core) at Re 1000, same set-up and reference as above.

    Bar: no worse than lbmpy 2.0's TRT as measured in issue 2 (0.008 in u, 0.012 in v), and so
    below the 0.02 bar (measured here: 0.0042 / 0.0113).
    """
    dev_u, dev_v, _ = _run_cavity(1000, "trt")
    assert dev_u < 0.008, f"u deviation {dev_u:.4f}"
    assert dev_v < 0.012, f"v deviation {dev_v:.4f}"
