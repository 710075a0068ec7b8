"""The QP shield on synthetic affine maps: feasibility, exactness against the enumeration oracle, recovery, failure."""

import numpy as np
import pytest
from hypothesis import given, settings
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
    solve_enumerate,
)
from shield.telemetry import ShieldTelemetry

TIGHT = ShieldConfig(enabled=True, osqp_eps=1e-9)


def instance(seed: int) -> tuple[AffineMap, Polytope, CylinderGeometry, np.ndarray]:
    """A random cylinder and an affine map under which some action in the box commands a point on its axis."""
    rng = np.random.default_rng(seed)
    x_h = rng.uniform(-0.2, 0.2, 3)
    x_b = x_h + rng.normal(size=3) * rng.uniform(0.1, 0.3)
    geometry = CylinderGeometry(x_h, x_b, rng.uniform(0.03, 0.1), -0.1, 1.1)
    poly = inscribed_prism(geometry, 16, 0.005)
    # Like the relocate map: axis-aligned slides with different ranges, slightly skewed.
    M = np.diag(rng.uniform(0.2, 1.0, 3)) @ np.eye(3)[rng.permutation(3)] + rng.normal(
        scale=0.01, size=(3, 3)
    )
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
    if np.any(np.abs(a0) > 1):
        return  # the axis point is outside the action box for this draw
    res = Shield(TIGHT).project(a0, amap, poly, palm=mid(g), hold=np.zeros(3))
    assert res.status is ShieldStatus.INACTIVE
    assert np.array_equal(res.action, a0) and res.correction == 0.0 and res.solve_us == 0.0


@pytest.mark.parametrize(("solver", "atol"), [("qpsolvers", 1e-3), ("closed_form", 1e-6)])
def test_other_solvers_match_osqp(solver: str, atol: float) -> None:
    """qpsolvers runs its backend at default tolerances (~1e-4): a looser check than the exact oracle."""
    for seed in range(15):
        amap, poly, g, a0 = instance(seed)
        ref = Shield(TIGHT).project(a0, amap, poly, mid(g), np.zeros(3))
        other = Shield(ShieldConfig(enabled=True, solver=solver)).project(a0, amap, poly, mid(g), np.zeros(3))
        assert other.status is ref.status
        assert np.allclose(other.action, ref.action, atol=atol)


def test_recovery_minimises_worst_violation() -> None:
    """The commanded set is out of reach (p0 moved 0.5 m off the axis): slack, RECOVERING, and the exact soft optimum."""
    amap, poly, g, a0 = instance(3)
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
    amap, poly, g, _ = instance(5)
    a0 = np.linalg.solve(amap.M, g.x_h + 0.5 * (g.x_b - g.x_h) - amap.p0) + np.array([0.6, 0.0, 0.0])
    a0 = np.clip(a0, -1, 1)
    palm = g.x_h + 0.5 * (g.x_b - g.x_h) + np.array([0.3, 0.3, 0.3])
    res = Shield(TIGHT).project(a0, amap, poly, palm, np.zeros(3))
    if res.status is not ShieldStatus.INACTIVE:
        assert res.status is ShieldStatus.RECOVERING
        assert poly.violation(amap(res.action)) <= 1e-6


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


def test_nonfinite_input_gives_hold() -> None:
    amap, poly, g, _ = instance(2)
    hold = np.array([0.0, -1.0, 0.3])
    res = Shield(TIGHT).project(np.array([np.nan, 0.0, 0.0]), amap, poly, mid(g), hold)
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
    assert sum(m[f"shield/status_{s.value}"] for s in ShieldStatus) == 10
    assert 0 <= m["shield/intervention_rate"] <= 1
    assert m["shield/solve_us_p50"] <= m["shield/solve_us_p99"] <= m["shield/solve_us_max"]
