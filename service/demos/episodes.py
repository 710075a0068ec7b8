"""Demonstrations as data: one episode (`DemoEpisode`) and a list of them with their origin (`DemoSet`).

Every reader (`files`, `dapg`, `minari`) and the generator (`generate`) builds these, so the shapes are checked
in one place, and every reader clips actions to [-1, 1] the same way (`clip_actions`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.task.batch import ACT_DIM, GOAL_RADIUS, NQ, OBS_DIM, SUCCESS_MIN_STEPS

Array = NDArray[np.float64]

STATE_KEYS = ("qpos", "qvel", "obj_pos", "target_pos")
STATE_DIMS = {"qpos": NQ, "qvel": NQ, "obj_pos": 3, "target_pos": 3}


@dataclass(frozen=True)
class DemoEpisode:
    """One demonstration. Shapes: observations [L, 39], actions [L, 30], rewards [L].

    `init_state` holds qpos [36], qvel [36], obj_pos [3], target_pos [3] (None when the source lacks it).
    """

    observations: Array
    actions: Array
    rewards: Array
    init_state: dict[str, Array] | None
    success: bool
    seed: int = -1

    def __post_init__(self) -> None:
        n = len(self.observations)
        if self.observations.shape != (n, OBS_DIM):
            raise ValueError(f"observations must be [L, {OBS_DIM}], got {self.observations.shape}")
        if self.actions.shape != (n, ACT_DIM):
            raise ValueError(f"actions must be [L, {ACT_DIM}] with L = {n} observations, got {self.actions.shape}")
        if self.rewards.shape != (n,):
            raise ValueError(f"rewards must be [L] with L = {n}, got {self.rewards.shape}")
        if self.init_state is not None:
            for key, dim in STATE_DIMS.items():
                if key not in self.init_state:
                    raise ValueError(f"init_state lacks {key!r} (needs {', '.join(STATE_KEYS)})")
                if np.shape(self.init_state[key]) != (dim,):
                    raise ValueError(f"init_state[{key!r}] must be [{dim}], got {np.shape(self.init_state[key])}")

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def initial_state_dict(self) -> dict[str, Array]:
        """What `env.reset(options={"initial_state_dict": ...})` takes to replay this episode."""
        if self.init_state is None:
            raise ValueError("this episode has no initial state (its source did not record one)")
        return {k: np.array(v, dtype=np.float64) for k, v in self.init_state.items()}


@dataclass
class DemoSet:
    """A list of demonstrations and the metadata of where they came from."""

    episodes: list[DemoEpisode]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self) -> Iterator[DemoEpisode]:
        return iter(self.episodes)

    @property
    def num_steps(self) -> int:
        return sum(len(e) for e in self.episodes)

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    def flat(self) -> tuple[Array, Array]:
        """(observations [N, 39], actions [N, 30]) of all episodes back to back, for behaviour cloning."""
        if not self.episodes:
            return np.zeros((0, OBS_DIM)), np.zeros((0, ACT_DIM))
        return (
            np.concatenate([e.observations for e in self.episodes]),
            np.concatenate([e.actions for e in self.episodes]),
        )


def make_episode(
    observations: Any,
    actions: Any,
    rewards: Any,
    init_state: dict[str, Any] | None,
    success: bool,
    seed: int = -1,
) -> DemoEpisode:
    state = None
    if init_state is not None:
        state = {k: np.asarray(init_state[k], dtype=np.float64).reshape(-1) for k in STATE_KEYS if k in init_state}
    return DemoEpisode(
        observations=np.asarray(observations, dtype=np.float64),
        actions=np.asarray(actions, dtype=np.float64),
        rewards=np.asarray(rewards, dtype=np.float64).reshape(-1),
        init_state=state,
        success=bool(success),
        seed=int(seed),
    )


def clip_actions(demos: DemoSet, source: str) -> DemoSet:
    """Clip every action to [-1, 1] (the env's action space), warning with the count when any was outside."""
    outside = sum(int(np.count_nonzero(np.abs(e.actions) > 1.0)) for e in demos.episodes)
    if outside:
        total = sum(e.actions.size for e in demos.episodes)
        warnings.warn(
            f"{source}: clipped {outside} of {total} action components outside [-1, 1]",
            UserWarning,
            stacklevel=3,
        )
        demos.episodes = [
            DemoEpisode(e.observations, np.clip(e.actions, -1.0, 1.0), e.rewards, e.init_state, e.success, e.seed)
            for e in demos.episodes
        ]
    return demos


def success_from_obs(obs: Array) -> bool:
    """Episode success from relocate observations [L, 39], whose last three entries are ball - target."""
    return int(np.sum(np.linalg.norm(obs[:, -3:], axis=1) < GOAL_RADIUS)) > SUCCESS_MIN_STEPS
