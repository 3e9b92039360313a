"""The notify protocol against real AF_UNIX datagram sockets, path and abstract namespace."""
from __future__ import annotations

import asyncio
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from drone_agent.runtime.sdnotify import Notifier, keep_watchdog, watchdog_period


@pytest.fixture()
def listener(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A bound datagram socket standing in for systemd, and its $NOTIFY_SOCKET value."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify"
    sock.bind(str(path))
    sock.settimeout(5)
    try:
        yield sock, str(path)
    finally:
        sock.close()


def receive(sock: socket.socket) -> dict[str, str]:
    return dict(line.split("=", 1) for line in sock.recv(4096).decode().split("\n"))


def test_ready_status_watchdog_stopping_arrive(listener: tuple[socket.socket, str]) -> None:
    sock, address = listener
    with Notifier({"NOTIFY_SOCKET": address}) as notifier:
        assert notifier.enabled
        assert notifier.ready("mapping, 3 peers")
        assert receive(sock) == {"READY": "1", "STATUS": "mapping, 3 peers"}
        assert notifier.status("camera lost\nretrying")
        assert receive(sock) == {"STATUS": "camera lost retrying"}
        assert notifier.watchdog()
        assert receive(sock) == {"WATCHDOG": "1"}
        assert notifier.stopping()
        assert receive(sock) == {"STOPPING": "1"}


def test_abstract_namespace_socket() -> None:
    name = f"drone-agent-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(5)
        with Notifier({"NOTIFY_SOCKET": "@" + name}) as notifier:
            assert notifier.ready()
            assert receive(sock) == {"READY": "1"}


@pytest.mark.parametrize("value", ["", "relative/path", "@", "vsock:2:1234"])
def test_no_usable_socket_is_a_no_op(value: str) -> None:
    with Notifier({"NOTIFY_SOCKET": value, "WATCHDOG_USEC": "1000000"}) as notifier:
        assert not notifier.enabled
        assert notifier.ready() is False and notifier.watchdog() is False
        assert notifier.watchdog_period is None


def test_manager_gone_returns_false(tmp_path: Path) -> None:
    with Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")}) as notifier:
        assert notifier.enabled
        assert notifier.ready() is False


def test_watchdog_period_rules() -> None:
    pid = os.getpid()
    assert watchdog_period({"WATCHDOG_USEC": "30000000"}, pid) == 15.0
    assert watchdog_period({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": str(pid)}, pid) == 15.0
    assert watchdog_period({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": "1"}, pid) is None
    for bad in ("", "0", "-5", "soon", "1e6"):
        assert watchdog_period({"WATCHDOG_USEC": bad}, pid) is None


def test_keep_watchdog_pings_until_stopped(listener: tuple[socket.socket, str]) -> None:
    sock, address = listener
    sock.setblocking(False)

    async def scenario(notifier: Notifier) -> tuple[int, int]:
        stop = asyncio.Event()
        task = asyncio.create_task(keep_watchdog(notifier, stop))
        received = 0
        for _ in range(200):  # bounded: 200 x 10 ms at most
            await asyncio.sleep(0.01)
            try:
                while sock.recv(64) == b"WATCHDOG=1":
                    received += 1
            except BlockingIOError:
                pass
            if received >= 3:
                break
        stop.set()
        return await task, received

    env = {"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "20000"}
    with Notifier(env) as notifier:
        sent, received = asyncio.run(scenario(notifier))
    assert received >= 3
    assert sent >= received


def test_keep_watchdog_returns_at_once_without_watchdog(listener: tuple[socket.socket, str]) -> None:
    _, address = listener
    with Notifier({"NOTIFY_SOCKET": address}) as notifier:
        assert asyncio.run(keep_watchdog(notifier, asyncio.Event())) == 0
