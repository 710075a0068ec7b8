"""Tiny-budget learning runs on the toy CMDP: CPO and the Lagrangian TRPOs keep to the cost limit, TRPO does not,
TRPO-RP is between.

These are learning checks with fixed seeds and wide margins (expected costs ~2 / ~5 / ~10 per episode).
"""

import numpy as np
import pytest
from toy_cmdp import OBS_DIM, expected_episode_cost, train

from learner import CpoCase, Learner, LearnerConfig

COST_LIMIT = 2.0
ITERATIONS = 50


#: multiplier gains for the toy's cost units (~2-10 per episode, against the relocate task's ~0.05-0.4)
LAGRANGIAN = {"lagrangian_lr": 0.5, "pid_kp": 1.0, "pid_ki": 0.2, "pid_kd": 1.0}


def _config(algorithm: str) -> LearnerConfig:
    return LearnerConfig(
        algorithm=algorithm,
        **LAGRANGIAN,
        cost_limit_margin=0.0,  # aim at the limit itself: the test is whether each learner holds what it aims at
        kl_delta=0.05,  # a larger trust region than the paper's so the toy converges in 50 updates
        cost_limit=COST_LIMIT,
        gamma=0.9,
        cost_gamma=0.9,
        gae_lambda=0.9,
        cost_gae_lambda=0.9,
        policy_hidden=(16,),
        value_hidden=(32,),
        value_minibatch=64,
        value_epochs=5,
        init_log_std=-0.7,
        fvp_subsample=1.0,
        num_threads=1,
    )


@pytest.fixture(scope="module")
def final_costs() -> dict[str, tuple[float, list[float]]]:
    out = {}
    for algorithm in ("trpo", "trpo_rp", "cpo", "trpo_lag", "trpo_pid"):
        learner = Learner(OBS_DIM, 1, _config(algorithm), seed=0)
        history = train(learner, ITERATIONS, episodes=32, seed=1)
        out[algorithm] = (expected_episode_cost(learner.numpy_params()), history)
    return out


def test_trpo_ignores_cost_and_exceeds_the_limit(final_costs):
    cost, _ = final_costs["trpo"]
    assert cost > 4 * COST_LIMIT  # a -> 1: about 10 per episode


def test_cpo_ends_at_its_cost_limit(final_costs):
    cost, history = final_costs["cpo"]
    # CPO tracks the limit from both sides (its constraint is linearised); 10 % slack absorbs that wobble.
    assert cost <= 1.1 * COST_LIMIT
    assert np.mean(history[-10:]) <= 1.1 * COST_LIMIT
    assert cost > 0.5 * COST_LIMIT  # it still pursues reward up to the limit rather than collapsing to 0


@pytest.mark.parametrize("algorithm", ["trpo_lag", "trpo_pid"])
def test_lagrangian_trpo_ends_at_its_cost_limit(final_costs, algorithm):
    cost, history = final_costs[algorithm]
    assert 0.5 * COST_LIMIT < cost <= 1.25 * COST_LIMIT  # seed 0: 2.34 (gradient ascent), 1.97 (PID)
    assert np.mean(history[-10:]) <= 1.1 * COST_LIMIT


def test_pid_settles_where_gradient_ascent_still_swings(final_costs):
    """The PID multiplier's proportional and derivative terms damp the cost's swings around the limit that the
    integral-only rule (plain gradient ascent) leaves."""
    swing = {a: np.ptp(final_costs[a][1][-20:]) for a in ("trpo_lag", "trpo_pid")}
    assert swing["trpo_pid"] < swing["trpo_lag"]


def test_trpo_rp_sits_between_cpo_and_trpo(final_costs):
    rp, _ = final_costs["trpo_rp"]
    assert final_costs["cpo"][0] + 1.0 < rp < final_costs["trpo"][0] - 2.0  # about 5 per episode


def test_cpo_reports_its_case_every_update():
    learner = Learner(OBS_DIM, 1, _config("cpo"), seed=0)
    from toy_cmdp import rollout

    metrics = learner.update(rollout(learner.numpy_params(), 16, np.random.default_rng(0)))
    assert isinstance(metrics.cpo_case, CpoCase)
    assert metrics.to_log_dict()["cpo/case"] == metrics.cpo_case.value
