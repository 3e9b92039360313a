"""Hostile input: random, mutated and validly-signed garbage never raises anything but ProtocolError.

Hypothesis drives four shapes of attack (2,400 payloads); seeded loops add 6,000 unsigned mutations
and 12,000 re-signed mutations of real messages, which get past the MAC and so reach every schema check.
"""
from __future__ import annotations

import random
from collections import Counter
from typing import Any, get_args

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.auth import MAC_BYTES, sign
from protocol.codec import decode, encode
from protocol.errors import ProtocolError, Reason
from protocol.models import PROTOCOL_VERSION, Message, MessageKind
from protocol_strategies import example_messages, messages

KEY = bytes(range(32))
SWARM = "alpha"
MESSAGE_TYPES = get_args(Message)
FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

leaves = (
    st.none() | st.booleans() | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=40) | st.binary(max_size=600)
)
structures = st.recursive(leaves, lambda children: st.lists(children, max_size=14).map(tuple), max_leaves=40)


def _decode_or_reason(data: bytes, keyexpr: str | None = None) -> Message | Reason:
    try:
        return decode(data, KEY, swarm=SWARM, keyexpr=keyexpr)
    except ProtocolError as error:
        assert isinstance(error.reason, Reason)
        return error.reason


def _signed(envelope: object) -> bytes:
    body: bytes = msgpack.packb(envelope, use_bin_type=True)
    return body + sign(KEY, body)


@given(st.binary(max_size=2048), st.none() | st.text(max_size=60))
@settings(FUZZ, max_examples=1000)
def test_random_bytes(data: bytes, keyexpr: str | None) -> None:
    assert isinstance(_decode_or_reason(data, keyexpr), Reason)


@given(messages, st.data())
@settings(FUZZ, max_examples=500)
def test_mutated_payloads(message: Message, data: st.DataObject) -> None:
    payload = bytearray(encode(message, KEY, swarm=SWARM))
    for _ in range(data.draw(st.integers(1, 4))):
        position = data.draw(st.integers(0, len(payload)))
        action = data.draw(st.sampled_from(["flip", "cut", "insert", "truncate"]))
        if action == "flip" and position < len(payload):
            payload[position] ^= data.draw(st.integers(1, 255))
        elif action == "cut":
            del payload[position : position + data.draw(st.integers(1, 16))]
        elif action == "insert":
            payload[position:position] = data.draw(st.binary(min_size=1, max_size=16))
        else:
            del payload[position:]
    outcome = _decode_or_reason(bytes(payload))
    assert outcome == message or isinstance(outcome, Reason)


@given(st.sampled_from(list(MessageKind)), structures, st.text(max_size=40))
@settings(FUZZ, max_examples=600)
def test_validly_signed_arbitrary_bodies(kind: MessageKind, body: Any, author: str) -> None:
    outcome = _decode_or_reason(_signed((PROTOCOL_VERSION, int(kind), SWARM, author, body)))
    assert isinstance(outcome, (Reason, *MESSAGE_TYPES))


@given(structures)
@settings(FUZZ, max_examples=300)
def test_validly_signed_arbitrary_envelopes(envelope: Any) -> None:
    assert isinstance(_decode_or_reason(_signed(envelope)), Reason)


def _mutate_leaf(value: Any, rng: random.Random) -> Any:
    """Replace one randomly chosen leaf of a nested tuple with a hostile value of some type."""
    if isinstance(value, tuple) and value and rng.random() < 0.85:
        index = rng.randrange(len(value))
        return value[:index] + (_mutate_leaf(value[index], rng),) + value[index + 1 :]
    choices: list[Any] = [
        None, True, -1, 0, 2**32, 2**64 - 1, float("nan"), float("inf"), -0.0, 1e300, "", "D07", "x" * 40,
        b"", bytes(rng.randrange(40)), (), (1,) * rng.randrange(20),
    ]
    if isinstance(value, bytes) and value:
        cut = bytearray(value)
        cut[rng.randrange(len(cut))] ^= 0xFF
        choices += [bytes(cut), value[:-1], value + b"\x00"]
    return rng.choice(choices)


def test_seeded_resigned_mutations_of_real_messages() -> None:
    rng = random.Random(20261214)
    originals = [encode(message, KEY, swarm=SWARM) for message in example_messages()]
    reasons: Counter[str] = Counter()
    accepted = 0
    for _ in range(12_000):
        envelope = msgpack.unpackb(rng.choice(originals)[:-MAC_BYTES], use_list=False)
        if rng.random() < 0.8:  # mostly the body, which only a swarm member could sign
            envelope = envelope[:4] + (_mutate_leaf(envelope[4], rng),)
        else:
            envelope = _mutate_leaf(envelope, rng)
        outcome = _decode_or_reason(_signed(envelope))
        if isinstance(outcome, Reason):
            reasons[outcome.value] += 1
        else:
            accepted += 1
    print(f"\n12,000 re-signed mutations: {accepted} still valid, rejected {dict(reasons)}")
    assert reasons[Reason.SCHEMA.value] > 5_000
    assert {Reason.MALFORMED.value, Reason.WRONG_SWARM.value, Reason.UNSUPPORTED_VERSION.value} <= set(reasons)


def test_seeded_unsigned_mutations() -> None:
    rng = random.Random(7)
    originals = [encode(message, KEY, swarm=SWARM) for message in example_messages()]
    reasons: Counter[str] = Counter()
    for _ in range(6_000):
        payload = bytearray(rng.choice(originals))
        for _ in range(rng.randint(1, 3)):
            position = rng.randrange(len(payload) + 1)
            if rng.random() < 0.6 and position < len(payload):
                payload[position] ^= 1 << rng.randrange(8)
            elif rng.random() < 0.5:
                del payload[position:]
            else:
                payload[position:position] = rng.randbytes(rng.randint(1, 8))
        outcome = _decode_or_reason(bytes(payload))
        assert isinstance(outcome, (Reason, *MESSAGE_TYPES))
        if isinstance(outcome, Reason):
            reasons[outcome.value] += 1
    print(f"\n6,000 unsigned mutations rejected as {dict(reasons)}")
    # The mutations must reach both layers: msgpack framing and the MAC.
    assert reasons[Reason.BAD_MAC.value] > 1_000
    assert reasons[Reason.MALFORMED.value] > 1_000
