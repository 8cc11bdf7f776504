"""The per-row FMI calls of :class:`~vdyn.estimator.fmu.model.FmuModel` in one compiled loop.

ctypes costs ~0.8 µs per foreign call, i.e. ~20 µs for the 2 x 11 calls of one sigma-point
stack. Here numba calls the FMU's functions through their addresses (an LLVM ``inttoptr`` +
``call``, :func:`_call3` ... :func:`_call5`), so the loop over the rows runs at native speed and
Python pays one dispatch per stack. The addresses are arguments, not constants, so the kernel is
cached (``cache=True``). The ctypes loop in ``model.py`` stays the reference path; both call the
same C functions with the same numbers, so they agree bit for bit (tested).

All arguments are 64-bit integers: the FMI functions used here take pointers and ``size_t``
only, which the x86-64 / AArch64 C ABIs pass alike in integer registers.
"""

from __future__ import annotations

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

_U64 = types.uint64
KIND_DERIVATIVES, KIND_GET_REAL2, KIND_GET_FLOAT64 = 0, 1, 2


def _codegen(n_args: int):
    """LLVM: cast the first argument to ``int32 (*)(i64 x n_args)`` and call it."""

    def codegen(context, builder, signature, llargs):
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.IntType(32), [i64] * n_args)
        ptr = builder.inttoptr(llargs[0], fnty.as_pointer())
        return builder.call(ptr, llargs[1:])

    return codegen


@intrinsic
def _call3(typingctx, fn, a, b, c):
    return types.int32(_U64, _U64, _U64, _U64), _codegen(3)


@intrinsic
def _call4(typingctx, fn, a, b, c, d):
    return types.int32(_U64, _U64, _U64, _U64, _U64), _codegen(4)


@intrinsic
def _call5(typingctx, fn, a, b, c, d, e):
    return types.int32(_U64, _U64, _U64, _U64, _U64, _U64), _codegen(5)


@njit(cache=True)
def eval_rows(set_x: int, get: int, c: int, xa: int, n: int, nx: int, oa: int, width: int,
              vra: int, kind: int) -> int:
    """For each of the ``n`` rows at ``xa`` (``nx`` doubles each): SetContinuousStates, then
    GetDerivatives (kind 0), fmi2GetReal (1) or fmi3GetFloat64 (2) of the ``width`` value
    references at ``vra`` into row i of ``oa``. Returns the OR of all statuses."""
    bad = 0
    sx, so = 8 * nx, 8 * width
    for i in range(n):
        s = _call3(_U64(set_x), _U64(c), _U64(xa + sx * i), _U64(nx))
        o = _U64(oa + so * i)
        if kind == 0:
            t = _call3(_U64(get), _U64(c), o, _U64(nx))
        elif kind == 1:
            t = _call4(_U64(get), _U64(c), _U64(vra), _U64(width), o)
        else:
            t = _call5(_U64(get), _U64(c), _U64(vra), _U64(width), o, _U64(width))
        bad |= s | t
    return bad
