"""Own records asked for together commit together (one fsync), in the order asked, and publish once durable."""
from __future__ import annotations

import asyncio
import random
from pathlib import Path

import cv2
import numpy as np

from agent_harness import write_key
from drone_agent.gossip import GossipCore
from drone_agent.runtime.own_records import OwnRecordCommits
from drone_agent.runtime.state import StateStore
from protocol import codec, models
from protocol_strategies import example_descriptor


def commits_on_state(key: bytes, store: StateStore, core: GossipCore) -> OwnRecordCommits:
    """Own-record commits on `store`, publishing into `core` as the agent's gossip driver does."""
    return OwnRecordCommits(store, lambda record: codec.encode(record, key, swarm="itest"),
                            lambda seq, blob: core.add_local(seq, blob, 0.0), jpeg_quality=80)


def landmark_asked(order: int):
    """A record builder whose landmark says in which order it was asked for (its capture time)."""
    return lambda seq: example_descriptor("d001", seq).model_copy(update={"captured_at": float(order)})


def refused(seq: int) -> models.LandmarkDescriptor:
    raise ValueError("this record cannot be built")


def test_records_asked_together_share_one_commit_and_a_bad_one_takes_no_seq(tmp_path: Path) -> None:
    key = write_key(tmp_path / "swarm.key")

    async def ask_together() -> tuple[list[object], int]:
        with StateStore(tmp_path / "state", "d001", "itest") as store:
            core = GossipCore("d001", random.Random(1), 0.0)
            commits = commits_on_state(key, store, core)
            before = store.commits
            builders = [landmark_asked(0), landmark_asked(1), refused, landmark_asked(2), landmark_asked(3)]
            results = await asyncio.gather(*(commits.commit(b, None) for b in builders), return_exceptions=True)
            assert core.held_keys() == {("d001", seq) for seq in range(4)}  # published, all of them
            assert commits.groups == 1
            commits.close()
            return results, store.commits - before

    results, commits = asyncio.run(ask_together())
    assert commits == 1
    assert isinstance(results[2], ValueError)
    kept = [r for r in results if isinstance(r, models.LandmarkDescriptor)]
    assert [(r.seq, r.captured_at) for r in kept] == [(0, 0.0), (1, 1.0), (2, 2.0), (3, 3.0)]
    with StateStore(tmp_path / "state", "d001", "itest") as store:
        held = [codec.decode(blob, key, swarm="itest") for _, blob in store.blobs("d001", 0, 10)]
        assert held == kept


def test_a_group_the_state_refuses_is_published_by_nobody_and_its_seqs_are_reused(tmp_path: Path) -> None:
    key = write_key(tmp_path / "swarm.key")

    async def refused_then_fine() -> tuple[list[object], models.LandmarkDescriptor, bytes | None]:
        core = GossipCore("d001", random.Random(1), 0.0)
        store = StateStore(tmp_path / "state", "d001", "itest")
        failing = commits_on_state(key, store, core)
        store.close()  # every write now fails: the whole group with it
        results = await asyncio.gather(failing.commit(landmark_asked(0), None),
                                       failing.commit(landmark_asked(1), None), return_exceptions=True)
        failing.close()
        assert core.held_keys() == set()
        with StateStore(tmp_path / "state", "d001", "itest") as reopened:
            commits = commits_on_state(key, reopened, core)
            frame = np.full((48, 64, 3), 120, np.uint8)
            later, same_frame = await asyncio.gather(commits.commit(landmark_asked(2), frame),
                                                     commits.commit(landmark_asked(3), frame))
            commits.close()
            assert core.held_keys() == {("d001", 0), ("d001", 1)}
            assert reopened.own_image(1) == reopened.own_image(0)  # one frame, one JPEG for both
            return results, later, reopened.own_image(0)

    results, later, jpeg = asyncio.run(refused_then_fine())
    assert all(isinstance(r, Exception) for r in results)
    assert (later.seq, later.captured_at) == (0, 2.0)
    assert jpeg is not None and cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).shape == (48, 64, 3)
