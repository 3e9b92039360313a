"""The status table: one row per alive agent, plain text with aligned columns (pure formatting)."""
from __future__ import annotations

from collections.abc import Mapping, Sequence

from protocol.models import Status

HEADERS = ("agent", "own", "peer", "fused", "mapped", "peers", "aligned", "consensus", "map hash", "map", "in",
           "out", "sources", "up")
NO_REPLY = "no status reply"


def human_bytes(count: int) -> str:
    """1234567 -> '1.2M': short enough for a table cell."""
    value = float(count)
    for unit in ("", "k", "M", "G"):
        if value < 1000 or unit == "G":
            return f"{value:.0f}{unit}" if unit == "" else f"{value:.1f}{unit}"
        value /= 1000
    raise AssertionError("unreachable")


def sources_cell(status: Status) -> str:
    """'camera:ok mavlink:finished': each source's health in a word."""
    cells = []
    for name, health in sorted(status.sources.items()):
        word = "ok" if health.ok else (health.detail.split(" ")[0] or "down")
        cells.append(f"{name}:{word}")
    return " ".join(cells) or "-"


def status_row(status: Status) -> tuple[str, ...]:
    """The table cells of one agent's status."""
    traffic = status.traffic.values()
    return (
        status.agent,
        str(status.own_landmarks),
        str(status.peer_landmarks),
        str(status.fused_landmarks),
        str(status.mapped_landmarks),
        str(len(status.peers_seen)),
        ",".join(status.aligned_origins) or "-",
        status.consensus_origin or "-",
        status.map_hash or "-",
        "busy" if status.map_busy else "done",  # done: a map of everything the agent holds, its hints out
        human_bytes(sum(t.bytes_in for t in traffic)),
        human_bytes(sum(t.bytes_out for t in traffic)),
        sources_cell(status),
        f"{status.uptime_s:.0f}s",
    )


def status_table(alive: Sequence[str], statuses: Mapping[str, Status]) -> str:
    """The table of every alive agent (and any that answered without a token), sorted by id."""
    rows: list[tuple[str, ...]] = [HEADERS]
    for agent in sorted(set(alive) | set(statuses)):
        status = statuses.get(agent)
        rows.append(status_row(status) if status is not None else (agent, NO_REPLY))
    full = [row for row in rows if len(row) == len(HEADERS)]
    widths = [max(len(row[i]) for row in full) for i in range(len(HEADERS))]
    lines = []
    for row in rows:
        if len(row) < len(HEADERS):
            lines.append(f"{row[0]:<{widths[0]}}  {row[1]}")
        else:
            lines.append("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip())
    return "\n".join(lines)
