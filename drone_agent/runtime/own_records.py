"""Own records (landmarks and pair hints) made durable in groups, then published: state first, nothing lost.

Records asked for while a group is being committed wait for the next group and share its one trip
to the state thread: each record's JPEG (one per frame), its seq and its encoding, then one
transaction and one fsync for all of them. On a crowded machine every hop between threads costs a
wake-up behind ~100 runnable threads; one trip per group instead of four per record took a
50-drone run's camera waits from ~95 s of each flight to ~45.
"""
from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from drone_agent.runtime.state import StateStore
from protocol import models

OwnRecord = models.LandmarkDescriptor | models.PairHint
RecordAt = Callable[[int], OwnRecord]  # the record to commit, given the seq it takes
Outcome = tuple[OwnRecord, bytes] | Exception


class OwnRecordCommits:
    """Numbers, commits and publishes the agent's own records in the order they are asked for."""

    def __init__(self, store: StateStore, encode: Callable[[models.Message], bytes],
                 publish: Callable[[int, bytes], None], jpeg_quality: int) -> None:
        """`encode` seals a record for the wire; `publish(seq, blob)` hands a durable one to gossip."""
        self._store = store
        self._encode = encode
        self._publish = publish
        self._jpeg_quality = jpeg_quality
        self._waiting: list[tuple[RecordAt, np.ndarray | None, asyncio.Future[OwnRecord]]] = []
        self._committer: asyncio.Task[None] | None = None
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="state")
        self.groups = 0  # commits made (each a group of records, one fsync)

    async def commit(self, record_at: RecordAt, frame: np.ndarray | None) -> OwnRecord:
        """The next own seq's record (with the JPEG of `frame`, if any) committed, then published.

        Raises what building the record raised (it takes no seq then), or why its group's commit
        failed (none of the group is published)."""
        future: asyncio.Future[OwnRecord] = asyncio.get_running_loop().create_future()
        self._waiting.append((record_at, frame, future))
        if self._committer is None or self._committer.done():
            self._committer = asyncio.get_running_loop().create_task(self._commit_waiting())
        return await future

    def close(self) -> None:
        """Wait for the commit on the state thread, if any, and end the thread."""
        self._thread.shutdown(wait=True)

    async def _commit_waiting(self) -> None:
        """Commit the waiting records in groups until none is left; each is published once durable."""
        loop = asyncio.get_running_loop()
        while self._waiting:
            waiting, self._waiting = self._waiting, []
            try:
                outcomes = await loop.run_in_executor(self._thread, self._store_group,
                                                      [(record_at, frame) for record_at, frame, _ in waiting])
            except Exception as exc:  # noqa: BLE001 - every caller hears why its record is not durable
                for _, _, future in waiting:
                    _fail(future, exc)
                continue
            self.groups += 1
            for (_, _, future), outcome in zip(waiting, outcomes):
                if isinstance(outcome, Exception):
                    _fail(future, outcome)
                    continue
                record, blob = outcome
                self._publish(record.seq, blob)
                if not future.done():
                    future.set_result(record)

    def _store_group(self, asked: list[tuple[RecordAt, np.ndarray | None]]) -> list[Outcome]:
        """In the state thread: each record's JPEG, seq and encoding, then all of them in one commit.

        A record that cannot be built is its caller's error and takes no seq; if the commit fails,
        it raises and none of them is durable."""
        next_seq = self._store.allocate_seq()
        outcomes: list[Outcome] = []
        rows: list[tuple[int, bytes, bytes | None]] = []
        jpegs: dict[int, bytes | None] = {}  # by id(frame): the landmarks of one frame share its JPEG
        for record_at, frame in asked:
            try:
                if frame is not None and id(frame) not in jpegs:  # `asked` keeps every frame alive
                    jpegs[id(frame)] = self._jpeg(frame)
                jpeg = None if frame is None else jpegs[id(frame)]
                record = record_at(next_seq + len(rows))
                blob = self._encode(record)
            except Exception as exc:  # noqa: BLE001 - this record's fault, not its group's
                outcomes.append(exc)
                continue
            rows.append((record.seq, blob, jpeg))
            outcomes.append((record, blob))
        self._store.add_own_many(rows)
        return outcomes

    def _jpeg(self, frame: np.ndarray) -> bytes | None:
        """The frame as a JPEG at the configured quality; None if OpenCV cannot encode it."""
        ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self._jpeg_quality])
        return jpeg.tobytes() if ok else None


def _fail(future: asyncio.Future[OwnRecord], exc: BaseException) -> None:
    """Hand `exc` to whoever awaits `future`, unless it has stopped waiting."""
    if not future.done():
        future.set_exception(exc)
