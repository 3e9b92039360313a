"""StateStore on real SQLite files: durability across SIGKILL, identity checks, hostile files."""
from __future__ import annotations

import hashlib
import os
import select
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from drone_agent.runtime.state import (
    STATE_FILE_NAME,
    HeldLandmark,
    StateFileError,
    StateLockedError,
    StateMismatchError,
    StateStore,
)


def blob_for(origin: str, seq: int) -> bytes:
    """A deterministic stand-in for an encoded descriptor, so a reopened store can be checked."""
    return hashlib.sha256(f"{origin}/{seq}".encode()).digest() * 3


def test_own_landmarks_persist_and_seq_continues(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        assert store.allocate_seq() == 0
        for _ in range(3):
            seq = store.allocate_seq()
            store.add_own(seq, blob_for("d1", seq), b"\xff\xd8jpeg%d" % seq)
    with StateStore(tmp_path, "d1", "s") as store:
        assert store.allocate_seq() == 3
        assert store.own_image(2) == b"\xff\xd8jpeg2"
        assert store.own_image(9) is None
        assert store.blobs("d1", 0, 10) == [(s, blob_for("d1", s)) for s in (0, 1, 2)]
        assert store.version_vector() == {"d1": 2}


def test_add_own_refuses_a_seq_out_of_order(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        store.add_own(0, b"a", None)
        with pytest.raises(ValueError, match="out of order"):
            store.add_own(0, b"again", None)
        with pytest.raises(ValueError, match="out of order"):
            store.add_own(2, b"gap", None)
        with pytest.raises(ValueError, match="invalid seq"):
            store.add_own(-1, b"negative", None)
        with pytest.raises(TypeError):
            store.add_own(1, "not bytes", None)  # type: ignore[arg-type]
        assert store.blobs("d1", 0, 5) == [(0, b"a")]


def test_own_records_commit_as_one_group_or_not_at_all(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        store.add_own(0, b"a", None)
        before = store.commits
        store.add_own_many([(1, b"b", b"\xff\xd8b"), (2, b"c", None), (3, b"d", None)])
        assert store.commits == before + 1
        assert store.allocate_seq() == 4
        with pytest.raises(ValueError, match="out of order"):
            store.add_own_many([(4, b"e", None), (6, b"gap", None)])  # the good first one is not kept either
        with pytest.raises(TypeError):
            store.add_own_many([(4, b"e", None), (5, "not bytes", None)])  # type: ignore[list-item]
        store.add_own_many([])
        assert store.commits == before + 1
        assert store.allocate_seq() == 4
    with StateStore(tmp_path, "d1", "s") as store:
        assert store.blobs("d1", 0, 10) == [(0, b"a"), (1, b"b"), (2, b"c"), (3, b"d")]
        assert store.own_image(1) == b"\xff\xd8b"


def test_peer_duplicates_are_harmless_and_version_vector_counts_contiguous(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        batch = [HeldLandmark("p2", seq, blob_for("p2", seq)) for seq in (0, 1, 2, 4)]
        batch += [HeldLandmark("p3", seq, blob_for("p3", seq)) for seq in (1, 2)]
        batch += [HeldLandmark("p4", seq, blob_for("p4", seq)) for seq in (0, 1, 3, 4, 5)]
        assert store.add_peers(batch) == 11
        assert store.add_peers(batch) == 0
        assert store.add_peer("p2", 3, blob_for("p2", 3)) is True
        assert store.add_peer("p2", 3, b"a different body") is False
        store.add_own(0, blob_for("d1", 0), None)
        assert store.version_vector() == {"d1": 0, "p2": 4, "p4": 1}  # p3 lacks seq 0
        assert store.blobs("p2", 1, 3) == [(s, blob_for("p2", s)) for s in (1, 2, 3)]
        assert store.blobs("p2", 0, 5, limit=2) == [(0, blob_for("p2", 0)), (1, blob_for("p2", 1))]
        with pytest.raises(ValueError, match="invalid seq"):
            store.add_peer("p2", 2**32, b"x")
        held = store.all_landmarks()
        keys = [(h.origin, h.seq) for h in held]
        assert keys == sorted(keys) and len(keys) == 13
        assert all(h.blob == blob_for(h.origin, h.seq) for h in held)
        with pytest.raises(ValueError, match="use add_own"):
            store.add_peer("d1", 7, b"x")
        with pytest.raises(ValueError, match="invalid origin"):
            store.add_peer("Bad/Origin", 1, b"x")


def test_counters_round_trip(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        store.save_counters({"rx_bad_mac": 3, "tx_lm": 10})
        store.save_counters({"tx_lm": 11})
        with pytest.raises(ValueError):
            store.save_counters({"x": 1.5})  # type: ignore[dict-item]
    with StateStore(tmp_path, "d1", "s") as store:
        assert store.counters() == {"rx_bad_mac": 3, "tx_lm": 11}


def test_other_agent_or_swarm_is_refused(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        store.add_own(0, b"a", None)
    with pytest.raises(StateMismatchError, match="agent_id='d1', not 'd2'") as info:
        StateStore(tmp_path, "d2", "s")
    assert str(tmp_path / STATE_FILE_NAME) in str(info.value)
    with pytest.raises(StateMismatchError, match="swarm_id='s'"):
        StateStore(tmp_path, "d1", "other")
    with StateStore(tmp_path, "d1", "s") as store:  # the refusals released the lock
        assert store.allocate_seq() == 1


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    StateStore(tmp_path, "d1", "s").close()
    with sqlite3.connect(tmp_path / STATE_FILE_NAME) as db:
        db.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    db.close()
    with pytest.raises(StateMismatchError, match="schema 99"):
        StateStore(tmp_path, "d1", "s")


def test_non_sqlite_file_is_refused_and_left_alone(tmp_path: Path) -> None:
    path = tmp_path / STATE_FILE_NAME
    garbage = b"this is not a database at all, but someone's notes\n" * 200
    path.write_bytes(garbage)
    with pytest.raises(StateFileError, match="not a usable SQLite database") as info:
        StateStore(tmp_path, "d1", "s")
    assert str(path) in str(info.value)
    assert path.read_bytes() == garbage


def test_foreign_sqlite_database_is_refused(tmp_path: Path) -> None:
    with sqlite3.connect(tmp_path / STATE_FILE_NAME) as db:
        db.execute("CREATE TABLE photos (id INTEGER PRIMARY KEY)")
    db.close()
    with pytest.raises(StateFileError, match="not a drone-agent state file"):
        StateStore(tmp_path, "d1", "s")


def test_corrupted_pages_are_refused(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        store.add_peers([HeldLandmark("p2", s, os.urandom(3000)) for s in range(200)])
    path = tmp_path / STATE_FILE_NAME
    data = bytearray(path.read_bytes())
    page_size = int.from_bytes(data[16:18], "big")
    for page in range(2, len(data) // page_size):  # trash every page's header, keep the file header
        data[page * page_size : page * page_size + 16] = b"\xa5" * 16
    path.write_bytes(bytes(data))
    with pytest.raises(StateFileError) as info:
        StateStore(tmp_path, "d1", "s")
    assert str(path) in str(info.value)


def test_second_process_on_same_directory_is_refused(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s"):
        with pytest.raises(StateLockedError, match="already in use"):
            StateStore(tmp_path, "d1", "s")


def test_unwritable_state_dir_gives_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StateFileError, match="state lock"):
        StateStore(blocker / "sub", "d1", "s")


def test_concurrent_threads_are_serialised(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        def write(origin: str) -> None:
            store.add_peers([HeldLandmark(origin, s, blob_for(origin, s)) for s in range(50)])

        threads = [threading.Thread(target=write, args=(f"p{i}",)) for i in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert store.version_vector() == {f"p{i}": 49 for i in range(4)}


_CHILD = textwrap.dedent(
    """
    import hashlib, sys
    from pathlib import Path
    from drone_agent.runtime.state import StateStore, HeldLandmark

    def blob_for(origin, seq):
        return hashlib.sha256(f"{origin}/{seq}".encode()).digest() * 3

    store = StateStore(Path(sys.argv[1]), "d1", "s")
    for n in range(100000):
        seq = store.allocate_seq()
        store.add_own(seq, blob_for("d1", seq), bytes(2000))
        store.add_peer("p2", n, blob_for("p2", n))
        print(seq, flush=True)  # reported only once committed
    """
)


def test_sigkill_mid_stream_loses_nothing_reported(tmp_path: Path) -> None:
    with StateStore(tmp_path, "d1", "s") as store:
        store.add_own(0, blob_for("d1", 0), None)
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    reported: list[int] = []
    try:
        assert child.stdout is not None
        deadline = time.monotonic() + 60
        while len(reported) < 40 and time.monotonic() < deadline:
            ready, _, _ = select.select([child.stdout], [], [], 1.0)
            if ready:
                line = child.stdout.readline()
                if not line:
                    break
                reported.append(int(line))
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=30)
        if child.stdout is not None:
            reported.extend(int(line) for line in child.stdout.read().split())
            child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    assert len(reported) >= 40, "the child did not get going"
    with StateStore(tmp_path, "d1", "s") as store:
        own = dict(store.blobs("d1", 0, 10**6, limit=10**6))
        for seq in reported:
            assert own[seq] == blob_for("d1", seq)
        assert sorted(own) == list(range(len(own))), "own seqs must stay dense"
        assert store.allocate_seq() == len(own) > max(reported)
        assert store.version_vector()["d1"] == len(own) - 1
        assert store.version_vector()["p2"] >= len(reported) - 1
