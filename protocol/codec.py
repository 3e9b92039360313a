"""The envelope on the wire: msgpack [version, kind, swarm, author, body] followed by a 32-byte HMAC.

The MAC covers every byte before it, so version, kind, swarm and author are authenticated with the
body. Decoding takes bytes from anyone: size cap first, bounded msgpack, then swarm, MAC, schema,
and (when given) agreement with the key expression it arrived on. Every rejection is a ProtocolError.
"""
from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgpack  # type: ignore[import-untyped]

from protocol.auth import MAC_BYTES, check_swarm_key, sign, verify
from protocol.errors import ProtocolError, Reason
from protocol.keys import KeyKind, ParsedKey, build_key, check_id, is_valid_id, parse_key
from protocol.models import (
    KEY_KIND_OF,
    KIND_OF,
    MAX_FUSED_LANDMARKS,
    MAX_IMAGE_BYTES,
    MAX_METRES,
    MAX_SOURCES_PER_LANDMARK,
    PROTOCOL_VERSION,
    FramePose,
    GlobalMap,
    LandmarkDescriptor,
    LandmarkImage,
    Message,
    MessageKind,
    PairHint,
    author_of,
)
from protocol.wire import FusedRow, decode_body, encode_body, map_body

MAX_BYTES: dict[MessageKind, int] = {
    MessageKind.DESCRIPTOR: 1024,
    MessageKind.DIGEST: 256 * 1024,
    MessageKind.SYNC_REQUEST: 4 * 1024,
    MessageKind.STATUS: 256 * 1024,
    MessageKind.GLOBAL_MAP: 4 * 1024 * 1024,
    MessageKind.IMAGE: MAX_IMAGE_BYTES + 1024,
    MessageKind.PAIR_HINT: 1024,
}
MAX_PAYLOAD_BYTES = max(MAX_BYTES.values())
# What each key kind may carry: an origin's record stream (lm keys) holds descriptors and pair hints.
MESSAGE_KINDS_OF_KEY: dict[KeyKind, frozenset[MessageKind]] = {
    key: frozenset(kind for kind, carrier in KEY_KIND_OF.items() if carrier is key) for key in set(KEY_KIND_OF.values())
}
MAX_BYTES_OF_KEY: dict[KeyKind, int] = {key: max(MAX_BYTES[kind] for kind in kinds)
                                        for key, kinds in MESSAGE_KINDS_OF_KEY.items()}
_UNPACK_LIMITS: dict[str, Any] = {
    "use_list": False,
    "raw": False,
    "max_str_len": 1024,
    "max_bin_len": MAX_IMAGE_BYTES,
    "max_array_len": MAX_FUSED_LANDMARKS,
    "max_map_len": 0,
    "max_ext_len": 0,
}


@dataclass(frozen=True, slots=True)
class Envelope:
    """A decoded, authenticated message and the envelope fields it came in."""

    version: int
    kind: MessageKind
    swarm: str
    author: str
    message: Message
    mac: bytes


def encode(message: Message, key: bytes, *, swarm: str) -> bytes:
    """Sign and encode `message` for `swarm`; raise ValueError if it would exceed its kind's size cap."""
    kind = KIND_OF.get(type(message))
    if kind is None:
        raise TypeError(f"not a protocol message: {type(message).__name__}")
    return _sealed(kind, author_of(message), encode_body(message), key, swarm)


def encode_map(agent: str, consensus_origin: str, map_hash: str, frames: Mapping[str, FramePose],
               landmarks: Sequence[FusedRow], key: bytes, *, swarm: str) -> bytes:
    """The bytes of encode(GlobalMap(...)) of these frames and fused landmarks, with no model per landmark.

    A map worker seals thousands of fused landmarks every build; their models were most of a
    snapshot's cost. The rows' counts and values are checked as the model would check them; their
    sources' ids and seqs come from descriptors validated when they arrived. ValueError if one is
    out of range or the map exceeds its cap."""
    header = GlobalMap(agent=agent, consensus_origin=consensus_origin, map_hash=map_hash, frames=frames, landmarks=())
    if len(landmarks) > MAX_FUSED_LANDMARKS:
        raise ValueError(f"{len(landmarks)} fused landmarks; at most {MAX_FUSED_LANDMARKS}")
    for x, y, z, sigma, sources in landmarks:
        if not (-MAX_METRES <= x <= MAX_METRES and -MAX_METRES <= y <= MAX_METRES and -MAX_METRES <= z <= MAX_METRES
                and 0.0 <= sigma <= MAX_METRES
                and 1 <= len(sources) <= MAX_SOURCES_PER_LANDMARK):
            raise ValueError(f"fused landmark out of range: position ({x}, {y}, {z}), sigma {sigma}, "
                             f"{len(sources)} sources")
    body = map_body(header.consensus_origin, header.map_hash, header.frames, landmarks)
    return _sealed(MessageKind.GLOBAL_MAP, agent, body, key, swarm)


def _sealed(kind: MessageKind, author: str, body: tuple[Any, ...], key: bytes, swarm: str) -> bytes:
    check_swarm_key(key)
    check_id(swarm, "swarm id")
    signed = msgpack.packb((PROTOCOL_VERSION, int(kind), swarm, author, body), use_bin_type=True)
    if len(signed) + MAC_BYTES > MAX_BYTES[kind]:
        raise ValueError(f"{kind.name.lower()} encodes to {len(signed) + MAC_BYTES} bytes; cap is {MAX_BYTES[kind]}")
    return bytes(signed) + sign(key, signed)


def decode(data: bytes, key: bytes, *, swarm: str, keyexpr: str | ParsedKey | None = None) -> Message:
    """Verify and decode one payload of `swarm` (arrived on `keyexpr`, if given, or on the key it was
    parsed to); ProtocolError if rejected."""
    return decode_envelope(data, key, swarm=swarm, keyexpr=keyexpr).message


def decode_envelope(data: bytes, key: bytes, *, swarm: str, keyexpr: str | ParsedKey | None = None) -> Envelope:
    """Like decode, but also returns the envelope fields (version, kind, author, MAC)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"payload must be bytes, not {type(data).__name__}")
    expected_kinds, cap, key_agent, key_seq = _expectations(keyexpr, swarm)
    if len(data) > cap:
        raise ProtocolError(Reason.TOO_LARGE, f"{len(data)} bytes; cap is {cap}")
    if len(data) <= MAC_BYTES:
        raise ProtocolError(Reason.MALFORMED, f"{len(data)} bytes is too short for an envelope")
    raw = bytes(data)
    signed, mac = raw[:-MAC_BYTES], raw[-MAC_BYTES:]
    version, kind, envelope_swarm, author, body = _unpack_envelope(signed)
    if len(raw) > MAX_BYTES[kind]:
        raise ProtocolError(Reason.TOO_LARGE, f"{kind.name.lower()} of {len(raw)} bytes; cap is {MAX_BYTES[kind]}")
    if expected_kinds is not None and kind not in expected_kinds:
        raise ProtocolError(Reason.KEY_MISMATCH, f"{kind.name.lower()} on a {_key_text(keyexpr)!r} key")
    if envelope_swarm != swarm:
        raise ProtocolError(Reason.WRONG_SWARM, f"message of swarm {envelope_swarm[:40]!r}, expected {swarm!r}")
    if not verify(key, signed, mac):
        raise ProtocolError(Reason.BAD_MAC, "MAC does not match the swarm key")
    if not is_valid_id(author):
        raise ProtocolError(Reason.SCHEMA, f"author {author[:40]!r} is not a valid id")
    if key_agent is not None and author != key_agent:
        raise ProtocolError(Reason.KEY_MISMATCH, f"author {author!r} on key {_key_text(keyexpr)!r}")
    message = decode_body(kind, author, body)
    if key_seq is not None and isinstance(message, (LandmarkDescriptor, PairHint, LandmarkImage)) and message.seq != key_seq:
        raise ProtocolError(Reason.KEY_MISMATCH, f"seq {message.seq} on key {_key_text(keyexpr)!r}")
    return Envelope(version, kind, envelope_swarm, author, message, mac)


def open_unverified(data: bytes) -> tuple[str, str, MessageKind, object]:
    """The envelope's swarm, author, kind and raw body WITHOUT checking the MAC: for display tools only.

    Size cap and bounded msgpack still apply; ProtocolError if malformed.
    """
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(Reason.TOO_LARGE, f"{len(data)} bytes; cap is {MAX_PAYLOAD_BYTES}")
    if len(data) <= MAC_BYTES:
        raise ProtocolError(Reason.MALFORMED, f"{len(data)} bytes is too short for an envelope")
    _, kind, swarm, author, body = _unpack_envelope(bytes(data[:-MAC_BYTES]))
    return swarm, author, kind, body


def _expectations(keyexpr: str | ParsedKey | None, swarm: str
                  ) -> tuple[frozenset[MessageKind] | None, int, str | None, int | None]:
    """What a payload on `keyexpr` must be: its kinds, its size cap, its author (None for sync queries)
    and its seq. A key the caller has parsed already is not parsed again (each record of a batch)."""
    if keyexpr is None:
        return None, MAX_PAYLOAD_BYTES, None, None
    parsed = keyexpr if isinstance(keyexpr, ParsedKey) else parse_key(keyexpr)
    if parsed.swarm != swarm:
        raise ProtocolError(Reason.WRONG_SWARM, f"key {_key_text(keyexpr)!r} is not of swarm {swarm!r}")
    kinds = MESSAGE_KINDS_OF_KEY.get(parsed.kind)
    if kinds is None:
        raise ProtocolError(Reason.KEY_MISMATCH, f"{parsed.kind.value} keys carry no payload")
    # A sync key names the queryable's owner; the request's author is whoever asks.
    author = None if parsed.kind is KeyKind.SYNC else parsed.agent
    return kinds, MAX_BYTES_OF_KEY[parsed.kind], author, parsed.seq


def _key_text(keyexpr: str | ParsedKey | None) -> str:
    """The key as a rejection's detail shows it (built only then: a batch's records come parsed)."""
    return build_key(keyexpr) if isinstance(keyexpr, ParsedKey) else str(keyexpr)


def _unpack_envelope(signed: bytes) -> tuple[int, MessageKind, str, str, object]:
    try:
        envelope = msgpack.unpackb(signed, **_UNPACK_LIMITS)
    except (ValueError, msgpack.UnpackException) as error:
        raise ProtocolError(Reason.MALFORMED, f"not bounded msgpack: {error or type(error).__name__}") from None
    if not isinstance(envelope, tuple) or not envelope:
        raise ProtocolError(Reason.MALFORMED, "envelope is not a non-empty array")
    version = envelope[0]
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError(Reason.MALFORMED, "envelope version is not an integer")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(Reason.UNSUPPORTED_VERSION, f"version {version}; this build speaks {PROTOCOL_VERSION}")
    if len(envelope) != 5:
        raise ProtocolError(Reason.MALFORMED, f"envelope has {len(envelope)} fields, expected 5")
    _, kind_code, envelope_swarm, author, body = envelope
    if isinstance(kind_code, bool) or not isinstance(kind_code, int):
        raise ProtocolError(Reason.MALFORMED, "envelope kind is not an integer")
    try:
        kind = MessageKind(kind_code)
    except ValueError:
        raise ProtocolError(Reason.UNKNOWN_KIND, f"message kind {kind_code}") from None
    if not isinstance(envelope_swarm, str) or not isinstance(author, str):
        raise ProtocolError(Reason.MALFORMED, "envelope swarm or author is not a string")
    return version, kind, envelope_swarm, author, body


def to_jsonable(message: Message) -> dict[str, Any]:
    """A JSON-ready dict of `message` for tools: histograms and images summarised, not dumped."""
    kind = KIND_OF[type(message)]
    if isinstance(message, LandmarkDescriptor):
        fields = message.model_dump(mode="json", exclude={"histogram"})
        fields["histogram"] = _summary(message.histogram) | {
            "nonzero_bins": sum(1 for b in message.histogram if b),
            "max": max(message.histogram),
        }
    elif isinstance(message, LandmarkImage):
        fields = message.model_dump(mode="json", exclude={"jpeg"})
        fields["jpeg"] = _summary(message.jpeg)
    else:
        fields = message.model_dump(mode="json")
    return {"kind": kind.name.lower(), **fields}


def _summary(blob: bytes) -> dict[str, Any]:
    return {"bytes": len(blob), "sha256": hashlib.sha256(blob).hexdigest()[:16]}
