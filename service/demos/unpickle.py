"""The restricted unpickler for the DAPG authors' demonstration pickles: numpy arrays and plain values only."""

from __future__ import annotations

import importlib
import io
import pickle
from typing import Any

#: The only globals a DAPG demo pickle may name: numpy's array and scalar reconstruction, in both the numpy 1
#: (`numpy.core`) and numpy 2 (`numpy._core`) spellings, and `_codecs.encode`, which pickle protocol 2 uses to
#: store bytes (an array's raw data) and which only turns a str into bytes.
SAFE_PICKLE_GLOBALS = frozenset(
    {
        (f"numpy.{core}.{mod}", name)
        for core in ("core", "_core")
        for mod, name in (
            ("multiarray", "_reconstruct"),
            ("multiarray", "scalar"),
            ("numeric", "_frombuffer"),
        )
    }
    | {("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode")}
)


class UnsafePickleError(pickle.UnpicklingError, ValueError):
    """A pickle named a global outside SAFE_PICKLE_GLOBALS; nothing it referenced was imported or called.

    A ValueError too: to the command line it is bad input, reported in one line like every other."""


class NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickler that rebuilds numpy arrays, lists, dicts and plain values, and refuses every other global.

    A pickle runs code only through the globals it names (a `__reduce__` returns a callable and its
    arguments), so refusing each global outside the allow-list in `find_class` stops a payload before it runs.
    """

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in SAFE_PICKLE_GLOBALS:
            raise UnsafePickleError(
                f"refusing to unpickle global {module}.{name}: demo pickles may only contain numpy arrays "
                "(allowed: " + ", ".join(sorted(f"{m}.{n}" for m, n in SAFE_PICKLE_GLOBALS)) + ")"
            )
        if module.startswith("numpy.core."):  # numpy 2 moved numpy.core to numpy._core (with a warning)
            try:
                importlib.import_module("numpy._core")
                module = "numpy._core." + module.removeprefix("numpy.core.")
            except ImportError:
                pass
        return super().find_class(module, name)


def safe_unpickle(data: bytes) -> Any:
    """`pickle.loads` restricted to numpy arrays (see NumpyOnlyUnpickler)."""
    # latin1: numpy's advice for arrays in Python 2 pickles; Python 3 pickles are unaffected
    return NumpyOnlyUnpickler(io.BytesIO(data), encoding="latin1").load()
