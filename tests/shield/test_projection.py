"""The QP shield on synthetic affine maps: feasibility, exactness against the oracles, recovery, failure."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from shield.action_map import AffineMap
from shield.config import ShieldConfig
from shield.geometry import CylinderGeometry, cylinder_coordinates
from shield.polytope import Polytope, inscribed_prism
from shield.projection import (
    EnumerateSolver,
    OsqpSolver,
    Shield,
    ShieldStatus,
    build_qp,
    solve_active_set,
    solve_enumerate,
)
from shield.telemetry import ShieldTelemetry

TIGHT = ShieldConfig(enabled=True, solver="osqp", osqp_eps=1e-9, predict="steady_state", joints="translation")
TIGHT_ARM = ShieldConfig(
    enabled=True, solver="osqp", osqp_eps=1e-9, joints="arm", predict="steady_state", hinge_weights=(2.0, 1.0, 0.5)
)


def instance(seed: int) -> tuple[AffineMap, Polytope, CylinderGeometry, np.ndarray]:
    """A random cylinder and an affine map under which some action in the box commands a point on its axis."""
    rng = np.random.default_rng(seed)
    x_h = rng.uniform(-0.2, 0.2, 3)
    x_b = x_h + rng.normal(size=3) * rng.uniform(0.1, 0.3)
    geometry = CylinderGeometry(x_h, x_b, rng.uniform(0.03, 0.1), -0.1, 1.1)
    poly = inscribed_prism(geometry, 16, 0.005)
    # Like the relocate map: axis-aligned slides with different ranges, slightly skewed.
    M = np.diag(rng.uniform(0.2, 1.0, 3)) @ np.eye(3)[rng.permutation(3)] + rng.normal(scale=0.01, size=(3, 3))
    a_star = rng.uniform(-0.5, 0.5, 3)
    p0 = x_h + rng.uniform(0.1, 0.9) * (x_b - x_h) - M @ a_star
    amap = AffineMap(p0=p0, M=M, lo=-np.ones(3), hi=np.ones(3))
    return amap, poly, geometry, rng.uniform(-1, 1, 3)


seeds = st.integers(0, 2**32 - 1)


def mid(g: CylinderGeometry) -> np.ndarray:
    """The middle of the axis: a palm position well inside the polyhedron."""
    return (g.x_h + g.x_b) / 2


@settings(max_examples=60, deadline=None)
@given(seed=seeds)
def test_projection_feasible_exact_idempotent_and_satisfies_eq1(seed: int) -> None:
    amap, poly, g, a0 = instance(seed)
    shield = Shield(TIGHT)
    res = shield.project(a0, amap, poly, palm=mid(g), hold=np.zeros(3))
    assert res.status in (ShieldStatus.INACTIVE, ShieldStatus.PROJECTED)
    a = res.action
    assert np.all(a >= -1 - 1e-9) and np.all(a <= 1 + 1e-9)
    assert poly.violation(amap(a)) <= 1e-6
    # Independent check with Eq. 1 itself (not the polyhedron): d <= r, t_min <= t <= t_max.
    d, t = cylinder_coordinates(amap(a), g.x_h, g.x_b)
    assert d <= g.radius + 1e-6 and g.t_min - 1e-6 <= t <= g.t_max + 1e-6
    # OSQP agrees with the exact active-set enumeration.
    exact = solve_enumerate(build_qp(a0, shield.weights, amap, poly, slack=False))
    assert exact is not None
    assert np.allclose(a, exact[:3], atol=1e-6)
    # Idempotent: projecting the projection changes nothing.
    again = shield.project(a, amap, poly, palm=mid(g), hold=np.zeros(3))
    assert np.allclose(again.action, a, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(seed=seeds)
def test_action_already_inside_is_unchanged(seed: int) -> None:
    amap, poly, g, _ = instance(seed)
    rng = np.random.default_rng(seed + 1)
    a0 = np.linalg.solve(amap.M, g.x_h + rng.uniform(0.2, 0.8) * (g.x_b - g.x_h) - amap.p0)
    assume(np.all(np.abs(a0) <= 1))  # the axis point is inside the action box for this draw
    res = Shield(TIGHT).project(a0, amap, poly, palm=mid(g), hold=np.zeros(3))
    assert res.status is ShieldStatus.INACTIVE
    assert np.array_equal(res.action, a0) and res.correction == 0.0 and res.solve_us == 0.0


@pytest.mark.parametrize(("solver", "atol"), [("qpsolvers", 1e-3), ("closed_form", 1e-6), ("enumerate", 1e-6)])
def test_other_solvers_match_osqp(solver: str, atol: float) -> None:
    """qpsolvers is checked looser (1e-3) than the exact solvers: its backend runs at its own tolerances."""
    for seed in range(15):
        amap, poly, g, a0 = instance(seed)
        ref = Shield(TIGHT).project(a0, amap, poly, mid(g), np.zeros(3))
        config = ShieldConfig(enabled=True, solver=solver, predict="steady_state", joints="translation")
        other = Shield(config).project(a0, amap, poly, mid(g), np.zeros(3))
        assert other.status is ref.status
        assert np.allclose(other.action, ref.action, atol=atol)


@settings(max_examples=80, deadline=None)
@given(seed=seeds, far=st.booleans(), w=st.tuples(*[st.floats(0.2, 5.0)] * 3))
def test_active_set_matches_enumeration(seed: int, far: bool, w: tuple[float, float, float]) -> None:
    """The dual active-set method ("closed_form") against the brute-force oracle: hard, soft, any weights."""
    amap, poly, _, a0 = instance(seed)
    if far:  # out of reach: the hard QP is infeasible, the soft one recovers
        amap = AffineMap(p0=amap.p0 + 0.4, M=amap.M, lo=amap.lo, hi=amap.hi)
    for slack in (False, True):
        qp = build_qp(np.clip(1.5 * a0, -1, 1), np.asarray(w), amap, poly, slack=slack)
        exact, fast = solve_enumerate(qp), solve_active_set(qp)
        assert (exact is None) == (fast is None)
        if exact is not None and fast is not None:
            assert np.allclose(fast, exact, atol=1e-8)


def test_recovery_minimises_worst_violation() -> None:
    """Commanded set out of reach (p0 0.5 m off the axis): slack, RECOVERING, and the exact soft optimum."""
    amap, poly, _, a0 = instance(3)
    far = AffineMap(p0=amap.p0 + 0.5 * np.array([1.0, -1.0, 0.5]), M=amap.M, lo=amap.lo, hi=amap.hi)
    palm = far(a0)  # the palm is outside too
    assert poly.violation(palm) > 0
    shield = Shield(TIGHT)
    res = shield.project(a0, far, poly, palm, np.zeros(3))
    assert res.status is ShieldStatus.RECOVERING
    assert np.all(np.isfinite(res.action)) and np.all(np.abs(res.action) <= 1 + 1e-9)
    assert poly.violation(far(res.action)) < poly.violation(far(a0))
    exact = solve_enumerate(build_qp(a0, shield.weights, far, poly, slack=True))
    assert exact is not None
    assert np.allclose(res.action, exact[:3], atol=1e-5)
    # Nothing in the box does better on the worst violation (a coarse grid as a sanity check).
    grid = np.stack(np.meshgrid(*[np.linspace(-1, 1, 21)] * 3), -1).reshape(-1, 3)
    assert poly.violation(far(res.action)) <= np.min(poly.violation(far(grid))) + 1e-6


def test_palm_outside_but_command_reachable_is_recovering() -> None:
    """The palm is 0.52 m off the axis, the command 0.6 action units off it: the shield projects the command
    into the polyhedron (reachable), and reports RECOVERING because the palm itself is outside."""
    amap, poly, g, _ = instance(5)
    on_axis = np.linalg.solve(amap.M, g.x_h + 0.5 * (g.x_b - g.x_h) - amap.p0)
    a0 = on_axis + np.array([0.6, 0.0, 0.0])
    assert np.all(np.abs(a0) <= 1)  # this draw: the shifted command is still inside the action box
    assert poly.violation(amap(a0)) > 0  # the command leaves the polyhedron: the shield must act
    palm = g.x_h + 0.5 * (g.x_b - g.x_h) + np.array([0.3, 0.3, 0.3])
    assert poly.violation(palm) > 0
    res = Shield(TIGHT).project(a0, amap, poly, palm, np.zeros(3))
    assert res.status is ShieldStatus.RECOVERING
    assert poly.violation(amap(res.action)) <= 1e-6
    assert res.correction > 0


def test_forced_solver_failure_gives_fallback() -> None:
    amap, poly, g, a0 = instance(1)
    a0 = a0 + 5.0  # far outside: a solve is needed
    hold = np.array([0.1, -0.9, 0.2])
    shield = Shield(TIGHT)
    shield.solver = OsqpSolver(poly.A.shape[0], eps=1e-12, max_iter=1)
    res = shield.project(np.clip(a0, -1, 1), amap, poly, mid(g), hold)
    assert res.status is ShieldStatus.FALLBACK and np.array_equal(res.action, hold)

    def boom(qp):  # type: ignore[no-untyped-def]
        raise RuntimeError("solver crashed")

    shield.solver = EnumerateSolver()
    shield.solver.solve = boom  # type: ignore[method-assign]
    res = shield.project(np.clip(a0, -1, 1), amap, poly, mid(g), hold)
    assert res.status is ShieldStatus.FALLBACK and np.array_equal(res.action, hold)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_nonfinite_input_gives_hold() -> None:
    amap, poly, g, _ = instance(2)
    hold = np.array([0.0, -1.0, 0.3])
    res = Shield(TIGHT).project(np.array([np.nan, 0.0, 0.0]), amap, poly, mid(g), hold)
    assert res.status is ShieldStatus.FALLBACK and np.array_equal(res.action, hold)
    res = Shield(TIGHT).project(np.array([np.nan, 0.0, 0.0]), amap, poly, mid(g), lambda: hold)  # lazy hold
    assert res.status is ShieldStatus.FALLBACK and np.array_equal(res.action, hold)
    assert np.isfinite(res.correction)
    bad_map = AffineMap(p0=np.full(3, np.inf), M=amap.M, lo=amap.lo, hi=amap.hi)
    res = Shield(TIGHT).project(np.zeros(3), bad_map, poly, mid(g), hold)
    assert res.status is ShieldStatus.FALLBACK


def test_telemetry_merge_and_metrics() -> None:
    amap, poly, g, _ = instance(4)
    shield = Shield(TIGHT)
    a, b = ShieldTelemetry(), ShieldTelemetry()
    for seed in range(10):
        (a if seed % 2 else b).record(
            shield.project(np.random.default_rng(seed).uniform(-1, 1, 3), amap, poly, mid(g), np.zeros(3))
        )
    m = a.merge(b).metrics()
    assert m["shield/steps"] == 10
    assert sum(m[f"shield/status_{s.label}"] for s in ShieldStatus) == 10
    assert 0 <= m["shield/intervention_rate"] <= 1
    assert m["shield/solve_us_p50"] <= m["shield/solve_us_p99"] <= m["shield/solve_us_max"]


# -- the 6-variable shield (joints="arm": translation + arm hinges)
# ---------------------------------------------
def arm_instance(seed: int) -> tuple[AffineMap, Polytope, CylinderGeometry, np.ndarray]:
    """`instance` plus three hinge columns (~0.1-0.5 m per unit action), hinge box like relocate's ±0.4."""
    amap, poly, g, a0 = instance(seed)
    rng = np.random.default_rng(seed + 7)
    M_h = rng.normal(size=(3, 3)) * rng.uniform(0.1, 0.5)
    a_h = rng.uniform(-0.3, 0.3, 3)
    lo, hi = np.r_[amap.lo, -0.4, -0.4, -0.4], np.r_[amap.hi, 0.4, 0.4, 0.4]
    arm = AffineMap(p0=amap.p0 - M_h @ a_h, M=np.hstack([amap.M, M_h]), lo=lo, hi=hi)
    return arm, poly, g, np.r_[a0, rng.uniform(-1, 1, 3)]


def slsqp(a0: np.ndarray, w: np.ndarray, amap: AffineMap, poly: Polytope) -> np.ndarray:
    """An independent solution of the hard 6-D QP: scipy's SLSQP from the box centre, tight tolerance."""
    from scipy.optimize import minimize

    res = minimize(
        lambda a: float((a - a0) @ (w * (a - a0))),
        (amap.lo + amap.hi) / 2,
        jac=lambda a: 2 * w * (a - a0),
        bounds=list(zip(amap.lo, amap.hi, strict=True)),
        constraints=[{"type": "ineq", "fun": lambda a: poly.b - poly.A @ amap(a), "jac": lambda a: -poly.A @ amap.M}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert res.success, res.message
    return np.asarray(res.x)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, solver=st.sampled_from(["osqp", "closed_form"]))
def test_arm_projection_feasible_and_matches_slsqp(seed: int, solver: str) -> None:
    amap, poly, g, a0 = arm_instance(seed)
    shield = Shield(TIGHT_ARM.model_copy(update={"solver": solver}))
    assert shield.n == 6 and shield.weights.shape == (6,)
    res = shield.project(a0, amap, poly, palm=mid(g), hold=np.zeros(6))
    assert res.status in (ShieldStatus.INACTIVE, ShieldStatus.PROJECTED)
    a = res.action
    assert a.shape == (6,)
    inside_box = np.clip(a, amap.lo, amap.hi)
    assert poly.violation(amap(inside_box)) <= 1e-6
    # Components the shield changed are inside the box; unchanged ones may be the policy's saturated values.
    changed = a != a0
    assert np.all(a[changed] >= amap.lo[changed] - 1e-9) and np.all(a[changed] <= amap.hi[changed] + 1e-9)
    if res.status is ShieldStatus.PROJECTED:
        a0c = np.clip(a0, amap.lo, amap.hi)
        ref = slsqp(a0c, shield.weights, amap, poly)
        assert np.allclose(inside_box, ref, atol=1e-5)


@settings(max_examples=30, deadline=None)
@given(seed=seeds)
def test_arm_action_already_inside_is_unchanged(seed: int) -> None:
    amap, poly, g, _ = arm_instance(seed)
    rng = np.random.default_rng(seed + 3)
    a_h = rng.uniform(-0.4, 0.4, 3)
    target = g.x_h + rng.uniform(0.2, 0.8) * (g.x_b - g.x_h)
    a_t = np.linalg.solve(amap.M[:, :3], target - amap.p0 - amap.M[:, 3:] @ a_h)
    assume(np.all(np.abs(a_t) <= 1))
    a0 = np.r_[a_t, a_h]
    res = Shield(TIGHT_ARM).project(a0, amap, poly, palm=mid(g), hold=np.zeros(6))
    assert res.status is ShieldStatus.INACTIVE and np.array_equal(res.action, a0)


def test_arm_shield_uses_hinges_when_translation_cannot() -> None:
    """With the translation box pinned (lo = hi = 0), only the hinges can bring the point back inside."""
    amap, poly, g, _ = arm_instance(11)
    pinned = AffineMap(p0=amap.p0, M=amap.M, lo=np.r_[np.zeros(3), amap.lo[3:]], hi=np.r_[np.zeros(3), amap.hi[3:]])
    # Put the hinge-reachable set around the axis middle: choose p0 so that a_h = 0.1 commands mid(g).
    p0 = mid(g) - pinned.M[:, 3:] @ np.full(3, 0.1)
    pinned = AffineMap(p0=p0, M=pinned.M, lo=pinned.lo, hi=pinned.hi)
    a0 = np.r_[np.zeros(3), 0.4, -0.4, 0.4]
    assert poly.violation(pinned(a0)) > 0  # this draw commands a point outside: the hinges must move
    res = Shield(TIGHT_ARM).project(a0, pinned, poly, palm=mid(g), hold=np.zeros(6))
    assert res.status is ShieldStatus.PROJECTED
    assert poly.violation(pinned(res.action)) <= 1e-6
    assert np.allclose(res.action[:3], 0.0) and not np.allclose(res.action[3:], a0[3:])


def test_telemetry_worked_by_hand() -> None:
    """Two workers' counts merged: 5 steps, 3 interventions, corrections 0.2, 0.4 and 1.0, solves 10, 30, 50 µs."""
    a, b = ShieldTelemetry(), ShieldTelemetry()
    a.count("projected", 0.2, 10.0)
    a.count("inactive", 0.0, 0.0)
    a.count("recovering", 0.4, 30.0)
    b.count("fallback", 1.0, 50.0)
    b.count("inactive", 0.7, 0.0)  # an inactive step's correction is not an intervention's
    m = a.merge(b).metrics()
    assert m["shield/steps"] == 5
    assert m["shield/intervention_rate"] == pytest.approx(3 / 5)
    assert m["shield/correction_mean"] == pytest.approx((0.2 + 0.4 + 1.0) / 3)
    assert m["shield/correction_max"] == 1.0
    # percentiles of the merged samples [10, 30, 50]: p50 = 30; p99 at rank 0.99 * 2 = 1.98: 30 + 0.98 * 20
    assert m["shield/solve_us_p50"] == 30.0
    assert m["shield/solve_us_p99"] == pytest.approx(49.6)
    assert m["shield/solve_us_max"] == 50.0
    assert (m["shield/status_inactive"], m["shield/status_projected"]) == (2, 1)
    assert (m["shield/status_recovering"], m["shield/status_fallback"]) == (1, 1)
    assert a.steps == 3 and b.steps == 2 and a.solve_us == [10.0, 30.0]  # merge changed neither input


@pytest.mark.filterwarnings("ignore:divide by zero encountered in det:RuntimeWarning")  # the enumeration's test
@pytest.mark.parametrize("case", ["near_singular", "huge_offset", "huge_action", "tiny_scale", "far_polytope"])
def test_shield_never_returns_nan_on_finite_extremes(case: str) -> None:
    """Finite but extreme inputs (not NaN): the action stays finite, in the box or the hold action, for each
    solver."""
    amap, poly, g, a0 = instance(6)
    hold = np.array([0.2, -0.3, 0.1])
    if case == "near_singular":  # rank 1 up to 1e-12: the commanded set is (almost) a line
        u = np.array([1.0, 2.0, -1.0])
        amap = AffineMap(p0=amap.p0, M=np.outer(u, u) + 1e-12 * np.eye(3), lo=amap.lo, hi=amap.hi)
    elif case == "huge_offset":
        amap = AffineMap(p0=amap.p0 + 1e8, M=amap.M, lo=amap.lo, hi=amap.hi)
    elif case == "huge_action":  # the policy's raw output, unclipped: the shield clips what it decides on
        a0 = np.array([1e150, -1e150, 1e100])
    elif case == "tiny_scale":
        amap = AffineMap(p0=amap.p0, M=1e-150 * amap.M, lo=amap.lo, hi=amap.hi)
    else:
        poly = Polytope(A=poly.A, b=poly.b + 1e12)
    for solver in ("osqp", "closed_form", "enumerate"):
        config = ShieldConfig(enabled=True, solver=solver, predict="steady_state", joints="translation")
        res = Shield(config).project(a0, amap, poly, mid(g), hold)
        assert np.all(np.isfinite(res.action)), (solver, res.status)
        assert np.isfinite(res.correction)
        if res.status is not ShieldStatus.INACTIVE:  # INACTIVE hands back a0 itself, which the env clips
            in_box = np.all(res.action >= -1 - 1e-9) and np.all(res.action <= 1 + 1e-9)
            assert in_box or np.array_equal(res.action, hold)
