"""What one agent's map worker spends on a finished swarm-sim run: its records replayed through the worker's
own code (MapBuilding, one process, OPENBLAS_NUM_THREADS=1), best of --repeats.

Prints, for the agent's landmarks and pair hints (read from a copy of its state, tools/swarm_sim/held.py):
- one build of every landmark at once (the baseline: what a worker that sat out the flight does once);
- the landmarks in windows of --window seconds of capture time, as a worker that keeps up during the
  flight builds them, and the ratio of that total to the one build;
- then every pair hint in one build, as they come in a burst once the flights end (and the distinct claims
  verified: the two drones of a pair often publish the same matches), and in a rebuild of its own each;
- once the flights end, as a worker starved during them builds: the search of the landmarks it has not
  built yet (half of them), then every hint. Its search finds what the agent publishes, so the map is
  assembled only once its hints are back; against a search that assembles a map too (the baseline);
- the agent's candidate tables (its own pairs only) against the all-pairs table of the same landmarks;
- the builder taking the landmarks in from the worker's rows as columns against one MapLandmark each, and
  the memory it holds them in (columns per origin) against one MapLandmark object each.
    .venv/bin/python -m tools.bench_map_rebuilds swarm-sim-out/run-... --agent d010
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

from drone_agent.mapping.candidate_cache import CandidateCache  # noqa: E402
from drone_agent.mapping.global_map import GlobalMapBuilder, OriginSet  # noqa: E402
from drone_agent.mapping.hints import PairHint  # noqa: E402
from drone_agent.runtime.config import MappingSection  # noqa: E402
from drone_agent.runtime.map_service import landmark_row, mapping_params, to_map_hint  # noqa: E402
from drone_agent.runtime.map_worker import (  # noqa: E402
    MAP_SCHEME, LandmarkRow, MapBuilding, Setup, landmark_columns, to_map_landmarks)
from protocol import models  # noqa: E402
from tools.swarm_sim.held import held_messages  # noqa: E402


def held_rows(run_dir: Path, agent: str) -> tuple[Setup, list[tuple[float, LandmarkRow]], list[models.PairHint]]:
    """The worker's setup, the agent's landmarks as (captured_at, row) in capture order, and its hints."""
    swarm, key, records = held_messages(run_dir, agent)
    landmarks = sorted(((r.captured_at, landmark_row(r)) for r in records if isinstance(r, models.LandmarkDescriptor)),
                       key=lambda item: item[0])
    hints = [r for r in records if isinstance(r, models.PairHint)]
    return Setup(agent, mapping_params(MappingSection()), models.MAX_HINT_MATCHES), landmarks, hints


def best_cpu(repeats: int, replay: Callable[[], int]) -> tuple[float, int]:
    """The least CPU time of `repeats` replays, and how many builds one replay made."""
    spent, builds = [], 0
    for _ in range(repeats):
        start = time.process_time()
        builds = replay()
        spent.append(time.process_time() - start)
    return min(spent), builds


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--agent", default="d000")
    parser.add_argument("--window", type=float, default=5.0, help="seconds of capture time per build")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    setup, landmarks, hints = held_rows(args.run_dir, args.agent)
    rows = [row for _, row in landmarks]

    def at_once() -> int:
        MapBuilding(setup).build(rows, [])
        return 1

    def in_windows() -> int:
        building, batch, builds = MapBuilding(setup), [], 0
        edge = landmarks[0][0] + args.window
        for captured_at, row in landmarks:
            if captured_at >= edge and batch:
                building.build(batch, [])
                batch, builds = [], builds + 1
                edge = captured_at + args.window
            batch.append(row)
        building.build(batch, [])
        return builds + 1

    once, _ = best_cpu(args.repeats, at_once)
    windows, builds = best_cpu(args.repeats, in_windows)
    print(f"{args.run_dir.name}, {args.agent}: {len(rows)} landmarks, {len(hints)} pair hints")
    print(f"  one build of everything: {once:.2f} CPU-s (the baseline)")
    print(f"  {builds} builds of {args.window:g} s windows: {windows:.2f} CPU-s, {windows / once:.1f}x the one build")
    if hints:
        map_hints = [to_map_hint(hint) for hint in hints]

        def without_hints() -> MapBuilding:
            building = MapBuilding(setup)
            building.build(rows, [])
            return building

        spent, verified = [], 0
        for _ in range(args.repeats):
            building = without_hints()
            start = time.process_time()
            building.build([], map_hints)
            spent.append(time.process_time() - start)
            verified = building.builder.hints_verified
        print(f"  then every hint in one build, as once the flights end: {min(spent):.2f} CPU-s, "
              f"{verified} distinct claims verified for {len(hints)} hints")
        building = without_hints()
        start = time.process_time()
        for hint in map_hints:
            building.build([], [hint])
        one_by_one = time.process_time() - start
        print(f"  or one rebuild per hint: {one_by_one / len(hints) * 1e3:.0f} ms each, {one_by_one:.2f} CPU-s in all")
        print_after_flights(setup, rows, map_hints, args.repeats)
    print_candidate_tables(setup.agent, rows)
    print_taking_in(setup, rows, args.repeats)
    print_held_memory(rows)


def print_after_flights(setup: Setup, rows: list[LandmarkRow], hints: list[PairHint], repeats: int) -> None:
    """The search of the second half of the landmarks, then every hint: deferring the search's map or not."""
    half = len(rows) // 2

    def after_flights(always_assemble: bool) -> tuple[float, bool]:
        spent, deferred = [], False
        for _ in range(repeats):
            building = MapBuilding(setup, always_assemble=always_assemble)
            building.build(rows[:half], [])  # during the flights
            start = time.process_time()
            deferred = building.build(rows[half:], []).deferred
            building.build([], hints)
            spent.append(time.process_time() - start)
        return min(spent), deferred

    deferring, deferred = after_flights(False)
    assembling, _ = after_flights(True)
    print(f"  once the flights end, the search then every hint: {deferring:.2f} CPU-s "
          f"({'the search deferred its map' if deferred else 'the search found nothing to publish'}), "
          f"{assembling:.2f} assembling a map at each ({assembling / deferring:.2f}x)")


def print_candidate_tables(agent: str, rows: list[LandmarkRow]) -> None:
    """The focused cache's tables, refreshed with every landmark, against an all-pairs cache's."""
    landmarks = to_map_landmarks([row for row in rows if row[4] == MAP_SCHEME])
    origins = sorted({lm.origin for lm in landmarks})
    sets = {name: OriginSet.of(name, [lm for lm in landmarks if lm.origin == name]) for name in origins}
    focused, everyone = CandidateCache(focus=agent), CandidateCache()
    focused.refresh(sets)
    everyone.refresh(sets)
    all_pairs = everyone.table_bytes
    print(f"  candidate tables: {focused.table_bytes / 2**20:.2f} MiB, all pairs {all_pairs / 2**20:.2f} MiB "
          f"({all_pairs / max(focused.table_bytes, 1):.0f}x)")


def print_taking_in(setup: Setup, rows: list[LandmarkRow], repeats: int) -> None:
    """The builder taking every landmark in from the worker's rows: as columns (what the worker does)
    against one MapLandmark each (the baseline; tests/test_global_map.py checks both hold the same)."""
    mapped = [row for row in rows if row[4] == MAP_SCHEME]

    def taken_in(as_columns: bool) -> int:
        """How many landmarks a fresh builder took in."""
        builder = GlobalMapBuilder(setup.params, searcher=setup.agent)
        if as_columns:
            return builder.add_columns(*landmark_columns(mapped))
        return builder.add(to_map_landmarks(mapped))

    columns, _ = best_cpu(repeats, lambda: taken_in(True))
    objects, _ = best_cpu(repeats, lambda: taken_in(False))
    print(f"  landmarks taken in: {columns * 1e3:.0f} ms as columns, {objects * 1e3:.0f} ms as one MapLandmark each "
          f"({objects / max(columns, 1e-9):.1f}x)")


def print_held_memory(rows: list[LandmarkRow]) -> None:
    """Python memory (tracemalloc) of the landmarks as one MapLandmark each, then as the builder's columns."""
    tracemalloc.start()
    landmarks = to_map_landmarks([row for row in rows if row[4] == MAP_SCHEME])
    as_objects = tracemalloc.get_traced_memory()[0]
    builder = GlobalMapBuilder()
    builder.add(landmarks)
    del landmarks
    gc.collect()
    as_columns = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    print(f"  landmarks held: {as_columns / 2**20:.1f} MiB as columns, {as_objects / 2**20:.1f} MiB as one "
          f"MapLandmark each ({as_objects / max(as_columns, 1):.1f}x)")


if __name__ == "__main__":
    main()
