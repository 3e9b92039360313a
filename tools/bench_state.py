"""State benchmark: what a durable own-landmark commit costs, against plain SQLite in the same run.

Prints per-operation figures for StateStore (WAL, synchronous=FULL: every commit fsynced) and two
baselines on raw sqlite3 in the same directory: the same INSERT with synchronous=FULL and with NORMAL
(no fsync per commit in WAL). Also: batched peer inserts, the version vector, a full read for a map
rebuild, and the time to reopen (integrity check included) a store of the given size.
Usage: python tools/bench_state.py [--own N] [--peers N] [--dir DIR]
"""
from __future__ import annotations

import argparse
import hashlib
import sqlite3
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from drone_agent.runtime.state import HeldLandmark, StateStore

BLOB_BYTES = 300  # a descriptor: histogram, position, MAC
JPEG_BYTES = 30_000  # a 640x480 landmark frame at quality 85


def timed(action: Callable[[], object]) -> float:
    start = time.perf_counter()
    action()
    return time.perf_counter() - start


def raw_sqlite_commit_ms(directory: Path, synchronous: str, count: int) -> float:
    """Median ms of one INSERT + COMMIT of a descriptor and frame on a bare WAL connection."""
    db = sqlite3.connect(directory / f"raw-{synchronous}.sqlite3", isolation_level=None)
    try:
        db.execute("PRAGMA journal_mode=WAL")
        db.execute(f"PRAGMA synchronous={synchronous}")
        db.execute("CREATE TABLE own (seq INTEGER PRIMARY KEY, blob BLOB, jpeg BLOB)")
        blob, jpeg = bytes(BLOB_BYTES), bytes(JPEG_BYTES)
        samples = []
        for seq in range(1, count + 1):
            def commit(seq: int = seq) -> None:
                db.execute("BEGIN IMMEDIATE")
                db.execute("INSERT INTO own VALUES (?, ?, ?)", (seq, blob, jpeg))
                db.execute("COMMIT")
            samples.append(timed(commit))
        return statistics.median(samples) * 1e3
    finally:
        db.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--own", type=int, default=200, help="own landmarks to commit one by one")
    parser.add_argument("--peers", type=int, default=20_000, help="peer landmarks, in batches of 100")
    parser.add_argument("--dir", type=Path, help="directory on the disk to measure (default: a temp dir)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as name:
        directory = Path(name)
        raw_normal = raw_sqlite_commit_ms(directory, "NORMAL", args.own)
        raw_full = raw_sqlite_commit_ms(directory, "FULL", args.own)
        store_dir = directory / "store"
        with StateStore(store_dir, "d1", "bench") as store:
            blob, jpeg = bytes(BLOB_BYTES), bytes(JPEG_BYTES)
            own = []
            for _ in range(args.own):
                own.append(timed(lambda: store.add_own(store.allocate_seq(), blob, jpeg)))
            own_ms = statistics.median(own) * 1e3
            batches = [
                [HeldLandmark(f"p{n % 50}", n // 50, hashlib.sha256(b"%d" % n).digest() * 9)
                 for n in range(start, start + 100)]
                for start in range(0, args.peers, 100)
            ]
            peer_s = 0.0
            for batch in batches:
                start = time.perf_counter()
                store.add_peers(batch)
                peer_s += time.perf_counter() - start
            vector_ms = timed(store.version_vector) * 1e3
            read_ms = timed(store.all_landmarks) * 1e3
        reopen_ms = timed(lambda: StateStore(store_dir, "d1", "bench").close()) * 1e3
        size_mib = (store_dir / "state.sqlite3").stat().st_size / 2**20
    rows = [
        ("own landmark commit (StateStore, FULL)", f"{own_ms:8.3f} ms median over {args.own}"),
        ("baseline raw sqlite3 WAL FULL", f"{raw_full:8.3f} ms  ratio {own_ms / raw_full:6.2f}"),
        ("baseline raw sqlite3 WAL NORMAL", f"{raw_normal:8.3f} ms  ratio {own_ms / raw_normal:6.2f}"),
        ("peer landmarks, batches of 100", f"{args.peers / peer_s:8.0f} per s"),
        (f"version vector, {args.peers + args.own} landmarks", f"{vector_ms:8.3f} ms"),
        ("all_landmarks (map rebuild input)", f"{read_ms:8.3f} ms"),
        (f"reopen with quick_check, {size_mib:.1f} MiB", f"{reopen_ms:8.3f} ms"),
    ]
    for label, figure in rows:
        print(f"{label:<42} {figure}")

if __name__ == "__main__":
    main()
