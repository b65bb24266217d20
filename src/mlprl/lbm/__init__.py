"""Lattice Boltzmann fluid solver (lattice units inside, :class:`UnitConversion` at the edge).

>>> from mlprl.lbm import LBM
>>> sim = LBM("D2Q9", (64, 32), tau=0.6)
>>> sim.step(10)

Modules (each one job; none imports this package or another in a cycle):

- ``solver``: :class:`LBM`, its state and the time loop over the back ends, moments, the guard.
- ``layout``: user arrays <-> the internal 3-D view with a batch axis; the velocity limit check.
- ``faces``: face boundary conditions and the node flags they imply.
- ``solids``: solid masks, moving bodies, momentum exchange on their links.
- ``forcing``: the body-force field; ``imposed``: imposed interior velocity.
- ``state``: ``state_dict`` / ``load_state_dict`` (the saved-state format).
- ``units``: :class:`UnitConversion` and the Mach limit; ``lattice``: velocity sets.
- ``codes``: face, node and collision codes and the packed parameter vector.
- ``cell``, ``kernels_cpu``, ``stack``: numba per-cell formulas, CPU helpers, row pointers and
  streaming stores; ``codegen`` writes ``kernels_generated`` (the fused step kernels).
- ``kernels_cuda``: the numba-cuda back end; ``reference``: the NumPy oracle.
- ``ibm``: immersed boundary method (delta kernels, interpolation, spreading, direct forcing).
"""

from ..errors import SimulationDiverged
from .lattice import LATTICE_NAMES, Lattice, get_lattice
from .solver import LBM
from .units import UnitConversion

__all__ = ["LATTICE_NAMES", "LBM", "Lattice", "SimulationDiverged", "UnitConversion", "get_lattice"]
