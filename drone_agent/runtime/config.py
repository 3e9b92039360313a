"""The agent's configuration: one TOML file, then DRONE_AGENT__SECTION__FIELD variables, then flags.

Strict, frozen pydantic sections with ``extra="forbid"``: a typo or a bad value stops the agent at
start with one line per error naming the dotted field, the reason and where the value came from.
Only pydantic and the stdlib: the Zenoh settings are handed out as JSON5 inserts, not a zenoh.Config.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    JsonValue,
    PlainValidator,
    Strict,
    ValidationError,
    model_validator,
)

from drone_agent.runtime.zenoh_inserts import json5_inserts
from protocol.keys import check_id

ENV_PREFIX = "DRONE_AGENT__"
MAX_CONFIG_BYTES = 1 << 20


class ConfigError(Exception):
    """The effective configuration is invalid; ``lines`` holds one readable line per problem."""

    def __init__(self, lines: Sequence[str]) -> None:
        self.lines = list(lines)
        super().__init__("\n".join(self.lines))


def _id(value: str) -> str:
    return check_id(value, "id")


def _camera_source(value: object) -> int | str:
    """A device index (int >= 0) or a non-empty device path, file, folder or stream URL."""
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 0:
            raise ValueError("a device index must be >= 0")
        return value
    if isinstance(value, str) and value.strip():
        return value
    raise ValueError("expected a device index, a /dev/videoN path, a file, a folder or a URL")


_ENDPOINT = re.compile(r"[a-z][a-z0-9+-]*/\S{1,250}")


def _endpoint(value: str) -> str:
    if not _ENDPOINT.fullmatch(value):
        raise ValueError("expected a Zenoh endpoint <protocol>/<address>, e.g. tcp/127.0.0.1:7447")
    return value


def _upper(value: object) -> object:
    return value.upper() if isinstance(value, str) else value


def _toml_representable(value: dict[str, JsonValue]) -> dict[str, JsonValue]:
    """Zenoh overrides: keys are config paths, values anything TOML and JSON5 both can say."""

    def check(item: JsonValue, where: str) -> None:
        if item is None:
            raise ValueError(f"{where}: null cannot be written in TOML; leave the key out")
        if isinstance(item, float) and not math.isfinite(item):
            raise ValueError(f"{where}: numbers must be finite")
        if isinstance(item, list):
            for index, element in enumerate(item):
                check(element, f"{where}[{index}]")
        if isinstance(item, dict):
            for key, element in item.items():
                check(element, f"{where}.{key}")

    for key, item in value.items():
        if not key.strip("/") or key != key.strip():
            raise ValueError(f"bad Zenoh config path {key!r}: expected e.g. 'transport/link/tx/lease'")
        check(item, key)
    return value


Id = Annotated[str, AfterValidator(_id)]
LoosePath = Annotated[Path, Strict(False)]
CameraSource = Annotated[int | str, PlainValidator(_camera_source)]
Endpoint = Annotated[str, AfterValidator(_endpoint)]
Seconds = Annotated[float, Field(gt=0, le=86400)]
Unit = Annotated[float, Field(gt=0, le=1)]


class _Section(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)


class AgentSection(_Section):
    """Who this drone is, which swarm it talks to, its swarm key and where it keeps state."""

    id: Id
    swarm: Id = "default"
    key_file: LoosePath
    state_dir: LoosePath = Path("/var/lib/drone-agent")


class Intrinsics(_Section):
    """Pinhole intrinsics in pixels of the frame actually processed."""

    fx: Annotated[float, Field(gt=0)]
    fy: Annotated[float, Field(gt=0)]
    cx: Annotated[float, Field(ge=0)]
    cy: Annotated[float, Field(ge=0)]


class CameraSection(_Section):
    """The nadir camera: a source string, its rate and size, intrinsics, and the JPEG kept per landmark."""

    source: CameraSource = 0
    fps: Annotated[float, Field(gt=0, le=240)] = 10.0
    width: Annotated[int, Field(ge=16, le=16384)] | None = None
    height: Annotated[int, Field(ge=16, le=16384)] | None = None
    intrinsics: Intrinsics | None = None
    hfov_deg: Annotated[float, Field(gt=1, lt=179)] = 90.0
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 85
    realtime: bool = False  # a recorded source (file, folder) at recorded speed instead of flat out

    @model_validator(mode="after")
    def _principal_point_inside(self) -> CameraSection:
        if self.intrinsics is not None:
            for name, size in (("cx", self.width), ("cy", self.height)):
                if size is not None and getattr(self.intrinsics, name) >= size:
                    raise ValueError(f"intrinsics.{name} must lie inside the frame (< {size})")
        return self


class MavlinkSection(_Section):
    """The autopilot link: any pymavlink connection string, and which pose estimator to use."""

    connection: Annotated[str, Field(min_length=1)] = "udpin:0.0.0.0:14550"
    estimator: Literal["autopilot", "imu"] = "autopilot"
    silence_timeout_s: Seconds = 3.0
    realtime: bool = False  # a .tlog at recorded speed instead of flat out


class PerceptionSection(_Section):
    """RDE landmark detection (paper III.A) and the duplicate filter."""

    grid: Annotated[int, Field(ge=1, le=16)] = 7
    sub_grid: Annotated[int, Field(ge=1, le=16)] = 3
    k_sigma: Annotated[float, Field(gt=0, le=10)] = 1.0
    warmup_frames: Annotated[int, Field(ge=2, le=100000)] = 10
    duplicate_threshold: Unit = 0.99
    duplicate_radius_m: Annotated[float, Field(gt=0, le=10000)] | None = None  # None: look-only (paper)


class MappingSection(_Section):
    """Pairwise alignment (paper III.B.3, made robust) and the global map rebuilds."""

    match_threshold: Unit = 0.6
    min_inliers: Annotated[int, Field(ge=2, le=10000)] = 4
    model: Literal["4dof", "6dof"] = "4dof"
    ransac_iterations: Annotated[int, Field(ge=1, le=1000000)] = 500
    fusion_radius_m: Annotated[float, Field(gt=0, le=10000)] = 2.0
    rebuild_interval_s: Seconds = 2.0
    build_share: Annotated[float, Field(gt=0, le=1)] = 0.25  # most of the time map rebuilds may take

    @model_validator(mode="after")
    def _enough_inliers_for_model(self) -> MappingSection:
        if self.model == "6dof" and self.min_inliers < 3:
            raise ValueError("min_inliers must be >= 3 for the 6dof model (a minimal sample is 3)")
        return self


class GossipSection(_Section):
    """Anti-entropy pacing: digests between min and max interval, and catch-up fetch timeout."""

    digest_min_interval_s: Seconds = 4.0
    digest_max_interval_s: Seconds = 64.0
    # A catch-up query waits this long for its peer's answer, then the rest is asked of another peer.
    # On a crowded laptop a peer's loop may take seconds to answer: with 2 s queries, 50 agents served
    # 541k catch-up records (320 MB), most of them after their query had ended, to end up holding 315k.
    fetch_timeout_s: Seconds = 15.0

    @model_validator(mode="after")
    def _ordered_intervals(self) -> GossipSection:
        if self.digest_max_interval_s < self.digest_min_interval_s:
            raise ValueError("digest_max_interval_s must be >= digest_min_interval_s")
        return self


class ZenohSection(_Section):
    """The Zenoh session: mode, endpoints, scouting, an optional JSON5 file and inline overrides."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[Endpoint] = Field(default_factory=list)
    connect: list[Endpoint] = Field(default_factory=list)
    multicast_scouting: bool = True
    config_file: LoosePath | None = None
    overrides: Annotated[dict[str, JsonValue], AfterValidator(_toml_representable)] = Field(
        default_factory=dict
    )

    def json5_inserts(self) -> list[tuple[str, str]]:
        """(path, JSON5 value) pairs to apply in order with ``zenoh.Config.insert_json5``.

        Start from ``zenoh.Config.from_file(config_file)`` when a file is set, else ``zenoh.Config()``
        with a drone radio's transport (``LEAN_TRANSPORT``); empty endpoint lists leave Zenoh's own
        choice alone; inline overrides come last and win.
        """
        return json5_inserts(self.mode, self.listen, self.connect, self.multicast_scouting,
                             ((key, json.dumps(value)) for key, value in self.overrides.items()),
                             lean_transport=self.config_file is None)


class LoggingSection(_Section):
    """Log verbosity (names are case-insensitive)."""

    level: Annotated[
        Literal["DEBUG", "INFO", "WARNING", "ERROR"], BeforeValidator(_upper)
    ] = "INFO"


class AgentConfig(_Section):
    """The whole effective configuration of one drone agent."""

    agent: AgentSection
    camera: CameraSection = Field(default_factory=CameraSection)
    mavlink: MavlinkSection = Field(default_factory=MavlinkSection)
    perception: PerceptionSection = Field(default_factory=PerceptionSection)
    mapping: MappingSection = Field(default_factory=MappingSection)
    gossip: GossipSection = Field(default_factory=GossipSection)
    zenoh: ZenohSection = Field(default_factory=ZenohSection)
    logging: LoggingSection = Field(default_factory=LoggingSection)


# -- loading ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Override:
    value: object
    source: str


def _field_annotation(dotted: str) -> object:
    """The type annotation of setting ``dotted`` (e.g. 'camera.fps'); KeyError if there is none."""
    model: type[BaseModel] = AgentConfig
    parts = dotted.split(".")
    for index, part in enumerate(parts):
        field = model.model_fields[part]
        inner = _strip_optional(field.annotation)
        if index == len(parts) - 1:
            return field.annotation
        if not (isinstance(inner, type) and issubclass(inner, BaseModel)):
            raise KeyError(dotted)
        model = inner
    raise KeyError(dotted)


def _union_args(annotation: object) -> tuple[object, ...]:
    if typing.get_origin(annotation) is Annotated:
        annotation = typing.get_args(annotation)[0]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return typing.get_args(annotation)
    return (annotation,)


def _strip_optional(annotation: object) -> object:
    """``X | None`` -> X, with Annotated metadata dropped; other unions are returned as they are."""
    args = [arg for arg in _union_args(annotation) if arg is not type(None)]
    if len(args) == 1:
        return typing.get_args(args[0])[0] if typing.get_origin(args[0]) is Annotated else args[0]
    return annotation


def _parse_literal(raw: str) -> object:
    """A TOML value, else a JSON value, else the raw string."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    try:
        return json.loads(raw)
    except ValueError:
        return raw


_BOOL_WORDS = {"true": True, "1": True, "yes": True, "on": True,
               "false": False, "0": False, "no": False, "off": False}


def coerce_text(dotted: str, raw: str) -> object:
    """Turn the text of an environment variable or flag into a value for setting ``dotted``.

    Strings and paths stay verbatim (an agent id '123' stays a string); an empty text unsets an
    optional setting; numbers, booleans, lists and tables are read as TOML or JSON literals; a list
    may also be comma-separated; a camera source of digits is a device index.
    """
    annotation = _field_annotation(dotted)
    inner = _strip_optional(annotation)
    if raw == "" and type(None) in _union_args(annotation):
        return None
    if inner in (str, Path) or typing.get_origin(inner) is Literal:
        return raw
    if inner is bool:
        return _BOOL_WORDS.get(raw.strip().lower(), raw)
    if set(_union_args(inner)) == {int, str}:
        return int(raw) if re.fullmatch(r"-?[0-9]+", raw) else raw
    value = _parse_literal(raw)
    if typing.get_origin(inner) is list and not isinstance(value, list):
        return [item.strip() for item in raw.split(",") if item.strip()]
    return value


def _env_overrides(environ: Mapping[str, str]) -> dict[str, _Override]:
    """Settings given as DRONE_AGENT__SECTION__FIELD (sub-tables nest with further '__')."""
    found: dict[str, _Override] = {}
    problems = []
    for name in sorted(environ):
        if not name.startswith(ENV_PREFIX):
            continue
        dotted = name[len(ENV_PREFIX):].lower().replace("__", ".")
        try:
            found[dotted] = _Override(coerce_text(dotted, environ[name]), name)
        except KeyError:
            problems.append(f"{name}: no such setting {dotted!r}")
    if problems:
        raise ConfigError(problems)
    return found


def read_config_file(path: Path) -> dict[str, Any]:
    """The TOML table in ``path``; ConfigError naming the file for anything unreadable."""
    try:
        with open(path, "rb") as file:
            data = file.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError([f"config file {path}: cannot read: {exc.strerror}"]) from exc
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError([f"config file {path}: larger than {MAX_CONFIG_BYTES} bytes"])
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError([f"config file {path}: not UTF-8 ({exc.reason} at byte {exc.start})"]) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"config file {path}: invalid TOML: {exc}"]) from exc


def _set_dotted(tree: dict[str, Any], dotted: str, value: object) -> None:
    *parents, leaf = dotted.split(".")
    node = tree
    for part in parents:
        child = node.get(part)
        if not isinstance(child, dict):
            child = {}
            node[part] = child
        node = child
    node[leaf] = value


def _dotted_location(location: tuple[int | str, ...]) -> str:
    text = ""
    for part in location:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _error_lines(error: ValidationError, origins: Mapping[str, str], default_source: str) -> list[str]:
    lines = []
    for item in error.errors(include_url=False):
        dotted = _dotted_location(item["loc"])
        source = default_source
        for key, where in origins.items():
            if dotted == key or dotted.startswith(key + ".") or dotted.startswith(key + "["):
                source = where
        if item["type"] == "missing":
            reason = "required, but not set"
            source = f"set it in the file, {ENV_PREFIX}{dotted.upper().replace('.', '__')} or a flag"
        elif item["type"] == "extra_forbidden":
            reason = "no such setting"
        else:
            reason = item["msg"].removeprefix("Value error, ")
            if "input" in item and not isinstance(item["input"], dict):
                reason += f" (got {item['input']!r})"
        lines.append(f"{dotted or 'config'}: {reason} [{source}]")
    return lines


def load_config(
    path: Path | None,
    environ: Mapping[str, str] | None = None,
    overrides: Mapping[str, object] | None = None,
    override_source: str = "command line",
) -> AgentConfig:
    """Defaults < TOML file < environment < ``overrides`` (dotted name -> value, e.g. from flags)."""
    tree = read_config_file(path) if path is not None else {}
    origins: dict[str, str] = {}
    layered = dict(_env_overrides(environ or {}))
    for dotted, value in (overrides or {}).items():
        layered[dotted] = _Override(value, override_source)
    for dotted, override in layered.items():
        _set_dotted(tree, dotted, override.value)
        origins[dotted] = override.source
    try:
        return AgentConfig.model_validate(tree)
    except ValidationError as exc:
        default_source = f"in {path}" if path is not None else "default"
        raise ConfigError(_error_lines(exc, origins, default_source)) from None


# -- rendering -------------------------------------------------------------------------------


def toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and every control character escaped."""
    out = ['"']
    for char in text:
        if char in '"\\':
            out.append("\\" + char)
        elif ord(char) < 0x20 or ord(char) == 0x7F:
            out.append(f"\\u{ord(char):04x}")
        else:
            out.append(char)
    out.append('"')
    return "".join(out)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str | Path):
        return toml_string(str(value))
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_string(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else toml_string(key)


def _toml_table(name: str, values: Mapping[str, object], inline_dicts: bool, out: list[str]) -> None:
    """One [table]: scalars first, unset keys as comments, then sub-tables (sections' sub-models)."""
    out.append(f"[{name}]")
    tables = []
    for key, value in values.items():
        if value is None:
            out.append(f"# {key} is not set")
        elif isinstance(value, dict) and not inline_dicts:
            tables.append((key, value))
        else:
            out.append(f"{_toml_key(key)} = {_toml_value(value)}")
    out.append("")
    for key, value in tables:
        _toml_table(f"{name}.{key}", value, key == "overrides", out)


def render_config(config: AgentConfig, fmt: Literal["toml", "json"] = "toml") -> str:
    """The effective configuration as TOML (loadable again) or JSON, for ``--print-config``."""
    data = config.model_dump(mode="json")
    if fmt == "json":
        return json.dumps(data, indent=2) + "\n"
    out: list[str] = []
    for section, values in data.items():
        _toml_table(section, values, False, out)
    return "\n".join(out).rstrip("\n") + "\n"


# -- command line ----------------------------------------------------------------------------

_FLAG_SETTINGS = {
    "agent_id": "agent.id",
    "swarm": "agent.swarm",
    "key_file": "agent.key_file",
    "state_dir": "agent.state_dir",
    "camera": "camera.source",
    "mavlink": "mavlink.connection",
    "estimator": "mavlink.estimator",
    "mode": "zenoh.mode",
    "listen": "zenoh.listen",
    "connect": "zenoh.connect",
    "multicast": "zenoh.multicast_scouting",
    "zenoh_config": "zenoh.config_file",
    "log_level": "logging.level",
}


def build_arg_parser(prog: str = "drone-agent") -> argparse.ArgumentParser:
    """The agent's flags: --config, --print-config, the common settings and --set KEY=VALUE."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Cooperative-mapping drone agent. Settings: TOML file < "
        f"{ENV_PREFIX}SECTION__FIELD variables < flags.",
    )
    parser.add_argument("--config", type=Path, help="TOML configuration file")
    parser.add_argument("--print-config", nargs="?", const="toml", choices=["toml", "json"],
                        help="print the effective configuration and exit")
    parser.add_argument("--exit-after-replay", action="store_true",
                        help="stop once a recorded camera source (file, folder) has been replayed")
    parser.add_argument("--agent-id", help="agent.id: this drone's id ([a-z0-9_-], 1..32)")
    parser.add_argument("--swarm", help="agent.swarm: the swarm id")
    parser.add_argument("--key-file", help="agent.key_file: the swarm key (32+ bytes, not world-readable)")
    parser.add_argument("--state-dir", help="agent.state_dir: where state.sqlite3 lives")
    parser.add_argument("--camera", help="camera.source: index, /dev/videoN, file, folder or rtsp:// URL")
    parser.add_argument("--mavlink", help="mavlink.connection: a pymavlink connection string")
    parser.add_argument("--estimator", help="mavlink.estimator: autopilot or imu")
    parser.add_argument("--mode", help="zenoh.mode: peer, client or router")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="zenoh.listen endpoint, e.g. tcp/0.0.0.0:7447 (repeatable)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="zenoh.connect endpoint (repeatable)")
    parser.add_argument("--multicast", action=argparse.BooleanOptionalAction, default=None,
                        help="zenoh.multicast_scouting on or off")
    parser.add_argument("--zenoh-config", help="zenoh.config_file: a Zenoh JSON5 configuration")
    parser.add_argument("--log-level", help="logging.level: DEBUG, INFO, WARNING or ERROR")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="any setting by dotted name, e.g. --set camera.fps=15 (repeatable)")
    return parser


def overrides_from_args(args: argparse.Namespace) -> dict[str, object]:
    """Dotted setting -> value for every flag given (the last layer of ``load_config``)."""
    found: dict[str, object] = {}
    problems = []
    for item in args.set:
        key, sep, raw = item.partition("=")
        try:
            if not sep:
                raise KeyError(key)
            found[key.strip()] = coerce_text(key.strip(), raw)
        except KeyError:
            problems.append(f"--set {item}: expected KEY=VALUE with KEY a setting like camera.fps")
    for attribute, dotted in _FLAG_SETTINGS.items():
        value = getattr(args, attribute)
        if value is None:
            continue
        if isinstance(value, str):
            value = coerce_text(dotted, value)
        found[dotted] = value
    if problems:
        raise ConfigError(problems)
    return found


def config_from_cli(
    argv: Sequence[str], environ: Mapping[str, str]
) -> tuple[AgentConfig, argparse.Namespace]:
    """Parse ``argv`` and build the effective configuration; ConfigError lists every problem."""
    args = build_arg_parser().parse_args(list(argv))
    return load_config(args.config, environ, overrides_from_args(args)), args
