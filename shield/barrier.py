"""The far horizons as a discrete-time barrier condition (issue 35, item 3): brake, do not steer.

Today's far horizons ask that the palm, if the policy's action were held for 6 and 9 steps, be inside the
polyhedron: a push towards the wall that the policy would take back a step later is steered away now. The barrier
asks instead, for each face f of the polyhedron with h_f(p) = b_f − A_f p (>= 0 inside), that the palm approach
the face no faster than a fixed share of the distance left:

    h_f(p_{H_k}) >= rho_k · h_f(p_{H_{k-1}}),   rho_k = (1 − gamma)^(H_k − H_{k-1}),

the discrete-time control barrier function condition h(x_{t+1}) >= (1 − gamma) h(x_t) between consecutive
predicted horizons (Agrawal and Sreenath 2017), on the soft horizons k >= hard_horizons. It bounds the palm's
speed towards the wall by gamma·h/dt: an arm that is slow near the wall is left alone, a fast one is braked.
gamma = 1 is today's condition (h(p_{H_k}) >= 0).

The condition is affine in the decision actions: with p_k(a) = p0_k + M_k a, it is A q_k(a) <= b for the
virtual point q_k = (p_k − rho_k p_{k−1}) / (1 − rho_k), so the shield's QP takes it as one more stacked
horizon (`barrier_map`; the compiled kernel does the same rows in `shield.kernel.step`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from shield.action_map import AffineMap
from shield.config import ShieldConfig

Array = NDArray[np.float64]


def barrier_factors(config: ShieldConfig) -> Array:
    """rho_k per horizon [K]: 0 where the horizon's row is the plain h(p_H) >= 0 (all of them without a barrier)."""
    K = len(config.horizons)
    rho = np.zeros(K)
    hard = config.hard_horizons
    if config.barrier_gamma is None or config.predict != "dynamics" or not 1 <= hard < K:
        return rho  # no soft horizons after a hard one: nothing to brake with
    for k in range(hard, K):
        rho[k] = (1.0 - config.barrier_gamma) ** (config.horizons[k] - config.horizons[k - 1])
    return rho


def barrier_map(amap: AffineMap, rho: Array) -> AffineMap:
    """The stacked map with row block k replaced by the virtual point (p_k − rho_k p_{k−1}) / (1 − rho_k) where
    rho_k > 0 (the blocks of the horizons before it are the plain predictions)."""
    if not np.any(rho > 0):
        return amap
    p0, M = amap.p0.copy(), amap.M.copy()
    for k in range(len(rho) - 1, 0, -1):
        if rho[k] > 0:
            rows, prev = slice(3 * k, 3 * k + 3), slice(3 * k - 3, 3 * k)
            p0[rows] = (p0[rows] - rho[k] * p0[prev]) / (1.0 - rho[k])
            M[rows] = (M[rows] - rho[k] * M[prev]) / (1.0 - rho[k])
    return AffineMap(p0=p0, M=M, lo=amap.lo, hi=amap.hi)
