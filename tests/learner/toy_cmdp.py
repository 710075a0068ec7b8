"""A tiny constrained MDP for learner tests (numpy only, no physics).

Episodes of L = 10 steps; obs = [t / L, two noise features]; one action a. Reward -(a - 1)^2 (best at a = 1),
cost max(a, 0) per step. So per episode: TRPO (cost ignored) drives a -> 1, cost ~ 10; TRPO-RP maximises
-(a - 1)^2 - a, i.e. a -> 0.5, cost ~ 5; CPO with limit 2 must hold a near 0.2, cost ~ 2.
"""

from __future__ import annotations

import numpy as np

from learner import Batch, Episode, Learner, NumpyPolicy

LENGTH = 10
OBS_DIM = 3


def rollout(params: dict[str, np.ndarray], episodes: int, rng: np.random.Generator) -> Batch:
    policy = NumpyPolicy(params)
    t = np.repeat((np.arange(LENGTH) / LENGTH)[None, :, None], episodes, axis=0)
    obs = np.concatenate([t, rng.normal(size=(episodes, LENGTH, 2))], axis=2).astype(np.float32)
    actions = policy.sample(obs.reshape(-1, OBS_DIM), rng).actions.reshape(episodes, LENGTH, 1)
    a = actions[..., 0].astype(np.float64)
    rewards, costs = -((a - 1.0) ** 2), np.maximum(a, 0.0)
    last = np.concatenate([np.ones((episodes, 1)), rng.normal(size=(episodes, 2))], axis=1).astype(np.float32)
    return Batch.from_episodes(
        [Episode(obs[i], actions[i], rewards[i], costs[i], last[i], False) for i in range(episodes)]
    )


def train(learner: Learner, iterations: int, episodes: int, seed: int) -> list[float]:
    """Run `iterations` updates; return the mean episode cost of each batch."""
    rng = np.random.default_rng(seed)
    history = []
    for _ in range(iterations):
        batch = rollout(learner.numpy_params(), episodes, rng)
        metrics = learner.update(batch)
        history.append(metrics.mean_episode_cost)
    return history


def expected_episode_cost(params: dict[str, np.ndarray], seed: int = 123, episodes: int = 2000) -> float:
    """Monte-Carlo estimate of the policy's per-episode cost."""
    batch = rollout(params, episodes, np.random.default_rng(seed))
    return float(batch.costs.sum() / episodes)
