"""The learner end to end: determinism, exact resume, metrics, batch and config checks, behaviour cloning."""

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from toy_cmdp import OBS_DIM, rollout

from learner import Batch, BCConfig, CpoCase, Episode, Learner, LearnerConfig
from learner.policy_io import learner_state_from_bytes, learner_state_to_bytes

SMALL = {"policy_hidden": (8, 8), "value_hidden": (16, 16), "value_minibatch": 32, "num_threads": 1}


def _params(learner: Learner) -> dict[str, np.ndarray]:
    return learner.state_dict()[0]


@pytest.mark.parametrize("algorithm", ["cpo", "trpo", "trpo_rp"])
def test_same_seed_same_batch_gives_bit_identical_learners(algorithm):
    config = LearnerConfig(algorithm=algorithm, fvp_subsample=0.5, **SMALL)
    a, b = Learner(OBS_DIM, 1, config, seed=7), Learner(OBS_DIM, 1, config, seed=7)
    for it in range(2):
        batch = rollout(a.numpy_params(), 8, np.random.default_rng(it))
        a.update(batch)
        b.update(batch)
    pa, pb = _params(a), _params(b)
    assert set(pa) == set(pb)
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)


def test_different_seeds_give_different_networks():
    config = LearnerConfig(**SMALL)
    a, b = Learner(OBS_DIM, 1, config, seed=1), Learner(OBS_DIM, 1, config, seed=2)
    assert not np.array_equal(a.numpy_params()["layers.0.weight"], b.numpy_params()["layers.0.weight"])


def test_state_dict_resume_is_exact_through_safetensors():
    config = LearnerConfig(fvp_subsample=0.5, **SMALL)
    a = Learner(OBS_DIM, 1, config, seed=3)
    a.update(rollout(a.numpy_params(), 8, np.random.default_rng(0)))
    blob = learner_state_to_bytes(*a.state_dict())
    b = Learner(OBS_DIM, 1, config, seed=999)  # a different seed: everything must come from the state
    b.load_state_dict(*learner_state_from_bytes(blob))
    batch = rollout(a.numpy_params(), 8, np.random.default_rng(1))
    ma, mb = a.update(batch), b.update(batch)
    assert ma.kl == mb.kl and ma.iteration == mb.iteration == 2
    pa, pb = _params(a), _params(b)
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)


def test_state_of_another_shape_is_refused():
    a = Learner(OBS_DIM, 1, LearnerConfig(**SMALL), seed=0)
    b = Learner(OBS_DIM, 2, LearnerConfig(**SMALL), seed=0)
    with pytest.raises(ValueError, match="dims"):
        b.load_state_dict(*a.state_dict())


def test_update_metrics_are_complete_and_the_step_respects_the_trust_region():
    config = LearnerConfig(kl_delta=0.02, recovery_kl_delta=0.05, **SMALL)
    learner = Learner(OBS_DIM, 1, config, seed=0)
    m = learner.update(rollout(learner.numpy_params(), 16, np.random.default_rng(0)))
    # an infeasible recovery may take the longer trust region, every other step the ordinary one
    bound = 0.05 if m.cpo_case is CpoCase.INFEASIBLE_RECOVERY else 0.02
    assert m.line_search_accepted and 0 < m.kl <= bound
    assert m.surrogate_improvement > 0 or m.cpo_case.achiam_case in (0, 1)
    assert np.isfinite([m.value_loss_before, m.value_loss_after, m.cost_value_loss_after, m.j_c]).all()
    assert m.value_loss_after < m.value_loss_before
    assert m.constraint_value == pytest.approx(m.j_c - config.cost_limit * (1 - config.cost_limit_margin))
    log = m.to_log_dict()
    assert {"learner/kl", "cpo/case", "cpo/lam", "time/policy_step", "time/cost_value_fit"} <= set(log)


def test_trpo_skips_the_cost_value_fit():
    learner = Learner(OBS_DIM, 1, LearnerConfig(algorithm="trpo", **SMALL), seed=0)
    m = learner.update(rollout(learner.numpy_params(), 8, np.random.default_rng(0)))
    assert m.cpo_case is None and np.isnan(m.cost_value_loss_after) and np.isnan(m.time_cost_value_fit)


def test_j_c_is_the_mean_episode_cost_over_all_episodes():
    learner = Learner(OBS_DIM, 1, LearnerConfig(**SMALL), seed=0)
    batch = rollout(learner.numpy_params(), 8, np.random.default_rng(0))
    j_c, se, horizon = learner._cost_estimate(batch)
    assert j_c == pytest.approx(batch.costs.sum() / 8) and horizon == 10
    per_episode = batch.costs.reshape(8, 10).sum(axis=1)
    assert se == pytest.approx(np.std(per_episode, ddof=1) / np.sqrt(8))
    disc = Learner(OBS_DIM, 1, LearnerConfig(cost_estimate="discounted", cost_gamma=0.5, **SMALL), seed=0)
    j_d, _, h_d = disc._cost_estimate(batch)
    w = 0.5 ** np.tile(np.arange(10), 8)
    assert j_d == pytest.approx((batch.costs * w).sum() / 8)
    assert h_d == pytest.approx((1 - 0.5**10) / 0.5)


def test_normaliser_update_does_not_change_the_policy_outputs():
    learner = Learner(OBS_DIM, 1, LearnerConfig(**SMALL), seed=0)
    obs = np.random.default_rng(0).normal(1.0, 2.0, size=(100, OBS_DIM)).astype(np.float32)
    with torch.no_grad():
        before = learner.policy(torch.from_numpy(obs)).numpy()
    learner._update_normalizer(obs * 1.5 + 0.3)
    with torch.no_grad():
        after = learner.policy(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(after, before, atol=1e-5)
    assert not np.allclose(learner.policy.norm.mean.numpy(), 0.0)


def test_batch_from_episodes_layout_and_refusals():
    rng = np.random.default_rng(0)

    def ep(length: int, terminated: bool = False) -> Episode:
        return Episode(
            rng.normal(size=(length, 3)),
            rng.normal(size=(length, 2)),
            np.ones(length),
            np.zeros(length),
            rng.normal(size=3),
            terminated,
        )

    batch = Batch.from_episodes([ep(2), ep(3, True)])
    assert batch.num_steps == 5 and batch.num_episodes == 2 and batch.obs.dtype == np.float32
    np.testing.assert_array_equal(batch.episode_ends, [False, True, False, False, True])
    np.testing.assert_array_equal(batch.terminated, [False, True])
    with pytest.raises(ValueError, match="episode 1: actions"):
        Batch.from_episodes([ep(2), ep(3)._replace(actions=np.zeros((3, 4)))])
    with pytest.raises(ValueError, match="at least one"):
        Batch.from_episodes([])
    with pytest.raises(ValueError, match="NaN"):
        Batch.from_episodes([ep(2)._replace(rewards=np.array([1.0, np.nan]))])
    learner = Learner(4, 2, LearnerConfig(**SMALL), seed=0)
    with pytest.raises(ValueError, match="expects 4"):
        learner.update(batch)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"cost_limit": -1.0}, "cost_limit"),
        ({"kl_delta": 0.0}, "kl_delta"),
        ({"fvp_subsample": 1.5}, "fvp_subsample"),
        ({"algorithm": "ppo"}, "algorithm"),
        ({"policy_hidden": []}, "policy_hidden"),
        ({"unknown_key": 1}, "unknown_key"),
    ],
)
def test_config_refuses_bad_values(overrides, message):
    with pytest.raises(ValidationError, match=message):
        LearnerConfig(**overrides)


def test_config_accepts_yaml_lists_and_is_frozen():
    config = LearnerConfig(policy_hidden=[64, 64], cost_limit=1)
    assert config.policy_hidden == (64, 64)
    with pytest.raises(ValidationError):
        config.gamma = 0.9  # type: ignore[misc]
    with pytest.raises(ValidationError, match="min_std"):
        BCConfig(min_std=0.5, max_std=0.1)


def test_behaviour_cloning_fits_demonstrations():
    rng = np.random.default_rng(0)
    obs = rng.normal(5.0, 2.0, size=(400, 6)).astype(np.float32)
    w = rng.normal(size=(6, 3)) * 0.1
    actions = np.tanh((obs - 5.0) @ w).astype(np.float32)
    actions[:, 2] = 0.0  # a constant action dimension: its std must be clipped up to min_std
    learner = Learner(6, 3, LearnerConfig(**SMALL), seed=0)
    config = BCConfig(epochs=5, batch_size=32, lr=1e-2, std_source="actions", min_std=0.05)
    result = learner.behaviour_clone(obs, actions, config)
    assert len(result.epoch_losses) == 5 and result.epoch_losses[-1] < 0.5 * result.epoch_losses[0]
    np.testing.assert_allclose(learner.policy.norm.mean.numpy(), obs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.exp(result.log_std[2]), 0.05, rtol=1e-5)
    np.testing.assert_allclose(np.exp(result.log_std[:2]), actions[:, :2].std(0), rtol=1e-5)
    with pytest.raises(ValueError, match="dims"):
        learner.behaviour_clone(obs[:, :5], actions, BCConfig())


def test_behaviour_cloning_std_from_residuals():
    """std_source='residuals': the initial std is the spread of demo action - mu(obs) after the fit, so it is
    the std of the fit's own errors, whatever the spread of the actions themselves."""
    rng = np.random.default_rng(1)
    obs = rng.normal(0.0, 1.0, size=(2000, 4)).astype(np.float32)
    # dim 0: a smooth function of obs with a wide spread (std ~0.5) plus noise of std 0.2 the obs cannot explain;
    # dim 1: noiseless, so its residual spread is far below min_std and is clipped up to it.
    actions = np.stack(
        [0.5 * np.tanh(obs[:, 0]) * 2 + 0.2 * rng.standard_normal(2000), 0.3 * np.tanh(obs[:, 1])], axis=1
    ).astype(np.float32)
    learner = Learner(4, 2, LearnerConfig(**SMALL), seed=0)
    config = BCConfig(epochs=30, batch_size=64, lr=3e-3, std_source="residuals", min_std=0.05)
    result = learner.behaviour_clone(obs, actions, config)
    with torch.no_grad():
        residual = actions - learner.policy(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(np.exp(result.log_std[0]), residual[:, 0].std(), rtol=1e-5)
    assert 0.18 < np.exp(result.log_std[0]) < 0.26 < actions[:, 0].std()  # the noise, not the spread
    np.testing.assert_allclose(np.exp(result.log_std[1]), 0.05, rtol=1e-5)


def test_each_algorithm_name_has_its_object_and_the_config_lists_them_all():
    """Every value `learner.algorithm` accepts builds its algorithm object, and nothing else is registered."""
    from typing import get_args

    from learner.algorithms import ALGORITHMS, Cpo, Trpo, TrpoLag, TrpoPid, TrpoRp, make_algorithm
    from learner.config import Algorithm

    assert set(get_args(Algorithm)) == set(ALGORITHMS)
    for name, cls in (("cpo", Cpo), ("trpo", Trpo), ("trpo_rp", TrpoRp), ("trpo_lag", TrpoLag), ("trpo_pid", TrpoPid)):
        algo = make_algorithm(LearnerConfig(algorithm=name))
        assert isinstance(algo, cls) and algo.name == name
    names = ("cpo", "trpo", "trpo_rp", "trpo_lag", "trpo_pid")
    assert [make_algorithm(LearnerConfig(algorithm=n)).uses_cost for n in names] == [True, False, False, True, True]
    # TRPO-RP optimises r - k c (k = 2: 1 - 2 * 0.5 = 0), the others r itself
    r, c = np.array([1.0, 2.0]), np.array([0.5, 0.0])
    np.testing.assert_array_equal(
        make_algorithm(LearnerConfig(algorithm="trpo_rp", reward_penalty=2)).rewards(r, c), [0.0, 2.0]
    )
    np.testing.assert_array_equal(make_algorithm(LearnerConfig(algorithm="cpo")).rewards(r, c), r)


@pytest.mark.parametrize("algorithm", ["cpo", "trpo"])
def test_a_rejected_line_search_restores_the_old_policy(algorithm, monkeypatch):
    """Every backtracking step refused: the policy computes what it computed before the update (its first layer
    is rescaled by the observation normaliser, which keeps the outputs), the metrics say so, and all
    line_search_steps were tried. The same update with the first step accepted does move the policy."""
    # 3 tries: the last is 0.64 of the full step, so a policy left there instead of restored is plainly moved.
    config = LearnerConfig(algorithm=algorithm, line_search_steps=3, **SMALL)
    batch = rollout(Learner(OBS_DIM, 1, config, seed=0).numpy_params(), 8, np.random.default_rng(0))
    obs = torch.from_numpy(batch.obs)

    def outputs(learner):  # type: ignore[no-untyped-def]
        with torch.no_grad():
            return learner.policy(obs).numpy().copy(), learner.policy.log_std.numpy().copy()

    rejected, accepted = Learner(OBS_DIM, 1, config, seed=0), Learner(OBS_DIM, 1, config, seed=0)
    before = outputs(rejected)
    tried = []
    monkeypatch.setattr(rejected.algorithm, "accept", lambda trial, *args: tried.append(trial.kl) or False)
    monkeypatch.setattr(accepted.algorithm, "accept", lambda *args: True)
    m = rejected.update(batch)
    assert len(tried) == config.line_search_steps == m.line_search_steps
    assert len(set(tried)) == len(tried)  # each try was a different (shorter) step, applied and measured
    assert not m.line_search_accepted and m.kl == 0.0 and m.surrogate_improvement == 0.0
    for old, new in zip(before, outputs(rejected), strict=True):
        np.testing.assert_allclose(new, old, atol=1e-5)
    m_accepted = accepted.update(batch)
    assert m_accepted.line_search_accepted and m_accepted.line_search_steps == 1
    assert np.abs(outputs(accepted)[0] - before[0]).max() > 1e-3
