"""`python -m drone_agent` as an operator and systemd meet it: --print-config, bad values exit 2 naming
the field, a world-readable key refuses to start, and the notify protocol over a real AF_UNIX socket
(READY, WATCHDOG, STOPPING on SIGTERM, exit 0)."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from agent_harness import (
    BOUND_S,
    PROJECT_ROOT,
    AgentProcess,
    Operator,
    free_port,
    held_blobs,
    record_fleet,
    running,
    wait_for,
    write_config,
    write_key,
)

from drone_agent.runtime.config import GossipSection


@pytest.fixture(scope="session")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return record_fleet(tmp_path_factory.getbasetemp() / "fleet")


def drone_agent(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run the CLI to completion (bounded) with a clean DRONE_AGENT__ environment plus `env`."""
    base = {k: v for k, v in os.environ.items() if not k.startswith(("DRONE_AGENT__", "NOTIFY_SOCKET"))}
    return subprocess.run([sys.executable, "-m", "drone_agent", *args], cwd=PROJECT_ROOT, env={**base, **(env or {})},
                          capture_output=True, check=False, text=True, timeout=2 * BOUND_S)


def minimal_config(tmp_path: Path, **camera: object) -> Path:
    key_file = tmp_path / "swarm.key"
    if not key_file.exists():
        write_key(key_file)
    return write_config(tmp_path / "agent.toml", {
        "agent": {"id": "d042", "swarm": "cli", "key_file": str(key_file), "state_dir": str(tmp_path / "state")},
        "camera": {"source": str(tmp_path / "frames"), "fps": 12.5, **camera},
        "zenoh": {"listen": ["tcp/127.0.0.1:7999"], "multicast_scouting": False},
    })


def test_print_config_shows_file_environment_and_flags_layered(tmp_path: Path) -> None:
    config = minimal_config(tmp_path)
    result = drone_agent("--config", str(config), "--print-config", "--agent-id", "d007",
                         "--set", "mapping.min_inliers=9", env={"DRONE_AGENT__CAMERA__FPS": "15"})
    assert result.returncode == 0, result.stderr
    effective = tomllib.loads(result.stdout)  # the printed config is valid TOML, loadable again
    assert effective["agent"]["id"] == "d007"  # flag beats file
    assert effective["camera"]["fps"] == 15.0  # environment beats file
    assert effective["mapping"]["min_inliers"] == 9
    assert effective["camera"]["source"] == str(tmp_path / "frames")
    assert effective["zenoh"]["multicast_scouting"] is False
    assert effective["gossip"] == GossipSection().model_dump()  # defaults are shown too
    as_json = drone_agent("--config", str(config), "--print-config", "json")
    assert as_json.returncode == 0 and json.loads(as_json.stdout)["agent"]["id"] == "d042"
    assert not (tmp_path / "state").exists()  # printing starts nothing


@pytest.mark.parametrize(
    ("args", "env", "named"),
    [
        (("--set", "camera.fps=-3"), {}, "camera.fps"),
        ((), {"DRONE_AGENT__MAPPING__MATCH_THRESHOLD": "1.5"}, "mapping.match_threshold"),
        ((), {"DRONE_AGENT__CAMERA__FSP": "10"}, "DRONE_AGENT__CAMERA__FSP"),
        (("--agent-id", "Bad Id!"), {}, "agent.id"),
        (("--set", "zenoh.connect=udp-but-no-slash"), {}, "zenoh.connect"),
    ],
)
def test_a_bad_value_exits_2_naming_the_field(tmp_path: Path, args: tuple[str, ...], env: dict[str, str],
                                              named: str) -> None:
    result = drone_agent("--config", str(minimal_config(tmp_path)), *args, env=env)
    assert result.returncode == 2
    assert "invalid configuration" in result.stderr
    assert named in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "state").exists()


def test_a_bad_value_in_the_file_names_the_file(tmp_path: Path) -> None:
    config = minimal_config(tmp_path, jpeg_quality=500)
    result = drone_agent("--config", str(config))
    assert result.returncode == 2
    assert "camera.jpeg_quality" in result.stderr and str(config) in result.stderr, result.stderr


def test_a_world_readable_key_file_refuses_to_start_with_one_clear_line(tmp_path: Path) -> None:
    config = minimal_config(tmp_path)
    (tmp_path / "swarm.key").chmod(0o644)
    result = drone_agent("--config", str(config))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("drone-agent: cannot start: swarm key file")
    assert "chmod 600" in lines[0]
    assert not (tmp_path / "state").exists()  # refused before touching state or the network


def test_sd_notify_ready_watchdog_and_stopping_over_a_real_socket(fleet: dict[str, Path], tmp_path: Path) -> None:
    key = write_key(tmp_path / "swarm.key")
    notify_path = tmp_path / "notify.sock"
    manager = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    manager.bind(str(notify_path))
    manager.settimeout(BOUND_S)
    agent = AgentProcess("d000", tmp_path / "d000", tmp_path / "swarm.key", free_port(), [],
                         camera=str(fleet["d000"] / "frames"), mavlink=str(fleet["d000"] / "flight.tlog"),
                         env={"NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "400000"})
    received: list[str] = []

    def next_datagram() -> str:
        received.append(manager.recv(4096).decode())
        return received[-1]

    try:
        with running([agent]):
            agent.start()
            ready = next_datagram()
            assert "READY=1" in ready.splitlines()
            assert "STATUS=agent d000 in swarm itest" in ready.splitlines()
            pings = [next_datagram() for _ in range(3)]  # every 0.2 s: half of WATCHDOG_USEC
            assert all(ping == "WATCHDOG=1" for ping in pings), pings
            with Operator(agent.port, key) as operator:
                done = wait_for(lambda: agent.replayed and operator.statuses().get("d000"), BOUND_S)
                assert done, "replay did not finish"
            second = drone_agent("--config", str(agent.home / "agent.toml"))  # same state dir, same time
            assert second.returncode == 2 and "already in use" in second.stderr, second.stderr
            assert agent.terminate() == 0, agent.log_text()[-2000:]
            while not any(line == "STOPPING=1" for line in received[-1].splitlines()):
                next_datagram()  # bounded by the socket timeout
    finally:
        manager.close()
    assert "STATUS=agent d000 stopping" in received[-1].splitlines()
    own = [key for key in held_blobs(agent.state_dir) if key[0] == "d000"]
    assert len(own) == done.own_landmarks > 0  # type: ignore[union-attr]


def test_exit_after_replay_stops_by_itself_with_exit_0_and_everything_committed(
    fleet: dict[str, Path], tmp_path: Path
) -> None:
    write_key(tmp_path / "swarm.key")
    agent = AgentProcess("d001", tmp_path / "d001", tmp_path / "swarm.key", free_port(), [],
                         camera=str(fleet["d001"] / "frames"), mavlink=str(fleet["d001"] / "flight.tlog"))
    with running([agent]):
        agent.start("--exit-after-replay")
        assert agent.process is not None
        assert agent.process.wait(timeout=2 * BOUND_S) == 0, agent.log_text()[-2000:]
    stopped = [line for line in agent.log_text().splitlines() if "agent stopped id=d001" in line]
    assert len(stopped) == 1
    own = len(held_blobs(agent.state_dir))
    assert own > 0 and f"own={own} " in stopped[0]


def test_a_busy_listen_endpoint_refuses_to_start_with_one_clear_line(tmp_path: Path) -> None:
    config = minimal_config(tmp_path)
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        port = squatter.getsockname()[1]
        result = drone_agent("--config", str(config), "--listen", f"tcp/127.0.0.1:{port}")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert lines[0].startswith("drone-agent: cannot start: Zenoh")
    assert f"127.0.0.1:{port}" in lines[0] and "Address already in use" in lines[0]
