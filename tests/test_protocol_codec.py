"""Codec: round trips for every message, the descriptor size budget, and one reason per rejection."""
from __future__ import annotations

import json

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings

from protocol.auth import MAC_BYTES, SwarmKeyError, sign
from protocol.codec import MAX_BYTES, decode, decode_envelope, encode, encode_map, to_jsonable
from protocol.errors import ProtocolError, Reason
from protocol.keys import MAX_SEQ, alive_key, landmark_key, parse_key, status_key, sync_key
from protocol.models import (
    KIND_OF,
    MAX_ORIGINS,
    MAX_SOURCES_PER_LANDMARK,
    PROTOCOL_VERSION,
    Digest,
    GlobalMap,
    LandmarkImage,
    Message,
    MessageKind,
    SeqRange,
    Status,
    SyncRequest,
)
from protocol_strategies import example_descriptor, example_messages, global_maps, messages

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
SWARM = "alpha"


@given(messages)
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_every_valid_message_round_trips(message: Message) -> None:
    data = encode(message, KEY, swarm=SWARM)
    assert decode(data, KEY, swarm=SWARM) == message
    assert encode(decode(data, KEY, swarm=SWARM), KEY, swarm=SWARM) == data


@given(global_maps)
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_a_map_sealed_from_rows_is_the_same_bytes_as_from_its_model(snapshot: GlobalMap) -> None:
    rows = [(*f.position, f.sigma, tuple((s.origin, s.seq) for s in f.sources)) for f in snapshot.landmarks]
    assert encode_map(snapshot.agent, snapshot.consensus_origin, snapshot.map_hash, snapshot.frames, rows,
                      KEY, swarm=SWARM) == encode(snapshot, KEY, swarm=SWARM)


@pytest.mark.parametrize("row", [
    (float("nan"), 0.0, 0.0, 1.0, (("d01", 0),)),
    (0.0, float("inf"), 0.0, 1.0, (("d01", 0),)),
    (0.0, 0.0, 2e6, 1.0, (("d01", 0),)),
    (0.0, 0.0, 0.0, -1.0, (("d01", 0),)),
    (0.0, 0.0, 0.0, 1.0, ()),
    (0.0, 0.0, 0.0, 1.0, tuple(("d01", seq) for seq in range(MAX_SOURCES_PER_LANDMARK + 1))),
])
def test_a_map_row_the_model_would_refuse_is_refused(row: tuple[object, ...]) -> None:
    with pytest.raises(ValueError, match="out of range"):
        encode_map("d01", "d01", "ab", {}, [row], KEY, swarm=SWARM)  # type: ignore[list-item]
    with pytest.raises(ValueError):
        encode_map("d01", "not an id!", "ab", {}, [], KEY, swarm=SWARM)


def test_descriptor_size_budget() -> None:
    typical = encode(example_descriptor("d07", 300), KEY, swarm=SWARM)
    first = encode(example_descriptor("d07", 0), KEY, swarm=SWARM)
    worst = encode(example_descriptor("o" * 32, MAX_SEQ), KEY, swarm="s" * 32)
    print(
        f"\ndescriptor, hsv888 512 bins, 32-byte MAC: swarm 'alpha' origin 'd07' seq 300: {len(typical)} B; "
        f"seq 0: {len(first)} B; 32-char swarm and origin, max seq: {len(worst)} B"
    )
    assert len(typical) <= 600
    # Deterministic layout: 585 bytes + the two ids (one byte more each at 32 chars, msgpack str8)
    # + the seq's msgpack integer (1, 3 or 5 bytes).
    assert len(typical) == 585 + len(SWARM) + len("d07") + 3
    assert len(first) == len(typical) - 2
    assert len(worst) == 585 + 33 + 33 + 5


def test_envelope_fields_come_back() -> None:
    envelope = decode_envelope(encode(example_descriptor(), KEY, swarm=SWARM), KEY, swarm=SWARM)
    assert (envelope.version, envelope.kind, envelope.swarm, envelope.author) == (
        PROTOCOL_VERSION, MessageKind.DESCRIPTOR, SWARM, "d07",
    )
    assert len(envelope.mac) == MAC_BYTES


def test_payload_agrees_with_its_key() -> None:
    data = encode(example_descriptor("d07", 300), KEY, swarm=SWARM)
    assert decode(data, KEY, swarm=SWARM, keyexpr=landmark_key(SWARM, "d07", 300)) == example_descriptor()
    cases = [
        (landmark_key(SWARM, "d07", 301), Reason.KEY_MISMATCH),
        (landmark_key(SWARM, "d08", 300), Reason.KEY_MISMATCH),
        (status_key(SWARM, "d07"), Reason.KEY_MISMATCH),
        (alive_key(SWARM, "d07"), Reason.KEY_MISMATCH),
        (landmark_key("beta", "d07", 300), Reason.WRONG_SWARM),
        ("swarm/alpha/lm/d07/0300", Reason.BAD_KEY),
    ]
    for keyexpr, reason in cases:
        with pytest.raises(ProtocolError) as caught:
            decode(data, KEY, swarm=SWARM, keyexpr=keyexpr)
        assert caught.value.reason is reason, keyexpr
        if reason is not Reason.BAD_KEY:  # the same key parsed beforehand (a batch's records) is judged alike
            with pytest.raises(ProtocolError) as parsed_first:
                decode(data, KEY, swarm=SWARM, keyexpr=parse_key(keyexpr))
            assert (parsed_first.value.reason, parsed_first.value.detail) == (reason, caught.value.detail)
    assert decode(data, KEY, swarm=SWARM, keyexpr=parse_key(landmark_key(SWARM, "d07", 300))) == example_descriptor()


def test_sync_request_is_authored_by_the_requester_not_the_queryable_owner() -> None:
    request = SyncRequest(requester="d02", origin="d05", ranges=(SeqRange(first=3, last=9),))
    data = encode(request, KEY, swarm=SWARM)
    assert decode(data, KEY, swarm=SWARM, keyexpr=sync_key(SWARM, "d01")) == request


def _reason(data: bytes, key: bytes = KEY, swarm: str = SWARM) -> Reason:
    with pytest.raises(ProtocolError) as caught:
        decode(data, key, swarm=swarm)
    return caught.value.reason


def _signed(envelope: object, key: bytes = KEY) -> bytes:
    body: bytes = msgpack.packb(envelope, use_bin_type=True)
    return body + sign(key, body)


def test_rejections_name_their_reason() -> None:
    data = encode(example_descriptor(), KEY, swarm=SWARM)
    flipped_mac = data[:-1] + bytes([data[-1] ^ 1])
    flipped_body = data[:100] + bytes([data[100] ^ 1]) + data[101:]
    assert _reason(data, key=OTHER_KEY) is Reason.BAD_MAC
    assert _reason(flipped_mac) is Reason.BAD_MAC
    assert _reason(flipped_body) is Reason.BAD_MAC
    assert _reason(data[:-MAC_BYTES]) is Reason.MALFORMED  # MAC missing: the body's tail is taken as one
    assert _reason(data, swarm="beta") is Reason.WRONG_SWARM
    assert _reason(b"") is Reason.MALFORMED
    assert _reason(b"\xc1" * 64) is Reason.MALFORMED
    assert _reason(bytes(MAX_BYTES[MessageKind.GLOBAL_MAP] + 1)) is Reason.TOO_LARGE
    assert _reason(_signed((2, 1, SWARM, "d07", ()))) is Reason.UNSUPPORTED_VERSION
    assert _reason(_signed((PROTOCOL_VERSION, 99, SWARM, "d07", ()))) is Reason.UNKNOWN_KIND
    assert _reason(_signed((PROTOCOL_VERSION, 1, SWARM, "D07", ()))) is Reason.SCHEMA
    assert _reason(_signed((PROTOCOL_VERSION, 1, SWARM, "d07", (1, 2, 3)))) is Reason.SCHEMA
    assert _reason(_signed((PROTOCOL_VERSION, 1, SWARM, "d07"))) is Reason.MALFORMED
    assert _reason(_signed({"v": 1})) is Reason.MALFORMED
    assert _reason(_signed(msgpack.ExtType(3, b"x"))) is Reason.MALFORMED


def test_a_descriptor_bigger_than_its_cap_is_too_large_even_when_signed() -> None:
    padded = _signed((PROTOCOL_VERSION, 1, SWARM, "d07", (0, b"x" * 2000)))
    assert _reason(padded) is Reason.TOO_LARGE
    with pytest.raises(ProtocolError) as caught:
        decode(bytes(2000), KEY, swarm=SWARM, keyexpr=landmark_key(SWARM, "d07", 1))
    assert caught.value.reason is Reason.TOO_LARGE


def test_signed_but_invalid_values_are_schema_errors() -> None:
    good = encode(example_descriptor(), KEY, swarm=SWARM)
    version, kind, swarm, author, body = msgpack.unpackb(good[:-MAC_BYTES], use_list=False)
    seq, floats, code, has_image, histogram = body
    nan_floats = b"\x00\x00\x00\x00\x00\x00\xf8\x7f" + floats[8:]
    bad_bodies = [
        (seq, nan_floats, code, has_image, histogram),
        (seq, floats, code, has_image, histogram[:-1]),
        (seq, floats, 77, has_image, histogram),
        (seq, floats, code, 1, histogram),
        ("300", floats, code, has_image, histogram),
        (-1, floats, code, has_image, histogram),
        (seq, floats[:-1], code, has_image, histogram),
    ]
    for bad in bad_bodies:
        assert _reason(_signed((version, kind, swarm, author, bad))) is Reason.SCHEMA
    duplicate = _signed((PROTOCOL_VERSION, int(MessageKind.DIGEST), SWARM, "d01", (0, (("a", 1), ("a", 2)))))
    assert _reason(duplicate) is Reason.SCHEMA


def test_encode_refuses_our_own_misuse() -> None:
    with pytest.raises(SwarmKeyError):
        encode(example_descriptor(), b"short", swarm=SWARM)
    with pytest.raises(ValueError):
        encode(example_descriptor(), KEY, swarm="Bad Swarm")
    with pytest.raises(TypeError):
        encode("not a message", KEY, swarm=SWARM)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        decode("text", KEY, swarm=SWARM)  # type: ignore[arg-type]



def test_the_largest_digest_fits_its_cap() -> None:
    huge = Digest(agent="d01", next_seq=0, held={f"{i:032d}": MAX_SEQ for i in range(MAX_ORIGINS)})
    data = encode(huge, KEY, swarm=SWARM)
    print(f"\ndigest of {MAX_ORIGINS} 32-char origins: {len(data)} B (cap {MAX_BYTES[MessageKind.DIGEST]})")
    assert decode(data, KEY, swarm=SWARM) == huge


def test_to_jsonable_summarises_blobs() -> None:
    jsonable = to_jsonable(example_descriptor())
    text = json.dumps(jsonable)
    assert jsonable["kind"] == "descriptor"
    assert jsonable["histogram"]["bytes"] == 512
    assert jsonable["histogram"]["max"] == max(example_descriptor().histogram)
    assert len(text) < 600
    image = to_jsonable(LandmarkImage(origin="d01", seq=2, jpeg=b"\xff\xd8\xff" + bytes(5000)))
    assert image["jpeg"]["bytes"] == 5003 and len(json.dumps(image)) < 300


def test_to_jsonable_handles_every_kind() -> None:
    for message in example_messages():
        jsonable = json.loads(json.dumps(to_jsonable(message)))
        assert jsonable["kind"] == KIND_OF[type(message)].name.lower()


def test_a_status_from_before_map_busy_reads_as_not_busy_and_one_field_more_is_refused() -> None:
    status = next(m for m in example_messages() if isinstance(m, Status))
    assert status.map_busy
    version, kind, swarm, author, body = msgpack.unpackb(encode(status, KEY, swarm=SWARM)[:-MAC_BYTES], use_list=False)
    older = decode(_signed((version, kind, swarm, author, body[:-1])), KEY, swarm=SWARM)
    assert isinstance(older, Status) and not older.map_busy
    assert older == status.model_copy(update={"map_busy": False})
    assert _reason(_signed((version, kind, swarm, author, (*body, True)))) is Reason.SCHEMA
    assert _reason(_signed((version, kind, swarm, author, (*body[:-1], 1)))) is Reason.SCHEMA
