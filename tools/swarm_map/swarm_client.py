"""Asks a live swarm what it holds: who is alive, their statuses, maps and landmark images, all verified.

Every reply goes through the protocol codec with the swarm key; a reply that fails is counted by
reason and left out. When every reply fails the MAC check, the key is wrong: one clear error.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import TypeVar

import zenoh

from protocol import codec, models
from protocol.errors import ProtocolError, Reason
from protocol.keys import KeyKind, image_key, kind_wildcard, map_key, parse_key
from tools.swarm_map.connection import SwarmMapError

MAX_REPLIES = 4096
M = TypeVar("M", bound=models.Frozen)


@dataclass
class SwarmClient:
    """Queries one swarm over an open session; `rejected` counts replies dropped, by reason."""

    session: zenoh.Session
    swarm: str
    key: bytes
    timeout: float = 2.0
    rejected: Counter[str] = field(default_factory=Counter)

    def alive_agents(self) -> list[str]:
        """The agents whose liveliness token is up, sorted; foreign or malformed tokens are skipped."""
        agents = set()
        for reply in self.session.liveliness().get(kind_wildcard(self.swarm, KeyKind.ALIVE), timeout=self.timeout):
            if reply.ok is None:
                continue
            try:
                parsed = parse_key(str(reply.ok.key_expr))
            except ProtocolError:
                self.rejected["bad_key"] += 1
                continue
            if parsed.kind is KeyKind.ALIVE and parsed.swarm == self.swarm:
                agents.add(parsed.agent)
        return sorted(agents)

    def statuses(self) -> dict[str, models.Status]:
        """Every agent's status that verifies, by agent id."""
        return {s.agent: s for s in self._query(kind_wildcard(self.swarm, KeyKind.STATUS), models.Status)}

    def map_of(self, agent: str) -> models.GlobalMap | None:
        """`agent`'s global-map snapshot, or None if it has none yet (or sent nothing valid)."""
        maps = self._query(map_key(self.swarm, agent), models.GlobalMap)
        return maps[0] if maps else None

    def image(self, origin: str, seq: int) -> models.LandmarkImage | None:
        """The JPEG of one landmark, from its origin's queryable; None when nobody serves it."""
        images = self._query(image_key(self.swarm, origin, seq), models.LandmarkImage)
        return images[0] if images else None

    def _query(self, selector: str, wanted: type[M]) -> list[M]:
        """Verified messages of type `wanted` answering `selector`; SwarmMapError if all fail the MAC."""
        good: list[M] = []
        bad_mac = 0
        replies = self.session.get(selector, target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE, timeout=self.timeout)
        for count, reply in enumerate(replies):
            if reply.ok is None or count >= MAX_REPLIES:
                continue
            try:
                message = codec.decode(reply.ok.payload.to_bytes(), self.key, swarm=self.swarm,
                                       keyexpr=str(reply.ok.key_expr))
            except ProtocolError as error:
                self.rejected[error.reason.value] += 1
                bad_mac += error.reason is Reason.BAD_MAC
                continue
            if isinstance(message, wanted):
                good.append(message)
            else:
                self.rejected["unexpected_kind"] += 1
        if bad_mac and not good:
            raise SwarmMapError(f"{bad_mac} repl{'y' if bad_mac == 1 else 'ies'} from swarm {self.swarm!r} fail "
                                f"the MAC check: wrong --key-file for this swarm?")
        return good
