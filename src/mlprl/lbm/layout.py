"""Array layouts of the solver: the user's arrays <-> the internal 3-D view with a batch axis.

Internally every grid is stored in a 3-D view with an explicit batch axis, ``f[b, i, x, y, z]``;
a 2-D grid ``(nx, ny)`` is viewed as ``(nx, 1, ny)`` (the middle axis is periodic of size one) and
a 2-D vector ``(ux, uy)`` is stored as the 3-vector ``(ux, 0, uy)``. The user-facing arrays are
``(*shape)`` (or ``(batch, *shape)`` with a batch) and reshaped views of the internal ones.
:class:`GridLayout` converts and validates in both directions; it holds no simulation state.
"""

from __future__ import annotations

import math

import numpy as np

from .units import MAX_MACH_LU, MAX_SPEED_LU

FACES_2D = {"x0": 0, "x1": 1, "y0": 4, "y1": 5}
"""Face name -> face slot (``2 * view axis + side``) of a 2-D grid (the user's y is view axis 2)."""
FACES_3D = {"x0": 0, "x1": 1, "y0": 2, "y1": 3, "z0": 4, "z1": 5}
"""Face name -> face slot (``2 * axis + side``) of a 3-D grid."""


def check_speed_lu(u, name: str) -> None:
    """Raise ValueError unless ``u`` (``(d,)`` or ``(d, ...)``) is finite with every
    ``|u| <= MAX_SPEED_LU`` (lattice Mach ``<= MAX_MACH_LU``)."""
    u = np.asarray(u, dtype=np.float64)
    if u.size == 0:
        return
    if not np.all(np.isfinite(u)):
        raise ValueError(f"{name} must be finite")
    speed = np.sqrt((u * u).sum(axis=0)) if u.ndim > 1 else np.sqrt((u * u).sum())
    vmax = float(np.max(speed))
    if vmax > MAX_SPEED_LU:
        raise ValueError(
            f"{name} reaches |u| = {vmax:.4f} lattice units, lattice Mach {vmax * math.sqrt(3):.3f}; "
            f"allowed range is Mach <= {MAX_MACH_LU} (|u| <= {MAX_SPEED_LU:.4f})"
        )


def pack_vectors(out: np.ndarray, u: np.ndarray, d: int) -> None:
    """Write user vectors ``u`` ``(B, d, *s)`` into internal vectors ``out`` ``(B, 3, *view_s)``.

    In 2-D the user's components x, y go to slots 0 and 2; slot 1 is left as it is (zero).
    """
    if d == 2:
        out[:, 0] = u[:, 0].reshape(out.shape[:1] + out.shape[2:])
        out[:, 2] = u[:, 1].reshape(out.shape[:1] + out.shape[2:])
    else:
        out[:] = u


class GridLayout:
    """Shape bookkeeping of one solver: user layout <-> internal ``(B, ..., nx, ny, nz)`` view.

    Args:
        d: spatial dimension, 2 or 3.
        shape: the user's grid shape, ``(nx, ny)`` or ``(nx, ny, nz)``.
        batch: None (no batch axis in the user's arrays) or the number of batched simulations.
        dtype: the solver's storage dtype (of every float array it returns).
    """

    def __init__(self, d: int, shape: tuple[int, ...], batch: int | None, dtype) -> None:
        self.d = d
        self.shape = tuple(shape)
        self.batch = batch
        self.dtype = np.dtype(dtype)
        self.nb = 1 if batch is None else int(batch)
        """Internal batch size (1 without a batch)."""
        self.view = (shape[0], 1, shape[1]) if d == 2 else tuple(shape)
        """Internal 3-D grid shape ``(nx, ny, nz)``."""

    @property
    def faces(self) -> dict[str, int]:
        """Face name -> face slot (index into the solver's six face arrays)."""
        return FACES_2D if self.d == 2 else FACES_3D

    def user(self, arr: np.ndarray, leading: int) -> np.ndarray:
        """Internal ``(B, [lead], *view)`` -> user layout (batch axis dropped when batch is None)."""
        out = arr.reshape(arr.shape[: leading + 1] + self.shape)
        return out[0] if self.batch is None else out

    def vec_to_view(self, u, name: str, allow_uniform: bool = True) -> np.ndarray:
        """Velocity ``(d,)``, ``(d, *shape)``, ``(B, d)`` or ``(B, d, *shape)`` -> ``(B, 3, *view)``."""
        d = self.d
        u = np.asarray(u, dtype=np.float64)
        nb = self.nb
        if u.shape == (d,) and allow_uniform:
            u = np.broadcast_to(u.reshape((1, d) + (1,) * d), (nb, d) + self.shape)
        elif u.shape == (nb, d) and self.batch is not None and allow_uniform:
            u = np.broadcast_to(u.reshape((nb, d) + (1,) * d), (nb, d) + self.shape)
        elif u.shape == (d,) + self.shape:
            u = np.broadcast_to(u[None], (nb, d) + self.shape)
        elif self.batch is not None and u.shape == (nb, d) + self.shape:
            pass
        else:
            raise ValueError(
                f"{name} must have shape ({d},) or ({d}, *{self.shape})"
                + (f" (optionally with a leading batch axis of {nb})" if self.batch else "")
                + f", got {u.shape}"
            )
        check_speed_lu(u.reshape(nb * d, -1).reshape(nb, d, -1).transpose(1, 0, 2).reshape(d, -1),
                       name)
        out = np.zeros((nb, 3) + self.view, dtype=self.dtype)
        pack_vectors(out, u, d)
        return out

    def scalar_field(self, value, name: str) -> np.ndarray:
        """Scalar or ``(*shape)`` or ``(B, *shape)`` -> ``(B, *view)`` in the solver's dtype."""
        a = np.asarray(value, dtype=np.float64)
        nb = self.nb
        if a.ndim == 0:
            a = np.full((nb,) + self.shape, float(a))
        elif a.shape == self.shape:
            a = np.broadcast_to(a[None], (nb,) + self.shape)
        elif not (self.batch is not None and a.shape == (nb,) + self.shape):
            raise ValueError(f"{name} must be a scalar or have shape {self.shape}, got {a.shape}")
        return np.ascontiguousarray(a.reshape((nb,) + self.view), dtype=self.dtype)

    def mask_to_view(self, mask, name: str, region_shape=None) -> np.ndarray:
        """Bool mask ``(*s)`` or ``(B, *s)`` (s = shape or region shape) -> ``(B, *view_s)``."""
        m = np.asarray(mask)
        if m.dtype != np.bool_:
            raise ValueError(f"{name} must be a boolean array, got dtype {m.dtype}")
        target = self.shape if region_shape is None else region_shape
        nb = self.nb
        if m.shape == target:
            m = np.broadcast_to(m[None], (nb,) + target)
        elif not (self.batch is not None and m.shape == (nb,) + target):
            raise ValueError(f"{name} must have shape {target}, got {m.shape}")
        if self.d == 2:
            return m.reshape((nb, target[0], 1, target[1]))
        return m

    def region_box(self, region):
        """Region (None or a tuple of step-1 slices, one per axis) -> ``(starts, sizes)`` in the
        3-D view."""
        d = self.d
        if region is None:
            starts = [0] * d
            sizes = list(self.shape)
        else:
            if len(region) != d or not all(isinstance(s, slice) for s in region):
                raise ValueError(f"region must be a tuple of {d} slices, got {region!r}")
            starts, sizes = [], []
            for s, n in zip(region, self.shape, strict=True):
                a, b, step = s.indices(n)
                if step != 1 or b <= a:
                    raise ValueError(f"region slices must be non-empty with step 1, got {region!r}")
                starts.append(a)
                sizes.append(b - a)
        if d == 2:
            return (starts[0], 0, starts[1]), (sizes[0], 1, sizes[1])
        return tuple(starts), tuple(sizes)

    def user_sizes(self, sizes: tuple[int, int, int]) -> tuple[int, ...]:
        """Region sizes in the 3-D view -> the user's region shape."""
        return (sizes[0], sizes[2]) if self.d == 2 else sizes

    def crop(self, arr: np.ndarray, region, user_sizes) -> np.ndarray:
        """A full-grid array given with a ``region`` -> its region part (else ``arr`` unchanged)."""
        if region is not None and arr.shape[-self.d:] == self.shape and user_sizes != self.shape:
            return arr[(Ellipsis,) + tuple(region)]
        return arr

    def region_vec(self, u: np.ndarray, user_sizes, sizes, name: str) -> np.ndarray:
        """Velocity ``(d,)``, ``(d, *user_sizes)`` or ``(B, d, *user_sizes)`` -> ``(B, 3, *sizes)``."""
        d = self.d
        nb = self.nb
        if u.shape == (d,):
            u = np.broadcast_to(u.reshape((1, d) + (1,) * d), (nb, d) + tuple(user_sizes))
        elif u.shape == (d,) + tuple(user_sizes):
            u = np.broadcast_to(u[None], (nb, d) + tuple(user_sizes))
        elif not (self.batch is not None and u.shape == (nb, d) + tuple(user_sizes)):
            raise ValueError(f"{name} must have shape ({d},) or {(d,) + tuple(user_sizes)}, "
                             f"got {u.shape}")
        if u.size and float(np.abs(u).max()) > MAX_SPEED_LU:
            check_speed_lu(np.moveaxis(u, 1, 0).reshape(d, -1), name)
        out = np.zeros((nb, 3) + tuple(sizes), dtype=self.dtype)
        pack_vectors(out, u, d)
        return out
