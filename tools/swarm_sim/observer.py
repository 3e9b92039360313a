"""The simulator's eyes: it reads the agents' status and maps through Zenoh, like any operator would.

It is a client session (one per radio cell in the "routers" layout), never a peer in the mesh, and it
only queries: the swarm converges without it.
"""
from __future__ import annotations

import time
from contextlib import ExitStack
from typing import TypeVar

import zenoh

from drone_agent.runtime.zenoh_config import config_from_inserts
from protocol import codec, models
from protocol.errors import ProtocolError
from protocol.keys import KeyKind, kind_wildcard

M = TypeVar("M", models.Status, models.GlobalMap)
CONNECT_WAIT_S = 60.0


def open_client(endpoints: list[str], wait_s: float = CONNECT_WAIT_S) -> zenoh.Session:
    """A client session to the first reachable endpoint, retried while the drones are still starting."""
    inserts = [("mode", '"client"'), ("connect/endpoints", str(endpoints).replace("'", '"')),
               ("scouting/multicast/enabled", "false")]
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return zenoh.open(config_from_inserts(inserts))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


class Observer:
    """Queries status/* and map/* of a swarm; what does not verify is ignored."""

    def __init__(self, connect_groups: list[list[str]], swarm: str, key: bytes) -> None:
        self.swarm, self.key = swarm, key
        self._stack = ExitStack()
        self._sessions: list[zenoh.Session] = []
        self._groups = connect_groups

    def __enter__(self) -> Observer:
        for endpoints in self._groups:
            self._sessions.append(self._stack.enter_context(open_client(endpoints)))
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stack.close()

    def statuses(self, timeout: float = 2.0) -> dict[str, models.Status]:
        return self._query(KeyKind.STATUS, models.Status, timeout)

    def maps(self, timeout: float = 5.0) -> dict[str, models.GlobalMap]:
        return self._query(KeyKind.MAP, models.GlobalMap, timeout)

    def _query(self, kind: KeyKind, model: type[M], timeout: float) -> dict[str, M]:
        found: dict[str, M] = {}
        for session in self._sessions:
            replies = session.get(kind_wildcard(self.swarm, kind), timeout=timeout,
                                  target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)
            for reply in replies:
                sample = reply.ok
                if sample is None:
                    continue
                try:
                    message = codec.decode(sample.payload.to_bytes(), self.key, swarm=self.swarm,
                                           keyexpr=str(sample.key_expr))
                except ProtocolError:
                    continue
                if isinstance(message, model):
                    found[message.agent] = message
        return found
