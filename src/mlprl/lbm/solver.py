"""The :class:`LBM` solver: state, boundaries, bodies and the time loop over the back ends.

Back ends (``device``): ``"numpy"`` (the plain NumPy oracle, :mod:`mlprl.lbm.reference`), ``"cpu"``
(numba ``prange`` fused kernel, :mod:`mlprl.lbm.kernels_cpu`) and ``"cuda"`` (numba-cuda,
:mod:`mlprl.lbm.kernels_cuda`). All three apply the same link rules and collision formulas.

Internally every grid is stored in a 3-D view with an explicit batch axis,
``f[b, i, x, y, z]``; a 2-D grid ``(nx, ny)`` is viewed as ``(nx, 1, ny)`` (the middle axis is
periodic of size one), so the user-facing arrays are reshaped views of the internal ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from ..errors import SimulationDiverged
from . import kernels_cpu as kc
from . import reference
from .codes import (
    COLLISIONS,
    FACE_KINDS,
    P_HALF,
    P_K6,
    PERIODIC,
    PRESSURE,
    SOLID,
    VELOCITY,
    WALL,
    make_params,
)
from .kernels_generated import STEP_KERNELS
from .lattice import Lattice, get_lattice
from .stack import NT_MIN_BYTES, aligned_zeros

DEVICES = ("numpy", "cpu", "cuda")
MAX_MACH = 0.3
MAX_SPEED_LU = MAX_MACH / math.sqrt(3.0)
REFILL_RULES = ("equilibrium",)


def _check_speed(u, name: str) -> None:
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
            f"allowed range is Mach <= {MAX_MACH} (|u| <= {MAX_SPEED_LU:.4f})"
        )


class LBM:
    """Lattice Boltzmann solver on a regular grid (lattice units throughout).

    Args:
        lattice: ``"D2Q9"``, ``"D3Q19"`` or ``"D3Q27"`` (or a :class:`Lattice`).
        shape: ``(nx, ny)`` or ``(nx, ny, nz)``; x is axis 0, the last axis is contiguous.
        tau: BGK relaxation time, > 0.5 (``viscosity_lu = (tau - 1/2) / 3``).
        collision: ``"bgk"``; ``"trt"`` (two relaxation times, magic parameter 1/4, Ginzburg et al.
            2008); ``"rbgk_smagorinsky"``: regularised BGK (Latt & Chopard 2006, Math. Comput.
            Simul. 72, 165) whose relaxation time adds the Smagorinsky eddy viscosity computed
            locally from the non-equilibrium stress (Hou et al. 1996), stable near tau = 0.5.
        dtype: ``np.float32`` (default) or ``np.float64`` storage and arithmetic.
        device: ``"numpy"`` (reference), ``"cpu"`` (numba, all threads) or ``"cuda"``.
        batch: None, or the number of independent simulations of this shape advanced together;
            arrays then gain a leading batch axis.
        smagorinsky_constant: C of the Smagorinsky model (``rbgk_smagorinsky`` only), >= 0.
        guard_every: check densities every this many steps (0 disables the guard).
        streaming: ``"pull"``, the fused two-buffer pull kernel (the only pattern so far).

    Populations are stored after collision (pull scheme): ``step`` gathers
    ``f_i(x) <- f*_i(x - c_i)``, applies the link boundary rules, collides and writes.
    """

    def __init__(
        self,
        lattice: str | Lattice = "D2Q9",
        shape: Sequence[int] = (64, 64),
        tau: float = 0.6,
        collision: str = "bgk",
        dtype=np.float32,
        device: str = "cpu",
        batch: int | None = None,
        smagorinsky_constant: float = 0.1,
        guard_every: int = 100,
        streaming: str = "pull",
    ) -> None:
        self.lattice = get_lattice(lattice)
        lat = self.lattice
        shape = tuple(int(s) for s in shape)
        if len(shape) != lat.d or any(s < 1 for s in shape):
            raise ValueError(
                f"shape must be {lat.d} positive integers for {lat.name}, got {shape!r}"
            )
        try:
            tau_ok = math.isfinite(float(tau)) and float(tau) > 0.5
        except (TypeError, ValueError):
            tau_ok = False
        if not tau_ok:
            raise ValueError(f"tau must be a finite number > 0.5, got {tau!r}")
        if collision not in COLLISIONS:
            raise ValueError(f"collision must be one of {list(COLLISIONS)}, got {collision!r}")
        dtype = np.dtype(dtype)
        if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ValueError(f"dtype must be float32 or float64, got {dtype}")
        if device not in DEVICES:
            raise ValueError(f"device must be one of {list(DEVICES)}, got {device!r}")
        if batch is not None and (int(batch) != batch or batch < 1):
            raise ValueError(f"batch must be None or an integer >= 1, got {batch!r}")
        if not (smagorinsky_constant >= 0 and math.isfinite(smagorinsky_constant)):
            raise ValueError(f"smagorinsky_constant must be >= 0, got {smagorinsky_constant!r}")
        if int(guard_every) != guard_every or guard_every < 0:
            raise ValueError(f"guard_every must be an integer >= 0, got {guard_every!r}")
        if streaming != "pull":
            raise ValueError(f"streaming must be one of ['pull'], got {streaming!r}")
        self.shape = shape
        self.tau = float(tau)
        self.collision = collision
        self.dtype = dtype
        self.device = device
        self.batch = None if batch is None else int(batch)
        self.smagorinsky_constant = float(smagorinsky_constant)
        self.guard_every = int(guard_every)
        self.streaming = streaming

        self._nb = 1 if batch is None else int(batch)
        self._view = (shape[0], 1, shape[1]) if lat.d == 2 else shape
        nx, ny, nz = self._view
        self._c3 = lat.c3
        self._cf = self._c3.astype(dtype)
        self._w = lat.w.astype(dtype)
        self._opp = lat.opp.astype(np.int64)
        self._model = COLLISIONS[collision]
        self._prm = make_params(dtype, self.tau, self.smagorinsky_constant, lat.d)
        full = (self._nb, lat.q) + self._view
        # line-aligned buffers: large grids are written with non-temporal whole-line stores
        self._f = aligned_zeros(full, dtype)
        self._g = aligned_zeros(full, dtype)
        #: destination size (bytes) from which the step kernel uses non-temporal stores
        self._nt_min_bytes = NT_MIN_BYTES
        self._has_prev = False
        self._ntype = np.zeros((self._nb,) + self._view, dtype=np.uint8)
        self._rowflag = np.zeros((self._nb, nx, ny), dtype=np.uint8)
        self._usolid = np.zeros((self._nb, 3) + self._view, dtype=dtype)
        self._face_kind = np.zeros(6, dtype=np.int64)
        self._fu = [
            np.zeros((2, 3, ny, nz), dtype=dtype),
            np.zeros((2, 3, nx, nz), dtype=dtype),
            np.zeros((2, 3, nx, ny), dtype=dtype),
        ]
        self._face_rho = np.ones(6, dtype=dtype)
        self._force3 = None
        self._impose = None
        self._flags_dirty = True
        self.time_step = 0
        self.node_updates = 0
        self._backend = None
        if device == "cuda":
            from numba import cuda

            if not cuda.is_available():
                raise RuntimeError(
                    "device='cuda' needs a CUDA GPU visible to numba-cuda (or "
                    "NUMBA_ENABLE_CUDASIM=1 for the simulator); use device='cpu'"
                )
            from .kernels_cuda import CudaBackend

            self._backend = CudaBackend(self)
        self.initialize(1.0)

    # ------------------------------------------------------------------ layout helpers
    @property
    def _faces(self) -> dict[str, int]:
        if self.lattice.d == 2:
            return {"x0": 0, "x1": 1, "y0": 4, "y1": 5}
        return {"x0": 0, "x1": 1, "y0": 2, "y1": 3, "z0": 4, "z1": 5}

    def _to_view(self, arr: np.ndarray, leading: int) -> np.ndarray:
        """(..., *shape) -> (..., *view) with ``leading`` extra leading axes."""
        return arr.reshape(arr.shape[:leading] + self._view)

    def _vec_to_view(self, u, name: str, allow_uniform: bool = True) -> np.ndarray:
        """Velocity ``(d,)``, ``(d, *shape)``, ``(B, d)`` or ``(B, d, *shape)`` -> ``(B, 3, *view)``."""
        d = self.lattice.d
        u = np.asarray(u, dtype=np.float64)
        nb = self._nb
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
        _check_speed(u.reshape(nb * d, -1).reshape(nb, d, -1).transpose(1, 0, 2).reshape(d, -1),
                     name)
        out = np.zeros((nb, 3) + self._view, dtype=self.dtype)
        if d == 2:
            out[:, 0] = u[:, 0].reshape((nb,) + self._view)
            out[:, 2] = u[:, 1].reshape((nb,) + self._view)
        else:
            out[:] = u
        return out

    def _scalar_field(self, value, name: str) -> np.ndarray:
        """Scalar or ``(*shape)`` or ``(B, *shape)`` -> ``(B, *view)`` in dtype."""
        a = np.asarray(value, dtype=np.float64)
        nb = self._nb
        if a.ndim == 0:
            a = np.full((nb,) + self.shape, float(a))
        elif a.shape == self.shape:
            a = np.broadcast_to(a[None], (nb,) + self.shape)
        elif not (self.batch is not None and a.shape == (nb,) + self.shape):
            raise ValueError(f"{name} must be a scalar or have shape {self.shape}, got {a.shape}")
        return np.ascontiguousarray(a.reshape((nb,) + self._view), dtype=self.dtype)

    def _mask_to_view(self, mask, name: str, region_shape=None) -> np.ndarray:
        """Bool mask ``(*s)`` or ``(B, *s)`` (s = shape or region shape) -> ``(B, *view_s)``."""
        m = np.asarray(mask)
        if m.dtype != np.bool_:
            raise ValueError(f"{name} must be a boolean array, got dtype {m.dtype}")
        target = self.shape if region_shape is None else region_shape
        nb = self._nb
        if m.shape == target:
            m = np.broadcast_to(m[None], (nb,) + target)
        elif not (self.batch is not None and m.shape == (nb,) + target):
            raise ValueError(f"{name} must have shape {target}, got {m.shape}")
        if self.lattice.d == 2:
            return m.reshape((nb, target[0], 1, target[1]))
        return m

    def _region_box(self, region):
        """Normalise a region (tuple of slices, one per axis) -> (starts, sizes) in the 3-D view."""
        d = self.lattice.d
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

    def _user(self, arr: np.ndarray, leading: int) -> np.ndarray:
        """Internal (B, [lead], *view) -> user layout (drop batch axis when batch is None)."""
        out = arr.reshape(arr.shape[: leading + 1] + self.shape)
        return out[0] if self.batch is None else out

    # ------------------------------------------------------------------ state
    @property
    def f(self) -> np.ndarray:
        """Post-collision populations, ``(q, *shape)`` or ``(batch, q, *shape)``.

        A live view on CPU/NumPy (writes change the state); on CUDA a host copy.
        """
        if self._backend is not None:
            return self.populations()
        return self._user(self._f, 1)

    def populations(self) -> np.ndarray:
        """Host copy of the populations in the user layout."""
        if self._backend is not None:
            self._backend.download_f(self._f)
        return self._user(self._f, 1).copy()

    def initialize(self, rho=1.0, u=None) -> None:
        """Set every node to equilibrium at ``rho`` (scalar or field) and ``u`` (vector or field)."""
        rho3 = self._scalar_field(rho, "rho")
        if np.any(~np.isfinite(rho3)) or np.any(rho3 <= 0):
            raise ValueError("rho must be finite and > 0")
        if u is None:
            u3 = np.zeros((self._nb, 3) + self._view, dtype=self.dtype)
        else:
            u3 = self._vec_to_view(u, "u")
        kc.set_equilibrium(self._f, rho3, u3, self._cf, self._w, self._prm)
        self._g[:] = self._f
        self._has_prev = False
        if self._backend is not None:
            self._backend.upload_f(self._f)

    # ------------------------------------------------------------------ boundaries
    def set_face(self, face: str, kind: str, velocity=None, density: float | None = None) -> None:
        """Boundary condition of one face of the box.

        Args:
            face: ``"x0"``, ``"x1"``, ``"y0"``, ``"y1"`` (and ``"z0"``, ``"z1"`` in 3D).
            kind: ``"periodic"`` (default; both faces of an axis must be periodic or neither),
                ``"wall"`` (half-way bounce-back; ``velocity`` makes it a moving wall),
                ``"velocity"`` (inlet: bounce-back with the momentum of the prescribed velocity,
                Ladd 1994; the node's own density), ``"outflow"`` (open, zero gradient: missing
                populations copied from the node clamped into the domain), ``"pressure"``
                (anti-bounce-back at fixed ``density``, default 1).
            velocity: ``(d,)`` or a profile ``(d, *face_shape)`` in lattice units, face_shape
                being ``shape`` without the face's axis. May be changed between steps.
            density: lattice density of a ``"pressure"`` face.
        """
        faces = self._faces
        if face not in faces:
            raise ValueError(f"face must be one of {list(faces)}, got {face!r}")
        if kind not in FACE_KINDS:
            raise ValueError(f"kind must be one of {list(FACE_KINDS)}, got {kind!r}")
        code = FACE_KINDS[kind]
        idx = faces[face]
        axis, side = idx // 2, idx % 2
        store = self._fu[axis][side]
        store[:] = 0
        d = self.lattice.d
        user_axis = {"x": 0, "y": 1, "z": 2}[face[0]]
        face_shape = tuple(n for k, n in enumerate(self.shape) if k != user_axis)
        if velocity is not None:
            if code not in (WALL, VELOCITY):
                raise ValueError(f"velocity is only allowed for kind 'wall' or 'velocity', not {kind!r}")
            v = np.asarray(velocity, dtype=np.float64)
            if v.shape == (d,):
                v = np.broadcast_to(v.reshape((d,) + (1,) * (d - 1)), (d,) + face_shape)
            elif v.shape != (d,) + face_shape:
                raise ValueError(
                    f"velocity for face {face} must have shape ({d},) or {(d,) + face_shape}, "
                    f"got {v.shape}"
                )
            _check_speed(v.reshape(d, -1), "velocity")
            view_face = tuple(n for k, n in enumerate(self._view) if k != axis)
            if d == 2:
                store[0] = v[0].reshape(view_face)
                store[2] = v[1].reshape(view_face)
            else:
                store[:] = v
        elif code == VELOCITY:
            raise ValueError("kind 'velocity' needs velocity=(d,) or a (d, *face_shape) profile")
        if code == PRESSURE:
            rho = 1.0 if density is None else float(density)
            if not (math.isfinite(rho) and rho > 0):
                raise ValueError(f"density must be a finite number > 0, got {density!r}")
            self._face_rho[idx] = rho
        elif density is not None:
            raise ValueError("density is only allowed for kind 'pressure'")
        if self._face_kind[idx] != code:
            self._face_kind[idx] = code
            self._flags_dirty = True
        if self._backend is not None:
            self._backend.faces_changed()

    def _check_faces(self) -> None:
        names = {v: k for k, v in self._faces.items()}
        for axis in range(3):
            a, b = self._face_kind[2 * axis], self._face_kind[2 * axis + 1]
            if (a == PERIODIC) != (b == PERIODIC):
                p, o = (2 * axis, 2 * axis + 1) if a == PERIODIC else (2 * axis + 1, 2 * axis)
                raise ValueError(
                    f"face {names[p]} is periodic but {names[o]} is not; periodic faces come in "
                    "pairs (set both or neither)"
                )

    def _refresh_all_flags(self) -> None:
        self._check_faces()
        nx, ny, nz = self._view
        kc.refresh_flags(self._ntype, self._rowflag, 0, nx, 0, ny, 0, nz, self._face_kind,
                         self._c3)
        self._flags_dirty = False
        if self._backend is not None:
            self._backend.flags_changed()

    # ------------------------------------------------------------------ bodies
    def set_solid(self, mask, wall_velocity=None, refill: str = "equilibrium", region=None) -> None:
        """Mark solid nodes (half-way bounce-back on every fluid-solid link).

        Args:
            mask: bool ``(*shape)`` (or ``(batch, *shape)``); with ``region``, either full-size or
                the region's shape. Inside the region it replaces the previous mask; outside the
                region nothing changes. May change every step (moving bodies).
            wall_velocity: the solid's velocity at its nodes, ``(d, *shape)`` (or region shape,
                or ``(d,)`` uniform), lattice units; used by moving-wall bounce-back on each link
                and as the velocity of refilled nodes. None = at rest.
            refill: rule for nodes that the solid uncovers: ``"equilibrium"`` sets them to
                ``feq(rho_n, u_s)`` with ``rho_n`` the mean density of their fluid lattice
                neighbours (1 if none) and ``u_s`` the solid velocity they had.
            region: optional tuple of slices (one per axis, step 1) bounding the change; the
                update then costs only the region (plus a one-node halo for the flags).
        """
        if refill not in REFILL_RULES:
            raise ValueError(f"refill must be one of {list(REFILL_RULES)}, got {refill!r}")
        starts, sizes = self._region_box(region)
        d = self.lattice.d
        user_sizes = (sizes[0], sizes[2]) if d == 2 else sizes
        m = np.asarray(mask)
        if region is not None and m.shape[-d:] == self.shape and user_sizes != self.shape:
            m = m[(Ellipsis,) + tuple(region)]
        m3 = self._mask_to_view(m, "mask", user_sizes)
        nb = self._nb
        if wall_velocity is None:
            u3 = np.zeros((nb, 3) + sizes, dtype=self.dtype)
        else:
            u = np.asarray(wall_velocity, dtype=self.dtype)
            if region is not None and u.shape[-d:] == self.shape and user_sizes != self.shape:
                u = u[(Ellipsis,) + tuple(region)]
            u3 = self._region_vec(u, user_sizes, sizes, "wall_velocity")
        if self._flags_dirty:
            self._refresh_all_flags()
        if self._backend is not None:
            self._backend.download_f(self._f)
        kc.update_solid_region(self._f, self._ntype, self._usolid, np.ascontiguousarray(m3), u3,
                               starts[0], starts[1], starts[2], self._face_kind, self._c3,
                               self._cf, self._w, self._prm)
        self._refresh_flags_box(starts, sizes)
        if self._backend is not None:
            self._backend.upload_f(self._f)
            self._backend.flags_changed()

    def _refresh_flags_box(self, starts, sizes) -> None:
        """Refresh node and row flags over a region (3-D view) plus its one-node halo.

        In 2-D the view's middle axis is the periodic axis of size one: its halo wraps onto the
        same nodes, so it is not iterated again (same flags, a third of the work).
        """
        if self.lattice.d == 2:
            y0, y1 = 0, 1
        else:
            y0, y1 = starts[1] - 1, starts[1] + sizes[1] + 1
        kc.refresh_flags(self._ntype, self._rowflag, starts[0] - 1, starts[0] + sizes[0] + 1,
                         y0, y1, starts[2] - 1, starts[2] + sizes[2] + 1, self._face_kind,
                         self._c3)

    def _set_solid_region_fast(self, mask3, wall_u3, starts, flags_box=None) -> None:
        """Fast path of :meth:`set_solid` (refill ``"equilibrium"``) for per-step body updates.

        Meant for a caller that moves a body every LBM step and keeps its own buffers: no
        validation and no copies. The caller guarantees:

        - ``mask3``: bool, shape ``(B, rx, ry, rz)`` in the internal 3-D view (a 2-D region
          ``(rx, rz)`` is ``(B, rx, 1, rz)``), any strides (e.g. a slice of a full-grid mask);
        - ``wall_u3``: ``self.dtype``, shape ``(B, 3, rx, ry, rz)`` (2-D: components 0 and 2
          hold x and y, component 1 zero), every speed <= ``MAX_SPEED_LU``;
        - ``starts``: the region's origin ``(ox, oy, oz)`` in the 3-D view, region inside the grid;
        - ``flags_box``: None (refresh the flags over the region and its halo, as ``set_solid``)
          or ``(starts, sizes)`` of a box containing every node whose solid state changes
          (sizes[0] == 0: none; flags then untouched). Flags depend only on which nodes are
          solid, so refreshing that box plus its halo gives the same flags.

        Same kernels, in the same order, as :meth:`set_solid` (bit-identical result).
        """
        if self._flags_dirty:
            self._refresh_all_flags()
        if self._backend is not None:
            self._backend.download_f(self._f)
        ox, oy, oz = starts
        kc.update_solid_region(self._f, self._ntype, self._usolid, mask3, wall_u3, ox, oy, oz,
                               self._face_kind, self._c3, self._cf, self._w, self._prm)
        if flags_box is None:
            self._refresh_flags_box(starts, mask3.shape[1:])
        elif flags_box[1][0] > 0:
            self._refresh_flags_box(*flags_box)
        if self._backend is not None:
            self._backend.upload_f(self._f)
            self._backend.flags_changed()

    def _momentum_exchange_region_fast(self, body3, starts, center3, force_out, moment_out):
        """Fast path of :meth:`momentum_exchange` for per-step body updates (no validation).

        ``body3``: bool ``(B, rx, ry, rz)`` in the 3-D view at ``starts`` (any strides);
        ``center3``: float64 ``(3,)`` in 3-D view coordinates (2-D: ``(cx, 0, cy)``);
        ``force_out`` float64 ``(B, 3)`` and ``moment_out`` float64 ``(B, 3, 3)``: overwritten
        with the force and the moment tensor ``M[a, b] = Σ r_a F_b`` (2-D torque:
        ``M[:, 0, 2] - M[:, 2, 0]``). Same kernel as :meth:`momentum_exchange`.
        """
        if self._backend is not None:
            sizes = body3.shape[1:]
            fprev = self._backend.previous_region(starts, sizes) if self._has_prev else None
            self._backend.download_f(self._f)
        if self._has_prev and self._backend is None:
            fprev = self._g
        elif not self._has_prev:
            fprev = self._f
        kc.momentum_exchange(fprev, self._ntype, self._usolid, body3, starts[0], starts[1],
                             starts[2], center3, self._face_kind, self._c3, self._cf, self._w,
                             self._opp, float(self._prm[P_K6]), force_out, moment_out)

    def _region_vec(self, u, user_sizes, sizes, name):
        d = self.lattice.d
        nb = self._nb
        if u.shape == (d,):
            u = np.broadcast_to(u.reshape((1, d) + (1,) * d), (nb, d) + tuple(user_sizes))
        elif u.shape == (d,) + tuple(user_sizes):
            u = np.broadcast_to(u[None], (nb, d) + tuple(user_sizes))
        elif not (self.batch is not None and u.shape == (nb, d) + tuple(user_sizes)):
            raise ValueError(f"{name} must have shape ({d},) or {(d,) + tuple(user_sizes)}, "
                             f"got {u.shape}")
        if u.size and float(np.abs(u).max()) > MAX_SPEED_LU:
            _check_speed(np.moveaxis(u, 1, 0).reshape(d, -1), name)
        out = np.zeros((nb, 3) + tuple(sizes), dtype=self.dtype)
        if d == 2:
            out[:, 0] = u[:, 0].reshape((nb,) + tuple(sizes))
            out[:, 2] = u[:, 1].reshape((nb,) + tuple(sizes))
        else:
            out[:] = u
        return out

    @property
    def solid(self) -> np.ndarray:
        """Current solid mask (a copy), ``(*shape)`` or ``(batch, *shape)``."""
        return self._user(self._ntype == SOLID, 0).copy()

    def impose_velocity(self, mask, u_lu=None, rho=None) -> None:
        """Interior velocity condition: after every step, masked fluid nodes are set to
        ``feq(rho, u_lu)`` with ``rho`` their own density (None) or the given value(s).

        Args:
            mask: bool ``(*shape)`` (or ``(batch, *shape)``), or None to clear the condition.
            u_lu: ``(d,)``, ``(batch, d)``, ``(d, *shape)`` or ``(batch, d, *shape)``.
            rho: None, a scalar, or a field like ``mask``.
        """
        if mask is None:
            self._impose = None
            if self._backend is not None:
                self._backend.impose_changed()
            return
        if u_lu is None:
            raise ValueError("u_lu is required when mask is given")
        m3 = self._mask_to_view(mask, "mask")
        u3 = self._vec_to_view(u_lu, "u_lu")
        r3 = (np.full((self._nb,) + self._view, np.nan, dtype=self.dtype) if rho is None
              else self._scalar_field(rho, "rho"))
        if rho is not None and (np.any(~np.isfinite(r3)) or np.any(r3 <= 0)):
            raise ValueError("rho must be finite and > 0")
        flat_m = m3.reshape(self._nb, -1) & (self._ntype.reshape(self._nb, -1) != SOLID)
        counts = flat_m.sum(axis=1)
        mmax = int(counts.max()) if counts.size else 0
        nodes = np.full((self._nb, mmax), -1, dtype=np.int64)
        uu = np.zeros((self._nb, 3, mmax), dtype=self.dtype)
        rr = np.zeros((self._nb, mmax), dtype=self.dtype)
        u_flat = u3.reshape(self._nb, 3, -1)
        r_flat = r3.reshape(self._nb, -1)
        for b in range(self._nb):
            idx = np.flatnonzero(flat_m[b])
            nodes[b, : idx.size] = idx
            uu[b, :, : idx.size] = u_flat[b][:, idx]
            rr[b, : idx.size] = r_flat[b, idx]
        self._impose = (nodes, uu, rr)
        if self._backend is not None:
            self._backend.impose_changed()

    # ------------------------------------------------------------------ forcing
    @property
    def force(self):
        """Body-force density ``(d, *shape)`` (or batch) in lattice units, Guo forcing; None = off.

        Assign a new array to change it. The solver keeps the field in its internal buffer
        (reused while the shape stays the same, so a per-step update allocates nothing); reading
        the property returns a fresh copy in the user layout.
        """
        if self._force3 is None:
            return None
        f3 = self._force3[:, [0, 2]] if self.lattice.d == 2 else self._force3
        return self._user(np.ascontiguousarray(f3), 1).copy()

    @force.setter
    def force(self, value) -> None:
        if value is None:
            self._force3 = None
        else:
            d = self.lattice.d
            v = np.asarray(value)
            if v.shape == (d,):
                v = np.broadcast_to(v.reshape((d,) + (1,) * d), (d,) + self.shape)
            if v.shape == (d,) + self.shape:
                v = np.broadcast_to(v[None], (self._nb, d) + self.shape)
            elif not (self.batch is not None and v.shape == (self._nb, d) + self.shape):
                raise ValueError(f"force must have shape ({d}, *{self.shape}), got {v.shape}")
            if not np.all(np.isfinite(v)):
                raise ValueError("force must be finite")
            f3 = self._force3
            if f3 is None or f3.shape != (self._nb, 3) + self._view:
                f3 = np.zeros((self._nb, 3) + self._view, dtype=self.dtype)
            if d == 2:
                f3[:, 0] = v[:, 0].reshape((self._nb,) + self._view)
                f3[:, 2] = v[:, 1].reshape((self._nb,) + self._view)
            else:
                f3[:] = v
            self._force3 = f3
        if self._backend is not None:
            self._backend.force_changed()

    # ------------------------------------------------------------------ time loop
    def step(self, n: int = 1) -> None:
        """Advance ``n`` fused stream-collide steps (boundaries, forcing, imposed velocities).

        Raises:
            SimulationDiverged: non-finite or non-positive density found by the guard (checked
                whenever ``time_step`` is a multiple of ``guard_every``).
        """
        if int(n) != n or n < 0:
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        if self._flags_dirty:
            self._refresh_all_flags()
        for _ in range(int(n)):
            if self._backend is not None:
                self._backend.step()
            else:
                self._step_host()
            self._has_prev = True
            self.time_step += 1
            self.node_updates += self._nb * int(np.prod(self.shape))
            if self.guard_every and self.time_step % self.guard_every == 0:
                self.check_divergence()

    def _step_host(self) -> None:
        has_force = self._force3 is not None
        if self.device == "numpy":
            face_u = [self._fu[0][0], self._fu[0][1], self._fu[1][0], self._fu[1][1],
                      self._fu[2][0], self._fu[2][1]]
            self._g[:] = reference.step(self._f, self._ntype, self._usolid, self._face_kind,
                                        face_u, self._face_rho, self._force3, self._c3, self._w,
                                        self._opp, self._model, self._prm)
        else:
            force = self._force3 if has_force else np.zeros((1, 3, 1, 1, 1), dtype=self.dtype)
            nrows = self._nb * self._view[0] * self._view[1]
            nchunks = max(1, min(nrows, 8 * numba.get_num_threads()))
            kernel = STEP_KERNELS[(self.lattice.name, self.collision)]
            kernel(self._f, self._g, self._ntype, self._rowflag, self._usolid, self._face_kind,
                   self._fu[0], self._fu[1], self._fu[2], self._face_rho, force, has_force,
                   self._c3, self._cf, self._w, self._opp, self._prm, nchunks,
                   self._nt_min_bytes)
        self._f, self._g = self._g, self._f
        if self._impose is not None:
            nodes, uu, rr = self._impose
            kc.impose_equilibrium(self._f, nodes, uu, rr, self._cf, self._w, self._prm)

    def check_divergence(self) -> None:
        """Raise SimulationDiverged if a fluid density is non-finite or <= 0 (cheap reduction)."""
        if self._backend is not None:
            rmin, nbad = self._backend.density_guard()
        else:
            rmin, nbad = kc.density_guard(self._f, self._ntype)
        if nbad > 0 or not rmin > 0:
            raise SimulationDiverged(
                f"LBM diverged at step {self.time_step}: {int(nbad)} non-finite densities, "
                f"smallest density {rmin:.3g} (tau={self.tau}, collision={self.collision!r})",
                self.time_step,
            )

    # ------------------------------------------------------------------ diagnostics
    def macroscopic(self) -> tuple[np.ndarray, np.ndarray]:
        """Density ``(*shape)`` and velocity ``(d, *shape)`` (leading batch axis if batched).

        ``u = (sum_i c_i f_i - F/2) / rho`` from the stored post-collision populations (the
        Guo-forced velocity); solid nodes report the solid's velocity.
        """
        if self._backend is not None:
            self._backend.download_f(self._f)
        nb = self._nb
        rho = np.empty((nb,) + self._view, dtype=self.dtype)
        u = np.empty((nb, 3) + self._view, dtype=self.dtype)
        has_force = self._force3 is not None
        force = self._force3 if has_force else np.zeros((1, 3, 1, 1, 1), dtype=self.dtype)
        kc.macroscopic(self._f, self._ntype, self._usolid, force, has_force, self._cf,
                       self._prm[P_HALF], rho, u)
        if self.lattice.d == 2:
            u = u[:, [0, 2]]
        return self._user(rho, 0), self._user(np.ascontiguousarray(u), 1)

    def momentum_exchange(self, body_mask, center_lu, region=None):
        """Force and torque the fluid exerted on the solid nodes of ``body_mask`` in the last step.

        Galilean-invariant momentum exchange of Wen et al. (2014), valid for moving bodies
        (see :func:`mlprl.lbm.kernels_cpu.momentum_exchange`). Torque about ``center_lu``
        (lattice coordinates, node i at coordinate i), lever arms to the link midpoints.

        Args:
            body_mask: bool ``(*shape)`` (or region-shaped with ``region``, or batched).
            center_lu: ``(d,)`` point about which the torque is taken.
            region: optional tuple of slices bounding the body (cost = region only).

        Returns:
            ``(force_lu (d,), torque_lu)``: torque a scalar in 2D (z component), ``(3,)`` in 3D;
            with a batch, leading batch axes ``(batch, d)`` and ``(batch,)`` / ``(batch, 3)``.
        """
        d = self.lattice.d
        starts, sizes = self._region_box(region)
        user_sizes = (sizes[0], sizes[2]) if d == 2 else sizes
        m = np.asarray(body_mask)
        if region is not None and m.shape[-d:] == self.shape and user_sizes != self.shape:
            m = m[(Ellipsis,) + tuple(region)]
        m3 = np.ascontiguousarray(self._mask_to_view(m, "body_mask", user_sizes))
        center = np.asarray(center_lu, dtype=np.float64)
        if center.shape != (d,):
            raise ValueError(f"center_lu must have shape ({d},), got {center.shape}")
        c3 = np.array([center[0], 0.0, center[1]]) if d == 2 else center
        force = np.zeros((self._nb, 3))
        moment = np.zeros((self._nb, 3, 3))
        self._momentum_exchange_region_fast(m3, starts, c3, force, moment)
        if d == 2:
            f_out = force[:, [0, 2]]
            t_out = moment[:, 0, 2] - moment[:, 2, 0]
        else:
            f_out = force
            t_out = np.stack([moment[:, 1, 2] - moment[:, 2, 1], moment[:, 2, 0] - moment[:, 0, 2],
                              moment[:, 0, 1] - moment[:, 1, 0]], axis=1)
        if self.batch is None:
            return f_out[0], (float(t_out[0]) if d == 2 else t_out[0])
        return f_out, t_out

    # ------------------------------------------------------------------ save / load
    def state_dict(self) -> dict:
        """Everything needed to resume: populations, solid state, faces, force, counters."""
        if self._backend is not None:
            self._backend.download_f(self._f)
        return {
            "f": self._f.copy(),
            "ntype": self._ntype.copy(),
            "usolid": self._usolid.copy(),
            "face_kind": self._face_kind.copy(),
            "face_u": [a.copy() for a in self._fu],
            "face_rho": self._face_rho.copy(),
            "force": None if self._force3 is None else self._force3.copy(),
            "impose": None if self._impose is None else tuple(a.copy() for a in self._impose),
            "time_step": self.time_step,
            "node_updates": self.node_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` taken from a solver of the same lattice, shape and batch."""
        if state["f"].shape != self._f.shape:
            raise ValueError(f"state f has shape {state['f'].shape}, expected {self._f.shape}")
        self._f[:] = state["f"]
        self._g[:] = state["f"]
        self._has_prev = False
        self._ntype[:] = state["ntype"]
        self._usolid[:] = state["usolid"]
        self._face_kind[:] = state["face_kind"]
        for a, b in zip(self._fu, state["face_u"], strict=True):
            a[:] = b
        self._face_rho[:] = state["face_rho"]
        self._force3 = None if state["force"] is None else state["force"].astype(self.dtype)
        self._impose = None if state["impose"] is None else tuple(a.copy() for a in state["impose"])
        self.time_step = int(state["time_step"])
        self.node_updates = int(state["node_updates"])
        self._flags_dirty = True
        if self._backend is not None:
            self._backend.upload_f(self._f)
            self._backend.faces_changed()
            self._backend.force_changed()
            self._backend.impose_changed()
