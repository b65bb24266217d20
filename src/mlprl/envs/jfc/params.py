"""Typed parameters of the jet flow control task: air, domain, box, nozzle, jet, reward, observation.

Everything is in SI units (per unit depth for the 2D box). Lattice quantities are derived per
level in :mod:`mlprl.envs.jfc.ladders`; nothing here depends on the resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mlprl.bodies.box import BoxParams


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class JetFlowParams:
    """Physical set-up of the jet-steered box (issue 4; the 2D task of Wu et al., ICRA 2024)."""

    domain_x_m: float = 1.0
    """Domain extent along lattice axis 0 (x, horizontal; the jet blows along +x at angle 0)."""
    domain_y_m: float = 2.0
    """Domain extent along lattice axis 1 (y, vertical). Mirror line: y = domain_y_m / 2."""
    air_density_kg_m3: float = 1.225
    """Air density ρ."""
    air_dynamic_viscosity_pa_s: float = 1.81e-5
    """Air dynamic viscosity μ (kinematic ν = μ/ρ = 1.48e-5 m²/s)."""
    box: BoxParams = field(default_factory=BoxParams)
    """The pinned box (0.2 m x 0.1 m, 2 kg/m); pivot at the domain centre."""
    nozzle_width_m: float = 0.04
    """Width (η extent) of the driven nozzle strip in front of the box's +ξ end face."""
    nozzle_depth_m: float = 0.04
    """Length (ξ extent) of the driven nozzle strip outside the +ξ end face."""
    jet_speed_max_m_s: float = 5.0
    """Jet speed (relative to the nozzle) at action[1] = +1; action[1] = -1 is jet off."""
    jet_direction_max_rad: float = math.radians(60.0)
    """Largest jet deflection from the box's +ξ axis, reached at action[0] = ±1."""
    jet_velocity_lu: float = 0.1
    """Lattice velocity of the maximum jet speed: sets dt by acoustic scaling (dt ∝ dx)."""
    control_dt_s: float = 0.01
    """Physical time per control step."""
    smagorinsky_constant: float = 0.1
    """Smagorinsky constant of the LES collision (the molecular tau is ~0.50006)."""
    collision: str = "rbgk_smagorinsky"
    """Collision model of the LBM core (stable near tau = 0.5)."""
    boundary_kind: str = "pressure"
    """Kind of all four domain faces (open, fixed density, lets the jet's mass leave)."""

    def __post_init__(self) -> None:
        for name in (
            "domain_x_m",
            "domain_y_m",
            "air_density_kg_m3",
            "air_dynamic_viscosity_pa_s",
            "nozzle_width_m",
            "nozzle_depth_m",
            "jet_speed_max_m_s",
            "jet_velocity_lu",
            "control_dt_s",
            "smagorinsky_constant",
        ):
            _positive(name, getattr(self, name))
        if not 0 < self.jet_direction_max_rad < math.pi / 2:
            raise ValueError(
                f"jet_direction_max_rad must be in (0, pi/2), got {self.jet_direction_max_rad!r}"
            )
        if self.jet_velocity_lu > 0.2:
            raise ValueError(f"jet_velocity_lu must be in (0, 0.2], got {self.jet_velocity_lu!r}")
        if self.nozzle_width_m >= self.box.height_m:
            raise ValueError(
                f"nozzle_width_m must be in (0, box.height_m={self.box.height_m}), got "
                f"{self.nozzle_width_m!r}"
            )

    @property
    def kinematic_viscosity_m2_s(self) -> float:
        """ν = μ / ρ."""
        return self.air_dynamic_viscosity_pa_s / self.air_density_kg_m3

    @property
    def nozzle_lever_m(self) -> float:
        """Distance from the pivot to the centre of the nozzle strip, L/2 + depth/2."""
        return 0.5 * self.box.length_m + 0.5 * self.nozzle_depth_m

    def jet_thrust_n_per_m(self, speed_m_s: float, deflection_rad: float = 0.0) -> float:
        """Steady momentum flux of the driven strip per unit depth (N/m), continuum estimate:
        air leaves the w x depth strip at speed v through its projected width
        ``w cos φ + depth |sin φ|``, so ``T = ρ v² (w cos φ + depth |sin φ|)`` (ρ w v² at φ = 0)."""
        width = self.nozzle_width_m * math.cos(deflection_rad) + self.nozzle_depth_m * abs(
            math.sin(deflection_rad)
        )
        return self.air_density_kg_m3 * width * speed_m_s**2

    def jet_reaction_torque(self, speed_m_s: float, deflection_rad: float) -> float:
        """Reaction torque of a steady jet on the box about the pivot (N·m/m), continuum estimate.

        The reaction force ``-T ê(θ + φ)`` acts through the strip's centre ``l ê_ξ``
        (l = :attr:`nozzle_lever_m`), torque ``-l T sin φ`` (independent of θ). The env applies
        the lattice's actual reaction (:mod:`coupling`); this is its steady continuum estimate.
        """
        thrust = self.jet_thrust_n_per_m(speed_m_s, deflection_rad)
        return -self.nozzle_lever_m * thrust * math.sin(deflection_rad)


@dataclass(frozen=True)
class RewardParams:
    """Reward of eq. 12 (paper) and episode bounds; angles in radians, speeds in m/s."""

    w_attitude: float = 20.0
    """Weight of the attitude-error penalty e² (e = goal - angle)."""
    w_integral: float = 0.06
    """Weight of the discounted integral-error penalty I²."""
    integral_gamma: float = 0.95
    """Discount of the integral error, I_t = gamma * I_{t-1} + e_t (gamma_ie)."""
    w_energy: float = 0.002
    """Weight of the jet-energy penalty v_e² (jet speed in m/s)."""
    w_smooth: float = 1.0
    """Weight of the action-smoothness penalty ||a_t - a_{t-1}||² (clipped actions)."""
    alive_bonus: float = 1.0
    """Alive bonus per control step."""
    stable_bonus: float = 1.0
    """Bonus per control step while |e| < stable_band_rad."""
    stable_band_rad: float = math.radians(1.0)
    """Half-width of the stabilisation band."""
    error_bound_rad: float = math.radians(80.0)
    """Pre-exit: the episode terminates when |goal - angle| exceeds this."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.integral_gamma < 1.0:
            raise ValueError(f"integral_gamma must be in [0, 1), got {self.integral_gamma!r}")
        _positive("stable_band_rad", self.stable_band_rad)
        _positive("error_bound_rad", self.error_bound_rad)


@dataclass(frozen=True)
class ObservationScales:
    """Divisors of the normalised observation entries (exposed as ``env.unwrapped.obs_scales``)."""

    angle: float = 1.0
    """Angle divisor (rad)."""
    angular_velocity: float = 5.0
    """Angular velocity divisor (rad/s); the jet reaches a few rad/s."""
    goal: float = 1.0
    """Goal angle divisor (rad)."""
    integral_error: float = 5.0
    """Integral error divisor (rad); |I| <= |e|/(1 - gamma_ie) = 20 |e|."""

    def as_dict(self) -> dict[str, float]:
        return {
            "angle": self.angle,
            "angular_velocity": self.angular_velocity,
            "goal": self.goal,
            "integral_error": self.integral_error,
        }
