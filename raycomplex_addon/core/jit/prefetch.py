"""A cache hint for the traversal kernels: ``prefetch(arr, i)`` asks for the line of ``arr[i]`` (the
first element of row i of a 2-d array) before the walk reads it (LLVM's prefetch: read, high
locality).  It changes no value, only when memory arrives; an address is never dereferenced."""
from __future__ import annotations

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def prefetch(typingctx, arr, idx):
    """Hint the cache to fetch ``arr[idx]`` (row ``idx`` of a 2-d array)."""
    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        index = [args[1]] + [context.get_constant(types.intp, 0)] * (aryty.ndim - 1)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, index)
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0")
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()
    return types.void(arr, types.intp), codegen


@njit(inline="always", cache=True)
def prefetch_rows(arr, a0, per_line):
    """Prefetch the first four 64-byte lines of rows from ``a0`` (``per_line`` rows a line; a fixed
    count, not a list's length: no data-dependent branch), clamped to the array."""
    last = arr.shape[0] - 1
    if last >= 0:
        prefetch(arr, min(a0, last))
        prefetch(arr, min(a0 + per_line, last))
        prefetch(arr, min(a0 + 2 * per_line, last))
        prefetch(arr, min(a0 + 3 * per_line, last))
