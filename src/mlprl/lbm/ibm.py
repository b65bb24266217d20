"""Immersed boundary method: smoothed delta kernels, interpolation, spreading, direct forcing.

Everything here works in lattice units (node spacing 1, time step 1) on plain numpy arrays, so it
is independent of the solver that owns the fluid: a vector field has shape ``(d, nx, ny, nz)``
(structure of arrays, as :class:`mlprl.lbm.LBM`), node ``(i, j, k)`` sits at lattice coordinate
``(i, j, k)``, and Lagrangian markers are points ``X_m`` (shape ``(M, 3)``) in the same coordinates.

Kernels (Peskin 2002, "The immersed boundary method", Acta Numerica 11, section 6):

- ``"peskin4"``: the 4-point kernel, support 4 nodes per axis,
  ``phi(r) = (3 - 2|r| + sqrt(1 + 4|r| - 4 r^2)) / 8`` for ``|r| <= 1`` and
  ``(5 - 2|r| - sqrt(-7 + 12|r| - 4 r^2)) / 8`` for ``1 <= |r| <= 2``.
- ``"peskin3"``: the 3-point kernel of Roma, Peskin & Berger (1999, J. Comput. Phys. 153),
  ``(1 + sqrt(1 - 3 r^2)) / 3`` for ``|r| <= 1/2`` and ``(5 - 3|r| - sqrt(1 - 3(1 - |r|)^2)) / 6``
  for ``1/2 <= |r| <= 3/2``.

Both satisfy the discrete partition of unity ``sum_i phi(x - i) = 1`` and the first-moment
condition ``sum_i (x - i) phi(x - i) = 0`` for every ``x``; the 3-D kernel is the product
``delta(x) = phi(x) phi(y) phi(z)``. Interpolation ``U_m = sum_x u(x) delta(x - X_m)`` and spreading
``f(x) = sum_m F_m dV_m delta(x - X_m)`` use the same weights, so they are adjoint:
``sum_x f . u = sum_m dV_m F_m . U_m`` and ``sum_x f = sum_m dV_m F_m`` to round-off (tested in
``tests/test_ibm.py``).

Direct forcing (Uhlmann 2005, J. Comput. Phys. 209, "An immersed boundary method with direct
forcing for the simulation of particulate flows"; in its LBM form with Guo forcing, e.g. Kang &
Hassan 2011, Int. J. Numer. Meth. Fluids 66): with ``u*`` the fluid velocity without the new
force, the marker force density ``F_m = 2 rho_m (V_m - U*_m)`` (lattice units, dt = 1; the factor 2
because the Guo-forced velocity is ``u* + F / (2 rho)``) is spread to the fluid, and ``-F_m dV_m``
acts on the body. ``iterations > 1`` repeats the correction on the forced velocity (the
multi-direct forcing of Luo, Wang, Fan & Cen 2007, Phys. Rev. E 76), which sharpens the no-slip
condition where kernels of neighbouring markers overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

__all__ = [
    "KERNELS",
    "DirectForcing",
    "DirectForcingConfig",
    "delta_1d",
    "interpolate",
    "kernel_half_width",
    "spread",
    "streamed_moments_at_markers",
]

KERNELS = {"peskin4": 0, "peskin3": 1}
"""Delta-kernel names and their internal ids."""

_HALF_WIDTH = {0: 2.0, 1: 1.5}


def _kernel_id(kernel: str) -> int:
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {sorted(KERNELS)}, got {kernel!r}")
    return KERNELS[kernel]


def kernel_half_width(kernel: str) -> float:
    """Half width of the kernel's support in nodes (2 for ``peskin4``, 1.5 for ``peskin3``)."""
    return _HALF_WIDTH[_kernel_id(kernel)]


@numba.njit(cache=True, inline="always")
def _phi(r: float, kid: int) -> float:
    a = abs(r)
    if kid == 0:
        if a < 1.0:
            return (3.0 - 2.0 * a + np.sqrt(max(1.0 + 4.0 * a - 4.0 * a * a, 0.0))) * 0.125
        if a < 2.0:
            return (5.0 - 2.0 * a - np.sqrt(max(-7.0 + 12.0 * a - 4.0 * a * a, 0.0))) * 0.125
        return 0.0
    if a < 0.5:
        return (1.0 + np.sqrt(max(1.0 - 3.0 * a * a, 0.0))) / 3.0
    if a < 1.5:
        b = 1.0 - a
        return (5.0 - 3.0 * a - np.sqrt(max(1.0 - 3.0 * b * b, 0.0))) / 6.0
    return 0.0


@numba.njit(cache=True)
def _phi_array(r: np.ndarray, kid: int) -> np.ndarray:
    out = np.empty(r.shape[0])
    for i in range(r.shape[0]):
        out[i] = _phi(r[i], kid)
    return out


def delta_1d(r: np.ndarray, kernel: str = "peskin4") -> np.ndarray:
    """The 1-D kernel ``phi(r)`` at distances ``r`` (in nodes), float64, same shape as ``r``."""
    kid = _kernel_id(kernel)
    r = np.asarray(r, dtype=np.float64)
    return _phi_array(r.reshape(-1), kid).reshape(r.shape)


@numba.njit(cache=True, inline="always")
def _stencil(x: float, kid: int, w: np.ndarray) -> int:
    """Fill ``w[0:4]`` with the weights of nodes ``i0 .. i0 + 3`` and return ``i0``."""
    i0 = int(np.floor(x)) - 1
    for a in range(4):
        w[a] = _phi(x - (i0 + a), kid)
    return i0


@numba.njit(cache=True)
def _interpolate(field: np.ndarray, pos: np.ndarray, kid: int, out: np.ndarray) -> None:
    d = field.shape[0]
    wx = np.empty(4)
    wy = np.empty(4)
    wz = np.empty(4)
    for m in range(pos.shape[0]):
        i0 = _stencil(pos[m, 0], kid, wx)
        j0 = _stencil(pos[m, 1], kid, wy)
        k0 = _stencil(pos[m, 2], kid, wz)
        for c in range(d):
            acc = 0.0
            for a in range(4):
                if wx[a] == 0.0:
                    continue
                for b in range(4):
                    wab = wx[a] * wy[b]
                    if wab == 0.0:
                        continue
                    for e in range(4):
                        if wz[e] != 0.0:
                            acc += wab * wz[e] * field[c, i0 + a, j0 + b, k0 + e]
            out[m, c] = acc


@numba.njit(cache=True)
def _spread(values: np.ndarray, weight: np.ndarray, pos: np.ndarray, kid: int, out: np.ndarray):
    d = out.shape[0]
    wx = np.empty(4)
    wy = np.empty(4)
    wz = np.empty(4)
    for m in range(pos.shape[0]):
        i0 = _stencil(pos[m, 0], kid, wx)
        j0 = _stencil(pos[m, 1], kid, wy)
        k0 = _stencil(pos[m, 2], kid, wz)
        for a in range(4):
            if wx[a] == 0.0:
                continue
            for b in range(4):
                wab = wx[a] * wy[b] * weight[m]
                if wab == 0.0:
                    continue
                for e in range(4):
                    if wz[e] != 0.0:
                        wabe = wab * wz[e]
                        for c in range(d):
                            out[c, i0 + a, j0 + b, k0 + e] += wabe * values[m, c]


def _check_positions(pos_lu: np.ndarray, shape: tuple[int, ...], kernel: str) -> np.ndarray:
    pos = np.ascontiguousarray(pos_lu, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos_lu must have shape (M, 3), got {pos.shape}")
    if len(shape) != 3:
        raise ValueError(f"the field must be 3-D (d, nx, ny, nz), got spatial shape {shape}")
    if pos.shape[0] == 0:
        return pos
    if not np.all(np.isfinite(pos)):
        raise ValueError("pos_lu must be finite")
    h = kernel_half_width(kernel)
    lo = pos.min(axis=0)
    hi = pos.max(axis=0)
    upper = np.asarray(shape, dtype=np.float64) - 1.0 - h
    if np.any(lo < h) or np.any(hi > upper):
        raise ValueError(
            f"pos_lu must keep the kernel support inside the grid: each coordinate in "
            f"[{h}, n - 1 - {h}] for shape {shape}; got min {lo.tolist()}, max {hi.tolist()}"
        )
    return pos


def interpolate(field: np.ndarray, pos_lu: np.ndarray, kernel: str = "peskin4") -> np.ndarray:
    """Field values at the markers: ``U_m = sum_x field(x) delta(x - X_m)``.

    Args:
        field: ``(d, nx, ny, nz)`` array (any float dtype).
        pos_lu: ``(M, 3)`` marker positions in lattice coordinates; every marker must keep its
            kernel support inside the grid (ValueError otherwise).
        kernel: ``"peskin4"`` or ``"peskin3"``.

    Returns:
        ``(M, d)`` float64 array.
    """
    field = np.asarray(field)
    if field.ndim != 4:
        raise ValueError(f"field must have shape (d, nx, ny, nz), got {field.shape}")
    pos = _check_positions(pos_lu, field.shape[1:], kernel)
    out = np.zeros((pos.shape[0], field.shape[0]))
    _interpolate(field, pos, _kernel_id(kernel), out)
    return out


def spread(
    values: np.ndarray,
    pos_lu: np.ndarray,
    out: np.ndarray,
    weight: np.ndarray | None = None,
    kernel: str = "peskin4",
) -> np.ndarray:
    """Add ``sum_m weight_m values_m delta(x - X_m)`` into ``out`` (in place) and return it.

    Args:
        values: ``(M, d)`` marker quantities (e.g. force densities).
        pos_lu: ``(M, 3)`` marker positions in lattice coordinates (support inside the grid).
        out: ``(d, nx, ny, nz)`` float array to accumulate into.
        weight: ``(M,)`` marker volumes ``dV_m`` in lattice units (default 1).
        kernel: ``"peskin4"`` or ``"peskin3"``.
    """
    if out.ndim != 4:
        raise ValueError(f"out must have shape (d, nx, ny, nz), got {out.shape}")
    pos = _check_positions(pos_lu, out.shape[1:], kernel)
    values = np.ascontiguousarray(values, dtype=np.float64)
    if values.shape != (pos.shape[0], out.shape[0]):
        raise ValueError(f"values must have shape {(pos.shape[0], out.shape[0])}, got {values.shape}")
    if weight is None:
        weight = np.ones(pos.shape[0])
    weight = np.ascontiguousarray(weight, dtype=np.float64)
    if weight.shape != (pos.shape[0],):
        raise ValueError(f"weight must have shape ({pos.shape[0]},), got {weight.shape}")
    _spread(values, weight, pos, _kernel_id(kernel), out)
    return out


@dataclass(frozen=True)
class DirectForcingConfig:
    """Settings of the direct-forcing immersed boundary."""

    kernel: str = "peskin4"
    """Delta kernel: ``"peskin4"`` (4-point, smoother) or ``"peskin3"`` (3-point, cheaper)."""
    iterations: int = 1
    """Direct-forcing passes per fluid step (1 = Uhlmann 2005; more = multi-direct forcing)."""

    def __post_init__(self) -> None:
        _kernel_id(self.kernel)
        if not isinstance(self.iterations, int) or not 1 <= self.iterations <= 10:
            raise ValueError(f"iterations must be an integer in [1, 10], got {self.iterations!r}")


class DirectForcing:
    """Direct-forcing IB for one fluid step (see the module docstring for the equations).

    Usage per fluid step: ``force_field, marker_force = ib.compute(u_m, rho_m, pos, vel, dV)``
    with ``u_m, rho_m`` the unforced fluid velocity and density at the markers (e.g. from
    :func:`interpolate` or :func:`streamed_moments_at_markers`); set ``force_field`` as the solver's
    Guo force, step the fluid, and apply ``-marker_force`` to the body (the fluid's force on it).

    Args:
        config: kernel and iteration count.
    """

    def __init__(self, config: DirectForcingConfig | None = None) -> None:
        self.config = config or DirectForcingConfig()
        self._kid = _kernel_id(self.config.kernel)

    def compute(
        self,
        u_star_m: np.ndarray,
        rho_m: np.ndarray,
        pos_lu: np.ndarray,
        vel_lu: np.ndarray,
        volume_lu: np.ndarray,
        out: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Force field and marker forces that drive the fluid at the markers to ``vel_lu``.

        Args:
            u_star_m: ``(M, 3)`` unforced fluid velocity at the markers (lattice units).
            rho_m: ``(M,)`` fluid density at the markers (lattice units).
            pos_lu: ``(M, 3)`` marker positions, lattice coordinates.
            vel_lu: ``(M, 3)`` desired (body) velocity at the markers, lattice units.
            volume_lu: ``(M,)`` marker volumes ``dV_m`` (area times one node spacing).
            out: ``(3, nx, ny, nz)`` float array that receives the force field (zeroed here).

        Returns:
            ``(out, marker_force)``: the force density to spread into the fluid, and ``(M, 3)``
            float64 ``dV_m F_m``, the force each marker exerts on the fluid (their sum equals the
            field's sum to round-off). Later passes use the forced velocity
            ``u* + interp(field) / (2 rho_m)``.
        """
        if out.ndim != 4 or out.shape[0] != 3:
            raise ValueError(f"out must have shape (3, nx, ny, nz), got {out.shape}")
        pos = _check_positions(pos_lu, out.shape[1:], self.config.kernel)
        m = pos.shape[0]
        u_m = np.ascontiguousarray(u_star_m, dtype=np.float64)
        rho = np.ascontiguousarray(rho_m, dtype=np.float64).reshape(-1, 1)
        vel = np.ascontiguousarray(vel_lu, dtype=np.float64)
        vol = np.ascontiguousarray(volume_lu, dtype=np.float64)
        if u_m.shape != (m, 3) or rho.shape != (m, 1) or vel.shape != (m, 3) or vol.shape != (m,):
            raise ValueError(
                f"u_star_m and vel_lu must be ({m}, 3), rho_m and volume_lu ({m},); got "
                f"{u_m.shape}, {vel.shape}, {rho.shape[:1]}, {vol.shape}"
            )
        out[...] = 0.0
        total = np.zeros((m, 3))
        forced = np.empty((m, 3))
        current = u_m
        for it in range(self.config.iterations):
            df = 2.0 * rho * (vel - current)
            total += df
            _spread(df, vol, pos, self._kid, out)
            if it + 1 < self.config.iterations:
                _interpolate(out, pos, self._kid, forced)
                current = u_m + forced / (2.0 * rho)
        return out, total * vol[:, None]


@numba.njit(cache=True, inline="always")
def _upwind(s: int, n: int, periodic: bool) -> int:
    """Upwind neighbour index ``s`` on an axis of ``n`` nodes: wrapped around a periodic grid,
    else clamped to the edge node (as the solver does at open faces)."""
    return s % n if periodic else min(max(s, 0), n - 1)


@numba.njit(cache=True)
def _streamed_moments(f, c, pos, kid, periodic, rho_out, u_out):
    q = f.shape[0]
    nx, ny, nz = f.shape[1], f.shape[2], f.shape[3]
    wx = np.empty(4)
    wy = np.empty(4)
    wz = np.empty(4)
    for m in range(pos.shape[0]):
        i0 = _stencil(pos[m, 0], kid, wx)
        j0 = _stencil(pos[m, 1], kid, wy)
        k0 = _stencil(pos[m, 2], kid, wz)
        r_acc = 0.0
        ux = 0.0
        uy = 0.0
        uz = 0.0
        for a in range(4):
            for b in range(4):
                for e in range(4):
                    wgt = wx[a] * wy[b] * wz[e]
                    if wgt == 0.0:
                        continue
                    x = i0 + a
                    y = j0 + b
                    z = k0 + e
                    rho = 0.0
                    mx = 0.0
                    my = 0.0
                    mz = 0.0
                    for i in range(q):
                        xs = x - c[i, 0]
                        ys = y - c[i, 1]
                        zs = z - c[i, 2]
                        v = f[i, _upwind(xs, nx, periodic), _upwind(ys, ny, periodic),
                              _upwind(zs, nz, periodic)]
                        rho += v
                        mx += c[i, 0] * v
                        my += c[i, 1] * v
                        mz += c[i, 2] * v
                    r_acc += wgt * rho
                    ux += wgt * mx / rho
                    uy += wgt * my / rho
                    uz += wgt * mz / rho
        rho_out[m] = r_acc
        u_out[m, 0] = ux
        u_out[m, 1] = uy
        u_out[m, 2] = uz


@numba.njit(cache=True)
def _node_moments(f, c, periodic, x0, y0, z0, mom):
    """``mom[:, a, b, e]`` = density and momentum ``(rho, m_x, m_y, m_z)`` of the streamed
    populations at node ``(x0 + a, y0 + b, z0 + e)``: the sums of :func:`_streamed_moments`,
    each node's in the same order (population by population, the outer loop here, so that the
    reads run along the contiguous z axis)."""
    q = f.shape[0]
    nx, ny, nz = f.shape[1], f.shape[2], f.shape[3]
    mom[...] = 0.0
    for i in range(q):
        cx = c[i, 0]
        cy = c[i, 1]
        cz = c[i, 2]
        for a in range(mom.shape[1]):
            xs = _upwind(x0 + a - cx, nx, periodic)
            for b in range(mom.shape[2]):
                ys = _upwind(y0 + b - cy, ny, periodic)
                for e in range(mom.shape[3]):
                    v = f[i, xs, ys, _upwind(z0 + e - cz, nz, periodic)]
                    mom[0, a, b, e] += v
                    mom[1, a, b, e] += cx * v
                    mom[2, a, b, e] += cy * v
                    mom[3, a, b, e] += cz * v


@numba.njit(cache=True)
def _interpolate_moments(mom, x0, y0, z0, pos, kid, rho_out, u_out):
    """The interpolation of :func:`_streamed_moments` from node moments computed once
    (:func:`_node_moments` over a box at ``(x0, y0, z0)`` holding every marker's support):
    the same operations in the same order, so the same numbers to the last bit."""
    wx = np.empty(4)
    wy = np.empty(4)
    wz = np.empty(4)
    for m in range(pos.shape[0]):
        i0 = _stencil(pos[m, 0], kid, wx) - x0
        j0 = _stencil(pos[m, 1], kid, wy) - y0
        k0 = _stencil(pos[m, 2], kid, wz) - z0
        r_acc = 0.0
        ux = 0.0
        uy = 0.0
        uz = 0.0
        for a in range(4):
            for b in range(4):
                for e in range(4):
                    wgt = wx[a] * wy[b] * wz[e]
                    if wgt == 0.0:
                        continue
                    rho = mom[0, i0 + a, j0 + b, k0 + e]
                    r_acc += wgt * rho
                    ux += wgt * mom[1, i0 + a, j0 + b, k0 + e] / rho
                    uy += wgt * mom[2, i0 + a, j0 + b, k0 + e] / rho
                    uz += wgt * mom[3, i0 + a, j0 + b, k0 + e] / rho
        rho_out[m] = r_acc
        u_out[m, 0] = ux
        u_out[m, 1] = uy
        u_out[m, 2] = uz


def streamed_moments_at_markers(
    f: np.ndarray,
    c: np.ndarray,
    pos_lu: np.ndarray,
    kernel: str = "peskin4",
    periodic: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Unforced density and velocity at the markers, from post-collision populations.

    A pull-scheme LBM stores post-collision populations ``f*(x)``; the populations that the next
    step collides at node ``x`` are ``f*_i(x - c_i)``. Their moments ``rho = sum_i f*_i(x - c_i)``
    and ``u* = sum_i c_i f*_i(x - c_i) / rho`` (no force term) are evaluated at the kernel
    support of each marker only and interpolated: exactly the ``u*`` that direct forcing needs.

    Args:
        f: ``(q, nx, ny, nz)`` post-collision populations.
        c: ``(q, 3)`` integer lattice velocities.
        pos_lu: ``(M, 3)`` marker positions (support inside the grid).
        kernel: delta kernel name.
        periodic: wrap upwind neighbours around the grid (else clamp to the edge node, as the
            solver does at open faces).

    Returns:
        ``(rho_m (M,), u_m (M, 3))`` float64.
    """
    if f.ndim != 4 or c.shape != (f.shape[0], 3):
        raise ValueError(f"f must be (q, nx, ny, nz) and c (q, 3); got {f.shape}, {c.shape}")
    pos = _check_positions(pos_lu, f.shape[1:], kernel)
    m = pos.shape[0]
    rho = np.empty(m)
    u = np.empty((m, 3))
    c64 = np.ascontiguousarray(c, dtype=np.int64)
    kid = _kernel_id(kernel)
    if m == 0:
        return rho, u
    # Neighbouring markers share most of their 4x4x4 supports: when the box holding every
    # support has fewer nodes than the supports together (a body's markers), the node moments
    # are computed once per node (same sums, same result); else once per support node.
    cell = np.floor(pos).astype(np.int64)
    lo = cell.min(axis=0) - 1
    hi = cell.max(axis=0) + 3
    box = hi - lo
    if int(np.prod(box)) <= 64 * m:
        mom = np.empty((4, int(box[0]), int(box[1]), int(box[2])))
        _node_moments(f, c64, bool(periodic), int(lo[0]), int(lo[1]), int(lo[2]), mom)
        _interpolate_moments(mom, int(lo[0]), int(lo[1]), int(lo[2]), pos, kid, rho, u)
    else:
        _streamed_moments(f, c64, pos, kid, bool(periodic), rho, u)
    return rho, u
