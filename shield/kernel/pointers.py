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
