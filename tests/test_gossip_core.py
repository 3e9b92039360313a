"""GossipCore on a fake clock: two cores pumped into each other, directed fetches, hostile input."""
from __future__ import annotations

import random
from collections.abc import Mapping

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drone_agent.gossip import Fetch, GossipConfig, GossipCore, Publish, SendDigest, TrickleParams
from drone_agent.gossip.actions import Action

FAST = GossipConfig(trickle=TrickleParams(imin=1.0, imax=8.0, k=1), fetch_timeout=2.0)


def _drain(core: GossipCore) -> list[Action]:
    out: list[Action] = []
    while (action := core.next_action()) is not None:
        out.append(action)
    return out


def _pump(a: GossipCore, b: GossipCore, until: float, lose_publishes: bool = False) -> float:
    """Move each core's events into the other, aioquic-style, advancing a fake clock by the cores' timers."""
    now = 0.0
    cores = {a.agent_id: a, b.agent_id: b}
    while True:
        moved = True
        while moved:
            moved = False
            for me, core in cores.items():
                other = b if core is a else a
                for action in _drain(core):
                    moved = True
                    if isinstance(action, Publish) and not lose_publishes:
                        other.receive_landmark(action.origin, action.seq, action.payload, now)
                    elif isinstance(action, SendDigest):
                        other.receive_digest(me, action.version_vector, now)
                    elif isinstance(action, Fetch):
                        for seq, payload in other.serve_sync(action.origin, action.ranges):
                            core.receive_landmark(action.origin, seq, payload, now, fetched=True)
                        core.fetch_finished(action.peer, action.origin, now)
        deadlines = [t for c in cores.values() if (t := c.get_timer()) is not None]
        if not deadlines or min(deadlines) > until:
            return now
        now = min(deadlines)
        for core in cores.values():
            if core.get_timer() is not None and core.get_timer() <= now:
                core.handle_timer(now)


def _pair(seed: int = 1) -> tuple[GossipCore, GossipCore]:
    rng = random.Random(seed)
    a = GossipCore("a", random.Random(rng.random()), 0.0, FAST)
    b = GossipCore("b", random.Random(rng.random()), 0.0, FAST)
    a.peer_up("b", 0.0)
    b.peer_up("a", 0.0)
    return a, b


def test_two_cores_pumped_into_each_other_agree_even_when_every_publish_is_lost() -> None:
    a, b = _pair()
    for seq in range(5):
        a.add_local(seq, f"a{seq}".encode(), 0.0)
        b.add_local(seq, f"b{seq}".encode(), 0.0)
    _pump(a, b, until=30.0, lose_publishes=True)
    assert a.held_keys() == b.held_keys() == {(o, s) for o in "ab" for s in range(5)}
    assert a.version_vector() == b.version_vector() == {"a": 4, "b": 4}
    assert b.payload("a", 3) == b"a3"
    assert b.counters["out.fetch"] >= 1 and b.counters["in.landmark"] == 5


def test_add_local_publishes_once_and_receive_tells_new_from_duplicate() -> None:
    a, b = _pair()
    a.add_local(0, b"x" * 10, 0.0)
    assert _drain(a) == [Publish("a", 0, b"x" * 10)]
    assert b.receive_landmark("a", 0, b"x" * 10, 0.1) is True
    assert b.receive_landmark("a", 0, b"x" * 10, 0.2) is False
    assert b.counters["in.landmark_bytes"] == 10 and b.counters["in.duplicate"] == 1
    assert a.counters["out.publish"] == 1 and a.counters["out.publish_bytes"] == 10


def test_a_digest_gap_is_fetched_as_ranges_from_one_advertiser_and_retried_elsewhere() -> None:
    core = GossipCore("me", random.Random(7), 0.0, FAST)
    for seq in (0, 1):
        core.restore("x", seq, b"p")
    core.receive_landmark("x", 4, b"p", 0.0)  # x's last put: its stream is silent from then on
    for peer in ("p1", "p2", "p3"):
        core.peer_up(peer, 5.0)
        core.receive_digest(peer, {"x": 9}, 5.0)
    fetches = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert len(fetches) == 1
    first = fetches[0]
    assert first.origin == "x" and first.ranges == ((2, 3), (5, 9))
    # The asked peer answers only part: the rest goes to a different advertiser at once.
    core.receive_landmark("x", 2, b"p", 5.5, fetched=True)
    core.fetch_finished(first.peer, "x", 5.6)
    retry = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert len(retry) == 1 and retry[0].peer != first.peer and retry[0].ranges == ((3, 3), (5, 9))
    # That one never answers: after the timeout a third advertiser is asked.
    core.handle_timer(5.6 + FAST.fetch_timeout)
    third = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert len(third) == 1 and third[0].peer not in {retry[0].peer}
    assert core.counters["fetch.incomplete"] == 1 and core.counters["fetch.timeout"] == 1


def test_only_one_advertiser_that_fails_is_asked_again_after_a_hold_off_not_in_a_loop() -> None:
    core = GossipCore("me", random.Random(8), 0.0, FAST)
    core.peer_up("p", 0.0)
    core.receive_digest("p", {"x": 3}, 0.0)
    core.handle_timer(FAST.fresh_s)  # x, first heard of, has put nothing since
    (fetch,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    core.fetch_finished("p", "x", 4.1)
    assert not [a for a in _drain(core) if isinstance(a, Fetch)]
    core.handle_timer(4.1 + FAST.fetch_timeout)
    again = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert again == [fetch]


def test_a_peer_going_down_hands_its_fetch_to_another_and_is_never_asked_again() -> None:
    core = GossipCore("me", random.Random(9), 0.0, FAST)
    for peer in ("p1", "p2"):
        core.peer_up(peer, 0.0)
        core.receive_digest(peer, {"x": 1}, 0.0)
    core.handle_timer(FAST.fresh_s)
    (fetch,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    core.peer_down(fetch.peer, 4.2)
    (moved,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert moved.peer != fetch.peer and moved.ranges == ((0, 1),)
    core.peer_down(moved.peer, 4.3)
    assert not [a for a in _drain(core) if isinstance(a, Fetch)]
    assert core.fetches_in_flight == 0


def test_a_later_seq_from_its_origin_reveals_a_lost_one_without_waiting_for_a_digest() -> None:
    core = GossipCore("me", random.Random(10), 0.0, FAST)
    core.peer_up("x", 0.0)
    core.receive_landmark("x", 0, b"0", 0.0)
    core.receive_landmark("x", 2, b"2", 0.1)
    assert [a for a in _drain(core) if isinstance(a, Fetch)] == [Fetch("x", "x", ((1, 1),))]


def test_seqs_past_the_last_held_are_left_to_the_origins_puts_until_they_stop_for_fresh_s() -> None:
    core = GossipCore("me", random.Random(12), 0.0, FAST)
    for peer in ("x", "p"):
        core.peer_up(peer, 0.0)
    core.receive_landmark("x", 0, b"0", 1.0)
    core.receive_digest("p", {"x": 5}, 1.5)  # p is ahead of x's puts to us: they are on their way
    core.receive_landmark("x", 1, b"1", 2.0)
    core.handle_timer(1.99 + FAST.fresh_s)
    assert not [a for a in _drain(core) if isinstance(a, Fetch)]
    core.handle_timer(2.0 + FAST.fresh_s)  # x's last put, fresh_s ago: what is left was lost
    (fetch,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert fetch.ranges == ((2, 5),)


def test_what_a_fetch_brings_is_not_the_origins_stream_the_rest_is_asked_at_once() -> None:
    config = GossipConfig(trickle=FAST.trickle, fetch_timeout=FAST.fetch_timeout, max_fetch_items=2)
    core = GossipCore("me", random.Random(13), 0.0, config)
    core.peer_up("p", 0.0)
    core.receive_digest("p", {"x": 5}, 0.0)
    core.handle_timer(config.fresh_s)
    (first,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert first.ranges == ((0, 1),)
    for seq in (0, 1):
        core.receive_landmark("x", seq, b"p", 4.5, fetched=True)
    core.fetch_finished("p", "x", 4.6)
    (second,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert second.ranges == ((2, 3),)


def test_trickle_digests_slow_down_when_consistent_and_speed_up_when_a_peer_lacks_ours() -> None:
    a, b = _pair(seed=2)
    _pump(a, b, until=60.0)
    quiet = a.counters["out.digest"] + b.counters["out.digest"]
    assert quiet <= 12  # 60 s at Imax 8 s: about one per interval between the two, not one per second
    a.add_local(0, b"new", 60.0)
    _drain(a)  # lost publish
    b.receive_digest("a", a.version_vector(), 60.1)  # b hears it is behind: a's put may be on its way
    assert not [x for x in _drain(b) if isinstance(x, Fetch)]
    b.handle_timer(60.1 + FAST.fresh_s)  # none came: b fetches
    assert [x for x in _drain(b) if isinstance(x, Fetch)] == [Fetch("a", "a", ((0, 0),))]
    a.receive_digest("b", b.version_vector(), 64.5)  # a hears b still lacks it after fresh_s: back to Imin
    assert a.get_timer() is not None and a.get_timer() <= 65.5


def test_a_peer_lacking_only_what_just_arrived_is_no_news_until_it_had_time_to_get_it() -> None:
    config = GossipConfig(trickle=TrickleParams(imin=1.0, imax=8.0, k=1), fetch_timeout=100.0, fresh_s=4.0)
    core = GossipCore("me", random.Random(18), 0.0, config)
    core.restore("x", 0, b"p")
    _digests_sent_until(core, 15.0)  # intervals 1, 2, 4, 8: the current one runs 15..23
    assert core.receive_landmark("x", 1, b"q", 15.0)
    core.receive_digest("p", {"x": 0}, 15.1)  # p lacks only x:1, ours for 0.1 s: the put is on its way
    assert _digests_sent_until(core, 16.1) == 0
    core.receive_digest("p", {"x": 0}, 19.5)  # 4.5 s later p still lacks it: that put was lost
    assert _digests_sent_until(core, 20.5) == 1
    core.receive_digest("q", {}, 20.6)  # a peer lacking x:0, held since start-up, is news at once
    assert _digests_sent_until(core, 21.6) == 1


def _digests_while_a_peer_lacks_ours(core: GossipCore, seconds: int, puts_from: str | None) -> int:
    """Digests sent over `seconds` while every second a peer shows it lacks what we hold (and, if
    `puts_from`, that peer puts a record)."""
    sent = 0
    for t in range(seconds):
        if puts_from is not None:
            core.receive_landmark(puts_from, t, b"p", float(t))
        core.receive_digest("p0", {}, float(t))
        sent += _digests_sent_until(core, t + 1.0)
    return sent


def test_while_puts_flow_digests_stretch_with_the_swarm_and_once_they_stop_imin_is_back() -> None:
    config = GossipConfig(trickle=TrickleParams(imin=1.0, imax=64.0, k=1), fresh_s=4.0, peers_per_imin=4)
    counts = {}
    for puts_from in (None, "p1"):
        core = GossipCore("me", random.Random(20), 0.0, config)
        core.restore("x", 0, b"p")
        for i in range(12):  # 12 live peers: Imin x 3 while puts flow
            core.peer_up(f"p{i}", 0.0)
        counts[puts_from] = _digests_while_a_peer_lacks_ours(core, 60, puts_from)
    assert 50 <= counts[None] <= 61  # reset to Imin = 1 s all along: one a second
    assert counts["p1"] <= 25  # Imin 3 s
    # The puts stopped at t = 59: fresh_s later the interval is back to Imin, and a digest follows.
    _digests_sent_until(core, 63.0)
    assert core.get_timer() >= 63.5
    assert _digests_sent_until(core, 64.0) == 1


def test_serve_sync_answers_only_what_is_held_and_bounds_hostile_ranges() -> None:
    config = GossipConfig(max_sync_items=3, max_sync_ranges=2)
    core = GossipCore("me", random.Random(11), 0.0, config)
    for seq in (0, 1, 2, 5, 6, 9):
        core.restore("x", seq, bytes([seq]))
    assert core.serve_sync("x", [(1, 5)]) == [(1, b"\x01"), (2, b"\x02"), (5, b"\x05")]
    assert len(core.serve_sync("x", [(0, 2**32 - 1)])) == 3
    assert core.serve_sync("nobody", [(0, 10)]) == []
    for bad in ([(5, 1)], [(0, 1)] * 3, [(-1, 2)], [("0", 2)], "0-9", None, [(True, 3)]):
        assert core.serve_sync("x", bad) == []
    assert core.counters["reject.bad_sync_query"] == 7


@pytest.mark.parametrize(
    "peer, vector",
    [
        ("me", {"x": 1}),
        ("Bad Peer", {"x": 1}),
        ("p", ["x", 1]),
        ("p", {"x": -1}),
        ("p", {"x": 1.5}),
        ("p", {"x": True}),
        ("p", {"x": 2**40}),
        ("p", {"BAD": 1}),
        ("p", {f"o{i}": 0 for i in range(5000)}),
    ],
)
def test_hostile_digests_are_counted_and_change_nothing(peer: str, vector: object) -> None:
    core = GossipCore("me", random.Random(12), 0.0)
    core.receive_digest(peer, vector, 0.0)  # type: ignore[arg-type]
    assert core.counters["reject.bad_digest"] == 1
    assert core.next_action() is None and core.fetches_in_flight == 0


def test_hostile_landmarks_are_counted_and_a_conflicting_payload_never_replaces_the_first() -> None:
    core = GossipCore("me", random.Random(13), 0.0)
    for origin, seq, payload in (("x", -1, b""), ("x", 1, "str"), ("X!", 1, b""), ("x", 2**33, b"")):
        assert core.receive_landmark(origin, seq, payload, 0.0) is False  # type: ignore[arg-type]
    assert core.counters["reject.bad_landmark"] == 4
    assert core.receive_landmark("x", 0, b"first", 0.0) is True
    assert core.receive_landmark("x", 0, b"forged", 0.0) is False
    assert core.payload("x", 0) == b"first" and core.counters["reject.conflicting_payload"] == 1


def test_our_own_misuse_raises() -> None:
    core = GossipCore("me", random.Random(14), 0.0)
    core.add_local(0, b"a", 0.0)
    with pytest.raises(ValueError):
        core.add_local(0, b"b", 0.0)
    with pytest.raises(ValueError):
        core.add_local(-1, b"b", 0.0)
    with pytest.raises(TypeError):
        core.add_local(1, "text", 0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        GossipCore("Not An Id", random.Random(0), 0.0)
    with pytest.raises(ValueError):
        GossipConfig(fetch_timeout=0.0)


def test_restore_holds_without_publishing_and_keeps_the_version_vector() -> None:
    core = GossipCore("me", random.Random(15), 0.0)
    for seq in range(3):
        assert core.restore("me", seq, b"own") is True
    assert core.restore("me", 1, b"own") is False
    assert core.next_action() is None
    assert core.version_vector() == {"me": 2}


_ids = st.one_of(st.sampled_from(["x", "y", "me", "p"]), st.text(max_size=40), st.integers())
_seqs = st.one_of(st.integers(min_value=-3, max_value=2**33), st.floats(), st.booleans(), st.none())


@settings(max_examples=300, deadline=None)
@given(
    peer=_ids,
    vector=st.one_of(st.dictionaries(_ids, _seqs, max_size=8), st.lists(_seqs), st.none()),
    ranges=st.one_of(st.lists(st.tuples(_seqs, _seqs), max_size=5), st.lists(_seqs), _seqs),
    seq=_seqs,
    payload=st.one_of(st.binary(max_size=16), st.text(max_size=4), st.none()),
)
def test_no_peer_input_raises(peer: object, vector: object, ranges: object, seq: object, payload: object) -> None:
    core = GossipCore("me", random.Random(16), 0.0)
    core.restore("x", 0, b"x")
    core.receive_digest(peer, vector, 1.0)  # type: ignore[arg-type]
    core.receive_landmark(peer, seq, payload, 1.0)  # type: ignore[arg-type]
    assert isinstance(core.serve_sync(peer, ranges), list)  # type: ignore[arg-type]
    core.fetch_finished(peer, peer, 2.0)  # type: ignore[arg-type]
    core.peer_up(peer, 2.0)  # type: ignore[arg-type]
    core.peer_down(peer, 2.0)  # type: ignore[arg-type]
    core.handle_timer(100.0)
    assert isinstance(core.version_vector(), Mapping)


def test_a_fetch_never_asks_more_ranges_than_a_sync_query_may_carry() -> None:
    config = GossipConfig(max_sync_ranges=3)
    core = GossipCore("me", random.Random(17), 0.0, config)
    for seq in range(0, 40, 2):  # every other seq held: 20 one-seq gaps
        core.restore("x", seq, b"p")
    core.peer_up("p", 0.0)
    core.receive_digest("p", {"x": 40}, 0.0)
    (fetch,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert fetch.ranges == ((1, 1), (3, 3), (5, 5))
    for seq in (1, 3, 5):
        core.receive_landmark("x", seq, b"p", 0.1)
    (following,) = [a for a in _drain(core) if isinstance(a, Fetch)]
    assert following.ranges == ((7, 7), (9, 9), (11, 11))


def _digests_sent_until(core: GossipCore, end: float) -> int:
    sent = 0
    while (when := core.get_timer()) is not None and when <= end:
        core.handle_timer(when)
        sent += sum(isinstance(a, SendDigest) for a in _drain(core))
    return sent


@pytest.mark.parametrize("heard, resets", [({"x": 3, "y": 0}, False), ({}, True)])
def test_a_digest_covering_ours_is_pulled_from_without_a_reset_one_lacking_ours_resets(
    heard: dict[str, int], resets: bool
) -> None:
    config = GossipConfig(trickle=TrickleParams(imin=1.0, imax=8.0, k=1), fetch_timeout=100.0)
    core = GossipCore("me", random.Random(18), 0.0, config)
    core.restore("x", 0, b"p")
    _digests_sent_until(core, 15.0)  # intervals 1, 2, 4, 8: the current one runs 15..23
    core.receive_digest("p", heard, 15.0)
    assert _digests_sent_until(core, 16.0) == (1 if resets else 0)
    core.handle_timer(15.0 + config.fresh_s)  # no put came from x or y meanwhile
    fetched = {a.origin for a in _drain(core) if isinstance(a, Fetch)}
    assert fetched == set(heard)
