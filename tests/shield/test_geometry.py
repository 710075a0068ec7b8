"""Eq. 1 against values worked by hand, and the fast per-point path against the vector formula."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shield.geometry import CylinderGeometry, cylinder_coordinates, step_cost, violation_count

ORIGIN = np.zeros(3)
UP = np.array([0.0, 0.0, 1.0])  # unit axis along z: d is the xy distance, t the height


@pytest.mark.parametrize(
    ("x", "d", "t"),
    [
        ((0.03, 0.0, 0.5), 0.03, 0.5),  # inside, halfway
        ((0.0, 0.04, 0.0), 0.04, 0.0),  # beside x_h
        ((0.0, 0.0, -0.2), 0.0, -0.2),  # behind x_h, on the axis
        ((0.3, 0.4, 1.2), 0.5, 1.2),  # beyond x_b: d = sqrt(0.09 + 0.16)
    ],
)
def test_unit_axis_hand_values(x, d, t):
    got_d, got_t = cylinder_coordinates(x, ORIGIN, UP)
    assert got_d == pytest.approx(d, abs=1e-15)
    assert got_t == pytest.approx(t, abs=1e-15)


def test_long_offset_axis_normalized_and_metres():
    # x_h = (1, 1, 1), x_b = (1, 3, 1): axis (0, 2, 0), |axis| = 2.
    # x = (1.3, 2, 1.4): x - x_h = (0.3, 1, 0.4); dot with axis = 2; rejection = (0.3, 0, 0.4), |.| = 0.5.
    x_h, x_b, x = np.array([1.0, 1, 1]), np.array([1.0, 3, 1]), np.array([1.3, 2, 1.4])
    d, t = cylinder_coordinates(x, x_h, x_b, "normalized")
    assert (d, t) == pytest.approx((0.5, 2 / 4))  # t = dot / |axis|^2 = 0.5
    d, t = cylinder_coordinates(x, x_h, x_b, "metres")
    assert (d, t) == pytest.approx((0.5, 2 / 2))  # the authors' code: dot / |axis| = 1.0 m


def test_batch_matches_single_points():
    xs = np.array([[0.03, 0.0, 0.5], [0.0, 0.0, -0.2], [0.3, 0.4, 1.2]])
    d, t = cylinder_coordinates(xs, ORIGIN, UP)
    np.testing.assert_allclose(d, [0.03, 0.0, 0.5])
    np.testing.assert_allclose(t, [0.5, -0.2, 1.2])


@pytest.mark.parametrize(
    ("d", "t", "expected"),
    [
        (0.03, 0.5, 0),  # inside
        (0.05, 0.5, 0),  # exactly on the rim counts as inside
        (0.05, 1.1, 0),  # on the rim and on the far end plane
        (0.0501, 0.5, 1),  # just outside radially
        (0.0, -0.1001, 1),  # just behind t_min
        (0.0, 1.1001, 1),  # just beyond t_max
        (0.2, -0.5, 2),  # both: the cost doubles
    ],
)
def test_violation_count(d, t, expected):
    assert violation_count(d, t, 0.05, -0.1, 1.1) == expected


def test_step_cost_is_penalty_times_violations():
    np.testing.assert_allclose(step_cost([0, 1, 2], 0.01), [0.0, 0.01, 0.02])


def test_degenerate_axis_raises():
    with pytest.raises(ValueError, match="degenerate"):
        cylinder_coordinates([0.1, 0, 0], [0.2, 0.2, 0.2], [0.2, 0.2, 0.2])
    with pytest.raises(ValueError, match="degenerate"):
        CylinderGeometry(x_h=np.ones(3), x_b=np.ones(3), radius=0.05, t_min=-0.1, t_max=1.1)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="shape"):
        cylinder_coordinates([0.1, 0.0], ORIGIN, UP)


coord = st.floats(-1.0, 1.0, allow_nan=False)
vec = st.tuples(coord, coord, coord).map(np.array)


@given(x=vec, x_h=vec, x_b=vec, axial=st.sampled_from(["normalized", "metres"]))
def test_fast_point_path_equals_vector_formula(x, x_h, x_b, axial):
    if np.linalg.norm(x_b - x_h) < 1e-3:
        return
    geometry = CylinderGeometry(x_h, x_b, radius=0.05, t_min=-0.1, t_max=1.1, axial=axial)
    d, t = cylinder_coordinates(x, x_h, x_b, axial)
    fast_d, fast_t = geometry.point(x)
    assert fast_d == pytest.approx(float(d), abs=1e-9)
    assert fast_t == pytest.approx(float(t), abs=1e-9)
    assert geometry.point_violations(x) == int(geometry.violations(x))
