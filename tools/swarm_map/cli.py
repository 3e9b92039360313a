"""`swarm-map`: status, render, export and watch a live swarm from any machine on its network.

Every failure an operator can meet (unreachable swarm, no agents, wrong key, a map not built yet)
is one line on stderr and exit code 1; a bad flag is argparse's exit code 2.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2

from protocol.models import GlobalMap, Status
from tools.swarm_map.connection import (
    SwarmMapError,
    add_connection_flags,
    key_from_args,
    open_session,
    settings_from_args,
    swarm_from_args,
)
from tools.swarm_map.export import to_geojson, to_json
from tools.swarm_map.layers import MapLayers, build_layers
from tools.swarm_map.render import decode_thumbnail, render_map
from tools.swarm_map.swarm_client import SwarmClient
from tools.swarm_map.table import status_table
from tools.swarm_map.tracks import TrackSampler

CLEAR_SCREEN = "\x1b[H\x1b[2J"


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _count(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command line: one subcommand per job, connection flags on each."""
    common = argparse.ArgumentParser(add_help=False)
    add_connection_flags(common)
    parser = argparse.ArgumentParser(prog="swarm-map", description="Inspect a live cooperative-mapping swarm.")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("status", parents=[common], help="a table of the agents that are alive")
    watch = commands.add_parser("watch", parents=[common], help="the status table, refreshed")
    watch.add_argument("--interval", type=_positive, default=2.0, help="seconds between refreshes (default: 2)")
    watch.add_argument("--count", type=_count, default=0, help="stop after this many refreshes (0: never)")
    for name, what in (("render", "the global map as a PNG"), ("export", "the global map as GeoJSON or JSON")):
        sub = commands.add_parser(name, parents=[common], help=what)
        sub.add_argument("--agent", help="whose map to take (default: the agent with the most fused landmarks)")
        sub.add_argument("--track-s", type=_non_negative, default=10.0,
                         help="seconds to sample Status.position for the tracks (default: 10; 0: one sample)")
        sub.add_argument("--track-interval", type=_positive, default=1.0, help="seconds between samples (default: 1)")
    render = commands.choices["render"]
    render.add_argument("-o", "--output", type=Path, required=True, help="PNG file to write")
    render.add_argument("--width", type=int, default=1200, help="picture width in pixels (default: 1200)")
    render.add_argument("--height", type=int, default=900, help="picture height in pixels (default: 900)")
    render.add_argument("--thumbnail-px", type=int, default=48, help="landmark thumbnail size (default: 48)")
    render.add_argument("--max-thumbnails", type=_count, default=300,
                        help="fetch at most this many landmark images (default: 300)")
    export = commands.choices["export"]
    export.add_argument("--format", choices=("geojson", "json"), default="geojson")
    export.add_argument("-o", "--output", type=Path, help="file to write (default: stdout)")
    export.add_argument("--origin-lat", type=float, help="latitude of the consensus frame's origin (degrees)")
    export.add_argument("--origin-lon", type=float, help="longitude of the consensus frame's origin (degrees)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `swarm-map`; the exit code."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.command == "export" and (args.origin_lat is None) != (args.origin_lon is None):
        parser.error("give both --origin-lat and --origin-lon, or neither")
    if args.command == "render" and not (160 <= args.width <= 16384 and 160 <= args.height <= 16384):
        parser.error("--width and --height must be in 160..16384")
    try:
        key, swarm, settings = key_from_args(args), swarm_from_args(args), settings_from_args(args)
        with open_session(settings) as session:
            client = SwarmClient(session, swarm, key, args.timeout)
            return COMMANDS[args.command](client, args)
    except SwarmMapError as error:
        print(f"swarm-map: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _alive_statuses(client: SwarmClient) -> tuple[list[str], dict[str, Status]]:
    """Alive agents and their statuses; SwarmMapError when nobody is there."""
    alive = client.alive_agents()
    statuses = client.statuses()
    if not alive and not statuses:
        raise SwarmMapError(f"no agents alive in swarm {client.swarm!r} (wrong --swarm, or not connected to it?)")
    return alive, statuses


def run_status(client: SwarmClient, args: argparse.Namespace) -> int:
    """Print the status table once."""
    alive, statuses = _alive_statuses(client)
    print(status_table(alive, statuses))
    _note_rejections(client)
    return 0


def run_watch(client: SwarmClient, args: argparse.Namespace) -> int:
    """Refresh the table every --interval until --count refreshes (or Ctrl-C); 1 if no refresh found agents."""
    shown = 0
    refresh = 0
    clear = CLEAR_SCREEN if sys.stdout.isatty() else ""
    while args.count == 0 or refresh < args.count:
        if refresh:
            time.sleep(args.interval)
        refresh += 1
        stamp = time.strftime("%H:%M:%S")
        try:
            alive, statuses = _alive_statuses(client)
        except SwarmMapError as error:
            print(f"{clear}swarm {client.swarm} at {stamp}: {error}", flush=True)
            continue
        shown += 1
        print(f"{clear}swarm {client.swarm} at {stamp}: {len(alive)} alive\n{status_table(alive, statuses)}\n",
              flush=True)
    return 0 if shown else 1


def collect_layers(client: SwarmClient, args: argparse.Namespace) -> MapLayers:
    """Sample the tracks, pick the map to show and place everything in its consensus frame."""
    _alive_statuses(client)
    sampler = TrackSampler(client.statuses, args.track_s, args.track_interval)
    tracks = sampler.run()
    snapshot = _pick_map(client, sampler.latest, args.agent)
    return build_layers(client.swarm, snapshot, tracks)


def _pick_map(client: SwarmClient, statuses: dict[str, Status], agent: str | None) -> GlobalMap:
    if agent is None:
        if not statuses:
            raise SwarmMapError(f"no agent of swarm {client.swarm!r} answered with a status")
        agent = min(statuses.values(), key=lambda s: (-s.fused_landmarks, s.agent)).agent
    snapshot = client.map_of(agent)
    if snapshot is None:
        raise SwarmMapError(f"agent {agent!r} served no map (not built yet, or not alive)")
    return snapshot


def run_render(client: SwarmClient, args: argparse.Namespace) -> int:
    """Draw the map with landmark thumbnails fetched from their origins, and write the PNG."""
    layers = collect_layers(client, args)
    alive = set(client.alive_agents())
    thumbnails = {}
    for refs in layers.sources:
        if len(thumbnails) >= args.max_thumbnails:
            break
        for origin, seq in refs:
            image = client.image(origin, seq) if origin in alive else None
            frame = decode_thumbnail(image.jpeg) if image is not None else None
            if frame is not None:
                thumbnails[(origin, seq)] = frame
                break
    picture = render_map(layers, thumbnails, args.width, args.height, max(8, args.thumbnail_px))
    ok, png = cv2.imencode(".png", picture)
    if not ok:
        raise SwarmMapError("could not encode the picture as PNG")
    _write(args.output, png.tobytes())
    print(f"wrote {args.output}: {args.width}x{args.height}, {len(layers.positions)} landmarks "
          f"({len(thumbnails)} with thumbnails), {len(layers.tracks)} tracks, frame {layers.consensus_origin}, "
          f"map {layers.map_hash or '-'} of {layers.agent}")
    _note_rejections(client)
    return 0


def run_export(client: SwarmClient, args: argparse.Namespace) -> int:
    """Write the map as GeoJSON (geographic origin given) or as JSON in local metres."""
    layers = collect_layers(client, args)
    if args.format == "geojson" and args.origin_lat is None:
        print("swarm-map: no --origin-lat/--origin-lon for the consensus frame: writing local coordinates (JSON)",
              file=sys.stderr)
    if args.format == "geojson" and args.origin_lat is not None:
        try:
            document = to_geojson(layers, (args.origin_lat, args.origin_lon))
        except ValueError as error:
            raise SwarmMapError(str(error)) from None
    else:
        document = to_json(layers)
    text = json.dumps(document, separators=(",", ":")) + "\n"
    if args.output is None:
        sys.stdout.write(text)
    else:
        _write(args.output, text.encode())
    _note_rejections(client)
    return 0


def _write(path: Path, data: bytes) -> None:
    try:
        path.write_bytes(data)
    except OSError as error:
        raise SwarmMapError(f"cannot write {path}: {error.strerror}") from None


def _note_rejections(client: SwarmClient) -> None:
    if client.rejected:
        counts = ", ".join(f"{reason}={count}" for reason, count in sorted(client.rejected.items()))
        print(f"swarm-map: replies dropped: {counts}", file=sys.stderr)


COMMANDS: dict[str, Callable[[SwarmClient, argparse.Namespace], int]] = {
    "status": run_status, "watch": run_watch, "render": run_render, "export": run_export,
}


if __name__ == "__main__":
    sys.exit(main())
