"""The feasible set of the shield: a polyhedron inscribed in the constraint cylinder of Eq. 1, in half-space
form.

The cylinder {x : d(x) <= r, t_min <= t(x) <= t_max} is not a polyhedron; the shield uses the regular N-gon
prism whose vertices lie on the circle of radius rho = r − margin around the axis, cut by the two end planes
moved inwards by the margin. Every facet of the N-gon is at distance rho·cos(pi/N) from the axis, so

    n_k · (x − x_h) <= rho·cos(pi/N),  n_k = cos(phi_k) e1 + sin(phi_k) e2,  phi_k = (2k + 1) pi / N,
    t_min·s + margin <= u · (x − x_h) <= t_max·s − margin,

with u the unit axis, e1, e2 an orthonormal basis of its normal plane and s = |x_b − x_h| ("normalized" t) or
s = 1 ("metres" t). Inscribed: any point of the N-gon is within rho <= r of the axis, so inside the cylinder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shield.geometry import CylinderGeometry

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Polytope:
    """{x : A x <= b}: A [m, 3] (unit rows), b [m]; rows 0..N-1 are the sides, N and N+1 the end planes."""

    A: Array
    b: Array

    def violation(self, x: Array) -> Array:
        """max_i (A_i x − b_i) per point, in metres (<= 0 inside); x [3] -> [], [K, 3] -> [K]."""
        return np.max(x @ self.A.T - self.b, axis=-1)

    def contains(self, x: Array, tol: float = 0.0) -> bool | NDArray[np.bool_]:
        return self.violation(x) <= tol


def normal_basis(u: Array) -> tuple[Array, Array]:
    """Two unit vectors e1, e2 with (e1, e2, u) orthonormal (u must be a unit vector)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def prism_normals(sides: int) -> tuple[Array, Array]:
    """cos and sin of the facet-normal angles phi_k = (2k + 1) pi / N, k = 0..N-1 (each [N])."""
    phi = (2 * np.arange(sides) + 1) * math.pi / sides
    return np.cos(phi), np.sin(phi)


def inscribed_prism(geometry: CylinderGeometry, sides: int = 16, margin: float = 0.0) -> Polytope:
    """The N-gon prism inscribed in `geometry`'s cylinder, shrunk by `margin` metres (radially and axially).

    Raises ValueError if the margin leaves nothing: margin >= radius or the axial interval shorter than
    2·margin.
    """
    if sides < 3:
        raise ValueError(f"sides must be >= 3, got {sides}")
    rho = geometry.radius - margin
    if rho <= 0:
        raise ValueError(f"shield margin {margin} m must be smaller than the radius {geometry.radius} m")
    axis = np.asarray(geometry.x_b - geometry.x_h, dtype=np.float64)
    length = float(np.linalg.norm(axis))
    u = axis / length
    scale = length if geometry.axial == "normalized" else 1.0
    lo, hi = geometry.t_min * scale + margin, geometry.t_max * scale - margin
    if lo >= hi:
        raise ValueError(
            f"shield margin {margin} m leaves no axial room: t in [{geometry.t_min}, {geometry.t_max}] "
            f"spans {(geometry.t_max - geometry.t_min) * scale:.4f} m; lower the margin"
        )
    e1, e2 = normal_basis(u)
    c, s = prism_normals(sides)
    normals = c[:, None] * e1 + s[:, None] * e2  # [N, 3]
    A = np.vstack([normals, u, -u])
    x_h = np.asarray(geometry.x_h, dtype=np.float64)
    b = np.concatenate([np.full(sides, rho * math.cos(math.pi / sides)), [hi, -lo]]) + A @ x_h
    return Polytope(A=A, b=b)
