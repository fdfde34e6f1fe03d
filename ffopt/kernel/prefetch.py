"""A hint to the processor: fetch the noise's rows into the cache a few samples ahead.

A sweep's kernel call reads its noise block ``(N, R)`` one row per sample, about 0.5 us
apart at 128 lanes.  The block (8 MB there) was written before the call, so its rows come
from the last-level cache or from memory, and the processor's own prefetchers did not see
the stream among the driver's other arrays: under ``perf`` (``benchmarks/hot_spots.py``) the
load of ``v(k)`` in stage 1 was a fifth of the paper's online RLS driver.  ``prefetcht1``
(LLVM's ``llvm.prefetch`` with locality 2, a hint that never faults) asks for the row
``AHEAD`` samples on, into the second-level cache: into the first (``prefetcht0``) it made
the cheapest driver, none at 64 lanes, 5.6 % slower (its rows evicted the lanes' state),
where into the second it is within noise (+0.5 / +2.8 %) and RLS still gains.

The row is named by its address, an integer: an array passed to a helper inside the sample
loop is reference-counted there (measured: the RLS driver at 128 lanes 4.7 -> 6.3 ns per
sample-step when the stage passed ``d.noise`` to the hint).

Only the wide drivers ask (those that leave ``e_fb`` unstored, from
``ffopt.kernel.plant.UNKEPT_LANES`` lanes on, a compile-time choice): at one lane a row is 8
bytes of a column the processor streams by itself, and the hint's arithmetic cost about 2 ns
a sample there (+7 to +11 % for none and batch LS, ``benchmarks/bench_kernel.py --vs``).
"""

from __future__ import annotations

import numba as nb
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

#: Samples ahead: a row's cache lines are asked for this many samples before they are read
#: (a few hundred ns at many lanes, more than a load from memory takes).
AHEAD = 4
#: Bytes per cache line.
LINE_BYTES = 64


@intrinsic
def prefetch_address(typingctx, address):
    """``prefetcht1`` of the cache line holding byte ``address`` (an integer)."""
    sig = types.void(address)

    def codegen(context, builder, signature, args):
        byte_pointer = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        hint = ir.FunctionType(ir.VoidType(), [byte_pointer, i32, i32, i32])
        function = cgutils.get_or_insert_function(builder.module, hint, "llvm.prefetch.p0")
        pointer = builder.inttoptr(args[0], byte_pointer)
        builder.call(function, [pointer, i32(0), i32(2), i32(1)])  # read, level 2 on, data
        return context.get_dummy_value()

    return sig, codegen


@nb.njit(cache=True, inline="always")
def prefetch_noise(start, k, n_samples, row_bytes):
    """Ask for row ``min(k + AHEAD, n_samples - 1)`` of the C-contiguous noise block whose
    data begin at byte ``start`` (rows of ``row_bytes``), each of its cache lines."""
    row = start + min(k + AHEAD, n_samples - 1) * row_bytes
    for offset in range(0, row_bytes, LINE_BYTES):
        prefetch_address(row + offset)
