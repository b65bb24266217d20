"""Two-way coupled stepper of the jet task: LBM air around a pinned, rotating box with a jet nozzle.

Jet model: a momentum source. The speed action v sets the jet's momentum flux per unit depth,
``T = ρ w v²`` (N/m, that of a jet of speed v and width w); every LBM step the nozzle nodes (a
strip in front of the box's +ξ end face, see :mod:`geometry`) receive the momentum ``T dt``
along the jet direction ê(θ + φ), shared equally, and the box receives exactly the opposite
force at the same nodes (Newton's third law), i.e. the torque
``τ_jet = -Σ_nodes r_n × ΔJ_n = -T (r_c × ê)`` with r_c the nozzle centroid. Momentum enters as
``f_i += 3 w_i c_i·ΔJ`` (adds ΔJ, keeps mass; the simplest first-order source). A momentum source
is used rather than an imposed velocity because an equilibrium-forced node next to a no-slip wall
exchanges an unphysical shear momentum with it (measured larger than the thrust itself on the
coarse levels); the source leaves all box links real walls and conserves total momentum exactly.

Per LBM step n (time step dt of the level; lattice units inside the solver):

1. Rasterise the box at its angle θ_n over the fixed body region (:mod:`geometry`): solid mask,
   moving-wall velocity ``ω_n × r`` at the solid nodes, nozzle mask.
2. ``set_solid(mask, wall_velocity, region)``: moving-wall bounce-back on every boundary link,
   refill of nodes the box uncovers (core rule).
3. ``step()``; the fluid torque on the box from ``momentum_exchange(mask, pivot, region)``
   (moving-body momentum exchange of the core, Wen et al. 2014), converted to N·m/m.
4. Jet: add the momentum ΔJ to the nozzle nodes' populations (:func:`add_nozzle_momentum`, over
   the body region only); its reaction torque on the box as above.
5. ``I ω_{n+1} = I ω_n + dt (τ_fluid + τ_jet)``, ``θ_{n+1} = θ_n + dt ω_{n+1}``
   (:class:`mlprl.bodies.box.PinnedBox`).

The coupling is explicit (staggered): the torque of step n drives the box to step n+1. It is stable
because the air's added moment of inertia is a few per cent of the box's (see docs/jfc.md). The
body update touches only the body's bounding rectangle at the old and new angle (numba
kernels, O(body) per step; :meth:`geometry.BodyGeometryLU.step_region`). On ``cuda`` the
populations are not a host view, so the jet enters through the core's Guo body force instead,
set once per control step on the nozzle nodes of the control step's start (documented lag).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from mlprl.bodies.box import PinnedBox
from mlprl.envs.jfc.geometry import body_geometry_lu, rasterise_body
from mlprl.envs.jfc.ladders import LevelSpec
from mlprl.envs.jfc.params import JetFlowParams
from mlprl.errors import SimulationDiverged

FACES_2D = ("x0", "x1", "y0", "y1")


@numba.njit(cache=True)
def add_nozzle_momentum(f, nozzle, i0, i1, j0, j1, c, w, jx, jy):
    """Add momentum (jx, jy) to every nozzle node in ``[i0,i1) x [j0,j1)`` of ``f`` (q, nx, ny).

    ``f_i += 3 w_i (c_i · J)``: the density is unchanged (Σ w_i c_i = 0) and the momentum grows by
    exactly J (Σ 3 w_i c_i c_i = I on D2Q9). Returns the number of nodes changed.
    """
    q = f.shape[0]
    count = 0
    for i in range(i0, i1):
        for j in range(j0, j1):
            if not nozzle[i, j]:
                continue
            count += 1
            for k in range(q):
                f[k, i, j] += 3.0 * w[k] * (c[k, 0] * jx + c[k, 1] * jy)
    return count


@dataclass
class ControlStepRecord:
    """What happened during one control step (physical units, per unit depth)."""

    lbm_steps: int
    """LBM steps done."""
    lattice_updates: int
    """Lattice-node updates done (solver count)."""
    fluid_angular_impulse: float
    """Integral of the fluid torque on the box over the step (N·m·s/m)."""
    jet_angular_impulse: float
    """Integral of the jet reaction torque on the box over the step (N·m·s/m)."""
    diverged: bool
    """True when the solver diverged (box state then kept at its last finite value)."""


class JetBoxCoupling:
    """The fluid solver, the box and their coupling for one resolution level.

    Args:
        spec: the level (grid, dt, steps per control step), from :func:`ladders.level_spec`.
        params: physical parameters.
        device: LBM device ("numpy", "cpu" or "cuda").
        dtype: population dtype of the solver.
    """

    def __init__(
        self,
        spec: LevelSpec,
        params: JetFlowParams,
        device: str = "cpu",
        dtype: type = np.float32,
    ) -> None:
        from mlprl.lbm import LBM, UnitConversion

        self.spec = spec
        self.params = params
        self.device = device
        self.units = UnitConversion(
            dim=2,
            characteristic_length_pu=params.domain_x_m,
            characteristic_length_lu=float(spec.nx),
            characteristic_velocity_pu=params.jet_speed_max_m_s,
            characteristic_velocity_lu=spec.jet_velocity_lu,
            viscosity_pu=params.kinematic_viscosity_m2_s,
            density_pu=params.air_density_kg_m3,
        )
        shape = spec.grid
        self.sim = LBM(
            lattice="D2Q9",
            shape=shape,
            tau=self.units.tau,
            collision=params.collision,
            dtype=dtype,
            device=device,
            smagorinsky_constant=params.smagorinsky_constant,
        )
        for face in FACES_2D:
            self.sim.set_face(face, params.boundary_kind)
        box = params.box
        self.geometry = body_geometry_lu(
            shape, spec.dx_m, box.length_m, box.height_m, params.nozzle_depth_m,
            params.nozzle_width_m,
        )
        self.region = self.geometry.region(shape)
        self.pivot_lu = (self.geometry.cx, self.geometry.cy)
        self.box = PinnedBox(box)
        lattice = self.sim.lattice
        self._c = np.ascontiguousarray(lattice.c, dtype=np.float64)
        self._w = np.ascontiguousarray(lattice.w, dtype=np.float64)
        self._host_source = device in ("cpu", "numpy")
        self.solid = np.zeros(shape, dtype=bool)
        self.wall_velocity = np.zeros((2, *shape), dtype=dtype)
        self.nozzle = np.zeros(shape, dtype=bool)
        self._nozzle_count = 0
        self._nozzle_sum = (0.0, 0.0)
        self._mask_angle = 0.0
        self._force_nozzle = (0, (0.0, 0.0), 0.0, 0.0)
        self.jet_speed_m_s = 0.0
        self.jet_deflection_rad = 0.0
        # force per unit depth (N/m) = force_lu * this
        self._force_to_pu = params.air_density_kg_m3 * spec.dx_m**3 / spec.dt_s**2
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def reset(self, angle_rad: float = 0.0, angular_velocity_rad_s: float = 0.0) -> None:
        """Air at rest (density 1), box in the given state, jet off."""
        self.box.reset(angle_rad, angular_velocity_rad_s)
        self.jet_speed_m_s = 0.0
        self.jet_deflection_rad = 0.0
        self.sim.force = None
        self._rasterise()
        # mask first, then the rest state everywhere: nodes the previous episode's box covered
        # must not be refilled with its old wall velocity
        self.sim.set_solid(self.solid, self.wall_velocity, region=self.region.slices)
        self.sim.initialize(rho=1.0)

    def state_dict(self) -> dict:
        """Explicit state: solver, box, jet and body masks (copies)."""
        return {
            "sim": self.sim.state_dict(),
            "box": self.box.state_dict(),
            "jet_speed_m_s": self.jet_speed_m_s,
            "jet_deflection_rad": self.jet_deflection_rad,
            "mask_angle": self._mask_angle,
            "nozzle_count": self._nozzle_count,
            "nozzle_sum": self._nozzle_sum,
            "force_nozzle": self._force_nozzle,
            "solid": self.solid.copy(),
            "wall_velocity": self.wall_velocity.copy(),
            "nozzle": self.nozzle.copy(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` of a coupling on the same grid."""
        if state["solid"].shape != self.solid.shape:
            raise ValueError(
                f"state is for grid {state['solid'].shape}, this coupling has {self.solid.shape}"
            )
        self.sim.load_state_dict(state["sim"])
        self.box.load_state_dict(state["box"])
        self.jet_speed_m_s = float(state["jet_speed_m_s"])
        self.jet_deflection_rad = float(state["jet_deflection_rad"])
        self._mask_angle = float(state["mask_angle"])
        self._nozzle_count = int(state["nozzle_count"])
        self._nozzle_sum = tuple(state["nozzle_sum"])
        self._force_nozzle = tuple(state["force_nozzle"])
        self.solid[:] = state["solid"]
        self.wall_velocity[:] = state["wall_velocity"]
        self.nozzle[:] = state["nozzle"]

    @property
    def jet_direction_rad(self) -> float:
        """Jet direction in the global frame, θ + φ."""
        return self.box.angle_rad + self.jet_deflection_rad

    def nozzle_exit_m(self) -> tuple[float, float]:
        """Centre of the box's +ξ end face (the nozzle exit) in metres from the lower-left corner."""
        p, th = self.params, self.box.angle_rad
        lever = 0.5 * p.box.length_m
        return (
            0.5 * p.domain_x_m + lever * math.cos(th),
            0.5 * p.domain_y_m + lever * math.sin(th),
        )

    def jet_force_lu(self) -> tuple[float, float]:
        """Total jet force on the air per LBM step (lattice units, global axes)."""
        thrust_lu = self.params.jet_thrust_n_per_m(self.jet_speed_m_s) / self._force_to_pu
        direction = self.jet_direction_rad
        return thrust_lu * math.cos(direction), thrust_lu * math.sin(direction)

    # -- stepping ---------------------------------------------------------------------------
    def _rasterise(self, region=None) -> None:
        """Rasterise at the box's current angle over ``region`` (default: the fixed full region)."""
        g = self.geometry
        r = self.region if region is None else region
        self._mask_angle = self.box.angle_rad
        n_solid, n_noz, sx, sy = rasterise_body(
            self.solid,
            self.wall_velocity,
            self.nozzle,
            r.i0,
            r.i1,
            r.j0,
            r.j1,
            g.cx,
            g.cy,
            self.box.angle_rad,
            self.box.angular_velocity_rad_s * self.spec.dt_s,
            g.half_length,
            g.half_height,
            g.nozzle_depth,
            g.nozzle_half_width,
        )
        self._nozzle_count = int(n_noz)
        self._nozzle_sum = (float(sx), float(sy))

    def _set_cuda_force(self, jet_on: bool) -> None:
        """Jet as the core's Guo body force on the current nozzle nodes (held for a control step)."""
        fx, fy = self.jet_force_lu()
        self._force_nozzle = (self._nozzle_count, self._nozzle_sum, fx, fy)
        if not jet_on or self._nozzle_count == 0:
            self.sim.force = None
            return
        force = np.zeros((2, *self.spec.grid), dtype=np.float64)
        force[0][self.nozzle] = fx / self._nozzle_count
        force[1][self.nozzle] = fy / self._nozzle_count
        self.sim.force = force

    def advance(self, deflection_rad: float, speed_m_s: float) -> ControlStepRecord:
        """One control step with the jet at deflection φ (rad, relative to the box) and speed v."""
        if not (math.isfinite(deflection_rad) and math.isfinite(speed_m_s)) or speed_m_s < 0:
            raise ValueError(
                f"deflection_rad must be finite and speed_m_s finite >= 0, got {deflection_rad!r},"
                f" {speed_m_s!r}"
            )
        self.jet_speed_m_s = float(speed_m_s)
        self.jet_deflection_rad = float(deflection_rad)
        sim, box, dt, units = self.sim, self.box, self.spec.dt_s, self.units
        jet_on = self.jet_speed_m_s > 0.0
        updates0 = sim.node_updates
        fluid_impulse = jet_impulse = 0.0
        steps = 0
        diverged = False
        if not self._host_source:
            self._rasterise()
            self._set_cuda_force(jet_on)
        for _ in range(self.spec.lbm_steps_per_control_step):
            # the step region covers the previous mask (cleared) and the new one (written)
            r = self.geometry.step_region(self.spec.grid, self._mask_angle, box.angle_rad)
            region = r.slices
            self._rasterise(r)
            sim.set_solid(self.solid, self.wall_velocity, region=region)
            try:
                sim.step(1)
            except SimulationDiverged:
                diverged = True
                break
            steps += 1
            _, torque_lu = sim.momentum_exchange(self.solid, self.pivot_lu, region=region)
            tau_fluid = units.torque_to_pu(float(torque_lu))
            tau_jet = 0.0
            if self._host_source:
                n, (sx, sy) = self._nozzle_count, self._nozzle_sum
                fx, fy = self.jet_force_lu()
            else:
                n, (sx, sy), fx, fy = self._force_nozzle
            if jet_on and n > 0:
                if self._host_source:
                    add_nozzle_momentum(sim.f, self.nozzle, r.i0, r.i1, r.j0, r.j1, self._c,
                                        self._w, fx / n, fy / n)
                # torque of the force on the air about the pivot: Σ r_n × (F/n); box gets minus
                tau_jet = -units.torque_to_pu((sx * fy - sy * fx) / n)
            if not (math.isfinite(tau_fluid) and math.isfinite(tau_jet)):
                diverged = True
                break
            box.advance(tau_fluid + tau_jet, dt)
            fluid_impulse += tau_fluid * dt
            jet_impulse += tau_jet * dt
        return ControlStepRecord(
            lbm_steps=steps,
            lattice_updates=int(sim.node_updates - updates0),
            fluid_angular_impulse=fluid_impulse,
            jet_angular_impulse=jet_impulse,
            diverged=diverged,
        )

    def speed_field_m_s(self) -> np.ndarray:
        """Velocity magnitude per node (m/s), zero inside the box."""
        _, u = self.sim.macroscopic()
        speed = np.sqrt(np.sum(np.asarray(u, dtype=np.float64) ** 2, axis=0))
        speed *= self.spec.dx_m / self.spec.dt_s
        speed[self.solid] = 0.0
        return speed
