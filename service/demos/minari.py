"""Minari datasets (e.g. D4RL/relocate/expert-v2) as a `DemoSet`; needs the optional `minari` extra."""

from __future__ import annotations

import importlib

import numpy as np

from service.demos.episodes import DemoSet, clip_actions, make_episode, success_from_obs


def load_minari(dataset_id: str, download: bool = False) -> DemoSet:
    """Read a Minari dataset (e.g. "D4RL/relocate/expert-v2") as a DemoSet; needs `dexsafe[minari]`.

    Minari episodes carry no MuJoCo initial state, so `init_state` is None for all of them.
    """
    try:
        minari = importlib.import_module("minari")
    except ImportError as e:
        raise ImportError(
            "loading Minari datasets needs the optional dependency minari: pip install 'dexsafe[minari]'"
        ) from e
    dataset = minari.load_dataset(dataset_id, download=download)
    episodes = []
    for ep in dataset.iterate_episodes():
        obs = np.asarray(ep.observations, dtype=np.float64)[: len(ep.actions)]  # Minari stores L+1 observations
        success = success_from_obs(obs)
        episodes.append(make_episode(obs, ep.actions, ep.rewards, None, success))
    metadata = {"generator": "minari", "source": dataset_id, "seed": None, "env_id": None}
    return clip_actions(DemoSet(episodes, metadata), f"minari:{dataset_id}")
