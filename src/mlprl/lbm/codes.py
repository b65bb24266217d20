"""Integer codes and the packed parameter vector shared by the NumPy, CPU and CUDA back ends.

Face kinds double as priorities: when a link leaves the domain through two non-periodic faces at
once (a corner), the face with the smaller code decides (wall > velocity > pressure > outflow;
on a tie, the lower axis x < y < z).
"""

from __future__ import annotations

import math

import numpy as np

# face kinds (index order of faces: x0 x1 y0 y1 z0 z1 in the solver's 3-D view)
PERIODIC, WALL, VELOCITY, PRESSURE, OUTFLOW = 0, 1, 2, 3, 4
FACE_KINDS = {"periodic": PERIODIC, "wall": WALL, "velocity": VELOCITY, "pressure": PRESSURE,
              "outflow": OUTFLOW}

# node types
FLUID, NEAR, SOLID, UNCOVERED = 0, 1, 2, 3

# row flags (``rowflag[b, x, y]``, from ``kernels_cpu.refresh_flags``): the row's vector path
# updates every node (FLUID nodes, and inner NEAR nodes whose links only cross outflow faces
# across x or y); a node that needs the CPU step's special-node pass only at the row's two end
# nodes (``z = 0``, ``nz - 1``: e.g. every row ending on a non-periodic z face); such a node
# inside the row (the span ``rowspan[b, x, y]``). Every row keeps the vector / streaming path.
ROW_PLAIN, ROW_ENDS, ROW_INNER = 0, 1, 2

# collision models
BGK, TRT, RBGK_SMAGORINSKY = 0, 1, 2
COLLISIONS = {"bgk": BGK, "trt": TRT, "rbgk_smagorinsky": RBGK_SMAGORINSKY}

# positions in the parameter vector
P_OMEGA, P_OMEGA_MINUS, P_TAU, P_SMAG, P_ONE, P_K3, P_K45, P_K15, P_K9, P_K6, P_HALF, P_TWO, \
    P_CS2, P_ZERO, P_D3 = range(15)
N_PARAMS = 15

#: TRT "magic" parameter Lambda = (tau+ - 1/2)(tau- - 1/2); 1/4 places half-way walls exactly
#: mid-link for Poiseuille flow (Ginzburg, Verhaeghe & d'Humieres 2008).
TRT_MAGIC = 0.25


def make_params(dtype, tau: float, smagorinsky_constant: float, dim: int) -> np.ndarray:
    """Pack relaxation parameters and numeric constants in the storage dtype."""
    tau_minus = TRT_MAGIC / (tau - 0.5) + 0.5
    values = np.zeros(N_PARAMS, dtype=np.float64)
    values[P_OMEGA] = 1.0 / tau
    values[P_OMEGA_MINUS] = 1.0 / tau_minus
    values[P_TAU] = tau
    values[P_SMAG] = 18.0 * math.sqrt(2.0) * smagorinsky_constant**2
    values[P_ONE] = 1.0
    values[P_K3] = 3.0
    values[P_K45] = 4.5
    values[P_K15] = 1.5
    values[P_K9] = 9.0
    values[P_K6] = 6.0
    values[P_HALF] = 0.5
    values[P_TWO] = 2.0
    values[P_CS2] = 1.0 / 3.0
    values[P_ZERO] = 0.0
    values[P_D3] = 1.0 if dim == 3 else 0.0
    return values.astype(dtype)
