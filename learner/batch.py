"""What crosses from the rollout service into the learner: per-episode numpy arrays, and the flat batch.

The rollout service never needs torch: it fills `Episode`s from its workers and calls `Batch.from_episodes`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray


class Episode(NamedTuple):
    """One trajectory of L steps, as a rollout worker records it.

    obs[L, D] are the observations the actions were taken in, actions[L, A] the (unclipped) sampled actions,
    rewards[L] and costs[L] per step. last_obs[D] is the observation after the final action: the learner
    bootstraps from V(last_obs) when the episode was cut by the time limit (terminated=False), and uses 0 when
    the episode ended in a terminal state (terminated=True).
    """

    obs: NDArray[np.floating]
    actions: NDArray[np.floating]
    rewards: NDArray[np.floating]
    costs: NDArray[np.floating]
    last_obs: NDArray[np.floating]
    terminated: bool


class Batch(NamedTuple):
    """T steps from E episodes, concatenated in episode order.

    obs[T, D] float32, actions[T, A] float32, rewards[T] float64, costs[T] float64,
    episode_lengths[E] int64 (sum = T), last_obs[E, D] float32, terminated[E] bool.
    """

    obs: NDArray[np.float32]
    actions: NDArray[np.float32]
    rewards: NDArray[np.float64]
    costs: NDArray[np.float64]
    episode_lengths: NDArray[np.int64]
    last_obs: NDArray[np.float32]
    terminated: NDArray[np.bool_]

    @property
    def num_steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.episode_lengths.shape[0])

    @property
    def episode_ends(self) -> NDArray[np.bool_]:
        """[T] True at the last step of each episode."""
        ends = np.zeros(self.num_steps, dtype=bool)
        ends[np.cumsum(self.episode_lengths) - 1] = True
        return ends

    @property
    def episode_index(self) -> NDArray[np.int64]:
        """[T] index of the episode each step belongs to."""
        return np.repeat(np.arange(self.num_episodes, dtype=np.int64), self.episode_lengths)

    @classmethod
    def from_episodes(cls, episodes: Sequence[Episode]) -> Batch:
        """Concatenate episodes; raises ValueError naming the episode whose shapes or values are wrong."""
        if len(episodes) == 0:
            raise ValueError("Batch.from_episodes needs at least one episode, got none")
        obs_dim = np.asarray(episodes[0].obs).shape[-1]
        act_dim = np.asarray(episodes[0].actions).shape[-1]
        for i, ep in enumerate(episodes):
            length = np.asarray(ep.obs).shape[0] if np.ndim(ep.obs) == 2 else -1
            expected = {
                "obs": (length, obs_dim),
                "actions": (length, act_dim),
                "rewards": (length,),
                "costs": (length,),
                "last_obs": (obs_dim,),
            }
            for name, shape in expected.items():
                got = np.shape(getattr(ep, name))
                if length < 1 or got != shape:
                    raise ValueError(
                        f"episode {i}: {name} has shape {got}, expected {shape} "
                        f"(L >= 1 steps, obs_dim {obs_dim}, act_dim {act_dim} taken from episode 0)"
                    )
        batch = cls(
            obs=np.concatenate([ep.obs for ep in episodes]).astype(np.float32, copy=False),
            actions=np.concatenate([ep.actions for ep in episodes]).astype(np.float32, copy=False),
            rewards=np.concatenate([ep.rewards for ep in episodes]).astype(np.float64, copy=False),
            costs=np.concatenate([ep.costs for ep in episodes]).astype(np.float64, copy=False),
            episode_lengths=np.array([len(ep.rewards) for ep in episodes], dtype=np.int64),
            last_obs=np.stack([ep.last_obs for ep in episodes]).astype(np.float32, copy=False),
            terminated=np.array([bool(ep.terminated) for ep in episodes], dtype=bool),
        )
        batch.validate()
        return batch

    def validate(self, obs_dim: int | None = None, act_dim: int | None = None) -> None:
        """Raise ValueError if shapes disagree, lengths do not add up, or any value is not finite."""
        t = self.num_steps
        if self.obs.ndim != 2 or self.actions.ndim != 2 or self.actions.shape[0] != t:
            raise ValueError(f"obs must be [T, D] and actions [T, A], got {self.obs.shape} and {self.actions.shape}")
        if self.rewards.shape != (t,) or self.costs.shape != (t,):
            raise ValueError(f"rewards and costs must be [T={t}], got {self.rewards.shape} and {self.costs.shape}")
        e = self.num_episodes
        if self.last_obs.shape != (e, self.obs.shape[1]) or self.terminated.shape != (e,):
            raise ValueError(
                f"last_obs must be [E={e}, D={self.obs.shape[1]}] and terminated [E], "
                f"got {self.last_obs.shape} and {self.terminated.shape}"
            )
        if np.any(self.episode_lengths < 1) or int(self.episode_lengths.sum()) != t:
            raise ValueError(f"episode_lengths must be >= 1 and sum to T={t}, got sum {self.episode_lengths.sum()}")
        if obs_dim is not None and self.obs.shape[1] != obs_dim:
            raise ValueError(f"batch observations have {self.obs.shape[1]} dims, the learner expects {obs_dim}")
        if act_dim is not None and self.actions.shape[1] != act_dim:
            raise ValueError(f"batch actions have {self.actions.shape[1]} dims, the learner expects {act_dim}")
        for name in ("obs", "actions", "rewards", "costs", "last_obs"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"batch {name} contains NaN or inf")
