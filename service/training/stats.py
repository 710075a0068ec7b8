"""The 95 % intervals of every report: a mean's (normal approximation) and a success rate's (Wilson)."""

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
    """Wilson score 95 % interval (low, high) of a success rate: honest near 0 % and 100 %."""
    if n == 0:
        return math.nan, math.nan
    z, p = 1.96, successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)
