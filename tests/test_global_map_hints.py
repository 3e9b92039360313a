"""Hint mode: each agent searches only its own pairs, and every edge comes from verified pair hints."""
from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np

from drone_agent.mapping.global_map import GlobalMapBuilder, SearchStopped, build_global_map
from drone_agent.mapping.hints import NO_HINT, PENDING, PairHint
from drone_agent.mapping.landmark import MapLandmark
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.synthetic import observe, random_pose, random_world
from protocol.models import MAX_HINT_MATCHES

WINDOWS = [(0, 300), (200, 500), (400, 700), (100, 400)]


def strip_landmarks(seed: int = 11, windows: Sequence[tuple[float, float]] = WINDOWS, places: int = 300,
                    extent_m: tuple[float, float] = (1000.0, 250.0)) -> list[MapLandmark]:
    """Origins o0, o1, ... over overlapping strips (north from, to) of one world, 40 % of their histograms
    wrong: by default four."""
    rng = np.random.default_rng(seed)
    world = random_world(rng, places, extent_m)
    landmarks: list[MapLandmark] = []
    for k, (low, high) in enumerate(windows):
        inside = np.nonzero((world.positions[:, 0] >= low) & (world.positions[:, 0] < high))[0]
        landmarks += observe(world, f"o{k}", inside, random_pose(rng, 300.0), rng, 0.5, 0.4)
    return landmarks


def found_by(searcher: str, landmarks: list[MapLandmark], pair: tuple[str, str]) -> tuple[tuple[int, int], ...]:
    """The matches `searcher`'s own search finds for `pair` over these landmarks."""
    builder = GlobalMapBuilder(searcher=searcher)
    builder.add(landmarks)
    builder.build()
    return builder.findings(MAX_HINT_MATCHES)[pair]


def gossip_round(builders: dict[str, GlobalMapBuilder], published: list[PairHint]) -> list[PairHint]:
    """Every builder builds; each publishes what its own search found (as an agent would); all take all hints."""
    fresh = []
    for name, builder in builders.items():
        builder.build()
        for (a, b), matches in builder.findings(MAX_HINT_MATCHES).items():
            if matches:
                fresh.append(PairHint(name, len(published) + len(fresh), a, b, matches))
    for builder in builders.values():
        builder.add_hints(fresh)
    return published + fresh


def test_agents_that_search_only_their_own_pairs_agree_with_each_other_and_with_a_full_search() -> None:
    landmarks = strip_landmarks()
    full = build_global_map(landmarks)
    builders = {f"o{k}": GlobalMapBuilder(searcher=f"o{k}") for k in range(len(WINDOWS))}
    for builder in builders.values():
        builder.add(landmarks)
    hints = gossip_round(builders, [])
    maps = {name: builder.build() for name, builder in builders.items()}
    assert len({m.digest for m in maps.values()}) == 1
    one = next(iter(maps.values()))
    accepted = {pair for pair, stats in one.pairs.items() if stats.accepted}
    assert accepted == {pair for pair, stats in full.pairs.items() if stats.accepted}
    assert len({frame.root for frame in one.frames.values()}) == 1
    for pair in accepted:
        assert one.pairs[pair].inliers == full.pairs[pair].inliers
        assert np.allclose(one.pairs[pair].b_from_a.translation, full.pairs[pair].b_from_a.translation, atol=1e-6)
    assert len(hints) == 2 * len(accepted)  # both drones of each aligned pair found it


def test_an_observer_that_searches_nothing_rebuilds_the_same_map_from_the_hints() -> None:
    landmarks = strip_landmarks()
    builders = {f"o{k}": GlobalMapBuilder(searcher=f"o{k}") for k in range(len(WINDOWS))}
    for builder in builders.values():
        builder.add(landmarks)
    hints = gossip_round(builders, [])
    observer = GlobalMapBuilder(searcher="operator")
    observer.add(landmarks)
    observer.add_hints(reversed(hints))
    assert observer.findings(MAX_HINT_MATCHES) == {}
    assert observer.build().digest == builders["o0"].build().digest


def test_without_hints_nothing_is_aligned_the_reason_says_so_and_other_pairs_are_not_examined() -> None:
    built = GlobalMapBuilder(searcher="o0")
    built.add(strip_landmarks())
    result = built.build()
    assert not any(stats.accepted for stats in result.pairs.values())
    assert sorted(result.pairs) == [("o0", "o1"), ("o0", "o2"), ("o0", "o3")]  # its own: searched
    assert {stats.reason for stats in result.pairs.values()} == {NO_HINT}
    assert len(result.landmarks) == len(strip_landmarks())  # nothing fuses across unhinted pairs


def test_a_hint_naming_landmarks_not_held_yet_waits_then_counts() -> None:
    landmarks = strip_landmarks()
    matches = found_by("o0", landmarks, ("o0", "o1"))
    assert matches
    missing = {seq_b for _, seq_b in matches[:1]}
    partial = [lm for lm in landmarks if not (lm.origin == "o1" and lm.seq in missing)]
    observer = GlobalMapBuilder(searcher="operator")
    observer.add(partial)
    observer.add_hints([PairHint("o0", 0, "o0", "o1", matches)])
    assert observer.build().pairs[("o0", "o1")].reason == PENDING
    observer.add([lm for lm in landmarks if lm.origin == "o1" and lm.seq in missing])
    assert observer.build().pairs[("o0", "o1")].accepted


def test_a_forged_hint_fails_verification_and_an_outsiders_hint_is_not_taken() -> None:
    landmarks = strip_landmarks()
    observer = GlobalMapBuilder(searcher="operator")
    observer.add(landmarks)
    seqs_0 = sorted(lm.seq for lm in landmarks if lm.origin == "o0")
    seqs_2 = sorted(lm.seq for lm in landmarks if lm.origin == "o2")
    forged = tuple(zip(seqs_0[:20], seqs_2[-20:]))  # o0 and o2 share no ground
    assert observer.add_hints([PairHint("o2", 5, "o0", "o2", forged)]) == 1
    assert observer.add_hints([PairHint("o1", 6, "o0", "o2", forged)]) == 0
    stats = observer.build().pairs[("o0", "o2")]
    assert not stats.accepted and stats.reason != NO_HINT


def test_a_later_hint_of_the_same_publisher_replaces_its_earlier_one_and_an_older_is_ignored() -> None:
    landmarks = strip_landmarks()
    good = found_by("o0", landmarks, ("o0", "o1"))
    seqs_1 = sorted(lm.seq for lm in landmarks if lm.origin == "o1")
    bad = tuple(zip([s for s, _ in good], reversed(seqs_1[: len(good)])))
    observer = GlobalMapBuilder(searcher="operator")
    observer.add(landmarks)
    observer.add_hints([PairHint("o0", 3, "o0", "o1", good)])
    assert observer.build().pairs[("o0", "o1")].accepted
    assert observer.add_hints([PairHint("o0", 2, "o0", "o1", bad)]) == 0
    assert observer.add_hints([PairHint("o0", 4, "o0", "o1", bad)]) == 1
    assert not observer.build().pairs[("o0", "o1")].accepted


def test_hints_and_landmarks_in_any_order_and_batches_give_the_one_shot_map() -> None:
    """Hints found on partial sets (several per pair, different fits) arrive interleaved with landmarks."""
    landmarks = strip_landmarks()
    rng = np.random.default_rng(3)
    hints: list[PairHint] = []
    for fraction in (0.5, 0.75, 1.0):  # each drone searches what it held at three moments
        held = [lm for lm in landmarks if (lm.seq / 120.0) < fraction or fraction == 1.0]
        for name in sorted({lm.origin for lm in landmarks}):
            searcher = GlobalMapBuilder(searcher=name)
            searcher.add(held)
            searcher.build()
            for (a, b), matches in searcher.findings(MAX_HINT_MATCHES).items():
                if matches:
                    hints.append(PairHint(name, len(hints), a, b, matches))
    assert len(hints) > 8
    one_shot = GlobalMapBuilder(searcher="operator")
    one_shot.add(landmarks)
    one_shot.add_hints(hints)
    reference = one_shot.build()
    for _ in range(8):
        builder = GlobalMapBuilder(searcher="o1")
        items: list[MapLandmark | PairHint] = [*landmarks, *hints]
        order = rng.permutation(len(items))
        for chunk in np.array_split(order, 6):
            batch = [items[i] for i in chunk]
            builder.add(lm for lm in batch if isinstance(lm, MapLandmark))
            builder.add_hints(h for h in batch if isinstance(h, PairHint))
            builder.build()
        assert builder.build().canonical == reference.canonical


def test_the_candidate_cache_gives_the_whole_blocks_map_in_hint_mode_with_the_agents_settings() -> None:
    """mutual=False (the agent's), landmarks with seqs in the middle arriving late, hints interleaved."""
    landmarks = strip_landmarks(5)
    params = MappingParams(mutual=False)
    hints: list[PairHint] = []
    for name in sorted({lm.origin for lm in landmarks}):
        searcher = GlobalMapBuilder(params, searcher=name)
        searcher.add(lm for lm in landmarks if lm.seq % 4)
        searcher.build()
        hints += [PairHint(name, len(hints), a, b, m) for (a, b), m in searcher.findings(MAX_HINT_MATCHES).items() if m]
    assert len(hints) >= 4
    reference = GlobalMapBuilder(params, searcher="o2", whole_blocks=True)
    reference.add(landmarks)
    reference.add_hints(hints)
    expected = reference.build()
    rng = np.random.default_rng(9)
    for _ in range(4):
        builder = GlobalMapBuilder(params, searcher="o2")
        items: list[MapLandmark | PairHint] = [*landmarks, *hints]
        for chunk in np.array_split(rng.permutation(len(items)), 5):
            builder.add(items[i] for i in chunk if isinstance(items[i], MapLandmark))
            builder.add_hints(items[i] for i in chunk if isinstance(items[i], PairHint))
            builder.build()
        assert builder.build().canonical == expected.canonical
        assert builder.findings(MAX_HINT_MATCHES) == reference.findings(MAX_HINT_MATCHES)


def test_a_republished_hint_that_changes_no_pair_gives_the_same_map_and_a_new_pair_a_new_one() -> None:
    """The same matches again under a later seq leave every pair's outcome as it was: the map is the one
    already built (not rebuilt). A first hint for another pair changes it, as a fresh build of the same
    holdings does."""
    landmarks = strip_landmarks()
    good = found_by("o0", landmarks, ("o0", "o1"))
    observer = GlobalMapBuilder(searcher="operator")
    observer.add(landmarks)
    observer.add_hints([PairHint("o0", 3, "o0", "o1", good)])
    first = observer.build()
    assert observer.add_hints([PairHint("o0", 4, "o0", "o1", good)]) == 1
    assert observer.build() is first
    other = PairHint("o1", 5, "o1", "o2", found_by("o1", landmarks, ("o1", "o2")))
    observer.add_hints([other])
    second = observer.build()
    fresh = GlobalMapBuilder(searcher="operator")
    fresh.add(landmarks)
    fresh.add_hints([PairHint("o0", 4, "o0", "o1", good), other])
    assert second is not first and second.digest != first.digest and second.digest == fresh.build().digest


def test_the_same_claim_from_both_drones_of_a_pair_is_verified_once_and_a_different_one_too() -> None:
    """Two publishers of one claim cost one verification and give the map of either alone; once one of
    them claims other matches, both claims are verified (the wrong one changes nothing)."""
    landmarks = strip_landmarks()
    good = found_by("o0", landmarks, ("o0", "o1"))
    assert good == found_by("o1", landmarks, ("o0", "o1"))  # both drones hold the same landmarks: one claim
    alone = GlobalMapBuilder(searcher="operator")
    alone.add(landmarks)
    alone.add_hints([PairHint("o1", 3, "o0", "o1", good)])
    both = GlobalMapBuilder(searcher="operator")
    both.add(landmarks)
    both.add_hints([PairHint("o0", 3, "o0", "o1", good), PairHint("o1", 4, "o0", "o1", good)])
    assert both.build().digest == alone.build().digest
    assert both.hints_verified == 1
    seqs_1 = sorted(lm.seq for lm in landmarks if lm.origin == "o1")
    wrong = tuple(zip([s for s, _ in good], reversed(seqs_1[: len(good)])))
    assert both.add_hints([PairHint("o0", 5, "o0", "o1", wrong)]) == 1
    assert both.build().digest == alone.build().digest
    assert both.hints_verified == 2


def stop_after(calls: int) -> Callable[[], bool]:
    """A should_stop that lets `calls` pairs through, then stops every search."""
    asked = itertools.count()
    return lambda: next(asked) >= calls


def test_a_search_stopped_between_pairs_leaves_the_rest_for_the_next_and_the_same_map() -> None:
    """Stopped at every possible pair, in hint mode and in a full search, the builder builds on to the map
    it builds unstopped: the pairs done are kept, the rest are searched next time."""
    landmarks = strip_landmarks()
    hints = gossip_round({f"o{k}": builder_of(f"o{k}", landmarks) for k in range(len(WINDOWS))}, [])
    for searcher in ("o1", None):
        reference = builder_of(searcher, landmarks, hints).build()
        pairs = 0
        for calls in itertools.count():
            builder = builder_of(searcher, landmarks, hints)
            try:
                builder.search(stop_after(calls))
            except SearchStopped:
                done = builder.pairs_recomputed
                assert done == calls  # stopped before the next pair, not within one
                assert builder.build().canonical == reference.canonical
                continue
            pairs = calls
            break
        assert pairs >= len(WINDOWS) - 1  # the stops fell between every pair there was


def builder_of(searcher: str | None, landmarks: list[MapLandmark], hints: Sequence[PairHint] = ()) -> GlobalMapBuilder:
    """A builder that holds these landmarks and hints, not built yet."""
    builder = GlobalMapBuilder(searcher=searcher)
    builder.add(landmarks)
    builder.add_hints(hints)
    return builder
