"""The predictive shield's per-step work, compiled with numba: the same numbers as the Python reference
(`PredictiveActionMap.at` followed by `Shield.project` with `solver="closed_form"`, re-linearisation included):
5-10 µs inside the kernel when the prediction is inside, 10-30 µs when it projects.

Why: issue 6 asks for <= 5 % slower roll-outs, i.e. about 10 µs per ~230 µs env step. In Python the predictive
map and the active-set QP cost 300-1,200 µs per constrained step (dozens of small numpy calls). Here one call does
everything after the one MuJoCo query the map needs (`mj_solveM` for the chain's inverse inertia, on refresh
steps only), including the exact forward kinematics of the palm's chain and its Jacobian (`chain_fk`, the
product of the chain's joint transforms read from the model: no scratch `MjData`).

The Python reference stays the specification and the test oracle (tests/shield/test_compiled.py compares the
two on states met in roll-outs). numba caches the machine code next to this file (`cache=True`, or in
NUMBA_CACHE_DIR), so only the first process after an install pays the compile (about a minute on a quiet
2-core machine, several under load), and says so on stderr while it lasts (`shield.notice`). Each
distinct argument type compiles a function again, literal constants included: calls pass int(0), bool(False)
and the same `work` tuple from Python as from `shield_batch` so that each function is compiled once.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

import mujoco
import numba as nb
import numpy as np
from numba.core import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from shield.action_map import chain_bodies
from shield.notice import compile_notice
from shield.projection import INSIDE_TOL, PREDICTIVE_SLACK_PENALTY, SLACK_QUADRATIC

if TYPE_CHECKING:
    from shield.action_map import PredictiveActionMap

Array = NDArray[np.float64]

SLIDE, HINGE = 2, 3  # mujoco.mjtJoint values
INSIDE, PROJECTED, RECOVERING, FAILED = 0, 1, 2, 3  # status codes returned by `shield_kernel`
OPTIMAL, INFEASIBLE, ERROR = 0, 1, 2  # outcomes of `active_set_qp`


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


_unowned = cast("Callable[[Any], Any]", _strip_meminfo)  # the intrinsic, typed for mypy


@nb.njit(cache=True)
def _floats_at(address: int, size: int) -> Array:
    """The `size` float64 values at `address` as an array (a view, no copy)."""
    return nb.carray(_float_pointer(address), (size,))  # type: ignore[call-arg]


@nb.njit(cache=True)
def chain_fk(q: Array, fkf: Array, fki: NDArray[np.int64], out: Array, jac: Array, anchors: Array) -> None:
    """World position of a site at the end of a serial chain of bodies (MuJoCo's kinematics, restricted),
    written into out [3], and its Jacobian with respect to q into jac [3, nj] (`mj_jacSite`'s columns of the
    chain's joints: a slide's world axis, a hinge's axis × (site − anchor)), unless jac has no columns.
    anchors [3, nj]: work space.

    Packed constants (built by `CompiledPredictiveShield`): fki = [B, nj, jnt_body (nj), jnt_type (nj)],
    fkf = [body_pos (B x 3), body_mat (B x 9), jnt_axis (nj x 3), jnt_pos (nj x 3), site_pos (3)]. Bodies from
    the world down, each with its offset in the parent frame; joints in model order; q [nj] their positions.
    A slide moves the frame along its axis; a hinge rotates it about its anchor (as mj_kinematics). Scalar
    arithmetic: numba's small-matrix products call BLAS, ~0.3 µs each, and allocate.
    """
    B, nj = fki[0], fki[1]
    want_jac = jac.shape[1] > 0
    o_mat, o_ax = 3 * B, 12 * B
    o_jp = o_ax + 3 * nj
    o_site = o_jp + 3 * nj
    p0, p1, p2 = 0.0, 0.0, 0.0
    R = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # the frame's rotation, row-major, in registers
    j = 0
    for b in range(B):
        bx, by, bz = fkf[3 * b], fkf[3 * b + 1], fkf[3 * b + 2]
        p0 += R[0] * bx + R[1] * by + R[2] * bz
        p1 += R[3] * bx + R[4] * by + R[5] * bz
        p2 += R[6] * bx + R[7] * by + R[8] * bz
        o = o_mat + 9 * b
        R = _mat3_mul(R, (fkf[o], fkf[o + 1], fkf[o + 2], fkf[o + 3], fkf[o + 4], fkf[o + 5], fkf[o + 6],
                          fkf[o + 7], fkf[o + 8]))  # fmt: skip
        while j < nj and fki[2 + j] == b:
            x, y, z = fkf[o_ax + 3 * j], fkf[o_ax + 3 * j + 1], fkf[o_ax + 3 * j + 2]
            if want_jac:  # the world axis (a hinge's is the same after its own rotation)
                jac[0, j] = R[0] * x + R[1] * y + R[2] * z
                jac[1, j] = R[3] * x + R[4] * y + R[5] * z
                jac[2, j] = R[6] * x + R[7] * y + R[8] * z
            if fki[2 + nj + j] == SLIDE:
                p0 += (R[0] * x + R[1] * y + R[2] * z) * q[j]
                p1 += (R[3] * x + R[4] * y + R[5] * z) * q[j]
                p2 += (R[6] * x + R[7] * y + R[8] * z) * q[j]
            else:
                c_, s_ = math.cos(q[j]), math.sin(q[j])
                t_ = 1.0 - c_
                T = _mat3_mul(
                    R,
                    (t_ * x * x + c_, t_ * x * y - s_ * z, t_ * x * z + s_ * y,
                     t_ * x * y + s_ * z, t_ * y * y + c_, t_ * y * z - s_ * x,
                     t_ * x * z - s_ * y, t_ * y * z + s_ * x, t_ * z * z + c_),
                )  # fmt: skip
                # the frame rotates about its anchor p + R jp:  p' = p + (R − R') jp
                jx, jy, jz = fkf[o_jp + 3 * j], fkf[o_jp + 3 * j + 1], fkf[o_jp + 3 * j + 2]
                if want_jac:  # the anchor p + R jp, which the rotation leaves in place
                    anchors[0, j] = p0 + R[0] * jx + R[1] * jy + R[2] * jz
                    anchors[1, j] = p1 + R[3] * jx + R[4] * jy + R[5] * jz
                    anchors[2, j] = p2 + R[6] * jx + R[7] * jy + R[8] * jz
                if jx != 0.0 or jy != 0.0 or jz != 0.0:
                    p0 += (R[0] - T[0]) * jx + (R[1] - T[1]) * jy + (R[2] - T[2]) * jz
                    p1 += (R[3] - T[3]) * jx + (R[4] - T[4]) * jy + (R[5] - T[5]) * jz
                    p2 += (R[6] - T[6]) * jx + (R[7] - T[7]) * jy + (R[8] - T[8]) * jz
                R = T
            j += 1
    sx, sy, sz = fkf[o_site], fkf[o_site + 1], fkf[o_site + 2]
    out[0] = p0 + R[0] * sx + R[1] * sy + R[2] * sz
    out[1] = p1 + R[3] * sx + R[4] * sy + R[5] * sz
    out[2] = p2 + R[6] * sx + R[7] * sy + R[8] * sz
    if not want_jac:
        return
    for j in range(nj):
        if fki[2 + nj + j] == HINGE:  # axis × (site − anchor)
            ax, ay, az = jac[0, j], jac[1, j], jac[2, j]
            dx, dy, dz = out[0] - anchors[0, j], out[1] - anchors[1, j], out[2] - anchors[2, j]
            jac[0, j] = ay * dz - az * dy
            jac[1, j] = az * dx - ax * dz
            jac[2, j] = ax * dy - ay * dx


@nb.njit(cache=True)
def _mat3_mul(R: tuple, Q: tuple) -> tuple:
    """R Q for 3 x 3 matrices as row-major 9-tuples (kept in registers: no array, no allocation)."""
    return (
        R[0] * Q[0] + R[1] * Q[3] + R[2] * Q[6],
        R[0] * Q[1] + R[1] * Q[4] + R[2] * Q[7],
        R[0] * Q[2] + R[1] * Q[5] + R[2] * Q[8],
        R[3] * Q[0] + R[4] * Q[3] + R[5] * Q[6],
        R[3] * Q[1] + R[4] * Q[4] + R[5] * Q[7],
        R[3] * Q[2] + R[4] * Q[5] + R[5] * Q[8],
        R[6] * Q[0] + R[7] * Q[3] + R[8] * Q[6],
        R[6] * Q[1] + R[7] * Q[4] + R[8] * Q[7],
        R[6] * Q[2] + R[7] * Q[5] + R[8] * Q[8],
    )


@nb.njit(cache=True)
def _solve_small(A: Array, B: Array) -> tuple:
    """(A⁻¹ B, ok) by Gaussian elimination with partial pivoting (numba's LAPACK path costs ~5 µs at 8 x 8);
    ok False when A is singular (as np.linalg.solve's LinAlgError)."""
    X = B.copy()
    return X, _eliminate(A.copy(), X, A.shape[0])


@nb.njit(cache=True)
def _eliminate(M: Array, X: Array, n: int) -> bool:
    """Overwrite X[:n] with M[:n, :n]⁻¹ X[:n] (M[:n, :n] destroyed), by Gaussian elimination with partial
    pivoting; False when it is singular. In place, on the leading block: callers reuse buffers."""
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if piv != c:
            for k in range(n):
                M[c, k], M[piv, k] = M[piv, k], M[c, k]
            for k in range(X.shape[1]):
                X[c, k], X[piv, k] = X[piv, k], X[c, k]
        if M[c, c] == 0.0:
            return False
        inv = 1.0 / M[c, c]
        for r in range(c + 1, n):
            f = M[r, c] * inv
            if f != 0.0:
                for k in range(c, n):
                    M[r, k] -= f * M[c, k]
                for k in range(X.shape[1]):
                    X[r, k] -= f * X[c, k]
    for c in range(n - 1, -1, -1):
        for k in range(X.shape[1]):
            acc = X[c, k]
            for j in range(c + 1, n):
                acc -= M[c, j] * X[j, k]
            X[c, k] = acc / M[c, c]
    return True


@nb.njit(cache=True)
def _affine_power(A: Array, B: Array, t: int) -> tuple:
    """(A, B)^t for the affine map x -> A x + B w (w fixed): (A^t, (Σ_{i<t} A^i) B), by squaring."""
    m = A.shape[0]
    LA, LB = np.eye(m), np.zeros(B.shape)
    PA, PB = A.copy(), B.copy()
    e = t
    while e > 0:
        if e & 1:
            LA, LB = PA @ LA, PA @ LB + PB
        e >>= 1
        if e:
            PA, PB = PA @ PA, PA @ PB + PB
    return LA, LB


@nb.njit(cache=True)
def _lock_pattern(
    minv: Array,
    q: Array,
    v: Array,
    qacc: Array,
    u_prev: Array,
    u_cmd: Array,
    cf: Array,
    ci: NDArray[np.int64],
    lock: NDArray[np.bool_],
) -> None:
    """Dofs resting on a limit and pushed into it by this step's command (`PredictiveActionMap.at`), written
    into lock [n]: the acceleration with the command is qacc + Minv·force·(u_cmd − u_prev)."""
    n = q.shape[0]
    force, lo, hi = cf[2 * n : 3 * n], cf[3 * n : 4 * n], cf[4 * n : 5 * n]
    for i in range(n):
        lock[i] = False
        if not ci[i]:  # not limited
            continue
        push = qacc[i]
        for j in range(n):
            push += minv[i, j] * force[j] * (u_cmd[j] - u_prev[j])
        lock[i] = (q[i] <= lo[i] + 2e-3 and v[i] <= 1e-2 and push <= 0) or (
            q[i] >= hi[i] - 2e-3 and v[i] >= -1e-2 and push >= 0
        )


@nb.njit(cache=True)
def refresh(
    minv: Array,
    lock: NDArray[np.bool_],
    nd: int,
    h: float,
    substeps: int,
    multiples: NDArray[np.int64],
    cf: Array,
    RA: Array,
    RS: Array,
    MK: Array,
    SD: Array,
    DI: Array,
    MC: Array,
) -> None:
    """The state-independent part of the prediction for this inertia and lock pattern, into the
    caches: MC = the inverse inertia with the locked dofs welded (Schur complement, zero locked rows; see
    PredictiveActionMap.at); per horizon k the rows dq of A^t_k (RA[k], [n, 2n]) and of Σ_{i<t_k} A^i (RS[k]),
    with t_k = substeps·m_k − 1; the dofs' displacement per unit decision action RS_k B_dec (MK[k], [n, nd]);
    SD = the decision actions' velocity change per substep ([n, nd]); DI = (I + h MC D)⁻¹ h ([n, n])."""
    n = minv.shape[0]
    stiff, damp, force = cf[0:n], cf[n : 2 * n], cf[2 * n : 3 * n]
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
        X, _ = _solve_small(Mll, Mlr)  # Minv[l, l]⁻¹ Minv[l, :]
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
    Dinv, _ = _solve_small(Dm, np.eye(n))  # I + h Minv D: Minv SPD, D >= 0 -> never singular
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
    LA, LS = _affine_power(A1, eye, substeps - 1)  # F_lag: A^(S-1) and Σ_{i<S-1} A^i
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
def predict_cached(
    q: Array,
    v: Array,
    qacc: Array,
    u_prev: Array,
    u_cmd: Array,
    lock: NDArray[np.bool_],
    nd: int,
    cf: Array,
    ci: NDArray[np.int64],
    RA: Array,
    RS: Array,
    MK: Array,
    SD: Array,
    DI: Array,
    MC: Array,
    fk_q: Array,
    fkf: Array,
    fki: NDArray[np.int64],
    p0: Array,
    free: NDArray[np.bool_],
    JK: Array,
    scratch: Array,
) -> None:
    """The predicted palm positions of `PredictiveActionMap.at` from the caches of `refresh`: fills p0 [3K]
    with the palm at every horizon for the policy's own command, free [K, n] with the dofs still within
    their limits there and JK [K, 3, n] with the palm's Jacobian at those configurations (see
    `decision_columns`). scratch: 3n + 7·len(fk_q) + 3 floats of work space. Scalar loops, no allocation: this
    runs every constrained step."""
    n = q.shape[0]
    m2 = 2 * n
    nfk = fk_q.shape[0]
    cd, bw = scratch[:n], scratch[n : n + m2]
    qk, pos = scratch[n + m2 : n + m2 + nfk], scratch[n + m2 + nfk : n + m2 + nfk + 3]
    o = n + m2 + nfk + 3
    jfk, anchors = scratch[o : o + 3 * nfk].reshape((3, nfk)), scratch[o + 3 * nfk : o + 6 * nfk].reshape((3, nfk))
    damp, force = cf[n : 2 * n], cf[2 * n : 3 * n]
    lo, hi = cf[3 * n : 4 * n], cf[4 * n : 5 * n]
    h = cf[5 * n]
    fk_index = ci[n : 2 * n]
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
            if ci[i]:
                free[k, i] = lo[i] <= qi <= hi[i]
                qi = min(max(qi, lo[i]), hi[i])
            qk[fk_index[i]] = qi
        chain_fk(qk, fkf, fki, pos, jfk, anchors)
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


@nb.njit(cache=True)
def qp_work(m: int, n: int) -> tuple:
    """Work buffers for QPs of up to m rows and n variables (`_solve`, `_active_set_core`): made once per call
    of `shield_batch` (or of `shield_kernel` when called without them) and reused by every QP of every row. A
    numba allocation costs about 50 ns, and a step's QPs made about 90 of them. Layout: (Gz flat [m·n], h [m],
    inv_norm [m], sq [n], inv_sq [n], z [n], d [n], gp [n], u [n+1], rs [n+1], NN [n+1, n+1], Ng [n+1, 1],
    active [n+1])."""
    return (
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
def active_set_qp(P: Array, q: Array, G: Array, h: Array, tol: float = 1e-11, max_iter: int = 100) -> tuple:
    """`shield.projection.active_set_qp` compiled (the same iterations; see there): (x, code), code OPTIMAL,
    INFEASIBLE or ERROR (iterations ran out, or a singular active set: where the reference raises). Scalar loops
    and `_solve_small` (n <= 9 here)."""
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
def _active_set_core(Gz: Array, h: Array, z: Array, work: tuple, tol: float = 1e-11, max_iter: int = 100) -> tuple:
    """The dual active-set iterations of `active_set_qp` on the scaled problem: the Euclidean projection of z
    (modified in place) onto {Gz z <= h}. Returns (z, code). work: `qp_work` buffers for at least m x n."""
    m, n = Gz.shape
    inv_norm = work[2]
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
    u, rs, NN, Ng, active = work[8], work[9], work[10], work[11], work[12]
    d, gp = work[6][:n], work[7][:n]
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
                if not _eliminate(NN, Ng, int(na)):  # int(): one compiled _eliminate (see project)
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
    work: tuple,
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
    sq, inv_sq = work[3][:n], work[4][:n]
    for j in range(nd):
        sq[j] = math.sqrt(2.0 * w[j])
    if use_slack:
        sq[nd] = math.sqrt(2.0 * slack_quadratic)
    for j in range(n):
        inv_sq[j] = 1.0 / sq[j]
    Gz = work[0][: m * n].reshape((m, n))
    h = work[1][:m]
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
    z = work[5][:n]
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
    work: tuple,
) -> tuple:
    """`Shield.project` for predict="dynamics", closed_form: (action [nd], status code). A, b: one horizon's
    polyhedron (stacked over the K horizons of p0/M here); the box is [-1, 1]. work: `qp_work` buffers for
    len(A)·K + 2·nd + 1 rows and nd + 1 variables."""
    nd = a0.shape[0]
    F = A.shape[0]
    K = p0.shape[0] // 3
    if not math.isfinite(a0.sum() + p0.sum() + M.sum() + palm.sum()):
        return a0.copy(), FAILED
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
        return a0.copy(), INSIDE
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
        return a0.copy(), FAILED
    a = x  # a fresh array from _solve: clipped in place
    for i in range(nd):
        a[i] = min(max(a[i], -1.0), 1.0)
        if (a[i] >= 1.0 and a0[i] > 1.0) or (a[i] <= -1.0 and a0[i] < -1.0):
            a[i] = a0[i]
    outside = False
    for f in range(F):
        outside = outside or A[f, 0] * palm[0] + A[f, 1] * palm[1] + A[f, 2] * palm[2] - b[f] > 0.0
    return a, RECOVERING if (slack or outside) else PROJECTED


@nb.njit(cache=True)
def _cache_views(cache: Array, K: int, n: int, nd: int) -> tuple:
    """(RA, RS, MK, SD, DI, MC, MI) as views into the flat cache (layout of `cache_size`)."""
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
    return RA, RS, MK, SD, DI, MC, MI


def cache_size(K: int, n: int, nd: int) -> int:
    """Length of the flat cache `shield_kernel` keeps its per-refresh matrices in (`_cache_views`), followed by
    the chain's configuration at the last refresh [n] and the flag asking for one on the next step [1]."""
    return 4 * K * n * n + K * n * nd + n * nd + 3 * n * n + n + 1


@nb.njit(cache=True)
def _relock(
    MI: Array,
    q: Array,
    v: Array,
    qa: Array,
    u_prev: Array,
    u_cmd: Array,
    force_refresh: bool,
    nd: int,
    substeps: int,
    multiples: NDArray[np.int64],
    cf: Array,
    ci: NDArray[np.int64],
    cache: Array,
    LK: NDArray[np.bool_],
    lock: NDArray[np.bool_],
) -> None:
    """The lock pattern for the command u_cmd, written into lock [n]; `refresh` the caches if it
    changed since the last one (LK) or force_refresh."""
    n = LK.shape[0]
    _lock_pattern(MI, q, v, qa, u_prev, u_cmd, cf, ci, lock)
    changed = force_refresh
    for i in range(n):
        if lock[i] != LK[i]:
            changed = True
    if changed:
        RA, RS, MK, SD, DI, MC, _ = _cache_views(cache, multiples.shape[0], n, nd)
        refresh(MI, lock, nd, cf[5 * n], substeps, multiples, cf, RA, RS, MK, SD, DI, MC)
        LK[:] = lock


@nb.njit(cache=True)
def _prepare(
    qpos: Array,
    qvel: Array,
    qacc: Array,
    ctrl: Array,
    action: Array,
    minv_full: Array,
    do_refresh: bool,
    cf: Array,
    ci: NDArray[np.int64],
    fkf: Array,
    fki: NDArray[np.int64],
    multiples: NDArray[np.int64],
    cache: Array,
    LK: NDArray[np.bool_],
    nd: int,
    substeps: int,
    refresh_angle: float,
    floats: Array,
    flags: NDArray[np.bool_],
) -> tuple:
    """Gather the chain's state and commands from the MjData arrays, refresh the caches if asked (or if the
    lock pattern changed), and predict the palm at every horizon for the policy's command (`predict_cached`).
    Sets the cache's last entry to 1 when a hinge of the chain has turned by more than refresh_angle since the
    inertia was read (the caller then refreshes on the next step), else 0.
    Returns (q, v, qacc, u_prev, u_cmd, fk_q, lock, p0 [3K], free [K, n], JK [K, 3, n]), views of the scratch
    buffers floats and flags (`scratch_size`); the packing is `shield_kernel`'s."""
    n = LK.shape[0]
    K = multiples.shape[0]
    RA, RS, MK, SD, DI, MC, MI = _cache_views(cache, K, n, nd)
    dof, qadr, acts = ci[2 * n : 3 * n], ci[3 * n : 4 * n], ci[4 * n : 5 * n]
    nfk = ci.shape[0] - 5 * n - nd
    mean, rng = cf[5 * n + 1 : 6 * n + 1], cf[6 * n + 1 : 7 * n + 1]
    q, v, qa, u_prev, u_cmd, fk_q, p0, scratch, _, _, _, _, JK = _float_views(floats, n, nd, K, nfk)
    free, lock = flags[: K * n].reshape((K, n)), flags[K * n : (K + 1) * n]
    for i in range(n):
        q[i], v[i], qa[i] = qpos[qadr[i]], qvel[dof[i]], qacc[dof[i]]
        u_prev[i] = (ctrl[acts[i]] - mean[i]) / rng[i]
        u_cmd[i] = min(max(action[acts[i]], -1.0), 1.0)
    last = cache.shape[0] - 1
    q_read = cache[last - n : last]  # the configuration the inertia was read at
    if do_refresh:
        for i in range(n):
            for j in range(n):
                MI[i, j] = minv_full[i, dof[j]]
            q_read[i] = q[i]
    turned = 0.0
    nj = fki[1]
    for i in range(n):
        if fki[2 + nj + ci[n + i]] == HINGE:
            turned = max(turned, abs(q[i] - q_read[i]))
    cache[last] = 1.0 if turned > refresh_angle else 0.0
    _relock(MI, q, v, qa, u_prev, u_cmd, do_refresh, nd, substeps, multiples, cf, ci, cache, LK, lock)
    for i in range(nfk):
        fk_q[i] = qpos[ci[5 * n + i]]
    predict_cached(
        q, v, qa, u_prev, u_cmd, lock, nd, cf, ci, RA, RS, MK, SD, DI, MC, fk_q, fkf, fki, p0, free, JK, scratch
    )
    return q, v, qa, u_prev, u_cmd, fk_q, lock, p0, free, JK


@nb.njit(cache=True)
def scratch_size(n: int, nd: int, K: int, nfk: int) -> tuple:
    """(floats, flags): the lengths of `shield_kernel`'s scratch buffers for n chain dofs, nd decisions, K
    horizons and nfk forward-kinematics joints (layout: `_float_views`; flags: free [K, n], then lock [n])."""
    return 9 * n + 8 * nfk + 3 + 3 * K + 3 * K * nd + 2 * nd + 3 * K * n, (K + 1) * n


@nb.njit(cache=True)
def _float_views(floats: Array, n: int, nd: int, K: int, nfk: int) -> tuple:
    """Views into the float scratch: (q, v, qacc, u_prev, u_cmd [n each], fk_q [nfk], p0 [3K], the scratch of
    `predict_cached` [3n + 7·nfk + 3], M [3K, nd], a0 [nd], lin [nd], u_try [n], JK [K, 3, n])."""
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
    scratch = floats[o : o + 3 * n + 7 * nfk + 3]
    o += 3 * n + 7 * nfk + 3
    M = floats[o : o + 3 * K * nd].reshape((3 * K, nd))
    o += 3 * K * nd
    a0, lin = floats[o : o + nd], floats[o + nd : o + 2 * nd]
    o += 2 * nd
    u_try = floats[o : o + n]
    o += n
    return q, v, qa, u_prev, u_cmd, fk_q, p0, scratch, M, a0, lin, u_try, floats[o : o + 3 * K * n].reshape((K, 3, n))


@nb.njit(cache=True)
def kernel_work(m: int, n_qp: int, n: int, nd: int, K: int, nfk: int) -> tuple:
    """`qp_work(m, n_qp)` followed by `shield_kernel`'s scratch buffers (floats, flags) of `scratch_size`:
    everything one call needs, made once per `shield_batch` call and reused by all its rows."""
    floats, flags = scratch_size(n, nd, K, nfk)
    return qp_work(m, n_qp) + (np.empty(floats), np.empty(flags, dtype=np.bool_))  # noqa: RUF005 (numba: no (*t, x))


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
    cf: Array,
    ci: NDArray[np.int64],
    fkf: Array,
    fki: NDArray[np.int64],
    multiples: NDArray[np.int64],
    cache: Array,
    LK: NDArray[np.bool_],
    w: Array,
    params: Array,
    work: tuple | None = None,
) -> int:
    """One step of the predictive shield: writes the decision actions to execute into out[:nd] and the
    correction |a − a0| into out[nd], and returns the status code (FAILED, out untouched, for a non-finite
    action: the caller holds the palm).

    do_refresh: minv_full was just computed (mj_solveM); the chain's inverse inertia and the matrices of
    `refresh` are rebuilt from it (also whenever the lock pattern changes). The palm's Jacobian is not cached:
    `chain_fk` computes it at every horizon's predicted configuration, every step.
    Packed constants: cf = [stiff, damp, force, lo, hi (n each), h, act_mean, act_rng (n each)]; ci =
    [limited, fk_index, dof, qposadr, actuator (n each), the chain's joint qposadr (nfk), decision actuators
    (nd)]; params = (k_hard, soft_penalty, slack_penalty, slack_quadratic, inside_tol, substeps, nd,
    relinearize, relinearize_tol, refresh_angle); work = `kernel_work(len(A)·K + 2·nd + 1, nd + 1, n, nd, K,
    nfk)`, reused by every QP and prediction (made here if not given: passing a tuple from Python costs more, as
    numba types it element by element per call).
    """
    if not math.isfinite(action.sum()):  # the caller holds the palm
        return FAILED
    n = LK.shape[0]
    nd = int(params[6])
    K = multiples.shape[0]
    nfk = ci.shape[0] - 5 * n - nd
    if work is None:
        work = kernel_work(A.shape[0] * K + 2 * nd + 1, nd + 1, n, nd, K, nfk)
    substeps = int(params[5])
    q, v, qa, u_prev, u_cmd, fk_q, lock, p0, free, JK = _prepare(
        qpos,
        qvel,
        qacc,
        ctrl,
        action,
        minv_full,
        do_refresh,
        cf,
        ci,
        fkf,
        fki,
        multiples,
        cache,
        LK,
        nd,
        substeps,
        params[9],
        work[13],
        work[14],
    )
    RA, RS, MK, SD, DI, MC, MI = _cache_views(cache, K, n, nd)
    _, _, _, _, _, _, _, scratch, M, a0, lin, u_try, _ = _float_views(work[13], n, nd, K, nfk)
    for j in range(nd):
        a0[j] = action[ci[5 * n + nfk + j]]
    worst = -math.inf  # the inside test needs only the predicted positions (p0 + M a0 is the position itself)
    for k in range(K):
        for f in range(A.shape[0]):
            worst = max(worst, A[f, 0] * p0[3 * k] + A[f, 1] * p0[3 * k + 1] + A[f, 2] * p0[3 * k + 2] - b[f])
    if worst <= params[4] and math.isfinite(p0.sum()):  # (max() skips a NaN: check it)
        out[:nd] = a0
        out[nd] = 0.0
        return INSIDE
    decision_columns(MK, JK, free, u_cmd, p0, M)
    a, status = project(a0, p0, M, A, b, palm, w, int(params[0]), params[1], params[2], params[3], params[4], work)
    lin[:] = u_cmd[:nd]  # where the map was linearised
    for _ in range(int(params[7])):  # relinearize: the map around the projected action, project a0 again
        if status != PROJECTED and status != RECOVERING:
            break
        move = 0.0
        for j in range(nd):
            move = max(move, abs(a[j] - lin[j]))
        if not move > params[8]:
            break
        u_try[:] = u_cmd
        for j in range(nd):
            u_try[j] = min(max(a[j], -1.0), 1.0)
        lin[:] = u_try[:nd]
        no = bool(False)  # noqa: UP018 (not a literal: one compiled _relock, see project)
        _relock(MI, q, v, qa, u_prev, u_try, no, nd, substeps, multiples, cf, ci, cache, LK, lock)
        predict_cached(
            q, v, qa, u_prev, u_try, lock, nd, cf, ci, RA, RS, MK, SD, DI, MC, fk_q, fkf, fki, p0, free, JK, scratch
        )
        worst = -math.inf  # p0 is now the prediction for the projected action itself
        for k in range(K):
            for f in range(A.shape[0]):
                worst = max(worst, A[f, 0] * p0[3 * k] + A[f, 1] * p0[3 * k + 1] + A[f, 2] * p0[3 * k + 2] - b[f])
        if worst <= params[4]:
            break  # it is already inside at every horizon under its own map: keep it (as the reference)
        decision_columns(MK, JK, free, u_try, p0, M)
        a2, status2 = project(
            a0, p0, M, A, b, palm, w, int(params[0]), params[1], params[2], params[3], params[4], work
        )
        if status2 == FAILED:
            break
        a, status = a2, status2
    corr = 0.0
    for j in range(nd):
        out[j] = a[j]
        corr += (a[j] - a0[j]) ** 2
    out[nd] = math.sqrt(corr)  # the correction |a − a0|, for the telemetry
    return status


@nb.njit(cache=True)
def shield_batch(
    slots: NDArray[np.int64],
    actions: Array,
    state: NDArray[np.int64],
    sizes: NDArray[np.int64],
    minv_full: Array,
    do_refresh: NDArray[np.bool_],
    A: Array,
    b: Array,
    out: Array,
    codes: NDArray[np.int64],
    cf: Array,
    ci: NDArray[np.int64],
    fkf: Array,
    fki: NDArray[np.int64],
    multiples: NDArray[np.int64],
    cache: Array,
    LK: NDArray[np.bool_],
    w: Array,
    params: Array,
) -> None:
    """`shield_kernel` for several environments in one call: row r of `actions` [k, nu] belongs to slot
    slots[r] (-1: skip the row, code INSIDE), whose state is read from the slot's MjData arrays and whose caches
    are row slots[r] of the stacked arrays (out, cache, LK, minv_full, A [S, F, 3], b [S, F],
    do_refresh). state [S, 5]: the addresses of each slot's qpos, qvel, qacc, ctrl and palm site position
    (float64, C order, of sizes [5]), which the caller keeps alive: numba unboxes an int64 array in ~0.1 µs, a
    typed list of arrays in ~2 µs, per argument and call. A projected (or recovering) row gets its decision
    actions written back in place; codes[r] is the status. A non-finite row is left alone with FAILED: the
    caller holds the palm (as the reference)."""
    nd = int(params[6])
    dec = ci[ci.shape[0] - nd :]
    n, K = LK.shape[1], multiples.shape[0]
    owned = kernel_work(A.shape[1] * K + 2 * nd + 1, nd + 1, n, nd, K, ci.shape[0] - 5 * n - nd)  # for every row
    # Everything the rows touch, without reference counts (`_unowned`): the caller holds the arguments, and
    # `owned` is used again after the loop, so numba keeps it alive until then.
    work = (
        _unowned(owned[0]), _unowned(owned[1]), _unowned(owned[2]), _unowned(owned[3]), _unowned(owned[4]),
        _unowned(owned[5]), _unowned(owned[6]), _unowned(owned[7]), _unowned(owned[8]), _unowned(owned[9]),
        _unowned(owned[10]), _unowned(owned[11]), _unowned(owned[12]), _unowned(owned[13]), _unowned(owned[14]),
    )  # fmt: skip
    actions, minv_full, do_refresh, A, b, out = (
        _unowned(actions), _unowned(minv_full), _unowned(do_refresh), _unowned(A), _unowned(b), _unowned(out),
    )  # fmt: skip
    cf, ci, fkf, fki, multiples, cache, LK, w, params = (
        _unowned(cf), _unowned(ci), _unowned(fkf), _unowned(fki), _unowned(multiples), _unowned(cache),
        _unowned(LK), _unowned(w), _unowned(params),
    )  # fmt: skip
    for r in range(slots.shape[0]):
        e = slots[r]
        row = actions[r]
        if e < 0:
            codes[r] = INSIDE
            continue
        code = shield_kernel(
            _floats_at(state[e, 0], sizes[0]),
            _floats_at(state[e, 1], sizes[1]),
            _floats_at(state[e, 2], sizes[2]),
            _floats_at(state[e, 3], sizes[3]),
            row,
            minv_full[e],
            do_refresh[e],
            A[e],
            b[e],
            _floats_at(state[e, 4], sizes[4]),
            out[e],
            cf,
            ci,
            fkf,
            fki,
            multiples,
            cache[e],
            LK[e],
            w,
            params,
            work,
        )
        codes[r] = code
        if code == PROJECTED or code == RECOVERING:
            for j in range(nd):
                row[dec[j]] = out[e, j]
    owned[13][0] = 0.0  # the owner's last use: its buffers outlive the loop (the value is scratch)


@nb.njit(cache=True)
def _schedule(
    slots: NDArray[np.int64],
    age: NDArray[np.int64],
    cache: Array,
    refresh_every: int,
    bound: NDArray[np.bool_],
    do_refresh: NDArray[np.bool_],
) -> NDArray[np.int64]:
    """Which of `slots` (-1: skipped) refresh their caches this step: those whose last refresh is refresh_every
    steps old or whose kernel flagged a turned hinge (the cache's last entry) on the step before. Sets
    do_refresh and the slots' ages, and returns the due slots (the caller computes their inverse inertia). One
    compiled call: the same few numpy operations cost ~25 µs per step just after the physics (cold caches)."""
    due = np.empty(slots.shape[0], dtype=np.int64)
    k = 0
    last = cache.shape[1] - 1
    for r in range(slots.shape[0]):
        e = slots[r]
        if e < 0:
            continue
        if not bound[e]:
            raise ValueError("step_many: bind() every slot it shields first")
        flag = age[e] >= refresh_every or cache[e, last] > 0.0
        do_refresh[e] = flag
        if flag:
            age[e] = 1
            due[k] = e
            k += 1
        else:
            age[e] += 1
    return due[:k]


class CompiledPredictiveShield:
    """`PredictiveActionMap.at` + `Shield.project` (predict="dynamics", solver="closed_form") compiled, for
    `num_slots` environments of the same model, each with its own caches (a slot).

    - `step(data, action, A, b, palm, slot)`: one environment, one call: (decision actions [nd], status code);
      A, b: one horizon's polyhedron.
    - `step_many(slots, actions)`: several environments' actions in one call (what a roll-out worker uses: the
      Python wrapper and the dispatch are paid once per step of all its environments, and the kernel's code and
      constants stay in cache). Each slot must be `bind`-ed to its MjData and given its polyhedron
      (`set_polytope`) first.

    The constants come from the reference map `amap` (a `PredictiveActionMap`), so both read the model the
    same way; the chain's forward-kinematics constants are read from the model here.

    refresh_every = 1 recomputes the inverse inertia and every matrix power each step: the reference's numbers
    to round-off (tested). refresh_every = R > 1 reuses them for R steps (they follow the arm's inertia, which
    changes little in R·10 ms) and recomputes only the state-dependent part (drift, velocity, forward
    kinematics and Jacobian of the predicted configurations) every step: ~4x cheaper, and a changed lock
    pattern (a joint reaching or leaving a limit) always refreshes. So does a hinge of the chain that has
    turned by more than refresh_angle (rad) since the last refresh, on the step after (off by default).
    """

    def __init__(
        self,
        amap: PredictiveActionMap,
        weights: Array,
        hard_horizons: int = 0,
        soft_penalty: float = 100.0,
        refresh_every: int = 1,
        relinearize: int = 0,
        relinearize_tol: float = 0.0,
        refresh_angle: float = math.inf,
        num_slots: int = 1,
        faces: int = 1,
    ) -> None:
        if refresh_every < 1:
            raise ValueError(f"refresh_every must be >= 1, got {refresh_every}")
        if num_slots < 1 or faces < 1:
            raise ValueError(f"num_slots and faces must be >= 1, got {num_slots}, {faces}")
        m = amap.model
        self.model, self.amap, self.refresh_every = m, amap, int(refresh_every)
        bodies = chain_bodies(m, amap.site_id)
        joints = [j for b in bodies for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])]
        if any(m.jnt_type[j] not in (SLIDE, HINGE) for j in joints):
            raise ValueError("the compiled shield needs a chain of slide and hinge joints to the palm site")
        mats = np.zeros((len(bodies), 9))
        for k, b in enumerate(bodies):
            mujoco.mju_quat2Mat(mats[k], m.body_quat[b])
        local = {b: k for k, b in enumerate(bodies)}
        self.fkf = np.concatenate(
            [
                m.body_pos[bodies].ravel(),
                mats.ravel(),
                m.jnt_axis[joints].ravel(),
                m.jnt_pos[joints].ravel(),
                m.site_pos[amap.site_id],
            ]
        ).astype(np.float64)
        self.fki = np.array(
            [len(bodies), len(joints)]
            + [local[int(m.jnt_bodyid[j])] for j in joints]
            + [int(m.jnt_type[j]) for j in joints],
            dtype=np.int64,
        )
        acts = amap._acts
        n, nd = len(acts), len(amap.decision)
        pos = {int(j): k for k, j in enumerate(joints)}
        fk_index = [pos[int(j)] for j in m.actuator_trnid[acts, 0]]
        self.ci = np.concatenate(
            [
                amap._limited.astype(np.int64),
                fk_index,
                amap._dof,
                amap._qpos,
                acts,
                [m.jnt_qposadr[j] for j in joints],
                amap.decision,
            ]
        ).astype(np.int64)
        self.cf = np.concatenate(
            [amap._stiff, amap._damp, amap._force, amap._lo, amap._hi, [amap._h], amap._mean_a, amap._rng_a]
        ).astype(np.float64)
        self.nd, self.substeps = nd, int(amap._substeps)
        self.multiples = np.array([h // amap.horizons[0] for h in amap.horizons], dtype=np.int64)
        S = self.num_slots = int(num_slots)
        self.caches = np.zeros((S, cache_size(len(self.multiples), n, nd)))
        self.locks = np.zeros((S, n), dtype=np.bool_)
        self._minv = np.zeros((S, n, m.nv))
        self._refresh = np.zeros(S, dtype=np.bool_)
        self._bound = np.zeros(S, dtype=np.bool_)
        self._unit = amap._unit
        self.w = np.asarray(weights, dtype=np.float64)
        self.params = np.array(
            [
                hard_horizons,
                soft_penalty,
                PREDICTIVE_SLACK_PENALTY,
                SLACK_QUADRATIC,
                INSIDE_TOL,
                self.substeps,
                nd,
                relinearize,
                relinearize_tol,
                refresh_angle,
            ],
            dtype=np.float64,
        )
        self.outs = np.zeros((S, nd + 1))  # per slot: the decision actions, then the correction
        self.A = np.zeros((S, faces, 3))  # per slot: one horizon's polyhedron, for step_many
        self.b = np.full((S, faces), np.inf)
        self._age = np.full(S, self.refresh_every, dtype=np.int64)  # forces a refresh on each slot's first step
        self._data: list[mujoco.MjData | None] = [None] * S
        self._models: list[mujoco.MjModel] = [m] * S
        self._state: list[tuple[Array, ...]] = [()] * S  # (qpos, qvel, qacc, ctrl) of the bound MjData
        # The addresses of the slots' MjData arrays (qpos, qvel, qacc, ctrl, palm site) for shield_batch: valid as
        # long as the MjData, which self._data keeps (MuJoCo never moves its arrays); unbound slots point at zeros.
        self._sizes = np.array([m.nq, m.nv, m.nv, m.nu, 3], dtype=np.int64)
        self._unbound = np.zeros(int(self._sizes.max()))
        self._addr = np.full((S, 5), self._unbound.ctypes.data, dtype=np.int64)
        self._slot_views = [(self._minv[s], self.outs[s], self.caches[s], self.locks[s]) for s in range(S)]
        self._works: dict[int, tuple] = {}  # `_work`
        # Load (or compile) the machine code now, not inside the first timed roll-out step.
        scratch = mujoco.MjData(m)
        mujoco.mj_forward(m, scratch)
        with compile_notice(getattr(getattr(shield_batch, "_cache", None), "_cache_path", "numba's cache")):
            self.step(scratch, np.zeros(m.nu), np.array([[1.0, 0.0, 0.0]]), np.array([1.0]), np.zeros(3))
            self.bind(0, scratch)
            self.step_many(np.zeros(1, dtype=np.int64), np.zeros((1, m.nu)))
        for s in range(S):
            self.reset(s)
            self._data[s] = None
        self._bound[:] = False
        self._addr[:] = self._unbound.ctypes.data  # the scratch MjData dies with this call

    def bind(self, slot: int, data: mujoco.MjData, model: mujoco.MjModel | None = None) -> None:
        """Make `slot` read the state of `data` (of `model`: an identical copy of the shield's by default)."""
        model = self.model if model is None else model
        if model.nv != self.model.nv or model.nu != self.model.nu or model.nq != self.model.nq:
            raise ValueError("bind: the model's sizes differ from the shield's model")
        site = self.amap.site_id
        arrays = (data.qpos, data.qvel, data.qacc, data.ctrl, data.site_xpos[site])
        assert all(a.dtype == np.float64 and a.flags.c_contiguous for a in arrays)
        self._addr[slot] = [a.ctypes.data for a in arrays]
        self._data[slot], self._models[slot], self._state[slot] = data, model, arrays[:4]
        self._bound[slot] = True

    def set_polytope(self, slot: int, A: Array, b: Array) -> None:
        """One horizon's polyhedron A p <= b for `slot` (used by `step_many`)."""
        if A.shape != self.A.shape[1:]:
            raise ValueError(f"set_polytope: A must be {self.A.shape[1:]}, got {A.shape}")
        self.A[slot], self.b[slot] = A, b

    def reset(self, slot: int = 0) -> None:
        """Refresh on the slot's next step (call at every episode reset: the configuration jumps)."""
        self._age[slot] = self.refresh_every

    def _due(self, slot: int) -> bool:
        """Whether this step refreshes the slot's caches (`_due_many` for one slot)."""
        self._due_many(np.array([slot], dtype=np.int64))
        return bool(self._refresh[slot])

    def _due_many(self, slots: NDArray[np.int64]) -> None:
        """Decide which of `slots` (-1: skipped) refresh their caches this step (`_schedule`: into
        self._refresh) and compute the inverse inertia of those (mj_solveM)."""
        for slot in _schedule(slots, self._age, self.caches, self.refresh_every, self._bound, self._refresh).tolist():
            data, model = self._data[slot], self._models[slot]
            mujoco.mj_solveM(model, data, self._minv[slot], self._unit)

    def step(
        self, data: mujoco.MjData, action: Array, A: Array, b: Array, palm: Array, slot: int = 0
    ) -> tuple[Array, int]:
        """(decision actions to execute [nd], status code) for `action` [nu] in the current state of `data`;
        `correction(slot)` then holds |executed − policy| of the decision part. The returned array is reused by
        the next call: copy it to keep it."""
        if self._data[slot] is not data:
            self.bind(slot, data)
        minv, out, cache, lock = self._slot_views[slot]
        qpos, qvel, qacc, ctrl = self._state[slot]
        status = shield_kernel(
            qpos,
            qvel,
            qacc,
            ctrl,
            action,
            minv,
            self._due(slot),
            A,
            b,
            palm,
            out,
            self.cf,
            self.ci,
            self.fkf,
            self.fki,
            self.multiples,
            cache,
            lock,
            self.w,
            self.params,
            self._work(len(A)),
        )
        return out[: self.nd], status

    def _work(self, faces: int) -> tuple:
        """`kernel_work` for `step` with a polyhedron of `faces` rows, made once per face count. Passing it (as
        `shield_batch` does) makes `step` run the same compiled `shield_kernel` as `step_many`: without it numba
        compiles a second one on first use (~10 % of the compile)."""
        work = self._works.get(faces)
        if work is None:
            n, K = self.locks.shape[1], len(self.multiples)
            nfk = len(self.ci) - 5 * n - self.nd
            work = self._works[faces] = kernel_work(faces * K + 2 * self.nd + 1, self.nd + 1, n, self.nd, K, nfk)
        return work

    def step_many(self, slots: NDArray[np.int64], actions: Array) -> NDArray[np.int64]:
        """Shield row r of `actions` [k, nu] (float64, C order) for slot slots[r] (-1: skip it), in place:
        projected rows get their decision actions replaced. Returns the status codes [k]; a non-finite row is
        FAILED and left unchanged (the caller holds the palm)."""
        if actions.dtype != np.float64 or not actions.flags.c_contiguous or len(actions) != len(slots):
            raise ValueError("step_many: actions must be C-ordered float64 [len(slots), nu]")
        self._due_many(slots)
        codes = np.empty(len(slots), dtype=np.int64)
        shield_batch(
            slots,
            actions,
            self._addr,
            self._sizes,
            self._minv,
            self._refresh,
            self.A,
            self.b,
            self.outs,
            codes,
            self.cf,
            self.ci,
            self.fkf,
            self.fki,
            self.multiples,
            self.caches,
            self.locks,
            self.w,
            self.params,
        )
        return codes

    def correction(self, slot: int = 0) -> float:
        """|executed − policy| of the decision actions at the slot's last step."""
        return float(self.outs[slot, -1])

    def map(self, data: mujoco.MjData, action: Array, slot: int = 0) -> tuple[Array, Array]:
        """The stacked map (p0 [3K], M [3K, nd]) for this step, refreshed now: `PredictiveActionMap.at`'s
        numbers (for tests)."""
        minv, _, cache, lock = self._slot_views[slot]
        mujoco.mj_solveM(self.model, data, minv, self._unit)
        n, K = lock.shape[0], len(self.multiples)
        floats, flags = scratch_size(n, self.nd, K, len(self.ci) - 5 * n - self.nd)
        _, _, _, _, u_cmd, _, _, p0, free, JK = _prepare(
            data.qpos,
            data.qvel,
            data.qacc,
            data.ctrl,
            np.asarray(action, dtype=np.float64),
            minv,
            True,
            self.cf,
            self.ci,
            self.fkf,
            self.fki,
            self.multiples,
            cache,
            lock,
            self.nd,
            self.substeps,
            self.params[9],
            np.empty(floats),
            np.empty(flags, dtype=np.bool_),
        )
        _, _, MK, _, _, _, _ = _cache_views(cache, K, n, self.nd)
        M = np.empty((3 * K, self.nd))
        decision_columns(MK, JK, free, u_cmd, p0, M)
        return p0.copy(), M
