"""The camera adapter with real image files and real video files through cv2."""
from __future__ import annotations

import asyncio
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from drone_agent.runtime.camera_source import CameraSource, Frame, is_live


def write_folder(folder: Path, count: int) -> None:
    folder.mkdir()
    for i in range(count):
        image = np.full((48, 64, 3), i * 20 % 256, dtype=np.uint8)
        cv2.imwrite(str(folder / f"{1000.0 + i * 0.5:.6f}.png"), image)


def write_video(path: Path, count: int) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (64, 48))
    assert writer.isOpened()
    for i in range(count):
        writer.write(np.full((48, 64, 3), i * 10 % 256, dtype=np.uint8))
    writer.release()


async def collect(source: CameraSource, delay_s: float = 0.0, limit: int = 1000) -> list[Frame]:
    source.start()
    frames: list[Frame] = []
    try:
        async with asyncio.timeout(20):
            async for frame in source.frames():
                frames.append(frame)
                await asyncio.sleep(delay_s)
                if len(frames) >= limit:
                    break
    finally:
        source.stop()
    return frames


def test_source_kinds() -> None:
    assert is_live(0) and is_live("2") and is_live("/dev/video2") and is_live("rtsp://cam/1")
    assert not is_live("flight.mp4") and not is_live("frames/")


def test_folder_replay_loses_nothing_with_a_slow_consumer(tmp_path: Path) -> None:
    write_folder(tmp_path / "frames", 12)
    (tmp_path / "frames" / "1100.000000.jpg").write_bytes(b"not a jpeg")
    source = CameraSource(str(tmp_path / "frames"))
    frames = asyncio.run(collect(source, delay_s=0.01))
    assert [f.index for f in frames] == list(range(12))
    assert [f.t for f in frames] == [1000.0 + i * 0.5 for i in range(12)]
    assert source.health.dropped == 0
    assert source.health.unreadable == 1
    assert source.health.state == "stopped"


def test_video_file_replay_is_stamped_by_position(tmp_path: Path) -> None:
    write_video(tmp_path / "flight.avi", 15)
    frames = asyncio.run(collect(CameraSource(str(tmp_path / "flight.avi"))))
    assert len(frames) == 15
    assert frames[0].image.shape == (48, 64, 3)
    assert all(b.t > a.t for a, b in zip(frames, frames[1:]))


def test_live_source_drops_stale_frames_when_the_pipeline_lags(tmp_path: Path) -> None:
    write_video(tmp_path / "live.avi", 40)
    source = CameraSource(str(tmp_path / "live.avi"), live=True, retry_initial_s=30)
    frames = asyncio.run(collect(source, delay_s=0.05, limit=2))
    assert len(frames) == 2
    assert frames[1].index > 1
    assert source.health.dropped > 0


def test_a_live_buffer_keeps_the_newest_frames_for_a_lagging_pipeline_and_a_reader_that_ends_ends() -> None:
    handed = threading.Event()

    def reader() -> Iterator[tuple[np.ndarray, float]]:
        for i in range(12):  # as fast as it can: the pipeline below takes none until all are out
            yield np.full((8, 8, 3), i, dtype=np.uint8), float(i)
        handed.set()

    async def lagging() -> list[Frame]:
        source = CameraSource("sim", live=True, buffer=4, reader=reader)
        assert source.has_room()
        source.start()
        frames = []
        try:
            await asyncio.to_thread(handed.wait, 10.0)
            await asyncio.sleep(0)  # the last hand-over reaches the loop
            assert not source.has_room()  # four frames wait: a fifth would drop one
            async with asyncio.timeout(10):
                async for frame in source.frames():  # ends: the reader said it has no more
                    frames.append(frame)
        finally:
            source.stop()
        assert source.health.state == "stopped" and source.health.reconnects == 0
        assert source.health.frames == 12 and source.health.dropped == 8
        assert source.has_room()  # everything was taken
        return frames

    assert [f.index for f in asyncio.run(lagging())] == [8, 9, 10, 11]


def test_live_source_that_disappears_is_retried_and_resumes(tmp_path: Path) -> None:
    video = tmp_path / "cam.avi"
    spare = tmp_path / "spare.avi"
    write_video(spare, 5)
    source = CameraSource(str(video), live=True, retry_initial_s=0.05, retry_max_s=0.1)

    async def scenario() -> list[Frame]:
        source.start()
        got: list[Frame] = []
        try:
            async with asyncio.timeout(20):
                while source.health.reconnects < 2:
                    await asyncio.sleep(0.02)
                assert source.health.state == "degraded"
                assert "cannot open" in source.health.last_error
                shutil.copy(spare, video)
                async for frame in source.frames():
                    got.append(frame)
                    if len(got) >= 2:
                        break
        finally:
            source.stop()
        return got

    frames = asyncio.run(scenario())
    assert len(frames) == 2
    assert source.health.frames >= 2


def test_empty_folder_ends_with_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    source = CameraSource(str(tmp_path / "empty"))
    assert asyncio.run(collect(source)) == []
    assert "no image files" in source.health.last_error


def test_realtime_replay_keeps_recorded_spacing(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i * 0.1:.3f}.png"), np.zeros((8, 8, 3), np.uint8))
    loop_times: list[float] = []

    async def run() -> None:
        source = CameraSource(str(folder), realtime=True)
        source.start()
        try:
            async for _ in source.frames():
                loop_times.append(asyncio.get_running_loop().time())
        finally:
            source.stop()

    asyncio.run(run())
    assert len(loop_times) == 3
    assert loop_times[2] - loop_times[0] >= 0.19
