"""dexsafe's observation normaliser, exactly, as an RLlib env-to-module connector piece.

RLlib's default MLP module has no input normaliser; dexsafe's policy computes clip((obs - mean) / std, ±clip) in
float32 before its first layer. `ObsNormaliser` does the same arithmetic on each new observation and writes the
result into the episode (RLlib's `SingleAgentObservationPreprocessor`), so the EnvRunners' module and PPO's learner
both see dexsafe's normalised observations; the statistics stay fixed at the policy's (dexsafe's learners update
theirs each iteration; RLlib's own `MeanStdFilter` would start them from scratch). Use it through
`with_normaliser(config, params)`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from numpy.typing import NDArray
from ray.rllib.connectors.env_to_module.observation_preprocessor import SingleAgentObservationPreprocessor


def normalise(
    obs: NDArray[np.floating], mean: NDArray[np.float32], std: NDArray[np.float32], clip: float
) -> NDArray[np.float32]:
    """clip((obs - mean) / std, ±clip) in float32, rounded as `learner.networks.NumpyPolicy.mean` rounds it."""
    x = np.asarray(obs, dtype=np.float32)
    return np.clip((x - mean) / std, -clip, clip).astype(np.float32, copy=False)


class ObsNormaliser(SingleAgentObservationPreprocessor):
    """Each new observation replaced by dexsafe's normalised one (fixed statistics)."""

    def __init__(
        self,
        input_observation_space: gymnasium.Space | None = None,
        input_action_space: gymnasium.Space | None = None,
        *,
        mean: NDArray[np.floating],
        std: NDArray[np.floating],
        clip: float,
        **kwargs: Any,
    ) -> None:
        self.mean = np.asarray(mean, dtype=np.float32)
        self.std = np.asarray(std, dtype=np.float32)
        self.clip = float(clip)
        super().__init__(input_observation_space, input_action_space, **kwargs)

    def recompute_output_observation_space(
        self, input_observation_space: gymnasium.Space, input_action_space: gymnasium.Space
    ) -> gymnasium.Space:
        return gymnasium.spaces.Box(-self.clip, self.clip, shape=self.mean.shape, dtype=np.float32)

    def preprocess(self, observation: Any, episode: Any) -> Any:
        return normalise(observation, self.mean, self.std, self.clip)


class NormaliserFactory:
    """What `config.env_runners(env_to_module_connector=...)` takes: a picklable callable (env, spaces, device)
    -> the connector piece; it carries the statistics to every EnvRunner."""

    def __init__(self, params: Mapping[str, NDArray[np.floating]]) -> None:
        self.mean = np.asarray(params["obs_mean"], dtype=np.float32).copy()
        self.std = np.asarray(params["obs_std"], dtype=np.float32).copy()
        self.clip = float(np.asarray(params["obs_clip"]))

    def __call__(self, env: Any = None, spaces: Any = None, device: Any = None) -> ObsNormaliser:
        return ObsNormaliser(mean=self.mean, std=self.std, clip=self.clip)


def with_normaliser(config: Any, params: Mapping[str, NDArray[np.floating]]) -> Any:
    """`config` (an RLlib AlgorithmConfig) with dexsafe's normaliser of `params` as its env-to-module connector.

    Then load the policy with `load_into_algorithm(algo, params, fold=False)`: the module's first layer takes
    the normalised observations as dexsafe's does."""
    return config.env_runners(env_to_module_connector=NormaliserFactory(params))
