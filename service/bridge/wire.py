"""The signed policy message on `dexsafe/NAME/policy`: a fixed prefix, a JSON header, the policy, an HMAC.

    offset  size  field
    0       8     magic b"DXSFPOL\\0"
    8       1     wire format version (1)
    9       1     authentication: 0 none (`--insecure` only), 1 HMAC-SHA256
    10      4     header length H (little endian)
    14      4     policy length P (little endian)
    18      H     header: UTF-8 JSON (`PolicyHeader`)
    18+H    P     the policy: `learner.policy_io.policy_to_bytes` (safetensors, JSON metadata, SHA-256)
    18+H+P  32    HMAC-SHA256(key, bytes 0 .. 18+H+P), all zeros when unsigned

The tag covers every byte before it, so the header (version, run, scaling, settings) cannot be changed without
the key either. Nothing here is pickle: JSON and safetensors only. The checks run cheapest and most
fundamental first (layout, length, signature, then content), and each refusal names its `RejectReason`.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import struct
import time
from collections.abc import Mapping, Sequence
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, model_validator

from learner.policy_io import policy_from_bytes, policy_to_bytes
from service.bridge.config import KEY_ENV

MAGIC = b"DXSFPOL\x00"
WIRE_VERSION = 1
AUTH_NONE, AUTH_HMAC = 0, 1
TAG_LEN = 32
_PREFIX = struct.Struct("<8sBBII")
#: Far above a 2x32 policy (~20 kB) and the 2x128 ones (~100 kB); a bigger message is refused before hashing.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
#: The task's header is ~3 kB (two 39-float and two 30-float lists, 30 names); 1 MiB holds MAX_DIM-long lists.
MAX_HEADER_BYTES = 1024 * 1024
#: HMAC-SHA256's own block of security: shorter keys are refused (issue 37).
MIN_KEY_BYTES = 32


class RejectReason(StrEnum):
    """Why the bridge refused a policy message (counted per reason in its status)."""

    MALFORMED = "malformed"  # not this format: magic, wire version, or a header not exactly `PolicyHeader`
    TRUNCATED = "truncated"  # fewer (or more) bytes than the prefix announces
    UNSIGNED = "unsigned"  # no signature, and the bridge has a key
    BAD_SIGNATURE = "bad_signature"  # the HMAC does not match: tampered, or another key
    CORRUPT = "corrupt"  # signed, but the policy blob fails its own checks (safetensors, SHA-256)
    WRONG_ROBOT = "wrong_robot"  # addressed to another robot
    WRONG_SHAPE = "wrong_shape"  # observation or action dimensions other than the robot's
    INCOMPATIBLE = "incompatible"  # joints or action scaling other than the robot's
    STALE_VERSION = "stale_version"  # not newer than the running policy (a replay, or a publisher gone back)


class PolicyRejected(ValueError):
    def __init__(self, reason: RejectReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


#: A number in the header: finite (JSON has no NaN, but Python's json writes and reads it, and 1e400 is inf).
Finite = Annotated[float, Field(allow_inf_nan=False)]
_INT64 = 2**63 - 1
#: Dimensions far above the task's 39 -> 30, small enough that no list in a header is absurd.
MAX_DIM = 4096
_Name = Annotated[str, Field(min_length=1, max_length=64)]
_Scalar = StrictBool | StrictInt | Finite | Annotated[str, Field(max_length=256)] | None
#: A training setting (constraint or shield field): a JSON scalar or a short list of them.
_Setting = _Scalar | Annotated[list[_Scalar], Field(max_length=64)]
_Settings = Annotated[dict[_Name, _Setting], Field(max_length=64)]


class PolicyHeader(BaseModel):
    """What travels with the policy (JSON). Arrays are lists of floats: float32 values survive JSON exactly.

    Validated whole before anything reads it (issue 37: a signed `"version": "7"` was accepted and wedged the
    bridge): strict types (no "7" for 7, no 7.0 for 7, no true for 1), every key present and no other, every
    number finite and in range, every list and string bounded, the lists as long as the dimensions say."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    robot: str = Field(pattern=r"^[A-Za-z0-9_\-]+$", max_length=64)
    version: int = Field(ge=1, le=_INT64)  # strictly increasing per robot; the bridge refuses any not newer
    run: str = Field(max_length=4096)  # the source run (name and directory)
    iteration: int = Field(ge=0, le=_INT64)  # learner iterations behind this policy (0: behaviour cloning only)
    algorithm: str = Field(max_length=64)
    published_at: Finite = Field(ge=0)  # Unix time of publication (for the delivery latency)
    policy_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")  # of the policy blob
    obs_dim: int = Field(ge=1, le=MAX_DIM)
    act_dim: int = Field(ge=1, le=MAX_DIM)
    joints: list[_Name] = Field(max_length=MAX_DIM)  # the observation's first entries are these joints' positions
    obs_mean: list[Finite] = Field(max_length=MAX_DIM)  # observation normalisation: clip((obs - mean) / std, ±clip)
    obs_std: list[Annotated[float, Field(gt=0, allow_inf_nan=False)]] = Field(max_length=MAX_DIM)
    obs_clip: Finite = Field(gt=0)
    act_mean: list[Finite] = Field(max_length=MAX_DIM)  # action scaling: ctrl = act_mean + clip(a, -1, 1) * act_rng
    act_rng: list[Finite] = Field(max_length=MAX_DIM)
    constraint: _Settings  # the constraint and shield settings the policy was trained with
    shield: _Settings

    @model_validator(mode="after")
    def _lengths(self) -> PolicyHeader:
        if not len(self.obs_mean) == len(self.obs_std) == self.obs_dim:
            raise ValueError(f"obs_mean and obs_std need obs_dim = {self.obs_dim} entries each")
        if not len(self.act_mean) == len(self.act_rng) == self.act_dim:
            raise ValueError(f"act_mean and act_rng need act_dim = {self.act_dim} entries each")
        if len(self.joints) > self.obs_dim:
            raise ValueError(f"{len(self.joints)} joints for a {self.obs_dim}-D observation")
        return self

    @classmethod
    def from_json(cls, raw: bytes) -> PolicyHeader:
        """The header from its JSON bytes; ValueError (pydantic's ValidationError is one) if it is not exactly
        a header: not UTF-8 JSON, a key twice, NaN/Infinity, or anything the schema refuses."""
        return cls.model_validate(json.loads(raw, object_pairs_hook=_unique_keys, parse_constant=_no_constant))


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"a key given twice: {sorted(k for k in set(keys) if keys.count(k) > 1)}")
    return dict(pairs)


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


class PolicyMessage(NamedTuple):
    header: PolicyHeader
    params: dict[str, NDArray[Any]]
    metadata: dict[str, Any]
    signed: bool


# -- keys ---------------------------------------------------------------------------------------------------
def load_key(path: str | Path | None) -> bytes | None:
    """The HMAC key: the key file's bytes exactly, or else $DEXSAFE_BRIDGE_KEY's bytes exactly; None if neither.

    One encoding, none at all: the key is the file's raw bytes (`head -c 32 /dev/urandom > policy.key`), so
    any other signer that HMACs with the file's bytes agrees with dexsafe. Nothing is stripped: a random key
    ends in 0x0A or 0x0D one time in 128, and dropping it (as before issue 37) shortened the key silently.
    At least `MIN_KEY_BYTES`. Never from the command line: arguments are visible to every user (ps)."""
    if path is not None:
        try:
            key = Path(path).read_bytes()
        except OSError as e:
            raise ValueError(f"cannot read the key file {path}: {e.strerror}") from None
        source = f"the key file {path}"
        fix = f"make one with `head -c {MIN_KEY_BYTES} /dev/urandom > {path} && chmod 600 {path}`"
    elif os.environb.get(KEY_ENV.encode()):
        key, source = os.environb[KEY_ENV.encode()], f"${KEY_ENV}"
        fix = f"set it to at least {MIN_KEY_BYTES} random characters, e.g. `openssl rand -hex 32`, or use --key FILE"
    else:
        return None
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(
            f"{source} holds {len(key)} bytes; an HMAC key needs at least {MIN_KEY_BYTES} random bytes: {fix}, "
            "and give the same key to both ends"
        )
    return key


def _floats(values: NDArray[Any] | Sequence[float]) -> list[float]:
    return [float(v) for v in np.asarray(values).ravel()]


# -- encoding -----------------------------------------------------------------------------------------------
def make_header(
    params: Mapping[str, NDArray[Any]],
    metadata: Mapping[str, Any],
    *,
    robot: str,
    version: int,
    run: str,
    joints: Sequence[str],
    act_mean: NDArray[np.float64],
    act_rng: NDArray[np.float64],
    policy_sha256: str,
    published_at: float | None = None,
) -> PolicyHeader:
    """The header of a policy from `numpy_params()` and `policy_metadata()` (plus the run's settings)."""
    return PolicyHeader(
        robot=robot,
        version=int(version),
        run=run,
        iteration=int(metadata.get("iteration", 0)),
        algorithm=str(metadata.get("algorithm", "")),
        published_at=time.time() if published_at is None else float(published_at),
        policy_sha256=policy_sha256,
        obs_dim=int(metadata["obs_dim"]),
        act_dim=int(metadata["act_dim"]),
        joints=list(joints),
        obs_mean=_floats(params["obs_mean"]),
        obs_std=_floats(params["obs_std"]),
        obs_clip=float(np.asarray(params["obs_clip"])),
        act_mean=_floats(act_mean),
        act_rng=_floats(act_rng),
        constraint=dict(metadata.get("constraint", {})),
        shield=dict(metadata.get("shield", {})),
    )


def encode(header: PolicyHeader, policy_blob: bytes, key: bytes | None, *, auth: int | None = None) -> bytes:
    """The message for a header and a `policy_to_bytes` blob, signed with `key` (unsigned if None).

    `auth` overrides the flag byte (tests build a message that claims a signature it does not have)."""
    head = json.dumps(header.model_dump(), separators=(",", ":"), allow_nan=False).encode()
    flag = (AUTH_NONE if key is None else AUTH_HMAC) if auth is None else auth
    body = _PREFIX.pack(MAGIC, WIRE_VERSION, flag, len(head), len(policy_blob)) + head + policy_blob
    tag = bytes(TAG_LEN) if key is None else hmac.new(key, body, hashlib.sha256).digest()
    return body + tag


def encode_policy(
    params: Mapping[str, NDArray[Any]],
    metadata: Mapping[str, Any],
    key: bytes | None,
    **header_fields: Any,
) -> bytes:
    """`policy_to_bytes` + `make_header` + `encode` in one call."""
    blob = policy_to_bytes(params, metadata)
    header = make_header(params, metadata, policy_sha256=hashlib.sha256(blob).hexdigest(), **header_fields)
    return encode(header, blob, key)


# -- decoding -----------------------------------------------------------------------------------------------
def decode(data: bytes | bytearray | memoryview, key: bytes | None) -> PolicyMessage:
    """Check and unpack a message; `PolicyRejected` with its reason otherwise.

    key None is the bridge's `--insecure` mode: unsigned messages are accepted and signatures not checked."""
    data = bytes(data)
    if len(data) < _PREFIX.size or not data.startswith(MAGIC):
        if len(data) < _PREFIX.size and MAGIC.startswith(data[: len(MAGIC)]) and data:
            raise PolicyRejected(
                RejectReason.TRUNCATED, f"{len(data)} bytes, shorter than the {_PREFIX.size}-byte prefix"
            )
        raise PolicyRejected(RejectReason.MALFORMED, "not a dexsafe policy message (magic bytes differ)")
    if len(data) > MAX_MESSAGE_BYTES:
        raise PolicyRejected(RejectReason.MALFORMED, f"{len(data)} bytes is more than {MAX_MESSAGE_BYTES}")
    _, wire_version, auth, head_len, blob_len = _PREFIX.unpack_from(data)
    if wire_version != WIRE_VERSION:
        raise PolicyRejected(RejectReason.MALFORMED, f"wire format v{wire_version}, this bridge reads v{WIRE_VERSION}")
    expected = _PREFIX.size + head_len + blob_len + TAG_LEN
    if len(data) != expected:
        raise PolicyRejected(RejectReason.TRUNCATED, f"{len(data)} bytes where the prefix announces {expected}")
    body, tag = data[:-TAG_LEN], data[-TAG_LEN:]
    if auth not in (AUTH_NONE, AUTH_HMAC):
        raise PolicyRejected(RejectReason.MALFORMED, f"unknown authentication scheme {auth}")
    if key is not None:
        if auth == AUTH_NONE:
            raise PolicyRejected(RejectReason.UNSIGNED, "the message is not signed and this bridge has a key")
        if not hmac.compare_digest(hmac.new(key, body, hashlib.sha256).digest(), tag):
            raise PolicyRejected(
                RejectReason.BAD_SIGNATURE, "HMAC-SHA256 mismatch (tampered, or signed with another key)"
            )
    head = body[_PREFIX.size : _PREFIX.size + head_len]
    blob = body[_PREFIX.size + head_len :]
    if head_len > MAX_HEADER_BYTES:
        raise PolicyRejected(RejectReason.MALFORMED, f"a {head_len}-byte header is more than {MAX_HEADER_BYTES}")
    try:
        header = PolicyHeader.from_json(head)
    except (ValueError, TypeError, RecursionError) as e:
        raise PolicyRejected(RejectReason.MALFORMED, f"invalid header: {_first_line(e)}") from None
    if hashlib.sha256(blob).hexdigest() != header.policy_sha256:
        raise PolicyRejected(RejectReason.CORRUPT, "the policy's SHA-256 differs from the header's")
    try:
        params, metadata = policy_from_bytes(blob)
    except ValueError as e:
        raise PolicyRejected(RejectReason.CORRUPT, str(e)) from None
    _check_header_matches_arrays(header, params, metadata)
    return PolicyMessage(header, params, metadata, signed=auth == AUTH_HMAC)


def _first_line(e: BaseException) -> str:
    """A short reason: pydantic's errors name the field and what was wrong, one per line."""
    text = " ".join(str(e).split("\n")[:3])
    return text[:300]


def _check_header_matches_arrays(h: PolicyHeader, params: Mapping[str, NDArray[Any]], meta: Mapping[str, Any]) -> None:
    """The header's dimensions and normalisation are those of the arrays it travels with."""
    if (h.obs_dim, h.act_dim) != (meta["obs_dim"], meta["act_dim"]):
        raise PolicyRejected(
            RejectReason.WRONG_SHAPE,
            f"header says {h.obs_dim}/{h.act_dim} dims, the policy {meta['obs_dim']}/{meta['act_dim']}",
        )
    shapes = {name: np.shape(params[name]) if name in params else None for name in ("obs_mean", "obs_std", "obs_clip")}
    if shapes != {"obs_mean": (h.obs_dim,), "obs_std": (h.obs_dim,), "obs_clip": ()}:
        raise PolicyRejected(RejectReason.WRONG_SHAPE, f"the policy's normalisation arrays have shapes {shapes}")
    norm = (
        np.array_equal(np.asarray(h.obs_mean, dtype=np.float32), params["obs_mean"])
        and np.array_equal(np.asarray(h.obs_std, dtype=np.float32), params["obs_std"])
        and math.isclose(h.obs_clip, float(params["obs_clip"]))
    )
    if not norm:
        raise PolicyRejected(RejectReason.CORRUPT, "the header's observation normalisation differs from the policy's")


class RobotSpec(NamedTuple):
    """What a policy must match to run on this robot."""

    robot: str
    obs_dim: int
    act_dim: int
    joints: tuple[str, ...]
    act_mean: NDArray[np.float64]
    act_rng: NDArray[np.float64]


def check_compatible(msg: PolicyMessage, spec: RobotSpec) -> None:
    """`PolicyRejected` unless the policy is for this robot: name, every array's shape, joints, action scaling."""
    h, p = msg.header, msg.params
    if h.robot != spec.robot:
        raise PolicyRejected(RejectReason.WRONG_ROBOT, f"addressed to robot {h.robot!r}, this is {spec.robot!r}")
    if (h.obs_dim, h.act_dim) != (spec.obs_dim, spec.act_dim):
        raise PolicyRejected(
            RejectReason.WRONG_SHAPE,
            f"policy maps {h.obs_dim} -> {h.act_dim} dims, this robot {spec.obs_dim} -> {spec.act_dim}",
        )
    if not _layers_chain(p, spec.obs_dim, spec.act_dim):
        raise PolicyRejected(
            RejectReason.WRONG_SHAPE, f"the policy's arrays do not chain {spec.obs_dim} -> ... -> {spec.act_dim}"
        )
    if tuple(h.joints) != spec.joints:
        raise PolicyRejected(RejectReason.INCOMPATIBLE, "the policy's joint order differs from this robot's")
    if not (np.allclose(h.act_mean, spec.act_mean) and np.allclose(h.act_rng, spec.act_rng)):
        raise PolicyRejected(RejectReason.INCOMPATIBLE, "the policy's action scaling differs from this robot's")


def _layers_chain(p: Mapping[str, NDArray[Any]], obs_dim: int, act_dim: int) -> bool:
    """Every array has the shape the MLP obs_dim -> hidden... -> act_dim needs."""
    n_layers = sum(1 for k in p if k.startswith("layers.") and k.endswith(".weight"))
    try:
        width = obs_dim
        for i in range(n_layers):
            w, b = p[f"layers.{i}.weight"], p[f"layers.{i}.bias"]
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                return False
            width = w.shape[0]
        return (
            n_layers > 0
            and width == act_dim
            and p["obs_mean"].shape == p["obs_std"].shape == (obs_dim,)
            and p["log_std"].shape == (act_dim,)
        )
    except KeyError:
        return False
