"""Fused numba kernels against the plain NumPy oracle, and the CUDA kernels under CUDASIM.

The oracle (:mod:`mlprl.lbm.reference`) streams with ``np.roll`` and applies the boundary rules on
index arrays; the CPU kernels are generated, unrolled per lattice (:mod:`mlprl.lbm.codegen`). Both
implement the same update, so after 15 steps in float64 they must agree to round-off: tolerance
1e-12 absolute on populations of order 0.1 (a few hundred float64 operations per value, each
~1e-16; any wrong link or coefficient gives differences of order 1e-4 or more). float32 runs agree
to 1e-5 (float32 round-off ~6e-8 per operation, accumulated over the steps).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap

import llvmlite.binding
import numpy as np
import pytest

from mlprl.lbm import LBM
from mlprl.lbm.codegen import GENERATED_PATH, module_source
from mlprl.lbm.stack import LINE_BYTES, aligned_zeros

SHAPES = {"D2Q9": (12, 10), "D3Q19": (8, 7, 6), "D3Q27": (6, 5, 7)}
COLLISIONS = ["bgk", "trt", "rbgk_smagorinsky"]


def _faces(config: str, d: int) -> dict:
    zero = (0.0,) * (d - 1)
    if config == "channel":  # velocity inlet, outflow, moving and resting walls
        faces = {
            "x0": ("velocity", {"velocity": (0.03,) + zero}),
            "x1": ("outflow", {}),
            "y0": ("wall", {}),
            "y1": ("wall", {"velocity": (0.02,) + zero}),
        }
        if d == 3:
            faces.update({"z0": ("wall", {}), "z1": ("outflow", {})})
        return faces
    if config == "pressure":  # pressure faces, an outflow face, periodic z
        return {
            "x0": ("pressure", {"density": 1.01}),
            "x1": ("pressure", {}),
            "y0": ("wall", {}),
            "y1": ("outflow", {}),
        }
    if config == "outflow":  # an open box (the fish window's faces): outflow on every face
        return {face: ("outflow", {}) for face in ("x0", "x1", "y0", "y1", "z0", "z1")[:2 * d]}
    return {}


def _build(device, lattice, collision, config, dtype=np.float64, batch=None, seed=0, shape=None):
    shape = SHAPES[lattice] if shape is None else shape
    d = len(shape)
    sim = LBM(lattice, shape, tau=0.56, collision=collision, device=device, dtype=dtype,
              batch=batch)
    rng = np.random.default_rng(seed)
    lead = () if batch is None else (batch,)
    sim.initialize(1 + 0.01 * rng.standard_normal(lead + shape),
                   0.03 * rng.standard_normal(lead + (d,) + shape))
    for face, (kind, kwargs) in _faces(config, d).items():
        sim.set_face(face, kind, **kwargs)
    grid = np.indices(shape)
    center = np.array(shape) / 2
    mask = sum((grid[a] - center[a]) ** 2 for a in range(d)) < (min(shape) / 5) ** 2
    if config == "outflow":  # a solid touching the x0 face: clamped outflow sources are solid
        mask |= (grid[0] == 0) & (grid[1] < 2)
    wall_u = np.zeros((d,) + shape)
    wall_u[0], wall_u[1] = 0.02, -0.01
    sim.set_solid(mask, wall_u)
    if config != "periodic":
        sim.force = 1e-4 * rng.standard_normal(lead + (d,) + shape)
    return sim, mask, center


@pytest.mark.parametrize("lattice", list(SHAPES))
@pytest.mark.parametrize("collision", COLLISIONS)
def test_cpu_kernel_matches_numpy_oracle(lattice, collision):
    """Every lattice x collision, each boundary kind and moving solids, with and without force."""
    for config in ("periodic", "channel", "pressure", "outflow"):
        ref, mask, center = _build("numpy", lattice, collision, config)
        cpu, _, _ = _build("cpu", lattice, collision, config)
        ref.step(15)
        cpu.step(15)
        np.testing.assert_allclose(cpu.f, ref.f, rtol=0, atol=1e-12, err_msg=config)
        f_ref, t_ref = ref.momentum_exchange(mask, center)
        f_cpu, t_cpu = cpu.momentum_exchange(mask, center)
        np.testing.assert_allclose(f_cpu, f_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t_cpu, t_ref, rtol=0, atol=1e-11)
        rho_r, u_r = ref.macroscopic()
        rho_c, u_c = cpu.macroscopic()
        np.testing.assert_allclose(u_c, u_r, rtol=0, atol=1e-12)
        assert np.abs(ref.f - _build("numpy", lattice, collision, config)[0].f).max() > 1e-4


@pytest.mark.parametrize("lattice", ["D3Q19", "D3Q27"])
@pytest.mark.parametrize("shape", [(5, 4, 37), (3, 5, 70), (4, 3, 1), (3, 3, 19)])
def test_3d_long_rows_match_numpy_oracle(lattice, shape):
    """Rows long enough for the vectorised interior loop (whole 8-cell vectors, then the last
    vector again), a remainder-free and a one-cell row: every boundary kind, moving solids,
    forcing and a batch of 2 against the NumPy oracle, 1e-12 in float64."""
    for collision in ("bgk", "rbgk_smagorinsky"):
        for config in ("periodic", "channel", "pressure", "outflow"):
            for batch in (None, 2):
                ref, _, _ = _build("numpy", lattice, collision, config, batch=batch, shape=shape)
                cpu, _, _ = _build("cpu", lattice, collision, config, batch=batch, shape=shape)
                ref.step(6)
                cpu.step(6)
                np.testing.assert_allclose(
                    cpu.f, ref.f, rtol=0, atol=1e-12, err_msg=f"{collision} {config} {batch}"
                )


@pytest.mark.parametrize("lattice,shape,dtype,atol", [
    ("D2Q9", (12, 64), np.float32, 1e-5),
    ("D3Q19", (5, 4, 32), np.float64, 1e-12),
    ("D3Q27", (4, 3, 16), np.float64, 1e-12),
])
def test_streaming_store_rows_match_numpy_oracle(lattice, shape, dtype, atol):
    """The non-temporal-store row path (whole cache lines streamed to line-aligned rows; the
    solver uses it from ``NT_MIN_BYTES`` on, forced here on small grids with
    ``_nt_min_bytes = 0``): rows of 2 or 4 cache lines (first, middle and last-line cases), every
    boundary kind (every row streams; non-FLUID end nodes go through the end-node slots, inner
    non-FLUID nodes are redone after the chunk's fence),
    moving solids, forcing and a batch of 2 against the NumPy oracle. Tolerances as above:
    1e-12 in float64, 1e-5 in float32."""
    for collision in ("bgk", "rbgk_smagorinsky"):
        for config in ("periodic", "channel", "pressure", "outflow"):
            for batch in (None, 2):
                ref, _, _ = _build("numpy", lattice, collision, config, dtype=dtype, batch=batch,
                                   shape=shape)
                cpu, _, _ = _build("cpu", lattice, collision, config, dtype=dtype, batch=batch,
                                   shape=shape)
                cpu._nt_min_bytes = 0
                # the streaming path's preconditions: line-aligned buffers, whole-line rows
                assert cpu._f.ctypes.data % LINE_BYTES == 0
                assert cpu._g.ctypes.data % LINE_BYTES == 0
                assert (shape[-1] * np.dtype(dtype).itemsize) % LINE_BYTES == 0
                ref.step(6)
                cpu.step(6)
                np.testing.assert_allclose(
                    cpu.f, ref.f, rtol=0, atol=atol, err_msg=f"{collision} {config} {batch}"
                )


@pytest.mark.parametrize("streaming", [False, True])
def test_boundary_rows_of_a_moving_box_match_numpy_oracle(streaming):
    """The CPU kernel's boundary-row paths on a jet-like set-up against the NumPy oracle: D2Q9
    ``rbgk_smagorinsky`` float64, open (pressure) faces on all four sides, so that every row
    ends on a non-FLUID node (``ROW_ENDS``: the inline end nodes, through the streaming rows'
    end-node slots when streaming), the two x-face rows and the rows crossing a moving box hold
    inner non-FLUID nodes (``ROW_INNER``: the unrolled boundary gather, after the chunk's fence
    when streaming); the box's mask moves every step (uncovered nodes refilled). Tolerance as
    above (1e-12 in float64)."""
    from mlprl.lbm.codes import ROW_ENDS, ROW_INNER

    shape = (24, 64)
    sims = []
    for device in ("numpy", "cpu"):
        sim = LBM("D2Q9", shape, tau=0.52, collision="rbgk_smagorinsky", device=device,
                  dtype=np.float64)
        rng = np.random.default_rng(3)
        sim.initialize(1 + 0.01 * rng.standard_normal(shape), 0.03 * rng.standard_normal((2,) + shape))
        for face, density in (("x0", 1.01), ("x1", 1.0), ("y0", 0.99), ("y1", 1.0)):
            sim.set_face(face, "pressure", density=density)
        sim._nt_min_bytes = 0 if streaming else 1 << 62
        sims.append(sim)
    grid = np.indices(shape)
    for n in range(8):
        mask = (np.abs(grid[0] - 11.5) < 4) & (np.abs(grid[1] - 30 - n) < 6)
        wall_u = np.zeros((2,) + shape)
        wall_u[1][mask] = 0.02
        for sim in sims:
            sim.set_solid(mask, wall_u)
            sim.step(1)
    ref, cpu = sims
    flags = np.bincount(cpu._rowflag.ravel(), minlength=3)
    assert flags[ROW_ENDS] > 0 and flags[ROW_INNER] >= 2 + 7, flags
    np.testing.assert_allclose(cpu.f, ref.f, rtol=0, atol=1e-12)


def test_streaming_threshold_follows_the_last_level_cache():
    """The streaming rows start where the two population buffers no longer fit in the host's
    last-level cache together (at most NT_MIN_BYTES); an unknown cache gives NT_MIN_BYTES, and
    the solver takes this host's value."""
    from mlprl.lbm.stack import HOST_NT_MIN_BYTES, NT_MIN_BYTES, host_nt_min_bytes

    assert host_nt_min_bytes(8 << 20) == 4 << 20
    assert host_nt_min_bytes(1 << 30) == NT_MIN_BYTES
    assert host_nt_min_bytes(0) == NT_MIN_BYTES
    assert LBM("D2Q9", (8, 16))._nt_min_bytes == HOST_NT_MIN_BYTES


def _host_vector_bytes() -> int:
    """Widest float vector register of this host, from LLVM's reading of its CPU features (the
    same reading numba's ``host`` target compiles for): 64 bytes with AVX-512F, 32 with AVX, 16
    otherwise."""
    features = llvmlite.binding.get_host_cpu_features()
    if features.get("avx512f", False):
        return 64
    if features.get("avx", False):
        return 32
    return 16


def _check_streaming_asm(stream: str, row: str, q: int, vector_bytes: int) -> None:
    """What the streaming-row code generation promises, on any x86-64 host: each line prefetches
    its q source lines (``prefetcht0``), the q stored lines are written only by non-temporal
    stores (``vmovntps``) that cover each 64-byte line exactly (q stores per line with 512-bit
    registers, 2q with 256-bit, 4q with 128-bit), no gathers; and on an AVX-512 host the cell
    arithmetic of the streaming row runs on 512-bit registers while the plain row function keeps
    LLVM's 256-bit default."""
    register = {64: "%zmm", 32: "%ymm", 16: "%xmm"}[vector_bytes]
    nt_lines = [ln for ln in stream.splitlines() if "vmovntps" in ln]
    assert stream.count("prefetcht0") == q, "streaming row: one prefetch per source line"
    assert len(nt_lines) == q * (LINE_BYTES // vector_bytes), "non-temporal stores per line"
    assert all(register in ln for ln in nt_lines), f"non-temporal stores from {register}"
    assert "gather" not in stream and "gather" not in row
    if vector_bytes == 64:
        assert stream.count("%zmm") > 500
        assert row.count("%zmm") == 0 and row.count("%ymm") > 500


def _compiled_d3q19_asm() -> tuple[str, str]:
    """Assembly of fresh, uncached copies of the D3Q19 BGK float32 streaming and plain rows."""
    from numba import njit, types

    from mlprl.lbm import kernels_generated as kg
    from mlprl.lbm.stack import NoAliasCompiler, WideNoAliasCompiler

    ptr = types.CPointer(types.float32)
    k = types.UniTuple(types.float32, 17)
    opts = dict(fastmath=True, error_model="numpy")
    stream_fn = njit(pipeline_class=WideNoAliasCompiler, **opts)(kg.stream_d3q19_bgk.py_func)
    row_fn = njit(pipeline_class=NoAliasCompiler, **opts)(kg.row_d3q19_bgk.py_func)
    stream_sig = (ptr,) * 43 + (types.intp, types.boolean, k)
    row_sig = (ptr,) * 41 + (types.intp, types.intp, types.boolean, k)
    stream_fn.compile(stream_sig)
    row_fn.compile(row_sig)
    return stream_fn.inspect_asm(stream_sig), row_fn.inspect_asm(row_sig)


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="x86 code")
def test_streaming_rows_prefetch_and_use_the_wide_vectors():
    """Code generation of the streaming rows (D3Q19 BGK, float32), read from the compiled
    assembly against what holds on this host (:func:`_check_streaming_asm`): q prefetches and
    non-temporal stores covering each 64-byte line at the host's vector width; 512-bit cell
    arithmetic only where the host has AVX-512. The check must also reject a stream function
    that lost its prefetches and streaming stores: the plain row function is exactly that."""
    stream, row = _compiled_d3q19_asm()
    width = _host_vector_bytes()
    _check_streaming_asm(stream, row, q=19, vector_bytes=width)
    with pytest.raises(AssertionError):  # no prefetch, plain stores: must fail
        _check_streaming_asm(row, row, q=19, vector_bytes=width)
    no_nt = "\n".join(ln for ln in stream.splitlines() if "vmovntps" not in ln)
    with pytest.raises(AssertionError):  # prefetches kept, streaming stores lost
        _check_streaming_asm(no_nt, row, q=19, vector_bytes=width)
    no_pf = stream.replace("prefetcht0", "nop")
    with pytest.raises(AssertionError):  # streaming stores kept, prefetches lost
        _check_streaming_asm(no_pf, row, q=19, vector_bytes=width)


def test_aligned_zeros_is_line_aligned_and_zero():
    """The solver's population buffers start on a cache line and are zero-filled."""
    for shape, dtype in (((2, 9, 3, 1, 5), np.float32), ((1, 19, 2, 3, 7), np.float64)):
        a = aligned_zeros(shape, dtype)
        assert a.shape == shape and a.dtype == dtype and a.flags.c_contiguous
        assert a.ctypes.data % LINE_BYTES == 0
        assert not a.any()


def test_float32_kernel_matches_oracle():
    """float32 storage and arithmetic (the default) against the float32 oracle."""
    ref, _, _ = _build("numpy", "D2Q9", "bgk", "channel", dtype=np.float32)
    cpu, _, _ = _build("cpu", "D2Q9", "bgk", "channel", dtype=np.float32)
    ref.step(15)
    cpu.step(15)
    assert cpu.f.dtype == np.float32
    np.testing.assert_allclose(cpu.f, ref.f, rtol=0, atol=1e-5)


def test_batch_members_evolve_independently():
    """A batch of 2 equals two separate simulations started from the same members (exactly)."""
    batched, _, _ = _build("cpu", "D2Q9", "trt", "channel", batch=2, seed=3)
    batched.step(10)
    f0 = batched.f[0].copy()
    single = LBM("D2Q9", SHAPES["D2Q9"], tau=0.56, collision="trt", dtype=np.float64)
    rng = np.random.default_rng(3)
    rho = 1 + 0.01 * rng.standard_normal((2,) + SHAPES["D2Q9"])
    u = 0.03 * rng.standard_normal((2, 2) + SHAPES["D2Q9"])
    single.initialize(rho[0], u[0])
    for face, (kind, kwargs) in _faces("channel", 2).items():
        single.set_face(face, kind, **kwargs)
    grid = np.indices(SHAPES["D2Q9"])
    center = np.array(SHAPES["D2Q9"]) / 2
    mask = sum((grid[a] - center[a]) ** 2 for a in range(2)) < (10 / 5) ** 2
    wall_u = np.zeros((2,) + SHAPES["D2Q9"])
    wall_u[0], wall_u[1] = 0.02, -0.01
    single.set_solid(mask, wall_u)
    single.force = 1e-4 * rng.standard_normal((2, 2) + SHAPES["D2Q9"])[0]
    single.step(10)
    assert batched.node_updates == 2 * 10 * 120
    np.testing.assert_array_equal(single.f, f0)


def test_generated_module_is_current():
    """kernels_generated.py is exactly what codegen.py emits (regenerate after edits)."""
    assert GENERATED_PATH.read_text() == module_source()


_CUDA_SCRIPT = textwrap.dedent(
    """
    import json, os
    os.environ["NUMBA_ENABLE_CUDASIM"] = "1"
    import numpy as np
    from mlprl.lbm import LBM
    out = {}
    for lattice, shape in (("D2Q9", (8, 6)), ("D3Q19", (4, 3, 5))):
        d = len(shape)
        res = []
        for device in ("numpy", "cuda"):
            sim = LBM(lattice, shape, tau=0.6, collision="trt", device=device, dtype=np.float64)
            rng = np.random.default_rng(1)
            sim.initialize(1 + 0.01 * rng.standard_normal(shape),
                           0.02 * rng.standard_normal((d,) + shape))
            sim.set_face("x0", "velocity", velocity=(0.02,) + (0.0,) * (d - 1))
            sim.set_face("x1", "outflow")
            sim.set_face("y0", "wall", velocity=(0.01,) + (0.0,) * (d - 1))
            sim.set_face("y1", "wall")
            mask = np.zeros(shape, bool)
            mask[(3, 2) + (2,) * (d - 2)] = True
            sim.set_solid(mask, np.full((d,) + shape, 0.01))
            sim.force = np.full((d,) + shape, 1e-4)
            sim.step(3)
            res.append(sim.populations())
        out[lattice] = float(np.abs(res[0] - res[1]).max())
    print(json.dumps(out))
    """
)


def test_cuda_kernels_match_oracle_under_cudasim():
    """CUDA kernels (run by the CUDA simulator on the CPU, tiny grids) equal the oracle."""
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    proc = subprocess.run([sys.executable, "-c", _CUDA_SCRIPT], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    errors = json.loads(proc.stdout.strip().splitlines()[-1])
    for lattice, err in errors.items():
        assert err < 1e-12, (lattice, err)


def _cuda_gpu_visible() -> bool:
    """A real CUDA GPU (not the simulator) that numba-cuda can use."""
    if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1":
        return False
    try:
        from numba import cuda

        return bool(cuda.is_available())
    except Exception:  # numba-cuda missing or its driver unusable: no GPU to test on
        return False


@pytest.mark.skipif(not _cuda_gpu_visible(), reason="needs a CUDA GPU (benchmarks/gpu/run.sh)")
@pytest.mark.parametrize("lattice", list(SHAPES))
@pytest.mark.parametrize("collision", COLLISIONS)
def test_cuda_kernels_match_numpy_oracle_on_the_gpu(lattice, collision):
    """On a real GPU: every lattice x collision, each boundary kind, moving solids and forcing,
    the CUDA kernels against the NumPy oracle after 15 steps in float64 (1e-12, as the CPU
    kernels), and a batch of 2 copies; float32 to 1e-5."""
    for config in ("periodic", "channel", "pressure"):
        for batch in (None, 2):
            ref, _, _ = _build("numpy", lattice, collision, config, batch=batch)
            gpu, _, _ = _build("cuda", lattice, collision, config, batch=batch)
            ref.step(15)
            gpu.step(15)
            np.testing.assert_allclose(gpu.f, ref.f, rtol=0, atol=1e-12,
                                       err_msg=f"{config} batch={batch}")
        ref, _, _ = _build("numpy", lattice, collision, config, dtype=np.float32)
        gpu, _, _ = _build("cuda", lattice, collision, config, dtype=np.float32)
        ref.step(15)
        gpu.step(15)
        np.testing.assert_allclose(gpu.f, ref.f, rtol=0, atol=1e-5, err_msg=f"{config} float32")


def test_outflow_side_faces_skip_the_special_node_pass():
    """On an outflow face across x or y, the row's vector path reads the neighbour row clamped
    into the domain, which is the outflow rule itself (pull from the source clamped into the
    domain), so the inner NEAR nodes there need no special-node pass: their rows are flagged
    ``ROW_ENDS`` (only the z-face end nodes are redone). A solid next to such a node, or a
    pressure face instead of the outflow one, brings the pass back (``ROW_INNER``). The
    populations match the oracle either way (``test_cpu_kernel_matches_numpy_oracle``,
    configuration "outflow")."""
    from mlprl.lbm.codes import NEAR, ROW_ENDS, ROW_INNER

    def flags(x0_kind, solid_at=None):
        sim = LBM("D3Q19", (6, 5, 9), tau=0.6, device="cpu")
        for face in ("x0", "x1", "y0", "y1", "z0", "z1"):
            sim.set_face(face, x0_kind if face == "x0" else "outflow")
        if solid_at is not None:
            mask = np.zeros((6, 5, 9), dtype=bool)
            mask[solid_at] = True
            sim.set_solid(mask)
        sim.step(1)  # flags are refreshed before the step that needs them
        return sim._ntype[0], sim._rowflag[0]

    ntype, rowflag = flags("outflow")
    assert (ntype[0, :, 1:-1] == NEAR).all() and (ntype[:, 0, 1:-1] == NEAR).all()
    assert (rowflag[0, :] == ROW_ENDS).all() and (rowflag[:, 0] == ROW_ENDS).all()
    assert (rowflag[5, :] == ROW_ENDS).all() and (rowflag[:, 4] == ROW_ENDS).all()
    _, rowflag = flags("outflow", solid_at=(0, 2, 4))
    assert rowflag[0, 2] == ROW_INNER and rowflag[0, 3] == ROW_INNER
    assert rowflag[1, 2] == ROW_INNER and rowflag[0, 4] == ROW_ENDS
    _, rowflag = flags("pressure")
    assert (rowflag[0, :] == ROW_INNER).all() and (rowflag[5, 1:4] == ROW_ENDS).all()
