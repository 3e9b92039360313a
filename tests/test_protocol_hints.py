"""Pair hints on the wire: they ride an origin's record stream (lm keys) and are checked like descriptors."""
from __future__ import annotations

import msgpack
import pytest
from pydantic import ValidationError

from protocol.auth import sign
from protocol.codec import decode, encode
from protocol.errors import ProtocolError, Reason
from protocol.keys import landmark_key, status_key
from protocol.models import MAX_HINT_MATCHES, PROTOCOL_VERSION, MessageKind, PairHint

KEY = bytes(range(32))
SWARM = "alpha"


def hint(**fields: object) -> PairHint:
    values: dict[str, object] = {"origin": "d02", "seq": 9, "a": "d01", "b": "d02", "matches": ((3, 0), (4, 2))}
    values.update(fields)
    return PairHint.model_validate(values)


def test_a_hint_travels_on_its_origins_landmark_key() -> None:
    data = encode(hint(), KEY, swarm=SWARM)
    assert decode(data, KEY, swarm=SWARM, keyexpr=landmark_key(SWARM, "d02", 9)) == hint()


def test_the_largest_hint_fits_a_descriptors_cap() -> None:
    widest = hint(origin="o" * 32, a="a" * 32, b="o" * 32, seq=2**32 - 1,
                  matches=tuple((i, 2**32 - 1 - i) for i in range(MAX_HINT_MATCHES)))
    assert len(encode(widest, KEY, swarm="s" * 32)) <= 1024


@pytest.mark.parametrize("fields", [
    {"a": "d02", "b": "d01"},
    {"a": "d01", "b": "d01"},
    {"matches": ((3, 0), (3, 0))},
    {"matches": ((3, 0),)},
    {"matches": tuple((i, i) for i in range(MAX_HINT_MATCHES + 1))},
    {"matches": ((-1, 0),)},
])
def test_a_malformed_hint_is_refused(fields: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        hint(**fields)


def test_a_hint_on_another_seq_or_kind_of_key_is_a_key_mismatch() -> None:
    data = encode(hint(), KEY, swarm=SWARM)
    for key in (landmark_key(SWARM, "d02", 10), status_key(SWARM, "d02")):
        with pytest.raises(ProtocolError) as caught:
            decode(data, KEY, swarm=SWARM, keyexpr=key)
        assert caught.value.reason is Reason.KEY_MISMATCH


def test_matches_that_are_not_whole_seq_pairs_are_a_schema_error() -> None:
    signed = msgpack.packb((PROTOCOL_VERSION, int(MessageKind.PAIR_HINT), SWARM, "d02",
                            (9, "d01", "d02", b"\x01" * 12)), use_bin_type=True)
    with pytest.raises(ProtocolError) as caught:
        decode(signed + sign(KEY, signed), KEY, swarm=SWARM)
    assert caught.value.reason is Reason.SCHEMA
