"""numba helpers for memory numba did not allocate: raw pointers and arrays without reference counts."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numba as nb
import numpy as np
from numba.core import types
from numba.extending import intrinsic
from numpy.typing import NDArray

Array = NDArray[np.float64]


@intrinsic
def _float_pointer(typingctx, address):
    """The float64 pointer at an integer address, for `nb.carray` over memory numba did not allocate (the slots'
    MjData arrays, see `shield_batch`): one LLVM inttoptr."""
    if not isinstance(address, types.Integer):
        return None
    sig = types.CPointer(types.float64)(address)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return sig, codegen


@intrinsic
def _strip_meminfo(typingctx, arr):
    """The same array (data, shape, strides) without its meminfo: numba's reference counting then skips it and
    every view made from it (an incref or decref of a null meminfo is a null test, not an atomic operation; in
    `perf` they were about a quarter of the kernel's samples). It does not keep the memory alive: the caller
    must hold the owner for as long as the result is used."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        view = context.make_array(signature.args[0])(context, builder, value=args[0])
        view.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
        view.parent = context.get_constant_null(types.pyobject)
        return view._getvalue()

    return arr(arr), codegen


unowned = cast("Callable[[Any], Any]", _strip_meminfo)  # the intrinsic, typed for mypy


@nb.njit(cache=True)
def floats_at(address: int, size: int) -> Array:
    """The `size` float64 values at `address` as an array (a view, no copy)."""
    return nb.carray(_float_pointer(address), (size,))  # type: ignore[call-arg]


@intrinsic
def _call_solve_m(typingctx, function, model, data, x, y):
    """MuJoCo's `mj_solveM(model, data, x, y, n)` called through its address `function` (int64), on the mjModel
    and mjData at the integer addresses `model` and `data`, for x, y [n, nv] (float64, C order; n = rows of y):
    the very C function `mujoco.mj_solveM` calls, so the same numbers, without a return to Python. The addresses
    are arguments, not constants, so the machine code stays cacheable."""
    if not (
        isinstance(function, types.Integer)
        and isinstance(model, types.Integer)
        and isinstance(data, types.Integer)
        and isinstance(x, types.Array)
        and isinstance(y, types.Array)
    ):
        return None
    sig = types.void(function, model, data, x, y)

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        byte_ptr = ir.IntType(8).as_pointer()
        double_ptr = ir.DoubleType().as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [byte_ptr, byte_ptr, double_ptr, double_ptr, ir.IntType(32)])
        target = builder.inttoptr(args[0], fnty.as_pointer())
        xs = context.make_array(signature.args[3])(context, builder, value=args[3])
        ys = context.make_array(signature.args[4])(context, builder, value=args[4])
        rows = builder.trunc(builder.extract_value(ys.shape, 0), ir.IntType(32))
        builder.call(
            target,
            [
                builder.inttoptr(args[1], byte_ptr),
                builder.inttoptr(args[2], byte_ptr),
                builder.bitcast(xs.data, double_ptr),
                builder.bitcast(ys.data, double_ptr),
                rows,
            ],
        )
        return context.get_dummy_value()

    return sig, codegen


solve_m = cast("Callable[..., None]", _call_solve_m)  # the intrinsic, typed for mypy


def solve_m_address() -> int:
    """The address of MuJoCo's `mj_solveM` in the library the `mujoco` package loaded (for `solve_m`)."""
    import ctypes
    import glob
    import os

    import mujoco

    for library in sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*"))):
        try:  # RTLD_NOLOAD: only a library the package already loaded, never a second copy
            handle = ctypes.CDLL(library, mode=os.RTLD_NOLOAD | ctypes.RTLD_GLOBAL)
        except OSError:
            continue
        return int(ctypes.cast(handle.mj_solveM, ctypes.c_void_p).value or 0)
    raise RuntimeError(f"solve_m_address: no loaded libmujoco next to {mujoco.__file__}")


@intrinsic
def _void_pointer(typingctx, address):
    """The untyped pointer at an integer address, for `nb.carray` with a dtype (`table_row` arrays)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.voidptr))

    return types.voidptr(address), codegen


def table_row(array: NDArray[Any]) -> list[int]:
    """An array's row of a pointer table: [address, shape (three entries, unused ones 0)], for `floats1` ... in
    a compiled function. The caller keeps the array alive (and never replaces it) while the table is used."""
    if not array.flags.c_contiguous or array.ndim > 3:
        raise ValueError("table_row: a C-ordered array of at most 3 dimensions")
    return [int(array.ctypes.data), *array.shape, *([0] * (3 - array.ndim))]


# A table row's array, as the compiled code sees an array passed from Python (C order, aligned, mutable) but
# without a meminfo (no reference counts, like `unowned`): one row of int64 instead of one argument to type and
# unbox per call.
@nb.njit(cache=True)
def floats1(row: NDArray[np.int64]) -> Array:
    return nb.carray(_void_pointer(row[0]), (row[1],), np.float64)  # type: ignore[call-arg]


@nb.njit(cache=True)
def floats2(row: NDArray[np.int64]) -> Array:
    return nb.carray(_void_pointer(row[0]), (row[1], row[2]), np.float64)  # type: ignore[call-arg]


@nb.njit(cache=True)
def floats3(row: NDArray[np.int64]) -> Array:
    return nb.carray(_void_pointer(row[0]), (row[1], row[2], row[3]), np.float64)  # type: ignore[call-arg]


@nb.njit(cache=True)
def ints1(row: NDArray[np.int64]) -> NDArray[np.int64]:
    return nb.carray(_void_pointer(row[0]), (row[1],), np.int64)  # type: ignore[call-arg]


@nb.njit(cache=True)
def ints2(row: NDArray[np.int64]) -> NDArray[np.int64]:
    return nb.carray(_void_pointer(row[0]), (row[1], row[2]), np.int64)  # type: ignore[call-arg]


@nb.njit(cache=True)
def bools1(row: NDArray[np.int64]) -> NDArray[np.bool_]:
    return nb.carray(_void_pointer(row[0]), (row[1],), np.bool_)  # type: ignore[call-arg]


@nb.njit(cache=True)
def bools2(row: NDArray[np.int64]) -> NDArray[np.bool_]:
    return nb.carray(_void_pointer(row[0]), (row[1], row[2]), np.bool_)  # type: ignore[call-arg]
