"""Key expressions: every builder parses back to what built it; anything else is rejected, not guessed."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import ProtocolError, Reason
from protocol.keys import (
    MAX_SEQ,
    KeyKind,
    ParsedKey,
    alive_key,
    build_key,
    digest_key,
    image_key,
    key_kind,
    kind_wildcard,
    landmark_key,
    map_key,
    origin_wildcard,
    parse_key,
    status_key,
    swarm_wildcard,
    sync_key,
)

ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=32)
seqs = st.integers(min_value=0, max_value=MAX_SEQ)


def test_layout_of_every_key() -> None:
    assert landmark_key("alpha", "d07", 12) == "swarm/alpha/lm/d07/12"
    assert image_key("alpha", "d07", 0) == "swarm/alpha/img/d07/0"
    assert digest_key("alpha", "d07") == "swarm/alpha/digest/d07"
    assert map_key("alpha", "d07") == "swarm/alpha/map/d07"
    assert status_key("alpha", "d07") == "swarm/alpha/status/d07"
    assert alive_key("alpha", "d07") == "swarm/alpha/alive/d07"
    assert sync_key("alpha", "d07") == "swarm/alpha/sync/d07"


def test_wildcards() -> None:
    assert kind_wildcard("alpha", KeyKind.LANDMARK) == "swarm/alpha/lm/**"
    assert kind_wildcard("alpha", KeyKind.STATUS) == "swarm/alpha/status/*"
    assert origin_wildcard("alpha", KeyKind.LANDMARK, "d07") == "swarm/alpha/lm/d07/*"
    assert swarm_wildcard("alpha") == "swarm/alpha/**"
    with pytest.raises(ValueError):
        origin_wildcard("alpha", KeyKind.DIGEST, "d07")


@given(swarm=ids, kind=st.sampled_from(list(KeyKind)), agent=ids, seq=seqs)
@settings(max_examples=300)
def test_build_parse_round_trip(swarm: str, kind: KeyKind, agent: str, seq: int) -> None:
    per_landmark = kind in (KeyKind.LANDMARK, KeyKind.IMAGE, KeyKind.BATCH)
    parsed = ParsedKey(swarm, kind, agent, seq if per_landmark else None)
    key = build_key(parsed)
    assert parse_key(key) == parsed
    assert key_kind(key) is kind


@pytest.mark.parametrize(
    "bad_id", ["", "A", "d 07", "d/07", "d*", "é", "a" * 33, "**", "$x", "d07\n"]
)
def test_builders_refuse_bad_ids(bad_id: str) -> None:
    with pytest.raises(ValueError):
        landmark_key("alpha", bad_id, 1)
    with pytest.raises(ValueError):
        status_key(bad_id, "d07")


@pytest.mark.parametrize("bad_seq", [-1, MAX_SEQ + 1, True, 1.0, "3"])
def test_builders_refuse_bad_seqs(bad_seq: object) -> None:
    with pytest.raises(ValueError):
        landmark_key("alpha", "d07", bad_seq)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "key",
    [
        "",
        "swarm",
        "swarm/alpha",
        "swarm/alpha/lm",
        "swarm/alpha/lm/d07",
        "swarm/alpha/lm/d07/",
        "swarm/alpha/lm/d07/007",
        "swarm/alpha/lm/d07/-1",
        "swarm/alpha/lm/d07/+1",
        "swarm/alpha/lm/d07/1.5",
        "swarm/alpha/lm/d07/ 1",
        f"swarm/alpha/lm/d07/{MAX_SEQ + 1}",
        "swarm/alpha/lm/d07/1/extra",
        "swarm/alpha/lm/*/1",
        "swarm/alpha/lm/**",
        "swarm/alpha/status/d07/1",
        "swarm/alpha/status/D07",
        "swarm/alpha/status/",
        "swarm/alpha/bogus/d07",
        "swarm/Alpha/status/d07",
        "swarms/alpha/status/d07",
        "/swarm/alpha/status/d07",
        "swarm/alpha/status/d07/",
        "swarm//status/d07",
        "swarm/alpha/sync/" + "a" * 33,
        "swarm/alpha/lm/d07/" + "1" * 200,
    ],
)
def test_malformed_keys_are_rejected(key: str) -> None:
    with pytest.raises(ProtocolError) as caught:
        parse_key(key)
    assert caught.value.reason is Reason.BAD_KEY


def test_non_string_key_is_a_protocol_error() -> None:
    with pytest.raises(ProtocolError):
        parse_key(b"swarm/alpha/status/d07")  # type: ignore[arg-type]


@given(st.text(max_size=80))
@settings(max_examples=500)
def test_arbitrary_text_parses_or_raises_protocol_error(text: str) -> None:
    try:
        parsed = parse_key(text)
    except ProtocolError as error:
        assert error.reason is Reason.BAD_KEY
    else:
        assert build_key(parsed) == text
