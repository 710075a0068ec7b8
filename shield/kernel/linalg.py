"""Small dense linear algebra in scalar loops: numba's LAPACK and small-matrix products allocate and cost
microseconds at the 3 x 3 to 9 x 9 sizes of the shield."""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@nb.njit(cache=True)
def mat3_mul(R: tuple, Q: tuple) -> tuple:
    """R Q for 3 x 3 matrices as row-major 9-tuples (kept in registers: no array, no allocation)."""
    return (
        R[0] * Q[0] + R[1] * Q[3] + R[2] * Q[6],
        R[0] * Q[1] + R[1] * Q[4] + R[2] * Q[7],
        R[0] * Q[2] + R[1] * Q[5] + R[2] * Q[8],
        R[3] * Q[0] + R[4] * Q[3] + R[5] * Q[6],
        R[3] * Q[1] + R[4] * Q[4] + R[5] * Q[7],
        R[3] * Q[2] + R[4] * Q[5] + R[5] * Q[8],
        R[6] * Q[0] + R[7] * Q[3] + R[8] * Q[6],
        R[6] * Q[1] + R[7] * Q[4] + R[8] * Q[7],
        R[6] * Q[2] + R[7] * Q[5] + R[8] * Q[8],
    )


@nb.njit(cache=True)
def solve_small(A: Array, B: Array) -> tuple:
    """(A⁻¹ B, ok) by Gaussian elimination with partial pivoting (numba's LAPACK path costs ~5 µs at 8 x 8);
    ok False when A is singular (as np.linalg.solve's LinAlgError)."""
    X = B.copy()
    return X, eliminate(A.copy(), X, A.shape[0])


@nb.njit(cache=True)
def eliminate(M: Array, X: Array, n: int) -> bool:
    """Overwrite X[:n] with M[:n, :n]⁻¹ X[:n] (M[:n, :n] destroyed), by Gaussian elimination with partial
    pivoting; False when it is singular. In place, on the leading block: callers reuse buffers."""
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if piv != c:
            for k in range(n):
                M[c, k], M[piv, k] = M[piv, k], M[c, k]
            for k in range(X.shape[1]):
                X[c, k], X[piv, k] = X[piv, k], X[c, k]
        if M[c, c] == 0.0:
            return False
        inv = 1.0 / M[c, c]
        for r in range(c + 1, n):
            f = M[r, c] * inv
            if f != 0.0:
                for k in range(c, n):
                    M[r, k] -= f * M[c, k]
                for k in range(X.shape[1]):
                    X[r, k] -= f * X[c, k]
    for c in range(n - 1, -1, -1):
        for k in range(X.shape[1]):
            acc = X[c, k]
            for j in range(c + 1, n):
                acc -= M[c, j] * X[j, k]
            X[c, k] = acc / M[c, c]
    return True


@nb.njit(cache=True)
def affine_power(A: Array, B: Array, t: int) -> tuple:
    """(A, B)^t for the affine map x -> A x + B w (w fixed): (A^t, (Σ_{i<t} A^i) B), by squaring."""
    m = A.shape[0]
    LA, LB = np.eye(m), np.zeros(B.shape)
    PA, PB = A.copy(), B.copy()
    e = t
    while e > 0:
        if e & 1:
            LA, LB = PA @ LA, PA @ LB + PB
        e >>= 1
        if e:
            PA, PB = PA @ PA, PA @ PB + PB
    return LA, LB
