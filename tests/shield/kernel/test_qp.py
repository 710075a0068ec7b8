"""The compiled QP (shield/kernel/qp.py) against the Python reference and the enumeration oracle."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.kernel import qp
from shield.projection import active_set_qp as reference_qp
from shield.projection import enumerate_qp
from shield.status import ShieldStatus


def _project(a0, p0, M, A, b, palm):  # type: ignore[no-untyped-def]
    """`qp.project` with unit weights, k_hard 0, soft 30, slack 100 / 1, inside_tol 1e-9."""
    nd = len(a0)
    work = qp.qp_work(len(A) * (len(p0) // 3) + 2 * nd + 1, nd + 1)
    return qp.project(a0, p0, M, A, b, palm, np.ones(nd), 0, 30.0, 100.0, 1.0, 1e-9, work)


def test_nonfinite_map_gives_fallback() -> None:
    """A non-finite prediction reaches `project` as FALLBACK (the wrapper then holds the palm), never NaN."""
    out, code = _project(np.zeros(3), np.array([np.nan, 0.0, 0.0]), np.eye(3), np.array([[1.0, 0.0, 0.0]]),
                         np.ones(1), np.zeros(3))  # fmt: skip
    assert code == ShieldStatus.FALLBACK and np.all(np.isfinite(out))


def test_project_by_hand() -> None:
    """One horizon, the half-space x <= 0.1 and the identity map from the origin: a0 = (0.5, 0.2, 0) projects
    to (0.1, 0.2, 0), PROJECTED (the palm, at the origin, is inside); a0 = (0.05, 0, 0) is inside: INACTIVE."""
    A, b, p0 = np.array([[1.0, 0.0, 0.0]]), np.array([0.1]), np.zeros(3)
    out, code = _project(np.array([0.5, 0.2, 0.0]), p0, np.eye(3), A, b, np.zeros(3))
    assert code == ShieldStatus.PROJECTED
    np.testing.assert_allclose(out, [0.1, 0.2, 0.0], atol=1e-12)
    out, code = _project(np.array([0.05, 0.0, 0.0]), p0, np.eye(3), A, b, np.zeros(3))
    assert code == ShieldStatus.INACTIVE and np.array_equal(out, [0.05, 0.0, 0.0])
    _, code = _project(np.array([0.5, 0.2, 0.0]), p0, np.eye(3), A, b, np.array([0.2, 0.0, 0.0]))
    assert code == ShieldStatus.RECOVERING  # the same step with the palm already outside


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 8), m=st.integers(1, 30))
def test_active_set_qp_matches_reference(seed: int, n: int, m: int) -> None:
    """The compiled dual active-set method against the Python one and the enumeration oracle (n <= 3): same
    optimum to 1e-8, same infeasibility verdict."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(0.5, 4.0, n)
    q = rng.normal(size=n) * 3
    G = rng.normal(size=(m, n))
    h = rng.normal(size=m)
    if seed % 3:  # mostly feasible: a known interior point
        h = G @ rng.normal(size=n) * 0.3 + np.abs(h)
    x, code = qp.active_set_qp(P, q, G, h)
    ref = reference_qp(P, q, G, h)
    if ref is None:
        assert code == qp.INFEASIBLE
        return
    assert code == qp.OPTIMAL
    assert np.allclose(x, ref, atol=1e-8)
    if n <= 3:
        oracle = enumerate_qp(P, q, G, h)
        assert oracle is not None and np.allclose(x, oracle, atol=1e-7)
    assert np.all(G @ x <= h + 1e-9 * max(1.0, math.sqrt(float(q @ q))))


@pytest.mark.parametrize(
    ("case", "p0", "M"),
    [
        ("near_singular", np.array([0.0, 0.0, 0.5]), np.outer([1.0, 2.0, -1.0], [1.0, 2.0, -1.0]) + 1e-12 * np.eye(3)),
        ("huge_offset", np.array([1e8, -1e8, 1e8]), np.eye(3)),
        ("tiny_scale", np.array([0.0, 0.0, 5.0]), 1e-150 * np.eye(3)),
    ],
)
def test_compiled_project_is_finite_on_finite_extremes(case, p0, M) -> None:  # type: ignore[no-untyped-def]
    """Finite extremes, not NaN: a near-singular map, an offset of 1e8 m, a map that barely moves the point.
    The compiled projection returns finite actions inside the box (or FALLBACK, which the wrapper holds)."""
    A = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    b = np.array([0.1, 0.1, 0.1])
    out, code = qp.project(np.full(3, 0.9), p0, M, A, b, -np.ones(3), np.ones(3), 0, 30.0, 100.0, 1.0, 1e-9,
                           qp.qp_work(3 + 2 * 3 + 1, 3 + 1))  # fmt: skip
    assert np.all(np.isfinite(out)), (case, code)
    if code != ShieldStatus.FALLBACK:
        assert np.all(np.abs(out[:3]) <= 1 + 1e-9)
