"""The simulated radio network for the "routers" layout: two cells joined by a link the simulator can cut.

Each cell is a Zenoh router (a Python session in router mode: no zenohd is needed); the drones of a
cell are its clients. Cell 0's router reaches cell 1's through a TCP relay on 127.0.0.1, so a
partition is the relay refusing and dropping connections, and healing is the relay accepting again
(Zenoh retries the link by itself). In the default "mesh" layout none of this runs.
"""
from __future__ import annotations

import socket
import threading
from contextlib import ExitStack
from dataclasses import dataclass, field

import zenoh

from drone_agent.runtime.zenoh_config import config_from_inserts

RELAY_CHUNK = 65536


@dataclass
class CutRelay:
    """A TCP relay from a local port to a target port that can be cut (refuse + drop) and healed."""

    listen_port: int
    target_port: int
    connected: bool = True
    _server: socket.socket | None = None
    _pipes: list[socket.socket] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> None:
        server = socket.create_server(("127.0.0.1", self.listen_port))
        server.settimeout(0.2)
        self._server = server
        threading.Thread(target=self._accept, name="relay", daemon=True).start()

    def cut(self) -> None:
        """The halves can no longer hear each other: drop every open connection, refuse new ones."""
        with self._lock:
            self.connected = False
            pipes, self._pipes = self._pipes, []
        for pipe in pipes:
            _close(pipe)

    def heal(self) -> None:
        self.connected = True

    def stop(self) -> None:
        self._stop.set()
        self.cut()
        if self._server is not None:
            self._server.close()

    def _accept(self) -> None:
        assert self._server is not None
        while not self._stop.is_set():
            try:
                client, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if not self.connected:
                _close(client)
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=2.0)
            except OSError:
                _close(client)
                continue
            with self._lock:
                self._pipes += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=_pump, args=(a, b), daemon=True).start()


def _pump(source: socket.socket, sink: socket.socket) -> None:
    try:
        while chunk := source.recv(RELAY_CHUNK):
            sink.sendall(chunk)
    except OSError:
        pass
    finally:
        _close(source)
        _close(sink)


def _close(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    sock.close()


class TwoCells:
    """Two routers, cell 1 reached from cell 0 through a CutRelay."""

    def __init__(self, router_ports: tuple[int, int], relay_port: int) -> None:
        self.router_ports = router_ports
        self.relay = CutRelay(relay_port, router_ports[1])
        self._stack = ExitStack()

    def __enter__(self) -> TwoCells:
        self.relay.start()
        self._stack.callback(self.relay.stop)
        first, second = self.router_ports
        for port, connect in ((second, []), (first, [f"tcp/127.0.0.1:{self.relay.listen_port}"])):
            inserts = [("mode", '"router"'), ("listen/endpoints", f'["tcp/127.0.0.1:{port}"]'),
                       ("connect/endpoints", str(connect).replace("'", '"')),
                       ("scouting/multicast/enabled", "false"),
                       # gossip would tell each router the other's real port and bypass the relay
                       ("scouting/gossip/enabled", "false")]
            self._stack.enter_context(zenoh.open(config_from_inserts(inserts)))
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stack.close()
