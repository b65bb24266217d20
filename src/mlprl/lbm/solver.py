"""The :class:`LBM` solver: its state, the time loop over the back ends, and diagnostics.

Back ends (``device``): ``"numpy"`` (the plain NumPy oracle, :mod:`mlprl.lbm.reference`), ``"cpu"``
(numba ``prange`` fused kernel, :mod:`mlprl.lbm.kernels_cpu`) and ``"cuda"`` (numba-cuda,
:mod:`mlprl.lbm.kernels_cuda`). All three apply the same link rules and collision formulas.

The solver's other jobs live in one module each and are mixed into :class:`LBM`:
:mod:`~mlprl.lbm.faces` (face boundary conditions and node flags), :mod:`~mlprl.lbm.solids`
(solid masks, moving bodies, momentum exchange), :mod:`~mlprl.lbm.forcing` (body force),
:mod:`~mlprl.lbm.imposed` (imposed interior velocity) and :mod:`~mlprl.lbm.state` (save and
restore). The array layouts (user arrays <-> the internal 3-D view with a batch axis,
``f[b, i, x, y, z]``) are in :mod:`~mlprl.lbm.layout`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from ..errors import SimulationDiverged
from . import kernels_cpu as kc
from . import reference
from .codes import COLLISIONS, P_HALF, make_params
from .faces import FaceBoundaries
from .forcing import BodyForce
from .imposed import ImposedVelocity
from .kernels_generated import STEP_KERNELS
from .lattice import Lattice, get_lattice
from .layout import GridLayout
from .solids import SolidBodies
from .stack import HOST_NT_MIN_BYTES, aligned_zeros, population_zeros
from .state import StateIO

DEVICES = ("numpy", "cpu", "cuda")
"""Back ends of :class:`LBM` (its ``device`` argument)."""


def require_cuda() -> None:
    """Raise RuntimeError (a one-line message for the CLI) unless numba-cuda sees a GPU or runs
    its simulator."""
    from numba import cuda

    if not cuda.is_available():
        raise RuntimeError(
            "device='cuda' needs a CUDA GPU visible to numba-cuda (or "
            "NUMBA_ENABLE_CUDASIM=1 for the simulator); use device='cpu'"
        )


class LBM(FaceBoundaries, SolidBodies, BodyForce, ImposedVelocity, StateIO):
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

    The whole simulation state is held here, in arrays of the internal 3-D view that the kernels,
    the CUDA back end and the mixins share: populations ``_f`` (``_g``: the other buffer, after a
    step the previous populations), node types ``_ntype``, row flags ``_rowflag``, solid
    velocities ``_usolid``, face conditions ``_face_kind`` / ``_fu`` / ``_face_rho``, the body
    force ``_force3`` and the imposed velocity ``_impose``.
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

        self._layout = GridLayout(lat.d, shape, self.batch, dtype)
        self._nb = self._layout.nb
        self._view = self._layout.view
        nx, ny, nz = self._view
        self._c3 = lat.c3
        self._cf = self._c3.astype(dtype)
        self._w = lat.w.astype(dtype)
        self._opp = lat.opp.astype(np.int64)
        self._model = COLLISIONS[collision]
        self._prm = make_params(dtype, self.tau, self.smagorinsky_constant, lat.d)
        full = (self._nb, lat.q) + self._view
        # line-aligned buffers: large grids are written with non-temporal whole-line stores; on
        # the CPU their planes are skewed against 4 KiB (mlprl.lbm.stack.population_zeros), the
        # CUDA back end's host copies stay C-contiguous (one transfer each)
        if device == "cpu":
            self._f = population_zeros(full, dtype, 0)
            self._g = population_zeros(full, dtype, 1)
        else:
            self._f = aligned_zeros(full, dtype)
            self._g = aligned_zeros(full, dtype)
        #: destination size (bytes) from which the step kernel uses non-temporal stores (from
        #: this host's last-level cache size, :func:`mlprl.lbm.stack.host_nt_min_bytes`)
        self._nt_min_bytes = HOST_NT_MIN_BYTES
        self._has_prev = False
        #: nodes updated per step (all batch members)
        self._nodes = self._nb * int(np.prod(shape))
        #: the kernels' force argument when there is no body force (never read)
        self._no_force = np.zeros((1, 3, 1, 1, 1), dtype=dtype)
        self._ntype = np.zeros((self._nb,) + self._view, dtype=np.uint8)
        self._rowflag = np.zeros((self._nb, nx, ny), dtype=np.uint8)
        #: per row, the span [lo, hi) of its inner non-FLUID nodes (kernels_cpu.refresh_flags)
        self._rowspan = np.ones((self._nb, nx, ny, 2), dtype=np.int64)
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
            require_cuda()
            from .kernels_cuda import CudaBackend

            self._backend = CudaBackend(self)
        self.initialize(1.0)

    # ------------------------------------------------------------------ state
    @property
    def f(self) -> np.ndarray:
        """Post-collision populations, ``(q, *shape)`` or ``(batch, q, *shape)``.

        A live view on CPU/NumPy (writes change the state); on CUDA a host copy.
        """
        if self._backend is not None:
            return self.populations()
        return self._layout.user(self._f, 1)

    def populations(self) -> np.ndarray:
        """Host copy of the populations in the user layout."""
        if self._backend is not None:
            self._backend.download_f(self._f)
        return self._layout.user(self._f, 1).copy()

    def initialize(self, rho=1.0, u=None) -> None:
        """Set every node to equilibrium at ``rho`` (scalar or field) and ``u`` (vector or field)."""
        rho3 = self._layout.scalar_field(rho, "rho")
        if np.any(~np.isfinite(rho3)) or np.any(rho3 <= 0):
            raise ValueError("rho must be finite and > 0")
        if u is None:
            u3 = np.zeros((self._nb, 3) + self._view, dtype=self.dtype)
        else:
            u3 = self._layout.vec_to_view(u, "u")
        kc.set_equilibrium(self._f, rho3, u3, self._cf, self._w, self._prm)
        self._g[:] = self._f
        self._has_prev = False
        if self._backend is not None:
            self._backend.upload_f(self._f)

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
            self.node_updates += self._nodes
            if self.guard_every and self.time_step % self.guard_every == 0:
                self.check_divergence()

    def _step_host(self) -> None:
        """One step on the host: the NumPy oracle or the generated numba kernel, then swap."""
        has_force = self._force3 is not None
        if self.device == "numpy":
            face_u = [self._fu[0][0], self._fu[0][1], self._fu[1][0], self._fu[1][1],
                      self._fu[2][0], self._fu[2][1]]
            self._g[:] = reference.step(self._f, self._ntype, self._usolid, self._face_kind,
                                        face_u, self._face_rho, self._force3, self._c3, self._w,
                                        self._opp, self._model, self._prm)
        else:
            force = self._force3 if has_force else self._no_force
            nrows = self._nb * self._view[0] * self._view[1]
            nchunks = max(1, min(nrows, 8 * numba.get_num_threads()))
            kernel = STEP_KERNELS[(self.lattice.name, self.collision)]
            kernel(self._f, self._g, self._ntype, self._rowflag, self._rowspan, self._usolid,
                   self._face_kind,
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
        return self._layout.user(rho, 0), self._layout.user(np.ascontiguousarray(u), 1)
