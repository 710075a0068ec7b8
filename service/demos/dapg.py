"""The DAPG authors' demonstration pickles (a list of dicts per file), read through the restricted unpickler."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from service.demos.episodes import STATE_KEYS, DemoSet, clip_actions, make_episode, success_from_obs
from service.demos.unpickle import UnsafePickleError, safe_unpickle


def load_dapg_pickle(path: str | Path) -> DemoSet:
    """Read a DAPG demonstration pickle: a list of dicts with observations, actions, rewards, init_state_dict.

    Episode success is recomputed from the observations (their last 3 entries are ball - target).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"demo file {path} does not exist")
    try:
        raw = safe_unpickle(path.read_bytes())
    except UnsafePickleError as e:
        raise UnsafePickleError(f"{path}: {e}") from None
    except Exception as e:  # a truncated or garbled pickle fails in any of the unpickler's ways
        raise ValueError(f"{path}: not a readable pickle ({type(e).__name__}: {e})") from None
    if not isinstance(raw, list) or not all(isinstance(p, dict) for p in raw):
        raise ValueError(f"{path}: a DAPG demo pickle holds a list of dicts, got {type(raw).__name__}")
    episodes = []
    for i, p in enumerate(raw):
        missing = [k for k in ("observations", "actions", "rewards") if k not in p]
        if missing:
            raise ValueError(f"{path}: episode {i} lacks {missing}")
        state = p.get("init_state_dict")
        if state is not None and not all(k in state for k in STATE_KEYS):
            raise ValueError(f"{path}: episode {i}'s init_state_dict lacks some of {STATE_KEYS}")
        obs = np.asarray(p["observations"], dtype=np.float64)
        success = success_from_obs(obs) if obs.ndim == 2 else False
        episodes.append(make_episode(obs, p["actions"], p["rewards"], state, success))
    metadata = {"generator": "dapg", "source": str(path), "seed": None, "env_id": None}
    return clip_actions(DemoSet(episodes, metadata), str(path))
