"""The signed policy message: round trip, and every way a message is refused (no network, no MuJoCo)."""

from __future__ import annotations

import hashlib
import hmac
import struct

import numpy as np
import pytest
from bridge_helpers import KEY, make_policy
from hypothesis import given, settings
from hypothesis import strategies as st

from learner.policy_io import policy_to_bytes
from service.bridge import wire
from service.bridge.wire import PolicyRejected, RejectReason, RobotSpec

JOINTS = tuple(f"J{i}" for i in range(30))
ACT_MEAN = np.linspace(-0.5, 0.5, 30)
ACT_RNG = np.linspace(0.1, 1.0, 30)
SPEC = RobotSpec("hand1", 39, 30, JOINTS, ACT_MEAN, ACT_RNG)


def _fields(version: int = 1, robot: str = "hand1") -> dict:
    return {"robot": robot, "version": version, "run": "r", "joints": JOINTS, "act_mean": ACT_MEAN, "act_rng": ACT_RNG}


@pytest.fixture(scope="module")
def policy():
    return make_policy(seed=3)


@pytest.fixture(scope="module")
def message(policy):
    return wire.encode_policy(*policy, KEY, **_fields(version=7))


def _reason(data: bytes, key: bytes | None = KEY) -> RejectReason:
    with pytest.raises(PolicyRejected) as e:
        msg = wire.decode(data, key)
        wire.check_compatible(msg, SPEC)
    return e.value.reason


def test_round_trip_keeps_arrays_and_header(policy, message):
    params, meta = policy
    msg = wire.decode(message, KEY)
    wire.check_compatible(msg, SPEC)
    assert msg.signed and msg.header.version == 7 and msg.header.robot == "hand1"
    assert set(msg.params) == set(params)
    for name, value in params.items():
        np.testing.assert_array_equal(msg.params[name], value)
    # float32 normalisation and float64 scaling survive JSON exactly
    np.testing.assert_array_equal(np.asarray(msg.header.obs_mean, dtype=np.float32), params["obs_mean"])
    np.testing.assert_array_equal(np.asarray(msg.header.act_rng), ACT_RNG)
    assert msg.header.policy_sha256 == hashlib.sha256(policy_to_bytes(params, meta)).hexdigest()


def test_layout_is_prefix_header_policy_tag(policy, message):
    """The documented layout, read back by hand: the tag is HMAC-SHA256 of every byte before it."""
    magic, version, auth, head_len, blob_len = struct.unpack_from("<8sBBII", message)
    assert (magic, version, auth) == (b"DXSFPOL\x00", 1, 1)
    assert len(message) == 18 + head_len + blob_len + 32
    assert message[-32:] == hmac.new(KEY, message[:-32], hashlib.sha256).digest()
    assert message[18 + head_len : 18 + head_len + blob_len] == policy_to_bytes(*policy)


def test_tampered_policy_byte_is_a_bad_signature(message):
    data = bytearray(message)
    data[-100] ^= 0x01  # inside the policy's arrays
    assert _reason(bytes(data)) is RejectReason.BAD_SIGNATURE


def test_tampered_header_is_a_bad_signature(message):
    tampered = message.replace(b'"version":7', b'"version":9')
    assert tampered != message
    assert _reason(tampered) is RejectReason.BAD_SIGNATURE


def test_other_key_is_a_bad_signature(message):
    assert _reason(message, key=b"another-key-of-enough-length") is RejectReason.BAD_SIGNATURE


def test_unsigned_is_refused_with_a_key_and_accepted_insecure(policy):
    unsigned = wire.encode_policy(*policy, None, **_fields())
    assert _reason(unsigned) is RejectReason.UNSIGNED
    msg = wire.decode(unsigned, None)
    assert not msg.signed


def test_claimed_signature_without_key_is_still_checked_when_keyed(policy):
    """A message that says 'signed' but carries a zero tag fails the HMAC, not 'unsigned'."""
    params, meta = policy
    blob = policy_to_bytes(params, meta)
    header = wire.make_header(params, meta, policy_sha256=hashlib.sha256(blob).hexdigest(), **_fields())
    forged = wire.encode(header, blob, None, auth=wire.AUTH_HMAC)
    assert _reason(forged) is RejectReason.BAD_SIGNATURE


@pytest.mark.parametrize("cut", [1, 32, 500, 10])
def test_truncated(message, cut):
    assert _reason(message[:-cut]) is RejectReason.TRUNCATED


def test_truncated_prefix_and_garbage():
    assert _reason(b"DXSFPOL\x00\x01") is RejectReason.TRUNCATED
    assert _reason(b"PK\x03\x04 a zip file, not a policy") is RejectReason.MALFORMED
    assert _reason(b"") is RejectReason.MALFORMED


def test_signed_but_corrupt_blob(policy):
    """Signed by the key holder, but the policy bytes do not match the header's SHA-256."""
    params, meta = policy
    blob = policy_to_bytes(params, meta)
    header = wire.make_header(params, meta, policy_sha256="0" * 64, **_fields())
    assert _reason(wire.encode(header, blob, KEY)) is RejectReason.CORRUPT


def test_wrong_shape_is_refused_even_when_signed():
    params, meta = make_policy(seed=1, obs_dim=40)
    assert _reason(wire.encode_policy(params, meta, KEY, **_fields())) is RejectReason.WRONG_SHAPE


def test_wrong_robot_and_incompatible_scaling(policy):
    assert _reason(wire.encode_policy(*policy, KEY, **_fields(robot="hand2"))) is RejectReason.WRONG_ROBOT
    fields = _fields() | {"act_rng": ACT_RNG * 2}
    assert _reason(wire.encode_policy(*policy, KEY, **fields)) is RejectReason.INCOMPATIBLE


@settings(max_examples=60, deadline=None)
@given(position=st.integers(min_value=0), bit=st.integers(min_value=0, max_value=7))
def test_any_flipped_bit_is_refused(message, position, bit):
    data = bytearray(message)
    data[position % len(data)] ^= 1 << bit
    with pytest.raises(PolicyRejected):
        wire.check_compatible(wire.decode(bytes(data), KEY), SPEC)


def test_key_sources(tmp_path, monkeypatch):
    monkeypatch.delenv(wire.KEY_ENV, raising=False)
    assert wire.load_key(None) is None
    path = tmp_path / "key"
    path.write_bytes(KEY + b"\n")
    assert wire.load_key(path) == KEY  # the trailing newline of an editor is not part of the key
    monkeypatch.setenv(wire.KEY_ENV, "k" * 20)
    assert wire.load_key(None) == b"k" * 20
    path.write_bytes(b"short")
    with pytest.raises(ValueError, match="at least 16"):
        wire.load_key(path)
    with pytest.raises(ValueError, match="cannot read"):
        wire.load_key(tmp_path / "missing")
