"""The predicted change of J_C, calibrated by how the previous predictions came true.

A step's linearised change of J_C (b^T x) is a forecast of the next batch's J_C minus this one's. Over binding runs
those forecasts came true at a median 0.29-0.45 of their size even with the cost gradient cross-fitted
(`cost_gradient_folds`): the step is long enough for the cost's curvature to matter, and the batch's cost advantages
are noisy. Calibration multiplies the forecast by the median realized / predicted ratio of the last steps, in the
manner of a trust-region method's ratio of actual to predicted reduction. It uses only steps whose outcome is known,
so each forecast is made before its outcome is seen.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: steps with a known outcome needed before the calibration departs from 1
MIN_PAIRS = 5


def prediction_calibration(pairs: Sequence[tuple[float, float]], window: int, min_scale: float) -> float:
    """The factor for the next forecast: the median of realized / predicted over the last `window` of `pairs`
    ((predicted, realized) of earlier steps, oldest first) whose prediction is finite and non-zero and whose outcome
    is finite, clipped to [min_scale, 1]; 1 with window 0 or fewer than MIN_PAIRS such pairs.

    The clip keeps the calibration from turning a forecast's sign or growing it: a step's realized change is the
    predicted one plus two batches' noise, so a ratio above 1 is as often noise as signal, and the factor's use is
    to correct the optimism measured (docs/learning.md, "A prediction calibrated by its outcomes")."""
    if window <= 0:
        return 1.0
    ratios = [r / p for p, r in pairs[-window:] if np.isfinite(p) and p != 0 and np.isfinite(r)]
    if len(ratios) < MIN_PAIRS:
        return 1.0
    return float(np.clip(np.median(ratios), min_scale, 1.0))
