"""50 GossipCores on a fake clock: lossless, lossy, late joiner, healed partition, restarted agent.

Every scenario must end with every running agent holding every landmark produced, within a bounded
number of simulated seconds; the bytes moved are compared with the minimum (each descriptor once to
each drone) and printed (`pytest -s` shows them).
"""
from __future__ import annotations

import random

from drone_agent.gossip.core import GossipConfig
from drone_agent.gossip.memory_network import LinkModel, MemoryNetwork

AGENTS = [f"drone-{i:02d}" for i in range(50)]
DESCRIPTOR_BYTES = 600  # a uint8 8x8x8 histogram plus pose, ids and MAC
CONFIG = GossipConfig()
SETTLE = 4 * CONFIG.trickle.imax  # the bound on catch-up after the last event, in simulated seconds


def _schedule(
    net: MemoryNetwork, rng: random.Random, agents: list[str], per_agent: int, start: float, end: float
) -> set[tuple[str, int]]:
    """Each agent makes `per_agent` landmarks at random times in [start, end], seqs in time order."""
    made: set[tuple[str, int]] = set()
    for agent in agents:
        for seq, when in enumerate(sorted(rng.uniform(start, end) for _ in range(per_agent))):
            net.add_local_at(when, agent, seq, rng.randbytes(DESCRIPTOR_BYTES))
            made.add((agent, seq))
    return made


def _swarm(seed: int, loss: float = 0.0) -> tuple[MemoryNetwork, random.Random]:
    rng = random.Random(seed)
    net = MemoryNetwork(rng, LinkModel(publish_loss=loss), CONFIG)
    return net, rng


def _converge(net: MemoryNetwork, made: set[tuple[str, int]], after: float, label: str) -> float:
    converged_at = net.run_until_converged(after + SETTLE)
    assert converged_at is not None, f"{label}: not converged by t={after + SETTLE}"
    for agent, core in net.cores().items():
        assert core.held_keys() == made, f"{label}: {agent} holds {len(core.held_keys())}/{len(made)}"
    ratio = net.traffic.total_bytes / net.minimum_bytes()
    per_kind = {kind: net.traffic.bytes[kind] for kind in sorted(net.traffic.bytes)}
    print(f"\n{label}: converged at t={converged_at:.1f}s, bytes/minimum = {ratio:.3f}, {per_kind}")
    return ratio


def test_fifty_agents_lossless_converge_within_budget_of_1_3x_the_minimum() -> None:
    net, rng = _swarm(seed=1)
    for agent in AGENTS:
        net.join(agent)
    made = _schedule(net, rng, AGENTS, per_agent=10, start=1.0, end=300.0)
    net.run_until(300.0)
    ratio = _converge(net, made, 300.0, "50 agents, lossless")
    assert ratio <= 1.3
    assert net.traffic.messages["fetch"] == 0  # nothing was lost, so nothing is pulled


def test_fifty_agents_with_a_fifth_of_publishes_lost_still_converge() -> None:
    net, rng = _swarm(seed=2, loss=0.2)
    for agent in AGENTS:
        net.join(agent)
    made = _schedule(net, rng, AGENTS, per_agent=10, start=1.0, end=300.0)
    net.run_until(300.0)
    _converge(net, made, 300.0, "50 agents, 20% of publish deliveries lost")
    assert net.traffic.messages["fetch"] > 0
    # Lost deliveries are pulled once each, not re-sent to everyone: replies stay near the loss.
    assert net.traffic.bytes["fetch_reply"] < 0.3 * net.traffic.bytes["publish"]


def test_a_late_joiner_catches_up_from_several_peers_without_a_full_resend() -> None:
    net, rng = _swarm(seed=3)
    early = AGENTS[:-1]
    for agent in early:
        net.join(agent)
    made = _schedule(net, rng, early, per_agent=5, start=1.0, end=100.0)
    net.run_until(150.0)
    before = net.traffic.bytes["publish"]
    joiner = net.join(AGENTS[-1])
    ratio = _converge(net, made, 150.0, "late joiner")
    assert net.traffic.bytes["publish"] == before
    assert net.traffic.bytes["fetch_reply"] < 1.2 * len(made) * (DESCRIPTOR_BYTES + 8)
    served_by = {peer for peer, count in _fetch_sources(net, AGENTS[-1]).items() if count}
    assert len(served_by) > 1, "catch-up should be spread over peers, not all asked of one"
    assert joiner.counters["in.landmark"] == len(made)
    assert ratio <= 1.3


def _fetch_sources(net: MemoryNetwork, agent: str) -> dict[str, int]:
    """How many landmarks each peer served (its sync counter) — only the joiner asked anyone."""
    return {peer: core.counters["sync.served"] for peer, core in net.cores().items() if peer != agent}


def test_a_partition_that_heals_merges_both_sides() -> None:
    net, rng = _swarm(seed=4)
    for agent in AGENTS:
        net.join(agent)
    west, east = AGENTS[:25], AGENTS[25:]
    made = _schedule(net, rng, AGENTS, per_agent=2, start=1.0, end=50.0)
    net.run_until(60.0)
    net.partition([west, east])
    made |= _schedule_more(net, rng, AGENTS, first_seq=2, per_agent=3, start=61.0, end=150.0)
    net.run_until(160.0)
    west_core, east_core = net.cores()[west[0]], net.cores()[east[0]]
    assert west_core.held_keys() != east_core.held_keys()
    net.heal()
    _converge(net, made, 160.0, "partition healed")


def _schedule_more(
    net: MemoryNetwork, rng: random.Random, agents: list[str], first_seq: int, per_agent: int,
    start: float, end: float,
) -> set[tuple[str, int]]:
    made: set[tuple[str, int]] = set()
    for agent in agents:
        times = sorted(rng.uniform(start, end) for _ in range(per_agent))
        for seq, when in enumerate(times, start=first_seq):
            net.add_local_at(when, agent, seq, rng.randbytes(DESCRIPTOR_BYTES))
            made.add((agent, seq))
    return made


def test_a_restarted_agent_resumes_from_its_held_set_and_catches_up_what_it_missed() -> None:
    net, rng = _swarm(seed=5)
    for agent in AGENTS:
        net.join(agent)
    victim, others = AGENTS[7], AGENTS[:7] + AGENTS[8:]
    made = _schedule(net, rng, AGENTS, per_agent=3, start=1.0, end=80.0)
    net.run_until(90.0)
    state_file = net.crash(victim)
    made |= _schedule_more(net, rng, others, first_seq=3, per_agent=2, start=91.0, end=140.0)
    net.run_until(150.0)
    restarted = net.join(victim, held=state_file)
    made |= _schedule_more(net, rng, [victim], first_seq=3, per_agent=2, start=151.0, end=170.0)
    net.run_until(170.0)
    _converge(net, made, 170.0, "restarted agent")
    # It pulled only what it missed while down, never what its state file already held.
    missed = len([1 for origin, seq in made if origin != victim and seq >= 3])
    assert restarted.counters["in.landmark"] == missed
    assert restarted.counters["in.duplicate"] == 0


def test_the_simulation_is_deterministic_for_a_seed() -> None:
    def run() -> tuple[dict[str, int], float]:
        net, rng = _swarm(seed=6, loss=0.2)
        for agent in AGENTS[:20]:
            net.join(agent)
        made = _schedule(net, rng, AGENTS[:20], per_agent=3, start=1.0, end=60.0)
        net.run_until(60.0)
        assert net.run_until_converged(60.0 + SETTLE) is not None
        assert all(core.held_keys() == made for core in net.cores().values())
        return dict(net.traffic.bytes), net.now

    assert run() == run()
