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
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.extending import intrinsic


@intrinsic
def row_pointer(typingctx, arr, i0, i1, i2, i3):
    """``row_pointer(a, b, i, x, y)`` -> pointer to ``a[b, i, x, y, 0]`` of a C-contiguous 5-D
    array, so that ``p[z]`` is ``a[b, i, x, y, z]``.

    The indices must lie in range (no wraparound, no bounds check); the pointer is valid while
    ``a`` is alive. Any other array type is a typing error (the row would not be contiguous).
    """
    if not (isinstance(arr, types.Array) and arr.ndim == 5 and arr.layout == "C"):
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


class NoAliasCompiler(CompilerBase):
    """Numba's nopython pipeline with every pointer argument of the function marked ``noalias``.

    For a function whose pointer arguments address disjoint memory (the q source rows of one
    buffer and the q destination rows of the other), this is the C ``restrict`` qualifier: LLVM
    then vectorises loops over those rows without runtime alias checks. The caller guarantees
    that no two arguments overlap where one of them is written.
    """

    def define_pipelines(self):
        self.state.flags.noalias = True
        return [DefaultPassBuilder.define_nopython_pipeline(self.state)]
