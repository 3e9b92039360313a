"""One line per event on stderr, journald-friendly, and a per-key rate limit for noisy warnings.

Under journald ($JOURNAL_STREAM names our stderr) lines carry a ``<N>`` syslog priority and no
timestamp (the journal stamps them); elsewhere they carry an ISO timestamp and the level name.
"""
from __future__ import annotations

import logging
import os
import sys
from collections.abc import Hashable, Mapping
from typing import TextIO

_PRIORITY = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6))
_SEPARATOR = " | "


def syslog_priority(levelno: int) -> int:
    """The syslog priority journald reads from a ``<N>`` prefix."""
    for threshold, priority in _PRIORITY:
        if levelno >= threshold:
            return priority
    return 7


def under_journald(environ: Mapping[str, str], stream: TextIO) -> bool:
    """True if ``stream`` is the journal stream systemd connected ($JOURNAL_STREAM = dev:inode)."""
    device, sep, inode = environ.get("JOURNAL_STREAM", "").partition(":")
    if not sep or not device.isdigit() or not inode.isdigit():
        return False
    try:
        stat = os.fstat(stream.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return (stat.st_dev, stat.st_ino) == (int(device), int(inode))


class OneLineFormatter(logging.Formatter):
    """Renders a record, traceback included, as exactly one line."""

    def __init__(self, journald: bool) -> None:
        super().__init__(datefmt="%Y-%m-%dT%H:%M:%S%z")
        self.journald = journald

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.exc_info:
            text += _SEPARATOR + self.formatException(record.exc_info)
        if record.stack_info:
            text += _SEPARATOR + self.formatStack(record.stack_info)
        text = _SEPARATOR.join(line for line in text.splitlines() if line.strip())
        if self.journald:
            return f"<{syslog_priority(record.levelno)}>{record.name}: {text}"
        return f"{self.formatTime(record, self.datefmt)} {record.levelname} {record.name}: {text}"


def configure_logging(
    level: str, environ: Mapping[str, str] | None = None, stream: TextIO | None = None
) -> logging.Handler:
    """Send all records at ``level`` and above to ``stream`` (stderr), one line each; idempotent."""
    out = sys.stderr if stream is None else stream
    handler = logging.StreamHandler(out)
    journald = under_journald(os.environ if environ is None else environ, out)
    handler.setFormatter(OneLineFormatter(journald))
    handler.set_name("drone-agent")
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == "drone-agent"]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level.upper())
    return handler


class RateLimiter:
    """Lets one event per key through per interval and counts the rest (pure: the caller passes now)."""

    def __init__(self, interval_s: float = 60.0, max_keys: int = 4096) -> None:
        if not interval_s > 0 or max_keys < 1:
            raise ValueError("interval_s must be > 0 and max_keys >= 1")
        self.interval_s = interval_s
        self.max_keys = max_keys
        self._last: dict[Hashable, float] = {}
        self._suppressed: dict[Hashable, int] = {}

    def allow(self, key: Hashable, now: float) -> int | None:
        """None to stay quiet; else how many events of ``key`` were suppressed since the last one."""
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return None
        self._last.pop(key, None)
        self._last[key] = now
        self._forget_beyond(self.max_keys, now)
        return self._suppressed.pop(key, 0)

    def _forget_beyond(self, limit: int, now: float) -> None:
        """Keep memory bounded when hostile peers invent keys: expired first, then the oldest."""
        if len(self._last) <= limit:
            return
        for key in [k for k, t in self._last.items() if now - t >= self.interval_s]:
            del self._last[key]
            self._suppressed.pop(key, None)
        while len(self._last) > limit:
            oldest = next(iter(self._last))
            del self._last[oldest]
            self._suppressed.pop(oldest, None)


def log_limited(
    logger: logging.Logger,
    limiter: RateLimiter,
    key: Hashable,
    now: float,
    level: int,
    message: str,
    *args: object,
) -> bool:
    """Log ``message`` unless ``key`` was logged within the interval; say how many were held back."""
    suppressed = limiter.allow(key, now)
    if suppressed is None:
        return False
    if suppressed:
        message += f" ({suppressed} more since the last report)"
    logger.log(level, message, *args)
    return True
