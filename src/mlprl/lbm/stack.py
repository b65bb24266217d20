"""Low-level helpers for the numba CPU kernels: raw row pointers and ``restrict`` functions.

LLVM cannot prove that heap arrays (numba arguments or ``np.empty`` results) do not alias, so a
loop that reads 19 population rows and writes 19 others needs more runtime alias checks than the
loop vectoriser accepts and stays scalar.

Numba array indexing with a signed index also handles negative indices (``a[-1]`` is the last
item); inside a loop that select makes the address non-affine, and LLVM then vectorises the loop
with gathers. :func:`row_pointer` returns a raw pointer whose indexing is plain address
arithmetic (no wraparound, no bounds check): ``p[z - 1]`` becomes a contiguous vector load.
A function compiled with :class:`NoAliasCompiler` gets its pointer arguments marked ``noalias``
(C's ``restrict``), so a loop over q source and q destination rows vectorises with no runtime
alias checks and no staging copy (the previous kernels staged the rows through stack buffers,
which cost three extra loads/stores per population and, with signed indices, gathers).

Non-temporal row stores (grids larger than the cache): a plain store first reads its cache
line from memory (read-for-ownership), so a two-buffer step moves three streams per population
where a copy moves two. :func:`stream_line` writes a whole, line-aligned 64-byte line with a
streaming store (``vmovntps``) that skips that read; :func:`store_fence` (``sfence``) orders
those stores before the next kernel call; :func:`aligned_zeros` allocates the line-aligned
population buffers they need.

Skewed population planes (:func:`population_zeros`): a step reads q source rows and writes q
destination rows at the same offset ``z`` of their planes. When a plane's size is a multiple of
4 KiB (every power-of-two grid from 32x32 on), all 2q addresses share their low 12 bits: they
fall into one set of the 8-way L1 data cache and the core's store-to-load check sees false
(4K-aliasing) conflicts between them. The population buffers are therefore allocated with each
plane padded so that consecutive planes start :data:`PLANE_SKEW_LINES` cache lines apart modulo
4 KiB, and the second buffer :data:`BUFFER_SKEW_LINES` lines further (measured on a 2-core AMD
EPYC, Zen 3, one thread, D2Q9 256x512 in cache: 190 MLUPS unpadded against 360 at 250x520, whose
planes are not 4 KiB multiples; docs/performance.md).
"""

from __future__ import annotations

import platform

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils, lowering
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.core.compiler_machinery import PassManager, register_pass
from numba.core.typed_passes import NativeLowering
from numba.extending import intrinsic


@intrinsic
def row_pointer(typingctx, arr, i0, i1, i2, i3):
    """``row_pointer(a, b, i, x, y)`` -> pointer to ``a[b, i, x, y, 0]`` of a 5-D array whose last
    axis is contiguous, so that ``p[z]`` is ``a[b, i, x, y, z]``.

    ``a`` is C-contiguous, or (layout ``A``) a :func:`population_zeros` buffer: C-contiguous
    within each plane ``a[b, i]``, planes padded; the address uses the array's strides either
    way. The caller guarantees the unit stride of the last axis for an ``A`` array (the solver
    allocates its buffers so). The indices must lie in range (no wraparound, no bounds check);
    the pointer is valid while ``a`` is alive. Other array types are a typing error.
    """
    if not (isinstance(arr, types.Array) and arr.ndim == 5 and arr.layout in ("C", "A")):
        return None
    idx = (i0, i1, i2, i3)
    if not all(isinstance(t, types.Integer) for t in idx):
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        inds = [context.cast(builder, v, t, types.intp) for v, t in zip(args[1:], idx, strict=True)]
        inds.append(context.get_constant(types.intp, 0))
        return cgutils.get_item_pointer2(context, builder, data=ary.data,
                                         shape=cgutils.unpack_tuple(builder, ary.shape),
                                         strides=cgutils.unpack_tuple(builder, ary.strides),
                                         layout=aryty.layout, inds=inds)

    return types.CPointer(arr.dtype)(arr, i0, i1, i2, i3), codegen


class _VectorWidthAttributes(ir.values.FunctionAttributes):
    """LLVM function attributes plus the string attributes that set the vector width."""

    def __init__(self, bits: int):
        super().__init__()
        self.bits = bits

    def _to_list(self, ret_type):
        return super()._to_list(ret_type) + [
            f'"prefer-vector-width"="{self.bits}"',
            f'"min-legal-vector-width"="{self.bits}"',
        ]


def _row_lowering(vector_bits: int | None):
    """numba's lowering class, with the lowered function marked ``noinline`` and, if
    ``vector_bits`` is given, compiled for vectors of that width.

    ``noinline`` keeps the function's own code generation attributes: inlined into its caller
    (the ``prange`` step kernel), it would be compiled with the caller's vector width.
    """

    class RowLower(lowering.Lower):
        def lower(self):
            add_ir_module = self.library.add_ir_module
            name = self.fndesc.mangled_name

            def add_marked(module):
                for fn in module.functions:
                    if fn.name == name and not fn.is_declaration:
                        attrs = (_VectorWidthAttributes(vector_bits) if vector_bits
                                 else ir.values.FunctionAttributes())
                        for a in fn.attributes:
                            if a != "alwaysinline":
                                attrs.add(a)
                        attrs.add("noinline")
                        fn.attributes = attrs
                add_ir_module(module)

            self.library.add_ir_module = add_marked
            try:
                super().lower()
            finally:
                del self.library.add_ir_module

    return RowLower


def _lowering_pass(name: str, lower_class):
    """A registered copy of numba's ``NativeLowering`` pass that lowers with ``lower_class``."""
    cls = type(name, (NativeLowering,), {"_name": f"mlprl_{name}",
                                         "lowering_class": property(lambda self: lower_class)})
    return register_pass(mutates_CFG=True, analysis_only=False)(cls)


#: vector width (bits) of the streaming-row functions (:class:`WideNoAliasCompiler`). LLVM's
#: x86 tuning prefers 256-bit vectors even on AVX-512 hosts (``prefer-256-bit``); a streaming
#: row is computed one cache line (16 float32) at a time, one 512-bit register per population,
#: which is 1.15x faster on one core at D3Q19 256^3 (docs/performance-lbm.md). Hosts without
#: AVX-512 use their widest vectors, so the attribute is harmless there.
WIDE_VECTOR_BITS = 512
_RowNativeLowering = _lowering_pass("row_native_lowering", _row_lowering(None))
_WideRowNativeLowering = _lowering_pass("wide_row_native_lowering",
                                        _row_lowering(WIDE_VECTOR_BITS))


class NoAliasCompiler(CompilerBase):
    """Numba's nopython pipeline with every pointer argument of the function marked ``noalias``.

    For a function whose pointer arguments address disjoint memory (the q source rows of one
    buffer and the q destination rows of the other), this is the C ``restrict`` qualifier: LLVM
    then vectorises loops over those rows without runtime alias checks. The caller guarantees
    that no two arguments overlap where one of them is written. The function is never inlined
    (:func:`_row_lowering`).
    """

    _lowering = _RowNativeLowering

    def define_pipelines(self):
        self.state.flags.noalias = True
        pm = PassManager("nopython_rows")
        for part in (DefaultPassBuilder.define_untyped_pipeline(self.state),
                     DefaultPassBuilder.define_typed_pipeline(self.state),
                     DefaultPassBuilder.define_nopython_lowering_pipeline(self.state)):
            pm.passes.extend(part.passes)
        if sum(p is NativeLowering for p, _ in pm.passes) != 1:
            raise RuntimeError("numba's nopython pipeline changed: expected one NativeLowering "
                               "pass to replace (mlprl.lbm.stack.NoAliasCompiler)")
        pm.passes[:] = [(self._lowering, d) if p is NativeLowering else (p, d)
                        for p, d in pm.passes]
        pm.finalize()
        return [pm]


class WideNoAliasCompiler(NoAliasCompiler):
    """:class:`NoAliasCompiler` for :data:`WIDE_VECTOR_BITS`-bit vectors.

    Used for the streaming rows only: on the short rows of the plain path (the environments'
    grids, 10-20 cells) the 512-bit row function was slower than the 256-bit one (measured at
    D3Q19 60x60x20, one thread: 58 against 65-73 MLUPS), on 64^3 faster (82 against 70).
    """

    _lowering = _WideRowNativeLowering


# ---------------------------------------------------------------- non-temporal row stores
_X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")
#: bytes of one cache line: the unit of a non-temporal (streaming) store
LINE_BYTES = 64
#: the fused step kernels stream (non-temporal stores) into a destination buffer of at least
#: this many bytes; smaller grids, likely to stay in the last-level cache, use plain stores
#: (chosen by measurement: docs/performance-lbm.md)
NT_MIN_BYTES = 64 << 20


def last_level_cache_bytes() -> int | None:
    """Size of this host's largest (last-level) CPU cache in bytes, or None when unknown.

    Read from Linux's ``/sys/devices/system/cpu/cpu0/cache/index*/`` (level and size of each
    cache of CPU 0); other systems report None.
    """
    import glob
    import os

    best = None
    for d in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*"):
        try:
            with open(os.path.join(d, "type")) as fh:
                if fh.read().strip() == "Instruction":
                    continue
            with open(os.path.join(d, "size")) as fh:
                text = fh.read().strip().upper()
        except OSError:
            continue
        mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(text[-1:], 1)
        digits = text[:-1] if text[-1:] in "KMG" else text
        if not digits.isdigit():
            continue
        size = int(digits) * mult
        best = size if best is None else max(best, size)
    return best


def host_nt_min_bytes(llc_bytes: int | None = None) -> int:
    """Destination size from which the step kernels stream on this host (chosen at run time).

    A two-buffer step keeps both population buffers hot; once they no longer fit in the
    last-level cache together (destination >= half of it), every plain store costs a
    read-for-ownership from memory, which the streaming rows skip. Measured on a 2-core AMD
    EPYC with an 8 MiB L3 (docs/performance.md, "Jet environment step"): D2Q9 256x512
    (4.7 MB per buffer) 1.3-1.4x faster per CPU-second streaming. Hosts with a larger cache keep
    plain stores up to the cache (at most :data:`NT_MIN_BYTES`, the threshold measured on the
    earlier AVX-512 host); an unknown cache size gives :data:`NT_MIN_BYTES`.
    """
    llc = last_level_cache_bytes() if llc_bytes is None else llc_bytes
    if not llc:
        return NT_MIN_BYTES
    return min(NT_MIN_BYTES, llc // 2)


HOST_NT_MIN_BYTES = host_nt_min_bytes()
"""This host's :func:`host_nt_min_bytes`, computed once at import."""
#: the streaming rows prefetch each source row this many cache lines ahead of the line being
#: computed (rows are contiguous along y, so near a row's end this is the next row's start):
#: with 19 (D3Q19) concurrent read streams per thread the hardware prefetchers fall behind
#: (measured: docs/performance-lbm.md)
PREFETCH_LINES = 24


def aligned_zeros(shape, dtype) -> np.ndarray:
    """Zero-filled C-contiguous array whose data start on a ``LINE_BYTES`` boundary.

    numpy's default allocations are 16-byte aligned; the kernels' non-temporal row stores write
    whole cache lines and need every destination row to start on a line boundary.
    """
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    raw = np.zeros(nbytes + LINE_BYTES, dtype=np.uint8)
    start = (-raw.ctypes.data) % LINE_BYTES
    return raw[start:start + nbytes].view(dtype).reshape(shape)


#: consecutive population planes start this many cache lines apart modulo 4 KiB (odd, so that
#: the q <= 27 planes of a buffer fall into distinct line slots of a 4 KiB page)
PLANE_SKEW_LINES = 5
#: the second population buffer starts this many lines after the first modulo 4 KiB: with plane
#: slots ``5 i`` and ``5 j + 2`` (mod 64) no source plane shares a slot with a destination
#: plane while ``|i - j| < 26``
BUFFER_SKEW_LINES = 2
_PAGE_BYTES = 4096


def population_zeros(shape, dtype, buffer_index: int = 0) -> np.ndarray:
    """Zero-filled population buffer ``(nb, q, nx, ny, nz)`` with skewed, line-aligned planes.

    Each plane ``a[b, i]`` is C-contiguous and starts on a cache-line boundary; the plane
    stride is padded (by less than 4 KiB) so that it is :data:`PLANE_SKEW_LINES` lines modulo
    4 KiB, and the first plane starts ``buffer_index * BUFFER_SKEW_LINES`` lines after a 4 KiB
    boundary. The result is a view (numba layout ``A``) of one allocation; NumPy
    code uses it like any array (``a.copy()`` is C-contiguous). Why: the module docstring.
    """
    dtype = np.dtype(dtype)
    nb, q = int(shape[0]), int(shape[1])
    plane_items = int(np.prod(shape[2:], dtype=np.int64))
    item = dtype.itemsize
    if LINE_BYTES % item:
        raise ValueError(f"dtype itemsize must divide {LINE_BYTES}, got {item}")
    plane_bytes = -(-plane_items * item // LINE_BYTES) * LINE_BYTES
    skew = PLANE_SKEW_LINES * LINE_BYTES
    plane_bytes += (skew - plane_bytes) % _PAGE_BYTES
    offset = (buffer_index * BUFFER_SKEW_LINES * LINE_BYTES) % _PAGE_BYTES
    total = nb * q * plane_bytes
    raw = np.zeros(total + offset + _PAGE_BYTES, dtype=np.uint8)
    start = (-raw.ctypes.data) % _PAGE_BYTES + offset
    planes = raw[start:start + total].view(dtype).reshape(nb * q, plane_bytes // item)
    # splitting axes of the planes' view needs no copy (copy=False raises if it did)
    return planes[:, :plane_items].reshape(tuple(shape), copy=False)


@intrinsic
def array_pointer(typingctx, arr):
    """``array_pointer(a)`` -> pointer to the first item of a C-contiguous array."""
    if not (isinstance(arr, types.Array) and arr.layout == "C"):
        return None

    def codegen(context, builder, signature, args):
        return context.make_array(signature.args[0])(context, builder, args[0]).data

    return types.CPointer(arr.dtype)(arr), codegen


@intrinsic
def array_address(typingctx, arr):
    """``array_address(a)`` -> the address of ``a``'s data as an integer (alignment checks)."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.ptrtoint(data, context.get_value_type(types.intp))

    return types.intp(arr), codegen


def _item_bytes(context, ptrty) -> int:
    return context.get_abi_sizeof(context.get_value_type(ptrty.dtype))


@intrinsic
def cells_per_line(typingctx, ptr):
    """``cells_per_line(p)`` -> items of ``p``'s type in one cache line (a compile-time constant)."""
    if not (isinstance(ptr, types.CPointer) and isinstance(ptr.dtype, types.Float)):
        return None

    def codegen(context, builder, signature, args):
        n = LINE_BYTES // _item_bytes(context, signature.args[0])
        return context.get_constant(types.intp, n)

    return types.intp(ptr), codegen


@intrinsic
def stream_line(typingctx, dst, dz, src, sz):
    """``stream_line(d, i, s, j)``: copy the cache line ``s[j:j + n]`` to ``d[i:i + n]`` with a
    non-temporal store (``n = cells_per_line(d)``; ``d + i`` must be line-aligned, ``s + j``
    need not be). The line goes to memory without being read first (no read-for-ownership);
    call :func:`store_fence` before another thread reads it."""
    if not (isinstance(dst, types.CPointer) and isinstance(src, types.CPointer)
            and dst.dtype == src.dtype and isinstance(dst.dtype, types.Float)
            and isinstance(dz, types.Integer) and isinstance(sz, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        d, di, s, si = args
        size = _item_bytes(context, signature.args[0])
        elt = context.get_value_type(signature.args[0].dtype)
        line = ir.VectorType(elt, LINE_BYTES // size)
        di = context.cast(builder, di, signature.args[1], types.intp)
        si = context.cast(builder, si, signature.args[3], types.intp)
        src_line = builder.bitcast(builder.gep(s, [si]), line.as_pointer())
        dst_line = builder.bitcast(builder.gep(d, [di]), line.as_pointer())
        value = builder.load(src_line, align=size)
        store = builder.store(value, dst_line, align=LINE_BYTES)
        store.set_metadata("nontemporal",
                           builder.module.add_metadata([ir.Constant(ir.IntType(32), 1)]))
        return context.get_dummy_value()

    return types.void(dst, dz, src, sz), codegen


@intrinsic
def store_fence(typingctx):
    """``store_fence()``: x86 ``sfence``, orders this thread's non-temporal stores before its
    later stores (so the next kernel call, on any thread, sees them)."""

    def codegen(context, builder, signature, args):
        if _X86:
            fnty = ir.FunctionType(ir.VoidType(), [])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.sfence")
            builder.call(fn, [])
        else:  # other targets: a full fence also orders their streaming stores
            builder.fence("seq_cst")
        return context.get_dummy_value()

    return types.void(), codegen


@intrinsic
def prefetch_line(typingctx, ptr, i):
    """``prefetch_line(p, i)``: hint the hardware to bring the cache line holding ``p[i]`` into
    the cache (``prefetcht0``). Only a hint: an address outside any allocation is not read and
    does not fault."""
    if not (isinstance(ptr, types.CPointer) and isinstance(i, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        p, idx = args
        idx = context.cast(builder, idx, signature.args[1], types.intp)
        i8p = ir.IntType(8).as_pointer()
        addr = builder.bitcast(builder.gep(p, [idx]), i8p)
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        builder.call(fn, [addr, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return types.void(ptr, i), codegen
