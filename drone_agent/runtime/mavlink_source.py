"""MAVLink adapter: one pymavlink connection (udpin:, tcp:, serial, .tlog) read in a thread.

Messages reach the asyncio loop in batches (a deque and one `call_soon_threadsafe` per batch, since
one wake-up per message caps a process near 10k msg/s). An idle reader sleeps until bytes arrive, the
link's silence deadline or a stop request, never on a polling timer. Bad bytes and CRC errors are counted, a
silent link turns DEGRADED, a failed link is reopened with exponential backoff, and a .tlog replays
through the same path as a live link, as fast as possible (losing nothing) or at recorded speed.
"""
from __future__ import annotations

import asyncio
import enum
import logging
import os
import select
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
# mavutil imports the MAVLink 1 "all" dialect only so that PyInstaller bundles it, and carries on
# without it; with MAVLINK20 set it never parses with it. None in sys.modules makes that import fail:
# 3.6 MB less per agent.
sys.modules.setdefault("pymavlink.dialects.v10.all", None)  # type: ignore[assignment]
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pymavlink was imported earlier without MAVLINK20
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect(mavutil.current_dialect)

__all__ = [
    "LinkState", "LinkStats", "MavlinkSource", "is_bad", "is_log_file", "iter_messages",
    "mavutil", "open_connection", "read_record", "replay_wait", "stamp_receive_time",
]
log = logging.getLogger(__name__)

LOG_SUFFIXES = (".tlog", ".mavlink", ".raw")
# Exceptions pymavlink's decoder can raise on hostile bytes despite robust parsing.
DECODE_ERRORS = (mavutil.mavlink.MAVError, struct.error, ValueError, IndexError, UnicodeDecodeError)
MAX_CONSECUTIVE_DECODE_ERRORS = 1000


class LinkState(enum.Enum):
    """Where the link stands, as the agent sees it."""

    CONNECTING = "connecting"
    LIVE = "live"
    DEGRADED = "degraded"
    FINISHED = "finished"
    STOPPED = "stopped"


@dataclass
class LinkStats:
    """Counters of one source across reconnects (written by the reader thread; `batches` by the loop)."""

    messages: int = 0
    bad_data: int = 0  # BAD_DATA records: bad prefixes, CRC failures, undecodable payloads
    bad_bytes: int = 0
    unknown: int = 0  # messages of ids unknown to the dialect (unverifiable CRC), dropped
    receive_errors: int = 0  # pymavlink's total_receive_errors (CRC failures among them), all links
    decode_errors: int = 0
    dropped: int = 0
    batches: int = 0
    connects: int = 0
    connect_failures: int = 0
    link_errors: int = 0
    timestamp_jumps: int = 0


def is_log_file(url: str) -> bool:
    """True for a recorded telemetry log that pymavlink replays (.tlog and friends)."""
    return url.lower().endswith(LOG_SUFFIXES)


def open_connection(url: str) -> Any:
    """A pymavlink connection for a connection string; a missing log file raises FileNotFoundError.

    A log is opened with pymavlink's sequential log reader (`mavlogfile`, what mavlink_connection
    gives with notimestamps=True, but keeping the stamps) rather than the mmap indexer it returns by
    default: that one pre-scans the file on open and raises AttributeError (pymavlink 2.4.50) when
    the log is cut inside the first record of a message type.
    """
    if is_log_file(url):
        if not Path(url).is_file():
            raise FileNotFoundError(f"MAVLink log not found: {url}")
        return mavutil.mavlogfile(url, robust_parsing=True)
    # retries=0: one TCP attempt, so that reconnecting follows our backoff, not pymavlink's sleeps.
    conn = mavutil.mavlink_connection(url, robust_parsing=True, retries=0)
    conn.post_message = stamp_receive_time
    return conn


def stamp_receive_time(msg: Any) -> None:
    """All a live link keeps of pymavlink's per-message bookkeeping: the host time of receipt.

    pymavlink's own `post_message` also fills per-system tables, loss counters and a cache holding two
    copies of every multi-instance message (HIGHRES_IMU is one), which nothing here reads: it cost a
    third of the reader's CPU per message.
    """
    msg._timestamp = time.time()


def _receive_errors(conn: Any) -> int:
    return int(getattr(conn.mav, "total_receive_errors", 0))


def read_record(conn: Any, stats: LinkStats) -> Any | None:
    """The next record from `conn`: a message, a counted BAD_DATA, or None when no bytes are waiting
    (or a log ended). Bad records are returned, not skipped, so a link that sends only garbage
    still lets its reader check for silence and stop requests."""
    for _ in range(MAX_CONSECUTIVE_DECODE_ERRORS):
        try:
            msg = conn.recv_msg()
        except DECODE_ERRORS as error:
            stats.decode_errors += 1
            last_error = error
            continue
        if msg is None:
            return None
        if isinstance(msg, mavutil.mavlink.MAVLink_unknown):
            stats.unknown += 1
        elif is_bad(msg):
            stats.bad_data += 1
            stats.bad_bytes += len(getattr(msg, "data", b""))
        else:
            stats.messages += 1
        return msg
    raise OSError(f"MAVLink stream undecodable: {last_error}")


def is_bad(msg: Any) -> bool:
    """True for BAD_DATA records (bad prefix, CRC failure, undecodable payload) and for messages of
    ids the dialect does not know: pymavlink cannot check their CRC, so random noise passes as them."""
    return bool(msg.get_type() == "BAD_DATA" or isinstance(msg, mavutil.mavlink.MAVLink_unknown))


def iter_messages(url: str, stats: LinkStats | None = None) -> Iterator[Any]:
    """Every good message of a .tlog (or whatever is waiting on a link), through pymavlink's parser.

    Estimators consume this for replays, so a log goes through the same decoding as a live link.
    """
    counters = stats if stats is not None else LinkStats()
    conn = open_connection(url)
    counters.connects += 1
    base_errors = counters.receive_errors
    try:
        while (msg := read_record(conn, counters)) is not None:
            counters.receive_errors = base_errors + _receive_errors(conn)
            if not is_bad(msg):
                yield msg
        counters.receive_errors = base_errors + _receive_errors(conn)
    finally:
        conn.close()


def replay_wait(
    recorded: float, anchor: tuple[float, float] | None, now: float, speed: float, max_gap_s: float
) -> tuple[float, tuple[float, float]]:
    """Seconds to wait before a message recorded at `recorded` is due, and the anchor to keep.

    The anchor pairs a recorded time with the monotonic time it was replayed. A stamp that goes back,
    or would make the replay wait longer than `max_gap_s` (a pause in the log, a corrupt stamp),
    becomes the new anchor with no wait, rather than stalling the replay.
    """
    if anchor is None:
        return 0.0, (recorded, now)
    gap = recorded - anchor[0]
    wait = anchor[1] + gap / speed - now
    if gap < 0 or wait > max_gap_s:
        return 0.0, (recorded, now)
    return max(0.0, wait), anchor


class _Stop(Exception):
    """Internal: the source was asked to stop while its thread waited."""


class MavlinkSource:
    """Runs one MAVLink connection in a thread and hands batches of messages to `on_batch` on the loop.

    A batch goes to the loop when it holds `batch_size` messages, when its oldest is `batch_s` old,
    or as soon as the link has nothing more to read: a quiet link adds no latency, a fast one costs
    one wake-up per batch. `replay_speed` applies to logs only: None replays as fast as the loop
    consumes (never dropping), 1.0 at recorded speed. Live links drop the oldest pending message
    when `max_pending` is reached. `poll_s` bounds an idle wait only on links without a file
    descriptor to wait on; the others wake for bytes, a silence deadline or `stop()`.
    """

    def __init__(
        self,
        url: str,
        loop: asyncio.AbstractEventLoop,
        on_batch: Callable[[list[Any]], None],
        *,
        on_state: Callable[[LinkState], None] | None = None,
        silence_s: float = 2.0,
        reconnect_after_s: float = 10.0,
        replay_speed: float | None = None,
        backoff_s: tuple[float, float] = (0.5, 8.0),
        max_pending: int = 10_000,
        batch_size: int = 256,
        batch_s: float = 0.005,
        poll_s: float = 0.05,
        max_replay_gap_s: float = 5.0,
    ) -> None:
        if replay_speed is not None and not replay_speed > 0:
            raise ValueError(f"replay_speed must be > 0 or None, got {replay_speed}")
        if not 0 < backoff_s[0] <= backoff_s[1]:
            raise ValueError(f"backoff_s must be (min, max) with 0 < min <= max, got {backoff_s}")
        if not 0 < silence_s <= reconnect_after_s:
            raise ValueError(f"need 0 < silence_s <= reconnect_after_s, got {silence_s}, {reconnect_after_s}")
        if max_pending < 1 or batch_size < 1 or not batch_s >= 0:
            raise ValueError(
                f"need max_pending >= 1, batch_size >= 1, batch_s >= 0; got {max_pending}, {batch_size}, {batch_s}"
            )
        self.url = url
        self.is_log = is_log_file(url)
        self.stats = LinkStats()
        self.state = LinkState.CONNECTING
        self.error: str | None = None
        self._loop = loop
        self._on_batch = on_batch
        self._on_state = on_state
        self._silence_s = silence_s
        self._reconnect_after_s = reconnect_after_s
        self._replay_speed = replay_speed
        self._backoff_s = backoff_s
        self._max_pending = max_pending
        self._poll_s = poll_s
        self._max_replay_gap_s = max_replay_gap_s
        self._pending: deque[Any] = deque()
        self._lock = threading.Condition()
        self._wake_scheduled = False
        self._oldest_pending = 0.0
        self._batch_size = min(batch_size, max_pending)
        self._batch_s = batch_s
        self._stop = threading.Event()
        self._wakeup: tuple[socket.socket, socket.socket] | None = None  # (read, write): stop() interrupts a wait
        self._thread = threading.Thread(target=self._run, name=f"mavlink:{url}", daemon=True)

    def start(self) -> None:
        """Start the reader thread."""
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the reader to stop and wait for it; the connection is closed by the thread itself."""
        self._stop.set()
        with self._lock:
            self._lock.notify_all()
            if self._wakeup is not None:
                try:
                    self._wakeup[1].send(b"\0")
                except OSError:  # the buffer is full: a byte is already waiting
                    pass
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def thread(self) -> threading.Thread:
        """The reader thread (benchmarks read its CPU clock)."""
        return self._thread

    @property
    def finished(self) -> bool:
        """True once the thread has ended (log replayed, or stopped)."""
        return self._thread.ident is not None and not self._thread.is_alive()

    # --- reader thread -------------------------------------------------------------------------

    def _run(self) -> None:
        pair = socket.socketpair()
        for end in pair:
            end.setblocking(False)
        with self._lock:
            self._wakeup = pair
        try:
            self._connect_loop()
        finally:
            with self._lock:
                self._wakeup = None
                for end in pair:
                    end.close()

    def _connect_loop(self) -> None:
        delay = self._backoff_s[0]
        try:
            while not self._stop.is_set():
                try:
                    conn = open_connection(self.url)
                except (ValueError, ImportError) as error:  # a malformed string, or no pyserial: final
                    self.error = f"cannot use MAVLink connection {self.url!r}: {error}"
                    log.error("%s", self.error)
                    break
                except OSError as error:  # includes serial.SerialException and a missing log file
                    self.stats.connect_failures += 1
                    if self.is_log:
                        log.error("MAVLink %s: cannot open log (%s)", self.url, error)
                        self._set_state(LinkState.FINISHED)
                        return
                    log.warning("MAVLink %s: cannot open (%s); retry in %.1f s", self.url, error, delay)
                    self._set_state(LinkState.DEGRADED)
                    self._wait(delay)
                    delay = min(2 * delay, self._backoff_s[1])
                    continue
                self.stats.connects += 1
                try:
                    received = self._pump(conn)
                except OSError as error:
                    self.stats.link_errors += 1
                    received = False
                    log.warning("MAVLink %s: link error (%s); reconnecting", self.url, error)
                finally:
                    conn.close()
                if self.is_log and not self._stop.is_set():
                    self._set_state(LinkState.FINISHED)
                    return
                if received:
                    delay = self._backoff_s[0]
                self._set_state(LinkState.DEGRADED)
                self._wait(delay)
                delay = min(2 * delay, self._backoff_s[1])
        except _Stop:
            pass
        self._set_state(LinkState.STOPPED)

    def _pump(self, conn: Any) -> bool:
        """Read until stopped, a log ends, or the link stays silent too long; True if anything arrived."""
        base_errors = self.stats.receive_errors
        received = False
        last_message = time.monotonic()
        anchor: tuple[float, float] | None = None  # (recorded time, monotonic time) for paced replay
        while not self._stop.is_set():
            msg = read_record(conn, self.stats)
            self.stats.receive_errors = base_errors + _receive_errors(conn)
            now = time.monotonic()
            if msg is None or is_bad(msg):
                self._wake()  # nothing good to add: hand over what is pending now
                if self.is_log:
                    if msg is None:
                        return received
                    continue
                silent = now - last_message
                if silent >= self._reconnect_after_s:
                    log.warning("MAVLink %s: no message for %.1f s; reconnecting", self.url, silent)
                    return received
                if silent >= self._silence_s:
                    self._set_state(LinkState.DEGRADED)
                if msg is None:
                    deadline = self._silence_s if silent < self._silence_s else self._reconnect_after_s
                    self._idle(conn, deadline - silent)
                continue
            received = True
            last_message = now
            self._set_state(LinkState.LIVE)
            if self.is_log and self._replay_speed is not None:
                anchor = self._pace(msg, anchor, self._replay_speed)
            self._enqueue(msg)
        return received

    def _idle(self, conn: Any, timeout: float) -> None:
        """Wait up to `timeout` s for bytes on the link or a stop request."""
        fd = getattr(conn, "fd", None)
        wakeup = self._wakeup
        if not isinstance(fd, int) or fd < 0 or wakeup is None:
            conn.select(min(timeout, self._poll_s))
            return
        try:
            select.select([fd, wakeup[0]], [], [], max(0.0, timeout))
        except (OSError, ValueError) as error:  # the descriptor went bad: the next read reports it
            log.debug("MAVLink %s: select failed (%s)", self.url, error)

    def _pace(self, msg: Any, anchor: tuple[float, float] | None, speed: float) -> tuple[float, float]:
        """Sleep until `msg` is due at `speed`; returns the (possibly new) anchor."""
        recorded = float(getattr(msg, "_timestamp", 0.0) or 0.0)
        wait, new_anchor = replay_wait(recorded, anchor, time.monotonic(), speed, self._max_replay_gap_s)
        if anchor is not None and new_anchor is not anchor:
            self.stats.timestamp_jumps += 1
        if wait > 0:
            self._wake()
            self._wait(wait)
        return new_anchor

    def _enqueue(self, msg: Any) -> None:
        with self._lock:
            if len(self._pending) >= self._max_pending:
                if self.is_log:  # a replay waits for the loop rather than lose data
                    self._wake_locked()
                    while len(self._pending) >= self._max_pending and not self._stop.is_set():
                        self._lock.wait(0.1)
                    if self._stop.is_set():
                        raise _Stop
                else:  # in flight the newest data matters most
                    self._pending.popleft()
                    self.stats.dropped += 1
            if not self._pending:
                self._oldest_pending = time.monotonic()
            self._pending.append(msg)
            if len(self._pending) >= self._batch_size or time.monotonic() - self._oldest_pending >= self._batch_s:
                self._wake_locked()

    def _wake(self) -> None:
        """Hand whatever is pending to the loop now (the reader is about to idle or wait)."""
        with self._lock:
            self._wake_locked()

    def _wake_locked(self) -> None:
        if self._pending and not self._wake_scheduled:
            self._wake_scheduled = True
            self._call_soon(self._deliver)

    def _set_state(self, state: LinkState) -> None:
        if state is self.state:
            return
        self.state = state
        if self._on_state is not None:
            self._call_soon(self._on_state, state)

    def _call_soon(self, callback: Callable[..., None], *args: Any) -> None:
        try:
            self._loop.call_soon_threadsafe(callback, *args)
        except RuntimeError as error:  # the loop is closed: nobody is listening any more
            if not self._stop.is_set():
                log.warning("MAVLink %s: event loop gone (%s); stopping", self.url, error)
            self._stop.set()

    def _wait(self, seconds: float) -> None:
        if self._stop.wait(seconds):
            raise _Stop

    # --- event-loop side -----------------------------------------------------------------------

    def _deliver(self) -> None:
        with self._lock:
            batch = list(self._pending)
            self._pending.clear()
            self._wake_scheduled = False
            self._lock.notify_all()
        if batch:
            self.stats.batches += 1
            self._on_batch(batch)
