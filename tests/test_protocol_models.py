"""Message models: frozen, bounded, finite; invalid values are refused at construction."""
from __future__ import annotations

import math
from typing import Any

import pytest
from pydantic import ValidationError

from protocol.models import (
    MAX_ORIGINS,
    Digest,
    FramePose,
    FusedLandmark,
    LandmarkDescriptor,
    LandmarkImage,
    LandmarkRef,
    SeqRange,
    SyncRequest,
    as_float32,
)
from protocol_strategies import example_descriptor


def _descriptor(**changes: Any) -> dict[str, Any]:
    fields = example_descriptor().model_dump()
    fields.update(changes)
    return fields


def test_descriptor_is_frozen_and_hashable() -> None:
    descriptor = example_descriptor()
    with pytest.raises(ValidationError):
        descriptor.seq = 4
    assert len({descriptor, example_descriptor()}) == 1


def test_float32_fields_are_rounded_so_a_model_equals_its_wire_copy() -> None:
    descriptor = LandmarkDescriptor(**_descriptor(position=(0.1, 0.2, 0.3), density=0.1))
    assert descriptor.position == (as_float32(0.1), as_float32(0.2), as_float32(0.3))
    assert descriptor.position[0] != 0.1
    assert descriptor.density == as_float32(0.1)
    rounding_slack = LandmarkDescriptor(**_descriptor(density=1.0 + 1e-15))
    assert rounding_slack.density == 1.0


@pytest.mark.parametrize(
    "changes",
    [
        {"origin": "D07"},
        {"origin": ""},
        {"origin": "x" * 33},
        {"origin": "d07\n"},
        {"seq": -1},
        {"seq": 2**32},
        {"captured_at": math.nan},
        {"captured_at": math.inf},
        {"captured_at": -1.0},
        {"position": (math.nan, 0.0, 0.0)},
        {"position": (0.0, -math.inf, 0.0)},
        {"position": (2e6, 0.0, 0.0)},
        {"position": (0.0, 0.0)},
        {"sigma": -0.5},
        {"density": 1.5},
        {"density": 1.01},
        {"density": math.nan},
        {"scheme": "hsv999"},
        {"histogram": bytes(511)},
        {"histogram": bytes(513)},
        {"extra_field": 1},
    ],
)
def test_descriptor_refuses_invalid_values(changes: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        LandmarkDescriptor(**_descriptor(**changes))


def test_histogram_length_follows_the_scheme() -> None:
    bgr = LandmarkDescriptor(**_descriptor(scheme="bgr888"))
    assert bgr.scheme == "bgr888" and len(bgr.histogram) == 512
    with pytest.raises(ValidationError):
        LandmarkDescriptor(**_descriptor(scheme="bgr888", histogram=bytes(64)))


def test_digest_bounds() -> None:
    Digest(agent="d01", next_seq=0, held={})
    with pytest.raises(ValidationError):
        Digest(agent="d01", next_seq=0, held={"Bad": 1})
    with pytest.raises(ValidationError):
        Digest(agent="d01", next_seq=0, held={"d02": -1})
    with pytest.raises(ValidationError):
        Digest(agent="d01", next_seq=0, held={f"o{i}": 0 for i in range(MAX_ORIGINS + 1)})


def test_sync_ranges_are_ordered_and_bounded() -> None:
    with pytest.raises(ValidationError):
        SeqRange(first=5, last=4)
    with pytest.raises(ValidationError):
        SyncRequest(requester="d01", origin="d02", ranges=())
    with pytest.raises(ValidationError):
        SyncRequest(requester="d01", origin="d02", ranges=tuple(SeqRange(first=i, last=i) for i in range(65)))


def test_frame_pose_and_fused_landmark_bounds() -> None:
    with pytest.raises(ValidationError):
        FramePose(x=0.0, y=0.0, z=0.0, yaw=7.0)
    with pytest.raises(ValidationError):
        FramePose(x=0.0, y=0.0, z=0.0, yaw=0.0, rotation=(2.0,) + (0.0,) * 8)
    with pytest.raises(ValidationError):
        FusedLandmark(position=(0.0, 0.0, 0.0), sigma=1.0, sources=())
    ok = FusedLandmark(position=(0.0, 0.0, 0.0), sigma=1.0, sources=(LandmarkRef(origin="a", seq=0),))
    assert ok.sources[0].origin == "a"


def test_image_must_be_a_jpeg() -> None:
    LandmarkImage(origin="d01", seq=0, jpeg=b"\xff\xd8\xff\xe0rest")
    with pytest.raises(ValidationError):
        LandmarkImage(origin="d01", seq=0, jpeg=b"\x89PNG\r\n\x1a\n")
