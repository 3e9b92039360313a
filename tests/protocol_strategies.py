"""Hypothesis strategies for every protocol message, shared by the protocol tests."""
from __future__ import annotations

import math

from hypothesis import strategies as st

from protocol.keys import MAX_SEQ, KeyKind
from protocol.models import (
    HISTOGRAM_SCHEMES,
    JPEG_MAGIC,
    MAX_METRES,
    MAX_SECONDS,
    Alignment,
    Digest,
    FramePose,
    FusedLandmark,
    GlobalMap,
    LandmarkDescriptor,
    LandmarkImage,
    LandmarkRef,
    Message,
    PairHint,
    SeqRange,
    SourceHealth,
    Status,
    SyncRequest,
    Traffic,
)

ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=32)
seqs = st.integers(min_value=0, max_value=MAX_SEQ)
counts = st.integers(min_value=0, max_value=2**63 - 1)
seconds = st.floats(min_value=0.0, max_value=MAX_SECONDS, allow_nan=False)
metres32 = st.floats(min_value=-MAX_METRES, max_value=MAX_METRES, allow_nan=False, width=32)
metres64 = st.floats(min_value=-MAX_METRES, max_value=MAX_METRES, allow_nan=False)
sigmas = st.floats(min_value=0.0, max_value=MAX_METRES, allow_nan=False, width=32)
units = st.floats(min_value=0.0, max_value=1.0, width=32)
vec3 = st.tuples(metres32, metres32, metres32)
hexes = st.text(alphabet="0123456789abcdef", max_size=64)


@st.composite
def descriptors(draw: st.DrawFn) -> LandmarkDescriptor:
    scheme = draw(st.sampled_from(sorted(HISTOGRAM_SCHEMES)))
    bins = HISTOGRAM_SCHEMES[scheme][1]
    return LandmarkDescriptor(
        origin=draw(ids), seq=draw(seqs), captured_at=draw(seconds), position=draw(vec3),
        sigma=draw(sigmas), scheme=scheme, histogram=draw(st.binary(min_size=bins, max_size=bins)),
        density=draw(units), has_image=draw(st.booleans()),
    )


digests = st.builds(
    Digest, agent=ids, next_seq=st.integers(0, MAX_SEQ + 1), held=st.dictionaries(ids, seqs, max_size=20)
)


@st.composite
def seq_ranges(draw: st.DrawFn) -> SeqRange:
    first, last = sorted((draw(seqs), draw(seqs)))
    return SeqRange(first=first, last=last)


sync_requests = st.builds(
    SyncRequest, requester=ids, origin=ids, ranges=st.lists(seq_ranges(), min_size=1, max_size=8).map(tuple)
)
traffics = st.builds(Traffic, msgs_in=counts, bytes_in=counts, msgs_out=counts, bytes_out=counts)
statuses = st.builds(
    Status,
    agent=ids, uptime_s=seconds, own_landmarks=counts, peer_landmarks=counts, fused_landmarks=counts,
    mapped_landmarks=counts,
    peers_seen=st.lists(ids, max_size=8).map(tuple), alignment=st.sampled_from(list(Alignment)),
    consensus_origin=st.none() | ids, aligned_origins=st.lists(ids, max_size=8).map(tuple),
    traffic=st.dictionaries(st.sampled_from(list(KeyKind)), traffics, max_size=len(KeyKind)),
    rejected=st.dictionaries(ids, counts, max_size=5),
    sources=st.dictionaries(ids, st.builds(SourceHealth, ok=st.booleans(), detail=st.text(max_size=120)), max_size=3),
    map_hash=hexes, position=st.none() | vec3, map_busy=st.booleans(),
)
rotations = st.tuples(*[st.floats(min_value=-1.0, max_value=1.0)] * 9)
frame_poses = st.builds(
    FramePose, x=metres64, y=metres64, z=metres64, yaw=st.floats(min_value=-2 * math.pi, max_value=2 * math.pi),
    rotation=st.none() | rotations,
)
fused = st.builds(
    FusedLandmark, position=vec3, sigma=sigmas,
    sources=st.lists(st.builds(LandmarkRef, origin=ids, seq=seqs), min_size=1, max_size=4).map(tuple),
)
global_maps = st.builds(
    GlobalMap, agent=ids, consensus_origin=ids, map_hash=hexes,
    frames=st.dictionaries(ids, frame_poses, max_size=5), landmarks=st.lists(fused, max_size=10).map(tuple),
)
images = st.builds(
    LandmarkImage, origin=ids, seq=seqs, jpeg=st.binary(max_size=2000).map(lambda tail: JPEG_MAGIC + tail)
)
pair_hints = st.builds(
    lambda origin, seq, pair, matches: PairHint(origin=origin, seq=seq, a=min(pair), b=max(pair), matches=matches),
    ids, seqs, st.lists(ids, min_size=2, max_size=2, unique=True),
    st.lists(st.tuples(seqs, seqs), min_size=2, max_size=96, unique=True).map(tuple),
)
messages: st.SearchStrategy[Message] = st.one_of(
    descriptors(), digests, sync_requests, statuses, global_maps, images, pair_hints
)


def example_descriptor(origin: str = "d07", seq: int = 300) -> LandmarkDescriptor:
    """A realistic descriptor: an HSV 8x8x8 histogram quantised to uint8 (max bin 255)."""
    histogram = bytes((i * 37 + 11) % 256 if i % 3 else 0 for i in range(512))
    return LandmarkDescriptor(
        origin=origin, seq=seq, captured_at=1765690000.125, position=(12.5, -40.25, 0.0), sigma=1.5,
        scheme="hsv888", histogram=histogram, density=0.42, has_image=True,
    )


def example_messages() -> list[Message]:
    """One realistic message of every kind, each field populated."""
    ref = LandmarkRef(origin="d02", seq=7)
    return [
        example_descriptor(),
        Digest(agent="d01", next_seq=12, held={"d01": 11, "d02": 7, "d03": 0}),
        SyncRequest(requester="d01", origin="d02", ranges=(SeqRange(first=0, last=3), SeqRange(first=8, last=9))),
        Status(
            agent="d01", uptime_s=62.5, own_landmarks=12, peer_landmarks=20, fused_landmarks=25,
            mapped_landmarks=31,
            peers_seen=("d02", "d03"), alignment=Alignment.PARTIAL, consensus_origin="d01",
            aligned_origins=("d01", "d02"), traffic={KeyKind.LANDMARK: Traffic(msgs_in=20, bytes_in=11920)},
            rejected={"bad_mac": 3}, sources={"camera": SourceHealth(ok=True), "mavlink": SourceHealth(ok=False, detail="no heartbeat")},
            map_hash="9f" * 32, position=(10.0, -3.5, -40.0), map_busy=True,
        ),
        GlobalMap(
            agent="d01", consensus_origin="d01", map_hash="9f" * 32,
            frames={"d01": FramePose(x=0.0, y=0.0, z=0.0, yaw=0.0), "d02": FramePose(x=5.0, y=-2.0, z=0.0, yaw=0.3, rotation=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))},
            landmarks=(FusedLandmark(position=(1.0, 2.0, 0.0), sigma=0.8, sources=(ref, LandmarkRef(origin="d01", seq=3))),),
        ),
        PairHint(origin="d02", seq=8, a="d01", b="d02", matches=((3, 0), (4, 2), (9, 5))),
        LandmarkImage(origin="d02", seq=7, jpeg=JPEG_MAGIC + bytes(range(200))),
    ]
