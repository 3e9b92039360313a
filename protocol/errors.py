"""The one error a peer's bad input raises, with a reason code callers can count.

Our own misuse (building a key from an invalid id, encoding with a short key) raises ValueError or
TypeError instead: a ProtocolError always means "the peer sent something wrong".
"""
from __future__ import annotations

from enum import Enum


class Reason(str, Enum):
    """Why a key or payload from the network was rejected; the values are stable counter labels."""

    TOO_LARGE = "too_large"
    MALFORMED = "malformed"
    UNSUPPORTED_VERSION = "unsupported_version"
    UNKNOWN_KIND = "unknown_kind"
    WRONG_SWARM = "wrong_swarm"
    BAD_MAC = "bad_mac"
    SCHEMA = "schema"
    BAD_KEY = "bad_key"
    KEY_MISMATCH = "key_mismatch"


class ProtocolError(Exception):
    """A peer's key or payload was rejected; `reason` says why, `detail` is for the log line."""

    def __init__(self, reason: Reason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail
