"""The agent hands its freed heap back to the OS: a real glibc, a real thread arena, RSS from /proc."""
from __future__ import annotations

import asyncio
import subprocess
import sys

import pytest

from drone_agent.runtime.heap import heap_trimmer, trim_heap_forever

FRAMES_FREED_IN_A_THREAD = """
import threading
import numpy as np
from drone_agent.runtime.heap import heap_trimmer
def rss_mb():
    return [int(line.split()[1]) for line in open('/proc/self/status') if line.startswith('VmRSS')][0] / 1024
held = []
def take_frames():
    np.ones((480, 640, 3), np.uint8)  # freed: glibc's mmap threshold rises, the frames below come from the arena
    frames = [np.ones((480, 640, 3), np.uint8) for _ in range(40)]
    held.append(bytearray(64))  # allocated after them: the arena cannot shrink from its top
    frames.clear()
thread = threading.Thread(target=take_frames)
thread.start()
thread.join()
before = rss_mb()
heap_trimmer()()
print(before, rss_mb())
"""

glibc = pytest.mark.skipif(heap_trimmer() is None, reason="the C library has no malloc_trim (not glibc)")


@glibc
def test_frames_freed_in_a_thread_leave_the_resident_memory_once_trimmed() -> None:
    out = subprocess.run([sys.executable, "-c", FRAMES_FREED_IN_A_THREAD], capture_output=True, text=True,
                         check=True, timeout=60).stdout
    before, after = map(float, out.split())
    assert before - after > 0.5 * 40 * 0.92, (before, after)  # most of the 40 frames' 37 MB


@glibc
def test_the_trimming_task_trims_on_its_period_and_ends_with_its_stop() -> None:
    async def scenario() -> int:
        stop = asyncio.Event()
        task = asyncio.create_task(trim_heap_forever(stop, every_s=0.02))
        await asyncio.sleep(0.5)
        stop.set()
        return await asyncio.wait_for(task, 2.0)

    assert 5 <= asyncio.run(scenario()) <= 26
