"""The arm's predicted motion, compiled: `PredictiveActionMap.at`'s linearised servo dynamics, split into
the part that depends only on the inertia and the lock pattern (`refresh`, cached per slot) and the part that
depends on the state (`predict_cached`, every step), and the affine map of the decision actions they give
(`decision_columns`)."""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from shield.action_map import LIMIT_POSITION_TOL, LIMIT_SPEED_TOL

from .constants import KernelConstants
from .kinematics import chain_fk
from .layout import CacheViews, predict_views
from .linalg import affine_power, solve_small

Array = NDArray[np.float64]


@nb.njit(cache=True)
def lock_pattern(
    minv: Array,
    q: Array,
    v: Array,
    qacc: Array,
    u_prev: Array,
    u_cmd: Array,
    kc: KernelConstants,
    lock: NDArray[np.bool_],
) -> None:
    """Dofs resting on a limit and pushed into it by this step's command (`PredictiveActionMap.at`), written
    into lock [n]: the acceleration with the command is qacc + Minv·force·(u_cmd − u_prev)."""
    n = q.shape[0]
    force, lo, hi, limited = kc.force, kc.lo, kc.hi, kc.limited
    for i in range(n):
        lock[i] = False
        if not limited[i]:
            continue
        push = qacc[i]
        for j in range(n):
            push += minv[i, j] * force[j] * (u_cmd[j] - u_prev[j])
        lock[i] = (q[i] <= lo[i] + LIMIT_POSITION_TOL and v[i] <= LIMIT_SPEED_TOL and push <= 0) or (
            q[i] >= hi[i] - LIMIT_POSITION_TOL and v[i] >= -LIMIT_SPEED_TOL and push >= 0
        )


@nb.njit(cache=True)
def refresh(minv: Array, lock: NDArray[np.bool_], kc: KernelConstants, cv: CacheViews) -> None:
    """The state-independent part of the prediction for this inertia and lock pattern, into the slot's
    cache cv: MC = the inverse inertia with the locked dofs welded (Schur complement, zero locked rows; see
    PredictiveActionMap.at); per horizon k the rows dq of A^t_k (RA[k], [n, 2n]) and of Σ_{i<t_k} A^i (RS[k]),
    with t_k = substeps·m_k − 1; the dofs' displacement per unit decision action RS_k B_dec (MK[k], [n, nd]);
    SD = the decision actions' velocity change per substep ([n, nd]); DI = (I + h MC D)⁻¹ h ([n, n])."""
    n = minv.shape[0]
    nd, h, substeps, multiples = kc.nd, kc.timestep, kc.substeps, kc.multiples
    stiff, damp, force = kc.stiff, kc.damp, kc.force
    RA, RS, MK, SD, DI, MC = cv.RA, cv.RS, cv.MK, cv.SD, cv.DI, cv.MC
    nl = 0
    for i in range(n):
        nl += lock[i]
    MC[:, :] = minv
    if nl > 0:
        li = np.empty(nl, dtype=np.int64)
        k = 0
        for i in range(n):
            if lock[i]:
                li[k] = i
                k += 1
        Mll = np.empty((nl, nl))
        Mlr = np.empty((nl, n))
        for a in range(nl):
            for c in range(nl):
                Mll[a, c] = minv[li[a], li[c]]
            for c in range(n):
                Mlr[a, c] = minv[li[a], c]
        X, _ = solve_small(Mll, Mlr)  # Minv[l, l]⁻¹ Minv[l, :]
        for i in range(n):
            if lock[i]:
                MC[i, :] = 0.0
                continue
            for j in range(n):
                acc = minv[i, j]
                for a in range(nl):
                    acc -= minv[i, li[a]] * X[a, j]
                MC[i, j] = acc
    minv = MC
    m2 = 2 * n
    Dm = np.eye(n)
    for i in range(n):
        for j in range(n):
            Dm[i, j] += h * minv[i, j] * damp[j]
    Cs = np.zeros((n, m2 + nd))  # state columns (dq, v) and decision columns of the acceleration (0 if locked)
    for i in range(n):
        for j in range(n):
            Cs[i, j] = -minv[i, j] * stiff[j]
            Cs[i, n + j] = -minv[i, j] * damp[j]
        for j in range(nd):
            Cs[i, m2 + j] = minv[i, j] * force[j]
    Dinv, _ = solve_small(Dm, np.eye(n))  # I + h Minv D: Minv SPD, D >= 0 -> never singular
    DI[:, :] = Dinv * h
    S = DI @ Cs
    A1 = np.empty((m2, m2))
    for i in range(n):
        for j in range(n):
            sq, sv = S[i, j], S[i, n + j]
            A1[n + i, j] = sq
            A1[n + i, n + j] = sv + (1.0 if i == j else 0.0)
            A1[i, j] = h * sq + (1.0 if i == j else 0.0)
            A1[i, n + j] = h * A1[n + i, n + j]
    SD[:, :] = S[:, m2:]
    Bdec = np.empty((m2, nd))
    Bdec[:n] = h * SD
    Bdec[n:] = SD
    eye = np.eye(m2)
    LA, LS = affine_power(A1, eye, substeps - 1)  # F_lag: A^(S-1) and Σ_{i<S-1} A^i
    EA, ES = LA @ A1, LA + LS  # E = F_lag F: A^S and Σ_{i<S} A^i = A^(S-1) + Σ_{i<S-1} A^i
    # E^p for every horizon (p = m_k − 1) from the squares E^(2^i): at most log2(max p) squarings plus one
    # product per set bit; affine products (A1, S1)(A2, S2) = (A1 A2, A1 S2 + S1) (powers of one map commute).
    top = 0
    for k in range(multiples.shape[0]):
        top = max(top, multiples[k] - 1)
    nsq = 1
    while (1 << nsq) <= top:
        nsq += 1
    SqA = np.empty((nsq, m2, m2))
    SqS = np.empty((nsq, m2, m2))
    SqA[0], SqS[0] = EA, ES
    for i in range(1, nsq):
        SqA[i] = SqA[i - 1] @ SqA[i - 1]
        SqS[i] = SqA[i - 1] @ SqS[i - 1] + SqS[i - 1]
    LAq = np.ascontiguousarray(LA[:n])
    for k in range(multiples.shape[0]):
        p = multiples[k] - 1
        # rows dq of F_lag E^p = (LA PA, LA PS + LS), with (PA, PS) = E^p
        TA = LAq.copy()
        TS = np.ascontiguousarray(LS[:n])
        for i in range(nsq):
            if p >> i & 1:
                TS = TA @ SqS[i] + TS
                TA = TA @ SqA[i]
        RA[k] = TA
        RS[k] = TS
        MK[k] = TS @ Bdec  # dq per unit decision action at this horizon (J and the limits are applied per step)


@nb.njit(cache=True)
def relock(
    MI: Array,
    q: Array,
    v: Array,
    qa: Array,
    u_prev: Array,
    u_cmd: Array,
    force_refresh: bool,
    kc: KernelConstants,
    cv: CacheViews,
    LK: NDArray[np.bool_],
    lock: NDArray[np.bool_],
) -> None:
    """The lock pattern for the command u_cmd, written into lock [n]; `refresh` the caches if it
    changed since the last one (LK) or force_refresh (the slot's cache cv)."""
    n = LK.shape[0]
    lock_pattern(MI, q, v, qa, u_prev, u_cmd, kc, lock)
    changed = force_refresh
    for i in range(n):
        if lock[i] != LK[i]:
            changed = True
    if changed:
        refresh(MI, lock, kc, cv)
        LK[:] = lock


@nb.njit(cache=True)
def predict_cached(
    q: Array,
    v: Array,
    qacc: Array,
    u_prev: Array,
    u_cmd: Array,
    lock: NDArray[np.bool_],
    kc: KernelConstants,
    cv: CacheViews,
    fk_q: Array,
    p0: Array,
    free: NDArray[np.bool_],
    JK: Array,
    scratch: Array,
) -> None:
    """The predicted palm positions of `PredictiveActionMap.at` from the caches of `refresh`: fills p0 [3K]
    with the palm at every horizon for the policy's own command, free [K, n] with the dofs still within
    their limits there and JK [K, 3, n] with the palm's Jacobian at those configurations (see
    `decision_columns`). scratch: 3n + 7·len(fk_q) + 3 floats of work space (`predict_views`). Scalar loops,
    no allocation: this runs every constrained step."""
    n = q.shape[0]
    m2 = 2 * n
    nd, h = kc.nd, kc.timestep
    w = predict_views(scratch, n, fk_q.shape[0])
    cd, bw, qk, pos, jfk, anchors = w.drift, w.step, w.qk, w.pos, w.jac, w.anchors
    damp, force, lo, hi, limited, fk_index = kc.damp, kc.force, kc.lo, kc.hi, kc.limited, kc.fk_index
    RA, RS, SD, DI, MC = cv.RA, cv.RS, cv.SD, cv.DI, cv.MC
    # The drift of the acceleration: measured qacc plus the response to the non-decision commands' change and
    # the damping's change from the current velocity; a locked dof does not move.
    for i in range(n):
        if lock[i]:
            cd[i] = 0.0
            continue
        acc = qacc[i]
        for j in range(n):
            u_fix = 0.0 if j < nd else u_cmd[j]
            acc += MC[i, j] * (force[j] * (u_fix - u_prev[j]) + damp[j] * v[j])
        cd[i] = acc
    # Per-substep increment of (dq, v) from the constant inputs: v += DI cd + SD a;  dq += h·(that).
    for i in range(n):
        vi = 0.0
        for j in range(n):
            vi += DI[i, j] * cd[j]
        for j in range(nd):
            vi += SD[i, j] * u_cmd[j]
        bw[n + i] = vi
        bw[i] = h * vi
    qk[:] = fk_q
    for k in range(RA.shape[0]):
        for i in range(n):
            dqi = 0.0
            for j in range(n):  # x0 = (0, v): only the velocity half of RA contributes
                if not lock[j]:
                    dqi += RA[k, i, n + j] * v[j]
            for j in range(m2):
                dqi += RS[k, i, j] * bw[j]
            qi = q[i] + dqi
            free[k, i] = True
            if limited[i]:
                free[k, i] = lo[i] <= qi <= hi[i]
                qi = min(max(qi, lo[i]), hi[i])
            qk[fk_index[i]] = qi
        chain_fk(qk, kc, pos, jfk, anchors)
        p0[3 * k : 3 * k + 3] = pos
        for r in range(3):
            for i in range(n):
                JK[k, r, i] = jfk[r, fk_index[i]]


@nb.njit(cache=True)
def decision_columns(MK: Array, JK: Array, free: NDArray[np.bool_], u_cmd: Array, p0: Array, M: Array) -> None:
    """Turns the predicted palm positions in p0 (from `predict_cached`) into the affine map: fills M [3K, nd]
    with J_k[:, free_k] MK_k[free_k], J_k the Jacobian at horizon k's predicted configuration (a dof past its
    limit by horizon k does not move), and sets p0 = pos − M a_dec,
    so that p0 + M a_dec is the predicted position itself. Only needed when the prediction is outside."""
    K, n, nd = MK.shape[0], MK.shape[1], MK.shape[2]
    for k in range(K):
        M[3 * k : 3 * k + 3] = 0.0
        for i in range(n):  # rows of MK in turn, the innermost loop along them (contiguous): the same sums
            if not free[k, i]:
                continue
            for r in range(3):
                jr = JK[k, r, i]
                for j in range(nd):
                    M[3 * k + r, j] += jr * MK[k, i, j]
        for r in range(3):
            acc = p0[3 * k + r]
            for j in range(nd):
                acc -= M[3 * k + r, j] * u_cmd[j]
            p0[3 * k + r] = acc
