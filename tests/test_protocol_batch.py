"""Batches of one origin's records (protocol/batch.py): round trip, and every malformed body rejected."""
from __future__ import annotations

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.batch import MAX_BATCH_BYTES, MAX_RECORD_BYTES, MAX_RECORDS, decode_batch, encode_batch
from protocol.errors import ProtocolError, Reason
from protocol.keys import MAX_SEQ


def packed(items: object) -> bytes:
    return msgpack.packb(items, use_bin_type=True)


def test_records_come_back_in_order_with_their_bytes() -> None:
    records = [(7, b"first"), (8, b"\x00" * 600), (12, b"third")]
    assert decode_batch(encode_batch(records), 7) == records


@pytest.mark.parametrize("records", [[], [(1, b"a"), (1, b"b")], [(2, b"a"), (1, b"b")],
                                     [(seq, b"x") for seq in range(MAX_RECORDS + 1)]])
def test_encoding_refuses_what_a_receiver_would_reject(records: list[tuple[int, bytes]]) -> None:
    with pytest.raises(ValueError):
        encode_batch(records)


@pytest.mark.parametrize(("data", "reason"), [
    (b"", Reason.MALFORMED),
    (b"\xc1", Reason.MALFORMED),  # never used in msgpack
    (packed([]), Reason.MALFORMED),
    (packed({"a": 1}), Reason.MALFORMED),
    (packed([[1, "text"]]), Reason.MALFORMED),
    (packed([[True, b"x"]]), Reason.MALFORMED),
    (packed([[1.0, b"x"]]), Reason.MALFORMED),
    (packed([[1, b"x", 2]]), Reason.MALFORMED),
    (packed([[-1, b"x"]]), Reason.MALFORMED),
    (packed([[MAX_SEQ + 1, b"x"]]), Reason.MALFORMED),
    (packed([[3, b"x"], [3, b"y"]]), Reason.MALFORMED),
    (packed([[3, b"x"], [2, b"y"]]), Reason.MALFORMED),
    (packed([[4, b"x"]]), Reason.KEY_MISMATCH),  # the key names seq 3
    (packed([[3, b"x" * (MAX_RECORD_BYTES + 1)]]), Reason.MALFORMED),
    (packed([[3 + k, b"x"] for k in range(MAX_RECORDS + 1)]), Reason.MALFORMED),
    (b"\x91" + b"\x00" * MAX_BATCH_BYTES, Reason.TOO_LARGE),
])
def test_a_malformed_batch_is_rejected_with_its_reason(data: bytes, reason: Reason) -> None:
    with pytest.raises(ProtocolError) as raised:
        decode_batch(data, 3)
    assert raised.value.reason is reason


@given(st.binary(max_size=2048))
@settings(max_examples=300)
def test_any_bytes_decode_or_raise_a_protocol_error(data: bytes) -> None:
    try:
        records = decode_batch(data, 0)
    except ProtocolError:
        return
    assert records[0][0] == 0 and all(isinstance(payload, bytes) for _, payload in records)
