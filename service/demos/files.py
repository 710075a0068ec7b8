"""dexsafe's demonstration files: `save_demos` and `load_demos` (which also reads the DAPG pickles).

File format (version 1; the same arrays in either container, chosen by the file's extension):
- `.npz`, written with `np.savez_compressed` and read with `allow_pickle=False`; the metadata is a JSON
  string in the 0-d unicode array `metadata`;
- `.safetensors`, the metadata JSON under the header key `dexsafe`.
Arrays (E episodes, N = sum of their lengths L_e; every float array float64):

    observations     [N, 39]   obs before each action, episodes back to back
    actions          [N, 30]   action taken, in [-1, 1]
    rewards          [N]       reward of that step
    lengths          [E] int64 steps of each episode (its slice of the arrays above)
    init_qpos        [E, 36]   \\
    init_qvel        [E, 36]    | the state right after reset, as `set_env_state` / reset's
    init_obj_pos     [E, 3]     | options={"initial_state_dict": ...} take it; NaN where unknown
    init_target_pos  [E, 3]    /
    has_init_state   [E] bool  false for sources without initial states (Minari)
    success          [E] bool  episode success: more than 25 steps with |ball - target| < 0.1
    seeds            [E] int64 reset seed of the episode, -1 where unknown

Metadata keys: format ("dexsafe-demos"), format_version, generator, seed, env_id, plus free-form extras.

`load_demos` also reads the DAPG authors' demonstration pickles (`service.demos.dapg`, through an unpickler
that only rebuilds numpy arrays); `service.demos.minari` reads Minari datasets. Every loader returns a
`DemoSet` and clips actions to [-1, 1], saying how many it clipped in a warning.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.demos.dapg import load_dapg_pickle
from service.demos.episodes import STATE_DIMS, STATE_KEYS, Array, DemoSet, clip_actions, make_episode

FORMAT = "dexsafe-demos"
FORMAT_VERSION = 1
ARRAY_KEYS = (
    "observations",
    "actions",
    "rewards",
    "lengths",
    "init_qpos",
    "init_qvel",
    "init_obj_pos",
    "init_target_pos",
    "has_init_state",
    "success",
    "seeds",
)


def _to_arrays(demos: DemoSet) -> dict[str, NDArray[Any]]:
    eps = demos.episodes
    obs, act = demos.flat()

    def state(key: str) -> Array:
        rows = [e.init_state[key] if e.init_state is not None else np.full(STATE_DIMS[key], np.nan) for e in eps]
        return np.asarray(rows, dtype=np.float64).reshape(len(eps), STATE_DIMS[key])

    return {
        "observations": obs,
        "actions": act,
        "rewards": np.concatenate([e.rewards for e in eps]) if eps else np.zeros(0),
        "lengths": np.array([len(e) for e in eps], dtype=np.int64),
        **{f"init_{k}": state(k) for k in STATE_KEYS},
        "has_init_state": np.array([e.init_state is not None for e in eps], dtype=bool),
        "success": np.array([e.success for e in eps], dtype=bool),
        "seeds": np.array([e.seed for e in eps], dtype=np.int64),
    }


def _from_arrays(arrays: dict[str, NDArray[Any]], metadata: dict[str, Any], path: Path) -> DemoSet:
    missing = [k for k in ARRAY_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: not a dexsafe demo file, missing arrays {missing}")
    if metadata.get("format") != FORMAT:
        raise ValueError(f"{path}: metadata format is {metadata.get('format')!r}, expected {FORMAT!r}")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: demo format version {metadata.get('format_version')!r}; "
            f"this dexsafe reads version {FORMAT_VERSION}"
        )
    lengths = arrays["lengths"]
    if int(lengths.sum()) != len(arrays["observations"]):
        raise ValueError(
            f"{path}: episode lengths sum to {int(lengths.sum())}, but there are "
            f"{len(arrays['observations'])} observations"
        )
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    episodes = []
    for i in range(len(lengths)):
        sl = slice(int(bounds[i]), int(bounds[i + 1]))
        state = {k: arrays[f"init_{k}"][i] for k in STATE_KEYS} if arrays["has_init_state"][i] else None
        episodes.append(
            make_episode(
                arrays["observations"][sl],
                arrays["actions"][sl],
                arrays["rewards"][sl],
                state,
                bool(arrays["success"][i]),
                int(arrays["seeds"][i]),
            )
        )
    return DemoSet(episodes, metadata)


def save_demos(path: str | Path, demos: DemoSet) -> Path:
    """Write `demos` to `path` (.npz or .safetensors; see the module docstring for the layout)."""
    path = Path(path)
    metadata = {**demos.metadata, "format": FORMAT, "format_version": FORMAT_VERSION}
    arrays = _to_arrays(demos)
    text = json.dumps(metadata, sort_keys=True)
    if path.suffix == ".npz":
        with path.open("wb") as f:
            np.savez_compressed(f, **{"metadata": np.array(text), **arrays})  # type: ignore[arg-type]  # numpy's stub
    elif path.suffix == ".safetensors":
        from safetensors.numpy import save_file

        save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(path), metadata={"dexsafe": text})
    else:
        raise ValueError(f"demo file must end in .npz or .safetensors, got {path.name!r}")
    return path


def _sniff(path: Path) -> str:
    """Container of a file by its first bytes: 'npz', 'pickle', 'safetensors' or 'unknown'."""
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith(b"PK\x03\x04"):
        return "npz"
    # safetensors: an 8-byte little-endian header length, then the JSON header
    if len(head) >= 9 and head[8:9] == b"{" and int.from_bytes(head[:8], "little") < 100_000_000:
        return "safetensors"
    if head[:1] == b"\x80" and 2 <= head[1] <= pickle.HIGHEST_PROTOCOL:  # PROTO opcode, protocols 2+
        return "pickle"
    return "unknown"


def load_demos(path: str | Path) -> DemoSet:
    """Read a dexsafe demo file (.npz, .safetensors) or a DAPG demonstration pickle (.pkl, .pickle).

    The container is recognised by its content, so a misnamed file still loads; anything else is a ValueError.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"demo file {path} does not exist")
    kind = _sniff(path)
    if kind == "pickle" or path.suffix in (".pkl", ".pickle"):
        return load_dapg_pickle(path)
    if kind == "npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except ValueError as e:  # object arrays need pickle, which we refuse
            raise ValueError(f"{path}: the npz holds object arrays, which dexsafe does not unpickle ({e})") from e
        except (zipfile.BadZipFile, EOFError, OSError) as e:  # a truncated or corrupted archive
            raise ValueError(f"{path}: unreadable npz file ({type(e).__name__}: {e})") from None
        if "metadata" not in arrays:
            raise ValueError(f"{path}: not a dexsafe demo file (npz without a 'metadata' entry)")
        metadata = json.loads(str(arrays.pop("metadata")))
    elif kind == "safetensors":
        from safetensors import safe_open

        try:
            with safe_open(str(path), framework="numpy") as f:
                arrays = {k: f.get_tensor(k) for k in f.keys()}
                header = f.metadata() or {}
        except Exception as e:
            raise ValueError(f"{path}: unreadable safetensors file ({e})") from e
        if "dexsafe" not in header:
            raise ValueError(f"{path}: safetensors file without dexsafe metadata (header key 'dexsafe')")
        metadata = json.loads(header["dexsafe"])
    else:
        raise ValueError(f"{path}: unrecognised demo file (expected a dexsafe .npz/.safetensors file or a DAPG pickle)")
    return clip_actions(_from_arrays(arrays, metadata, path), str(path))
