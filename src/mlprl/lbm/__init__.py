"""Lattice Boltzmann fluid solver (lattice units inside, :class:`UnitConversion` at the edge).

>>> from mlprl.lbm import LBM
>>> sim = LBM("D2Q9", (64, 32), tau=0.6)
>>> sim.step(10)
"""

from ..errors import SimulationDiverged
from .lattice import LATTICE_NAMES, Lattice, get_lattice
from .solver import LBM
from .units import UnitConversion

__all__ = ["LATTICE_NAMES", "LBM", "Lattice", "SimulationDiverged", "UnitConversion", "get_lattice"]
