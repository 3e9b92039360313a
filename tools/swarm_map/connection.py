"""The connection flags swarm-map shares with the agent, turned into a Zenoh config and an open session.

Defaults suit an operator's laptop and tests alike: client mode, multicast scouting off unless asked.
"""
from __future__ import annotations

import argparse
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import zenoh

from drone_agent.runtime.zenoh_config import ZenohSettings, build_config, parse_override
from protocol.auth import SwarmKeyError, load_swarm_key
from protocol.keys import check_id

KEY_FILE_VARIABLE = "SWARM_KEY_FILE"


class SwarmMapError(Exception):
    """Something the operator must fix or know (unreachable swarm, no agents, wrong key): one line."""


def add_connection_flags(parser: argparse.ArgumentParser) -> None:
    """The agent's connection flags: endpoints, mode, Zenoh config file and overrides, swarm, key."""
    group = parser.add_argument_group("connection")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="Zenoh endpoint to listen on (repeatable)")
    group.add_argument("--mode", choices=("client", "peer", "router"), default="client",
                       help="Zenoh mode (default: client)")
    group.add_argument("--multicast", action=argparse.BooleanOptionalAction, default=False,
                       help="multicast scouting (default: off)")
    group.add_argument("--zenoh-config", type=Path, help="a Zenoh JSON5 configuration file")
    group.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                       help="a Zenoh config override, VALUE in JSON5 (repeatable)")
    group.add_argument("--swarm", default="default", help="the swarm id (default: default)")
    group.add_argument("--key-file", default=os.environ.get(KEY_FILE_VARIABLE),
                       help=f"the swarm key, to verify what agents send (default: ${KEY_FILE_VARIABLE})")
    group.add_argument("--timeout", type=_seconds, default=2.0, help="seconds to wait for replies (default: 2)")


def _seconds(text: str) -> float:
    value = float(text)
    if not 0 < value <= 600:
        raise argparse.ArgumentTypeError(f"must be in (0, 600] seconds, got {text}")
    return value


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """ZenohSettings from the parsed flags; SwarmMapError on a malformed override."""
    try:
        overrides = tuple(parse_override(text) for text in args.cfg)
    except ValueError as error:
        raise SwarmMapError(str(error)) from None
    return ZenohSettings(mode=args.mode, listen=tuple(args.listen), connect=tuple(args.connect),
                         multicast_scouting=args.multicast, config_file=args.zenoh_config, overrides=overrides)


def swarm_from_args(args: argparse.Namespace) -> str:
    """The swarm id flag, validated."""
    try:
        return check_id(args.swarm, "swarm id")
    except ValueError as error:
        raise SwarmMapError(str(error)) from None


def key_from_args(args: argparse.Namespace) -> bytes:
    """The swarm key from --key-file (or $SWARM_KEY_FILE); SwarmMapError when missing or unusable."""
    if not args.key_file:
        raise SwarmMapError(f"no swarm key: give --key-file or set ${KEY_FILE_VARIABLE}")
    try:
        return load_swarm_key(args.key_file)
    except SwarmKeyError as error:
        raise SwarmMapError(str(error)) from None


@contextmanager
def open_session(settings: ZenohSettings) -> Iterator[zenoh.Session]:
    """An open Zenoh session, always closed; an unreachable swarm is a SwarmMapError naming the endpoints."""
    try:
        config = build_config(settings)
    except ValueError as error:
        raise SwarmMapError(str(error)) from None
    try:
        session = zenoh.open(config)
    except zenoh.ZError as error:
        where = ", ".join(settings.connect) or "nothing to connect to (give --connect or --multicast)"
        raise SwarmMapError(f"cannot reach the swarm ({where}): {_first_line(error)}") from None
    try:
        yield session
    finally:
        session.close()


def _first_line(error: Exception) -> str:
    text = str(error).strip()
    line = text.splitlines()[0] if text else type(error).__name__
    return line.split(" at /")[0][:200]
