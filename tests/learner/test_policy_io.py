"""The numpy twin of the policy, and the safetensors policy format (round trip, refusal of bad input)."""

import copy

import numpy as np
import pytest
import torch

from learner import Learner, LearnerConfig, NumpyPolicy
from learner.policy_io import (
    learner_state_from_bytes,
    learner_state_to_bytes,
    load_policy,
    policy_from_bytes,
    policy_to_bytes,
    save_policy,
)


def _learner() -> Learner:
    learner = Learner(39, 30, LearnerConfig(), seed=3)
    rng = np.random.default_rng(0)
    learner.policy.norm.update(rng.normal(2.0, 3.0, size=(500, 39)))  # non-trivial normaliser
    with torch.no_grad():
        for p in learner.policy.layers.parameters():
            p.normal_(0.0, 0.2)  # non-trivial weights (the output layer starts near zero)
    return learner


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numpy_twin_matches_torch(dtype):
    learner = _learner()
    obs = np.random.default_rng(1).normal(2.0, 6.0, size=(257, 39)).astype(np.float32)  # some get clipped
    # The float64 twin is compared with the policy in float64: float32 torch itself is only ~1e-6 accurate.
    policy = copy.deepcopy(learner.policy).double() if dtype == np.float64 else learner.policy
    with torch.no_grad():
        expected = policy(torch.from_numpy(obs).to(policy.log_std.dtype)).numpy()
    twin = NumpyPolicy(learner.numpy_params(), dtype=dtype)
    # float32 rounding differs with matmul blocking (thread count); 1e-6 relative to the output scale.
    np.testing.assert_allclose(twin.mean(obs), expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(twin.mean(obs[0]), expected[0], atol=1e-6)


def test_numpy_sample_log_prob_matches_torch():
    learner = _learner()
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(64, 39)).astype(np.float32)
    twin = NumpyPolicy(learner.numpy_params())
    sample = twin.sample(obs, np.random.default_rng(3))
    assert sample.actions.shape == (64, 30) and sample.log_prob.shape == (64,)
    with torch.no_grad():
        expected = learner.policy.log_prob(torch.from_numpy(obs), torch.from_numpy(sample.actions)).numpy()
    np.testing.assert_allclose(sample.log_prob, expected, rtol=1e-5, atol=1e-4)
    again = twin.sample(obs, np.random.default_rng(3))
    np.testing.assert_array_equal(again.actions, sample.actions)  # same rng seed, same actions


def test_numpy_policy_refuses_wrong_obs_dim():
    twin = NumpyPolicy(_learner().numpy_params())
    with pytest.raises(ValueError, match="39"):
        twin.mean(np.zeros((2, 38)))


def test_policy_bytes_round_trip(tmp_path):
    learner = _learner()
    params, meta = learner.numpy_params(), learner.policy_metadata()
    got_params, got_meta = policy_from_bytes(policy_to_bytes(params, meta))
    assert got_meta == meta
    assert set(got_params) == set(params)
    for k in params:
        np.testing.assert_array_equal(got_params[k], params[k])
    save_policy(tmp_path / "p.safetensors", params, meta)
    file_params, file_meta = load_policy(tmp_path / "p.safetensors")
    assert file_meta == meta and np.array_equal(file_params["log_std"], params["log_std"])


def test_corrupted_or_truncated_policy_is_refused():
    learner = _learner()
    blob = policy_to_bytes(learner.numpy_params(), learner.policy_metadata())
    for bad in (blob[: len(blob) // 2], blob[:5], b"", b"\x00" * 64):
        with pytest.raises(ValueError):
            policy_from_bytes(bad)
    flipped = bytearray(blob)
    flipped[-10] ^= 0xFF  # a byte inside the tensor data: only the checksum can notice
    with pytest.raises(ValueError, match="checksum"):
        policy_from_bytes(bytes(flipped))
    header = bytearray(blob)
    header[12] ^= 0xFF  # a byte inside the JSON header
    with pytest.raises(ValueError):
        policy_from_bytes(bytes(header))


def test_policy_metadata_is_required_and_kinds_are_not_mixed():
    learner = _learner()
    with pytest.raises(ValueError, match="metadata"):
        policy_to_bytes(learner.numpy_params(), {"obs_dim": 39})
    state = learner_state_to_bytes(*learner.state_dict())
    with pytest.raises(ValueError, match="dexsafe-policy"):
        policy_from_bytes(state)
    arrays, meta = learner_state_from_bytes(state)
    assert meta["obs_dim"] == 39 and "generator" in arrays
