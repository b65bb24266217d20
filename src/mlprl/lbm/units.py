"""Physical <-> lattice unit conversion: the only place where physical units meet lattice units.

Lattice units: node spacing 1, time step 1, reference density 1. Physical quantities end in
``_pu``, lattice quantities in ``_lu``. Given a characteristic length and velocity in both systems
plus the physical viscosity and density (as in lettuce's ``UnitConversion``):

- ``dx_pu = L_pu / L_lu`` (metres per cell), ``dt_pu = dx_pu * U_lu / U_pu`` (seconds per step),
- ``viscosity_lu = viscosity_pu * dt_pu / dx_pu**2``, ``tau = viscosity_lu / cs2 + 1/2``,
- mass unit ``rho_pu * dx_pu**dim`` (in 2D: mass per unit depth, kg/m), so forces returned by
  momentum exchange convert with ``rho_pu dx^(dim+1) / dt^2`` (2D: newtons per metre of depth) and
  torques with ``rho_pu dx^(dim+2) / dt^2`` (2D: N m per metre of depth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CS2 = 1.0 / 3.0
"""Squared lattice speed of sound (``cs = 1/sqrt(3)``)."""
MAX_MACH_LU = 0.3
"""Largest lattice Mach number accepted anywhere (compressibility error of the BGK model)."""
MAX_SPEED_LU = MAX_MACH_LU / math.sqrt(3.0)
"""Largest lattice speed ``|u|`` accepted for a velocity (``MAX_MACH_LU * cs``)."""


@dataclass(frozen=True)
class UnitConversion:
    """Conversion between physical and lattice units (see module docstring for the formulas).

    Raises ValueError on non-positive inputs, on ``tau <= 0.5`` (impossible with positive viscosity)
    and on a lattice Mach number above 0.3 (compressibility error of the BGK model).
    """

    dim: int
    """Spatial dimension, 2 or 3 (2D forces are per unit depth)."""
    characteristic_length_pu: float
    """Characteristic length in metres (e.g. a cylinder diameter)."""
    characteristic_length_lu: float
    """The same length in cells."""
    characteristic_velocity_pu: float
    """Characteristic velocity in m/s."""
    characteristic_velocity_lu: float
    """The same velocity in lattice units (cells per step); lattice Mach = this / cs."""
    viscosity_pu: float
    """Kinematic viscosity in m^2/s."""
    density_pu: float = 1.0
    """Reference density in kg/m^3, mapped to lattice density 1."""

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {self.dim!r}")
        for name in (
            "characteristic_length_pu",
            "characteristic_length_lu",
            "characteristic_velocity_pu",
            "characteristic_velocity_lu",
            "viscosity_pu",
            "density_pu",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.mach_lu > MAX_MACH_LU:
            raise ValueError(
                f"characteristic_velocity_lu gives lattice Mach {self.mach_lu:.3f}; allowed range "
                f"is Mach <= {MAX_MACH_LU} (characteristic_velocity_lu <= "
                f"{MAX_MACH_LU * math.sqrt(CS2):.4f})"
            )
        if self.tau <= 0.5:
            raise ValueError(f"derived tau {self.tau!r} must be > 0.5")

    # --- scales ---------------------------------------------------------------------------
    @property
    def dx_pu(self) -> float:
        """Cell size in metres."""
        return self.characteristic_length_pu / self.characteristic_length_lu

    @property
    def dt_pu(self) -> float:
        """Time step in seconds."""
        return self.dx_pu * self.characteristic_velocity_lu / self.characteristic_velocity_pu

    @property
    def viscosity_lu(self) -> float:
        """Kinematic viscosity in lattice units."""
        return self.viscosity_pu * self.dt_pu / self.dx_pu**2

    @property
    def tau(self) -> float:
        """BGK relaxation time ``viscosity_lu / cs2 + 1/2``."""
        return self.viscosity_lu / CS2 + 0.5

    @property
    def reynolds(self) -> float:
        """Reynolds number ``U L / nu`` (identical in both unit systems)."""
        return self.characteristic_velocity_pu * self.characteristic_length_pu / self.viscosity_pu

    @property
    def mach_lu(self) -> float:
        """Lattice Mach number ``U_lu / cs``."""
        return self.characteristic_velocity_lu / math.sqrt(CS2)

    @property
    def _mass_pu(self) -> float:
        return self.density_pu * self.dx_pu**self.dim

    # --- conversions ---------------------------------------------------------------------------
    def length_to_lu(self, length_pu):
        """Metres -> cells."""
        return length_pu / self.dx_pu

    def length_to_pu(self, length_lu):
        """Cells -> metres."""
        return length_lu * self.dx_pu

    def velocity_to_lu(self, velocity_pu):
        """m/s -> cells per step."""
        return velocity_pu * self.dt_pu / self.dx_pu

    def velocity_to_pu(self, velocity_lu):
        """Cells per step -> m/s."""
        return velocity_lu * self.dx_pu / self.dt_pu

    def time_to_lu(self, time_pu):
        """Seconds -> steps (float; round as needed)."""
        return time_pu / self.dt_pu

    def time_to_pu(self, time_lu):
        """Steps -> seconds."""
        return time_lu * self.dt_pu

    def density_to_pu(self, density_lu):
        """Lattice density (1 = reference) -> kg/m^3."""
        return density_lu * self.density_pu

    def density_to_lu(self, density_pu):
        """kg/m^3 -> lattice density."""
        return density_pu / self.density_pu

    def pressure_to_pu(self, pressure_lu):
        """Lattice pressure (e.g. ``cs2 * (rho_lu - 1)``) -> Pa (pressure relative to reference)."""
        return pressure_lu * self.density_pu * (self.dx_pu / self.dt_pu) ** 2

    def pressure_to_lu(self, pressure_pu):
        """Pa -> lattice pressure."""
        return pressure_pu / (self.density_pu * (self.dx_pu / self.dt_pu) ** 2)

    def force_to_pu(self, force_lu):
        """Total force, lattice -> N (in 2D: N per metre of depth)."""
        return force_lu * self._mass_pu * self.dx_pu / self.dt_pu**2

    def force_to_lu(self, force_pu):
        """N (2D: N/m) -> lattice total force."""
        return force_pu / (self._mass_pu * self.dx_pu / self.dt_pu**2)

    def torque_to_pu(self, torque_lu):
        """Torque, lattice -> N m (in 2D: N m per metre of depth)."""
        return torque_lu * self._mass_pu * self.dx_pu**2 / self.dt_pu**2

    def torque_to_lu(self, torque_pu):
        """N m (2D: N m/m) -> lattice torque."""
        return torque_pu / (self._mass_pu * self.dx_pu**2 / self.dt_pu**2)

    def acceleration_to_lu(self, acceleration_pu):
        """m/s^2 -> lattice acceleration (a Guo body-force density is ``rho_lu * a_lu``)."""
        return acceleration_pu * self.dt_pu**2 / self.dx_pu

    def force_density_to_lu(self, force_density_pu):
        """N/m^3 -> lattice force density (the ``LBM.force`` field)."""
        return force_density_pu * self.dt_pu**2 / (self.density_pu * self.dx_pu)
