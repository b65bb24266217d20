"""Rasterisation of the rotated box and its nozzle onto the lattice, over a fixed bounding region.

Lattice coordinates: node (i, j) has its centre at ((i + 1/2) dx, (j + 1/2) dx); the pivot is the
domain centre (nx/2, ny/2) dx, i.e. at node-index coordinates ``(cx, cy) = (nx/2 - 1/2, ny/2 - 1/2)``.
The horizontal mirror line y = ny dx / 2 maps node j to node ``ny - 1 - j`` exactly, so a node's
offset ``dy = j - cy`` from the pivot maps to exactly ``-dy`` in floating point.

Box frame: ``ξ = dx cos θ + dy sin θ`` (along the long axis), ``η = -dx sin θ + dy cos θ``.

- Solid: ``|ξ| <= L/2`` and ``|η| <= H/2`` (node centre inside the closed rectangle). The test is
  even in η and the mirrored node has bit-identical ξ and exactly negated η (products and sums of
  exactly negated operands round symmetrically), so the mask of (θ, mirrored grid) is exactly the
  mirror of the mask at -θ.
- Wall velocity at solid nodes: the rigid rotation ``ω × r = (-ω dy, ω dx)`` (lattice units).
- Nozzle: fluid nodes with ``L/2 < ξ <= L/2 + depth`` and ``|η| <= w/2``: a strip in front of the
  +ξ end face, on the box's axis (the mirror line at θ = 0), where the jet is driven
  (:mod:`coupling`). (A strip turned with the jet was tried: on 32x64 its 1.3-cell width
  rasterises badly at large deflections and the levels disagreed far more.)

Regions. :meth:`BodyGeometryLU.region` is the fixed node rectangle containing the disc swept by
box and nozzle at every angle (plus a two-cell margin). Each LBM step works on a tighter one,
:meth:`BodyGeometryLU.step_region`: the bounding rectangle of the body at the previous and the new
angle (plus the margin), so that one kernel pass over it both clears the previous mask and writes
the new one. The cost per step is O(body), independent of the grid. :func:`rasterise_step` does
both (step region and rasterisation) in one compiled call, the per-LBM-step fast path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

REGION_MARGIN_CELLS = 2
"""Extra cells around the swept disc (room for the moving-wall refill and momentum exchange)."""


@dataclass(frozen=True)
class BodyRegion:
    """Fixed node rectangle ``[i0, i1) x [j0, j1)`` containing the body at any angle."""

    i0: int
    i1: int
    j0: int
    j1: int

    @property
    def slices(self) -> tuple[slice, slice]:
        return (slice(self.i0, self.i1), slice(self.j0, self.j1))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.i1 - self.i0, self.j1 - self.j0)


@dataclass(frozen=True)
class BodyGeometryLU:
    """Box and nozzle in lattice units (cells), about the pivot at node coordinates (cx, cy)."""

    cx: float
    """Pivot x in node-index coordinates (nx/2 - 1/2)."""
    cy: float
    """Pivot y in node-index coordinates (ny/2 - 1/2)."""
    half_length: float
    """L/2 in cells."""
    half_height: float
    """H/2 in cells."""
    nozzle_depth: float
    """Nozzle strip depth in cells."""
    nozzle_half_width: float
    """w/2 in cells."""
    radius: float
    """Radius of the disc swept by box and nozzle, in cells."""

    def region(self, shape: tuple[int, int]) -> BodyRegion:
        """The bounding node rectangle of the swept disc, clipped to the grid (mirror-symmetric)."""
        nx, ny = shape
        r = self.radius + REGION_MARGIN_CELLS
        i0 = max(0, math.floor(self.cx - r))
        i1 = min(nx, math.ceil(self.cx + r) + 1)
        j0 = max(0, math.floor(self.cy - r))
        j1 = min(ny, math.ceil(self.cy + r) + 1)
        if i0 == 0 or j0 == 0 or i1 == nx or j1 == ny:
            raise ValueError(
                f"the body (radius {self.radius:.1f} cells) does not fit inside the grid {shape}"
            )
        return BodyRegion(i0, i1, j0, j1)


    def step_region(
        self, shape: tuple[int, int], angle_old: float, angle_new: float
    ) -> BodyRegion:
        """Bounding node rectangle of box and nozzle at both angles, plus the margin (clipped)."""
        nx, ny = shape
        i0, i1, j0, j1 = step_bounds(
            nx, ny, self.cx, self.cy, angle_old, angle_new, self.half_length, self.half_height,
            self.nozzle_depth, self.nozzle_half_width, REGION_MARGIN_CELLS,
        )
        return BodyRegion(int(i0), int(i1), int(j0), int(j1))


@numba.njit(cache=True)
def step_bounds(
    nx, ny, cx, cy, angle_old, angle_new, half_length, half_height, nozzle_depth,
    nozzle_half_width, margin,
):
    """``(i0, i1, j0, j1)`` of :meth:`BodyGeometryLU.step_region` (the box's four corners and
    the nozzle's two outer corners at both angles, plus ``margin`` cells, clipped to one node
    inside the grid)."""
    a = half_length
    b = half_height
    tip = a + nozzle_depth
    hw = nozzle_half_width
    xmin = math.inf
    xmax = -math.inf
    ymin = math.inf
    ymax = -math.inf
    for k in range(2):
        angle = angle_old if k == 0 else angle_new
        c = math.cos(angle)
        s = math.sin(angle)
        for m in range(6):
            if m < 4:
                xi = a if m < 2 else -a
                eta = b if m % 2 == 0 else -b
            else:
                xi = tip
                eta = hw if m == 4 else -hw
            x = xi * c - eta * s
            y = xi * s + eta * c
            xmin = min(xmin, x)
            xmax = max(xmax, x)
            ymin = min(ymin, y)
            ymax = max(ymax, y)
    i0 = max(1, int(math.floor(cx + xmin)) - margin)
    i1 = min(nx - 1, int(math.ceil(cx + xmax)) + margin + 1)
    j0 = max(1, int(math.floor(cy + ymin)) - margin)
    j1 = min(ny - 1, int(math.ceil(cy + ymax)) + margin + 1)
    return i0, i1, j0, j1


def body_geometry_lu(
    shape: tuple[int, int],
    dx_m: float,
    length_m: float,
    height_m: float,
    nozzle_depth_m: float,
    nozzle_width_m: float,
) -> BodyGeometryLU:
    """Box and nozzle sizes in cells for a grid of ``shape`` with cell size ``dx_m``."""
    nx, ny = shape
    a, b = 0.5 * length_m / dx_m, 0.5 * height_m / dx_m
    depth, half_w = nozzle_depth_m / dx_m, 0.5 * nozzle_width_m / dx_m
    radius = max(math.hypot(a, b), math.hypot(a + depth, half_w))
    return BodyGeometryLU(
        cx=0.5 * nx - 0.5,
        cy=0.5 * ny - 0.5,
        half_length=a,
        half_height=b,
        nozzle_depth=depth,
        nozzle_half_width=half_w,
        radius=radius,
    )


@numba.njit(cache=True)
def rasterise_body(
    solid,
    wall_velocity,
    nozzle,
    i0,
    i1,
    j0,
    j1,
    cx,
    cy,
    angle,
    omega_lu,
    half_length,
    half_height,
    nozzle_depth,
    nozzle_half_width,
):
    """Write box mask, wall velocity and nozzle mask over the region ``[i0,i1) x [j0,j1)``.

    Arrays are full-grid: ``solid``/``nozzle`` bool (nx, ny), ``wall_velocity`` (2, nx, ny).
    ``omega_lu`` is the angular velocity in radians per LBM step. Returns (solid count, nozzle
    count).
    """
    c = math.cos(angle)
    s = math.sin(angle)
    n_solid = 0
    n_nozzle = 0
    for i in range(i0, i1):
        dxn = i - cx
        for j in range(j0, j1):
            dyn = j - cy
            xi = dxn * c + dyn * s
            eta = -(dxn * s) + dyn * c
            inside = abs(xi) <= half_length and abs(eta) <= half_height
            solid[i, j] = inside
            if inside:
                wall_velocity[0, i, j] = -(omega_lu * dyn)
                wall_velocity[1, i, j] = omega_lu * dxn
                n_solid += 1
                nozzle[i, j] = False
            else:
                wall_velocity[0, i, j] = 0.0
                wall_velocity[1, i, j] = 0.0
                noz = (
                    xi > half_length
                    and xi <= half_length + nozzle_depth
                    and abs(eta) <= nozzle_half_width
                )
                nozzle[i, j] = noz
                if noz:
                    n_nozzle += 1
    return n_solid, n_nozzle


def rasterise_body_reference(
    shape: tuple[int, int], geom: BodyGeometryLU, angle: float
) -> tuple[np.ndarray, np.ndarray]:
    """Full-grid NumPy reference of the solid and nozzle masks (for tests)."""
    i = np.arange(shape[0], dtype=np.float64)[:, None] - geom.cx
    j = np.arange(shape[1], dtype=np.float64)[None, :] - geom.cy
    c, s = math.cos(angle), math.sin(angle)
    xi = i * c + j * s
    eta = -(i * s) + j * c
    solid = (np.abs(xi) <= geom.half_length) & (np.abs(eta) <= geom.half_height)
    nozzle = (
        ~solid
        & (xi > geom.half_length)
        & (xi <= geom.half_length + geom.nozzle_depth)
        & (np.abs(eta) <= geom.nozzle_half_width)
    )
    return solid, nozzle


@numba.njit(cache=True)
def rasterise_step(
    solid,
    wall_velocity,
    nozzle,
    edge,
    cx,
    cy,
    angle_old,
    angle_new,
    omega_lu,
    half_length,
    half_height,
    nozzle_depth,
    nozzle_half_width,
):
    """One LBM step's body update in one call: the step region of ``angle_old`` -> ``angle_new``
    (:func:`step_bounds`), :func:`rasterise_body` at ``angle_new`` over it, and over the region
    the boundary mask ``edge`` (bool (nx, ny)): solid nodes with a non-solid node among their
    eight neighbours (the only solid nodes that have fluid links).

    Returns ``(i0, i1, j0, j1, n_solid, n_nozzle, ci0, ci1, cj0, cj1)``, the last four the
    bounding box of the nodes whose solid state changed (``ci1 == ci0`` when none did).
    """
    nx, ny = solid.shape
    i0, i1, j0, j1 = step_bounds(
        nx, ny, cx, cy, angle_old, angle_new, half_length, half_height, nozzle_depth,
        nozzle_half_width, REGION_MARGIN_CELLS,
    )
    ci0 = i1
    ci1 = i0
    cj0 = j1
    cj1 = j0
    for i in range(i0, i1):
        for j in range(j0, j1):
            edge[i, j] = solid[i, j]  # old mask, kept to find the changes
    n_solid, n_nozzle = rasterise_body(
        solid, wall_velocity, nozzle, i0, i1, j0, j1, cx, cy, angle_new, omega_lu, half_length,
        half_height, nozzle_depth, nozzle_half_width,
    )
    for i in range(i0, i1):
        for j in range(j0, j1):
            if edge[i, j] != solid[i, j]:
                ci0 = min(ci0, i)
                ci1 = max(ci1, i + 1)
                cj0 = min(cj0, j)
                cj1 = max(cj1, j + 1)
    # the region lies at least one node inside the grid (step_bounds), so no neighbour wraps
    for i in range(i0, i1):
        for j in range(j0, j1):
            on_edge = False
            if solid[i, j]:
                for di in range(-1, 2):
                    for dj in range(-1, 2):
                        if not solid[i + di, j + dj]:
                            on_edge = True
            edge[i, j] = on_edge
    if ci1 <= ci0:
        ci0 = ci1 = i0
        cj0 = cj1 = j0
    return i0, i1, j0, j1, n_solid, n_nozzle, ci0, ci1, cj0, cj1
