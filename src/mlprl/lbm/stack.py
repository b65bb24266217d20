"""A fixed-size stack scratch array for numba CPU kernels.

LLVM cannot prove that heap arrays (numba arguments or ``np.empty`` results) do not alias, so a
loop that reads 19 population rows and writes 19 others needs more runtime alias checks than the
loop vectoriser accepts and stays scalar. Values staged in a stack buffer (an ``alloca``, which
provably aliases nothing else) remove those checks: the collision loop then vectorises.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def stack_buffer(typingctx, n, dtype):
    """``stack_buffer(n, np.float32)`` -> pointer to ``n`` (a literal int) uninitialised items."""
    if not isinstance(n, types.IntegerLiteral):
        return None
    count = n.literal_value
    elem = dtype.dtype if isinstance(dtype, types.DTypeSpec) else dtype

    def codegen(context, builder, signature, args):
        lty = context.get_data_type(elem)
        ptr = cgutils.alloca_once(builder, lty, size=ir.Constant(ir.IntType(64), count))
        return ptr

    return types.CPointer(elem)(n, dtype), codegen
