"""Where the kernels keep their numbers: the per-slot cache of `refresh`'s matrices and the per-call scratch,
flat float arrays cut into named views here and nowhere else.

A slot's cache (`cache_size`, `cache_views`) lives as long as the slot (its matrices are reused for
refresh_every steps); the scratch (`scratch_size`, `scratch_views`) and the QP's buffers (`qp_work`) are made
once per call of `shield_batch` and reused by all its rows: a numba allocation costs about 50 ns, and a step
made about 90 of them.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
from numpy.typing import NDArray

from .qp import QpWork, qp_work

Array = NDArray[np.float64]


class CacheViews(NamedTuple):
    """A slot's cache: the state-independent part of the prediction (`refresh`) for the last inertia and lock
    pattern. Shapes: K horizons, n actuated dofs, nd decision actions."""

    RA: Array  # [K, n, 2n] rows dq of A^t_k
    RS: Array  # [K, n, 2n] rows dq of Σ_{i<t_k} A^i
    MK: Array  # [K, n, nd] the dofs' displacement per unit decision action
    SD: Array  # [n, nd] the decision actions' velocity change per substep
    DI: Array  # [n, n] (I + h MC D)⁻¹ h
    MC: Array  # [n, n] the inverse inertia with the locked dofs welded
    MI: Array  # [n, n] the chain's inverse inertia as read (mj_solveM)
    q_read: Array  # [n] the configuration MI was read at
    flag: Array  # [1] 1: a hinge has turned by more than refresh_angle since then (refresh on the next step)


def cache_size(K: int, n: int, nd: int) -> int:
    """Length of a slot's flat cache (`cache_views`); its last entry is the refresh flag."""
    return 4 * K * n * n + K * n * nd + n * nd + 3 * n * n + n + 1


@nb.njit(cache=True)
def cache_views(cache: Array, K: int, n: int, nd: int) -> CacheViews:
    """The named views into a slot's flat cache (layout of `cache_size`)."""
    o = 0
    RA = cache[o : o + K * n * 2 * n].reshape((K, n, 2 * n))
    o += K * n * 2 * n
    RS = cache[o : o + K * n * 2 * n].reshape((K, n, 2 * n))
    o += K * n * 2 * n
    MK = cache[o : o + K * n * nd].reshape((K, n, nd))
    o += K * n * nd
    SD = cache[o : o + n * nd].reshape((n, nd))
    o += n * nd
    DI = cache[o : o + n * n].reshape((n, n))
    o += n * n
    MC = cache[o : o + n * n].reshape((n, n))
    o += n * n
    MI = cache[o : o + n * n].reshape((n, n))
    o += n * n
    return CacheViews(RA, RS, MK, SD, DI, MC, MI, cache[o : o + n], cache[o + n : o + n + 1])


class ScratchViews(NamedTuple):
    """One call's float scratch. Shapes: n actuated dofs, nfk chain joints, nd decision actions, K horizons."""

    q: Array  # [n] the dofs' state and commands, gathered from the MjData
    v: Array
    qacc: Array
    u_prev: Array  # [n] last step's normalised command (from ctrl)
    u_cmd: Array  # [n] this step's, clipped to [-1, 1]
    fk_q: Array  # [nfk] the chain's joint positions
    p0: Array  # [3K] the predicted palm at every horizon
    predict: Array  # [3n + 7 nfk + 3] `predict_cached`'s work space (`predict_views`)
    M: Array  # [3K, nd] the decision columns of the map
    a0: Array  # [nd] the policy's decision actions
    lin: Array  # [nd] where the map was linearised
    u_try: Array  # [n] the command the map is re-linearised around
    JK: Array  # [K, 3, n] the palm's Jacobian at every horizon's predicted configuration


@nb.njit(cache=True)
def scratch_size(n: int, nd: int, K: int, nfk: int) -> tuple:
    """(floats, flags): the lengths of one call's scratch buffers (`scratch_views`; flags: free [K, n], then
    lock [n])."""
    return 9 * n + 8 * nfk + 3 + 3 * K + 3 * K * nd + 2 * nd + 3 * K * n, (K + 1) * n


@nb.njit(cache=True)
def scratch_views(floats: Array, n: int, nd: int, K: int, nfk: int) -> ScratchViews:
    """The named views into the float scratch (layout of `scratch_size`)."""
    o = 5 * n
    q, v, qa, u_prev, u_cmd = (
        floats[:n],
        floats[n : 2 * n],
        floats[2 * n : 3 * n],
        floats[3 * n : 4 * n],
        floats[4 * n : o],
    )
    fk_q = floats[o : o + nfk]
    o += nfk
    p0 = floats[o : o + 3 * K]
    o += 3 * K
    predict = floats[o : o + 3 * n + 7 * nfk + 3]
    o += 3 * n + 7 * nfk + 3
    M = floats[o : o + 3 * K * nd].reshape((3 * K, nd))
    o += 3 * K * nd
    a0, lin = floats[o : o + nd], floats[o + nd : o + 2 * nd]
    o += 2 * nd
    u_try = floats[o : o + n]
    o += n
    JK = floats[o : o + 3 * K * n].reshape((K, 3, n))
    return ScratchViews(q, v, qa, u_prev, u_cmd, fk_q, p0, predict, M, a0, lin, u_try, JK)


class PredictViews(NamedTuple):
    """`predict_cached`'s work space ([3n + 7 nfk + 3] floats of the scratch)."""

    drift: Array  # [n] the acceleration's drift
    step: Array  # [2n] the per-substep increment of (dq, v) from the constant inputs
    qk: Array  # [nfk] the chain's configuration at one horizon
    pos: Array  # [3] the palm there
    jac: Array  # [3, nfk] its Jacobian
    anchors: Array  # [3, nfk] `chain_fk`'s work space


@nb.njit(cache=True)
def predict_views(scratch: Array, n: int, nfk: int) -> PredictViews:
    """The named views into `predict_cached`'s work space."""
    m2 = 2 * n
    o = n + m2 + nfk + 3
    return PredictViews(
        scratch[:n],
        scratch[n : n + m2],
        scratch[n + m2 : n + m2 + nfk],
        scratch[n + m2 + nfk : n + m2 + nfk + 3],
        scratch[o : o + 3 * nfk].reshape((3, nfk)),
        scratch[o + 3 * nfk : o + 6 * nfk].reshape((3, nfk)),
    )


class KernelWork(NamedTuple):
    """Everything one call of `shield_kernel` needs besides its inputs (`kernel_work`)."""

    qp: QpWork
    floats: Array  # the float scratch (`scratch_views`)
    flags: NDArray[np.bool_]  # free [K, n], then lock [n]


@nb.njit(cache=True)
def kernel_work(m: int, n_qp: int, n: int, nd: int, K: int, nfk: int) -> KernelWork:
    """`qp_work(m, n_qp)` and the scratch buffers of `scratch_size`: made once per `shield_batch` call and
    reused by all its rows (m = faces·K + 2·nd + 1 rows, n_qp = nd + 1 variables)."""
    floats, flags = scratch_size(n, nd, K, nfk)
    return KernelWork(qp_work(m, n_qp), np.empty(floats), np.empty(flags, dtype=np.bool_))
