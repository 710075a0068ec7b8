"""The 95 % intervals of every report: a mean's (normal approximation), a success rate's (Wilson) and a
difference of two success rates (Newcombe)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def mean_ci95(values: NDArray[np.floating]) -> tuple[float, float]:
    """Mean and the half-width of its normal-approximation 95 % confidence interval (1.96 standard errors)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2:
        return float(v.mean()) if v.size else math.nan, math.nan
    return float(v.mean()), float(1.96 * v.std(ddof=1) / math.sqrt(v.size))


def wilson_ci95(successes: int, n: int) -> tuple[float, float]:
    """Wilson score 95 % interval (low, high) of a success rate: honest near 0 % and 100 %. It always holds the
    rate itself (at 500 of 500 the formula's high end rounds to 1 - 1e-16, under the rate)."""
    if n == 0:
        return math.nan, math.nan
    z, p = 1.96, successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


def difference_ci95(s1: int, n1: int, s2: int, n2: int) -> tuple[float, float, float]:
    """p1 - p2 of two success rates and its 95 % interval (low, high) by Newcombe's hybrid score method (his
    method 10, from the two Wilson intervals). It treats the two as independent: rates measured on the same resets
    are positively correlated, so for them this interval is wider than a paired one."""
    if n1 == 0 or n2 == 0:
        return math.nan, math.nan, math.nan
    p1, p2 = s1 / n1, s2 / n2
    (l1, u1), (l2, u2) = wilson_ci95(s1, n1), wilson_ci95(s2, n2)
    d = p1 - p2
    return d, d - math.hypot(p1 - l1, u2 - p2), d + math.hypot(u1 - p1, p2 - l2)


def prediction_score(predicted: NDArray[np.floating], j_c: NDArray[np.floating]) -> tuple[float, float, int]:
    """How well a learner's predicted changes of J_C foretold the next batches': (median of realized / predicted,
    Pearson correlation of the two, steps scored).

    predicted[i] is iteration i's `cpo/cost_surrogate_predicted` (NaN where no step was taken), j_c[i] its batch's
    J_C; the realized change of step i is j_c[i + 1] - j_c[i]. Steps with no prediction, a zero one, or no next
    batch are left out. A ratio of 1 is a calibrated prediction; 0.04 one that is 25 times too optimistic."""
    p = np.asarray(predicted, dtype=np.float64)[:-1]
    realized = np.diff(np.asarray(j_c, dtype=np.float64))
    keep = np.isfinite(p) & np.isfinite(realized) & (p != 0)
    p, realized = p[keep], realized[keep]
    if p.size == 0:
        return math.nan, math.nan, 0
    ratio = float(np.median(realized / p))
    corr = float(np.corrcoef(p, realized)[0, 1]) if p.size > 2 and p.std() > 0 and realized.std() > 0 else math.nan
    return ratio, corr, int(p.size)
