"""Several of one origin's records in one sample, on `lms/<origin>/<first seq>`.

A drone commits its own records in groups, and a group goes out as one put: Zenoh and every peer
then handle one message instead of one per record (routing, a callback and a loop wake-up each). On
50 drones sharing two cores, that per-message work kept the swarm ~290,000 deliveries behind.

The body is a bounded msgpack array of [seq, payload] pairs in increasing seq, the first one the
key's. Each payload is the record exactly as it goes on `lm/<origin>/<seq>`, sealed on its own, so
the container carries no MAC: a receiver checks every record as if it had come alone, and a forged
or torn batch can only be rejected, never let a record in.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import msgpack  # type: ignore[import-untyped]

from protocol.codec import MAX_BYTES_OF_KEY
from protocol.errors import ProtocolError, Reason
from protocol.keys import MAX_SEQ, KeyKind

MAX_RECORDS = 64
MAX_RECORD_BYTES = MAX_BYTES_OF_KEY[KeyKind.LANDMARK]
MAX_BATCH_BYTES = MAX_RECORDS * (MAX_RECORD_BYTES + 16)  # the records and their msgpack framing
_UNPACK_LIMITS: dict[str, Any] = {
    "use_list": False,
    "raw": False,
    "max_str_len": 0,
    "max_bin_len": MAX_RECORD_BYTES,
    "max_array_len": MAX_RECORDS,
    "max_map_len": 0,
    "max_ext_len": 0,
}


def encode_batch(records: Sequence[tuple[int, bytes]]) -> bytes:
    """One origin's sealed records as a batch body; ValueError unless 1..MAX_RECORDS in increasing seq."""
    if not 1 <= len(records) <= MAX_RECORDS:
        raise ValueError(f"a batch holds 1..{MAX_RECORDS} records, got {len(records)}")
    seqs = [seq for seq, _ in records]
    if any(later <= earlier for earlier, later in zip(seqs, seqs[1:])):
        raise ValueError("a batch's seqs must increase")
    return msgpack.packb([[seq, bytes(payload)] for seq, payload in records], use_bin_type=True)


def decode_batch(data: bytes, first_seq: int) -> list[tuple[int, bytes]]:
    """The (seq, sealed payload) pairs of a batch that arrived on a key naming `first_seq`.

    Raises ProtocolError for anything but a well-formed batch; the payloads themselves are not
    checked here (each is decoded later as if it had arrived on its own lm key).
    """
    if len(data) > MAX_BATCH_BYTES:
        raise ProtocolError(Reason.TOO_LARGE, f"batch of {len(data)} bytes; cap is {MAX_BATCH_BYTES}")
    try:
        body = msgpack.unpackb(bytes(data), **_UNPACK_LIMITS)
    except (ValueError, msgpack.UnpackException) as error:
        raise ProtocolError(Reason.MALFORMED, f"batch is not bounded msgpack: {error or type(error).__name__}") from None
    if not isinstance(body, tuple) or not body:
        raise ProtocolError(Reason.MALFORMED, "batch is not a non-empty array")
    records = []
    previous = -1
    for item in body:
        if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], bytes)
                and isinstance(item[0], int) and not isinstance(item[0], bool)):
            raise ProtocolError(Reason.MALFORMED, "a batch item is not a [seq, payload] pair")
        seq, payload = item
        if not previous < seq <= MAX_SEQ:
            raise ProtocolError(Reason.MALFORMED, f"batch seq {seq} after {previous}: seqs must increase within 0..{MAX_SEQ}")
        records.append((seq, payload))
        previous = seq
    if records[0][0] != first_seq:
        raise ProtocolError(Reason.KEY_MISMATCH, f"batch starts at seq {records[0][0]} on a key naming {first_seq}")
    return records
