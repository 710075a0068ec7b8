"""The Lagrangian learners: the multiplier rules worked by hand, the learner using them, and exact resume."""

import math

import numpy as np
import pytest
from toy_cmdp import OBS_DIM, rollout

from learner import Learner, LearnerConfig
from learner.algorithms.lagrangian import lagrangian_advantages
from learner.lagrangian import MultiplierState, gradient_ascent, pid
from learner.policy_io import learner_state_from_bytes, learner_state_to_bytes

SMALL = {"policy_hidden": (8, 8), "value_hidden": (16, 16), "value_minibatch": 32, "num_threads": 1}


def test_gradient_ascent_by_hand():
    # lr 10, limit 0.05: lam += 10 (J_C - 0.05), never below 0, never above lam_max
    s = MultiplierState()
    lams = []
    for j_c in (0.25, 0.15, 0.02, 0.01, 0.0):
        s = gradient_ascent(s, j_c, 0.05, 10.0)
        lams.append(s.lam)
    # 0 + 2.0 = 2.0; + 1.0 = 3.0; - 0.3 = 2.7; - 0.4 = 2.3; - 0.5 = 1.8
    np.testing.assert_allclose(lams, [2.0, 3.0, 2.7, 2.3, 1.8], atol=1e-12)
    assert gradient_ascent(s, -1.0, 0.05, 10.0).lam == 0.0  # 1.8 - 10.5 projected onto lam >= 0
    assert gradient_ascent(s, 10.0, 0.05, 10.0, lam_max=5.0).lam == 5.0
    assert s.updates == 5


def test_pid_by_hand():
    # kp 2, ki 0.5, kd 4, smoothing 0.5, limit 0.1
    s = MultiplierState()
    rows = []
    for j_c in (0.3, 0.5, 0.2, 0.0):
        s = pid(s, j_c, 0.1, kp=2.0, ki=0.5, kd=4.0, smoothing=0.5, lam_max=100.0)
        rows.append((s.p, s.i, s.d, s.smoothed, s.lam))
    expected = [
        # e = 0.2: P 0.4, I 0.1; S = 0.3 (the first batch is its own past: no rise); lam 0.5
        (0.4, 0.1, 0.0, 0.3, 0.5),
        # e = 0.4: P 0.8, I 0.3; S = 0.5 * 0.3 + 0.5 * 0.5 = 0.4, rise 0.1, D 0.4; lam 1.5
        (0.8, 0.3, 0.4, 0.4, 1.5),
        # e = 0.1: P 0.2, I 0.35; S = 0.3, a fall: D 0; lam 0.55
        (0.2, 0.35, 0.0, 0.3, 0.55),
        # e = -0.1: P -0.2, I 0.3; S = 0.15; lam 0.1
        (-0.2, 0.3, 0.0, 0.15, 0.1),
    ]
    np.testing.assert_allclose(rows, expected, atol=1e-12)
    for _ in range(10):  # J_C stays 0: the integral falls by 0.05 a batch to 0 and stays there; lam >= 0
        s = pid(s, 0.0, 0.1, kp=2.0, ki=0.5, kd=4.0, smoothing=0.5, lam_max=100.0)
        assert s.i >= 0.0 and s.lam >= 0.0
    assert s.i == 0.0 and s.lam == 0.0
    assert pid(s, 50.0, 0.1, kp=2.0, ki=0.5, kd=4.0, smoothing=0.5, lam_max=3.0).lam == 3.0


def test_lagrangian_advantages_by_hand():
    reward = np.array([1.0, -1.0])
    cost = np.array([2.0, -2.0])  # std 2: whitened to [1, -1]
    # lam 3: (1 - 3) / 4 = -0.5 and (-1 + 3) / 4 = 0.5
    np.testing.assert_allclose(lagrangian_advantages(reward, cost, 3.0), [-0.5, 0.5])
    np.testing.assert_allclose(lagrangian_advantages(reward, cost, 0.0), reward)
    np.testing.assert_allclose(lagrangian_advantages(reward, np.zeros(2), 5.0), reward / 6)  # no cost at all


@pytest.mark.parametrize("algorithm", ["trpo_lag", "trpo_pid"])
def test_the_learner_logs_the_multiplier_its_rule_gives(algorithm):
    """Over four updates the logged lambda is the rule applied to the logged J_C (an oracle outside the learner),
    and the realized change of J_C is this batch's J_C minus the previous one's."""
    config = LearnerConfig(
        algorithm=algorithm, cost_limit=2.0, lagrangian_lr=0.3, pid_kp=0.2, pid_ki=0.1, pid_kd=0.5, **SMALL
    )
    learner = Learner(OBS_DIM, 1, config, seed=0)
    rng = np.random.default_rng(0)
    state = MultiplierState()
    previous = math.nan
    for _ in range(4):
        m = learner.update(rollout(learner.numpy_params(), 8, rng))
        if algorithm == "trpo_lag":
            state = gradient_ascent(state, m.j_c, config.cost_target, 0.3)
        else:
            state = pid(state, m.j_c, config.cost_target, 0.2, 0.1, 0.5, config.pid_smoothing, config.lambda_max)
            assert (m.lagrange_p, m.lagrange_i, m.lagrange_d) == (state.p, state.i, state.d)
        assert m.lagrange_lambda == state.lam
        if math.isnan(previous):
            assert math.isnan(m.j_c_change)
        else:
            assert m.j_c_change == pytest.approx(m.j_c - previous, abs=1e-12)
        previous = m.j_c
        log = m.to_log_dict()
        np.testing.assert_equal([log["lagrangian/lambda"], log["cpo/j_c_change"]], [state.lam, m.j_c_change])
    assert config.cost_target == 2.0  # no margin by default
    assert state.lam > 0  # the toy's first batches cost more than that


def test_other_learners_log_no_multiplier():
    m = Learner(OBS_DIM, 1, LearnerConfig(algorithm="cpo", **SMALL), seed=0).update(
        rollout(Learner(OBS_DIM, 1, LearnerConfig(**SMALL), seed=0).numpy_params(), 8, np.random.default_rng(0))
    )
    assert all(math.isnan(v) for v in (m.lagrange_lambda, m.lagrange_p, m.lagrange_i, m.lagrange_d))


@pytest.mark.parametrize("algorithm", ["trpo_lag", "trpo_pid"])
def test_resume_continues_the_multiplier_exactly(algorithm):
    """A learner restored after two updates makes the third exactly as the one that never stopped: the
    multiplier, its integral and smoothed cost, and the previous J_C are in the state."""
    config = LearnerConfig(algorithm=algorithm, cost_limit=2.0, lagrangian_lr=0.3, pid_kp=0.2, pid_ki=0.1, **SMALL)
    a = Learner(OBS_DIM, 1, config, seed=3)
    rng = np.random.default_rng(5)
    for _ in range(2):
        a.update(rollout(a.numpy_params(), 8, rng))
    b = Learner(OBS_DIM, 1, config, seed=3)
    b.load_state_dict(*learner_state_from_bytes(learner_state_to_bytes(*a.state_dict())))
    assert b.state.multiplier == a.state.multiplier and b.state.last_j_c == a.state.last_j_c
    batch = rollout(a.numpy_params(), 8, rng)
    ma, mb = a.update(batch), b.update(batch)
    untimed = [{k: v for k, v in m.to_log_dict().items() if not k.startswith("time/")} for m in (ma, mb)]
    np.testing.assert_equal(untimed[0], untimed[1])  # NaN (no CPO dual variables) equals NaN here
    for k, v in a.state_dict()[0].items():
        np.testing.assert_array_equal(v, b.state_dict()[0][k], err_msg=k)


def test_a_state_from_before_the_multiplier_still_loads():
    """Checkpoints written by commit 63ee6c6 and earlier have no multiplier and no previous J_C."""
    a = Learner(OBS_DIM, 1, LearnerConfig(**SMALL), seed=1)
    arrays, meta = a.state_dict()
    del meta["multiplier"], meta["last_j_c"]
    b = Learner(OBS_DIM, 1, LearnerConfig(**SMALL), seed=1)
    b.load_state_dict(arrays, meta)
    assert b.state.multiplier == MultiplierState() and math.isnan(b.state.last_j_c)
