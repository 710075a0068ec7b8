"""The QP of the compiled shield: `shield.projection`'s dual active-set method (Goldfarb & Idnani) on the
predictive map, with the reference's fallbacks (drop far horizons, steer back with a slack), in scalar loops
on preallocated buffers."""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np
from numpy.typing import NDArray

from shield.projection import QP_MAX_ITER, QP_TOL
from shield.status import ShieldStatus

from .linalg import eliminate

Array = NDArray[np.float64]

OPTIMAL, INFEASIBLE, ERROR = 0, 1, 2  # outcomes of `active_set_qp`
# the statuses `project` returns, as plain integers (numba folds them into the machine code)
INACTIVE, PROJECTED = int(ShieldStatus.INACTIVE), int(ShieldStatus.PROJECTED)
RECOVERING, FALLBACK = int(ShieldStatus.RECOVERING), int(ShieldStatus.FALLBACK)


class QpWork(NamedTuple):
    """Work buffers for QPs of up to m rows and n variables (`qp_work`)."""

    Gz: Array  # [m·n] the scaled rows, flat
    h: Array  # [m]
    inv_norm: Array  # [m]
    sq: Array  # [n] sqrt of the diagonal Hessian
    inv_sq: Array  # [n]
    z: Array  # [n] the scaled iterate
    d: Array  # [n] the step direction
    gp: Array  # [n] the violated row
    u: Array  # [n + 1] the active rows' multipliers
    rs: Array  # [n + 1]
    NN: Array  # [n + 1, n + 1] the active rows' Gram matrix
    Ng: Array  # [n + 1, 1]
    active: NDArray[np.int64]  # [n + 1] the active rows


@nb.njit(cache=True)
def qp_work(m: int, n: int) -> QpWork:
    """Work buffers for QPs of up to m rows and n variables (`_solve`, `_active_set_core`): made once per call
    of `shield_batch` (or per face count by `CompiledPredictiveShield.step`) and reused by every QP of every
    row."""
    return QpWork(
        np.empty(m * n),
        np.empty(m),
        np.empty(m),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n + 1),
        np.empty(n + 1),
        np.empty((n + 1, n + 1)),
        np.empty((n + 1, 1)),
        np.empty(n + 1, dtype=np.int64),
    )


@nb.njit(cache=True)
def active_set_qp(P: Array, q: Array, G: Array, h: Array, tol: float = QP_TOL, max_iter: int = QP_MAX_ITER) -> tuple:
    """`shield.projection.active_set_qp` compiled (the same iterations; see there): (x, code), code OPTIMAL,
    INFEASIBLE or ERROR (iterations ran out, or a singular active set: where the reference raises). Scalar loops
    and `solve_small` (n <= 9 here)."""
    n = P.shape[0]
    m = G.shape[0]
    sq = np.sqrt(P)
    Gz = np.empty((m, n))
    for i in range(m):
        for j in range(n):
            Gz[i, j] = G[i, j] / sq[j]
    z = np.empty(n)
    for j in range(n):
        z[j] = -q[j] / sq[j]
    zs, code = _active_set_core(Gz, h, z, qp_work(m, n), tol, max_iter)
    return zs / sq, code


@nb.njit(cache=True)
def _active_set_core(
    Gz: Array, h: Array, z: Array, work: QpWork, tol: float = QP_TOL, max_iter: int = QP_MAX_ITER
) -> tuple:
    """The dual active-set iterations of `active_set_qp` on the scaled problem: the Euclidean projection of z
    (modified in place) onto {Gz z <= h}. Returns (z, code). work: `qp_work` buffers for at least m x n."""
    m, n = Gz.shape
    inv_norm = work.inv_norm
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += Gz[i, j] * Gz[i, j]
        if acc < 1e-24:  # a zero row holds iff h >= 0 (see the reference)
            if h[i] < -tol:
                return z, INFEASIBLE
            inv_norm[i] = 0.0
        else:
            inv_norm[i] = 1.0 / math.sqrt(acc)
    u, rs, NN, Ng, active = work.u, work.rs, work.NN, work.Ng, work.active
    d, gp = work.d[:n], work.gp[:n]
    na = 0
    for _ in range(max_iter):
        p = -1
        worst = -math.inf
        for i in range(m):
            acc = -h[i]
            for j in range(n):
                acc += Gz[i, j] * z[j]
            acc *= inv_norm[i]
            if acc > worst:
                worst, p = acc, i
        if not worst > tol:
            return z, OPTIMAL
        gp[:] = Gz[p]
        slack_p = -h[p]
        for j in range(n):
            slack_p += gp[j] * z[j]
        tiny = 1e-12 / inv_norm[p] ** 2
        u_p = 0.0
        while True:
            if na > 0:
                for a in range(na):
                    ra = active[a]
                    for c in range(a, na):
                        rc = active[c]
                        acc = 0.0
                        for j in range(n):
                            acc += Gz[ra, j] * Gz[rc, j]
                        NN[a, c] = acc
                        NN[c, a] = acc
                    acc = 0.0
                    for j in range(n):
                        acc += Gz[ra, j] * gp[j]
                    Ng[a, 0] = acc
                if not eliminate(NN, Ng, int(na)):  # int(): one compiled _eliminate (see project)
                    return z, ERROR
                for a in range(na):
                    rs[a] = Ng[a, 0]
                for j in range(n):
                    acc = gp[j]
                    for a in range(na):
                        acc -= rs[a] * Gz[active[a], j]
                    d[j] = 0.0 if na >= n else acc  # n independent active rows span the space: d = 0
            else:
                d[:] = gp
            dd = 0.0
            for j in range(n):
                dd += d[j] * gp[j]
            full = slack_p / dd if dd > tiny else math.inf
            partial = math.inf
            drop = -1
            for j in range(na):
                if rs[j] > 1e-12 and u[j] / rs[j] < partial:
                    partial = u[j] / rs[j]
                    drop = j
            if math.isinf(full) and math.isinf(partial):
                return z, INFEASIBLE
            t = min(full, partial)
            if not math.isinf(full):
                for j in range(n):
                    z[j] -= t * d[j]
                slack_p -= t * dd
            for j in range(na):
                u[j] -= t * rs[j]
            u_p += t
            if full <= partial:
                if na == n + 1:  # cannot happen for independent active rows; guards the fixed buffers
                    return z, ERROR
                active[na] = p
                u[na] = u_p
                na += 1
                break
            for j in range(drop, na - 1):
                active[j] = active[j + 1]
                u[j] = u[j + 1]
            na -= 1
    return z, ERROR


@nb.njit(cache=True)
def _solve(
    p0: Array,
    M: Array,
    A: Array,
    b: Array,
    k_hard: int,
    k_soft: int,
    soft_first: bool,
    a0: Array,
    w: Array,
    use_slack: bool,
    penalty: float,
    slack_quadratic: float,
    work: QpWork,
) -> tuple:
    """min (a − a0)ᵀW(a − a0) [+ penalty·s + slack_quadratic·s²] over |a| <= 1 (and s >= 0), subject to the
    polyhedron A p <= b at horizons [0, k_hard + k_soft) of p = p0_k + M_k a, the last k_soft of them softened
    by s (soft_first: the first horizon's rows too). The scaled rows of `active_set_qp` are built directly (one
    pass, no intermediate G), without the rows no action in the box can violate (most faces, at the near
    horizons: the same solution, fewer rows to scan). Returns (a, code). work: `qp_work` buffers."""
    nd = a0.shape[0]
    F = A.shape[0]
    K = k_hard + k_soft
    n = nd + 1 if use_slack else nd
    m = F * K + 2 * nd + (1 if use_slack else 0)
    sq, inv_sq = work.sq[:n], work.inv_sq[:n]
    for j in range(nd):
        sq[j] = math.sqrt(2.0 * w[j])
    if use_slack:
        sq[nd] = math.sqrt(2.0 * slack_quadratic)
    for j in range(n):
        inv_sq[j] = 1.0 / sq[j]
    Gz = work.Gz[: m * n].reshape((m, n))
    h = work.h[:m]
    r = 0
    for k in range(K):
        softened = k >= k_hard or (soft_first and k == 0)
        for f in range(F):
            a0_, a1_, a2_ = A[f, 0], A[f, 1], A[f, 2]
            hr = b[f] - (a0_ * p0[3 * k] + a1_ * p0[3 * k + 1] + a2_ * p0[3 * k + 2])
            reach = 0.0  # max over the box |a| <= 1 of the row's G a
            for j in range(nd):
                g = a0_ * M[3 * k, j] + a1_ * M[3 * k + 1, j] + a2_ * M[3 * k + 2, j]
                Gz[r, j] = g * inv_sq[j]
                reach += abs(g)
            if hr >= reach:  # no action in the box violates it (the slack only relaxes): redundant, dropped
                continue
            h[r] = hr
            if use_slack:
                Gz[r, nd] = -inv_sq[nd] if softened else 0.0
            r += 1
    m = r + 2 * nd + (1 if use_slack else 0)
    Gz[r:m] = 0.0  # a dropped row may have been written there
    for i in range(nd):  # the box
        Gz[r + i, i] = 1.0 / sq[i]
        h[r + i] = 1.0
        Gz[r + nd + i, i] = -1.0 / sq[i]
        h[r + nd + i] = 1.0
    if use_slack:  # s >= 0
        Gz[r + 2 * nd, nd] = -1.0 / sq[nd]
        h[r + 2 * nd] = 0.0
    Gz, h = Gz[:m], h[:m]
    z = work.z[:n]
    for j in range(nd):
        z[j] = 2.0 * w[j] * a0[j] / sq[j]  # −q/sq with q = −2 w a0
    if use_slack:
        z[nd] = -penalty / sq[nd]
    z, code = _active_set_core(Gz, h, z, work)
    a = np.empty(nd)
    for j in range(nd):
        a[j] = z[j] / sq[j]
    return a, code


@nb.njit(cache=True)
def project(
    a0: Array,
    p0: Array,
    M: Array,
    A: Array,
    b: Array,
    palm: Array,
    w: Array,
    k_hard: int,
    soft_penalty: float,
    slack_penalty: float,
    slack_quadratic: float,
    inside_tol: float,
    work: QpWork,
) -> tuple:
    """`Shield.project` for predict="dynamics", closed_form: (action [nd], status code). A, b: one horizon's
    polyhedron (stacked over the K horizons of p0/M here); the box is [-1, 1]. work: `qp_work` buffers for
    len(A)·K + 2·nd + 1 rows and nd + 1 variables."""
    nd = a0.shape[0]
    F = A.shape[0]
    K = p0.shape[0] // 3
    if not math.isfinite(a0.sum() + p0.sum() + M.sum() + palm.sum()):
        return a0.copy(), FALLBACK
    a0c = np.empty(nd)
    for j in range(nd):
        a0c[j] = min(max(a0[j], -1.0), 1.0)
    worst = -math.inf
    for k in range(K):  # the common case, inside: no solver (scalar loops, no temporaries)
        x = p0[3 * k]
        y = p0[3 * k + 1]
        z = p0[3 * k + 2]
        for j in range(nd):
            x += M[3 * k, j] * a0c[j]
            y += M[3 * k + 1, j] * a0c[j]
            z += M[3 * k + 2, j] * a0c[j]
        for f in range(F):
            worst = max(worst, A[f, 0] * x + A[f, 1] * y + A[f, 2] * z - b[f])
    if worst <= inside_tol:
        return a0.copy(), INACTIVE
    kh = K if k_hard == 0 or k_hard > K else k_hard
    slack = False
    # int() and bool() around constant arguments: numba compiles a function once per distinct literal argument
    # (Literal[int](0), Literal[bool](True), ...), so that each of these calls would compile its own _solve.
    no, yes, zero, one = bool(False), bool(True), int(0), int(1)  # noqa: UP018, RUF046
    if kh < K:
        x, code = _solve(p0, M, A, b, kh, K - kh, no, a0c, w, yes, soft_penalty, slack_quadratic, work)
    else:
        x, code = _solve(p0, M, A, b, kh, zero, no, a0c, w, no, 0.0, slack_quadratic, work)
    if code == INFEASIBLE:  # drop the far horizons one by one, the near ones hard
        slack = True
        for k in range(kh - 1, 0, -1):
            x, code = _solve(p0, M, A, b, k, zero, no, a0c, w, no, 0.0, slack_quadratic, work)
            if code != INFEASIBLE:
                break
        if code == INFEASIBLE:
            # steer back at the last hard horizon (see Shield._solve)
            last = kh - 1
            x, code = _solve(
                p0[3 * last : 3 * last + 3],
                M[3 * last : 3 * last + 3],
                A,
                b,
                one,
                zero,
                yes,
                a0c,
                w,
                yes,
                slack_penalty,
                slack_quadratic,
                work,
            )
    if code != OPTIMAL:
        return a0.copy(), FALLBACK
    a = x  # a fresh array from _solve: clipped in place
    for i in range(nd):
        a[i] = min(max(a[i], -1.0), 1.0)
        if (a[i] >= 1.0 and a0[i] > 1.0) or (a[i] <= -1.0 and a0[i] < -1.0):
            a[i] = a0[i]
    outside = False
    for f in range(F):
        outside = outside or A[f, 0] * palm[0] + A[f, 1] * palm[1] + A[f, 2] * palm[2] - b[f] > 0.0
    return a, RECOVERING if (slack or outside) else PROJECTED
