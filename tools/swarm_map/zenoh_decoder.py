"""The zenoh-cli decoder `swarm`: any payload of ours (or garbage) to one line of JSON, never a traceback.

zenoh-cli calls `decode(key, value)` for every sample. The MAC is checked when a swarm key is found
in $SWARM_KEY_FILE; otherwise the message is decoded unverified and says "verified": false.
"""
from __future__ import annotations

import json
import os
from functools import lru_cache
from typing import Any


from protocol import codec
from protocol.auth import SwarmKeyError, load_swarm_key
from protocol.errors import ProtocolError, Reason
from protocol.batch import decode_batch
from protocol.keys import KeyKind, ParsedKey, landmark_key, parse_key
from protocol.models import MessageKind
from protocol.wire import decode_body
from tools.swarm_map.connection import KEY_FILE_VARIABLE

JSON_KINDS = frozenset(kind.name.lower() for kind in MessageKind)
RESERVED_FIELDS = frozenset({"key", "bytes", "verified", "format", "mac", "error", "key_error"})


def decode(key: str, value: bytes) -> str:
    """zenoh-cli's decoder hook: one line of JSON describing `value` received on `key` (a str or a KeyExpr);
    a batch (an lms key) gives a line per record, each as if it had come alone on its lm key."""
    swarm_key, key_error = key_from_environment()
    lines = []
    for fields in _described(str(key), value, swarm_key):
        if key_error:
            fields["key_error"] = key_error
        lines.append(json.dumps(fields, separators=(",", ":"), ensure_ascii=True))
    return "\n".join(lines)


def _described(key: str, value: object, swarm_key: bytes | None) -> list[dict[str, Any]]:
    """`describe` of the sample, or of each record of a batch on its own lm key; never raises."""
    try:
        batch = _batch_key(key)
        if batch is None or batch.seq is None or not isinstance(value, (bytes, bytearray, memoryview)):
            return [describe(key, value, swarm_key)]  # type: ignore[arg-type]
        try:
            records = decode_batch(bytes(value), batch.seq)
        except ProtocolError as error:
            return [{"key": key, "bytes": len(value), "verified": False, "error": str(error)}]
        return [describe(landmark_key(batch.swarm, batch.agent, seq), payload, swarm_key) for seq, payload in records]
    except Exception as error:  # noqa: BLE001 - a decoder bug must print a line, not kill the CLI
        return [{"key": key, "verified": False, "error": f"decoder failed: {type(error).__name__}: {error}"}]


def key_from_environment() -> tuple[bytes | None, str | None]:
    """The swarm key named by $SWARM_KEY_FILE, or (None, why not) when it is unset or unusable."""
    path = os.environ.get(KEY_FILE_VARIABLE, "")
    return _load_key(path) if path else (None, None)


@lru_cache(maxsize=4)
def _load_key(path: str) -> tuple[bytes | None, str | None]:
    try:
        return load_swarm_key(path), None
    except SwarmKeyError as error:
        return None, str(error)


def describe(key: str, value: bytes, swarm_key: bytes | None) -> dict[str, Any]:
    """A JSON-ready dict of one payload: the message (blobs summarised) and whether its MAC was verified."""
    head: dict[str, Any] = {"key": key}
    if not isinstance(value, (bytes, bytearray, memoryview)):
        return head | {"verified": False, "error": f"payload is a {type(value).__name__}, not bytes"}
    data = bytes(value)
    head["bytes"] = len(data)
    if data[:1] == b"{":
        return head | _describe_json(data)
    try:
        return head | _describe_envelope(key, data, swarm_key)
    except ProtocolError as error:
        return head | {"verified": False, "error": str(error)}


def _batch_key(key: str) -> ParsedKey | None:
    try:
        parsed = parse_key(key)
    except ProtocolError:
        return None
    return parsed if parsed.kind is KeyKind.BATCH else None


def _describe_json(data: bytes) -> dict[str, Any]:
    """A reply to `?format=json`: passed through but never trusted (no MAC); it cannot claim our fields."""
    try:
        parsed = json.loads(data)
    except (UnicodeDecodeError, ValueError) as error:
        return {"verified": False, "error": f"malformed: not JSON: {str(error)[:80]}"}
    if not isinstance(parsed, dict) or parsed.get("kind") not in JSON_KINDS:
        return {"verified": False, "error": "malformed: JSON payload is not one of our messages (no known kind)"}
    return {"verified": False, "format": "json"} | {k: v for k, v in parsed.items() if k not in RESERVED_FIELDS}


def _describe_envelope(key: str, data: bytes, swarm_key: bytes | None) -> dict[str, Any]:
    swarm, author, kind, body = codec.open_unverified(data)
    mac_note = f"no swarm key (${KEY_FILE_VARIABLE})"
    if swarm_key is not None:
        try:
            envelope = codec.decode_envelope(data, swarm_key, swarm=swarm, keyexpr=_concrete(key, swarm))
        except ProtocolError as error:
            if error.reason is not Reason.BAD_MAC:
                raise
            mac_note = "MAC does not match the swarm key"
        else:
            return {"verified": True, "swarm": swarm, "author": author} | codec.to_jsonable(envelope.message)
    message = decode_body(kind, author, body)
    return {"verified": False, "mac": mac_note, "swarm": swarm, "author": author} | codec.to_jsonable(message)


def _concrete(key: str, swarm: str) -> str | None:
    """The key to check the payload against, or None when it is not one of this swarm's concrete keys."""
    try:
        return key if parse_key(key).swarm == swarm else None
    except ProtocolError:
        return None


