"""Compact body layouts: each message as a fixed-order msgpack array, float vectors as packed bins.

Floats travel little-endian (float64 for times and frame poses, float32 elsewhere). Decoding checks
every element's type exactly before pydantic validates values, so nothing is coerced. Dict fields go
as sorted arrays of pairs, so equal messages encode to equal bytes.
"""
from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from pydantic import ValidationError

from protocol.errors import ProtocolError, Reason
from protocol.keys import KeyKind
from protocol.models import (
    HISTOGRAM_SCHEMES,
    SCHEME_BY_CODE,
    Alignment,
    Digest,
    FramePose,
    FusedLandmark,
    GlobalMap,
    LandmarkDescriptor,
    LandmarkImage,
    LandmarkRef,
    Message,
    MessageKind,
    PairHint,
    SeqRange,
    SourceHealth,
    Status,
    SyncRequest,
    Traffic,
)

_DESCRIPTOR_FLOATS = struct.Struct("<d5f")  # captured_at; x, y, z, sigma, density
_VEC3 = struct.Struct("<3f")
_FUSED_FLOATS = struct.Struct("<4f")  # x, y, z, sigma
# A fused landmark as plain values: x, y, z, sigma and its sources' (origin, seq).
FusedRow = tuple[float, float, float, float, tuple[tuple[str, int], ...]]
_POSE = struct.Struct("<4d")  # x, y, z, yaw
_ROTATION = struct.Struct("<9d")
_SEQ_PAIR = struct.Struct("<2I")  # a pair hint's match: (seq in a, seq in b)
STATUS_FIELDS_BEFORE_BUSY = 14  # a status body ended at position until map_busy was added after it


class _Mismatch(Exception):
    """A body element had the wrong type or shape; turned into ProtocolError(SCHEMA) at the boundary."""


def _tuple(value: object, length: int | None = None) -> tuple[Any, ...]:
    if not isinstance(value, tuple) or (length is not None and len(value) != length):
        raise _Mismatch(f"expected an array of {length if length is not None else 'any'} items")
    return value


def _int(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _Mismatch(f"expected an integer, got {type(value).__name__}")
    return value


def _float(value: object) -> float:
    if not isinstance(value, float):
        raise _Mismatch(f"expected a float, got {type(value).__name__}")
    return value


def _str(value: object) -> str:
    if not isinstance(value, str):
        raise _Mismatch(f"expected a string, got {type(value).__name__}")
    return value


def _bool(value: object) -> bool:
    if not isinstance(value, bool):
        raise _Mismatch(f"expected a boolean, got {type(value).__name__}")
    return value


def _bytes(value: object, length: int | None = None) -> bytes:
    if not isinstance(value, bytes) or (length is not None and len(value) != length):
        raise _Mismatch(f"expected {length if length is not None else 'some'} bytes")
    return value


def _unpack(layout: struct.Struct, value: object) -> tuple[float, ...]:
    floats: tuple[float, ...] = layout.unpack(_bytes(value, layout.size))
    return floats


def _vec3(value: object) -> tuple[float, float, float]:
    x, y, z = _unpack(_VEC3, value)
    return (x, y, z)


def _pairs(value: object) -> tuple[tuple[Any, ...], ...]:
    return tuple(_tuple(item, 2) for item in _tuple(value))


# --- encoding -------------------------------------------------------------------------------------


def _descriptor_body(m: LandmarkDescriptor) -> tuple[Any, ...]:
    floats = _DESCRIPTOR_FLOATS.pack(m.captured_at, *m.position, m.sigma, m.density)
    return (m.seq, floats, HISTOGRAM_SCHEMES[m.scheme][0], m.has_image, m.histogram)


def _hint_body(m: PairHint) -> tuple[Any, ...]:
    return (m.seq, m.a, m.b, b"".join(_SEQ_PAIR.pack(sa, sb) for sa, sb in m.matches))


def _digest_body(m: Digest) -> tuple[Any, ...]:
    return (m.next_seq, tuple(sorted(m.held.items())))


def _sync_body(m: SyncRequest) -> tuple[Any, ...]:
    return (m.origin, tuple((r.first, r.last) for r in m.ranges))


def _status_body(m: Status) -> tuple[Any, ...]:
    traffic = tuple(
        (kind.value, t.msgs_in, t.bytes_in, t.msgs_out, t.bytes_out)
        for kind, t in sorted(m.traffic.items(), key=lambda item: item[0].value)
    )
    sources = tuple((name, h.ok, h.detail) for name, h in sorted(m.sources.items()))
    position = None if m.position is None else _VEC3.pack(*m.position)
    return (
        float(m.uptime_s), m.own_landmarks, m.peer_landmarks, m.fused_landmarks, m.mapped_landmarks, m.peers_seen,
        m.alignment.value, m.consensus_origin, m.aligned_origins, traffic,
        tuple(sorted(m.rejected.items())), sources, m.map_hash, position, m.map_busy,
    )


def map_body(consensus_origin: str, map_hash: str, frames: Mapping[str, FramePose],
             landmarks: Iterable[FusedRow]) -> tuple[Any, ...]:
    """A GlobalMap's body from its frames and its fused landmarks as plain rows."""
    frame_rows = tuple(
        (origin, _POSE.pack(p.x, p.y, p.z, p.yaw), None if p.rotation is None else _ROTATION.pack(*p.rotation))
        for origin, p in sorted(frames.items())
    )
    landmark_rows = tuple((_FUSED_FLOATS.pack(x, y, z, sigma), sources) for x, y, z, sigma, sources in landmarks)
    return (consensus_origin, map_hash, frame_rows, landmark_rows)


def _map_body(m: GlobalMap) -> tuple[Any, ...]:
    return map_body(m.consensus_origin, m.map_hash, m.frames,
                    ((*f.position, f.sigma, tuple((s.origin, s.seq) for s in f.sources)) for f in m.landmarks))


def _image_body(m: LandmarkImage) -> tuple[Any, ...]:
    return (m.seq, m.jpeg)


def encode_body(message: Message) -> tuple[Any, ...]:
    """The body array of `message`; its author id goes in the envelope instead."""
    if isinstance(message, LandmarkDescriptor):
        return _descriptor_body(message)
    if isinstance(message, PairHint):
        return _hint_body(message)
    if isinstance(message, Digest):
        return _digest_body(message)
    if isinstance(message, SyncRequest):
        return _sync_body(message)
    if isinstance(message, Status):
        return _status_body(message)
    if isinstance(message, GlobalMap):
        return _map_body(message)
    if isinstance(message, LandmarkImage):
        return _image_body(message)
    raise TypeError(f"not a protocol message: {type(message).__name__}")


# --- decoding -------------------------------------------------------------------------------------


def _descriptor(author: str, body: tuple[Any, ...]) -> LandmarkDescriptor:
    seq, floats, code, has_image, histogram = _tuple(body, 5)
    captured_at, x, y, z, sigma, density = _unpack(_DESCRIPTOR_FLOATS, floats)
    scheme = SCHEME_BY_CODE.get(_int(code))
    if scheme is None:
        raise _Mismatch(f"unknown histogram scheme code {code}")
    return LandmarkDescriptor(
        origin=author, seq=_int(seq), captured_at=captured_at, position=(x, y, z), sigma=sigma,
        scheme=scheme, histogram=_bytes(histogram), density=density, has_image=_bool(has_image),
    )


def _hint(author: str, body: tuple[Any, ...]) -> PairHint:
    seq, a, b, packed = _tuple(body, 4)
    raw = _bytes(packed)
    if len(raw) % _SEQ_PAIR.size:
        raise _Mismatch(f"hint matches of {len(raw)} bytes are not whole seq pairs")
    return PairHint(origin=author, seq=_int(seq), a=_str(a), b=_str(b),
                    matches=tuple(_SEQ_PAIR.iter_unpack(raw)))


def _unique_dict(pairs: list[tuple[Any, Any]]) -> dict[Any, Any]:
    result = dict(pairs)
    if len(result) != len(pairs):
        raise _Mismatch("duplicate key in a pair list")
    return result


def _digest(author: str, body: tuple[Any, ...]) -> Digest:
    next_seq, held = _tuple(body, 2)
    pairs = [(_str(origin), _int(seq)) for origin, seq in _pairs(held)]
    return Digest(agent=author, next_seq=_int(next_seq), held=_unique_dict(pairs))


def _sync(author: str, body: tuple[Any, ...]) -> SyncRequest:
    origin, ranges = _tuple(body, 2)
    parsed = tuple(SeqRange(first=_int(first), last=_int(last)) for first, last in _pairs(ranges))
    return SyncRequest(requester=author, origin=_str(origin), ranges=parsed)


def _traffic_row(row: object) -> tuple[KeyKind, Traffic]:
    kind, msgs_in, bytes_in, msgs_out, bytes_out = _tuple(row, 5)
    try:
        key_kind = KeyKind(_str(kind))
    except ValueError:
        raise _Mismatch(f"unknown key kind {kind!r}") from None
    counts = Traffic(msgs_in=_int(msgs_in), bytes_in=_int(bytes_in), msgs_out=_int(msgs_out), bytes_out=_int(bytes_out))
    return key_kind, counts


def _status(author: str, body: tuple[Any, ...]) -> Status:
    fields = _tuple(body)
    if len(fields) == STATUS_FIELDS_BEFORE_BUSY:  # an agent from before map_busy: not known to be busy
        fields = (*fields, False)
    (uptime, own, peer, fused, mapped, peers, alignment, consensus, aligned, traffic, rejected, sources,
     map_hash, position, busy) = _tuple(fields, STATUS_FIELDS_BEFORE_BUSY + 1)
    try:
        alignment_state = Alignment(_str(alignment))
    except ValueError:
        raise _Mismatch(f"unknown alignment state {alignment!r}") from None
    source_rows = [_tuple(row, 3) for row in _tuple(sources)]
    return Status(
        agent=author, uptime_s=_float(uptime), own_landmarks=_int(own), peer_landmarks=_int(peer),
        fused_landmarks=_int(fused), mapped_landmarks=_int(mapped), peers_seen=tuple(_str(p) for p in _tuple(peers)),
        alignment=alignment_state, consensus_origin=None if consensus is None else _str(consensus),
        aligned_origins=tuple(_str(a) for a in _tuple(aligned)),
        traffic=_unique_dict([_traffic_row(row) for row in _tuple(traffic)]),
        rejected=_unique_dict([(_str(reason), _int(n)) for reason, n in _pairs(rejected)]),
        sources=_unique_dict(
            [(_str(name), SourceHealth(ok=_bool(ok), detail=_str(detail))) for name, ok, detail in source_rows]
        ),
        map_hash=_str(map_hash), position=None if position is None else _vec3(position), map_busy=_bool(busy),
    )


def _frame_row(row: object) -> tuple[str, FramePose]:
    origin, pose, rotation = _tuple(row, 3)
    x, y, z, yaw = _unpack(_POSE, pose)
    if rotation is None:
        return _str(origin), FramePose(x=x, y=y, z=z, yaw=yaw)
    r = _unpack(_ROTATION, rotation)
    matrix = (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8])
    return _str(origin), FramePose(x=x, y=y, z=z, yaw=yaw, rotation=matrix)


def _fused_row(row: object) -> FusedLandmark:
    floats, sources = _tuple(row, 2)
    x, y, z, sigma = _unpack(_FUSED_FLOATS, floats)
    refs = tuple(LandmarkRef(origin=_str(origin), seq=_int(seq)) for origin, seq in _pairs(sources))
    return FusedLandmark(position=(x, y, z), sigma=sigma, sources=refs)


def _global_map(author: str, body: tuple[Any, ...]) -> GlobalMap:
    consensus, map_hash, frames, landmarks = _tuple(body, 4)
    return GlobalMap(
        agent=author, consensus_origin=_str(consensus), map_hash=_str(map_hash),
        frames=_unique_dict([_frame_row(row) for row in _tuple(frames)]),
        landmarks=tuple(_fused_row(row) for row in _tuple(landmarks)),
    )


def _image(author: str, body: tuple[Any, ...]) -> LandmarkImage:
    seq, jpeg = _tuple(body, 2)
    return LandmarkImage(origin=author, seq=_int(seq), jpeg=_bytes(jpeg))


_DECODERS: dict[MessageKind, Callable[[str, tuple[Any, ...]], Message]] = {
    MessageKind.DESCRIPTOR: _descriptor,
    MessageKind.DIGEST: _digest,
    MessageKind.SYNC_REQUEST: _sync,
    MessageKind.STATUS: _status,
    MessageKind.GLOBAL_MAP: _global_map,
    MessageKind.IMAGE: _image,
    MessageKind.PAIR_HINT: _hint,
}


def decode_body(kind: MessageKind, author: str, body: object) -> Message:
    """The message of `kind` written by `author`; ProtocolError(SCHEMA) on any shape, type or value error."""
    try:
        return _DECODERS[kind](author, _tuple(body))
    except (_Mismatch, ValidationError) as error:
        raise ProtocolError(Reason.SCHEMA, f"{kind.name.lower()}: {_short(error)}") from None


def _short(error: Exception) -> str:
    if isinstance(error, ValidationError):
        first = error.errors(include_url=False)[0]
        where = ".".join(str(part) for part in first["loc"])
        return f"{where}: {first['msg']}" if where else first["msg"]
    return str(error)
