"""cpo_step against an independent solution of the same convex program by scipy (SLSQP), one test per case."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from learner.cpo import CpoCase, cpo_step

DELTA = 0.01


def _problem(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    h = a @ a.T + 0.5 * np.eye(n)  # SPD
    return h, rng.normal(size=n), rng.normal(size=n)


def _oracle(g, b, c, h, delta):
    """argmax g^T x s.t. 1/2 x^T H x <= delta, c + b^T x <= 0; if that is empty, argmin b^T x in the
    trust region."""
    trust = {"type": "ineq", "fun": lambda x: delta - 0.5 * x @ h @ x, "jac": lambda x: -h @ x}
    cost = {"type": "ineq", "fun": lambda x: -(c + b @ x), "jac": lambda x: -b}
    s = b @ np.linalg.solve(h, b)
    feasible = c <= 0 or c**2 / s <= 2 * delta
    if feasible:
        res = minimize(
            lambda x: -g @ x,
            np.zeros_like(g),
            jac=lambda x: -g,
            constraints=[trust, cost],
            method="SLSQP",
            options={"ftol": 1e-13, "maxiter": 1000},
        )
    else:
        res = minimize(
            lambda x: b @ x,
            np.zeros_like(g),
            jac=lambda x: b,
            constraints=[trust],
            method="SLSQP",
            options={"ftol": 1e-13, "maxiter": 1000},
        )
    # SLSQP may stop with "positive directional derivative" once it cannot improve at double precision;
    # that point is still the optimum as long as it is feasible, which is what we check.
    assert res.success or res.status == 8, res.message
    assert 0.5 * res.x @ h @ res.x <= delta * (1 + 1e-6)
    return res.x


def _check(g, b, c, h, expected_case):
    sol = cpo_step(g, b, c, h, DELTA)
    x = sol.step
    assert sol.case is expected_case
    assert 0.5 * x @ h @ x <= DELTA * (1 + 1e-6)
    x_ref = _oracle(g, b, c, h, DELTA)
    scale = np.sqrt(2 * DELTA / np.min(np.linalg.eigvalsh(h)))  # the largest possible |x|
    np.testing.assert_allclose(x, x_ref, atol=1e-5 * scale)
    return sol


def test_no_cost_gradient_is_the_trpo_step():
    h, g, _ = _problem(3, 0)
    sol = _check(g, np.zeros(3), -0.1, h, CpoCase.NO_COST_GRADIENT)
    assert sol.nu == 0.0


def test_whole_trust_region_feasible_is_the_trpo_step():
    h, g, b = _problem(4, 1)
    s = b @ np.linalg.solve(h, b)
    c = -10 * np.sqrt(2 * DELTA * s)  # the safe plane is 10 trust-region radii away
    sol = _check(g, b, c, h, CpoCase.TRUST_REGION_FEASIBLE)
    assert sol.case.achiam_case == 3


def test_feasible_with_inactive_constraint():
    h, g, noise = _problem(3, 2)
    b = -g + 0.1 * noise  # the reward direction lowers cost: the TRPO step stays safe
    s = b @ np.linalg.solve(h, b)
    c = -0.5 * np.sqrt(2 * DELTA * s)  # the plane cuts the ellipsoid
    sol = _check(g, b, c, h, CpoCase.FEASIBLE_UNCONSTRAINED)
    assert sol.nu == 0.0 and sol.case.achiam_case == 2


def test_feasible_with_active_constraint_lands_on_the_plane():
    h, g, noise = _problem(5, 3)
    b = g + 0.5 * noise  # the reward direction raises cost
    s = b @ np.linalg.solve(h, b)
    c = -0.3 * np.sqrt(2 * DELTA * s)
    sol = _check(g, b, c, h, CpoCase.FEASIBLE_CONSTRAINED)
    assert sol.nu > 0 and sol.lam > 0
    assert c + b @ sol.step == pytest.approx(0.0, abs=1e-9)


def test_recovery_into_the_safe_part_of_the_trust_region():
    h, g, b = _problem(4, 4)
    s = b @ np.linalg.solve(h, b)
    c = 0.5 * np.sqrt(2 * DELTA * s)  # currently unsafe, but the plane cuts the ellipsoid
    sol = _check(g, b, c, h, CpoCase.RECOVERY_CONSTRAINED)
    assert c + b @ sol.step <= 1e-9 and sol.case.achiam_case == 1


def test_infeasible_recovery_steps_straight_down_the_cost():
    h, g, b = _problem(2, 5)
    s = b @ np.linalg.solve(h, b)
    c = 3 * np.sqrt(2 * DELTA * s)  # no point of the ellipsoid is safe
    sol = _check(g, b, c, h, CpoCase.INFEASIBLE_RECOVERY)
    np.testing.assert_allclose(sol.step, -np.sqrt(2 * DELTA / s) * np.linalg.solve(h, b), rtol=1e-12)
    assert np.isnan(sol.lam) and np.isnan(sol.nu)


def test_conjugate_gradient_products_match_the_explicit_matrix():
    h, g, b = _problem(5, 6)
    c = -0.05
    exact = cpo_step(g, b, c, h, DELTA)
    via_cg = cpo_step(g, b, c, lambda v: h @ v, DELTA, cg_iters=20)
    assert via_cg.case is exact.case
    np.testing.assert_allclose(via_cg.step, exact.step, rtol=1e-6, atol=1e-9)


def test_bad_delta_is_refused():
    h, g, b = _problem(2, 7)
    with pytest.raises(ValueError, match="delta"):
        cpo_step(g, b, 0.0, h, 0.0)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 5), seed=st.integers(0, 10_000), c_scale=st.floats(-3.0, 3.0))
def test_random_problems_match_scipy(n, seed, c_scale):
    """Whatever the case, the step is the program's optimum (or the recovery step) inside the trust region."""
    h, g, b = _problem(n, seed)
    s = b @ np.linalg.solve(h, b)
    c = c_scale * np.sqrt(2 * DELTA * s)
    if abs(abs(c_scale) - 1.0) < 1e-3:  # tangent plane: both SLSQP and the dual are ill-conditioned there
        return
    sol = cpo_step(g, b, c, h, DELTA)
    x = sol.step
    assert 0.5 * x @ h @ x <= DELTA * (1 + 1e-6)
    x_ref = _oracle(g, b, c, h, DELTA)
    scale = np.sqrt(2 * DELTA / np.min(np.linalg.eigvalsh(h)))
    if sol.case is CpoCase.INFEASIBLE_RECOVERY:
        assert b @ x == pytest.approx(b @ x_ref, rel=1e-6)
    else:
        assert c + b @ x <= 1e-7 * scale * np.linalg.norm(b)
        assert g @ x >= g @ x_ref - 1e-6 * scale * np.linalg.norm(g)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(2, 5), seed=st.integers(0, 10_000), kappa=st.floats(0.05, 0.95), over=st.floats(1.05, 5.0))
def test_a_partial_recovery_is_the_best_reward_step_that_falls_by_kappa_of_the_pure_one(n, seed, kappa, over):
    """Infeasible (c above the largest fall): the step solves max g^T x in the trust region with
    b^T x <= -kappa sqrt(2 delta s), by SLSQP as the oracle."""
    h, g, b = _problem(n, seed)
    s = b @ np.linalg.solve(h, b)
    c = over * np.sqrt(2 * DELTA * s)
    sol = cpo_step(g, b, c, h, DELTA, recovery_cost_fraction=kappa)
    assert sol.case is CpoCase.INFEASIBLE_RECOVERY
    x_ref = _oracle(g, b, kappa * np.sqrt(2 * DELTA * s), h, DELTA)
    scale = np.sqrt(2 * DELTA / np.min(np.linalg.eigvalsh(h)))
    np.testing.assert_allclose(sol.step, x_ref, atol=1e-5 * scale)
    assert b @ sol.step <= -kappa * np.sqrt(2 * DELTA * s) * (1 - 1e-9)
