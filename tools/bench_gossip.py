"""Gossip benchmark: bytes moved against the minimum, Trickle against naive periodic digests, and the
Zenoh link's batched hand-off against one loop wake-up per message, each baseline run in the same process.

Part 1 (pure, simulated seconds): a seeded 50-agent swarm on the in-memory network, lossless and with
a share of publish deliveries lost; figures are bytes moved / minimum (each descriptor once to each
drone) and the digest bytes of Trickle vs a digest from every agent every Imin seconds.
Part 2 (real Zenoh on 127.0.0.1, the sender in another process): messages per second and receiver CPU
per message through ZenohLink (deque, one wake-up per batch) vs loop.call_soon_threadsafe per sample,
and the same records put as batches of a commit group's size (protocol/batch.py) vs one per put.
Usage: python tools/bench_gossip.py [--agents 50] [--per-agent 10] [--loss 0.2] [--messages 20000]
"""
from __future__ import annotations

import argparse
import asyncio
import random
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import zenoh

from drone_agent.gossip import GossipConfig, TrickleParams
from drone_agent.gossip.memory_network import LinkModel, MemoryNetwork
from drone_agent.runtime.zenoh_config import build_config, loopback_settings
from drone_agent.runtime.zenoh_link import Received, ZenohLink
from protocol.keys import ParsedKey, parse_key

DESCRIPTOR_BYTES = 600
FLIGHT_S = 300.0


def simulate(agents: int, per_agent: int, loss: float, config: GossipConfig, seed: int) -> tuple[float, int, float]:
    """One seeded run; returns (bytes moved / minimum, digest bytes, simulated seconds to converge)."""
    rng = random.Random(seed)
    net = MemoryNetwork(rng, LinkModel(publish_loss=loss), config)
    names = [f"drone-{i:02d}" for i in range(agents)]
    for name in names:
        net.join(name)
    for name in names:
        for seq, when in enumerate(sorted(rng.uniform(1.0, FLIGHT_S) for _ in range(per_agent))):
            net.add_local_at(when, name, seq, rng.randbytes(DESCRIPTOR_BYTES))
    net.run_until(FLIGHT_S)
    converged = net.run_until_converged(FLIGHT_S + 20 * config.trickle.imax)
    if converged is None:
        raise SystemExit(f"did not converge (agents={agents}, loss={loss})")
    return net.traffic.total_bytes / net.minimum_bytes(), net.traffic.bytes["digest"], converged - FLIGHT_S


def bytes_part(agents: int, per_agent: int, loss: float, seed: int) -> None:
    trickle = GossipConfig()
    imin = trickle.trickle.imin
    periodic = GossipConfig(trickle=TrickleParams(imin=imin, imax=imin, k=10**9))
    print(f"{agents} agents x {per_agent} landmarks of {DESCRIPTOR_BYTES} B over {FLIGHT_S:.0f} simulated s")
    for label, share in (("lossless", 0.0), (f"{loss:.0%} of publishes lost", loss)):
        started = time.process_time()
        ratio, digest, settle = simulate(agents, per_agent, share, trickle, seed)
        cpu = time.process_time() - started
        base_ratio, base_digest, _ = simulate(agents, per_agent, share, periodic, seed)
        print(f"  {label:<24} Trickle: bytes/minimum {ratio:6.3f}, settled {settle:5.1f} s after the flight "
              f"(sim CPU {cpu:5.2f} s)")
        print(f"  {'':<24} periodic digests every {imin:.0f} s: bytes/minimum {base_ratio:6.3f}; "
              f"digest bytes Trickle/periodic = {digest / base_digest:6.3f}")


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


# The sender runs in its own process so that only the receiving side's CPU is measured here.
SENDER = """
import sys, time, zenoh
from protocol.batch import encode_batch
port, count, size, per_put = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
config = zenoh.Config()
config.insert_json5("connect/endpoints", '["tcp/127.0.0.1:%d"]' % port)
config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
config.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(config) as session:
    for _ in range(1000):
        if list(session.liveliness().get("swarm/bench/alive/dst", timeout=1.0)):
            break
        time.sleep(0.01)
    time.sleep(0.2)
    payload = bytes(size)
    for first in range(0, count, per_put):
        if per_put == 1:
            key, body = "swarm/bench/lm/src/%d" % (first % 1000), payload
        else:
            key, body = "swarm/bench/lms/src/%d" % first, encode_batch([(first + k, payload) for k in range(per_put)])
        session.put(key, body, congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(1.0)
"""
RECORDS_PER_BATCH = 5  # a drone's commit group in a 50-drone swarm-sim run: 250 records in 48 commits


class _Counting:
    """A LinkListener that only counts."""

    def __init__(self) -> None:
        self.count = 0

    def landmark_received(self, received: Received) -> None:
        self.count += 1

    def digest_received(self, received: Received) -> None:
        self.count += 1

    def peer_changed(self, peer: str, alive: bool) -> None:
        return None


async def _receive(messages: int, count: Callable[[], int], port: int,
                   per_put: int = 1) -> tuple[int, float, float]:
    """Run the sender process; return (delivered, msg/s, receiver CPU µs per message) once arrivals stop."""
    sender = subprocess.Popen([sys.executable, "-c", SENDER, str(port), str(messages), str(DESCRIPTOR_BYTES),
                               str(per_put)])
    try:
        for _ in range(3000):  # wait (bounded, ~30 s) for the first message
            if count() > 0:
                break
            await asyncio.sleep(0.01)
        wall, cpu, first = time.perf_counter(), time.process_time(), count()
        last_seen, last_at, last_cpu = first, wall, cpu
        for _ in range(60_000):  # bounded; ends when all arrived or nothing came for 0.5 s
            await asyncio.sleep(0.001)
            now = count()
            if now != last_seen:
                last_seen, last_at, last_cpu = now, time.perf_counter(), time.process_time()
            if now >= messages or time.perf_counter() - last_at > 0.5:
                break
    finally:
        sender.wait(timeout=60)
    got = last_seen - first
    return last_seen, got / max(last_at - wall, 1e-9), 1e6 * (last_cpu - cpu) / max(got, 1)


async def _link_rate(messages: int, batched: bool, per_put: int = 1) -> tuple[int, float, float]:
    """Both sides do the same per-message work (key parse, decode, listener); only the hand-off differs.
    With `per_put` > 1 the sender puts the messages as batches of that many records (ZenohLink only)."""
    port = free_port()
    config = build_config(loopback_settings(port))
    counter = _Counting()
    if batched:
        with ZenohLink(config, "bench", "dst", _decode, counter):
            return await _receive(messages, lambda: counter.count, port, per_put)
    loop = asyncio.get_running_loop()

    def handle(key: str, payload: bytes) -> None:
        counter.landmark_received(Received(parse_key(key), payload, _decode(key, payload)))

    def per_sample(sample: zenoh.Sample) -> None:
        loop.call_soon_threadsafe(handle, str(sample.key_expr), sample.payload.to_bytes())

    with zenoh.open(config) as session:
        token = session.liveliness().declare_token("swarm/bench/alive/dst")
        session.declare_subscriber("swarm/bench/lm/**", per_sample, allowed_origin=zenoh.Locality.REMOTE)
        result = await _receive(messages, lambda: counter.count, port)
        token.undeclare()  # type: ignore[no-untyped-call]
        return result


def _decode(key: ParsedKey, payload: bytes) -> object:
    return payload


def link_part(messages: int, rounds: int = 3) -> None:
    """Alternate the hand-offs `rounds` times (the machine is shared) and print the medians."""
    variants = {"link": (True, 1), "per_sample": (False, 1), "batches": (True, RECORDS_PER_BATCH)}
    runs: dict[str, list[tuple[int, float, float]]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, (batched, per_put) in variants.items():
            runs[name].append(asyncio.run(_link_rate(messages, batched, per_put)))
    (got, rate, cpu), (base_got, base_rate, base_cpu), (lot_got, lot_rate, lot_cpu) = (
        tuple(statistics.median(run[i] for run in runs[name]) for i in range(3)) for name in variants
    )
    print(f"Zenoh loopback, {messages} puts of {DESCRIPTOR_BYTES} B (sender blocks on congestion) from another")
    print(f"process into this loop, medians of {rounds} alternated rounds:")
    print(f"  ZenohLink (deque, one wake-up per batch)   {got:7.0f} arrived {rate:9.0f} msg/s {cpu:6.1f} us CPU/msg")
    print(f"  baseline: call_soon_threadsafe per sample {base_got:7.0f} arrived {base_rate:9.0f} msg/s {base_cpu:6.1f} us CPU/msg")
    print(f"  ratio ZenohLink/baseline: throughput {rate / base_rate:5.2f}, CPU per message {cpu / base_cpu:5.2f}")
    print(f"  ZenohLink, the same records in batches of {RECORDS_PER_BATCH} (lms keys)"
          f" {lot_got:7.0f} arrived {lot_rate:9.0f} rec/s {lot_cpu:6.1f} us CPU/rec")
    print(f"  ratio batches/one record per put: throughput {lot_rate / rate:5.2f}, CPU per record {lot_cpu / cpu:5.2f}")


def main(agents: int, per_agent: int, loss: float, messages: int, seed: int) -> None:
    bytes_part(agents, per_agent, loss, seed)
    link_part(messages)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=50)
    parser.add_argument("--per-agent", type=int, default=10)
    parser.add_argument("--loss", type=float, default=0.2)
    parser.add_argument("--messages", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=1)
    options = parser.parse_args()
    main(options.agents, options.per_agent, options.loss, options.messages, options.seed)
