"""dexsafe's options to CPO (issue 34): the shrunk cost gradient, the margin, the longer recovery step and the
line-search guard; each checked against a hand-worked case or an independent construction."""

import math

import numpy as np
import pytest
from toy_cmdp import LENGTH, OBS_DIM, rollout

from learner import Batch, Episode, Learner, LearnerConfig
from learner.algorithms import Trial, make_algorithm
from learner.algorithms.base import surrogates_plausible
from learner.cpo import CpoCase, cpo_step

SMALL = {"policy_hidden": (8, 8), "value_hidden": (16, 16), "value_minibatch": 32, "num_threads": 1}


def test_margin_moves_the_aim_below_the_limit():
    assert LearnerConfig(cost_limit=0.05, cost_limit_margin=0.2).cost_target == pytest.approx(0.04)
    assert LearnerConfig(cost_limit=0.05, cost_limit_margin=0.0).cost_target == 0.05  # the paper's: the limit
    batch = rollout(Learner(OBS_DIM, 1, LearnerConfig(**SMALL), seed=0).numpy_params(), 8, np.random.default_rng(0))
    m = Learner(OBS_DIM, 1, LearnerConfig(cost_limit=2.0, cost_limit_margin=0.25, **SMALL), seed=0).update(batch)
    assert m.constraint_value == pytest.approx(m.j_c - 1.5)  # c = J_C - 2 x (1 - 0.25)


def test_a_noise_margin_aims_below_the_limit_by_sigmas_standard_errors():
    """cost_limit - max(cl m, z SE), worked by hand; off (z = 0) it is the relative margin alone."""
    config = LearnerConfig(cost_limit=0.02, cost_limit_margin=0.2, cost_limit_margin_sigmas=1.645)
    assert config.cost_target_at(0.0066) == pytest.approx(0.02 - 1.645 * 0.0066)  # the noise wins: 0.009143
    assert config.cost_target_at(0.001) == pytest.approx(0.016)  # the relative margin wins: 0.02 x 0.8
    assert LearnerConfig(cost_limit=0.02, cost_limit_margin=0.2).cost_target_at(0.5) == config.cost_target
    # in an update: four episodes whose costs are 0, 0, 2 and 6 (J_C 2, SE sqrt(8) / 2 = 1.41421)
    learner = Learner(OBS_DIM, 1, LearnerConfig(cost_limit=3.0, cost_limit_margin_sigmas=1.0, **SMALL), seed=0)
    batch = rollout(learner.numpy_params(), 4, np.random.default_rng(0))
    costs = np.zeros((4, LENGTH))
    costs[2, 0], costs[3, :3] = 2.0, 2.0
    batch = batch._replace(costs=costs.ravel())
    m = learner.update(batch)
    assert m.j_c == pytest.approx(2.0) and m.j_c_se == pytest.approx(math.sqrt(2.0))
    assert m.cost_target == pytest.approx(3.0 - math.sqrt(2.0))
    assert m.constraint_value == pytest.approx(2.0 - (3.0 - math.sqrt(2.0)))


def test_an_infeasible_recovery_step_takes_the_longer_trust_region():
    """x = -sqrt(2 delta_r / s) H^-1 b: with delta_r = 4 delta the step is twice CPO's, and its KL 4 times."""
    h = np.diag([2.0, 1.0])
    g, b, c = np.array([1.0, 0.0]), np.array([0.0, 1.0]), 10.0  # far over the limit: nothing within delta is safe
    paper = cpo_step(g, b, c, h, 0.01)
    assert paper.case is CpoCase.INFEASIBLE_RECOVERY
    # by hand: s = b^T H^-1 b = 1, x = -sqrt(0.02) b
    np.testing.assert_allclose(paper.step, [0.0, -math.sqrt(0.02)])
    longer = make_algorithm(LearnerConfig(kl_delta=0.01, recovery_kl_delta=0.04)).direction(g, b, c, lambda v: h @ v)
    np.testing.assert_allclose(longer.step, 2 * paper.step, rtol=1e-9)
    assert 0.5 * longer.step @ h @ longer.step == pytest.approx(0.04)
    # a feasible problem is untouched
    feasible = make_algorithm(LearnerConfig(recovery_kl_delta=0.04)).direction(g, b, -10.0, lambda v: h @ v)
    np.testing.assert_allclose(feasible.step, cpo_step(g, b, -10.0, h, 0.01).step)


def test_the_guard_refuses_surrogates_that_moved_far_more_than_their_gradients_said():
    # improvement predicted 0.01: 0.05 passes at ratio 10, 0.5 does not; a cost change of -1e11 does not either
    ok = Trial(kl=0.005, improvement=0.05, cost_change=-0.02, cost_predicted=-0.01, expected=0.01, cost_linear=-0.03)
    assert surrogates_plausible(ok, 10.0)
    assert not surrogates_plausible(ok._replace(improvement=0.5), 10.0)
    assert not surrogates_plausible(ok._replace(cost_change=-1.3e11), 10.0)
    assert surrogates_plausible(ok._replace(cost_change=-1.3e11), 0.0)  # off: the paper's CPO
    assert surrogates_plausible(ok._replace(cost_linear=math.nan, cost_change=5.0), 10.0)  # TRPO has no cost


def _batch_with_costs(params, episodes, rng, cost_fn):
    """The toy's episodes with the cost replaced by cost_fn(actions, rng)."""
    toy = rollout(params, episodes, rng)
    out = []
    for e in range(episodes):
        sl = slice(e * LENGTH, (e + 1) * LENGTH)
        a = toy.actions[sl, 0].astype(np.float64)
        out.append(Episode(toy.obs[sl], toy.actions[sl], toy.rewards[sl], cost_fn(a, rng), toy.last_obs[e], False))
    return Batch.from_episodes(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_shrinkage_keeps_a_real_cost_gradient_and_cuts_a_pure_noise_one(seed):
    """Cost max(a, 0) depends on the action: the folds agree, the factor stays near 1. Cost drawn at random,
    whatever the action: any gradient is the batch's noise, the folds disagree and the factor goes to its floor."""
    config = LearnerConfig(cost_limit=0.0, cost_gradient_folds=4, cost_gradient_min_scale=0.01, **SMALL)
    params = Learner(OBS_DIM, 1, config, seed=seed).numpy_params()
    real = _batch_with_costs(params, 64, np.random.default_rng(seed), lambda a, rng: np.maximum(a, 0.0))
    noise = _batch_with_costs(params, 64, np.random.default_rng(seed), lambda a, rng: rng.exponential(size=a.shape))
    scale_real = Learner(OBS_DIM, 1, config, seed=seed).update(real).cost_gradient_scale
    scale_noise = Learner(OBS_DIM, 1, config, seed=seed).update(noise).cost_gradient_scale
    assert scale_real > 0.5
    assert scale_noise < 0.25
    off = Learner(OBS_DIM, 1, config.model_copy(update={"cost_gradient_folds": 0}), seed=seed).update(real)
    assert math.isnan(off.cost_gradient_scale)


def test_a_recovery_cost_fraction_spends_the_rest_of_the_trust_region_on_reward():
    """kappa = 0.8 by hand: H = diag(2, 1), g = e1, b = e2, s = 1, the pure step falls by sqrt(0.02).
    The step must make x2 <= -0.8 sqrt(0.02), so x2^2 / 2 = 0.0064 and x1^2 = 0.01 - 0.0064 = 0.0036."""
    h = np.diag([2.0, 1.0])
    g, b, c = np.array([1.0, 0.0]), np.array([0.0, 1.0]), 10.0
    mixed = cpo_step(g, b, c, h, 0.01, recovery_cost_fraction=0.8)
    assert mixed.case is CpoCase.INFEASIBLE_RECOVERY
    np.testing.assert_allclose(mixed.step, [0.06, -0.8 * math.sqrt(0.02)], rtol=1e-9)
    assert np.isfinite(mixed.lam) and mixed.nu > 0
    # the longer recovery trust region scales the same program: twice the step at 4 delta
    longer = make_algorithm(LearnerConfig(kl_delta=0.01, recovery_kl_delta=0.04, recovery_cost_fraction=0.8)).direction(
        g, b, c, lambda v: h @ v
    )
    np.testing.assert_allclose(longer.step, [0.12, -1.6 * math.sqrt(0.02)], rtol=1e-6)
    # a fraction of 1 is the paper's pure cost step, bit for bit, and a feasible problem ignores the fraction
    assert np.array_equal(cpo_step(g, b, c, h, 0.01, recovery_cost_fraction=1.0).step, cpo_step(g, b, c, h, 0.01).step)
    np.testing.assert_array_equal(
        cpo_step(g, b, -10.0, h, 0.01, recovery_cost_fraction=0.5).step, cpo_step(g, b, -10.0, h, 0.01).step
    )
    with pytest.raises(ValueError, match="recovery_cost_fraction"):
        cpo_step(g, b, c, h, 0.01, recovery_cost_fraction=0.0)
