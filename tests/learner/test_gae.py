"""GAE against hand-computed values (the arithmetic is in the comments) and simple identities."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from learner.gae import bootstrap_next_values, gae

REWARDS = np.array([1.0, 0.0, 2.0, 1.0])
VALUES = np.array([0.5, 1.0, 0.5, 1.0])
LAST_VALUE = 2.0
GAMMA, LAM = 0.9, 0.5  # gamma * lam = 0.45


def _one_episode(terminated: bool) -> tuple[np.ndarray, np.ndarray]:
    next_values = bootstrap_next_values(VALUES, np.array([4]), np.array([LAST_VALUE]), np.array([terminated]))
    ends = np.array([False, False, False, True])
    return gae(REWARDS, VALUES, next_values, ends, GAMMA, LAM)


def test_gae_truncated_episode_bootstraps_from_last_value():
    adv, ret = _one_episode(terminated=False)
    # delta_3 = 1 + 0.9*2.0 - 1.0 = 1.8        (time limit: bootstrap from V(last_obs) = 2.0)
    # delta_2 = 2 + 0.9*1.0 - 0.5 = 2.4
    # delta_1 = 0 + 0.9*0.5 - 1.0 = -0.55
    # delta_0 = 1 + 0.9*1.0 - 0.5 = 1.4
    # A_3 = 1.8
    # A_2 = 2.4 + 0.45*1.8 = 3.21
    # A_1 = -0.55 + 0.45*3.21 = 0.8945
    # A_0 = 1.4 + 0.45*0.8945 = 1.802525
    np.testing.assert_allclose(adv, [1.802525, 0.8945, 3.21, 1.8], rtol=1e-12)
    np.testing.assert_allclose(ret, adv + VALUES, rtol=1e-12)


def test_gae_terminated_episode_uses_zero_after_the_end():
    adv, _ = _one_episode(terminated=True)
    # delta_3 = 1 + 0 - 1.0 = 0                 (terminal state: no future value)
    # A_3 = 0;  A_2 = 2.4;  A_1 = -0.55 + 0.45*2.4 = 0.53;  A_0 = 1.4 + 0.45*0.53 = 1.6385
    np.testing.assert_allclose(adv, [1.6385, 0.53, 2.4, 0.0], rtol=1e-12, atol=1e-15)


def test_gae_restarts_at_episode_boundaries():
    # Two 2-step episodes; the first is cut by the time limit with V(last_obs) = 3.0, the second terminates.
    lengths = np.array([2, 2])
    next_values = bootstrap_next_values(VALUES, lengths, np.array([3.0, 99.0]), np.array([False, True]))
    np.testing.assert_allclose(next_values, [1.0, 3.0, 1.0, 0.0])
    adv, _ = gae(REWARDS, VALUES, next_values, np.array([False, True, False, True]), GAMMA, LAM)
    # episode 1: delta_1 = 0 + 0.9*3.0 - 1.0 = 1.7;  delta_0 = 1 + 0.9*1.0 - 0.5 = 1.4
    #            A_1 = 1.7;  A_0 = 1.4 + 0.45*1.7 = 2.165
    # episode 2: delta_3 = 1 - 1.0 = 0;  delta_2 = 2 + 0.9*1.0 - 0.5 = 2.4;  A_3 = 0;  A_2 = 2.4
    np.testing.assert_allclose(adv, [2.165, 1.7, 2.4, 0.0], rtol=1e-12, atol=1e-15)


def test_gae_rejects_batch_not_ending_an_episode():
    with pytest.raises(ValueError, match="episode_ends"):
        gae(REWARDS, VALUES, VALUES, np.array([False, True, False, False]), GAMMA, LAM)


@settings(max_examples=30, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 6), min_size=1, max_size=4),
    seed=st.integers(0, 2**16),
    gamma=st.floats(0.5, 1.0),
)
def test_lambda_one_returns_are_discounted_reward_to_go(lengths, seed, gamma):
    """With lam = 1, returns = sum_k gamma^k r_{t+k} + gamma^(L-t) V(last_obs), whatever V is."""
    rng = np.random.default_rng(seed)
    t = sum(lengths)
    rewards, values = rng.normal(size=t), rng.normal(size=t)
    last, terminated = rng.normal(size=len(lengths)), rng.random(len(lengths)) < 0.5
    lengths_a = np.array(lengths)
    next_values = bootstrap_next_values(values, lengths_a, last, terminated)
    ends = np.zeros(t, dtype=bool)
    ends[np.cumsum(lengths_a) - 1] = True
    _, ret = gae(rewards, values, next_values, ends, gamma, 1.0)
    start = 0
    for e, length in enumerate(lengths):
        for i in range(length):
            tail = 0.0 if terminated[e] else gamma ** (length - i) * last[e]
            expected = sum(gamma**k * rewards[start + i + k] for k in range(length - i)) + tail
            assert ret[start + i] == pytest.approx(expected, rel=1e-9, abs=1e-9)
        start += length
