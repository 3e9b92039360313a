"""An agent in process, no sources: restarted on a state that holds pair hints (its own and a peer's) it
takes them all back; its status says its map is busy while an own record is still being committed."""
from __future__ import annotations

import asyncio
import random
from pathlib import Path

from agent_harness import write_key
from drone_agent.gossip import GossipCore
from drone_agent.runtime.agent import Agent
from drone_agent.runtime.config import AgentConfig
from drone_agent.runtime.state import HeldLandmark, StateStore
from protocol import codec, models
from protocol_strategies import example_descriptor


def agent_config(tmp_path: Path) -> tuple[AgentConfig, bytes]:
    """Agent d001's configuration in `tmp_path`, and its swarm key."""
    key_file = tmp_path / "swarm.key"
    key = write_key(key_file)
    return AgentConfig.model_validate({"agent": {"id": "d001", "swarm": "itest", "key_file": str(key_file),
                                                 "state_dir": str(tmp_path / "state")}}), key


def test_a_restart_restores_landmarks_and_hints_without_publishing_or_miscounting(tmp_path: Path) -> None:
    config, key = agent_config(tmp_path)
    own = [codec.encode(example_descriptor("d001", 0), key, swarm="itest"),
           codec.encode(models.PairHint(origin="d001", seq=1, a="d001", b="d002", matches=((0, 0), (0, 1))),
                        key, swarm="itest")]
    peers = [HeldLandmark("d002", 0, codec.encode(example_descriptor("d002", 0), key, swarm="itest")),
             HeldLandmark("d002", 1, codec.encode(models.PairHint(origin="d002", seq=1, a="d001", b="d002",
                                                                  matches=((0, 0), (0, 1))), key, swarm="itest"))]
    with StateStore(tmp_path / "state", "d001", "itest") as store:
        for seq, blob in enumerate(own):
            store.add_own(seq, blob, None)
        store.add_peers(peers)

    async def restart() -> tuple[Agent, GossipCore]:
        agent = Agent(config)
        agent._key = key
        core = GossipCore("d001", random.Random(1), 0.0)
        with StateStore(tmp_path / "state", "d001", "itest") as store:
            agent._restore(store, core)
        return agent, core

    agent, core = asyncio.run(restart())
    assert (agent.own_landmarks, agent.peer_landmarks) == (1, 1)
    assert core.held_keys() == {("d001", 0), ("d001", 1), ("d002", 0), ("d002", 1)}
    assert core.next_action() is None  # nothing re-published
    assert agent.map.busy  # the landmarks and both hints wait for the first build


def test_the_map_is_busy_while_an_own_record_is_committed_a_hint_found_among_them(tmp_path: Path) -> None:
    """The map service hands a hint it found to the agent, whose commit brings it back to the map: until
    then the map it will make is built nowhere, and the status says the map is busy."""
    async def statuses() -> tuple[bool, bool, bool]:
        agent = Agent(agent_config(tmp_path)[0])
        idle = agent.status().map_busy
        committed = asyncio.Event()
        agent._beside(committed.wait())  # a commit in flight, as _hint_found starts one
        await asyncio.sleep(0)
        while_committing = agent.status().map_busy
        committed.set()
        await asyncio.sleep(0.05)
        return idle, while_committing, agent.status().map_busy

    assert asyncio.run(statuses()) == (False, True, False)
