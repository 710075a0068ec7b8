"""The behaviour-cloned start that dexsafe's learners begin from, made without a run directory."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from learner.learner import Learner
from service.config import RunConfig
from service.demos.cache import resolve_demos
from service.task import ACT_DIM, OBS_DIM


def bc_start_params(config: RunConfig) -> dict[str, NDArray[np.float32]]:
    """The policy a dexsafe run of `config` trains from, as numpy parameters: the learner seeded with
    `config.seed`, behaviour-cloned on `config.demos` with `config.bc` (as `service.training.driver.start_run`
    does). ValueError if `config.bc.enabled` is false."""
    if not config.bc.enabled:
        raise ValueError("bc.enabled is false: there is no behaviour-cloned start (use a fresh RLlib module)")
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
    obs, actions = resolve_demos(config).flat()
    learner.behaviour_clone(obs, actions, config.bc)
    return learner.numpy_params()
