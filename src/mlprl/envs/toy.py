"""A cheap multi-level attitude task: a jet-steered cylinder in a viscous fluid on a 1-D grid.

It has the jet task's observation/action convention and reward terms, so that the multi-level
method, its baselines and the experiments pipeline can be developed and tested in seconds.

Physics (per unit span, SI units). A cylinder of radius ``R = 0.1 m`` and moment of inertia
``I = 0.5 kg m^2/m`` turns about its axis inside a coaxial fixed outer wall at ``R_out = 0.4 m``;
the gap is filled with a viscous oil (``rho = 1000 kg/m^3``, ``nu = 0.02 m^2/s``). A nozzle on
the cylinder surface blows a jet whose direction (relative to the outward radius) and speed are
the actions; its reaction torque is ``tau_jet = tau_jet_max * (v/v_max)^2 * sin(phi)/sin(phi_max)``
(positive direction gives positive, counter-clockwise torque; the jet speed follows the command
with a first-order actuator lag ``T_act = 0.03 s``). The fluid's azimuthal velocity u(r, t)
obeys the axisymmetric Navier-Stokes equation (circular Couette flow, start-up problem)

    du/dt = nu * (d2u/dr2 + (1/r) du/dr - u/r^2),  u(R) = omega R (no slip),  u(R_out) = 0,

and brakes the cylinder with the wall shear torque ``tau_fluid = 2 pi R^2 mu (du/dr - u/r)|_R``.
The fluid keeps a memory of the motion (a spun-up wake), so the drag is not a function of the
instantaneous angular velocity alone.

Why the levels differ (the same reasons as in the LBM tasks). Level k resolves the gap with
``cells`` radial cells (ladder ``(16, 32, 64)``); the explicit scheme is stable only for
``dt <= 0.45 dr^2 / nu``, so halving dr quadruples the sub-steps per control step. Cost per control
step = cells x sub-steps (reported as ``info["lattice_updates"]``: fluid-cell updates, the analogue
of lattice-node updates) grows 6-7x per level. Fidelity: the Stokes boundary layer
``sqrt(nu t)`` over one control step (about 14 mm) is resolved by only ~0.7 cells at 16 cells and
~3 cells at 64 cells, so coarse levels misjudge the wall shear, i.e. the drag torque, and the
trajectories converge as cells grow (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

TOY_LADDER_CELLS: tuple[int, ...] = (16, 32, 64)
"""Radial cells of the default three-level ladder, coarse to fine."""

TOY_LADDERS: dict[str, tuple[int, ...]] = {
    "default": TOY_LADDER_CELLS,
    "tiny": (8, 16),
    "cpu": TOY_LADDER_CELLS,
    "paper": (16, 64),
}
"""Named ladders (radial cells per level, coarse to fine): ``default`` and ``cpu`` the three
levels (16, 32, 64), ``tiny`` two cheap levels for tests, ``paper`` two levels (a 4x jump, like
the two resolutions of the paper's fish experiment)."""

TOY_TASK_GOALS_RAD: tuple[float, ...] = tuple(math.radians(d) for d in range(-50, 51, 5))
"""The 21 goal angles (-50 deg to +50 deg by 5 deg), the same task set as the jet task."""


@dataclass(frozen=True)
class ToyAttitudeParams:
    """Physical and reward parameters of :class:`ToyAttitudeEnv` (SI units, per unit span)."""

    radius_m: float = 0.1
    """Cylinder radius R."""
    outer_radius_m: float = 0.4
    """Radius of the fixed outer wall."""
    inertia_kgm2: float = 0.5
    """Moment of inertia of the cylinder per unit span."""
    density_kgm3: float = 1000.0
    """Fluid density."""
    viscosity_m2s: float = 0.02
    """Kinematic viscosity of the fluid."""
    jet_torque_max_nm: float = 10.0
    """Jet reaction torque at full speed and full deflection."""
    jet_speed_max_ms: float = 10.0
    """Jet speed at action[1] = +1 (action[1] = -1 is jet off)."""
    jet_direction_max_rad: float = math.radians(60.0)
    """Jet deflection from the outward radius at action[0] = +-1."""
    actuator_lag_s: float = 0.03
    """Time constant of the first-order lag between commanded and actual jet speed."""
    control_dt_s: float = 0.01
    """Physical time per control step (as in the jet task)."""
    stability_factor: float = 0.45
    """Explicit-diffusion time step as a fraction of dr^2/nu (stable below 0.5)."""
    angle_scale_rad: float = 1.0
    """Observation divisor of the angle and of the goal."""
    angular_velocity_scale_rads: float = 2.0
    """Observation divisor of the angular velocity."""
    integral_scale_rad: float = 5.0
    """Observation divisor of the discounted integral error (up to 1/(1-gamma) = 20 x the error)."""
    integral_gamma: float = 0.95
    """Discount of the integral error I_t = gamma * I_{t-1} + e_t (e in rad)."""
    error_bound_rad: float = math.radians(80.0)
    """Episode ends early (terminated, a pre-exit) when |goal - angle| exceeds this."""
    stable_band_rad: float = math.radians(1.0)
    """The stabilisation bonus is paid while |goal - angle| is within this band."""
    w_attitude: float = 20.0
    """Weight of the attitude-error penalty e^2."""
    w_integral: float = 0.06
    """Weight of the discounted integral-error penalty I^2."""
    w_energy: float = 0.002
    """Weight of the jet energy penalty v^2 (v in m/s)."""
    w_smooth: float = 1.0
    """Weight of the action smoothness penalty ||a_t - a_{t-1}||^2."""
    w_stable: float = 1.0
    """Stabilisation bonus per control step within the stable band."""

    def __post_init__(self) -> None:
        positive = (
            "radius_m",
            "inertia_kgm2",
            "density_kgm3",
            "viscosity_m2s",
            "jet_speed_max_ms",
            "actuator_lag_s",
            "control_dt_s",
            "angle_scale_rad",
            "angular_velocity_scale_rads",
            "integral_scale_rad",
            "error_bound_rad",
            "stable_band_rad",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ToyAttitudeParams.{name} must be finite and > 0, got {value}")
        if not self.outer_radius_m > self.radius_m:
            raise ValueError(
                f"ToyAttitudeParams.outer_radius_m must be > radius_m ({self.radius_m}),"
                f" got {self.outer_radius_m}"
            )
        if not 0 < self.jet_direction_max_rad <= math.pi / 2:
            raise ValueError(
                f"ToyAttitudeParams.jet_direction_max_rad must be in (0, pi/2],"
                f" got {self.jet_direction_max_rad}"
            )
        if not 0 < self.stability_factor < 0.5:
            raise ValueError(
                f"ToyAttitudeParams.stability_factor must be in (0, 0.5) (explicit diffusion"
                f" limit), got {self.stability_factor}"
            )
        if not 0 <= self.integral_gamma < 1:
            raise ValueError(
                f"ToyAttitudeParams.integral_gamma must be in [0, 1), got {self.integral_gamma}"
            )
        for name in (
            "jet_torque_max_nm",
            "w_attitude",
            "w_integral",
            "w_energy",
            "w_smooth",
            "w_stable",
        ):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(
                    f"ToyAttitudeParams.{name} must be finite and >= 0, got {getattr(self, name)}"
                )


class ToyAttitudeEnv(gym.Env):
    """Hold a target attitude of a jet-steered cylinder in a viscous fluid, at a chosen resolution.

    ## Description
    A cylinder pinned at its axis sits in a viscous oil between it and a fixed outer wall. A nozzle
    on its surface blows a jet whose direction and speed are controlled; the jet's reaction turns
    the cylinder and the oil, resolved on a radial grid, brakes it with a memory of past motion.
    The goal is to reach and hold a goal angle. Levels differ only in the radial resolution of
    the fluid (and therefore in sub-steps, cost and drag accuracy); see the module docstring.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: ``[0]`` jet direction (``phi = a0 * jet_direction_max_rad``,
    positive = counter-clockwise torque), ``[1]`` jet speed (``v = (a1 + 1)/2 * jet_speed_max_ms``,
    -1 = off). Out-of-range actions are clipped; NaN or infinite actions raise ValueError.

    ## Observation Space
    ``Dict(proprio=Box(-inf, inf, (2,)), task=Box(-inf, inf, (4,)))``, float32.
    ``proprio`` = (angle / angle_scale, angular velocity / angular_velocity_scale);
    ``task`` = (goal / angle_scale, integral error / integral_scale, previous action (2)).
    The divisors are ``env.unwrapped.obs_scales`` (keys ``angle``, ``angular_velocity``, ``goal``,
    ``integral_error``), as in the jet task.
    Wrap with :class:`mlprl.envs.wrappers.HistoryWindow` for the 8-step window (dim 16 + 4).

    ## Rewards
    ``r = 1 - 20 e^2 - 0.06 I^2 - 0.002 v^2 - ||a_t - a_{t-1}||^2 + 1[|e| < 1 deg]`` with
    e = goal - angle (rad), I the discounted integral error (rad), v the actual jet speed (m/s).
    ``info["reward_terms"]`` holds the signed, weighted terms (``alive``, ``attitude``,
    ``integral``, ``energy``, ``smoothness``, ``stable``); they sum to the reward.

    ## Starting State
    At rest, angle 0, fluid at rest, jet off. Goal from ``reset(options={"goal": radians})``,
    otherwise drawn uniformly from ``goals`` (default the 21 goals -50..+50 deg,
    ``TOY_TASK_GOALS_RAD``).

    ## Episode End
    Terminated when |e| > ``error_bound_rad`` (80 deg, an early exit) or when the state becomes
    non-finite (``info["diverged"]``; the explicit scheme is stable by construction, so this is a
    guard). Truncation: ``max_episode_steps`` = 200 control steps (2 s) at registration.

    ## Arguments
    - ``level``: index into ``ladder`` (0 = coarsest), default the finest level.
    - ``cells``: radial cells, overrides ``level`` (any integer >= 4).
    - ``ladder``: a name of ``TOY_LADDERS`` or a tuple of cells per level, coarse to fine
      (default ``"default"`` = ``(16, 32, 64)``).
    - ``params``: :class:`ToyAttitudeParams`.
    - ``goals``: goal angles (rad) drawn at reset when no goal option is given.

    ``info`` keys: ``angle``, ``angular_velocity``, ``goal``, ``error`` (rad, rad/s),
    ``jet_speed`` (m/s), ``lattice_updates`` (fluid-cell updates this step), ``sim_steps``
    (sub-steps this step), ``diverged``, ``reward_terms``.

    ## Version History
    - v0: first version.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        level: int | None = None,
        cells: int | None = None,
        ladder: str | tuple[int, ...] = "default",
        params: ToyAttitudeParams | None = None,
        goals: tuple[float, ...] = TOY_TASK_GOALS_RAD,
    ) -> None:
        super().__init__()
        self.params = params or ToyAttitudeParams()
        ladder = resolve_ladder(ladder)
        self.goals = tuple(float(g) for g in goals)
        bound = self.params.error_bound_rad
        if not self.goals or not all(math.isfinite(g) and abs(g) < bound for g in self.goals):
            raise ValueError(
                f"goals must be a non-empty tuple of finite angles with |goal| < {bound:.4f} rad,"
                f" got {goals}"
            )
        if cells is None:
            level = len(ladder) - 1 if level is None else level
            if not 0 <= int(level) < len(ladder):
                raise ValueError(f"level must be in [0, {len(ladder) - 1}], got {level}")
            cells = ladder[int(level)]
        elif int(cells) < 4:
            raise ValueError(f"cells must be an integer >= 4, got {cells}")
        self.level = level
        self.cells = int(cells)
        p = self.params
        self._dr = (p.outer_radius_m - p.radius_m) / self.cells
        self._r = p.radius_m + self._dr * np.arange(self.cells + 1)
        dt_max = p.stability_factor * self._dr**2 / p.viscosity_m2s
        self.sub_steps = max(1, math.ceil(p.control_dt_s / dt_max))
        self._dt = p.control_dt_s / self.sub_steps
        self.lattice_updates_per_step = self.cells * self.sub_steps
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            proprio=spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32),
            task=spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32),
        )
        self._u = np.zeros(self.cells + 1)
        self._angle = 0.0
        self._omega = 0.0
        self._jet_speed = 0.0
        self._goal = 0.0
        self._integral = 0.0
        self._prev_action = np.array([0.0, -1.0])
        self.obs_scales: dict[str, float] = {
            "angle": self.params.angle_scale_rad,
            "angular_velocity": self.params.angular_velocity_scale_rads,
            "goal": self.params.angle_scale_rad,
            "integral_error": self.params.integral_scale_rad,
        }
        """Divisor of each normalised observation entry (the jet task's convention)."""

    # -- physics ---------------------------------------------------------------------------
    def _fluid_torque(self) -> float:
        p, u, dr = self.params, self._u, self._dr
        dudr = (-3.0 * u[0] + 4.0 * u[1] - u[2]) / (2.0 * dr)
        stress = p.density_kgm3 * p.viscosity_m2s * (dudr - u[0] / p.radius_m)
        return 2.0 * math.pi * p.radius_m**2 * stress

    def _advance(self, direction_rad: float, speed_cmd_ms: float) -> None:
        p, u, r, dr, dt = self.params, self._u, self._r, self._dr, self._dt
        nu = p.viscosity_m2s
        ri = r[1:-1]
        lag = dt / p.actuator_lag_s
        sin_ratio = math.sin(direction_rad) / math.sin(p.jet_direction_max_rad)
        for _ in range(self.sub_steps):
            self._jet_speed += lag * (speed_cmd_ms - self._jet_speed)
            tau_jet = p.jet_torque_max_nm * (self._jet_speed / p.jet_speed_max_ms) ** 2 * sin_ratio
            torque = tau_jet + self._fluid_torque()
            self._omega += dt * torque / p.inertia_kgm2
            self._angle += dt * self._omega
            lap = (u[2:] - 2.0 * u[1:-1] + u[:-2]) / dr**2
            adv = (u[2:] - u[:-2]) / (2.0 * dr * ri)
            u[1:-1] += dt * nu * (lap + adv - u[1:-1] / ri**2)
            u[0] = self._omega * p.radius_m
            u[-1] = 0.0

    # -- gymnasium API ---------------------------------------------------------------------
    def _obs(self) -> dict[str, np.ndarray]:
        p = self.params
        return {
            "proprio": np.array(
                [self._angle / p.angle_scale_rad, self._omega / p.angular_velocity_scale_rads],
                dtype=np.float32,
            ),
            "task": np.array(
                [
                    self._goal / p.angle_scale_rad,
                    self._integral / p.integral_scale_rad,
                    self._prev_action[0],
                    self._prev_action[1],
                ],
                dtype=np.float32,
            ),
        }

    def _info(self) -> dict[str, Any]:
        return {
            "angle": self._angle,
            "angular_velocity": self._omega,
            "goal": self._goal,
            "error": self._goal - self._angle,
            "jet_speed": self._jet_speed,
            "diverged": False,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        goal = None if options is None else options.get("goal")
        if goal is None:
            goal = self.goals[int(self.np_random.integers(len(self.goals)))]
        goal = float(goal)
        if not math.isfinite(goal) or abs(goal) >= self.params.error_bound_rad:
            raise ValueError(
                f"options['goal'] must be finite with |goal| < {self.params.error_bound_rad:.4f}"
                f" rad, got {goal}"
            )
        self._goal = goal
        self._u[:] = 0.0
        self._angle = 0.0
        self._omega = 0.0
        self._jet_speed = 0.0
        self._integral = 0.0
        self._prev_action = np.array([0.0, -1.0])
        info = self._info()
        info.update(lattice_updates=0, sim_steps=0)
        return self._obs(), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        a = np.clip(a, -1.0, 1.0)
        p = self.params
        direction = float(a[0]) * p.jet_direction_max_rad
        speed_cmd = (float(a[1]) + 1.0) * 0.5 * p.jet_speed_max_ms
        self._advance(direction, speed_cmd)
        error = self._goal - self._angle
        self._integral = p.integral_gamma * self._integral + error
        stable = abs(error) < p.stable_band_rad
        diverged = not (
            np.all(np.isfinite(self._u))
            and math.isfinite(self._angle)
            and math.isfinite(self._omega)
        )
        if diverged:  # keep observations finite; the episode ends here
            error = p.error_bound_rad * 2.0
            self._angle, self._omega = self._goal - error, 0.0
            self._u[:] = 0.0
            self._integral = 0.0
        terms = {
            "alive": 1.0,
            "attitude": -p.w_attitude * error**2,
            "integral": -p.w_integral * self._integral**2,
            "energy": -p.w_energy * self._jet_speed**2,
            "smoothness": -p.w_smooth * float(np.sum((a - self._prev_action) ** 2)),
            "stable": p.w_stable if stable else 0.0,
        }
        reward = float(sum(terms.values()))
        self._prev_action = a
        terminated = diverged or abs(error) > p.error_bound_rad
        info = self._info()
        info.update(
            reward_terms=terms,
            diverged=bool(diverged),
            lattice_updates=self.lattice_updates_per_step,
            sim_steps=self.sub_steps,
        )
        return self._obs(), reward, bool(terminated), False, info


def resolve_ladder(ladder: str | tuple[int, ...]) -> tuple[int, ...]:
    """Cells per level of a ladder name (``TOY_LADDERS``) or of an explicit tuple (each >= 4)."""
    if isinstance(ladder, str):
        if ladder not in TOY_LADDERS:
            raise ValueError(
                f"ladder must be one of {sorted(TOY_LADDERS)} or a tuple of cells, got {ladder!r}"
            )
        return TOY_LADDERS[ladder]
    cells = tuple(int(c) for c in ladder)
    if len(cells) < 1 or any(c < 4 for c in cells):
        raise ValueError(f"ladder must be a non-empty tuple of cells >= 4, got {ladder}")
    return cells


def make_toy_ladder(
    ladder: str | tuple[int, ...] = "default",
    window: int = 8,
    max_episode_steps: int = 200,
    params: ToyAttitudeParams | None = None,
    goals: tuple[float, ...] = TOY_TASK_GOALS_RAD,
) -> list:
    """Environment factories, coarse to fine, each giving a windowed, time-limited toy env.

    Args:
        ladder: ladder name or radial cells per level, coarse to fine.
        params: physical and reward parameters (default :class:`ToyAttitudeParams`).
        goals: goal angles (rad) drawn at reset when no goal option is given.
        window: HistoryWindow length (8 as in the paper).
        max_episode_steps: truncation horizon in control steps.
    """
    from gymnasium.wrappers import TimeLimit

    from mlprl.envs.wrappers import HistoryWindow

    cells_per_level = resolve_ladder(ladder)

    def factory(level: int):
        def make() -> gym.Env:
            env = ToyAttitudeEnv(level=level, ladder=cells_per_level, params=params, goals=goals)
            return HistoryWindow(TimeLimit(env, max_episode_steps=max_episode_steps), window)

        return make

    return [factory(k) for k in range(len(cells_per_level))]


TOY_ENV_ID = "mlprl/ToyAttitude-v0"
"""Gymnasium id; entry point ``mlprl.envs.toy:ToyAttitudeEnv``, 200 control steps per episode."""

if TOY_ENV_ID not in gym.envs.registration.registry:
    gym.register(id=TOY_ENV_ID, entry_point="mlprl.envs.toy:ToyAttitudeEnv", max_episode_steps=200)
