"""Gossip: a pure anti-entropy core (who holds which landmark, what to send) and its Trickle timer."""
from drone_agent.gossip.actions import Action, Fetch, Publish, SendDigest
from drone_agent.gossip.core import GossipConfig, GossipCore
from drone_agent.gossip.trickle import TrickleParams, TrickleTimer

__all__ = [
    "Action",
    "Fetch",
    "GossipConfig",
    "GossipCore",
    "Publish",
    "SendDigest",
    "TrickleParams",
    "TrickleTimer",
]
