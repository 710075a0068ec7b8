"""The QP shield: project the translation action so that the palm position it commands stays in the polyhedron.

Per step, with the affine map p(a) = p0 + M a (`shield.action_map`) and the polyhedron {x : A x <= b}
(`shield.polytope`), over the three translation actions a:

    hard:  minimise (a − a0)ᵀ W (a − a0)  subject to  A (p0 + M a) <= b,  lo <= a <= hi

and, only when that is infeasible (the palm was pushed out, or the policy's own rotation commands put every
reachable commanded point outside), the soft problem with one slack s, the worst violation in metres:

    soft:  minimise (a − a0)ᵀ W (a − a0) + rho·s + eps·s²  subject to  A (p0 + M a) − s <= b,  box,  s >= 0

rho is large enough (see SLACK_PENALTY) that the soft problem minimises the worst violation first: RECOVERING,
instead of failing. Both are one 4-variable QP structure (the hard one fixes s = 0), so one OSQP object serves.

Three interchangeable solvers: a persistent, warm-started OSQP problem (sparsity fixed at construction, only
q, l, u and the values of the constraint matrix change per step), qpsolvers (generic, slower) and an exact
active-set enumeration (`enumerate_qp`), which is also the test oracle.
"""

from __future__ import annotations

import enum
import itertools
import math
import time
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from shield.action_map import AffineMap
from shield.config import ShieldConfig
from shield.polytope import Polytope

Array = NDArray[np.float64]

#: Weight on the slack (objective units per metre of worst violation). Reducing the violation by dv needs an
#: action change of ~2·dv (|A M| ~ 0.5 m per unit action), which costs at most 2·|W|·|a − a0|·2dv <= 16·dv:
#: 100 > 16, so the soft problem minimises the worst violation first, then the action change. Larger values
#: (1e4 was tried) make OSQP's dual variables huge and ADMM needs thousands of iterations.
SLACK_PENALTY = 100.0
#: Quadratic on the slack (per m²), so that the problem is strictly convex; negligible next to SLACK_PENALTY.
SLACK_QUADRATIC = 1.0
#: Metres by which a commanded point may exceed a half-space and still count as inside (solver round-off: keeps
#: the projection idempotent).
INSIDE_TOL = 1e-9


class ShieldStatus(enum.Enum):
    """What the shield did to one step's action."""

    INACTIVE = "inactive"  # constraint not active, or the commanded point already inside: action unchanged
    PROJECTED = "projected"  # the command was moved onto the polyhedron (hard constraints met)
    RECOVERING = (
        "recovering"  # the palm is outside or no reachable command is inside: worst violation minimised
    )
    FALLBACK = "fallback"  # solver failure or non-finite input: hold the palm where it is


class Projection(NamedTuple):
    """One step of the shield: the translation action [3] to execute, and what happened."""

    action: Array
    status: ShieldStatus
    correction: float  # |a − a0| (Euclidean, action units)
    solve_us: float  # solver wall time, 0 when no solve was needed


@dataclass(frozen=True)
class QpData:
    """min ½xᵀ diag(P) x + qᵀx  s.t.  G x <= h, lb <= x <= ub; x = [a (3), s]. Shapes: P, q, lb, ub [4]; G [m, 4]."""

    P: Array
    q: Array
    G: Array
    h: Array
    lb: Array
    ub: Array


def build_qp(a0: Array, weights: Array, amap: AffineMap, poly: Polytope, slack: bool = True) -> QpData:
    """The shield's QP for this step (see the module docstring). With slack=False, s is fixed at 0 (hard QP)."""
    G = np.hstack([poly.A @ amap.M, -np.ones((poly.A.shape[0], 1))])
    h = poly.b - poly.A @ amap.p0
    P = np.concatenate([2.0 * weights, [2.0 * SLACK_QUADRATIC]])
    q = np.concatenate([-2.0 * weights * a0, [SLACK_PENALTY if slack else 0.0]])
    lb = np.concatenate([amap.lo, [0.0]])
    ub = np.concatenate([amap.hi, [math.inf if slack else 0.0]])
    return QpData(P=P, q=q, G=G, h=h, lb=lb, ub=ub)


# -- exact oracle --------------------------------------------------------------------------------------------
def enumerate_qp(P: Array, q: Array, G: Array, h: Array, tol: float = 1e-9) -> Array | None:
    """Exact minimiser of ½xᵀ diag(P) x + qᵀx s.t. G x <= h, by enumerating active sets; None if infeasible.

    With z = sqrt(P)·x the problem is the Euclidean projection of z0 = −q/sqrt(P) onto {G' z <= h}. The
    projection lies in the relative interior of one face, whose affine hull is cut out by at most n linearly
    independent active rows S; the projection of z0 onto {G'_S z = h_S} is then feasible with multipliers >= 0
    (KKT), and a KKT point of a strictly convex QP is the unique minimiser. Subsets are tried by size (1, 2, .., n),
    vectorised, and the search stops at the first size with a KKT candidate. An oracle and a slow solver: up to
    2,324 tiny solves for m = 24, n = 3.
    """
    n = P.shape[0]
    sq = np.sqrt(P)
    Gz = G / sq
    z0 = -q / sq
    if np.all(Gz @ z0 <= h + tol):
        return z0 / sq
    for k in range(1, n + 1):
        subsets = np.array(list(itertools.combinations(range(G.shape[0]), k)))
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
    """`enumerate_qp` on a QpData: the bounds become rows; an unbounded slack (ub = inf) gets no upper row."""
    n = qp.P.shape[0]
    eye = np.eye(n)
    finite = np.isfinite(qp.ub)
    G = np.vstack([qp.G, eye[finite], -eye])
    h = np.concatenate([qp.h, qp.ub[finite], -qp.lb])
    return enumerate_qp(qp.P, qp.q, G, h)


# -- solvers -------------------------------------------------------------------------------------------------
class QpSolver(Protocol):
    """A solver of `QpData`: (x, infeasible); x is None when it failed or the problem is infeasible."""

    def solve(self, qp: QpData) -> tuple[Array | None, bool]: ...


class OsqpSolver:
    """A persistent OSQP problem for m polyhedron rows; `solve(qp)` updates values and warm-starts.

    Constraint matrix [[G], [I_4]]: G is dense [m, 4] (its last column is the slack's −1), so the CSC pattern
    never changes and `update(Ax=...)` only rewrites values.
    """

    def __init__(self, m: int, eps: float = 1e-6, max_iter: int = 4000, polishing: bool = True) -> None:
        self.m = m
        C = sp.csc_matrix(np.vstack([np.ones((m, 4)), np.eye(4)]))
        self._rows = C.indices.copy()
        self._cols = np.repeat(np.arange(4), np.diff(C.indptr))
        self._eye = np.eye(4)
        self._l = np.concatenate([np.full(m, -np.inf), np.zeros(4)])
        self._u = np.zeros(m + 4)
        self._P = np.ones(4)
        self.solver = osqp.OSQP()
        self.solver.setup(
            sp.csc_matrix(np.diag(self._P)),
            np.zeros(4),
            C,
            self._l,
            np.full(m + 4, np.inf),
            eps_abs=eps,
            eps_rel=eps,
            max_iter=max_iter,
            polishing=polishing,
            warm_starting=True,
            verbose=False,
        )
        self.last_info: Any = None

    def solve(self, qp: QpData) -> tuple[Array | None, bool]:
        Ax = np.vstack([qp.G, self._eye])[self._rows, self._cols]
        self._l[self.m :] = qp.lb
        self._u[: self.m] = qp.h
        self._u[self.m :] = qp.ub
        if not np.array_equal(qp.P, self._P):
            self._P = qp.P.copy()
            self.solver.update(Px=self._P)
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
            {"eps_abs": eps, "eps_rel": eps, "polishing": True, "raise_error": False}
            if solver == "osqp"
            else {}
        )

    def solve(self, qp: QpData) -> tuple[Array | None, bool]:
        ub = np.where(np.isfinite(qp.ub), qp.ub, 1e9)
        x = self._solve_qp(
            np.diag(qp.P), qp.q, qp.G, qp.h, lb=qp.lb, ub=ub, solver=self.name, **self._options
        )
        if x is None or not np.all(np.isfinite(x)):
            return None, True
        return np.asarray(x, dtype=np.float64), False


class EnumerateSolver:
    """The exact active-set enumeration as a solver (milliseconds: for tests and comparison)."""

    def solve(self, qp: QpData) -> tuple[Array | None, bool]:
        x = solve_enumerate(qp)
        return x, x is None


# -- the shield ----------------------------------------------------------------------------------------------
class Shield:
    """Owns the solver; `project(...)` turns one step's translation action into the one to execute.

    Pure math: takes the AffineMap, the Polytope and the current palm position as arrays, knows nothing of
    environments. Shapes: a0, hold [3]; palm [3].
    """

    def __init__(self, config: ShieldConfig) -> None:
        self.config = config
        self.weights = np.asarray(config.weights, dtype=np.float64)
        m = config.sides + 2
        if config.solver == "osqp":
            self.solver: QpSolver = OsqpSolver(m, eps=config.osqp_eps)
        elif config.solver == "qpsolvers":
            self.solver = QpsolversSolver(config.qpsolvers_solver, eps=config.osqp_eps)
        else:
            self.solver = EnumerateSolver()

    def project(self, a0: Array, amap: AffineMap, poly: Polytope, palm: Array, hold: Array) -> Projection:
        """Project a0 (the policy's translation action) so that amap(a) lies in poly; see the module docstring."""
        inputs = (a0, amap.p0, amap.M, amap.lo, amap.hi, poly.A, poly.b, palm)
        if not all(np.all(np.isfinite(v)) for v in inputs):
            return self._fallback(a0, hold, 0.0)
        a0c = np.clip(a0, amap.lo, amap.hi)  # saturated slides command the same point as the clipped action
        if np.all(poly.A @ amap(a0c) <= poly.b + INSIDE_TOL):  # the common case: one matmul, no solver
            return Projection(a0.copy(), ShieldStatus.INACTIVE, 0.0, 0.0)
        start = time.perf_counter()
        x, infeasible, slack = self._solve(a0c, amap, poly)
        solve_us = (time.perf_counter() - start) * 1e6
        if x is None:
            return self._fallback(a0, hold, solve_us)
        a = np.clip(x[:3], amap.lo, amap.hi)
        # Keep the policy's saturated components: beyond the box they command the same point (the slide's limit).
        keep = ((a >= amap.hi) & (a0 > amap.hi)) | ((a <= amap.lo) & (a0 < amap.lo))
        a = np.where(keep, a0, a)
        outside = bool(np.any(poly.A @ palm > poly.b))
        status = ShieldStatus.RECOVERING if (slack or outside) else ShieldStatus.PROJECTED
        return Projection(a, status, float(np.linalg.norm(a - a0)), solve_us)

    def _solve(self, a0c: Array, amap: AffineMap, poly: Polytope) -> tuple[Array | None, bool, bool]:
        """(x, infeasible, used_slack): the hard QP, then the soft one if the hard one is infeasible."""
        try:
            x, infeasible = self.solver.solve(build_qp(a0c, self.weights, amap, poly, slack=False))
            if x is not None or not infeasible:
                return x, infeasible, False
            x, _ = self.solver.solve(build_qp(a0c, self.weights, amap, poly, slack=True))
            return x, True, True
        except Exception:  # a solver failure must never take the roll-out down; FALLBACK is reported instead
            return None, False, False

    @staticmethod
    def _fallback(a0: Array, hold: Array, solve_us: float) -> Projection:
        """Hold the palm where it is: the translation part of the environment's hold action."""
        a = np.clip(np.nan_to_num(hold, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
        correction = float(np.linalg.norm(a - a0)) if np.all(np.isfinite(a0)) else 0.0
        return Projection(a, ShieldStatus.FALLBACK, correction, solve_us)
