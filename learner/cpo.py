"""The CPO step (Achiam et al. 2017, Section 6.1 and Appendix 10.2): the exact solution of

    maximise_x  g^T x    subject to   c + b^T x <= 0       (linearised cost constraint)
                                      1/2 x^T H x <= delta (quadratic trust region)

g: gradient of the reward surrogate, b: gradient of the cost surrogate (both per episode, see learner.py),
c = J_C - cost_limit, H: the Fisher matrix. With q = g^T H^-1 g, r = g^T H^-1 b, s = b^T H^-1 b the dual is

    max_{lam >= 0, nu >= 0}  -1/(2 lam) (q - 2 r nu + s nu^2) + nu c - lam delta,
    x* = (1/lam*) H^-1 (g - nu* b),   nu* = max(0, (lam* c + r) / s).

Sign note: Achiam's paper writes nu* = (lam c - r)/s; his code's `r` is computed from the gradient of the
*loss* (= -g), so r_code = -r here and both agree with the derivation above, which the scipy tests check.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from learner.trust_region import MatVec, Vector, as_solver

#: |b|^2 below which the cost gradient counts as zero (Achiam's code: 1e-8).
ZERO_COST_GRADIENT = 1e-8
EPS = 1e-8


class CpoCase(enum.Enum):
    """Which geometry the step met; `achiam_case` is the integer of Achiam's code (`optim_case`)."""

    # |b| ~ 0: the cost surrogate is flat here, so the constraint cannot steer the step: plain TRPO.
    NO_COST_GRADIENT = "no_cost_gradient"
    # c < 0 and the safe half-space contains the whole trust-region ellipsoid (c^2/s > 2 delta): plain TRPO.
    TRUST_REGION_FEASIBLE = "trust_region_feasible"
    # c <= 0, the safe boundary cuts the ellipsoid, but the TRPO step lands on the safe side: constraint
    # inactive (nu = 0), plain TRPO.
    FEASIBLE_UNCONSTRAINED = "feasible_unconstrained"
    # c <= 0 and the TRPO step would cross the safe boundary: the best point of the ellipsoid's safe cap,
    # on the boundary plane (nu > 0).
    FEASIBLE_CONSTRAINED = "feasible_constrained"
    # c > 0 (the current policy is unsafe) but part of the ellipsoid is safe: the best-reward point of that
    # safe part (Achiam's "feasible recovery").
    RECOVERY_CONSTRAINED = "recovery_constrained"
    # c > 0 and no point of the ellipsoid is safe: step purely down the cost gradient, x = -sqrt(2 delta / s)
    # H^-1 b, ignoring reward (Achiam's "infeasible recovery", his Section 6.3); with a recovery_cost_fraction
    # kappa < 1, the best-reward step whose linearised cost falls by kappa times that step's fall.
    INFEASIBLE_RECOVERY = "infeasible_recovery"

    @property
    def achiam_case(self) -> int:
        return _ACHIAM_CASE[self]

    @property
    def is_trpo_step(self) -> bool:
        """True when the step is the unconstrained TRPO step."""
        return self in (
            CpoCase.NO_COST_GRADIENT,
            CpoCase.TRUST_REGION_FEASIBLE,
            CpoCase.FEASIBLE_UNCONSTRAINED,
        )


_ACHIAM_CASE = {
    CpoCase.NO_COST_GRADIENT: 4,
    CpoCase.TRUST_REGION_FEASIBLE: 3,
    CpoCase.FEASIBLE_UNCONSTRAINED: 2,
    CpoCase.FEASIBLE_CONSTRAINED: 2,
    CpoCase.RECOVERY_CONSTRAINED: 1,
    CpoCase.INFEASIBLE_RECOVERY: 0,
}


class CpoSolution(NamedTuple):
    """step[P]; case; the dual variables lam (trust region) and nu (cost); both NaN for the pure cost step of
    INFEASIBLE_RECOVERY, which is not the solution of the dual above."""

    step: Vector
    case: CpoCase
    lam: float
    nu: float


def cpo_step(
    g: NDArray[np.floating],
    b: NDArray[np.floating],
    c: float,
    hvp_or_matrix: MatVec | NDArray[np.floating],
    delta: float,
    cg_iters: int = 10,
    recovery_cost_fraction: float = 1.0,
) -> CpoSolution:
    """Solve the CPO subproblem above. Shapes: g[P], b[P]; H given as [P, P] (exact solve) or v -> Hv (CG).

    When no point of the trust region is safe, the step is the pure cost step x_c = -sqrt(2 delta / s) H^-1 b
    (recovery_cost_fraction = 1, Achiam's), or, for a fraction kappa in (0, 1), the solution of the program
    above with c replaced by kappa sqrt(2 delta s): the most reward among the steps whose linearised cost falls
    by at least kappa times x_c's fall (case INFEASIBLE_RECOVERY either way).

    The returned step always satisfies 1/2 x^T H x <= delta (an inexact CG solve is scaled back onto it).
    """
    if not delta > 0:
        raise ValueError(f"delta must be > 0, got {delta}")
    if not 0 < recovery_cost_fraction <= 1:
        raise ValueError(f"recovery_cost_fraction must be in (0, 1], got {recovery_cost_fraction}")
    g64: Vector = np.asarray(g, dtype=np.float64)
    b64: Vector = np.asarray(b, dtype=np.float64)
    c = float(c)
    matvec, solve = as_solver(hvp_or_matrix, cg_iters)
    v = solve(g64)  # H^-1 g
    q = max(float(g64 @ v), EPS)
    lam_trpo = np.sqrt(q / (2 * delta))

    def trpo(case: CpoCase) -> CpoSolution:
        return CpoSolution(_into_trust_region(v / lam_trpo, matvec, delta), case, float(lam_trpo), 0.0)

    # A flat cost surrogate gives no direction to act on, whatever c is (Achiam's code does the same).
    if float(b64 @ b64) <= ZERO_COST_GRADIENT:
        return trpo(CpoCase.NO_COST_GRADIENT)
    w = solve(b64)  # H^-1 b
    r = float(g64 @ w)
    s = max(float(b64 @ w), EPS)
    a_coef = max(q - r**2 / s, 0.0)  # A >= 0 by Cauchy-Schwarz in the H^-1 inner product
    b_coef = 2 * delta - c**2 / s  # B > 0 iff the boundary plane c + b^T x = 0 cuts the ellipsoid

    infeasible = False
    if b_coef < 0:
        if c < 0:
            return trpo(CpoCase.TRUST_REGION_FEASIBLE)
        if recovery_cost_fraction == 1.0:
            step = -np.sqrt(2 * delta / s) * w
            return CpoSolution(_into_trust_region(step, matvec, delta), CpoCase.INFEASIBLE_RECOVERY, np.nan, np.nan)
        # Ask for kappa of the largest fall within the trust region: the plane now cuts the ellipsoid, and the
        # dual below gives the best reward on its safe side.
        infeasible = True
        c = recovery_cost_fraction * np.sqrt(2 * delta * s)
        b_coef = 2 * delta * (1 - recovery_cost_fraction**2)

    # The dual is concave and piecewise in lam: on region (a) = {lam c + r > 0} nu > 0 and
    #   L_a(lam) = -1/2 (A / lam + B lam) + r c / s,
    # on region (b) = {lam c + r <= 0} nu = 0 and L_b(lam) = -1/2 (q / lam + 2 delta lam).
    # Each piece's unconstrained maximiser is projected onto its region; the better one wins.
    def dual_a(lam: float) -> float:
        return -0.5 * (a_coef / lam + b_coef * lam) + r * c / s

    def dual_b(lam: float) -> float:
        return -0.5 * (q / lam + 2 * delta * lam)

    lam_a = max(np.sqrt(a_coef / max(b_coef, EPS)), EPS)
    lam_b = lam_trpo
    lam_mid = -r / c if c != 0 else -np.inf
    if lam_mid > 0:
        if c < 0:  # (a) = [0, lam_mid), (b) = [lam_mid, inf)
            lam_a, lam_b = min(lam_a, lam_mid), max(lam_b, lam_mid)
        else:  # (a) = (lam_mid, inf), (b) = [0, lam_mid]
            lam_a, lam_b = max(lam_a, lam_mid), min(lam_b, lam_mid)
        lam = lam_a if dual_a(lam_a) >= dual_b(lam_b) else lam_b
    else:
        # lam c + r has one sign for every lam > 0: only one region exists.
        lam = lam_a if (c > 0 or (c == 0 and r > 0)) else lam_b
    nu = max(0.0, (lam * c + r) / s)
    step = (v - nu * w) / lam
    if infeasible:
        case = CpoCase.INFEASIBLE_RECOVERY
    elif c <= 0:
        case = CpoCase.FEASIBLE_CONSTRAINED if nu > 0 else CpoCase.FEASIBLE_UNCONSTRAINED
    else:
        case = CpoCase.RECOVERY_CONSTRAINED
    return CpoSolution(_into_trust_region(step, matvec, delta), case, float(lam), float(nu))


def _into_trust_region(step: Vector, matvec: MatVec, delta: float) -> Vector:
    """Scale step down onto 1/2 x^T H x = delta if it lies outside (it never grows a step)."""
    quad = 0.5 * float(step @ matvec(step))
    if quad > delta:
        return step * np.sqrt(delta / quad)
    return step
