"""Gymnasium environment ``mlprl/JetFlowControl-v0``: hold a goal attitude of a jet-steered box in air."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mlprl.envs.jfc.ladders import LADDERS, LevelSpec, level_spec, resolve_grid
from mlprl.envs.jfc.params import JetFlowParams, ObservationScales, RewardParams
from mlprl.envs.jfc.reward import reward_terms, update_integral_error
from mlprl.envs.jfc.tasks import DEFAULT_TASK_SET, TASK_SETS

SIM_DEVICES = ("cpu", "cuda", "numpy")
JET_OFF_ACTION = (0.0, -1.0)
"""The previous action at reset: jet centred and off."""


class JetFlowControlEnv(gym.Env):
    """Hold a goal attitude of a box pinned in air by steering a jet, at a chosen resolution.

    ## Description
    A rigid box (0.2 m x 0.1 m, 2 kg per metre of depth) is pinned at its centre in the middle of
    a 1 m x 2 m domain of air (ρ = 1.225 kg/m³, μ = 1.81e-5 kg/(m·s)) and can only rotate. A nozzle
    on its right (+ξ) end face (a driven 0.04 m x 0.04 m strip of air, fed from the box) blows a
    jet; its direction relative to the box and its speed are the actions. The air is simulated by the lattice Boltzmann solver (D2Q9, LES collision
    ``rbgk_smagorinsky``) two-way coupled with the box every LBM step: the box's rotation moves its
    walls, and the fluid torque (momentum exchange) plus the jet reaction turn the box. All four
    faces are open (fixed-pressure) so the jet's mass leaves the domain. The set-up is
    mirror-symmetric about the horizontal line through the pivot. Levels differ only in the grid
    (any grid with square cells over 1 m x 2 m; ladders ``tiny``, ``cpu``, ``paper``); halving
    the cell size halves the LBM time step (acoustic scaling). Details: docs/jfc.md.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``. ``action[0]``: jet deflection φ = -action[0] * 60° from the box's
    +ξ axis, so that positive actions turn the box counter-clockwise (positive angle; steady
    reaction torque about ``l ρ v² (w cos φ + d |sin φ|) |sin φ|``, see docs/jfc.md).
    ``action[1]``: jet speed
    ``v = (action[1] + 1) / 2 * 5 m/s`` (-1 = off, +1 = 5 m/s). Out-of-range entries are clipped
    to [-1, 1] (the clipped action enters the reward and the observation); NaN or infinite entries
    raise ValueError.

    ## Observation Space
    ``Dict(proprio=Box(-inf, inf, (2,)), task=Box(-inf, inf, (4,)))``, float32.

    | key       | entries                                   | divisor (``obs_scales`` key)     |
    |-----------|-------------------------------------------|----------------------------------|
    | proprio 0 | box angle θ (rad, counter-clockwise)      | 1 rad (``angle``)                |
    | proprio 1 | angular velocity ω (rad/s)                | 5 rad/s (``angular_velocity``)   |
    | task 0    | goal angle (rad)                          | 1 rad (``goal``)                 |
    | task 1    | discounted integral error I (rad)         | 5 rad (``integral_error``)       |
    | task 2-3  | previous (clipped) action                 | 1                                |

    ``env.unwrapped.obs_scales`` gives the divisors. Wrap with
    :class:`mlprl.envs.wrappers.HistoryWindow` (length 8) for the paper's state of dim 16 + 4.

    ## Rewards
    Eq. 12 of the paper: ``r = 1 - 20 e² - 0.06 I² - 0.002 v² - ||a_t - a_{t-1}||² + 1[|e| < 1°]``
    with ``e = goal - θ`` after the step (rad), ``I_t = 0.95 I_{t-1} + e_t`` (γ_ie = 0.95) and v the
    jet speed (m/s). ``info["reward_terms"]`` holds the signed terms ``alive``, ``attitude``,
    ``integral``, ``energy``, ``smooth``, ``stable``; they sum to the reward.

    ## Starting State
    Air at rest, box at rest at angle 0, jet off (previous action (0, -1)), integral error 0. The
    goal is ``options["goal"]`` (radians, |goal| < 80°) in ``reset(options=...)``, otherwise drawn
    uniformly with ``self.np_random`` from the task set (``jfc21``: -50° to 50° by 5°). For
    experiments and tests, ``options["angle"]`` (rad) and ``options["angular_velocity"]`` (rad/s)
    start the box in another state (the air still at rest); both default to 0.

    ## Episode End
    Terminated (a "pre-exit") when |goal - θ| > 80° or when the solver diverges
    (``info["diverged"] = True``; the observation then holds the last finite state). Truncated by
    the registration's time limit, 200 control steps (2 s of physical time).

    ## Arguments
    - ``grid``: (nx, ny) with ny = 2 nx (square cells), e.g. ``(128, 256)``; or
    - ``ladder`` (``"tiny"``, ``"cpu"``, ``"paper"``) and ``level`` (0 = coarsest; default: the
      finest). With neither, the ``cpu`` ladder's finest level (256 x 512).
    - ``render_mode``: ``None`` or ``"rgb_array"`` (speed field, blue to red, box grey, jet arrow).
    - ``sim_device``: LBM device, ``"cpu"`` (numba, default), ``"cuda"`` or ``"numpy"``.
    - ``task_set``: name in ``TASK_SETS`` that goals are drawn from.
    - ``params``, ``reward``, ``scales``: :class:`JetFlowParams`, :class:`RewardParams`,
      :class:`ObservationScales` overrides.

    ``info`` keys: ``angle`` (rad), ``angular_velocity`` (rad/s), ``goal``, ``error``,
    ``jet_speed`` (m/s), ``jet_deflection`` (rad, relative to the box), ``lattice_updates``
    (node updates this call), ``lbm_steps``, ``fluid_angular_impulse`` and ``jet_angular_impulse``
    (N·m·s/m over the step), ``reward_terms``, ``diverged``.
    Attributes: ``level_spec`` (:class:`LevelSpec`), ``lbm_steps_per_control_step``,
    ``lattice_updates_per_control_step``, ``obs_scales``. ``get_state()`` / ``set_state()`` save
    and restore the whole simulation state (continuing a restored state repeats the original).

    ## Version History
    - v0: first version (this project).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        grid: tuple[int, int] | None = None,
        ladder: str | None = None,
        level: int | None = None,
        render_mode: str | None = None,
        sim_device: str = "cpu",
        task_set: str = DEFAULT_TASK_SET,
        params: JetFlowParams | None = None,
        reward: RewardParams | None = None,
        scales: ObservationScales | None = None,
    ) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if sim_device not in SIM_DEVICES:
            raise ValueError(f"sim_device must be one of {list(SIM_DEVICES)}, got {sim_device!r}")
        if task_set not in TASK_SETS:
            raise ValueError(f"task_set must be one of {sorted(TASK_SETS)}, got {task_set!r}")
        self.render_mode = render_mode
        self.sim_device = sim_device
        self.params = params or JetFlowParams()
        self.reward_params = reward or RewardParams()
        self.scales = scales or ObservationScales()
        self.obs_scales = self.scales.as_dict()
        self.task_set = task_set
        self.ladder = ladder if grid is None else None
        self.level = level if grid is None else None
        if grid is None:
            self.ladder = ladder or "cpu"
            self.level = len(LADDERS[self.ladder]) - 1 if level is None else level
        self.grid = resolve_grid(grid, self.ladder, self.level)
        self.level_spec: LevelSpec = level_spec(self.grid, self.params)
        self.lbm_steps_per_control_step = self.level_spec.lbm_steps_per_control_step
        self.lattice_updates_per_control_step = self.level_spec.lattice_updates_per_control_step

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            proprio=spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32),
            task=spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32),
        )

        from mlprl.envs.jfc.coupling import JetBoxCoupling

        self.coupling = JetBoxCoupling(self.level_spec, self.params, device=sim_device)
        self._goal = 0.0
        self._integral = 0.0
        self._prev_action = np.array(JET_OFF_ACTION, dtype=np.float64)
        self._diverged = False

    # -- helpers ----------------------------------------------------------------------------
    def _obs(self) -> dict[str, np.ndarray]:
        s = self.scales
        box = self.coupling.box
        obs = {
            "proprio": np.array(
                [box.angle_rad / s.angle, box.angular_velocity_rad_s / s.angular_velocity],
                dtype=np.float32,
            ),
            "task": np.array(
                [
                    self._goal / s.goal,
                    self._integral / s.integral_error,
                    self._prev_action[0],
                    self._prev_action[1],
                ],
                dtype=np.float32,
            ),
        }
        for value in obs.values():  # never hand out NaN/inf (diverged state is kept finite)
            np.nan_to_num(value, copy=False, nan=0.0, posinf=1e6, neginf=-1e6)
        return obs

    def _info(self) -> dict[str, Any]:
        box = self.coupling.box
        return {
            "angle": float(box.angle_rad),
            "angular_velocity": float(box.angular_velocity_rad_s),
            "goal": float(self._goal),
            "error": float(self._goal - box.angle_rad),
            "jet_speed": float(self.coupling.jet_speed_m_s),
            "jet_deflection": float(self.coupling.jet_deflection_rad),
            "diverged": bool(self._diverged),
        }

    def action_to_jet(self, action: np.ndarray) -> tuple[float, float]:
        """(deflection φ in rad relative to the box, jet speed in m/s) of a clipped action."""
        p = self.params
        deflection = -float(action[0]) * p.jet_direction_max_rad
        speed = 0.5 * (float(action[1]) + 1.0) * p.jet_speed_max_m_s
        return deflection, max(0.0, speed)

    # -- gymnasium API ------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        goal = None if options is None else options.get("goal")
        if goal is None:
            goals = TASK_SETS[self.task_set]
            goal = goals[int(self.np_random.integers(len(goals)))]
        goal = float(goal)
        bound = self.reward_params.error_bound_rad
        if not math.isfinite(goal) or abs(goal) >= bound:
            raise ValueError(f"options['goal'] must be finite with |goal| < {bound:.4f} rad, got {goal}")
        self._goal = goal
        self._integral = 0.0
        self._prev_action = np.array(JET_OFF_ACTION, dtype=np.float64)
        self._diverged = False
        angle = float((options or {}).get("angle", 0.0))
        omega = float((options or {}).get("angular_velocity", 0.0))
        if not (math.isfinite(angle) and math.isfinite(omega)):
            raise ValueError("options['angle'] and options['angular_velocity'] must be finite")
        self.coupling.reset(angle, omega)
        info = self._info()
        info.update(lattice_updates=0, lbm_steps=0, reward_terms={})
        return self._obs(), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite (entries in [-1, 1]), got {a}")
        a = np.clip(a, -1.0, 1.0)
        deflection, speed = self.action_to_jet(a)
        record = self.coupling.advance(deflection, speed)
        self._diverged = record.diverged
        rp = self.reward_params
        angle = self.coupling.box.angle_rad
        error = self._goal - angle
        if not math.isfinite(error):
            self._diverged = True
            error = rp.error_bound_rad
        self._integral = update_integral_error(self._integral, error, rp)
        terms = reward_terms(error, self._integral, speed, a, self._prev_action, rp)
        reward = float(sum(terms.values()))
        self._prev_action = a
        terminated = self._diverged or abs(error) > rp.error_bound_rad
        info = self._info()
        info.update(
            lattice_updates=record.lattice_updates,
            lbm_steps=record.lbm_steps,
            fluid_angular_impulse=record.fluid_angular_impulse,
            jet_angular_impulse=record.jet_angular_impulse,
            reward_terms=terms,
        )
        return self._obs(), reward, bool(terminated), False, info

    def get_state(self) -> dict[str, Any]:
        """Explicit simulation state (air, box, jet, goal, integral error, previous action)."""
        return {
            "grid": self.grid,
            "coupling": self.coupling.state_dict(),
            "goal": self._goal,
            "integral": self._integral,
            "prev_action": self._prev_action.copy(),
            "diverged": self._diverged,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` of an env on the same grid; stepping then continues it."""
        if tuple(state["grid"]) != self.grid:
            raise ValueError(f"state['grid'] is {state['grid']}, this env has grid {self.grid}")
        self.coupling.load_state_dict(state["coupling"])
        self._goal = float(state["goal"])
        self._integral = float(state["integral"])
        self._prev_action = np.array(state["prev_action"], dtype=np.float64)
        self._diverged = bool(state["diverged"])

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from mlprl.envs.jfc.render import render_frame

        c = self.coupling
        return render_frame(
            c.speed_field_m_s(),
            c.solid,
            c.nozzle if c.jet_speed_m_s > 0 else np.zeros_like(c.nozzle),
            self.level_spec.dx_m,
            c.nozzle_exit_m(),
            c.jet_direction_rad,
            c.jet_speed_m_s / self.params.jet_speed_max_m_s,
            self.params.jet_speed_max_m_s,
        )
