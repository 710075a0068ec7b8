"""The predicted change of J_C calibrated by its outcomes (`learner.cost_prediction_window`): the factor worked by
hand, recomputed from a run's own metrics, scale-free where CPO's step is, and resumed exactly."""

import math

import numpy as np
import pytest
from toy_cmdp import OBS_DIM, rollout

from learner import Learner, LearnerConfig
from learner.calibration import MIN_PAIRS, prediction_calibration
from learner.cpo import CpoCase
from learner.policy_io import learner_state_from_bytes, learner_state_to_bytes

SMALL = {"policy_hidden": (8, 8), "value_hidden": (16, 16), "value_minibatch": 32, "num_threads": 1}


def test_the_factor_worked_by_hand():
    # ratios 0.3, 0.2, -0.2, 0.2, 1.0: median 0.2
    pairs = [(-0.01, -0.003), (-0.02, -0.004), (-0.01, 0.002), (0.005, 0.001), (-0.004, -0.004)]
    assert prediction_calibration(pairs, 5, 0.05) == pytest.approx(0.2)
    # a window of 4 leaves 4 pairs, fewer than MIN_PAIRS (5): no calibration yet; window 0 is off
    assert (
        MIN_PAIRS == 5
        and prediction_calibration(pairs, 4, 0.05) == 1.0
        and prediction_calibration(pairs, 0, 0.05) == 1.0
    )
    # unusable pairs are left out, so these 7 leave the same 5
    assert prediction_calibration([(0.0, 0.1), (math.nan, 0.1), *pairs], 7, 0.05) == pytest.approx(0.2)
    assert prediction_calibration([*pairs[:4], (-0.004, math.nan)], 5, 0.05) == 1.0
    # the clip: outcomes twice the forecasts stay at 1; outcomes against them at the floor
    assert prediction_calibration([(-0.01, -0.02)] * 5, 5, 0.05) == 1.0
    assert prediction_calibration([(-0.01, 0.005)] * 5, 5, 0.05) == 0.05
    # only the last `window` pairs count: five old ones at 1.0 and five recent ones at 0.5
    assert prediction_calibration([(-0.01, -0.01)] * 5 + [(-0.01, -0.005)] * 5, 5, 0.05) == pytest.approx(0.5)


def _run(config, iterations, seed=4):
    learner = Learner(OBS_DIM, 1, config, seed=seed)
    rng = np.random.default_rng(seed)
    return learner, [learner.update(rollout(learner.numpy_params(), 8, rng)) for _ in range(iterations)]


@pytest.mark.parametrize("algorithm", ["cpo", "trpo_pid"])
def test_each_rows_factor_is_the_median_of_the_earlier_rows_outcomes(algorithm):
    """An oracle from the metrics alone: step i's forecast before calibration is its logged prediction / its
    factor, its outcome the next row's J_C minus its own; row k's factor is the median over the last W of those
    known at k, clipped."""
    window = 6
    config = LearnerConfig(algorithm=algorithm, cost_limit=2.0, cost_prediction_window=window, **SMALL)
    _, rows = _run(config, 14)
    raw = [m.cost_surrogate_predicted / m.prediction_calibration for m in rows]
    for k, m in enumerate(rows):
        known = [(raw[i], rows[i + 1].j_c - rows[i].j_c) for i in range(k) if np.isfinite(raw[i]) and raw[i] != 0]
        ratios = [r / p for p, r in known[-window:]]
        want = 1.0 if len(ratios) < 5 else float(np.clip(np.median(ratios), 0.05, 1.0))
        assert m.prediction_calibration == pytest.approx(want, rel=1e-12), k
    assert any(m.prediction_calibration < 1.0 for m in rows)  # it did calibrate, on this toy


def test_off_it_is_one_and_keeps_no_pairs():
    """Off (the default) the gradient is used as it is: the seeded runs' tests hold it to the bit."""
    learner, rows = _run(LearnerConfig(algorithm="cpo", cost_limit=2.0, **SMALL), 6)
    assert all(m.prediction_calibration == 1.0 for m in rows) and learner.state.prediction_pairs == []
    _, trpo = _run(LearnerConfig(algorithm="trpo", **SMALL), 2)
    assert all(math.isnan(m.prediction_calibration) for m in trpo)  # TRPO predicts no cost


def test_an_infeasible_recovery_takes_the_same_step_and_forecasts_the_calibrated_fall():
    """CPO's pure recovery step is b's direction at the trust region's edge: scaling b by the factor leaves the
    step as it was and scales the forecast by exactly the factor."""
    config = LearnerConfig(algorithm="cpo", cost_limit=0.0, cost_prediction_window=10, **SMALL)
    plain = Learner(OBS_DIM, 1, config, seed=2)
    calibrated = Learner(OBS_DIM, 1, config, seed=2)
    calibrated.state.prediction_pairs = [(-0.1, -0.04)] * 5  # ratio 0.4
    batch = rollout(plain.numpy_params(), 16, np.random.default_rng(2))
    a, b = plain.update(batch), calibrated.update(batch)
    assert a.cpo_case is b.cpo_case is CpoCase.INFEASIBLE_RECOVERY
    assert (a.prediction_calibration, b.prediction_calibration) == (1.0, pytest.approx(0.4))
    # Equal up to conjugate gradient's absolute stopping test (|r|^2 < 1e-10), which a scaled b meets at another
    # iteration: the two steps differ by 0.3 % here.
    assert b.cost_surrogate_predicted == pytest.approx(0.4 * a.cost_surrogate_predicted, rel=1e-2)
    assert b.kl == pytest.approx(a.kl, rel=1e-2) and b.line_search_steps == a.line_search_steps == 1
    for name, v in plain.numpy_params().items():
        np.testing.assert_allclose(calibrated.numpy_params()[name], v, rtol=1e-2, atol=1e-4, err_msg=name)
    # the state keeps the forecast before calibration, for the next step's pair
    assert calibrated.state.last_cost_predicted == pytest.approx(b.cost_surrogate_predicted / 0.4, rel=1e-12)


def test_resume_continues_the_calibration_exactly():
    config = LearnerConfig(algorithm="cpo", cost_limit=2.0, cost_prediction_window=4, **SMALL)
    a, _ = _run(config, 7)
    b = Learner(OBS_DIM, 1, config, seed=4)
    b.load_state_dict(*learner_state_from_bytes(learner_state_to_bytes(*a.state_dict())))
    assert b.state.prediction_pairs == a.state.prediction_pairs and len(a.state.prediction_pairs) == 4
    assert b.state.last_cost_predicted == a.state.last_cost_predicted
    batch = rollout(a.numpy_params(), 8, np.random.default_rng(9))
    ma, mb = a.update(batch), b.update(batch)
    assert ma.prediction_calibration == mb.prediction_calibration
    assert ma.cost_surrogate_predicted == mb.cost_surrogate_predicted
    # a state from before the calibration loads with none
    arrays, meta = a.state_dict()
    del meta["prediction_pairs"], meta["last_cost_predicted"]
    c = Learner(OBS_DIM, 1, config, seed=4)
    c.load_state_dict(arrays, meta)
    assert c.state.prediction_pairs == [] and math.isnan(c.state.last_cost_predicted)
