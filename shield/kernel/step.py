"""One environment's step of the compiled shield: gather the chain's state from the MjData arrays, predict the
palm (`dynamics`), and project the policy's decision actions if the prediction leaves the polyhedron (`qp`),
re-linearising around the projection as the reference does."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from .constants import HINGE, RELINEARIZE_BEST, RELINEARIZE_NEVER, KernelConstants
from .dynamics import decision_columns, predict_cached, relock
from .layout import CacheViews, KernelWork, ScratchViews, cache_views, scratch_views
from .qp import FALLBACK, INACTIVE, PROJECTED, RECOVERING, QpWork, project

Array = NDArray[np.float64]


@nb.njit(cache=True)
def prepare(
    qpos: Array,
    qvel: Array,
    qacc: Array,
    ctrl: Array,
    action: Array,
    minv_full: Array,
    do_refresh: bool,
    kc: KernelConstants,
    cache: Array,
    LK: NDArray[np.bool_],
    floats: Array,
    flags: NDArray[np.bool_],
) -> tuple[ScratchViews, CacheViews, NDArray[np.bool_], NDArray[np.bool_]]:
    """Gather the chain's state and commands from the MjData arrays, refresh the slot's cache if asked (or if
    the lock pattern changed), and predict the palm at every horizon for the policy's command (`predict_cached`).
    Sets the cache's flag when a hinge of the chain has turned by more than refresh_angle since the inertia was
    read (the caller then refreshes on the next step).
    Returns (scratch, cache, free [K, n], lock [n]): named views of the buffers floats, cache and flags."""
    n = LK.shape[0]
    K = kc.multiples.shape[0]
    nfk = kc.fk_qposadr.shape[0]
    cv = cache_views(cache, K, n, kc.nd)
    dof, qadr, acts = kc.dof, kc.qposadr, kc.actuator
    mean, rng = kc.act_mean, kc.act_rng
    s = scratch_views(floats, n, kc.nd, K, nfk)
    q, v, qa, u_prev, u_cmd, fk_q = s.q, s.v, s.qacc, s.u_prev, s.u_cmd, s.fk_q
    free, lock = flags[: K * n].reshape((K, n)), flags[K * n : (K + 1) * n]
    for i in range(n):
        q[i], v[i], qa[i] = qpos[qadr[i]], qvel[dof[i]], qacc[dof[i]]
        u_prev[i] = (ctrl[acts[i]] - mean[i]) / rng[i]
        u_cmd[i] = min(max(action[acts[i]], -1.0), 1.0)
    q_read = cv.q_read  # the configuration the inertia was read at
    MI = cv.MI
    if do_refresh:
        for i in range(n):
            for j in range(n):
                MI[i, j] = minv_full[i, dof[j]]
            q_read[i] = q[i]
    turned = 0.0
    for i in range(n):
        if kc.jnt_type[kc.fk_index[i]] == HINGE:
            turned = max(turned, abs(q[i] - q_read[i]))
    cv.flag[0] = 1.0 if turned > kc.refresh_angle else 0.0
    relock(MI, q, v, qa, u_prev, u_cmd, do_refresh, kc, cv, LK, lock)
    for i in range(nfk):
        fk_q[i] = qpos[kc.fk_qposadr[i]]
    predict_cached(q, v, qa, u_prev, u_cmd, lock, kc, cv, fk_q, s.p0, free, s.JK, s.predict)
    return s, cv, free, lock


@nb.njit(cache=True)
def shield_kernel(
    qpos: Array,
    qvel: Array,
    qacc: Array,
    ctrl: Array,
    action: Array,
    minv_full: Array,
    do_refresh: bool,
    A: Array,
    b: Array,
    palm: Array,
    out: Array,
    kc: KernelConstants,
    cache: Array,
    LK: NDArray[np.bool_],
    work: KernelWork,
) -> int:
    """One step of the predictive shield: writes the decision actions to execute into out[:nd] and the
    correction |a − a0| into out[nd], and returns the status (a `ShieldStatus` value; FALLBACK, out untouched,
    for a non-finite action: the caller holds the palm).

    do_refresh: minv_full was just computed (mj_solveM); the chain's inverse inertia and the matrices of
    `refresh` are rebuilt from it (also whenever the lock pattern changes). The palm's Jacobian is not cached:
    `chain_fk` computes it at every horizon's predicted configuration, every step. A, b: one horizon's
    polyhedron (stacked over the horizons here). work = `kernel_work(len(A)·K + 2·nd + 1, nd + 1, n, nd, K,
    nfk)`, reused by every QP and prediction.
    """
    if not math.isfinite(action.sum()):  # the caller holds the palm
        return FALLBACK
    nd = kc.nd
    K = kc.multiples.shape[0]
    s, cv, free, lock = prepare(qpos, qvel, qacc, ctrl, action, minv_full, do_refresh, kc, cache, LK, work.floats,
                                work.flags)  # fmt: skip
    p0, M, a0, lin, u_try, JK = s.p0, s.M, s.a0, s.lin, s.u_try, s.JK
    for j in range(nd):
        a0[j] = action[kc.decision[j]]
    # The inside test needs only the predicted positions (p0 + M a0 is the position itself).
    rho = kc.barrier_rho
    if _worst_excess(A, b, p0, K, rho) <= kc.inside_tol and math.isfinite(p0.sum()):  # (max() skips a NaN)
        out[:nd] = a0
        out[nd] = 0.0
        return INACTIVE
    decision_columns(cv.MK, JK, free, s.u_cmd, p0, M)
    _barrier_rows(p0, M, rho)
    a, status = _project(a0, p0, M, A, b, palm, kc, work.qp)
    lin[:] = s.u_cmd[:nd]  # where the map was linearised
    for _ in range(kc.relinearize):  # relinearize: the map around the projected action, project a0 again
        if status != PROJECTED and status != RECOVERING:
            break
        recovering = status == RECOVERING
        if recovering and kc.relinearize_recovery == RELINEARIZE_NEVER:
            break  # keep the recovery as the first QP gave it (ShieldConfig.relinearize_recovery)
        move = 0.0
        for j in range(nd):
            move = max(move, abs(a[j] - lin[j]))
        if not move > kc.relinearize_tol:
            break
        u_try[:] = s.u_cmd
        for j in range(nd):
            u_try[j] = min(max(a[j], -1.0), 1.0)
        lin[:] = u_try[:nd]
        no = bool(False)  # noqa: UP018 (not a literal: one compiled relock, see project)
        relock(cv.MI, s.q, s.v, s.qacc, s.u_prev, u_try, no, kc, cv, LK, lock)
        predict_cached(s.q, s.v, s.qacc, s.u_prev, u_try, lock, kc, cv, s.fk_q, p0, free, JK, s.predict)
        # p0 is now the prediction for the projected action itself.
        if _worst_excess(A, b, p0, K, rho) <= kc.inside_tol:
            break  # it is already inside at every horizon under its own map: keep it (as the reference)
        best = recovering and kc.relinearize_recovery == RELINEARIZE_BEST
        kh = K if kc.k_hard == 0 or kc.k_hard > K else kc.k_hard
        first = _worst_excess(A, b, p0, kh, rho) if best else 0.0  # the first answer's, under its own map
        decision_columns(cv.MK, JK, free, u_try, p0, M)
        _barrier_rows(p0, M, rho)
        a2, status2 = _project(a0, p0, M, A, b, palm, kc, work.qp)
        if status2 == FALLBACK:
            break
        if best:  # the second answer's prediction under its own map: keep the first unless it is no further out
            for j in range(nd):
                u_try[j] = min(max(a2[j], -1.0), 1.0)
            relock(cv.MI, s.q, s.v, s.qacc, s.u_prev, u_try, no, kc, cv, LK, lock)
            predict_cached(s.q, s.v, s.qacc, s.u_prev, u_try, lock, kc, cv, s.fk_q, p0, free, JK, s.predict)
            if _worst_excess(A, b, p0, kh, rho) > first:
                break
        a, status = a2, status2
    corr = 0.0
    for j in range(nd):
        out[j] = a[j]
        corr += (a[j] - a0[j]) ** 2
    out[nd] = math.sqrt(corr)  # the correction |a − a0|, for the telemetry
    return status


@nb.njit(cache=True)
def _worst_excess(A: Array, b: Array, p0: Array, K: int, rho: Array) -> float:
    """max over the K predicted palm positions p0[3k:3k+3] and the faces f of A[f]·p − b[f]: how far the worst
    prediction lies outside the polyhedron (<= 0: inside at every horizon; a NaN is skipped by max). Where
    rho[k] > 0, horizon k's point is the barrier's (p_k − rho_k p_{k−1}) / (1 − rho_k) (`shield.barrier`)."""
    worst = -math.inf
    for k in range(K):
        x, y, z = p0[3 * k], p0[3 * k + 1], p0[3 * k + 2]
        r = rho[k]
        if r > 0.0:
            x = (x - r * p0[3 * k - 3]) / (1.0 - r)
            y = (y - r * p0[3 * k - 2]) / (1.0 - r)
            z = (z - r * p0[3 * k - 1]) / (1.0 - r)
        for f in range(A.shape[0]):
            worst = max(worst, A[f, 0] * x + A[f, 1] * y + A[f, 2] * z - b[f])
    return worst


@nb.njit(cache=True)
def _barrier_rows(p0: Array, M: Array, rho: Array) -> None:
    """The map's row blocks k with rho[k] > 0 replaced by the barrier's virtual point, (row_k − rho_k row_{k−1})
    / (1 − rho_k), last first (so each uses the plain row before it): `shield.barrier.barrier_map`."""
    nd = M.shape[1]
    for k in range(rho.shape[0] - 1, 0, -1):
        r = rho[k]
        if not r > 0.0:
            continue
        for i in range(3):
            row, prev = 3 * k + i, 3 * k - 3 + i
            p0[row] = (p0[row] - r * p0[prev]) / (1.0 - r)
            for j in range(nd):
                M[row, j] = (M[row, j] - r * M[prev, j]) / (1.0 - r)


@nb.njit(cache=True)
def _project(a0: Array, p0: Array, M: Array, A: Array, b: Array, palm: Array, kc: KernelConstants, qp: QpWork) -> tuple:
    """`project` with the solver settings of `kc`."""
    return project(a0, p0, M, A, b, palm, kc.weights, kc.k_hard, kc.soft_penalty, kc.slack_penalty,
                   kc.slack_quadratic, kc.inside_tol, qp)  # fmt: skip


@nb.njit(cache=True)
def shield_one(
    qpos: Array,
    qvel: Array,
    qacc: Array,
    ctrl: Array,
    action: Array,
    minv_full: Array,
    do_refresh: bool,
    A: Array,
    b: Array,
    palm: Array,
    out: Array,
    packed: tuple,
    cache: Array,
    LK: NDArray[np.bool_],
    work: tuple,
) -> int:
    """`shield_kernel` called from Python: packed = tuple(KernelConstants), work = (tuple(QpWork), floats,
    flags) of a `kernel_work`. Plain tuples, because numba types them in C at each call (named ones cost
    several µs); the kernel gets them named."""
    kc = KernelConstants(*packed)
    named = KernelWork(QpWork(*work[0]), work[1], work[2])
    return shield_kernel(qpos, qvel, qacc, ctrl, action, minv_full, do_refresh, A, b, palm, out, kc, cache, LK, named)
