"""Builds and parses every Zenoh key expression the swarm uses, under one swarm id prefix.

Layout: swarm/<swarm>/<kind>/<agent>, or swarm/<swarm>/<kind>/<origin>/<seq> for the per-landmark
kinds (lm, img, and lms: a batch of lm records named by its first seq). Builders raise ValueError on
our own bad ids; parse_key raises ProtocolError(BAD_KEY) on a key from the network that does not parse
exactly: nothing is guessed.
"""
from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from enum import Enum
from typing import TypeGuard

from protocol.errors import ProtocolError, Reason

ROOT = "swarm"
MAX_ID_LENGTH = 32
ID_PATTERN = re.compile(rf"[a-z0-9_-]{{1,{MAX_ID_LENGTH}}}")
MAX_SEQ = 2**32 - 1
MAX_KEY_LENGTH = 128
_SEQ_PATTERN = re.compile(r"0|[1-9][0-9]{0,9}")


class KeyKind(str, Enum):
    """What a key names; the value is the key's kind chunk."""

    LANDMARK = "lm"
    BATCH = "lms"  # several of one origin's lm records in one sample (protocol/batch.py)
    DIGEST = "digest"
    MAP = "map"
    IMAGE = "img"
    STATUS = "status"
    ALIVE = "alive"
    SYNC = "sync"


PER_LANDMARK_KINDS = frozenset({KeyKind.LANDMARK, KeyKind.IMAGE, KeyKind.BATCH})  # <kind>/<origin>/<seq>


@dataclass(frozen=True, slots=True)
class ParsedKey:
    """A parsed key: `agent` is the origin for per-landmark kinds, and `seq` is None for the others."""

    swarm: str
    kind: KeyKind
    agent: str
    seq: int | None = None


def is_valid_id(value: object) -> TypeGuard[str]:
    """True if `value` is a swarm, agent or origin id: 1..32 chars of [a-z0-9_-]."""
    return isinstance(value, str) and len(value) <= MAX_ID_LENGTH and _is_id_text(value)


@functools.lru_cache(maxsize=4096)
def _is_id_text(value: str) -> bool:
    """The pattern's verdict, remembered: a swarm has few ids, and each digest and record names some
    (only short strings come here, so the cache stays a few hundred KB whatever a peer sends)."""
    return ID_PATTERN.fullmatch(value) is not None


def check_id(value: object, what: str = "id") -> str:
    """Return `value` if it is a valid id, else raise ValueError naming `what` (our own misuse)."""
    if not is_valid_id(value):
        raise ValueError(f"invalid {what} {value!r}: expected 1..32 characters of [a-z0-9_-]")
    return value


def check_seq(value: object) -> int:
    """Return `value` if it is a landmark sequence number (int in 0..MAX_SEQ), else raise ValueError."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEQ:
        raise ValueError(f"invalid seq {value!r}: expected an int in 0..{MAX_SEQ}")
    return value


def _prefix(swarm: str) -> str:
    return f"{ROOT}/{check_id(swarm, 'swarm id')}"


def _per_landmark_key(swarm: str, kind: KeyKind, origin: str, seq: int) -> str:
    return f"{_prefix(swarm)}/{kind.value}/{check_id(origin, 'origin id')}/{check_seq(seq)}"


def landmark_key(swarm: str, origin: str, seq: int) -> str:
    """Key of one landmark descriptor: swarm/<swarm>/lm/<origin>/<seq>."""
    return _per_landmark_key(swarm, KeyKind.LANDMARK, origin, seq)


def image_key(swarm: str, origin: str, seq: int) -> str:
    """Key of one landmark's frame image (served on request): swarm/<swarm>/img/<origin>/<seq>."""
    return _per_landmark_key(swarm, KeyKind.IMAGE, origin, seq)


def batch_key(swarm: str, origin: str, first_seq: int) -> str:
    """Key of a batch of one origin's records, named by its first seq: swarm/<swarm>/lms/<origin>/<seq>."""
    return _per_landmark_key(swarm, KeyKind.BATCH, origin, first_seq)


def agent_key(swarm: str, kind: KeyKind, agent: str) -> str:
    """Key of a per-agent kind (digest, map, status, alive, sync): swarm/<swarm>/<kind>/<agent>."""
    if kind in PER_LANDMARK_KINDS:
        raise ValueError(f"{kind.value} keys need an origin and a seq: use landmark_key/image_key/batch_key")
    return f"{_prefix(swarm)}/{kind.value}/{check_id(agent, 'agent id')}"


def digest_key(swarm: str, agent: str) -> str:
    """Key an agent puts its periodic digest (version vector) on."""
    return agent_key(swarm, KeyKind.DIGEST, agent)


def map_key(swarm: str, agent: str) -> str:
    """Key of an agent's global-map queryable."""
    return agent_key(swarm, KeyKind.MAP, agent)


def status_key(swarm: str, agent: str) -> str:
    """Key an agent publishes (and serves) its status on."""
    return agent_key(swarm, KeyKind.STATUS, agent)


def alive_key(swarm: str, agent: str) -> str:
    """Key of an agent's liveliness token."""
    return agent_key(swarm, KeyKind.ALIVE, agent)


def sync_key(swarm: str, agent: str) -> str:
    """Key of an agent's directed catch-up queryable ("send me origin X seqs a..b")."""
    return agent_key(swarm, KeyKind.SYNC, agent)


def kind_wildcard(swarm: str, kind: KeyKind) -> str:
    """Key expression matching every key of `kind` in the swarm, e.g. swarm/<s>/lm/** or swarm/<s>/status/*."""
    suffix = "**" if kind in PER_LANDMARK_KINDS else "*"
    return f"{_prefix(swarm)}/{kind.value}/{suffix}"


def origin_wildcard(swarm: str, kind: KeyKind, origin: str) -> str:
    """Key expression matching every landmark (or image) of one origin: swarm/<s>/lm/<origin>/*."""
    if kind not in PER_LANDMARK_KINDS:
        raise ValueError(f"{kind.value} keys are not numbered per origin")
    return f"{_prefix(swarm)}/{kind.value}/{check_id(origin, 'origin id')}/*"


def swarm_wildcard(swarm: str) -> str:
    """Key expression matching everything of one swarm (for tools that watch it all)."""
    return f"{_prefix(swarm)}/**"


def _bad(key: str, why: str) -> ProtocolError:
    shown = key if len(key) <= 64 else key[:64] + "..."
    return ProtocolError(Reason.BAD_KEY, f"{why} in key {shown!r}")


def parse_key(key: str) -> ParsedKey:
    """Parse a concrete key received from the network; raise ProtocolError(BAD_KEY) unless it is exact."""
    if not isinstance(key, str):
        raise ProtocolError(Reason.BAD_KEY, f"key is a {type(key).__name__}, not a str")
    if len(key) > MAX_KEY_LENGTH:
        raise _bad(key, f"more than {MAX_KEY_LENGTH} characters")
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise _bad(key, f"not of the form {ROOT}/<swarm>/<kind>/...")
    swarm, kind_text, rest = parts[1], parts[2], parts[3:]
    if not is_valid_id(swarm):
        raise _bad(key, "invalid swarm id")
    try:
        kind = KeyKind(kind_text)
    except ValueError:
        raise _bad(key, f"unknown kind {kind_text!r}") from None
    expected_chunks = 2 if kind in PER_LANDMARK_KINDS else 1
    if len(rest) != expected_chunks:
        raise _bad(key, f"{kind.value} keys have {expected_chunks} chunk(s) after the kind")
    if not is_valid_id(rest[0]):
        raise _bad(key, "invalid agent/origin id")
    if expected_chunks == 1:
        return ParsedKey(swarm, kind, rest[0])
    if _SEQ_PATTERN.fullmatch(rest[1]) is None or int(rest[1]) > MAX_SEQ:
        raise _bad(key, f"seq is not a canonical integer in 0..{MAX_SEQ}")
    return ParsedKey(swarm, kind, rest[0], int(rest[1]))


def key_kind(key: str) -> KeyKind:
    """What kind of key this is; raises ProtocolError(BAD_KEY) if it does not parse."""
    return parse_key(key).kind


def build_key(parsed: ParsedKey) -> str:
    """The key a ParsedKey came from (parse_key's inverse)."""
    if parsed.kind in PER_LANDMARK_KINDS:
        if parsed.seq is None:
            raise ValueError(f"{parsed.kind.value} keys need a seq")
        return _per_landmark_key(parsed.swarm, parsed.kind, parsed.agent, parsed.seq)
    if parsed.seq is not None:
        raise ValueError(f"{parsed.kind.value} keys carry no seq")
    return agent_key(parsed.swarm, parsed.kind, parsed.agent)
