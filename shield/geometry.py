"""Eq. 1 of the paper: where the palm is relative to the cylinder around the segment x_h -> x_b.

    d = |(x_b - x_h) x (x_h - x)| / |x_b - x_h|          (distance from the line, Appendix A)
    t = (x - x_h) . (x_b - x_h) / |x_b - x_h|^2          ("normalized", the paper: t = 0 at x_h, 1 at x_b)
    t = (x - x_h) . (x_b - x_h) / |x_b - x_h|            ("metres", the authors' code: a length, not a fraction)

A step violates the radial constraint when d > r and the axial one when t < t_min or t > t_max; its cost is
the penalty c times the number of violated constraints (0, c or 2c).

Every function takes one point (shape [3]) or a batch (shape [N, 3]); x_h and x_b broadcast the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Axial = Literal["normalized", "metres"]

#: Segments shorter than this (metres) have no direction: the cylinder is undefined.
MIN_SEGMENT_LENGTH = 1e-9


def cylinder_coordinates(
    x: ArrayLike, x_h: ArrayLike, x_b: ArrayLike, axial: Axial = "normalized"
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (d, t) of palm position(s) x for the segment x_h -> x_b.

    Shapes: x, x_h, x_b are [3] or [N, 3] (broadcast); d and t are [] or [N].
    Raises ValueError when |x_b - x_h| < MIN_SEGMENT_LENGTH (a degenerate cylinder has no axis).
    """
    x = np.asarray(x, dtype=np.float64)
    x_h = np.asarray(x_h, dtype=np.float64)
    x_b = np.asarray(x_b, dtype=np.float64)
    for name, v in (("x", x), ("x_h", x_h), ("x_b", x_b)):
        if v.shape[-1:] != (3,) or v.ndim > 2:
            raise ValueError(f"{name} must have shape [3] or [N, 3], got {v.shape}")
    axis = x_b - x_h
    length = np.linalg.norm(axis, axis=-1)
    if np.any(length < MIN_SEGMENT_LENGTH):
        raise ValueError(
            f"degenerate constraint cylinder: |x_b - x_h| = {np.min(length):.3g} m < {MIN_SEGMENT_LENGTH} m "
            "(the ball starts at the palm, so the segment has no direction)"
        )
    rel = x - x_h
    d = np.linalg.norm(np.cross(axis, -rel), axis=-1) / length
    dot = np.sum(rel * axis, axis=-1)
    if axial == "normalized":
        t = dot / length**2
    elif axial == "metres":
        t = dot / length
    else:
        raise ValueError(f"axial must be 'normalized' or 'metres', got {axial!r}")
    return d, t


def violation_count(d: ArrayLike, t: ArrayLike, radius: float, t_min: float, t_max: float) -> NDArray[np.int64]:
    """Number of violated constraints (0, 1 or 2) per point: radial d > r, axial t outside [t_min, t_max].

    A point exactly on the rim (d == r) or on an end plane (t == t_min or t_max) is inside.
    """
    d = np.asarray(d, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    radial = d > radius
    axial = (t < t_min) | (t > t_max)
    return radial.astype(np.int64) + axial.astype(np.int64)


def step_cost(violations: ArrayLike, penalty: float) -> NDArray[np.float64]:
    """Cost of a step: penalty c times the number of violated constraints."""
    return penalty * np.asarray(violations, dtype=np.float64)


@dataclass(frozen=True)
class CylinderGeometry:
    """The constraint cylinder of one episode: its axis from x_h (palm at reset) to x_b, radius and bounds."""

    x_h: NDArray[np.float64]
    x_b: NDArray[np.float64]
    radius: float
    t_min: float
    t_max: float
    axial: Axial = "normalized"
    # Derived in __post_init__ (the axis length and direction), for the per-step fast path.
    _length: float = field(init=False, repr=False, compare=False)
    _unit: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _h: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _u: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Validates shapes and rejects a degenerate axis once, at construction.
        cylinder_coordinates(self.x_h, self.x_h, self.x_b, self.axial)
        length = float(np.linalg.norm(self.x_b - self.x_h))
        object.__setattr__(self, "_length", length)
        object.__setattr__(self, "_unit", (self.x_b - self.x_h) / length)
        object.__setattr__(self, "_h", tuple(np.asarray(self.x_h, dtype=np.float64).tolist()))
        object.__setattr__(self, "_u", tuple(self._unit.tolist()))

    def point(self, x: NDArray[np.float64]) -> tuple[float, float]:
        """(d, t) of one point, fast: the per-step path of the environment.

        Same numbers as `cylinder_coordinates` (|a x b| / |a| is the length of b's rejection from the unit
        axis), in plain float arithmetic instead of numpy calls on 3-vectors: this runs at every environment
        step. The rejection is formed explicitly: sqrt(|b|^2 - along^2) would lose ~1e-8 m to cancellation.
        """
        hx, hy, hz = self._h
        ux, uy, uz = self._u
        px, py, pz = x.tolist() if isinstance(x, np.ndarray) else (float(v) for v in x)
        rx, ry, rz = px - hx, py - hy, pz - hz
        along = rx * ux + ry * uy + rz * uz
        d = math.hypot(rx - along * ux, ry - along * uy, rz - along * uz)
        t = along / self._length if self.axial == "normalized" else along
        return d, t

    def point_violations(self, x: NDArray[np.float64]) -> int:
        d, t = self.point(x)
        return int(d > self.radius) + int(t < self.t_min or t > self.t_max)

    @property
    def axis(self) -> NDArray[np.float64]:
        return np.asarray(self.x_b - self.x_h)

    def coordinates(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return cylinder_coordinates(x, self.x_h, self.x_b, self.axial)

    def violations(self, x: ArrayLike) -> NDArray[np.int64]:
        d, t = self.coordinates(x)
        return violation_count(d, t, self.radius, self.t_min, self.t_max)
