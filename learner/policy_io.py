"""A policy (or learner state) as bytes that can travel: safetensors arrays plus a JSON header, never pickle.

Layout: a standard safetensors file whose `__metadata__` holds one key, "dexsafe", a JSON object with the
format name and version, the caller's metadata and a SHA-256 of the array bytes. safetensors checks the
header and the data offsets; the checksum catches flipped bytes inside the tensor data, which it cannot.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

POLICY_FORMAT = "dexsafe-policy"
POLICY_VERSION = 1
#: Keys every policy's metadata must carry (written by `Learner.policy_metadata`).
POLICY_KEYS = ("obs_dim", "act_dim", "hidden", "activation")
_HEADER_KEY = "dexsafe"


def _digest(arrays: Mapping[str, NDArray[Any]]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.array(arrays[name], order="C", copy=None)  # not ascontiguousarray: it turns 0-d into 1-d
        h.update(name.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def arrays_to_bytes(arrays: Mapping[str, NDArray[Any]], metadata: Mapping[str, Any], kind: str, version: int) -> bytes:
    """Serialise named arrays and JSON-able metadata; `kind`/`version` are checked again on load."""
    contiguous = {k: np.array(v, order="C", copy=None) for k, v in arrays.items()}  # keeps 0-d arrays 0-d
    header = {"format": kind, "version": version, "sha256": _digest(contiguous), "metadata": dict(metadata)}
    return bytes(st_save(contiguous, metadata={_HEADER_KEY: json.dumps(header)}))


def arrays_from_bytes(data: bytes, kind: str, version: int) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """Inverse of `arrays_to_bytes`; ValueError for anything truncated, corrupted or of another kind."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ValueError(f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 8:
        raise ValueError(f"{kind}: {len(data)} bytes is too short to be a safetensors file (truncated?)")
    header_len = int.from_bytes(data[:8], "little")
    if header_len > len(data) - 8:
        raise ValueError(f"{kind}: header claims {header_len} bytes but only {len(data) - 8} follow (truncated?)")
    try:
        raw_header = json.loads(data[8 : 8 + header_len])
        header = json.loads(raw_header["__metadata__"][_HEADER_KEY])
        arrays = st_load(data)
    except Exception as exc:  # safetensors, json and key errors all mean the same thing here
        raise ValueError(f"{kind}: not a readable dexsafe safetensors blob ({type(exc).__name__}: {exc})") from exc
    if header.get("format") != kind or header.get("version") != version:
        raise ValueError(f"expected {kind} v{version}, got {header.get('format')!r} v{header.get('version')!r}")
    if _digest(arrays) != header.get("sha256"):
        raise ValueError(f"{kind}: array data does not match its checksum (corrupted in transit or on disk)")
    return dict(arrays), dict(header["metadata"])


def policy_to_bytes(params: Mapping[str, NDArray[Any]], metadata: Mapping[str, Any]) -> bytes:
    """A `numpy_params()` dict and its metadata (obs_dim, act_dim, hidden, activation, algorithm, ...)."""
    missing = [k for k in POLICY_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"policy metadata lacks {missing}; use Learner.policy_metadata()")
    return arrays_to_bytes(params, metadata, POLICY_FORMAT, POLICY_VERSION)


def policy_from_bytes(data: bytes) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """(params, metadata) from `policy_to_bytes`; ValueError if corrupted, truncated or inconsistent."""
    params, metadata = arrays_from_bytes(data, POLICY_FORMAT, POLICY_VERSION)
    missing = [k for k in POLICY_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"policy metadata lacks {missing}")
    w0 = params.get("layers.0.weight")
    if w0 is None or w0.shape[1] != metadata["obs_dim"] or params["log_std"].shape != (metadata["act_dim"],):
        raise ValueError("policy arrays do not match the obs_dim/act_dim in their metadata")
    return params, metadata


def save_policy(path: str | Path, params: Mapping[str, NDArray[Any]], metadata: Mapping[str, Any]) -> None:
    """Write `policy_to_bytes` to path (via a temporary file, so readers never see half a policy)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(policy_to_bytes(params, metadata))
    tmp.replace(path)


def load_policy(path: str | Path) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """(params, metadata) from a file written by `save_policy`."""
    return policy_from_bytes(Path(path).read_bytes())


LEARNER_STATE_FORMAT = "dexsafe-learner-state-file"
LEARNER_STATE_VERSION = 1


def learner_state_to_bytes(arrays: Mapping[str, NDArray[Any]], metadata: Mapping[str, Any]) -> bytes:
    """A `Learner.state_dict()` (arrays, metadata) as one checksummed safetensors blob, for checkpoints."""
    return arrays_to_bytes(arrays, metadata, LEARNER_STATE_FORMAT, LEARNER_STATE_VERSION)


def learner_state_from_bytes(data: bytes) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """Inverse of `learner_state_to_bytes`, for `Learner.load_state_dict(*...)`."""
    return arrays_from_bytes(data, LEARNER_STATE_FORMAT, LEARNER_STATE_VERSION)
