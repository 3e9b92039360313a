"""Trickle (RFC 6206) on a fake clock: doubling, suppression, reset, and where in I it fires."""
from __future__ import annotations

import random

import pytest

from drone_agent.gossip.trickle import TrickleParams, TrickleTimer


def _run(timer: TrickleTimer, until: float, now: float = 0.0) -> tuple[list[float], list[float]]:
    """Drive the timer by its own deadlines; return the transmit instants and the intervals seen."""
    sent: list[float] = []
    intervals: list[float] = []
    while (when := timer.get_timer()) <= until:
        now = when
        intervals.append(timer.interval)
        if timer.handle_timer(now):
            sent.append(now)
    return sent, intervals


def test_interval_doubles_to_imax_and_sends_once_per_interval() -> None:
    timer = TrickleTimer(TrickleParams(imin=1.0, imax=16.0, k=1), random.Random(3), now=0.0)
    sent, intervals = _run(timer, until=111.0)
    assert sorted(set(intervals)) == [1.0, 2.0, 4.0, 8.0, 16.0]
    # Interval starts: 0, 1, 3, 7, 15, then every 16 s; one transmission in each of them.
    starts = [0.0, 1.0, 3.0, 7.0] + [15.0 + 16.0 * i for i in range(6)]
    assert len(sent) == len(starts)
    for start, at, length in zip(starts, sent, [1.0, 2.0, 4.0, 8.0] + [16.0] * 6):
        assert start + length / 2 <= at < start + length


def test_k_consistent_messages_suppress_the_transmission() -> None:
    timer = TrickleTimer(TrickleParams(imin=1.0, imax=1.0, k=2), random.Random(4), now=0.0)
    timer.hear_consistent()
    timer.hear_consistent()
    assert _run(timer, until=0.999)[0] == []
    # The next interval starts with a fresh counter: one heard message is below k, so it sends.
    timer.hear_consistent()
    assert len(_run(timer, until=1.999)[0]) == 1


def test_inconsistency_resets_to_imin_but_not_when_already_there() -> None:
    timer = TrickleTimer(TrickleParams(imin=1.0, imax=64.0, k=1), random.Random(5), now=0.0)
    _run(timer, until=40.0)
    assert timer.interval == 32.0
    timer.hear_inconsistent(now=40.0)
    assert timer.interval == 1.0
    assert 40.5 <= timer.get_timer() < 41.0
    deadline = timer.get_timer()
    timer.hear_inconsistent(now=40.2)
    assert timer.get_timer() == deadline


def test_a_stretch_takes_effect_at_the_next_doubling_or_reset_and_imax_follows_a_longer_imin() -> None:
    timer = TrickleTimer(TrickleParams(imin=1.0, imax=4.0, k=1), random.Random(7), now=0.0)
    timer.stretch(10.0)
    assert timer.interval == 1.0  # the current interval goes on
    _run(timer, until=1.0)
    assert timer.interval == 10.0  # doubling gives at least the stretched Imin, and Imax is raised to it
    _run(timer, until=31.0)
    assert timer.interval == 10.0
    timer.stretch(1.0)
    timer.hear_inconsistent(now=31.5)  # back to the configured Imin
    assert timer.interval == 1.0 and 32.0 <= timer.get_timer() < 32.5
    with pytest.raises(ValueError):
        timer.stretch(0.5)


def test_late_handling_catches_up_without_a_burst() -> None:
    timer = TrickleTimer(TrickleParams(imin=1.0, imax=4.0, k=1), random.Random(6), now=0.0)
    sends = sum(timer.handle_timer(1000.0) for _ in range(3))
    assert sends == 1
    assert timer.get_timer() > 1000.0 - 4.0


@pytest.mark.parametrize("kwargs", [{"imin": 0.0}, {"imin": 2.0, "imax": 1.0}, {"k": 0}])
def test_bad_parameters_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        TrickleParams(**kwargs)  # type: ignore[arg-type]
