"""Builds a `zenoh.Config` from plain settings: mode, endpoints, multicast scouting, a file, overrides.

The one place that knows Zenoh's config paths (zenoh-python examples keep such a shared module too).
A bad setting raises ValueError naming the setting, at start-up, before any session is opened.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from drone_agent.runtime.zenoh_inserts import json5_inserts

Mode = Literal["peer", "client", "router"]


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """What a user sets: empty endpoint lists leave Zenoh's default; overrides are applied last."""

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = True
    config_file: Path | None = None
    overrides: tuple[tuple[str, str], ...] = field(default=())

    def json5_inserts(self) -> list[tuple[str, str]]:
        """(config path, JSON5 value) pairs in the order they are applied."""
        return json5_inserts(self.mode, self.listen, self.connect, self.multicast_scouting, self.overrides,
                             lean_transport=self.config_file is None)


def parse_override(text: str) -> tuple[str, str]:
    """`KEY:VALUE` as zenoh's tools take it (`--cfg transport/link/tx/lease:5000`); VALUE is JSON5."""
    key, sep, value = text.partition(":")
    if not sep or not key.strip("/ ") or not value.strip():
        raise ValueError(f"bad Zenoh override {text!r}: expected KEY:VALUE, e.g. scouting/multicast/enabled:false")
    return key.strip(), value.strip()


def config_from_inserts(inserts: Iterable[tuple[str, str]], config_file: Path | None = None) -> zenoh.Config:
    """Start from the JSON5 file (if any), then apply each (path, JSON5 value) with `insert_json5`."""
    if config_file is None:
        config = zenoh.Config()
    else:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except zenoh.ZError as error:
            raise ValueError(f"zenoh config file {str(config_file)!r}: {_first_line(error)}") from None
    for key, value in inserts:
        try:
            config.insert_json5(key, value)
        except zenoh.ZError as error:
            raise ValueError(f"zenoh setting {key!r} = {value[:80]!r}: {_first_line(error)}") from None
    return config


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """The session configuration for `settings`."""
    return config_from_inserts(settings.json5_inserts(), settings.config_file)


def loopback_settings(listen_port: int, connect_ports: Iterable[int] = (), mode: Mode = "peer") -> ZenohSettings:
    """Settings for tests and the simulator: tcp/127.0.0.1 only, multicast scouting off."""
    return ZenohSettings(
        mode=mode,
        listen=(f"tcp/127.0.0.1:{listen_port}",),
        connect=tuple(f"tcp/127.0.0.1:{port}" for port in connect_ports),
        multicast_scouting=False,
    )


def _first_line(error: Exception) -> str:
    text = str(error).strip()
    return text.splitlines()[0][:200] if text else type(error).__name__
