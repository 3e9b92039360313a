"""systemd's notify protocol from the stdlib: READY, STATUS, WATCHDOG and STOPPING over $NOTIFY_SOCKET.

Outside systemd (no $NOTIFY_SOCKET) every call is a cheap no-op, so the agent calls it always.
A failed send is returned as False, never raised: the service manager going away must not kill us.
"""
from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Mapping
from types import TracebackType


def _socket_address(value: str) -> str | None:
    """The AF_UNIX address in $NOTIFY_SOCKET: a path, or '@name' for the abstract namespace."""
    if value.startswith("/"):
        return value
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]
    return None


def watchdog_period(environ: Mapping[str, str], pid: int) -> float | None:
    """Seconds between WATCHDOG=1 pings (half of $WATCHDOG_USEC), or None if no watchdog is asked.

    $WATCHDOG_PID, when set, must name this process: a child must not ping for its parent.
    """
    owner = environ.get("WATCHDOG_PID", "")
    if owner and owner != str(pid):
        return None
    usec = environ.get("WATCHDOG_USEC", "")
    if not usec.isdigit() or int(usec) == 0:
        return None
    return int(usec) / 2e6


class Notifier:
    """One datagram socket to the service manager; every method returns True if the datagram went."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.address = _socket_address(env.get("NOTIFY_SOCKET", ""))
        self.watchdog_period = watchdog_period(env, os.getpid()) if self.address else None
        self._socket: socket.socket | None = None
        if self.address is not None:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    @property
    def enabled(self) -> bool:
        """True when running under a service manager that listens for notifications."""
        return self._socket is not None

    def send(self, **fields: str) -> bool:
        """Send KEY=value lines in one datagram (newlines inside a value become spaces)."""
        if self._socket is None or self.address is None or not fields:
            return False
        lines = (f"{key}={' '.join(str(value).splitlines())}" for key, value in fields.items())
        try:
            self._socket.sendto("\n".join(lines).encode("utf-8", "replace"), self.address)
        except OSError:
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """Start-up is complete: systemd marks a Type=notify unit active only now."""
        return self.send(READY="1", **({"STATUS": status} if status else {}))

    def status(self, text: str) -> bool:
        """One line shown by ``systemctl status``."""
        return self.send(STATUS=text)

    def watchdog(self) -> bool:
        """Still alive: must come at least every WatchdogSec or systemd restarts the unit."""
        return self.send(WATCHDOG="1")

    def stopping(self, status: str | None = None) -> bool:
        """Shutdown has begun, so a slow stop is not mistaken for a hang."""
        return self.send(STOPPING="1", **({"STATUS": status} if status else {}))

    def close(self) -> None:
        """Close the socket; later calls are no-ops."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


async def keep_watchdog(notifier: Notifier, stop: asyncio.Event) -> int:
    """Ping WATCHDOG=1 every period until ``stop`` is set; returns the number of pings sent.

    Runs on the event loop, so a blocked loop stops the pings and systemd restarts the agent.
    """
    pings = 0
    if notifier.watchdog_period is None:
        return pings
    while not stop.is_set():
        pings += notifier.watchdog()
        try:
            await asyncio.wait_for(stop.wait(), timeout=notifier.watchdog_period)
        except TimeoutError:
            continue
    return pings
