"""Per-cell (scalar) LBM formulas shared by the CPU row kernels and the CUDA per-thread kernels.

Every function is ``numba.njit(inline="always")`` and works on scalars only, so that numba compiles
it for the CPU (:mod:`mlprl.lbm.kernels_cpu`) and for the CUDA target (numba-cuda compiles njit
functions called from kernels as device functions). The collision itself is emitted per lattice by
:mod:`mlprl.lbm.codegen` as unrolled cell functions of the same kind. Constants arrive as arguments
in the storage dtype so that float32 kernels do not promote to float64.

Formulas (lattice units, ``cs2 = 1/3``):

- equilibrium ``feq_i = w_i rho (1 + 3 c.u + 9/2 (c.u)^2 - 3/2 u.u)``;
- Guo forcing (Guo, Zheng & Shi 2002, Phys. Rev. E 65, 046308):
  ``S_i = (1 - omega/2) w_i (3 (c_i - u) + 9 (c_i.u) c_i) . F``, with ``u = (sum c f + F/2) / rho``;
- moving-wall bounce-back (Ladd 1994): ``f_i(x) = f*_opp(i)(x) + 6 w_i rho (c_i . u_wall)``;
- anti-bounce-back pressure outlet: ``f_i(x) = -f*_opp(i)(x) + 2 w_i rho_out (1 + 9/2 (c.u)^2 - 3/2 u.u)``;
- Smagorinsky relaxation time from the non-equilibrium stress (Hou, Sterling, Chen & Doolen 1996,
  Fields Inst. Commun. 6, 151): ``tau_eff = (tau0 + sqrt(tau0^2 + 18 sqrt(2) C^2 |Pi_neq| / rho)) / 2``.
"""

from __future__ import annotations

from numba import njit


@njit(inline="always", cache=True, error_model="numpy")
def feq_scalar(w_i, rho, cu, usq, one, k3, k45, k15):
    """Second-order equilibrium of one population."""
    return w_i * rho * (one + k3 * cu + k45 * cu * cu - k15 * usq)


@njit(inline="always", cache=True, error_model="numpy")
def moving_bounce_back(f_opp, w_i, rho, cu_wall, k6):
    """Population reflected by a wall moving at ``u_wall`` (``cu_wall = c_i . u_wall``)."""
    return f_opp + k6 * w_i * rho * cu_wall


@njit(inline="always", cache=True, error_model="numpy")
def anti_bounce_back(f_opp, w_i, rho_out, cu, usq, one, k45, k15, two):
    """Population entering through a fixed-density (pressure) face."""
    return -f_opp + two * w_i * rho_out * (one + k45 * cu * cu - k15 * usq)
