"""The rollout workers' compiled forward pass (`NumpyPolicy(..., compiled=True)`) against the numpy one."""

import itertools

import numpy as np
import pytest

from learner.networks import NumpyPolicy


def _random_params(seed: int, hidden: tuple[int, ...] = (32, 32), obs_dim: int = 39, act_dim: int = 30):
    """Random weights of every layer (not the near-zero output layer of a fresh policy), a non-trivial normaliser
    (means of +-3, standard deviations 0.05 to 5) and clip 5, as `GaussianPolicy.numpy_params()` lays them out."""
    rng = np.random.default_rng(seed)
    sizes = [obs_dim, *hidden, act_dim]
    params = {
        "obs_mean": rng.uniform(-3.0, 3.0, obs_dim).astype(np.float32),
        "obs_std": np.exp(rng.uniform(np.log(0.05), np.log(5.0), obs_dim)).astype(np.float32),
        "obs_clip": np.array(5.0, dtype=np.float32),
        "log_std": rng.uniform(-1.0, 0.0, act_dim).astype(np.float32),
    }
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        params[f"layers.{i}.weight"] = (rng.standard_normal((b, a)) / np.sqrt(a)).astype(np.float32)
        params[f"layers.{i}.bias"] = (0.3 * rng.standard_normal(b)).astype(np.float32)
    return params


def _obs(seed: int, rows: int, params) -> np.ndarray:
    """float64 observations (as the environments give them) spread over +-8 normalised units, so that about a
    third of the entries are clipped at +-5."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-8.0, 8.0, (rows, params["obs_mean"].shape[0]))
    return params["obs_mean"] + z * params["obs_std"].astype(np.float64)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("rows", [1, 2, 7, 8, 33, 257])
def test_compiled_forward_pass_equals_the_numpy_one_bit_for_bit(dtype, rows):
    for seed in range(3):
        params = _random_params(seed)
        obs = _obs(100 + seed, rows, params)
        reference = NumpyPolicy(params, dtype=dtype)
        compiled = NumpyPolicy(params, dtype=dtype, compiled=True)
        expected = reference.mean(obs)
        got = compiled.mean(obs)
        assert got.dtype == expected.dtype == dtype and got.shape == (rows, 30)
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(compiled.mean(obs[0]), reference.mean(obs[0]))  # one observation, [D] -> [A]


def test_the_clip_and_the_normalisation_are_in_the_compiled_pass():
    """Entries beyond the clip give the clipped value's action exactly, and the normaliser's mean and std are used:
    the compiled pass on raw observations equals the numpy pass on observations already clipped by hand."""
    params = _random_params(7)
    compiled = NumpyPolicy(params, compiled=True)
    obs = _obs(8, 16, params)
    mean, std = params["obs_mean"].astype(np.float64), params["obs_std"].astype(np.float64)
    z = (obs - mean) / std
    assert (np.abs(z) > 5).mean() > 0.2  # the clip matters for these inputs
    # Far beyond the clip, an input moves nothing: 5.5 and 50 normalised units give the same action.
    far = obs.copy()
    far[np.abs(z) > 5.5] = (mean + np.sign(z) * 50 * std)[np.abs(z) > 5.5]
    np.testing.assert_array_equal(compiled.mean(far), compiled.mean(obs))
    # Against a float64 oracle written independently (normalise, clip, tanh MLP): float32 rounding only.
    h = np.clip(z, -5.0, 5.0)
    for i in range(3):
        h = h @ params[f"layers.{i}.weight"].astype(np.float64).T + params[f"layers.{i}.bias"]
        if i < 2:
            h = np.tanh(h)
    np.testing.assert_allclose(compiled.mean(obs), h, rtol=0, atol=2e-5)
    # A shifted normaliser is a different policy: the mean enters the pass.
    shifted = dict(params, obs_mean=params["obs_mean"] + np.float32(0.5))
    assert not np.array_equal(NumpyPolicy(shifted, compiled=True).mean(obs), compiled.mean(obs))


def test_compiled_rows_do_not_depend_on_their_batch():
    """An episode's actions must not depend on how many environments share the forward pass."""
    params = _random_params(3)
    compiled = NumpyPolicy(params, compiled=True)
    obs = _obs(4, 12, params)
    batch = compiled.mean(obs)
    for r in range(len(obs)):
        np.testing.assert_array_equal(compiled.mean(obs[r : r + 1])[0], batch[r])
    np.testing.assert_array_equal(compiled.mean(obs[3:9]), batch[3:9])


def test_compiled_pass_with_other_layer_sizes_and_non_finite_inputs():
    """Three hidden layers of other widths; a NaN observation gives NaN actions in both passes (np.clip keeps NaN)."""
    params = _random_params(5, hidden=(17, 64, 9), obs_dim=11, act_dim=4)
    obs = _obs(6, 9, params)
    obs[2, 3] = np.nan
    obs[4, 0] = np.inf
    expected = NumpyPolicy(params).mean(obs)
    got = NumpyPolicy(params, compiled=True).mean(obs)
    np.testing.assert_array_equal(got, expected)  # NaN positions equal too
    assert np.isnan(got[2]).all() and np.isfinite(got[4]).all()  # +inf is clipped to +5
