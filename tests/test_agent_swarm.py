"""Whole agents in separate processes over real Zenoh on 127.0.0.1, fed by replayed simulated flights:
they converge on one global-map hash with every landmark everywhere; a late joiner catches up by
anti-entropy; a `kill -9`ed agent restarts on its state and loses nothing; SIGTERM flushes state."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from agent_harness import (
    BOUND_S,
    AgentProcess,
    Operator,
    describe,
    expected_hash,
    is_landmark,
    landmark_count,
    free_port,
    held_blobs,
    record_fleet,
    running,
    settle,
    wait_for,
    write_key,
)

from drone_agent.perception.similarity import correlation_matrix
from drone_agent.runtime.config import PerceptionSection
from protocol import codec, models
from protocol.keys import KeyKind

RECEIVED_KINDS = (KeyKind.LANDMARK, KeyKind.SYNC, KeyKind.DIGEST, KeyKind.ALIVE, KeyKind.IMAGE)


@pytest.fixture(scope="session")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return record_fleet(tmp_path_factory.getbasetemp() / "fleet")


def make_agents(names: list[str], fleet: dict[str, Path], home: Path, key_file: Path) -> list[AgentProcess]:
    """Agents replaying their own recordings, every one seeded with the first one's endpoint."""
    ports = [free_port() for _ in names]
    return [
        AgentProcess(name, home / name, key_file, port, [ports[0]],
                     camera=str(fleet[name] / "frames"), mavlink=str(fleet[name] / "flight.tlog"))
        for name, port in zip(names, ports)
    ]


def check_state(agents: list[AgentProcess], key: bytes) -> dict[tuple[str, int], bytes]:
    """Every agent's SQLite state holds the same records, byte for byte, every one decodable."""
    held = {agent.name: held_blobs(agent.state_dir) for agent in agents}
    first = held[agents[0].name]
    for name, blobs in held.items():
        assert blobs == first, f"{name} holds {sorted(set(blobs) ^ set(first))} differently"
    for (origin, seq), blob in first.items():
        record = codec.decode(blob, key, swarm="itest", keyexpr=f"swarm/itest/lm/{origin}/{seq}")
        assert isinstance(record, (models.LandmarkDescriptor, models.PairHint))
        assert (record.origin, record.seq) == (origin, seq)
    for agent in agents:  # each origin's seqs are dense from 0: no gap, no reuse
        seqs = sorted(seq for origin, seq in first if origin == agent.name)
        assert seqs == list(range(len(seqs)))
    return first


def descriptors(blobs: list[bytes], key: bytes) -> list[models.LandmarkDescriptor]:
    """Encoded descriptors decoded and verified with the swarm key."""
    out = []
    for blob in blobs:
        descriptor = codec.decode(blob, key, swarm="itest")
        assert isinstance(descriptor, models.LandmarkDescriptor)
        out.append(descriptor)
    return out


def duplicates(new: list[models.LandmarkDescriptor], old: list[models.LandmarkDescriptor]) -> int:
    """How many of `new` the agent's duplicate filter (default settings) would drop against `old`."""
    settings = PerceptionSection()
    rows = [np.array([np.frombuffer(d.histogram, np.uint8) for d in group]) for group in (new, old)]
    similar = correlation_matrix(*rows) > settings.duplicate_threshold
    if settings.duplicate_radius_m is not None:  # then only the same look at the same place counts
        places = [np.array([d.position[:2] for d in group]) for group in (new, old)]
        near = np.hypot(*(places[0][:, None, :] - places[1][None, :, :]).transpose(2, 0, 1))
        similar &= near <= settings.duplicate_radius_m
    return int(similar.any(axis=1).sum())


def received_ratio(statuses: dict[str, models.Status], held: dict[tuple[str, int], bytes]) -> dict[str, float]:
    """Per agent: bytes received (landmarks, syncs, digests, liveliness) over the minimum, which is
    every peer's descriptor once."""
    ratios = {}
    for name, status in statuses.items():
        minimum = sum(len(blob) for (origin, _), blob in held.items() if origin != name)
        received = sum(status.traffic[kind].bytes_in for kind in RECEIVED_KINDS if kind in status.traffic)
        ratios[name] = received / minimum
    return ratios


def check_operator_queries(operator: Operator, key: bytes) -> None:
    """A landmark's JPEG comes on request for one concrete key only; status also speaks JSON."""
    [(image_key, payload)] = operator.get_raw("swarm/itest/img/d001/0")
    image = codec.decode(payload, key, swarm="itest", keyexpr=image_key)
    assert isinstance(image, models.LandmarkImage) and (image.origin, image.seq) == ("d001", 0)
    frame = cv2.imdecode(np.frombuffer(image.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert frame is not None and frame.shape == (480, 640, 3)
    assert operator.get_raw("swarm/itest/img/**") == []  # a wildcard never dumps every image
    assert operator.get_raw("swarm/itest/img/d001/99999") == []
    [(_, text)] = operator.get_raw("swarm/itest/status/d002?format=json")
    assert json.loads(text)["agent"] == "d002"


def test_three_agents_converge_a_late_joiner_catches_up_and_sigterm_flushes_state(
    fleet: dict[str, Path], tmp_path: Path
) -> None:
    key_file = tmp_path / "swarm.key"
    key = write_key(key_file)
    agents = make_agents(["d000", "d001", "d002", "d003"], fleet, tmp_path, key_file)
    first_three, late = agents[:3], agents[3]
    with running(agents):
        for agent in first_three:
            agent.start()
        with Operator(agents[0].port, key) as operator:
            statuses = settle(operator, first_three)
            total = sum(s.own_landmarks for s in statuses.values())
            assert all(s.own_landmarks > 0 for s in statuses.values()), describe(statuses)
            maps = operator.maps()
            assert {m.map_hash for m in maps.values()} == {statuses["d000"].map_hash}
            held = {}
            for agent in first_three:
                held.update(held_blobs(agent.state_dir))
            ratios = received_ratio(statuses, held)
            print(f"\nbytes received / minimum (every peer descriptor once), 3 agents, {total} landmarks: "
                  + ", ".join(f"{name}={ratio:.3f}x" for name, ratio in sorted(ratios.items())))
            assert max(ratios.values()) <= 1.3  # the bound on bytes over the minimum
            check_operator_queries(operator, key)
            puts_before = {name: s.traffic[KeyKind.LANDMARK].msgs_out for name, s in statuses.items()}

            late.start()  # the others have finished their replays: only anti-entropy can catch it up
            everyone = settle(operator, agents)
            assert everyone["d003"].peer_landmarks == total, describe(everyone)
            assert everyone["d003"].traffic[KeyKind.SYNC].bytes_in > 0
            joiner_held = held_blobs(late.state_dir)
            print(f"late joiner d003 caught up on {total} landmarks: "
                  f"{received_ratio({'d003': everyone['d003']}, joiner_held)['d003']:.3f}x the minimum")
            for name, before in puts_before.items():  # nobody re-published its landmarks for the joiner
                assert everyone[name].traffic[KeyKind.LANDMARK].msgs_out == before, describe(everyone)
            assert set(everyone["d000"].peers_seen) == {"d001", "d002", "d003"}
        for agent in agents:
            assert agent.terminate() == 0, agent.log_text()[-2000:]
    for agent in agents:
        assert "agent stopped" in agent.log_text()
    final = check_state(agents, key)
    assert landmark_count(final, key) == sum(s.own_landmarks for s in everyone.values())
    assert everyone["d000"].map_hash == expected_hash(final, key)


def test_a_kill9_agent_restarts_on_its_state_keeps_its_seqs_and_resumes_gossip(
    fleet: dict[str, Path], tmp_path: Path
) -> None:
    key_file = tmp_path / "swarm.key"
    key = write_key(key_file)
    agents = make_agents(["d000", "d001"], fleet, tmp_path, key_file)
    stable, victim = agents
    victim.extra = {"camera": {"realtime": True}, "mavlink": {"realtime": True}}  # still flying when killed
    with running(agents):
        for agent in agents:
            agent.start()
        with Operator(stable.port, key) as operator:
            published = wait_for(lambda: (s := operator.statuses().get("d001")) and s.own_landmarks >= 3 and s, BOUND_S)
            assert published, describe(operator.statuses())
            victim.kill9()
            before = held_blobs(victim.state_dir)
            own_before = {k: v for k, v in before.items() if k[0] == "d001"}
            landmarks_before = landmark_count(own_before, key)
            assert landmarks_before >= 3  # committed before published: at least what its status showed

            victim.extra = {}  # the restarted drone replays its flight again, flat out
            victim.start()
            statuses = settle(operator, agents)
            assert statuses["d001"].own_landmarks > landmarks_before, describe(statuses)
        for agent in agents:
            assert agent.terminate() == 0, agent.log_text()[-2000:]
    after = check_state(agents, key)
    for seq_key, blob in own_before.items():  # every record published before the crash, unchanged
        assert after[seq_key] == blob
    assert landmark_count(after, key) == sum(s.own_landmarks for s in statuses.values())
    assert statuses["d000"].map_hash == expected_hash(after, key)
    new_own = [blob for (origin, seq), blob in after.items() if origin == "d001" and (origin, seq) not in own_before
               and is_landmark(blob, key)]
    assert new_own, "the restarted agent published nothing new"
    # places mapped before the crash are not published again under new seqs
    old_own = [blob for blob in own_before.values() if is_landmark(blob, key)]
    assert duplicates(descriptors(new_own, key), descriptors(old_own, key)) == 0
    restored = f"agent started id=d001 swarm=itest own={landmarks_before} "
    assert restored in victim.log_text()  # the restart restored them from state, none re-numbered


def test_the_swarm_outlives_its_seed_a_joiner_gets_the_dead_seeds_landmarks_and_the_seed_rejoins(
    fleet: dict[str, Path], tmp_path: Path
) -> None:
    key_file = tmp_path / "swarm.key"
    key = write_key(key_file)
    agents = make_agents(["d000", "d001", "d002", "d003"], fleet, tmp_path, key_file)
    seed, survivors, joiner = agents[0], agents[1:3], agents[3]
    joiner.seeds = [survivors[0].port]  # the seed is gone: join through a survivor
    with running(agents):
        for agent in [seed, *survivors]:
            agent.start()
        with Operator(survivors[0].port, key) as operator:
            first = settle(operator, [seed, *survivors])
            seed_own = first["d000"].own_landmarks
            seed.kill9()
            joiner.start()
            settle(operator, [*survivors, joiner], absent=seed_own)  # the dead seed's landmarks too
            seed.start()  # back on its state and its port; the others reconnect to it
            everyone = settle(operator, agents)
            assert set(everyone["d000"].peers_seen) == {"d001", "d002", "d003"}
            assert everyone["d000"].peer_landmarks == sum(everyone[a.name].own_landmarks for a in agents[1:])
        for agent in agents:
            assert agent.terminate() == 0, agent.log_text()[-2000:]
    final = check_state(agents, key)
    assert landmark_count(final, key) == sum(s.own_landmarks for s in everyone.values())
