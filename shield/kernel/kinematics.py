"""The palm chain's forward kinematics and Jacobian, compiled: MuJoCo's kinematics restricted to one serial
chain of slides and hinges, with no scratch MjData."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from .constants import HINGE, SLIDE, KernelConstants
from .linalg import mat3_mul

Array = NDArray[np.float64]


@nb.njit(cache=True)
def chain_fk(q: Array, kc: KernelConstants, out: Array, jac: Array, anchors: Array) -> None:
    """World position of the site at the end of the chain (the body_pos ... site_pos of `kc`), written into out [3],
    and its Jacobian with respect to q into jac [3, nfk] (`mj_jacSite`'s columns of the chain's joints: a
    slide's world axis, a hinge's axis × (site − anchor)), unless jac has no columns. anchors [3, nfk]: work
    space; q [nfk]: the joints' positions, in model order.

    Bodies from the world down, each with its offset in the parent frame. A slide moves the frame along its
    axis; a hinge rotates it about its anchor (as mj_kinematics). Scalar arithmetic: numba's small-matrix
    products call BLAS, ~0.3 µs each, and allocate.
    """
    B, nj = kc.body_pos.shape[0], kc.jnt_type.shape[0]
    body_pos, body_mat, jnt_axis, jnt_pos = kc.body_pos, kc.body_mat, kc.jnt_axis, kc.jnt_pos
    jnt_body, jnt_type = kc.jnt_body, kc.jnt_type
    want_jac = jac.shape[1] > 0
    p0, p1, p2 = 0.0, 0.0, 0.0
    R = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # the frame's rotation, row-major, in registers
    j = 0
    for b in range(B):
        bx, by, bz = body_pos[b, 0], body_pos[b, 1], body_pos[b, 2]
        p0 += R[0] * bx + R[1] * by + R[2] * bz
        p1 += R[3] * bx + R[4] * by + R[5] * bz
        p2 += R[6] * bx + R[7] * by + R[8] * bz
        Q = body_mat[b]
        R = mat3_mul(R, (Q[0], Q[1], Q[2], Q[3], Q[4], Q[5], Q[6], Q[7], Q[8]))
        while j < nj and jnt_body[j] == b:
            x, y, z = jnt_axis[j, 0], jnt_axis[j, 1], jnt_axis[j, 2]
            if want_jac:  # the world axis (a hinge's is the same after its own rotation)
                jac[0, j] = R[0] * x + R[1] * y + R[2] * z
                jac[1, j] = R[3] * x + R[4] * y + R[5] * z
                jac[2, j] = R[6] * x + R[7] * y + R[8] * z
            if jnt_type[j] == SLIDE:
                p0 += (R[0] * x + R[1] * y + R[2] * z) * q[j]
                p1 += (R[3] * x + R[4] * y + R[5] * z) * q[j]
                p2 += (R[6] * x + R[7] * y + R[8] * z) * q[j]
            else:
                c_, s_ = math.cos(q[j]), math.sin(q[j])
                t_ = 1.0 - c_
                T = mat3_mul(
                    R,
                    (t_ * x * x + c_, t_ * x * y - s_ * z, t_ * x * z + s_ * y,
                     t_ * x * y + s_ * z, t_ * y * y + c_, t_ * y * z - s_ * x,
                     t_ * x * z - s_ * y, t_ * y * z + s_ * x, t_ * z * z + c_),
                )  # fmt: skip
                # the frame rotates about its anchor p + R jp:  p' = p + (R − R') jp
                jx, jy, jz = jnt_pos[j, 0], jnt_pos[j, 1], jnt_pos[j, 2]
                if want_jac:  # the anchor p + R jp, which the rotation leaves in place
                    anchors[0, j] = p0 + R[0] * jx + R[1] * jy + R[2] * jz
                    anchors[1, j] = p1 + R[3] * jx + R[4] * jy + R[5] * jz
                    anchors[2, j] = p2 + R[6] * jx + R[7] * jy + R[8] * jz
                if jx != 0.0 or jy != 0.0 or jz != 0.0:
                    p0 += (R[0] - T[0]) * jx + (R[1] - T[1]) * jy + (R[2] - T[2]) * jz
                    p1 += (R[3] - T[3]) * jx + (R[4] - T[4]) * jy + (R[5] - T[5]) * jz
                    p2 += (R[6] - T[6]) * jx + (R[7] - T[7]) * jy + (R[8] - T[8]) * jz
                R = T
            j += 1
    sx, sy, sz = kc.site_pos[0], kc.site_pos[1], kc.site_pos[2]
    out[0] = p0 + R[0] * sx + R[1] * sy + R[2] * sz
    out[1] = p1 + R[3] * sx + R[4] * sy + R[5] * sz
    out[2] = p2 + R[6] * sx + R[7] * sy + R[8] * sz
    if not want_jac:
        return
    for j in range(nj):
        if jnt_type[j] == HINGE:  # axis × (site − anchor)
            ax, ay, az = jac[0, j], jac[1, j], jac[2, j]
            dx, dy, dz = out[0] - anchors[0, j], out[1] - anchors[1, j], out[2] - anchors[2, j]
            jac[0, j] = ay * dz - az * dy
            jac[1, j] = az * dx - ax * dz
            jac[2, j] = ax * dy - ay * dx
