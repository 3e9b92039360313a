"""Idle mesh benchmark: the CPU Zenoh's keep-alives take when nothing is sent, at Zenoh's default lease
against the simulator's (SIM_LINK_LEASE_MS), each measured in the same run.

Starts --peers processes, each holding a session as an agent's (the agent's transport settings, a
subscriber, a liveliness token and its subscriber), all seeded with the first one's endpoint on
127.0.0.1 so that they mesh as the simulator's drones do. Once the links have formed it reads the
processes' CPU from /proc over --window seconds in which nobody sends, and prints cores used, the
links established and the ratio. The peers end when this process closes their stdin.
    .venv/bin/python -m tools.bench_idle_mesh --peers 50 --window 30
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

ZENOH_DEFAULT_LEASE = None  # no override: Zenoh's own lease (10 s in 1.x)
PEER_START_GAP_S = 0.1  # stagger the starts, as the simulator does
PEER_LIFETIME_S = 600.0  # a peer whose parent never closes its stdin still ends


def free_ports(count: int) -> list[int]:
    """`count` TCP ports nobody listens on right now on 127.0.0.1."""
    probes = [socket.socket() for _ in range(count)]
    try:
        for probe in probes:
            probe.bind(("127.0.0.1", 0))
        return [probe.getsockname()[1] for probe in probes]
    finally:
        for probe in probes:
            probe.close()


def run_peer(port: int, seed: int, lease_ms: int | None) -> None:
    """One idle session like an agent's, until stdin closes (or PEER_LIFETIME_S passes)."""
    import select

    import zenoh

    from drone_agent.runtime.zenoh_config import ZenohSettings, build_config

    overrides = () if lease_ms is None else (("transport/link/tx/lease", str(lease_ms)),)
    settings = ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",),
                             connect=() if port == seed else (f"tcp/127.0.0.1:{seed}",),
                             multicast_scouting=False, overrides=overrides)
    with zenoh.open(build_config(settings)) as session:
        kept = [session.declare_subscriber("swarm/bench/lm/**", lambda sample: None),
                session.liveliness().declare_token(f"swarm/bench/alive/p{port}"),
                session.liveliness().declare_subscriber("swarm/bench/alive/*", lambda sample: None, history=True)]
        select.select([sys.stdin], [], [], PEER_LIFETIME_S)
        del kept


def cpu_seconds(pids: Sequence[int]) -> float:
    """User + system CPU of the processes so far."""
    ticks = 0
    for pid in pids:
        with open(f"/proc/{pid}/stat") as stat:
            fields = stat.read().rsplit(")", 1)[1].split()
        ticks += int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def established_links(ports: Sequence[int]) -> int:
    """TCP connections in ESTABLISHED state accepted on one of `ports` (each link counts once)."""
    wanted, count = set(ports), 0
    with open("/proc/net/tcp") as table:
        for line in table.readlines()[1:]:
            fields = line.split()
            local, state = fields[1], fields[3]
            if state == "01" and int(local.split(":")[1], 16) in wanted:
                count += 1
    return count


def measure(peers: int, lease_ms: int | None, settle_s: float, window_s: float) -> tuple[float, int]:
    """Cores the idle mesh used over the window, and its links."""
    ports = free_ports(peers)
    processes = []
    try:
        for port in ports:
            command = [sys.executable, "-m", "tools.bench_idle_mesh", "--peer", str(port), str(ports[0]),
                       str(lease_ms or 0)]
            processes.append(subprocess.Popen(command, stdin=subprocess.PIPE))
            time.sleep(PEER_START_GAP_S)
        time.sleep(settle_s)
        pids = [process.pid for process in processes]
        before, started = cpu_seconds(pids), time.monotonic()
        time.sleep(window_s)
        cores = (cpu_seconds(pids) - before) / (time.monotonic() - started)
        return cores, established_links(ports)
    finally:
        for process in processes:
            assert process.stdin is not None
            process.stdin.close()
        for process in processes:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--peers", type=int, default=50)
    parser.add_argument("--settle", type=float, default=20.0, help="seconds for the links to form")
    parser.add_argument("--window", type=float, default=30.0, help="seconds of idle CPU measured")
    parser.add_argument("--peer", nargs=3, type=int, metavar=("PORT", "SEED", "LEASE_MS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.peer:
        port, seed, lease_ms = args.peer
        run_peer(port, seed, lease_ms or None)
        return
    from tools.swarm_sim.drone import SIM_LINK_LEASE_MS

    print(f"{args.peers} idle peers on 127.0.0.1, CPU over {args.window:g} s once meshed ({args.settle:g} s):")
    default_cores, default_links = measure(args.peers, ZENOH_DEFAULT_LEASE, args.settle, args.window)
    print(f"  Zenoh's default lease (baseline)   {default_cores:.3f} cores, {default_links} links")
    sim_cores, sim_links = measure(args.peers, SIM_LINK_LEASE_MS, args.settle, args.window)
    print(f"  simulator's lease {SIM_LINK_LEASE_MS / 1000:g} s            {sim_cores:.3f} cores, {sim_links} links")
    print(f"  ratio default/simulator: {default_cores / max(sim_cores, 1e-9):.1f}x the CPU")


if __name__ == "__main__":
    main()
