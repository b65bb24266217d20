"""A rigid rectangular box pinned at its centre: one rotational degree of freedom (2D, per unit depth).

Equation of motion about the pivot (per unit depth, SI units)

    I dω/dt = τ(t),   dθ/dt = ω,   I = m (L² + H²) / 12,

with ``m`` the mass per unit depth (kg/m), ``L`` x ``H`` the box's length and height and ``τ``
the total torque per unit depth (N·m/m). Angles are counter-clockwise positive, in radians.

Integration: symplectic (semi-implicit) Euler at the fluid solver's time step,

    ω_{n+1} = ω_n + Δt τ_n / I,   θ_{n+1} = θ_n + Δt ω_{n+1}.

It is exactly momentum-consistent (``I (ω_N − ω_0) = Σ τ_n Δt``, the angular-momentum balance
the tests check) and stable for the explicit fluid coupling here because the fluid's added moment
of inertia is a small fraction of ``I`` (air around a box of ~100 kg/m³; see docs/jfc.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class BoxParams:
    """Geometry and mass of the pinned box (SI units, per unit depth)."""

    length_m: float = 0.2
    """Side along the box's own long axis (ξ), which is horizontal at angle 0."""
    height_m: float = 0.1
    """Side across the long axis (η)."""
    mass_per_depth_kg_m: float = 2.0
    """Mass per metre of depth (2 kg/m = a 100 kg/m³ light composite box)."""

    def __post_init__(self) -> None:
        for name in ("length_m", "height_m", "mass_per_depth_kg_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    @property
    def inertia_kgm2_per_m(self) -> float:
        """Moment of inertia about the centre per unit depth, m (L² + H²) / 12 (kg·m²/m)."""
        return self.mass_per_depth_kg_m * (self.length_m**2 + self.height_m**2) / 12.0


@dataclass
class PinnedBox:
    """State and integrator of the pinned box.

    Attributes:
        params: geometry and mass.
        angle_rad: current angle θ (counter-clockwise positive).
        angular_velocity_rad_s: current angular velocity ω.
    """

    params: BoxParams
    angle_rad: float = 0.0
    angular_velocity_rad_s: float = 0.0

    @property
    def inertia(self) -> float:
        """Moment of inertia per unit depth (kg·m²/m)."""
        return self.params.inertia_kgm2_per_m

    @property
    def angular_momentum(self) -> float:
        """I ω per unit depth (kg·m²/(s·m))."""
        return self.inertia * self.angular_velocity_rad_s

    def advance(self, torque_nm_per_m: float, dt_s: float) -> None:
        """One semi-implicit Euler step under a constant torque over ``dt_s``."""
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.angular_velocity_rad_s += dt_s * float(torque_nm_per_m) / self.inertia
        self.angle_rad += dt_s * self.angular_velocity_rad_s

    def reset(self, angle_rad: float = 0.0, angular_velocity_rad_s: float = 0.0) -> None:
        """Put the box in the given state (radians, rad/s)."""
        if not (math.isfinite(angle_rad) and math.isfinite(angular_velocity_rad_s)):
            raise ValueError(
                "angle_rad and angular_velocity_rad_s must be finite, got "
                f"{angle_rad!r}, {angular_velocity_rad_s!r}"
            )
        self.angle_rad = float(angle_rad)
        self.angular_velocity_rad_s = float(angular_velocity_rad_s)

    def state_dict(self) -> dict[str, float]:
        """Explicit state for save/load."""
        return {"angle_rad": self.angle_rad, "angular_velocity_rad_s": self.angular_velocity_rad_s}

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Restore a state written by :meth:`state_dict`."""
        self.reset(float(state["angle_rad"]), float(state["angular_velocity_rad_s"]))
