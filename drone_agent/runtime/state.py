"""Crash-safe agent state in one SQLite file: own and peers' landmarks, counters, identity.

Durability: WAL with ``synchronous=FULL``, so every commit is fsynced before it returns. An own
landmark is published only after ``add_own`` returns; with NORMAL a power cut could roll back
landmarks peers already hold, and the restarted agent would reuse their seqs for new landmarks.
Own records waiting together commit together (``add_own_many``: one transaction, one fsync).

Threads: one ``StateStore`` serialises its calls with a lock and may be used from any thread.
The asyncio agent must not block its loop on an fsync: call it with ``await asyncio.to_thread(...)``
or through a one-thread executor (which also keeps writes in the order they were issued).
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import sqlite3
import threading
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from protocol.keys import check_id, check_seq

SCHEMA_VERSION = 1
STATE_FILE_NAME = "state.sqlite3"
LOCK_FILE_NAME = "state.lock"
_APPLICATION_ID = 0x44524F4E  # "DRON": marks the file as ours for `file(1)` and for us
_MAX_COUNTER = 2**63 - 1

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL) WITHOUT ROWID;
CREATE TABLE own_landmark (seq INTEGER PRIMARY KEY, blob BLOB NOT NULL, jpeg BLOB);
CREATE TABLE peer_landmark (
    origin TEXT NOT NULL, seq INTEGER NOT NULL, blob BLOB NOT NULL, UNIQUE (origin, seq)
);
CREATE TABLE counter (name TEXT PRIMARY KEY, value INTEGER NOT NULL) WITHOUT ROWID;
"""


class StateError(Exception):
    """The state file cannot be used; the message names the file and says why."""


class StateFileError(StateError):
    """The file is not a readable drone-agent SQLite database (corrupt, foreign, unwritable)."""


class StateMismatchError(StateError):
    """The file belongs to another agent or swarm, or was written by a newer schema."""


class StateLockedError(StateError):
    """Another live process already holds this state directory."""


@dataclass(frozen=True, slots=True)
class HeldLandmark:
    """One stored landmark descriptor, exactly as it was encoded on the wire."""

    origin: str
    seq: int
    blob: bytes


def _check_blob(blob: bytes, what: str) -> None:
    if not isinstance(blob, bytes):
        raise TypeError(f"{what} must be bytes, got {type(blob).__name__}")


class StateStore:
    """The agent's landmarks, counters and identity in ``<state_dir>/state.sqlite3``."""

    def __init__(self, state_dir: Path, agent_id: str, swarm_id: str) -> None:
        """Open (or create) the state of ``agent_id`` in ``swarm_id``; raise StateError if unusable."""
        check_id(agent_id, "agent id")
        check_id(swarm_id, "swarm id")
        self.agent_id = agent_id
        self.swarm_id = swarm_id
        self.path = Path(state_dir) / STATE_FILE_NAME
        self._lock = threading.Lock()
        self.commits = 0  # transactions committed (each one fsync) since opening
        self._lock_fd = self._take_directory_lock(Path(state_dir))
        try:
            self._db = self._connect()
            try:
                self._prepare()
            except BaseException:
                self._db.close()
                raise
        except BaseException:
            os.close(self._lock_fd)
            raise
        self._next_seq = self._query_next_seq()

    # -- opening -------------------------------------------------------------------------------

    def _take_directory_lock(self, state_dir: Path) -> int:
        """Hold an exclusive flock so two agents never write one state (the kernel drops it on kill)."""
        lock_path = state_dir / LOCK_FILE_NAME
        try:
            state_dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        except OSError as exc:
            raise StateFileError(f"{lock_path}: cannot open the state lock: {exc.strerror}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            os.close(fd)
            raise StateLockedError(f"{self.path}: already in use by another process") from exc
        return fd

    def _connect(self) -> sqlite3.Connection:
        try:
            db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        except sqlite3.Error as exc:
            raise StateFileError(f"{self.path}: cannot open: {exc}") from exc
        return db

    def _prepare(self) -> None:
        """Check the file is ours and intact, then create or upgrade-check the schema."""
        try:
            problems = [row[0] for row in self._db.execute("PRAGMA quick_check(20)")]
            if problems != ["ok"]:
                first = " ".join(problems).replace("\n", " ")[:160]
                raise StateFileError(
                    f"{self.path}: SQLite integrity check failed ({first}); "
                    "move it aside to start afresh (it is never replaced automatically)"
                )
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if mode != "wal":
                raise StateFileError(f"{self.path}: cannot switch to WAL (journal_mode={mode})")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            tables = {row[0] for row in self._db.execute("SELECT name FROM sqlite_schema")}
            if not tables:
                self._create()
            else:
                self._check_identity(tables)
        except sqlite3.DatabaseError as exc:
            raise StateFileError(
                f"{self.path}: not a usable SQLite database ({exc}); "
                "move it aside to start afresh (it is never replaced automatically)"
            ) from exc

    def _create(self) -> None:
        with self._transaction():
            self._db.execute(f"PRAGMA application_id={_APPLICATION_ID}")
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    self._db.execute(statement)
            self._db.executemany(
                "INSERT INTO meta (key, value) VALUES (?, ?)",
                [
                    ("schema_version", str(SCHEMA_VERSION)),
                    ("agent_id", self.agent_id),
                    ("swarm_id", self.swarm_id),
                ],
            )

    def _check_identity(self, tables: set[str]) -> None:
        app_id = self._db.execute("PRAGMA application_id").fetchone()[0]
        if app_id != _APPLICATION_ID or "meta" not in tables:
            raise StateFileError(f"{self.path}: an SQLite database, but not a drone-agent state file")
        meta = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        version = meta.get("schema_version", "")
        if not version.isdigit():
            raise StateFileError(f"{self.path}: schema_version is missing or bad ({version!r})")
        if int(version) > SCHEMA_VERSION:
            raise StateMismatchError(
                f"{self.path}: written by schema {version}, this agent knows up to {SCHEMA_VERSION}; "
                "upgrade the agent"
            )
        for key, wanted in (("agent_id", self.agent_id), ("swarm_id", self.swarm_id)):
            if meta.get(key) != wanted:
                raise StateMismatchError(
                    f"{self.path}: belongs to {key}={meta.get(key)!r}, not {wanted!r}; "
                    "use another state directory"
                )

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[None]:
        """BEGIN IMMEDIATE ... COMMIT (counted in `commits`), rolled back if the body raises."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")
        self.commits += 1

    def _query_next_seq(self) -> int:
        last = self._db.execute("SELECT MAX(seq) FROM own_landmark").fetchone()[0]
        return 0 if last is None else int(last) + 1

    # -- lifecycle -----------------------------------------------------------------------------

    def close(self) -> None:
        """Checkpoint and close the database, then release the directory lock."""
        with self._lock:
            if self._lock_fd < 0:
                return
            self._db.close()
            os.close(self._lock_fd)
            self._lock_fd = -1

    def __enter__(self) -> StateStore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- own landmarks -------------------------------------------------------------------------

    def allocate_seq(self) -> int:
        """The seq the next own landmark must carry: one past the highest committed own seq.

        Nothing is written: a seq counts as used once ``add_own`` committed it, and only committed
        landmarks are published, so a crash in between reuses a number nobody has seen and the
        origin's seqs stay dense (peers' digests count the highest *contiguous* seq).
        """
        with self._lock:
            return self._next_seq

    def add_own(self, seq: int, blob: bytes, jpeg: bytes | None) -> None:
        """Commit own landmark ``seq`` (its encoded descriptor and frame) durably; publish after."""
        self.add_own_many([(seq, blob, jpeg)])

    def add_own_many(self, records: Sequence[tuple[int, bytes, bytes | None]]) -> None:
        """Commit own records (seq, blob, jpeg or None), seqs consecutive from the next one, in one
        transaction: all of them durably, or none."""
        for seq, blob, jpeg in records:
            check_seq(seq)
            _check_blob(blob, "blob")
            if jpeg is not None:
                _check_blob(jpeg, "jpeg")
        if not records:
            return
        with self._lock:
            for expected, (seq, _, _) in enumerate(records, start=self._next_seq):
                if seq != expected:
                    raise ValueError(f"own seq {seq} out of order: the next own seq is {expected}")
            with self._transaction():
                self._db.executemany("INSERT INTO own_landmark (seq, blob, jpeg) VALUES (?, ?, ?)", records)
            self._next_seq = records[-1][0] + 1

    def own_image(self, seq: int) -> bytes | None:
        """The JPEG frame of own landmark ``seq``, or None if unknown or stored without one."""
        check_seq(seq)
        with self._lock:
            row = self._db.execute("SELECT jpeg FROM own_landmark WHERE seq = ?", (seq,)).fetchone()
        return None if row is None else row[0]

    # -- peers' landmarks ----------------------------------------------------------------------

    def add_peer(self, origin: str, seq: int, blob: bytes) -> bool:
        """Keep a verified peer landmark; True if new, False for a harmless duplicate."""
        return self.add_peers([HeldLandmark(origin, seq, blob)]) == 1

    def add_peers(self, landmarks: Iterable[HeldLandmark]) -> int:
        """Keep a batch of verified peer landmarks in one commit; return how many were new."""
        rows = []
        for landmark in landmarks:
            check_id(landmark.origin, "origin")
            check_seq(landmark.seq)
            _check_blob(landmark.blob, "blob")
            if landmark.origin == self.agent_id:
                raise ValueError(f"origin {landmark.origin!r} is this agent: use add_own")
            rows.append((landmark.origin, landmark.seq, landmark.blob))
        if not rows:
            return 0
        with self._lock, self._transaction():
            before = self._db.total_changes
            self._db.executemany(
                "INSERT OR IGNORE INTO peer_landmark (origin, seq, blob) VALUES (?, ?, ?)", rows
            )
            return self._db.total_changes - before

    # -- reads ---------------------------------------------------------------------------------

    def all_landmarks(self) -> list[HeldLandmark]:
        """Every landmark held, own and peers', sorted by (origin, seq): the input of a map rebuild."""
        with self._lock:
            own = self._db.execute("SELECT seq, blob FROM own_landmark ORDER BY seq").fetchall()
            peers = self._db.execute(
                "SELECT origin, seq, blob FROM peer_landmark ORDER BY origin, seq"
            ).fetchall()
        held = [HeldLandmark(self.agent_id, seq, blob) for seq, blob in own]
        held.extend(HeldLandmark(origin, seq, blob) for origin, seq, blob in peers)
        held.sort(key=lambda landmark: (landmark.origin, landmark.seq))
        return held

    def version_vector(self) -> dict[str, int]:
        """Highest seq per origin such that every seq from 0 up to it is held, own included.

        Origins whose seq 0 is missing are left out, as in the protocol's Digest.
        """
        with self._lock:
            vector: dict[str, int] = {}
            summary = "SELECT origin, COUNT(*), MIN(seq), MAX(seq) FROM peer_landmark GROUP BY origin"
            for origin, count, lowest, highest in self._db.execute(summary).fetchall():
                if lowest != 0:
                    continue
                if count == highest + 1:
                    vector[origin] = int(highest)
                else:
                    vector[origin] = self._end_of_first_run(origin)
            own = self._next_seq - 1
        if own >= 0:
            vector[self.agent_id] = own
        return dict(sorted(vector.items()))

    def _end_of_first_run(self, origin: str) -> int:
        """The last seq of the run starting at 0 (an index-only search; seq 0 must be held)."""
        row = self._db.execute(
            "SELECT MIN(p.seq) FROM peer_landmark AS p WHERE p.origin = ? AND NOT EXISTS "
            "(SELECT 1 FROM peer_landmark AS q WHERE q.origin = p.origin AND q.seq = p.seq + 1)",
            (origin,),
        ).fetchone()
        return int(row[0])

    def blobs(
        self, origin: str, first_seq: int, last_seq: int, limit: int = 1000
    ) -> list[tuple[int, bytes]]:
        """(seq, blob) of ``origin`` with first_seq <= seq <= last_seq, ascending, at most ``limit``."""
        check_id(origin, "origin")
        check_seq(first_seq)
        check_seq(last_seq)
        if not isinstance(limit, int) or limit < 1:
            raise ValueError(f"limit must be a positive int, got {limit!r}")
        with self._lock:
            if origin == self.agent_id:
                cursor = self._db.execute(
                    "SELECT seq, blob FROM own_landmark WHERE seq BETWEEN ? AND ? ORDER BY seq LIMIT ?",
                    (first_seq, last_seq, limit),
                )
            else:
                cursor = self._db.execute(
                    "SELECT seq, blob FROM peer_landmark WHERE origin = ? AND seq BETWEEN ? AND ? "
                    "ORDER BY seq LIMIT ?",
                    (origin, first_seq, last_seq, limit),
                )
            return [(int(seq), blob) for seq, blob in cursor.fetchall()]

    # -- counters ------------------------------------------------------------------------------

    def counters(self) -> dict[str, int]:
        """The persisted counters, by name."""
        with self._lock:
            return dict(self._db.execute("SELECT name, value FROM counter ORDER BY name").fetchall())

    def save_counters(self, values: Mapping[str, int]) -> None:
        """Persist the current value of each named counter (absolute values, so a retry is harmless)."""
        rows = []
        for name, value in values.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"counter name must be a non-empty str, got {name!r}")
            if not isinstance(value, int) or isinstance(value, bool) or abs(value) > _MAX_COUNTER:
                raise ValueError(f"counter {name!r} must be a 64-bit int, got {value!r}")
            rows.append((name, value))
        with self._lock, self._transaction():
            self._db.executemany(
                "INSERT INTO counter (name, value) VALUES (?, ?) "
                "ON CONFLICT (name) DO UPDATE SET value = excluded.value",
                rows,
            )
