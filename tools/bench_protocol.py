"""Benchmark: descriptor encode+sign and verify+decode, our msgpack codec against pydantic JSON + HMAC.

Both sides sign with the same HMAC-SHA256 and validate into the same frozen model, in the same run;
prints messages per second, bytes per message and the ratio. Then the wall time of one MAC while
another thread of the process computes (an agent's perception thread): ours against `hmac.digest`, whose
one-shot C path gives the GIL away on every call. Then a batch's records decoded on their key as parsed
once (as the Zenoh link hands them over) against on the key built and parsed again.
Run: .venv/bin/python tools/bench_protocol.py
"""
from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import random
import threading
import time
from collections.abc import Callable

from protocol.auth import MAC_BYTES, sign, verify
from protocol.codec import decode, encode
from protocol.keys import KeyKind, ParsedKey, build_key
from protocol.models import LandmarkDescriptor

SWARM = "alpha"


def sample_descriptors(count: int, seed: int) -> list[LandmarkDescriptor]:
    """`count` distinct descriptors with pseudo-random 512-bin histograms (seeded, reproducible)."""
    rng = random.Random(seed)
    return [
        LandmarkDescriptor(
            origin=f"d{i % 50:02d}", seq=i, captured_at=1765690000.0 + i * 0.5,
            position=(rng.uniform(-500, 500), rng.uniform(-500, 500), 0.0), sigma=rng.uniform(0.5, 3.0),
            scheme="hsv888", histogram=rng.randbytes(512), density=rng.random(), has_image=bool(i % 2),
        )
        for i in range(count)
    ]


def json_encode(message: LandmarkDescriptor, key: bytes) -> bytes:
    """The baseline: pydantic's own JSON, then the same 32-byte HMAC appended."""
    body = message.model_dump_json().encode()
    return body + sign(key, body)


def json_decode(data: bytes, key: bytes) -> LandmarkDescriptor:
    """The baseline's inverse: constant-time MAC check, then pydantic's own JSON validation."""
    body, mac = data[:-MAC_BYTES], data[-MAC_BYTES:]
    if not verify(key, body, mac):
        raise ValueError("bad MAC")
    return LandmarkDescriptor.model_validate_json(body)


def rate(action: Callable[[], object], items: int, repeats: int) -> float:
    """Best-of-`repeats` items per second of `action`, which handles `items` messages per call."""
    best = min(_timed(action) for _ in range(repeats))
    return items / best


def _timed(action: Callable[[], object]) -> float:
    start = time.perf_counter()
    action()
    return time.perf_counter() - start


def main(count: int, repeats: int) -> None:
    """Measure both codecs on the same descriptors and print the table."""
    key = os.urandom(32)
    messages = sample_descriptors(count, seed=1)
    ours = [encode(m, key, swarm=SWARM) for m in messages]
    theirs = [json_encode(m, key) for m in messages]
    assert [decode(d, key, swarm=SWARM) for d in ours] == messages
    assert [json_decode(d, key) for d in theirs] == messages
    rows = {
        "msgpack (ours)": (
            rate(lambda: [encode(m, key, swarm=SWARM) for m in messages], count, repeats),
            rate(lambda: [decode(d, key, swarm=SWARM) for d in ours], count, repeats),
            sum(map(len, ours)) / count,
        ),
        "pydantic JSON": (
            rate(lambda: [json_encode(m, key) for m in messages], count, repeats),
            rate(lambda: [json_decode(d, key) for d in theirs], count, repeats),
            sum(map(len, theirs)) / count,
        ),
    }
    print(f"{count} LandmarkDescriptors (hsv888, 512 bins), HMAC-SHA256, best of {repeats}")
    print(f"{'codec':<16}{'encode+sign msg/s':>20}{'verify+decode msg/s':>22}{'bytes/msg':>12}")
    for name, (enc, dec, size) in rows.items():
        print(f"{name:<16}{enc:>20,.0f}{dec:>22,.0f}{size:>12.1f}")
    (oe, od, os_), (je, jd, js) = rows["msgpack (ours)"], rows["pydantic JSON"]
    print(f"{'ratio ours/JSON':<16}{oe / je:>19.2f}x{od / jd:>21.2f}x{os_ / js:>11.2f}x")
    body = ours[0][:-MAC_BYTES]
    with busy_thread():
        mine = mac_wall_us(lambda: sign(key, body), count // 10)
        one_shot = mac_wall_us(lambda: hmac.digest(key, body, hashlib.sha256), count // 10)
    print(f"MAC beside a busy thread: ours {mine:.1f} us, hmac.digest {one_shot:.1f} us wall per "
          f"message ({one_shot / mine:.0f}x)")
    keys = [ParsedKey(SWARM, KeyKind.LANDMARK, m.origin, m.seq) for m in messages]
    as_text = rate(lambda: [decode(d, key, swarm=SWARM, keyexpr=build_key(k)) for d, k in zip(ours, keys)],
                   count, repeats)
    parsed_once = rate(lambda: [decode(d, key, swarm=SWARM, keyexpr=k) for d, k in zip(ours, keys)], count, repeats)
    print(f"a batch's records on their keys: parsed once {parsed_once:,.0f} msg/s, key built and parsed "
          f"again {as_text:,.0f} msg/s ({parsed_once / as_text:.2f}x)")


class busy_thread:
    """A context in which another thread of this process spins in Python, holding the GIL when it can."""

    def __enter__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()

    def _spin(self) -> None:
        while not self._stop.is_set():
            sum(range(1000))


def mac_wall_us(action: Callable[[], object], calls: int) -> float:
    """Wall microseconds per call of `action`, over `calls` calls."""
    return _timed(lambda: [action() for _ in range(max(1, calls))]) / max(1, calls) * 1e6


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=2000, help="descriptors per timed pass")
    parser.add_argument("--repeats", type=int, default=5, help="timed passes; the best one counts")
    arguments = parser.parse_args()
    main(arguments.count, arguments.repeats)
