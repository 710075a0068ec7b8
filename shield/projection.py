"""The QP shield: project the decision actions so that the palm position they lead to stays in the
polyhedron. This is the Python reference; `shield.kernel` is its numba twin, tested equal.

Per step, with the affine map p(a) = p0 + M a (`shield.action_map`) and the polyhedron {x : A x <= b}
(`shield.polytope`), over the n decision actions a (`ShieldConfig.joints`: the 3 slides, the 6 arm joints, or
the 8 joints of the palm chain; with `predict="dynamics"` p0/M and the polyhedron are stacked over the
horizons, the later ones optionally soft):

    hard:  minimise (a − a0)ᵀ W (a − a0)  subject to  A (p0 + M a) <= b,  lo <= a <= hi

and, only when that is infeasible (the palm was pushed out, or the policy's own rotation commands put every
reachable commanded point outside), the soft problem with one slack s, the worst violation in metres:

    soft:  minimise (a − a0)ᵀ W (a − a0) + rho·s + eps·s²  subject to  A (p0 + M a) − s <= b,  box,  s >= 0

rho is large enough (see SLACK_PENALTY) that the soft problem minimises the worst violation first: RECOVERING,
instead of failing. Both are one (n + 1)-variable QP structure (the hard one fixes s = 0), so one OSQP object
serves.

Interchangeable solvers (`ShieldConfig.solver`):
- "osqp": a persistent, warm-started OSQP problem (sparsity fixed at construction; per step only q, l, u
change,
  and the constraint values only when the polyhedron or the map's matrix does, i.e. once per episode for the
  translation shield);
- "closed_form": an exact dual active-set method (Goldfarb & Idnani 1983, `active_set_qp`): each iteration
  solves the KKT system of the current active set in closed form (at most n + 1 rows, a k×k solve), so it
  ends at the exact optimum in a handful of iterations and detects infeasibility exactly;
- "qpsolvers": any installed backend through qpsolvers (generic, no warm start, slower);
- "enumerate": brute-force enumeration of active sets (`enumerate_qp`): milliseconds, the test oracle.

The common path costs one small matmul: a command already inside the polyhedron is returned untouched without
building a QP.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from shield.action_map import AffineMap
from shield.config import ShieldConfig
from shield.polytope import Polytope
from shield.status import ShieldStatus

Array = NDArray[np.float64]

#: Weight on the slack (objective units per metre of worst violation). Reducing the violation by dv needs an
#: action change of ~2·dv (|A M| ~ 0.5 m per unit action), which costs at most 2·|W|·|a − a0|·2dv <= 16·dv:
#: 100 > 16, so the soft problem minimises the worst violation first, then the action change. Larger values
#: (1e4 was tried) make OSQP's dual variables huge and ADMM needs thousands of iterations.
SLACK_PENALTY = 100.0
#: The same bound for the predictive map, whose first horizon is one env step ahead: there the palm moves only
#: ~5 mm per unit action (the heavy slides in 10 ms), so minimising the violation first needs rho > 16 / 0.005
#: ~ 3,200. With 100 the recovery traded violation for action change and could drift further out for dozens
#: of steps.
PREDICTIVE_SLACK_PENALTY = 1e4
#: Quadratic on the slack (per m²), so that the problem is strictly convex; negligible next to SLACK_PENALTY.
SLACK_QUADRATIC = 1.0
#: Metres by which a commanded point may exceed a half-space and still count as inside (solver round-off:
#: keeps the projection idempotent).
INSIDE_TOL = 1e-9
#: The dual active-set method's violation tolerance (scaled units) and iteration cap, here and compiled.
QP_TOL = 1e-11
QP_MAX_ITER = 100


class Projection(NamedTuple):
    """One step of the shield: the decision actions [n] to execute, and what happened."""

    action: Array
    status: ShieldStatus
    correction: float  # |a − a0| (Euclidean, action units)
    solve_us: float  # solver wall time, 0 when no solve was needed


@dataclass(frozen=True)
class QpData:
    """min ½xᵀ diag(P) x + qᵀx s.t. G x <= h, lb <= x <= ub; x = [a (n), s]; P, q, lb, ub [n+1]; G [m, n+1]"""

    P: Array
    q: Array
    G: Array
    h: Array
    lb: Array
    ub: Array


def build_qp(
    a0: Array,
    weights: Array,
    amap: AffineMap,
    poly: Polytope,
    slack: bool = True,
    soft_rows: int = 0,
    soft_penalty: float = SLACK_PENALTY,
    slack_penalty: float = SLACK_PENALTY,
) -> QpData:
    """The shield's QP for this step (see the module docstring). slack=False fixes s at 0 (the hard QP).

    soft_rows > 0 (with slack=False): the last soft_rows polyhedron rows (the far horizons) get the slack,
    penalised by soft_penalty, while the others stay hard.
    """
    m = poly.A.shape[0]
    col = -np.ones((m, 1))
    if not slack and soft_rows:
        col[: m - soft_rows] = 0.0
    G = np.hstack([poly.A @ amap.M, col])
    h = poly.b - poly.A @ amap.p0
    P = np.concatenate([2.0 * weights, [2.0 * SLACK_QUADRATIC]])
    soft = slack or soft_rows > 0
    q = np.concatenate([-2.0 * weights * a0, [slack_penalty if slack else (soft_penalty if soft else 0.0)]])
    lb = np.concatenate([amap.lo, [0.0]])
    ub = np.concatenate([amap.hi, [math.inf if soft else 0.0]])
    return QpData(P=P, q=q, G=G, h=h, lb=lb, ub=ub)


def bounds_as_rows(qp: QpData) -> tuple[Array, Array]:
    """(G, h) with the bounds as rows; an unbounded variable (ub = inf) gets no upper row."""
    eye = np.eye(qp.P.shape[0])
    finite = np.isfinite(qp.ub)
    return np.vstack([qp.G, eye[finite], -eye]), np.concatenate([qp.h, qp.ub[finite], -qp.lb])


# -- exact solvers -------------------------------------------------------------------------------------------
def active_set_qp(
    P: Array, q: Array, G: Array, h: Array, tol: float = QP_TOL, max_iter: int = QP_MAX_ITER
) -> Array | None:
    """Exact minimiser of ½xᵀ diag(P) x + qᵀx s.t. G x <= h (dual active set); None if infeasible.

    With z = sqrt(P)·x the problem is the Euclidean projection of z0 = −q/sqrt(P) onto {G' z <= h}, G' =
    G/sqrt(P). Goldfarb & Idnani's dual method for that projection: start at the unconstrained optimum z0
    with no active rows; while some row p is violated (the most violated one), move z along d = (I −
    Nᵀ(NNᵀ)⁻¹N) g_p, the part of g_p not spanned by the active rows N, which keeps the active rows tight and
    raises p's multiplier at rate 1 while the others change at rate −r, r = (NNᵀ)⁻¹N g_p. The step stops
    either when p becomes tight (p joins the active set) or when an active multiplier reaches 0 first (that
    row leaves). Multipliers stay >= 0 and the active rows independent, so every iterate is the optimum of
    the rows seen so far: the first feasible iterate is the exact optimum. If no step can reduce p's
    violation (d = 0 and no r > 0), the problem is infeasible (Farkas: g_p is a non-negative combination of
    the active rows).
    Shapes: P, q [n]; G [m, n]; h [m]. n is 4 or 7 here, so every linear solve is at most 7×7.
    """
    sq = np.sqrt(P)
    Gz = G / sq
    z = -q / sq
    norm2 = np.einsum("ij,ij->i", Gz, Gz)
    zero = norm2 < 1e-24  # a zero row (e.g. every dof of a horizon past its limit) holds iff h >= 0
    if np.any(zero & (h < -tol)):
        return None
    inv_norm = np.where(zero, 0.0, 1.0 / np.sqrt(np.where(zero, 1.0, norm2)))  # violations per unit row norm
    active: list[int] = []
    u: list[float] = []  # multipliers of the active rows
    for _ in range(max_iter):
        viol = (Gz @ z - h) * inv_norm
        p = int(np.argmax(viol))
        if not viol[p] > tol:  # also stops on NaN (the caller checks finiteness)
            return z / sq
        gp = Gz[p]
        slack_p = float(gp @ z - h[p])  # > 0: p's violation, in the row's own units
        tiny = 1e-12 / float(inv_norm[p]) ** 2
        u_p = 0.0
        while True:
            if active:
                N = Gz[active]
                r = np.linalg.solve(N @ N.T, N @ gp)
                d = gp - r @ N if len(active) < len(z) else np.zeros_like(gp)  # n active rows span the space
                rs = r.tolist()
            else:
                d, rs = gp, []
            dd = float(d @ gp)  # = |d|² (d is a projection of gp)
            full = slack_p / dd if dd > tiny else math.inf
            partial, drop = math.inf, -1
            for j, rj in enumerate(rs):
                if rj > 1e-12 and u[j] / rj < partial:
                    partial, drop = u[j] / rj, j
            if math.isinf(full) and math.isinf(partial):
                return None  # infeasible
            t = min(full, partial)
            if not math.isinf(full):
                z = z - t * d
                slack_p -= t * dd
            u = [uj - t * rj for uj, rj in zip(u, rs, strict=True)]
            u_p += t
            if full <= partial:
                active.append(p)
                u.append(u_p)
                break
            del active[drop], u[drop]
    raise RuntimeError(f"active_set_qp did not converge in {max_iter} iterations")


@functools.cache
def _subsets(m: int, k: int) -> NDArray[np.int64]:
    return np.array(list(itertools.combinations(range(m), k)), dtype=np.int64).reshape(-1, k)


def enumerate_qp(P: Array, q: Array, G: Array, h: Array, tol: float = 1e-9) -> Array | None:
    """Exact minimiser of ½xᵀ diag(P) x + qᵀx s.t. G x <= h, by enumerating active sets; None if infeasible.

    With z = sqrt(P)·x the problem is the Euclidean projection of z0 = −q/sqrt(P) onto {G' z <= h}. The
    projection lies in the relative interior of one face, whose affine hull is cut out by at most n linearly
    independent active rows S; the projection of z0 onto {G'_S z = h_S} is then feasible with multipliers >= 0
    (KKT), and a KKT point of a strictly convex QP is the unique minimiser. Subsets are tried by size (1, 2,
    .., n), vectorised, and the search stops at the first size with a KKT candidate. An oracle and a slow
    solver: up to 2,324 tiny solves for m = 24, n = 3 (and combinatorially more for n = 7: use
    `active_set_qp` there).
    """
    n = P.shape[0]
    sq = np.sqrt(P)
    Gz = G / sq
    z0 = -q / sq
    if np.all(Gz @ z0 <= h + tol):
        return z0 / sq
    for k in range(1, n + 1):
        subsets = _subsets(G.shape[0], k)
        violated = np.any(Gz[subsets] @ z0 > h[subsets], axis=1)  # an active set holds a violated row
        subsets = subsets[violated]
        GS = Gz[subsets]  # [C, k, n]
        gram = GS @ GS.transpose(0, 2, 1)  # [C, k, k]
        ok = np.abs(np.linalg.det(gram)) > 1e-12
        if not np.any(ok):
            continue
        GS, gram, hs = GS[ok], gram[ok], h[subsets[ok]]
        lam = np.linalg.solve(gram, (GS @ z0 - hs)[..., None])[..., 0]  # [C, k]
        z = z0 - np.einsum("cki,ck->ci", GS, lam)  # [C, n]
        kkt = np.all(z @ Gz.T <= h + tol, axis=1) & np.all(lam >= -tol, axis=1)
        if np.any(kkt):
            zk = z[kkt]
            best = zk[np.argmin(np.sum((zk - z0) ** 2, axis=1))]
            return best / sq
    return None


def solve_enumerate(qp: QpData) -> Array | None:
    """`enumerate_qp` on a QpData (bounds as rows)."""
    return enumerate_qp(qp.P, qp.q, *bounds_as_rows(qp))


def solve_active_set(qp: QpData) -> Array | None:
    """`active_set_qp` on a QpData (bounds as rows)."""
    return active_set_qp(qp.P, qp.q, *bounds_as_rows(qp))


# -- solvers -------------------------------------------------------------------------------------------------
class QpSolver(Protocol):
    """A solver of `QpData`: (x, infeasible); x is None when it failed or the problem is infeasible."""

    def solve(self, qp: QpData) -> tuple[Array | None, bool]: ...


class OsqpSolver:
    """A persistent OSQP problem for m polyhedron rows and n decision variables (plus the slack).

    Constraint matrix [[G], [I]]: G is dense [m, n + 1] (its last column is the slack's −1), so the CSC
    pattern never changes and `update(Ax=...)` only rewrites values, and only when G changed (once per
    episode for the translation shield: A is the episode's polyhedron and M is constant). Per step: q, l, u,
    one update call.

    Settings: OSQP's ADMM is only accurate to eps, so polishing is on: it re-solves the KKT system of the
    detected active set, which makes the result exact whenever the active set is right (the test compares with
    the exact solvers at 1e-6). check_termination every 5 iterations instead of 25: these problems converge
    in tens of iterations, and checking is cheap at this size.
    """

    def __init__(self, m: int, n: int = 3, eps: float = 1e-6, max_iter: int = 4000, polishing: bool = True) -> None:
        self.m, self.nx = m, n + 1
        nx = self.nx
        C = sp.csc_matrix(np.vstack([np.ones((m, nx)), np.eye(nx)]))
        self._rows = C.indices.copy()
        self._cols = np.repeat(np.arange(nx), np.diff(C.indptr))
        self._eye = np.eye(nx)
        self._l = np.concatenate([np.full(m, -np.inf), np.zeros(nx)])
        self._u = np.zeros(m + nx)
        self._P = np.ones(nx)
        self._G = np.zeros((m, nx))
        self.solver = osqp.OSQP()
        self.solver.setup(
            sp.csc_matrix(np.diag(self._P)),
            np.zeros(nx),
            C,
            self._l,
            np.full(m + nx, np.inf),
            eps_abs=eps,
            eps_rel=eps,
            max_iter=max_iter,
            polishing=polishing,
            check_termination=5,
            warm_starting=True,
            verbose=False,
        )
        self.last_info: Any = None

    def solve(self, qp: QpData) -> tuple[Array | None, bool]:
        self._l[self.m :] = qp.lb
        self._u[: self.m] = qp.h
        self._u[self.m :] = qp.ub
        if not np.array_equal(qp.P, self._P):
            self._P = qp.P.copy()
            self.solver.update(Px=self._P)
        if np.array_equal(qp.G, self._G):
            self.solver.update(q=qp.q, l=self._l, u=self._u)
        else:
            self._G = qp.G.copy()
            Ax = np.vstack([qp.G, self._eye])[self._rows, self._cols]
            self.solver.update(q=qp.q, l=self._l, u=self._u, Ax=Ax)
        res = self.solver.solve(raise_error=False)
        self.last_info = res.info
        status = res.info.status_val
        if status in (
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
        ):
            return None, True
        if status not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
            return None, False
        x = np.asarray(res.x, dtype=np.float64)
        return (x, False) if np.all(np.isfinite(x)) else (None, False)


class QpsolversSolver:
    """qpsolvers.solve_qp with the backend named in ShieldConfig.qpsolvers_solver (no warm start).

    qpsolvers returns None for both failure and infeasibility; None counts as infeasible (the soft problem,
    always feasible, is tried next, and its failure is a FALLBACK).
    """

    def __init__(self, solver: str, eps: float = 1e-6) -> None:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ValueError(
                f"shield.qpsolvers_solver={solver!r} is not installed; available: {qpsolvers.available_solvers}"
            )
        self._solve_qp = qpsolvers.solve_qp
        self.name = solver
        # qpsolvers passes backend options through; its OSQP defaults (eps 1e-3-ish, no polish) are too loose.
        self._options: dict[str, Any] = (
            {"eps_abs": eps, "eps_rel": eps, "polishing": True, "raise_error": False} if solver == "osqp" else {}
        )

    def solve(self, qp: QpData) -> tuple[Array | None, bool]:
        ub = np.where(np.isfinite(qp.ub), qp.ub, 1e9)
        P, G = np.diag(qp.P), qp.G
        if self.name == "osqp":  # OSQP takes CSC; converting here keeps qpsolvers from warning on every solve
            P, G = sp.csc_matrix(P), sp.csc_matrix(G)
        x = self._solve_qp(P, qp.q, G, qp.h, lb=qp.lb, ub=ub, solver=self.name, **self._options)
        if x is None or not np.all(np.isfinite(x)):
            return None, True
        return np.asarray(x, dtype=np.float64), False


class ActiveSetSolver:
    """The exact dual active-set method `active_set_qp` ("closed_form"): tens of µs, no tolerance to tune.

    The hard QP (slack fixed at 0) is solved without the slack variable: one dimension and two rows fewer.
    """

    def solve(self, qp: QpData) -> tuple[Array | None, bool]:
        if qp.ub[-1] == 0.0 == qp.lb[-1]:
            n = qp.P.shape[0] - 1
            eye = np.eye(n)
            G = np.vstack([qp.G[:, :n], eye, -eye])
            h = np.concatenate([qp.h, qp.ub[:n], -qp.lb[:n]])
            x = active_set_qp(qp.P[:n], qp.q[:n], G, h)
            return (None, True) if x is None else (np.append(x, 0.0), False)
        x = solve_active_set(qp)
        return x, x is None


class EnumerateSolver:
    """The exact active-set enumeration as a solver (milliseconds: for tests and comparison)."""

    def solve(self, qp: QpData) -> tuple[Array | None, bool]:
        x = solve_enumerate(qp)
        return x, x is None


def make_solver(config: ShieldConfig, m: int, n: int) -> QpSolver:
    """The solver named by config.solver for m polyhedron rows and n decision variables."""
    if config.solver == "osqp":
        return OsqpSolver(m, n, eps=config.osqp_eps)
    if config.solver == "qpsolvers":
        return QpsolversSolver(config.qpsolvers_solver, eps=config.osqp_eps)
    if config.solver == "closed_form":
        return ActiveSetSolver()
    return EnumerateSolver()


# -- the shield ----------------------------------------------------------------------------------------------
def _one_horizon(amap: AffineMap, poly: Polytope, k: int, rows: int) -> tuple[AffineMap, Polytope]:
    """The map and the polyhedron of horizon k alone (0-based)."""
    return (
        AffineMap(amap.p0[3 * k : 3 * k + 3], amap.M[3 * k : 3 * k + 3], amap.lo, amap.hi),
        Polytope(poly.A[:rows, :3], poly.b[:rows]),
    )


def _first_horizons(amap: AffineMap, poly: Polytope, k: int, rows: int) -> tuple[AffineMap, Polytope]:
    """The map and the stacked polyhedron restricted to the first k horizons (rows per horizon: `rows`)."""
    return (
        AffineMap(amap.p0[: 3 * k], amap.M[: 3 * k], amap.lo, amap.hi),
        Polytope(poly.A[: rows * k, : 3 * k], poly.b[: rows * k]),
    )


Hold = Array | Callable[[], Array]


class Shield:
    """Owns the solver; `project(...)` turns one step's decision actions into the ones to execute.

    Pure math: takes the AffineMap, the Polytope and the current palm position as arrays, knows nothing of
    environments. Shapes: a0 [n] (n = 3, or 6 with joints="arm"); palm [3]; hold [n], or a callable returning
    it (evaluated only on FALLBACK, so the common path does not pay for it).
    """

    def __init__(self, config: ShieldConfig) -> None:
        self.config = config
        w = config.decision_weights
        self.n = len(w)
        self.weights = np.asarray(w, dtype=np.float64)
        k = len(config.horizons) if config.predict == "dynamics" else 1  # the polyhedron is stacked per horizon
        self.k = k
        self.slack_penalty = PREDICTIVE_SLACK_PENALTY if config.predict == "dynamics" else SLACK_PENALTY
        self._rows = config.sides + 2
        self._solvers: dict[int, QpSolver] = {}
        self._m0 = self._rows * k
        self.solver: QpSolver = make_solver(config, self._m0, self.n)  # the full problem's (tests replace it)

    def _solver(self, m: int) -> QpSolver:
        """The solver for m constraint rows (built on first use: OSQP fixes its row count)."""
        if m == self._m0:
            return self.solver
        if m not in self._solvers:
            self._solvers[m] = make_solver(self.config, m, self.n)
        return self._solvers[m]

    def project(self, a0: Array, amap: AffineMap, poly: Polytope, palm: Array, hold: Hold) -> Projection:
        """Project a0 (the policy's decision actions) so that amap(a) lies in poly; see the module docstring.

        INACTIVE returns a0 itself (not a copy). Non-finite inputs fail the inside test (NaN compares false)
        and are caught below, so the common path has no separate finiteness check.
        """
        a0c = np.minimum(np.maximum(a0, amap.lo), amap.hi)  # saturated joints command what the clipped action does
        if np.max(poly.A @ (amap.p0 + amap.M @ a0c) - poly.b) <= INSIDE_TOL:  # the common case: no solver
            return Projection(a0, ShieldStatus.INACTIVE, 0.0, 0.0)
        inputs = (a0, amap.p0, amap.M, amap.lo, amap.hi, poly.A, poly.b, palm)
        if not math.isfinite(sum(float(v.sum()) for v in inputs)):  # one NaN/inf anywhere makes the sum non-finite
            return self._fallback(a0, hold, 0.0)
        start = time.perf_counter()
        x, slack = self._solve(a0c, amap, poly)
        solve_us = (time.perf_counter() - start) * 1e6
        if x is None:
            return self._fallback(a0, hold, solve_us)
        a = np.minimum(np.maximum(x[: self.n], amap.lo), amap.hi)
        # Keep the policy's saturated components: beyond the box they command the same point (the joint's
        # limit).
        keep = ((a >= amap.hi) & (a0 > amap.hi)) | ((a <= amap.lo) & (a0 < amap.lo))
        a = np.where(keep, a0, a)
        outside = bool(np.any(poly.A @ palm > poly.b))
        status = ShieldStatus.RECOVERING if (slack or outside) else ShieldStatus.PROJECTED
        return Projection(a, status, float(np.linalg.norm(a - a0)), solve_us)

    def _solve(self, a0c: Array, amap: AffineMap, poly: Polytope) -> tuple[Array | None, bool]:
        """(x, used_slack): the hard QP, then the soft one if the hard one is infeasible."""
        try:
            hard = self.config.hard_horizons or self.k
            soft_rows = self._rows * (self.k - hard) if hard < self.k else 0
            qp = build_qp(
                a0c, self.weights, amap, poly, slack=False, soft_rows=soft_rows, soft_penalty=self.config.soft_penalty
            )
            x, infeasible = self._solver(qp.G.shape[0]).solve(qp)
            if x is not None or not infeasible:
                return x, False
            # Infeasible: the far horizons are the least certain. Drop them one by one, keeping the near ones hard.
            for k in range(min(self.k, hard) - 1, 0, -1):
                sub_map, sub_poly = _first_horizons(amap, poly, k, self._rows)
                qp = build_qp(a0c, self.weights, sub_map, sub_poly, slack=False)
                x, infeasible = self._solver(qp.G.shape[0]).solve(qp)
                if x is not None or not infeasible:
                    return x, True
            # Steer back at the last hard horizon, where the actions have authority (one step ahead the heavy
            # arm barely moves: a greedy one-step recovery chatters between the box corners).
            sub_map, sub_poly = _one_horizon(amap, poly, min(self.k, hard) - 1, self._rows)
            qp = build_qp(a0c, self.weights, sub_map, sub_poly, slack=True, slack_penalty=self.slack_penalty)
            x, _ = self._solver(qp.G.shape[0]).solve(qp)
            return x, True
        except Exception:  # a solver failure must never take the roll-out down; FALLBACK is reported instead
            return None, False

    @staticmethod
    def _fallback(a0: Array, hold: Hold, solve_us: float) -> Projection:
        """Hold the palm where it is: the decision part of the environment's hold action."""
        h = hold() if callable(hold) else hold
        a = np.clip(np.nan_to_num(h, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
        correction = float(np.linalg.norm(a - a0)) if np.all(np.isfinite(a0)) else 0.0
        return Projection(a, ShieldStatus.FALLBACK, correction, solve_us)
