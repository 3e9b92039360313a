"""`drone-agent`: parse flags and configuration, then run one Agent until SIGTERM/SIGINT."""
from __future__ import annotations

import asyncio
import os
import re
import signal
import sys
from collections.abc import Sequence

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: many agents share few cores
os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: speak MAVLink 2

import cv2  # noqa: E402
import zenoh  # noqa: E402

from drone_agent.runtime.agent import Agent  # noqa: E402
from drone_agent.runtime.config import AgentConfig, ConfigError, config_from_cli, render_config  # noqa: E402
from drone_agent.runtime.logging_setup import configure_logging  # noqa: E402
from drone_agent.runtime.state import StateError  # noqa: E402
from protocol.auth import SwarmKeyError  # noqa: E402


async def run_agent(config: AgentConfig, exit_when_replayed: bool = False) -> None:
    """Run the agent; SIGTERM and SIGINT set the stop event (a graceful stop, exit 0)."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop.set)
    await Agent(config, exit_when_replayed=exit_when_replayed).run(stop)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; exit 2 with one line per problem on a bad configuration or key."""
    cv2.setNumThreads(1)
    try:
        config, args = config_from_cli(sys.argv[1:] if argv is None else argv, os.environ)
    except ConfigError as error:
        print("drone-agent: invalid configuration:", file=sys.stderr)
        for line in error.lines:
            print(f"  {line}", file=sys.stderr)
        return 2
    if args.print_config:
        print(render_config(config, args.print_config))
        return 0
    configure_logging(config.logging.level)
    try:
        asyncio.run(run_agent(config, exit_when_replayed=args.exit_after_replay))
    except (SwarmKeyError, StateError, ValueError, OSError) as error:
        print(f"drone-agent: cannot start: {error}", file=sys.stderr)
        return 2
    except zenoh.ZError as error:  # e.g. a listen endpoint already in use
        print(f"drone-agent: cannot start: Zenoh session: {zenoh_reason(error)}", file=sys.stderr)
        return 2
    return 0


def zenoh_reason(error: Exception) -> str:
    """Zenoh's message on one line, without the Rust source locations it appends."""
    text = " ".join(str(error).split())
    return re.sub(r" at /\S+?\.rs:\d+\.?", "", text)[:300]
