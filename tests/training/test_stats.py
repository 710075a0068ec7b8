"""The prediction score of a run's cost predictions, worked by hand."""

import math

import numpy as np
import pytest

from service.training.stats import prediction_score


def test_prediction_score_by_hand():
    # J_C 0.30 -> 0.28 -> 0.27 -> 0.21 -> 0.20: realized changes -0.02, -0.01, -0.06, -0.01
    j_c = np.array([0.30, 0.28, 0.27, 0.21, 0.20])
    # step 1 predicted nothing (rejected), the last row's step has no next batch
    predicted = np.array([-0.04, math.nan, -0.03, -0.02, -0.5])
    ratio, corr, n = prediction_score(predicted, j_c)
    # scored: (-0.04, -0.02) ratio 0.5; (-0.03, -0.06) ratio 2; (-0.02, -0.01) ratio 0.5 -> median 0.5
    assert n == 3 and ratio == pytest.approx(0.5)
    # predicted -0.04, -0.03, -0.02 (mean -0.03); realized -0.02, -0.06, -0.01 (mean -0.03):
    # cov = (-0.01)(0.01) + 0 + (0.01)(0.02) = 1e-4; var_p = 2e-4; var_r = 1e-4 + 9e-4 + 4e-4 = 1.4e-3
    assert corr == pytest.approx(1e-4 / math.sqrt(2e-4 * 1.4e-3))


def test_a_25_times_too_optimistic_prediction_scores_004():
    j_c = 0.4 - 0.003 * np.arange(10)
    ratio, _, n = prediction_score(np.full(10, -0.075), j_c)
    assert n == 9 and ratio == pytest.approx(0.04)


def test_nothing_to_score():
    assert prediction_score(np.array([math.nan, math.nan]), np.array([0.1, 0.2]))[2] == 0
    assert math.isnan(prediction_score(np.array([0.0, 0.0]), np.array([0.1, 0.2]))[0])
