"""The simulator counts each agent's own descriptors and pair hints from its real state file."""
from __future__ import annotations

from pathlib import Path

from drone_agent.runtime.state import STATE_FILE_NAME, StateStore
from protocol.codec import encode
from protocol.models import PairHint
from protocol_strategies import example_descriptor
from tools.swarm_sim.records import OwnRecords, read_own_records

KEY = bytes(range(32))


def test_descriptors_and_hints_are_counted_apart_with_their_exact_sizes(tmp_path: Path) -> None:
    descriptors = [encode(example_descriptor("d07", seq), KEY, swarm="sim") for seq in (0, 2)]
    hint = encode(PairHint(origin="d07", seq=1, a="d03", b="d07", matches=((4, 0), (5, 2))), KEY, swarm="sim")
    with StateStore(tmp_path, "d07", "sim") as store:
        store.add_own(0, descriptors[0], b"\xff\xd8\xff")
        store.add_own(1, hint, None)
        store.add_own(2, descriptors[1], None)
    found = read_own_records(tmp_path / STATE_FILE_NAME)
    assert found == OwnRecords(2, sum(map(len, descriptors)), 1, len(hint))


def test_a_missing_or_foreign_file_counts_nothing(tmp_path: Path) -> None:
    assert read_own_records(tmp_path / "absent.sqlite3") == OwnRecords()
    junk = tmp_path / "junk.sqlite3"
    junk.write_bytes(b"not a database at all" * 100)
    assert read_own_records(junk) == OwnRecords()
