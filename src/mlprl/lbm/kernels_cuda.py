"""numba-cuda back end: one thread per node, calling the generated per-node update.

The kernel of each lattice x collision pair wraps the same generated function
``node_<lattice>_<model>`` (gather, boundary link rules, unrolled collision, store) that the CPU
kernels use on their scalar path, so the GPU and CPU compute the same update from the same source
(see :mod:`mlprl.lbm.codegen`). Populations, node flags, solid velocities, faces and forces live on
the device; the host copies in :class:`mlprl.lbm.LBM` stay authoritative for flags and faces and are
re-uploaded when they change. Guard, moments and momentum exchange download the populations (a
full copy, cheap next to a control interval of many steps) and reuse the CPU helpers.

Tested with ``NUMBA_ENABLE_CUDASIM=1`` on tiny grids; the batch axis is part of the thread index,
so a batch of small grids advances in one launch.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import cuda

from .codes import (
    P_CS2,
    P_D3,
    P_HALF,
    P_K3,
    P_K9,
    P_K15,
    P_K45,
    P_OMEGA,
    P_OMEGA_MINUS,
    P_ONE,
    P_SMAG,
    P_TAU,
    P_TWO,
    PERIODIC,
)
from .kernels_generated import CELL_FUNCTIONS

THREADS = 256
_SIMULATOR = bool(numba.config.ENABLE_CUDASIM)
#: compiled kernels per (lattice, collision, dtype); a cache of pure functions, not state
_KERNELS: dict = {}


def _make_step_kernel(node_fn, q: int, dtype, slots):
    nbdtype = np.float32 if np.dtype(dtype) == np.float32 else np.float64
    w1, w2, w3 = slots

    def step(fo, fn, ntype, usolid, face_kind, fu_x, fu_y, fu_z, face_rho, force, has_force, ci,
             cf, w, opp, prm):
        idx = cuda.grid(1)
        nb = fo.shape[0]
        nx = fo.shape[2]
        ny = fo.shape[3]
        nz = fo.shape[4]
        if idx >= nb * nx * ny * nz:
            return
        z = idx % nz
        y = (idx // nz) % ny
        x = (idx // (nz * ny)) % nx
        b = idx // (nz * ny * nx)
        px = face_kind[0] == PERIODIC
        py = face_kind[2] == PERIODIC
        pz = face_kind[4] == PERIODIC
        tmp = cuda.local.array((q, 1), dtype=nbdtype)
        k = (prm[P_ONE], prm[P_K3], prm[P_K45], prm[P_K15], prm[P_K9], prm[P_HALF], prm[P_CS2],
             prm[P_TWO], prm[P_OMEGA], prm[P_OMEGA_MINUS], prm[P_TAU], prm[P_SMAG], prm[P_D3],
             w[0], w[w1], w[w2], w[w3])
        node_fn(fo, fn, tmp, b, x, y, z, ntype, usolid, face_kind, fu_x, fu_y, fu_z, face_rho,
                force, has_force, ci, cf, w, opp, prm, k, px, py, pz)

    if not _SIMULATOR:
        return cuda.jit(step)

    # CUDA simulator (tests on the CPU): the same kernel body, but the njit node function gets
    # the numpy arrays behind the simulator's array wrappers, which numba cannot unbox.
    def simulated(*args):
        return step(*[getattr(a, "_ary", a) for a in args])

    return cuda.jit(simulated)


def _weight_slots(lattice) -> tuple[int, int, int]:
    norms = [int(v) for v in (lattice.c * lattice.c).sum(axis=1)]
    return tuple(norms.index(n) if n in norms else 0 for n in (1, 2, 3))


@cuda.jit
def _impose_kernel(f, nodes, u, rho_fixed, cf, w, prm):
    idx = cuda.grid(1)
    nb = f.shape[0]
    q = f.shape[1]
    m_count = nodes.shape[1]
    if idx >= nb * m_count:
        return
    b = idx // m_count
    m = idx % m_count
    n = nodes[b, m]
    if n < 0:
        return
    nyz = f.shape[3] * f.shape[4]
    x = n // nyz
    y = (n // f.shape[4]) % f.shape[3]
    z = n % f.shape[4]
    rho = rho_fixed[b, m]
    if math.isnan(rho):
        rho = f[b, 0, x, y, z] * 0
        for i in range(q):
            rho += f[b, i, x, y, z]
    ux = u[b, 0, m]
    uy = u[b, 1, m]
    uz = u[b, 2, m]
    usq = ux * ux + uy * uy + uz * uz
    for i in range(q):
        cu = cf[i, 0] * ux + cf[i, 1] * uy + cf[i, 2] * uz
        f[b, i, x, y, z] = w[i] * rho * (prm[P_ONE] + prm[P_K3] * cu + prm[P_K45] * cu * cu
                                         - prm[P_K15] * usq)


@cuda.jit
def _copy_kernel(dst, src):
    i = cuda.grid(1)
    if i < src.size:
        dst[i] = src[i]


def measure_device_bandwidth_gbs(nbytes: int, repeats: int = 5) -> float:
    """Device-to-device copy bandwidth (read + write bytes) with a plain copy kernel."""
    import time

    n = nbytes // 4
    src = cuda.to_device(np.ones(n, dtype=np.float32))
    dst = cuda.device_array(n, dtype=np.float32)
    blocks = (n + THREADS - 1) // THREADS
    _copy_kernel[blocks, THREADS](dst, src)
    cuda.synchronize()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _copy_kernel[blocks, THREADS](dst, src)
        cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return 2 * n * 4 / sorted(times)[len(times) // 2] / 1e9


class CudaBackend:
    """Device state and launches for one :class:`mlprl.lbm.LBM` (``device="cuda"``)."""

    def __init__(self, sim) -> None:
        self.sim = sim
        key = (sim.lattice.name, sim.collision, sim.dtype.str)
        if key not in _KERNELS:
            node_fn = CELL_FUNCTIONS[(sim.lattice.name, sim.collision)][2]
            _KERNELS[key] = _make_step_kernel(node_fn, sim.lattice.q, sim.dtype,
                                              _weight_slots(sim.lattice))
        self.kernel = _KERNELS[key]
        self.d_f = cuda.to_device(sim._f)
        self.d_g = cuda.to_device(sim._g)
        self.d_c3 = cuda.to_device(sim._c3)
        self.d_cf = cuda.to_device(sim._cf)
        self.d_w = cuda.to_device(sim._w)
        self.d_opp = cuda.to_device(sim._opp)
        self.d_prm = cuda.to_device(sim._prm)
        self.d_dummy_force = cuda.to_device(np.zeros((1, 3, 1, 1, 1), dtype=sim.dtype))
        self.flags_changed()
        self.faces_changed()
        self.force_changed()
        self.impose_changed()

    # -- host <-> device
    def upload_f(self, host) -> None:
        self.d_f.copy_to_device(host)

    def download_f(self, host) -> None:
        self.d_f.copy_to_host(host)

    def flags_changed(self) -> None:
        self.d_ntype = cuda.to_device(self.sim._ntype)
        self.d_usolid = cuda.to_device(self.sim._usolid)

    def faces_changed(self) -> None:
        s = self.sim
        self.d_face_kind = cuda.to_device(s._face_kind)
        self.d_fu = [cuda.to_device(a) for a in s._fu]
        self.d_face_rho = cuda.to_device(s._face_rho)

    def force_changed(self) -> None:
        f3 = self.sim._force3
        self.d_force = None if f3 is None else cuda.to_device(f3)

    def impose_changed(self) -> None:
        imp = self.sim._impose
        self.d_impose = None if imp is None else tuple(cuda.to_device(a) for a in imp)

    # -- time step
    def step(self) -> None:
        s = self.sim
        nb, q, nx, ny, nz = s._f.shape
        total = nb * nx * ny * nz
        blocks = (total + THREADS - 1) // THREADS
        has_force = self.d_force is not None
        force = self.d_force if has_force else self.d_dummy_force
        self.kernel[blocks, THREADS](self.d_f, self.d_g, self.d_ntype, self.d_usolid,
                                     self.d_face_kind, self.d_fu[0], self.d_fu[1], self.d_fu[2],
                                     self.d_face_rho, force, has_force, self.d_c3, self.d_cf,
                                     self.d_w, self.d_opp, self.d_prm)
        self.d_f, self.d_g = self.d_g, self.d_f
        if self.d_impose is not None:
            nodes, uu, rr = self.d_impose
            count = nodes.shape[0] * nodes.shape[1]
            if count:
                _impose_kernel[(count + THREADS - 1) // THREADS, THREADS](
                    self.d_f, nodes, uu, rr, self.d_cf, self.d_w, self.d_prm)

    def density_guard(self):
        from . import kernels_cpu as kc

        host = self.d_f.copy_to_host()
        return kc.density_guard(host, self.sim._ntype)

    def previous_region(self, starts, sizes):
        """Populations before the last step (full host copy)."""
        return self.d_g.copy_to_host()

