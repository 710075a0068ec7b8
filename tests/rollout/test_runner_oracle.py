"""`RolloutRunner` against an oracle: each episode replayed alone in the Gymnasium environment, step by step."""

import numpy as np
import pytest

from learner.config import LearnerConfig
from learner.learner import Learner
from learner.networks import NumpyPolicy
from service.config import load_config
from service.rollout.runner import RolloutRunner, episode_seeds, make_envs

pytestmark = pytest.mark.mujoco

HORIZON = 30


def _oracle_episode(config, params, iteration: int, index: int, deterministic: bool):
    """Episode `index` of `iteration` as its definition says: the environment reset from the episode's seed, the
    policy's mean plus std x the episode's own standard normals (drawn at once, [horizon, 30], rounded to float32),
    one step at a time in a Gymnasium environment of its own, with the numpy forward pass."""
    env = make_envs(config, 1)[0]
    policy = NumpyPolicy(params)
    env_seed, noise_seed = episode_seeds(config.seed, iteration, index)
    noise = np.random.default_rng(noise_seed).standard_normal((HORIZON, 30)).astype(np.float32)
    obs, _ = env.reset(seed=env_seed)
    out: dict[str, list] = {"obs": [], "actions": [], "rewards": [], "costs": [], "violations": []}
    for t in range(HORIZON):
        action = policy.mean(obs[None])[0]
        if not deterministic:
            action = action + noise[t] * policy.std
        out["obs"].append(np.float32(obs))
        out["actions"].append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        out["rewards"].append(reward)
        out["costs"].append(info["cost"])
        out["violations"].append(info["violations"])
        assert not terminated
        if truncated:
            break
    assert truncated and t == HORIZON - 1
    out["last_obs"] = np.float32(obs)
    out["success"] = info["episode_success"]
    return out


@pytest.mark.parametrize("deterministic", [False, True])
def test_runner_episodes_equal_each_episode_stepped_alone(deterministic):
    """Three environments, seven episodes (waves of three, environments reused and parked at the end): every
    episode's observations, actions, rewards, costs and tallies equal the oracle's, bit for bit."""
    config = load_config(None, [f"env.horizon={HORIZON}", "seed=5"])
    learner = Learner(39, 30, LearnerConfig(init_log_std=0.0), seed=2)
    params = learner.numpy_params()
    rng = np.random.default_rng(9)
    for i in range(3):  # a policy whose actions vary with the observation (a fresh one's output layer is ~0)
        params[f"layers.{i}.weight"] = (rng.standard_normal(params[f"layers.{i}.weight"].shape) * 0.3).astype(
            np.float32
        )
    indices = [4, 0, 9, 2, 7, 1, 3]
    result = RolloutRunner(config, num_envs=3).run(params, 6, indices, deterministic=deterministic)
    assert [r.index for r in result.records] == indices
    assert result.steps == HORIZON * len(indices)
    for record in result.records:
        expected = _oracle_episode(config, params, 6, record.index, deterministic)
        episode = record.episode
        np.testing.assert_array_equal(episode.obs, np.array(expected["obs"]))
        np.testing.assert_array_equal(episode.actions, np.array(expected["actions"]))
        np.testing.assert_array_equal(episode.rewards, np.array(expected["rewards"]))
        np.testing.assert_array_equal(episode.costs, np.array(expected["costs"]))
        np.testing.assert_array_equal(episode.last_obs, expected["last_obs"])
        assert record.ret == float(np.sum(expected["rewards"])) and record.cost == float(np.sum(expected["costs"]))
        assert record.violations == sum(expected["violations"])
        assert record.violating_steps == sum(c > 0 for c in expected["costs"])
        assert record.success == expected["success"]
    assert np.ptp(np.array([r.episode.actions[0] for r in result.records]), axis=0).max() > 0.1  # not all alike
