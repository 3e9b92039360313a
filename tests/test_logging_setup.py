"""One-line, journald-aware log lines and the per-key rate limiter."""
from __future__ import annotations

import io
import logging
import os
from pathlib import Path

import pytest

from drone_agent.runtime.logging_setup import (
    OneLineFormatter,
    RateLimiter,
    configure_logging,
    log_limited,
    syslog_priority,
    under_journald,
)


def record(level: int, message: str, exc: bool = False) -> logging.LogRecord:
    exc_info = None
    if exc:
        try:
            raise RuntimeError("boom\nsecond line")
        except RuntimeError as error:
            exc_info = (type(error), error, error.__traceback__)
    return logging.LogRecord("drone_agent.gossip", level, __file__, 1, message, (), exc_info)


def test_journald_lines_have_priority_and_no_timestamp() -> None:
    line = OneLineFormatter(journald=True).format(record(logging.WARNING, "peer p2: bad mac"))
    assert line == "<4>drone_agent.gossip: peer p2: bad mac"


def test_tracebacks_and_newlines_stay_on_one_line() -> None:
    line = OneLineFormatter(journald=False).format(record(logging.ERROR, "a\nb", exc=True))
    assert "\n" not in line
    assert " ERROR drone_agent.gossip: a | b | Traceback" in line
    assert "RuntimeError: boom | second line" in line
    assert line[:4].isdigit()  # starts with the year of an ISO timestamp


@pytest.mark.parametrize(
    ("level", "priority"),
    [(logging.DEBUG, 7), (logging.INFO, 6), (logging.WARNING, 4), (logging.ERROR, 3), (logging.CRITICAL, 2)],
)
def test_syslog_priorities(level: int, priority: int) -> None:
    assert syslog_priority(level) == priority


def test_journal_stream_must_name_our_stream(tmp_path: Path) -> None:
    with open(tmp_path / "log", "w") as stream:
        stat = os.fstat(stream.fileno())
        assert under_journald({"JOURNAL_STREAM": f"{stat.st_dev}:{stat.st_ino}"}, stream)
        assert not under_journald({"JOURNAL_STREAM": f"{stat.st_dev}:{stat.st_ino + 1}"}, stream)
        assert not under_journald({"JOURNAL_STREAM": "garbage"}, stream)
        assert not under_journald({}, stream)
    assert not under_journald({"JOURNAL_STREAM": "1:2"}, io.StringIO())


def test_configure_logging_replaces_its_own_handler() -> None:
    first, second = io.StringIO(), io.StringIO()
    root = logging.getLogger()
    try:
        configure_logging("info", {}, first)
        handler = configure_logging("debug", {}, second)
        logging.getLogger("drone_agent.test").debug("hello %s", "there")
        assert first.getvalue() == ""
        assert second.getvalue().rstrip("\n").endswith("DEBUG drone_agent.test: hello there")
        assert sum(h.get_name() == "drone-agent" for h in root.handlers) == 1
    finally:
        root.removeHandler(handler)


def test_rate_limiter_once_per_key_per_interval() -> None:
    limiter = RateLimiter(interval_s=60.0)
    assert limiter.allow(("p2", "bad_mac"), now=0.0) == 0
    assert limiter.allow(("p2", "bad_mac"), now=10.0) is None
    assert limiter.allow(("p2", "bad_mac"), now=59.9) is None
    assert limiter.allow(("p3", "bad_mac"), now=30.0) == 0
    assert limiter.allow(("p2", "bad_mac"), now=60.0) == 2
    assert limiter.allow(("p2", "bad_mac"), now=61.0) is None


def test_rate_limiter_memory_is_bounded() -> None:
    limiter = RateLimiter(interval_s=60.0, max_keys=100)
    for n in range(10_000):
        assert limiter.allow(f"rogue-{n}", now=float(n) / 1000) == 0
    assert len(limiter._last) <= 100
    assert limiter.allow("rogue-9999", now=10.0) is None  # the newest keys are the ones kept


def test_log_limited_reports_what_was_held_back() -> None:
    stream = io.StringIO()
    logger = logging.getLogger("drone_agent.limited")
    handler = logging.StreamHandler(stream)
    logger.addHandler(handler)
    logger.propagate = False
    try:
        limiter = RateLimiter(interval_s=60.0)
        sent = [log_limited(logger, limiter, "p2", t, logging.WARNING, "bad peer %s", "p2")
                for t in (0.0, 1.0, 2.0, 61.0)]
        assert sent == [True, False, False, True]
        assert stream.getvalue().splitlines() == [
            "bad peer p2",
            "bad peer p2 (2 more since the last report)",
        ]
    finally:
        logger.removeHandler(handler)
        logger.propagate = True
