"""Camera adapter: reads frames in a thread and hands them to the asyncio loop.

A live source (a device, an rtsp:// stream) keeps only the newest `buffer` frames: when the pipeline
lags for longer, the oldest are dropped and counted. A recorded source (a video file, a folder of frames)
hands over every frame with back-pressure, so a replay runs as fast as the pipeline allows (or at
recorded speed) and loses nothing. A live source that fails is retried with backoff.
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"})


@dataclass(frozen=True)
class Frame:
    """One captured image (BGR uint8) stamped on capture, on the clock poses use."""

    image: np.ndarray
    t: float
    index: int


@dataclass
class CameraHealth:
    """What an operator wants to know about the camera."""

    state: str = "starting"  # starting | ok | degraded | ended | stopped
    frames: int = 0
    dropped: int = 0
    unreadable: int = 0
    reconnects: int = 0
    last_error: str = ""


def is_live(source: int | str) -> bool:
    """Devices and network streams are live; files and folders are recordings."""
    if isinstance(source, int) or str(source).isdigit():
        return True
    text = str(source)
    return text.startswith(("/dev/", "rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://"))


def folder_frames(folder: Path, fps: float) -> Iterator[tuple[np.ndarray | None, float]]:
    """Images of a folder in name order; a name that is a number is the capture time (s)."""
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise FileNotFoundError(f"no image files in {folder}")
    for index, path in enumerate(paths):
        try:
            t = float(path.stem)
        except ValueError:
            t = index / fps
        yield cv2.imread(str(path), cv2.IMREAD_COLOR), t


def capture_frames(
    source: int | str, live: bool, clock: Callable[[], float]
) -> Iterator[tuple[np.ndarray | None, float]]:
    """Frames from cv2.VideoCapture: live ones stamped by `clock`, recorded ones by their position."""
    target: int | str = int(source) if str(source).isdigit() else str(source)
    capture = cv2.VideoCapture(target)
    try:
        if not capture.isOpened():
            raise OSError(f"cannot open camera source {source!r}")
        while True:
            ok, image = capture.read()
            if not ok:
                raise EOFError(f"camera source {source!r} stopped delivering frames")
            t = clock() if live else capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            yield image, t
    finally:
        capture.release()


class CameraSource:
    """Runs one camera source in a thread and exposes its frames as an async iterator.

    `reader` replaces cv2 with any callable yielding (image, capture time), e.g. a simulated camera
    behind the same hand-off, health and retry logic as a real one. `buffer` frames of a live source
    wait for a busy pipeline (a recording always waits for it instead).
    """

    def __init__(
        self,
        source: int | str,
        *,
        fps: float = 10.0,
        realtime: bool = False,
        live: bool | None = None,
        clock: Callable[[], float] = time.time,
        retry_initial_s: float = 0.5,
        retry_max_s: float = 10.0,
        reader: Callable[[], Iterator[tuple[np.ndarray | None, float]]] | None = None,
        buffer: int = 1,
    ) -> None:
        self.source = source
        self._reader = reader
        self.live = is_live(source) if live is None else live
        self.fps = fps
        self.realtime = realtime
        self.health = CameraHealth()
        self._clock = clock
        self._retry_initial_s = retry_initial_s
        self._retry_max_s = retry_max_s
        self._stop = threading.Event()
        self._credit = threading.Semaphore(1)  # back-pressure for recordings
        if buffer < 1:
            raise ValueError(f"buffer must be at least 1 frame, got {buffer}")
        self._buffer = buffer if self.live else 1
        self._queue: asyncio.Queue[Frame | None] = asyncio.Queue()  # _deliver bounds it
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._pace_origin: tuple[float, float] | None = None

    def start(self) -> None:
        """Start the reader thread; call from the event loop."""
        self._loop = asyncio.get_running_loop()
        self._thread = threading.Thread(target=self._run, name=f"camera:{self.source}", daemon=True)
        self._thread.start()

    def has_room(self) -> bool:
        """True while the buffer can take a frame without dropping one (read from any thread).

        A simulated camera asks before it renders: a frame the pipeline would never take costs a
        laptop running 50 drones as much as one it does."""
        return self._queue.qsize() < self._buffer

    def stop(self) -> None:
        """Ask the reader to stop and wait for it (bounded)."""
        self._stop.set()
        self._credit.release()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.health.state = "stopped"

    async def frames(self) -> AsyncIterator[Frame]:
        """Frames as they come; ends when a recording ends or the source is stopped."""
        while True:
            frame = await self._queue.get()
            if frame is None:
                return
            if not self.live:
                self._credit.release()
            yield frame

    def _open(self) -> Iterator[tuple[np.ndarray | None, float]]:
        if self._reader is not None:
            return self._reader()
        path = Path(str(self.source))
        if not self.live and path.is_dir():
            return folder_frames(path, self.fps)
        return capture_frames(self.source, self.live, self._clock)

    def _run(self) -> None:
        delay = self._retry_initial_s
        index = 0
        while not self._stop.is_set():
            try:
                for image, t in self._open():
                    if self._stop.is_set():
                        return
                    if image is None:
                        self.health.unreadable += 1
                        continue
                    self.health.state = "ok"
                    delay = self._retry_initial_s
                    self._hand_over(Frame(image=image, t=t, index=index))
                    index += 1
                # A recording, or a reader that said it has no more (a simulated camera that landed);
                # a live stream that breaks raises instead, and is retried below.
                self._finish()
                return
            except (OSError, EOFError, cv2.error) as exc:
                self.health.last_error = str(exc)
                if not self.live:
                    log.error("camera source %s failed: %s", self.source, exc)
                    self._finish()
                    return
                log.warning("camera degraded, retrying in %.1fs: %s", delay, exc)
            self.health.state = "degraded"
            if self._stop.wait(delay):
                return
            self.health.reconnects += 1
            delay = min(delay * 2.0, self._retry_max_s)

    def _hand_over(self, frame: Frame) -> None:
        if not self.live:
            self._credit.acquire()
            if self._stop.is_set():
                return
            if self.realtime:
                self._pace(frame.t)
        self.health.frames += 1
        self._post(frame)

    def _pace(self, t: float) -> None:
        """Sleep so that recorded frames come out at their recorded spacing."""
        now = time.monotonic()
        if self._pace_origin is None:
            self._pace_origin = (now, t)
        wall0, t0 = self._pace_origin
        wait = (t - t0) - (now - wall0)
        if wait > 0:
            self._stop.wait(wait)

    def _finish(self) -> None:
        """A recording ended: tell the consumer once it has taken the last frame."""
        self.health.state = "ended"
        self._credit.acquire()
        self._post(None)

    def _post(self, frame: Frame | None) -> None:
        assert self._loop is not None
        try:
            self._loop.call_soon_threadsafe(self._deliver, frame)
        except RuntimeError:  # the loop is closed: nobody is listening any more
            self._stop.set()

    def _deliver(self, frame: Frame | None) -> None:
        """On the loop: keep the newest frames; the oldest nobody took yet is dropped and counted."""
        if frame is not None and self._queue.qsize() >= self._buffer:  # the end mark never evicts a frame
            self._queue.get_nowait()  # a frame: the end mark is always the last thing queued
            self.health.dropped += 1
        self._queue.put_nowait(frame)
