"""Resolution levels of the jet task: named ladders and the lattice units of one grid.

Every level is the same physical problem (``JetFlowParams``) on a different grid over the same
1 m x 2 m domain. Cells are square, ``dx = domain_x / nx = domain_y / ny``. Time follows acoustic
scaling: the maximum jet speed is ``jet_velocity_lu`` (0.1) in lattice units, so

    dt = jet_velocity_lu * dx / jet_speed_max,   steps = ceil(control_dt / dt),

and the time step is then shortened to ``control_dt / steps`` (an integer number of LBM steps per
control step; the jet's lattice velocity is at most 0.1). Halving dx halves dt: 32 / 64 / 128 LBM
steps per control step on 64x128 / 128x256 / 256x512, and each level costs about 8x the previous
one (4x the cells, 2x the steps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mlprl.envs.jfc.params import JetFlowParams

LADDERS: dict[str, tuple[tuple[int, int], ...]] = {
    "paper": ((250, 500), (500, 1000), (1000, 2000)),
    "cpu": ((64, 128), (128, 256), (256, 512)),
    "tiny": ((32, 64), (64, 128)),
}
"""Named ladders, grids (nx, ny) coarse to fine (level 0 = coarsest)."""

MIN_CELLS_X = 16
"""Smallest nx accepted: the 0.1 m box must span at least ~2 cells across."""


def resolve_grid(
    grid: tuple[int, int] | None, ladder: str | None, level: int | None
) -> tuple[int, int]:
    """The grid of an env given either ``grid`` or ``ladder`` (+ ``level``, default the finest)."""
    if grid is not None:
        if ladder is not None or level is not None:
            raise ValueError("give either grid or ladder/level, not both")
        try:
            nx, ny = (int(g) for g in grid)
        except (TypeError, ValueError):
            raise ValueError(f"grid must be a pair of integers (nx, ny), got {grid!r}") from None
        return nx, ny
    ladder = "cpu" if ladder is None else ladder
    if ladder not in LADDERS:
        raise ValueError(f"ladder must be one of {sorted(LADDERS)}, got {ladder!r}")
    levels = LADDERS[ladder]
    level = len(levels) - 1 if level is None else level
    if not (isinstance(level, (int,)) and 0 <= level < len(levels)):
        raise ValueError(f"level must be an integer in [0, {len(levels) - 1}], got {level!r}")
    return levels[level]


@dataclass(frozen=True)
class LevelSpec:
    """Lattice units and cost of the jet task on one grid (derived, read-only)."""

    nx: int
    """Cells along x (1 m)."""
    ny: int
    """Cells along y (2 m)."""
    dx_m: float
    """Cell size."""
    dt_s: float
    """LBM time step."""
    lbm_steps_per_control_step: int
    """LBM steps per control step (control_dt / dt)."""
    viscosity_lu: float
    """Molecular kinematic viscosity in lattice units, ν dt / dx²."""
    tau: float
    """Molecular relaxation time 0.5 + 3 ν_lu (the LES collision adds eddy viscosity)."""
    jet_velocity_lu: float
    """Lattice velocity of the maximum jet speed."""
    reynolds_jet: float
    """Jet Reynolds number v_max w / ν (physical, the same at every level)."""

    @property
    def grid(self) -> tuple[int, int]:
        return (self.nx, self.ny)

    @property
    def cells(self) -> int:
        return self.nx * self.ny

    @property
    def lattice_updates_per_control_step(self) -> int:
        """Node updates per control step: cells x LBM steps."""
        return self.cells * self.lbm_steps_per_control_step

    def length_to_lu(self, length_m: float) -> float:
        return length_m / self.dx_m

    def velocity_to_lu(self, velocity_m_s: float) -> float:
        return velocity_m_s * self.dt_s / self.dx_m

    def torque_to_pu(self, torque_lu: float, density_kg_m3: float) -> float:
        """Torque per unit depth (N·m/m) from lattice units (mass unit ρ dx³ per cell of depth dx)."""
        return torque_lu * density_kg_m3 * self.dx_m**4 / self.dt_s**2

    def as_dict(self) -> dict[str, float | int]:
        return {
            "nx": self.nx,
            "ny": self.ny,
            "dx_m": self.dx_m,
            "dt_s": self.dt_s,
            "lbm_steps_per_control_step": self.lbm_steps_per_control_step,
            "lattice_updates_per_control_step": self.lattice_updates_per_control_step,
            "viscosity_lu": self.viscosity_lu,
            "tau": self.tau,
            "jet_velocity_lu": self.jet_velocity_lu,
        }


def level_spec(grid: tuple[int, int], params: JetFlowParams | None = None) -> LevelSpec:
    """Lattice units of ``grid`` (nx, ny) for ``params``; cells must be square."""
    params = params or JetFlowParams()
    nx, ny = (int(g) for g in grid)
    if nx < MIN_CELLS_X:
        raise ValueError(f"grid[0] (nx) must be >= {MIN_CELLS_X}, got {nx}")
    dx = params.domain_x_m / nx
    if abs(ny * dx - params.domain_y_m) > 1e-9 * params.domain_y_m:
        expected = round(params.domain_y_m / dx)
        raise ValueError(
            f"grid must have square cells over {params.domain_x_m} m x {params.domain_y_m} m: "
            f"for nx={nx}, grid[1] (ny) must be {expected}, got {ny}"
        )
    dt_acoustic = params.jet_velocity_lu * dx / params.jet_speed_max_m_s
    steps = max(1, math.ceil(params.control_dt_s / dt_acoustic - 1e-9))
    dt = params.control_dt_s / steps
    nu_lu = params.kinematic_viscosity_m2_s * dt / dx**2
    return LevelSpec(
        nx=nx,
        ny=ny,
        dx_m=dx,
        dt_s=dt,
        lbm_steps_per_control_step=steps,
        viscosity_lu=nu_lu,
        tau=0.5 + 3.0 * nu_lu,
        jet_velocity_lu=params.jet_speed_max_m_s * dt / dx,
        reynolds_jet=params.jet_speed_max_m_s
        * params.nozzle_width_m
        / params.kinematic_viscosity_m2_s,
    )
