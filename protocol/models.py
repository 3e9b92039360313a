"""The messages drones exchange: frozen pydantic models with bounded sizes and finite numbers only.

Fields sent as float32 on the wire are rounded to float32 on validation, so a model equals its own
decoded copy. Who wrote a message (origin or agent id) is part of each model; the envelope repeats it
once on the wire rather than twice.
"""
from __future__ import annotations

import math
import struct
from enum import Enum, IntEnum
from typing import Annotated, Self

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from protocol.keys import ID_PATTERN, MAX_SEQ, KeyKind

PROTOCOL_VERSION = 1
MAX_METRES = 1.0e6
MAX_SECONDS = 1.0e11
MAX_ORIGINS = 4096  # as many as the gossip core keeps in a version vector
MAX_PEERS = 1024
MAX_SYNC_RANGES = 64
MAX_FUSED_LANDMARKS = 65536
MAX_SOURCES_PER_LANDMARK = 256
MAX_IMAGE_BYTES = 1 << 20
MAX_COUNT = 2**63 - 1
MAX_DETAIL_CHARS = 120
MAX_HINT_MATCHES = 96  # 8 bytes each: a hint fits the 1 KiB cap of a descriptor
JPEG_MAGIC = b"\xff\xd8\xff"

# Histogram schemes: name -> (wire code, number of bins). Codes are part of the wire format: never reuse one.
# The names are drone_agent.perception.descriptor's: OpenCV HSV or raw BGR, 8x8x8 bins.
HISTOGRAM_SCHEMES: dict[str, tuple[int, int]] = {
    "hsv888": (1, 512),
    "bgr888": (2, 512),
}
SCHEME_BY_CODE: dict[int, str] = {code: name for name, (code, _) in HISTOGRAM_SCHEMES.items()}
ID_REGEX = f"^{ID_PATTERN.pattern}$"  # checked by pydantic-core's regex engine, where $ is the very end


_FLOAT32 = struct.Struct("<f")


def as_float32(value: float) -> float:
    """The float32 nearest to `value`, as the wire will carry it (fields are bounded well inside its range)."""
    rounded: float = _FLOAT32.unpack(_FLOAT32.pack(value))[0]
    return rounded


def _check_scheme(name: str) -> str:
    if name not in HISTOGRAM_SCHEMES:
        raise ValueError(f"unknown histogram scheme {name!r}; known: {sorted(HISTOGRAM_SCHEMES)}")
    return name


def _check_hex(text: str) -> str:
    if any(c not in "0123456789abcdef" for c in text):
        raise ValueError("map hash must be lowercase hex")
    return text


Id = Annotated[str, Field(pattern=ID_REGEX)]
Seq = Annotated[int, Field(ge=0, le=MAX_SEQ)]
Count = Annotated[int, Field(ge=0, le=MAX_COUNT)]
Seconds = Annotated[float, Field(ge=0.0, le=MAX_SECONDS, allow_inf_nan=False)]
Metres32 = Annotated[
    float, Field(ge=-MAX_METRES, le=MAX_METRES, allow_inf_nan=False), AfterValidator(as_float32)
]
Sigma32 = Annotated[float, Field(ge=0.0, le=MAX_METRES, allow_inf_nan=False), AfterValidator(as_float32)]
# RDE density is 1 / (1 + non-negative terms): in (0, 1], plus slack for float rounding of those terms.
Density32 = Annotated[float, Field(ge=0.0, le=1.0 + 1e-6, allow_inf_nan=False), AfterValidator(as_float32)]
Metres64 = Annotated[float, Field(ge=-MAX_METRES, le=MAX_METRES, allow_inf_nan=False)]
Radians = Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi, allow_inf_nan=False)]
RotationEntry = Annotated[float, Field(ge=-1.0 - 1e-6, le=1.0 + 1e-6, allow_inf_nan=False)]
MapHash = Annotated[str, Field(max_length=64), AfterValidator(_check_hex)]
Vec3 = tuple[Metres32, Metres32, Metres32]


class Frozen(BaseModel):
    """Base of every message: immutable, no unknown fields, no NaN or infinity anywhere.

    Bytes fields go as base64 in pydantic's own JSON, so model_dump_json works on any histogram.
    """

    model_config = ConfigDict(
        frozen=True, extra="forbid", allow_inf_nan=False, ser_json_bytes="base64", val_json_bytes="base64"
    )


class MessageKind(IntEnum):
    """The envelope's kind code; part of the wire format, never renumbered."""

    DESCRIPTOR = 1
    DIGEST = 2
    SYNC_REQUEST = 3
    STATUS = 4
    GLOBAL_MAP = 5
    IMAGE = 6
    PAIR_HINT = 7


class LandmarkDescriptor(Frozen):
    """One landmark, immutable: (origin, seq) names it forever. Position is in the origin's local frame.

    The drone's own position at capture is not carried (it does not fit the 600-byte budget);
    Status.position gives the trajectory instead.
    """

    origin: Id
    seq: Seq
    captured_at: Seconds
    position: Vec3
    sigma: Sigma32
    scheme: Annotated[str, AfterValidator(_check_scheme)]
    histogram: Annotated[bytes, Field(max_length=4096)]
    density: Density32
    has_image: bool

    @model_validator(mode="after")
    def _histogram_matches_scheme(self) -> Self:
        bins = HISTOGRAM_SCHEMES[self.scheme][1]
        if len(self.histogram) != bins:
            raise ValueError(f"scheme {self.scheme} has {bins} bins, histogram has {len(self.histogram)}")
        return self


class PairHint(Frozen):
    """An alignment `origin` found between origins a < b: the matches (a's seq, b's seq) that agree.

    A record of the origin's stream like its descriptors (same seqs, keys and gossip). Peers do not
    trust it: they refit and re-test it on their own copies of the landmarks (verification is cheap,
    the search that found it is not). A later hint of the same origin for the pair replaces it.
    """

    origin: Id
    seq: Seq
    a: Id
    b: Id
    matches: Annotated[tuple[tuple[Seq, Seq], ...], Field(min_length=2, max_length=MAX_HINT_MATCHES)]

    @model_validator(mode="after")
    def _ordered_pair_with_distinct_matches(self) -> Self:
        if not self.a < self.b:
            raise ValueError(f"pair must be ordered a < b, got {self.a!r}, {self.b!r}")
        if len(set(self.matches)) != len(self.matches):
            raise ValueError("matches repeat")
        return self


class Digest(Frozen):
    """What an agent holds: the highest contiguous seq per origin (a version vector) and its own next seq."""

    agent: Id
    next_seq: Annotated[int, Field(ge=0, le=MAX_SEQ + 1)]
    held: Annotated[dict[Id, Seq], Field(max_length=MAX_ORIGINS)]


class SeqRange(Frozen):
    """An inclusive range of seqs, first <= last."""

    first: Seq
    last: Seq

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.first > self.last:
            raise ValueError(f"range {self.first}..{self.last} is reversed")
        return self


class SyncRequest(Frozen):
    """A directed catch-up query: "requester wants origin's descriptors in these seq ranges"."""

    requester: Id
    origin: Id
    ranges: Annotated[tuple[SeqRange, ...], Field(min_length=1, max_length=MAX_SYNC_RANGES)]


class Traffic(Frozen):
    """Messages and bytes in and out for one key kind."""

    msgs_in: Count = 0
    bytes_in: Count = 0
    msgs_out: Count = 0
    bytes_out: Count = 0


class SourceHealth(Frozen):
    """Whether a data source (camera, mavlink) is delivering, and a short note why not."""

    ok: bool
    detail: Annotated[str, Field(max_length=MAX_DETAIL_CHARS)] = ""


class Alignment(str, Enum):
    """How far this agent's map is aligned with its peers'."""

    ALONE = "alone"
    PARTIAL = "partial"
    ALIGNED = "aligned"


class Status(Frozen):
    """What an operator wants to see of one agent; `position` (own local frame) draws its trajectory."""

    agent: Id
    uptime_s: Seconds
    own_landmarks: Count
    peer_landmarks: Count
    fused_landmarks: Count
    mapped_landmarks: Count  # landmarks the map of `map_hash` was built from: behind own + peer while it rebuilds
    peers_seen: Annotated[tuple[Id, ...], Field(max_length=MAX_PEERS)]
    alignment: Alignment
    consensus_origin: Id | None
    aligned_origins: Annotated[tuple[Id, ...], Field(max_length=MAX_ORIGINS)]
    traffic: dict[KeyKind, Traffic]
    rejected: Annotated[dict[Annotated[str, Field(min_length=1, max_length=32)], Count], Field(max_length=64)]
    sources: Annotated[dict[Id, SourceHealth], Field(max_length=16)]
    map_hash: MapHash
    position: Vec3 | None
    # The map is not done with what it holds: a rebuild runs or waits, or a hint it found is still being
    # published. One map hash over agents none of which is busy is one finished map.
    map_busy: bool = False


class FramePose(Frozen):
    """An origin's local frame expressed in the consensus frame: translation, yaw, optional full rotation.

    `rotation` is a row-major 3x3 matrix when the 6-DoF model was used; yaw alone otherwise.
    """

    x: Metres64
    y: Metres64
    z: Metres64
    yaw: Radians
    rotation: (
        tuple[
            RotationEntry, RotationEntry, RotationEntry,
            RotationEntry, RotationEntry, RotationEntry,
            RotationEntry, RotationEntry, RotationEntry,
        ]
        | None
    ) = None


class LandmarkRef(Frozen):
    """Names one descriptor."""

    origin: Id
    seq: Seq


class FusedLandmark(Frozen):
    """A landmark in the consensus frame and the descriptors that were fused into it."""

    position: Vec3
    sigma: Sigma32
    sources: Annotated[tuple[LandmarkRef, ...], Field(min_length=1, max_length=MAX_SOURCES_PER_LANDMARK)]


class GlobalMap(Frozen):
    """An agent's snapshot of the global map of its connected component, in the consensus frame."""

    agent: Id
    consensus_origin: Id
    map_hash: MapHash
    frames: Annotated[dict[Id, FramePose], Field(max_length=MAX_ORIGINS)]
    landmarks: Annotated[tuple[FusedLandmark, ...], Field(max_length=MAX_FUSED_LANDMARKS)]


class LandmarkImage(Frozen):
    """The JPEG of one landmark's frame, served on request only."""

    origin: Id
    seq: Seq
    jpeg: Annotated[bytes, Field(min_length=len(JPEG_MAGIC), max_length=MAX_IMAGE_BYTES)]

    @model_validator(mode="after")
    def _is_jpeg(self) -> Self:
        if not self.jpeg.startswith(JPEG_MAGIC):
            raise ValueError("image is not a JPEG (no FF D8 FF start marker)")
        return self


Message = LandmarkDescriptor | PairHint | Digest | SyncRequest | Status | GlobalMap | LandmarkImage

KIND_OF: dict[type[Frozen], MessageKind] = {
    LandmarkDescriptor: MessageKind.DESCRIPTOR,
    Digest: MessageKind.DIGEST,
    SyncRequest: MessageKind.SYNC_REQUEST,
    Status: MessageKind.STATUS,
    GlobalMap: MessageKind.GLOBAL_MAP,
    LandmarkImage: MessageKind.IMAGE,
    PairHint: MessageKind.PAIR_HINT,
}

KEY_KIND_OF: dict[MessageKind, KeyKind] = {
    MessageKind.DESCRIPTOR: KeyKind.LANDMARK,
    MessageKind.DIGEST: KeyKind.DIGEST,
    MessageKind.SYNC_REQUEST: KeyKind.SYNC,
    MessageKind.STATUS: KeyKind.STATUS,
    MessageKind.GLOBAL_MAP: KeyKind.MAP,
    MessageKind.IMAGE: KeyKind.IMAGE,
    MessageKind.PAIR_HINT: KeyKind.LANDMARK,
}


def author_of(message: Message) -> str:
    """The id of whoever wrote `message` (the envelope carries it once)."""
    if isinstance(message, (LandmarkDescriptor, PairHint, LandmarkImage)):
        return message.origin
    if isinstance(message, SyncRequest):
        return message.requester
    return message.agent
