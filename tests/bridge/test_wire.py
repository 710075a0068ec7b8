"""The signed policy message: round trip, and every way a message is refused (no network, no MuJoCo)."""

from __future__ import annotations

import hashlib
import hmac
import json
import math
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
    assert wire.load_key(path) == KEY + b"\n"  # the file's bytes exactly: a newline in the file is key
    monkeypatch.setenv(wire.KEY_ENV, "k" * 32)
    assert wire.load_key(None) == b"k" * 32
    with pytest.raises(ValueError, match="cannot read"):
        wire.load_key(tmp_path / "missing")


@pytest.mark.parametrize("last", [b"\n", b"\r", b"\r\n", b"\n\n"])
def test_a_key_ending_in_cr_or_lf_is_read_whole(tmp_path, last):
    """Issue 37: a random key whose last bytes are 0x0A / 0x0D lost them (rstrip), so another signer using the
    file's bytes disagreed with dexsafe. The key is the file's bytes, and a message HMAC'd by hand with
    exactly those bytes verifies."""
    key = bytes(range(100, 100 + 32 - len(last))) + last
    path = tmp_path / "policy.key"
    path.write_bytes(key)
    assert wire.load_key(path) == key and len(wire.load_key(path)) == 32
    message = wire.encode_policy(*make_policy(seed=3), None, **_fields())
    body = bytearray(message[: -wire.TAG_LEN])
    body[9] = wire.AUTH_HMAC
    signed = bytes(body) + hmac.new(key, bytes(body), hashlib.sha256).digest()  # another signer, by hand
    assert wire.decode(signed, wire.load_key(path)).signed
    assert _reason(signed, key.rstrip(b"\r\n")) is RejectReason.BAD_SIGNATURE  # what the old reader used


@pytest.mark.parametrize("size", [0, 16, 31])
def test_short_keys_are_refused_naming_the_file_and_the_fix(tmp_path, size, monkeypatch):
    path = tmp_path / "short.key"
    path.write_bytes(b"x" * size)
    with pytest.raises(ValueError, match=rf"{path} holds {size} bytes.*at least 32.*head -c 32 /dev/urandom"):
        wire.load_key(path)
    monkeypatch.setenv(wire.KEY_ENV, "k" * 31)
    with pytest.raises(ValueError, match=r"\$DEXSAFE_BRIDGE_KEY holds 31 bytes.*at least 32"):
        wire.load_key(None)
    path.write_bytes(b"x" * 32)
    assert wire.load_key(path) == b"x" * 32


# -- the header's schema (issue 37) -------------------------------------------------------------------------
def _good_header(policy) -> dict:
    """A correct header as a JSON-able dict (what `make_header` writes), to be spoiled one field at a time."""
    params, meta = policy
    blob = policy_to_bytes(params, meta)
    sha = hashlib.sha256(blob).hexdigest()
    header = wire.make_header(params, meta, policy_sha256=sha, published_at=1.8e9, **_fields(version=7))
    return json.loads(json.dumps(header.model_dump()))


def _signed_raw(header: dict | bytes, blob: bytes, key: bytes = KEY) -> bytes:
    """A message signed by the key holder around any header bytes: the layout of the docs, written here by
    hand (not `wire.encode`, which refuses to write a bad header). Python's json writes NaN and Infinity."""
    head = header if isinstance(header, bytes) else json.dumps(header).encode()
    body = struct.pack("<8sBBII", b"DXSFPOL\x00", 1, 1, len(head), len(blob)) + head + blob
    return body + hmac.new(key, body, hashlib.sha256).digest()


# One value of a wrong type per field: a string for a number, a float or a bool for an integer, a number
# for a string, a scalar for a list, a list for a dict, and a list of the wrong items.
WRONG_TYPES = {
    "robot": [7, None, ["hand1"]],
    "version": ["7", 7.0, True, None],
    "run": [1, ["r"]],
    "iteration": ["0", 0.0, False],
    "algorithm": [0, {}],
    "published_at": ["1.8e9", True, None, [1.8e9]],
    "policy_sha256": [0, None],
    "obs_dim": ["39", 39.0, True],
    "act_dim": ["30", 30.0],
    "joints": ["J0", [0] * 30, {"J0": 0}],
    "obs_mean": ["0", ["0.0"] * 39, 0.0],
    "obs_std": [[True] * 39, None],
    "obs_clip": ["10", False, [10.0]],
    "act_mean": [["0"] * 30, 1.0],
    "act_rng": [{"a": 1.0}, [None] * 30],
    "constraint": [[], "radius=0.05", {"radius": {"nested": 1}}],
    "shield": [[], 1, {"horizons": [[1]]}],
}
NUMBERS = ["published_at", "obs_clip", ("obs_mean", 0), ("obs_std", 5), ("act_mean", 29), ("act_rng", 1)]


def test_every_field_has_wrong_type_cases():
    assert set(WRONG_TYPES) == set(wire.PolicyHeader.model_fields)


@pytest.mark.parametrize(
    ("field", "value"), [(f, v) for f, values in WRONG_TYPES.items() for v in values], ids=lambda x: repr(x)[:20]
)
def test_a_signed_header_with_a_wrongly_typed_field_is_malformed(policy, field, value):
    header = _good_header(policy) | {field: value}
    assert _reason(_signed_raw(header, policy_to_bytes(*policy))) is RejectReason.MALFORMED


def test_the_good_header_written_by_hand_is_accepted(policy):
    """The oracle of the tests above: the same hand-made message with nothing spoiled verifies."""
    msg = wire.decode(_signed_raw(_good_header(policy), policy_to_bytes(*policy)), KEY)
    wire.check_compatible(msg, SPEC)
    assert msg.header.version == 7 and msg.header.published_at == 1.8e9


@pytest.mark.parametrize("field", list(wire.PolicyHeader.model_fields))
def test_a_missing_key_is_malformed(policy, field):
    header = _good_header(policy)
    del header[field]
    assert _reason(_signed_raw(header, policy_to_bytes(*policy))) is RejectReason.MALFORMED


@pytest.mark.parametrize("extra", [{"extra": 1}, {"Version": 8}, {"": None}])
def test_an_extra_key_is_malformed(policy, extra):
    assert _reason(_signed_raw(_good_header(policy) | extra, policy_to_bytes(*policy))) is RejectReason.MALFORMED


def test_a_key_given_twice_is_malformed(policy):
    head = json.dumps(_good_header(policy)).encode()
    twice = head[:-1] + b', "version": 8}'  # JSON readers differ on which one wins: refuse both
    assert _reason(_signed_raw(twice, policy_to_bytes(*policy))) is RejectReason.MALFORMED


@pytest.mark.parametrize("where", NUMBERS, ids=str)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_nan_or_inf_in_any_number_is_malformed(policy, where, value):
    header = _good_header(policy)
    if isinstance(where, tuple):
        name, i = where
        header[name][i] = value
    else:
        header[where] = value
    assert _reason(_signed_raw(header, policy_to_bytes(*policy))) is RejectReason.MALFORMED
    header_1e400 = json.dumps(header).replace("NaN", "1e400").replace("-Infinity", "-1e400")
    assert _reason(_signed_raw(header_1e400.replace("Infinity", "1e400").encode(), policy_to_bytes(*policy))) is (
        RejectReason.MALFORMED
    )  # a literal too big for a double is read as inf


def test_nan_in_a_training_setting_is_malformed(policy):
    header = _good_header(policy) | {"constraint": {"radius": math.nan}}
    assert _reason(_signed_raw(header, policy_to_bytes(*policy))) is RejectReason.MALFORMED


ABSURD = {
    "version": [0, -1, 2**63, 10**400],
    "iteration": [-1, 2**64],
    "obs_dim": [0, 10**9],
    "act_dim": [-30, 10**12],
    "published_at": [-1.0],
    "obs_clip": [0.0, -5.0],
    "robot": ["", "x" * 65, "hand1/../other"],
    "run": ["r" * 5000],
    "algorithm": ["a" * 65],
    "policy_sha256": ["0" * 63, "0" * 65, "G" * 64],
    "joints": [[f"J{i}" for i in range(40)], ["J" * 65] * 30],
    "obs_mean": [[0.0] * 38, [0.0] * 5000],
    "obs_std": [[1.0] * 38 + [0.0], [1.0] * 40],
    "act_rng": [[1.0] * 31],
    "constraint": [{f"k{i}": i for i in range(65)}, {"radius": "r" * 257}, {"horizons": list(range(65))}],
}


@pytest.mark.parametrize(
    ("field", "value"), [(f, v) for f, values in ABSURD.items() for v in values], ids=lambda x: repr(x)[:20]
)
def test_out_of_range_or_absurdly_sized_fields_are_malformed(policy, field, value):
    header = _good_header(policy) | {field: value}
    assert _reason(_signed_raw(header, policy_to_bytes(*policy))) is RejectReason.MALFORMED


def test_an_absurdly_long_header_is_malformed_before_it_is_parsed(policy):
    header = _good_header(policy) | {"obs_mean": [0.0] * 300_000}  # 1.5 MB of JSON
    head = json.dumps(header).encode()
    assert len(head) > wire.MAX_HEADER_BYTES
    assert _reason(_signed_raw(head, policy_to_bytes(*policy))) is RejectReason.MALFORMED
    deep = b"[" * 100_000 + b"]" * 100_000  # nesting that would exhaust the JSON reader's recursion
    assert _reason(_signed_raw(b'{"robot": ' + deep + b"}", policy_to_bytes(*policy))) is RejectReason.MALFORMED


@pytest.mark.parametrize("head", [b"\xff\xfe", b"[]", b"null", b"7", b'"header"', b"{", b""])
def test_a_header_that_is_not_a_json_object_is_malformed(policy, head):
    assert _reason(_signed_raw(head, policy_to_bytes(*policy))) is RejectReason.MALFORMED


def test_make_header_refuses_to_write_a_bad_header(policy):
    params, meta = policy
    bad = dict(params) | {"obs_mean": np.full(39, np.nan, dtype=np.float32)}
    with pytest.raises(ValueError, match="finite"):
        wire.make_header(bad, meta, policy_sha256="0" * 64, **_fields())
