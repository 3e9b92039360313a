"""Asks a live swarm what it holds: who is alive, their statuses, maps and landmark images, all verified.

Every reply goes through the protocol codec with the swarm key; a reply that fails is counted by
reason and left out. When every reply fails the MAC check, the key is wrong: one clear error.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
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
        try:
            replies = list(self.session.liveliness().get(kind_wildcard(self.swarm, KeyKind.ALIVE),
                                                         timeout=self.timeout))
        except zenoh.ZError as error:
            raise SwarmMapError(f"liveliness query failed: {str(error).splitlines()[0][:160]}") from None
        for reply in replies:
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
        for key, payload in self._replies(selector):
            try:
                message = codec.decode(payload, self.key, swarm=self.swarm, keyexpr=key)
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

    def _replies(self, selector: str) -> Iterator[tuple[str, bytes]]:
        """(key, payload) of the first MAX_REPLIES good replies; a failed query is a SwarmMapError."""
        try:
            replies = self.session.get(selector, target=zenoh.QueryTarget.ALL,
                                       consolidation=zenoh.ConsolidationMode.NONE, timeout=self.timeout)
            for count, reply in enumerate(replies):
                if reply.ok is not None and count < MAX_REPLIES:
                    yield str(reply.ok.key_expr), reply.ok.payload.to_bytes()
        except zenoh.ZError as error:
            raise SwarmMapError(f"query {selector} failed: {str(error).splitlines()[0][:160]}") from None
