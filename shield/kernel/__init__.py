"""The predictive shield's per-step work, compiled with numba: the same numbers as the Python reference
(`PredictiveActionMap.at` followed by `Shield.project` with `solver="closed_form"`, re-linearisation included).

Why: the shield must cost a small part of an env step (~230 µs; docs/shield.md has the budget and the
measurements), and in Python the predictive map and the active-set QP cost hundreds of µs per constrained step
(dozens of small numpy calls). Here one call does everything after the one MuJoCo query the map needs
(`mj_solveM` for the chain's inverse inertia, on refresh steps only), including the exact forward kinematics of
the palm's chain and its Jacobian. The Python reference stays the specification and the test oracle
(tests/shield/kernel/).

One idea per module:
- `pointers`: numba helpers for memory numba did not allocate;
- `linalg`: small dense linear algebra in scalar loops;
- `constants`: `KernelConstants`, the model, servo and solver constants, built once from the predictive map;
- `kinematics`: the palm chain's forward kinematics and Jacobian;
- `dynamics`: the predicted motion (cached per refresh, and per step) and the map of the decision actions;
- `qp`: the active-set QP and the projection with its fallbacks;
- `layout`: the named views of the caches and scratch buffers;
- `step`: one environment's step; `batch`: several in one call;
- `compiled_shield`: `CompiledPredictiveShield`, their owner in Python.

numba caches the machine code next to these files (`cache=True`, or in NUMBA_CACHE_DIR), so only the first
process after an install pays the compile (minutes under load), and says so on stderr while it lasts
(`shield.notice`). Each distinct argument type compiles a function again, literal constants included: calls
pass int(0), bool(False) and the same named tuples from Python as from `shield_batch` so that each function is
compiled once.
"""

from .batch import shield_batch
from .compiled_shield import CompiledPredictiveShield
from .constants import KernelConstants, kernel_constants
from .step import shield_kernel, shield_one

__all__ = [
    "CompiledPredictiveShield",
    "KernelConstants",
    "kernel_constants",
    "shield_batch",
    "shield_kernel",
    "shield_one",
]
