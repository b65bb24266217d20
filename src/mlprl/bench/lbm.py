"""``mlprl bench lbm``: fused LBM kernels against NumPy, lbmpy and the memory-bandwidth roofline.

Every case is D2Q9 or D3Q19, float32, BGK (SRT), fully periodic, timed after a warm-up step as the
median of ``repeats`` runs of several steps. Ratios matter more than absolute figures: all numbers
of one run come from the same machine at the same moment.

- ``mlups``: our fused kernel (:class:`mlprl.lbm.LBM`, the same kernel the environments run).
- ``lbmpy_mlups``: lbmpy's generated C kernel (SRT, same lattice and size, OpenMP on, two-array
  pull with one ghost layer; its periodic ghost-layer copy is not timed), or None with a note.
- ``roofline_mlups``: measured copy bandwidth (read + write bytes of a copy of at least 2 GiB;
  the fastest of a one-thread memcpy, a parallel copy and a parallel copy with non-temporal
  stores, see :func:`measure_bandwidth_gbs`) divided by 72 bytes (D2Q9) or 152 bytes (D3Q19)
  per node update.
- ``numpy_mlups`` (256x512 only): a plain NumPy step, ``np.roll`` streaming + BGK.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from mlprl.experiments.machine import cpu_model
from mlprl.lbm import LBM, get_lattice

CASES = {
    "d2q9_256x512": ("D2Q9", (256, 512)),
    "d2q9_4096x4096": ("D2Q9", (4096, 4096)),
    "d3q19_128x128x128": ("D3Q19", (128, 128, 128)),
    "d3q19_256x256x256": ("D3Q19", (256, 256, 256)),
}
QUICK_SHAPES = {
    "d2q9_256x512": (64, 128),
    "d2q9_4096x4096": (256, 256),
    "d3q19_128x128x128": (24, 24, 24),
    "d3q19_256x256x256": (32, 32, 32),
}
BYTES_PER_UPDATE = {"D2Q9": 72, "D3Q19": 152}
TAU = 0.6


def _time_steps(step, cells: int, repeats: int, target_updates: float) -> float:
    """Median MLUPS of ``repeats`` timed runs of ``n`` calls of ``step`` (one warm-up call)."""
    step()
    t0 = time.perf_counter()
    step()
    one = max(time.perf_counter() - t0, 1e-6)
    n = int(max(1, min(target_updates / cells, 2.0 / one)))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        rates.append(cells * n / (time.perf_counter() - t0) / 1e6)
    return statistics.median(rates)


def _ours(lattice: str, shape, device: str, repeats: int, target: float, batch=None) -> float:
    sim = LBM(lattice, shape, tau=TAU, collision="bgk", dtype=np.float32, device=device,
              batch=batch, guard_every=0)
    cells = int(np.prod(shape)) * (batch or 1)
    rate = _time_steps(lambda: sim.step(1), cells, repeats, target)
    sim.check_divergence()
    return rate


def numpy_step_factory(shape):
    """A plain NumPy D2Q9 BGK step (``np.roll`` streaming), the speed reference."""
    lat = get_lattice("D2Q9")
    c = lat.c
    w = lat.w.astype(np.float32).reshape(-1, 1, 1)
    cx = c[:, 0].astype(np.float32).reshape(-1, 1, 1)
    cy = c[:, 1].astype(np.float32).reshape(-1, 1, 1)
    omega = np.float32(1.0 / TAU)
    f = np.broadcast_to(w, (9,) + tuple(shape)).astype(np.float32)
    state = {"f": f}

    def step():
        f = state["f"]
        for i in range(9):
            f[i] = np.roll(f[i], (int(c[i, 0]), int(c[i, 1])), axis=(0, 1))
        rho = f.sum(axis=0)
        ux = (f * cx).sum(axis=0) / rho
        uy = (f * cy).sum(axis=0) / rho
        cu = cx * ux + cy * uy
        feq = w * rho * (1 + 3 * cu + np.float32(4.5) * cu * cu - np.float32(1.5) * (ux * ux + uy * uy))
        f += omega * (feq - f)

    return step


def _lbmpy_step(lattice: str, shape):
    """lbmpy SRT kernel on arrays with one ghost layer, or (None, note)."""
    try:
        import pystencils as ps
        from lbmpy import LBMConfig, LBMOptimisation, LBStencil, Method, Stencil, create_lb_function
    except ImportError as exc:  # the optional ``bench`` extra
        return None, f"lbmpy not importable ({exc}); install the 'bench' extra"
    stencil = LBStencil(Stencil.D2Q9 if lattice == "D2Q9" else Stencil.D3Q19)
    q = stencil.Q
    d = len(shape)
    src, dst = ps.fields(f"src({q}), dst({q}): float32[{d}D]", layout="fzyx")
    config = LBMConfig(stencil=stencil, method=Method.SRT, relaxation_rate=1.0 / TAU,
                       compressible=True)
    opt = LBMOptimisation(symbolic_field=src, symbolic_temporary_field=dst)
    kernel_config = ps.CreateKernelConfig(target=ps.Target.CPU, default_dtype="float32")
    kernel_config.cpu.openmp.enable = True
    kernel = create_lb_function(lbm_config=config, lbm_optimisation=opt, config=kernel_config)
    # same memory order as ours: lbmpy's x (fastest in fzyx) is our contiguous last axis
    w = np.asarray(get_lattice(lattice).w, dtype=np.float32)
    base = np.empty((q,) + tuple(n + 2 for n in shape), dtype=np.float32)
    base[:] = w.reshape((q,) + (1,) * d)
    a = base.transpose(tuple(range(d, 0, -1)) + (0,))
    b = base.copy().transpose(tuple(range(d, 0, -1)) + (0,))
    bufs = [a, b]

    def step():
        kernel(src=bufs[0], dst=bufs[1])
        bufs.reverse()

    return step, None


def measure_bandwidth_gbs(nbytes: int, repeats: int = 3) -> dict:
    """Copy bandwidth in GB/s (read + write bytes) of three copies, all on the same arrays:

    - ``memcpy``: ``np.copyto``, one thread (glibc's memcpy, streaming stores for large sizes);
    - ``parallel``: a numba ``prange`` copy with plain stores, all threads (each store line is
      also read first, write-allocate traffic that the read + write count leaves out);
    - ``parallel_stream``: a ``prange`` copy of whole cache lines with non-temporal stores, all
      threads: read + write and nothing else, the fastest copy the machine offers and the
      roofline's basis (the step kernels use the same stores on large grids).
    """
    from numba import njit, prange

    from mlprl.lbm.stack import LINE_BYTES, aligned_zeros, array_pointer, store_fence, stream_line

    @njit(parallel=True, cache=False)
    def par_copy(dst, src):
        n = src.size
        chunk = 1 << 16
        for k in prange((n + chunk - 1) // chunk):
            lo = k * chunk
            hi = min(n, lo + chunk)
            for i in range(lo, hi):
                dst[i] = src[i]

    @njit(parallel=True, cache=False)
    def par_stream_copy(dst, src, line):
        n = src.size  # a multiple of the chunk
        chunk = 1 << 16
        for k in prange(n // chunk):
            d = array_pointer(dst)
            s = array_pointer(src)
            for i in range(k * chunk, (k + 1) * chunk, line):
                stream_line(d, i, s, i)
            store_fence()

    chunk = 1 << 16
    n = max(chunk, (nbytes // 4) // chunk * chunk)
    src = aligned_zeros((n,), np.float32)
    src[:] = 1.0
    dst = aligned_zeros((n,), np.float32)
    line = LINE_BYTES // 4
    copies = (
        ("memcpy", lambda: np.copyto(dst, src)),
        ("parallel", lambda: par_copy(dst, src)),
        ("parallel_stream", lambda: par_stream_copy(dst, src, line)),
    )
    for _, fn in copies:  # compile and first touch
        fn()
    out = {}
    for name, fn in copies:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        out[name] = 2 * src.nbytes / statistics.median(times) / 1e9
    if not np.array_equal(dst[:: max(1, n // 4096)], src[:: max(1, n // 4096)]):
        raise RuntimeError("bandwidth copy check failed: destination differs from source")
    return out


def _machine() -> dict:
    l3 = None
    try:
        import subprocess

        text = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in text.splitlines():
            if line.strip().startswith("L3"):
                l3 = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    import numba

    return {"cpu_model": cpu_model(), "threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
            "l3_cache": l3}


def run_lbm_bench(device: str = "cpu", repeats: int = 5, quick: bool = False) -> dict:
    """Run the benchmark; returns the JSON-ready dict described in the module docstring."""
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    if int(repeats) != repeats or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    target = 2e6 if quick else 3e7
    bw_bytes = (256 << 20) if quick else (2 << 30)
    if device == "cuda":
        from mlprl.lbm.kernels_cuda import measure_device_bandwidth_gbs

        bandwidth = {"device_copy": measure_device_bandwidth_gbs(bw_bytes)}
    else:
        bandwidth = measure_bandwidth_gbs(bw_bytes)
    bw = max(bandwidth.values())
    result: dict = {}
    for key, (lattice, shape) in CASES.items():
        shape = QUICK_SHAPES[key] if quick else shape
        row: dict = {"shape": "x".join(map(str, shape))}
        row["mlups"] = _ours(lattice, shape, device, repeats, target)
        row["lbmpy_mlups"] = None
        if device == "cpu":
            step, note = _lbmpy_step(lattice, shape)
            if step is None:
                row["lbmpy_note"] = note
            else:
                row["lbmpy_mlups"] = _time_steps(step, int(np.prod(shape)), repeats, target)
                row["vs_lbmpy"] = row["mlups"] / row["lbmpy_mlups"]
        else:
            row["lbmpy_note"] = "lbmpy peer timed on the CPU only"
        row["roofline_mlups"] = bw * 1e9 / BYTES_PER_UPDATE[lattice] / 1e6
        row["fraction_of_roofline"] = row["mlups"] / row["roofline_mlups"]
        if key == "d2q9_256x512":
            row["numpy_mlups"] = _time_steps(numpy_step_factory(shape), int(np.prod(shape)),
                                             repeats, target / 20)
            row["vs_numpy"] = row["mlups"] / row["numpy_mlups"]
        result[key] = row
    if device == "cuda":
        shape = (64, 128) if quick else (256, 512)
        batch = 4 if quick else 64
        row = {"shape": f"{batch}x" + "x".join(map(str, shape)),
               "mlups": _ours("D2Q9", shape, device, repeats, target * 4, batch=batch),
               "lbmpy_mlups": None, "roofline_mlups": bw * 1e9 / 72 / 1e6}
        row["fraction_of_roofline"] = row["mlups"] / row["roofline_mlups"]
        result["d2q9_batch64_256x512"] = row
    result["machine"] = _machine()
    result["bandwidth_gbs"] = bandwidth
    result["quick"] = bool(quick)
    result["device"] = device
    return result
