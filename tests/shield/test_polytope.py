"""The inscribed prism: its points are inside the true cylinder of Eq. 1, its facets where they should be."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.geometry import CylinderGeometry, cylinder_coordinates
from shield.polytope import inscribed_prism


def random_geometry(rng: np.random.Generator, axial: str = "normalized") -> CylinderGeometry:
    """Axis length 0.1-0.4 m: long enough that the largest margin the tests use (0.3 · 0.15 m) leaves axial
    room (the normalized span is 1.2 lengths; a shorter axis is refused by `inscribed_prism`, as it should)."""
    x_h = rng.uniform(-0.3, 0.3, 3)
    direction = rng.normal(size=3)
    x_b = x_h + direction / np.linalg.norm(direction) * rng.uniform(0.1, 0.4)
    return CylinderGeometry(x_h, x_b, rng.uniform(0.02, 0.15), -0.1, 1.1, axial)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sides=st.integers(3, 32), axial=st.sampled_from(["normalized", "metres"]))
def test_points_inside_prism_are_inside_cylinder(seed: int, sides: int, axial: str) -> None:
    rng = np.random.default_rng(seed)
    g = random_geometry(rng, axial)
    margin = 0.3 * g.radius * rng.uniform()
    poly = inscribed_prism(g, sides, margin)
    # Sample a box around the cylinder and keep the points the prism accepts.
    lo = np.minimum(g.x_h, g.x_b) - 2 * g.radius - 0.5
    hi = np.maximum(g.x_h, g.x_b) + 2 * g.radius + 0.5
    x = rng.uniform(lo, hi, size=(20000, 3))
    inside = x[poly.contains(x)]
    d, t = cylinder_coordinates(inside, g.x_h, g.x_b, axial)
    assert np.all(d <= g.radius - margin + 1e-12)
    scale = np.linalg.norm(g.x_b - g.x_h) if axial == "normalized" else 1.0
    assert np.all(t >= g.t_min + margin / scale - 1e-12)
    assert np.all(t <= g.t_max - margin / scale + 1e-12)


def _around_axis(g: CylinderGeometry, rng: np.random.Generator, dist: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points at distance `dist` from the axis, at random angles, and at axial coordinate `t` (Eq. 1's units),
    built from the geometry alone (not from the polytope's A, b)."""
    axis = g.x_b - g.x_h
    u = axis / np.linalg.norm(axis)
    scale = np.linalg.norm(axis) if g.axial == "normalized" else 1.0
    radial = rng.normal(size=(len(dist), 3))
    radial -= np.outer(radial @ u, u)
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    return g.x_h + np.outer(t * scale, u) + dist[:, None] * radial


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sides=st.integers(3, 32), axial=st.sampled_from(["normalized", "metres"]))
def test_points_near_the_faces_are_classified_both_ways(seed: int, sides: int, axial: str) -> None:
    """Completeness and soundness in a thin shell around the prism, whatever its rotation about the axis: a point
    within the N-gon's inscribed circle (radius (r − m)·cos(pi/N)) and inside the shrunk axial bounds is in; a
    point beyond the circumscribed circle (r − m), or past an axial bound, is out. Half the points lie just
    inside those bounds and half just outside, so a `contains` that always says no (or yes) fails."""
    rng = np.random.default_rng(seed)
    g = random_geometry(rng, axial)
    margin = 0.3 * g.radius * rng.uniform()
    poly = inscribed_prism(g, sides, margin)
    rho = g.radius - margin
    apothem = rho * math.cos(math.pi / sides)
    scale = np.linalg.norm(g.x_b - g.x_h) if axial == "normalized" else 1.0
    lo, hi = g.t_min + margin / scale, g.t_max - margin / scale
    n, eps = 500, 1e-6
    t_in = rng.uniform(lo + eps, hi - eps, n)
    inside = _around_axis(g, rng, apothem * rng.uniform(1 - 1e-3, 1 - eps, n), t_in)  # just inside the sides
    assert np.all(poly.contains(inside))
    # On an end plane itself: in (the bound is <=), up to round-off.
    on_end = _around_axis(g, rng, apothem * rng.uniform(0, 0.99, n), np.where(rng.uniform(size=n) < 0.5, lo, hi))
    assert np.all(poly.contains(on_end, tol=1e-12))
    outside_radially = _around_axis(g, rng, rho * rng.uniform(1 + eps, 1 + 1e-3, n), t_in)
    assert not np.any(poly.contains(outside_radially))
    past = np.where(rng.uniform(size=n) < 0.5, lo - rng.uniform(eps, 1e-3, n), hi + rng.uniform(eps, 1e-3, n))
    outside_axially = _around_axis(g, rng, apothem * rng.uniform(0, 0.99, n), past)
    assert not np.any(poly.contains(outside_axially))


def test_vertices_on_shrunk_circle_and_axis_points_inside() -> None:
    # Axis along +z from the origin, r = 0.05, margin 0.01: vertices at radius 0.04, apothem 0.04·cos(pi/8).
    g = CylinderGeometry(np.zeros(3), np.array([0.0, 0.0, 0.2]), 0.05, -0.1, 1.1)
    poly = inscribed_prism(g, 8, 0.01)
    assert np.allclose(poly.b[:8], 0.04 * math.cos(math.pi / 8))
    # End planes: t in [-0.1, 1.1] of a 0.2 m axis is z in [-0.02, 0.22]; shrunk by 0.01: [-0.01, 0.21].
    assert np.isclose(poly.b[8], 0.21) and np.isclose(poly.b[9], 0.01)
    assert poly.contains(np.array([0.0, 0.0, 0.1]))
    assert not poly.contains(np.array([0.0, 0.0, 0.215]))
    # A vertex of the octagon (angle 0: between facets at ±pi/8) at radius 0.04 is on the boundary.
    assert abs(poly.violation(np.array([0.04, 0.0, 0.1]))) < 1e-12
    assert not poly.contains(np.array([0.0401, 0.0, 0.1]))


def test_margin_too_large_is_rejected() -> None:
    g = CylinderGeometry(np.zeros(3), np.array([0.0, 0.0, 0.2]), 0.05, -0.1, 1.1)
    try:
        inscribed_prism(g, 16, 0.05)
    except ValueError as e:
        assert "margin" in str(e)
    else:
        raise AssertionError("margin >= radius must raise")
