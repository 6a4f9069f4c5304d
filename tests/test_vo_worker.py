"""The bridge's VO worker: frames of the wrong size or type are counted and skipped, never
crash the worker; good frames around them still give motion (real OpenCV, rendered sand)."""

from __future__ import annotations

import asyncio
import math
import threading

import numpy as np
import pytest

from drivers.camera import InProcessCamera
from firmware_sim.camera import CameraRenderer
from rover_hil import config
from rover_hil.runtime.vo_worker import VOWorker


def test_bad_frames_are_counted_and_skipped() -> None:
    cfg = config.load()
    cam_cfg = cfg.sensors.camera
    render = CameraRenderer(cam_cfg, cfg.sim.camera)
    cam = InProcessCamera()
    cam.start()
    shape = (cam_cfg.height_px, cam_cfg.width_px)

    async def main() -> VOWorker:
        vo = VOWorker(cam, cam_cfg.mm_per_px, shape=shape)
        vo.start()
        x = 0.0
        for k in range(8):
            if k == 4:
                cam.push(np.zeros((shape[0] // 2, shape[1]), np.uint8), k / 30)  # wrong size
            else:
                cam.push(render.render_clean(x, 0.0, 0.0), k / 30)
                x += 0.0005
            await vo.caught_up(5.0)
        await vo.stop()
        return vo

    vo = asyncio.run(main())
    cam.close()
    assert vo.bad_frames == 1
    assert vo.bad_frame_reasons == {
        f"size {shape[1]}x{shape[0] // 2}, not {shape[1]}x{shape[0]}": 1
    }
    good = [e for _, _, e in vo.take() if e.ok]
    # 7 good frames: the chain restarts after the bad one, so 5 increments (3 + 2).
    assert len(good) == 5
    for e in good:
        assert abs(e.dx_m - 0.0005) < 2e-5 and abs(e.dy_m) < 2e-5


def test_check_names_type_and_channels() -> None:
    vo = VOWorker(None, 0.2, shape=(240, 320))
    assert vo._check(np.zeros((240, 320), np.float32)) == "pixel type float32, not uint8"
    assert vo._check(np.zeros((240, 320, 3), np.uint8)) == "3 dimensions, not a grey image"
    assert vo._check("frame") == "not an image (str)"
    assert vo._check(np.zeros((240, 320), np.uint8)) == ""


def _run_worker(vo_kwargs: dict, frames: list, gyro_rate: float | None = None) -> VOWorker:
    """Push (image, timestamp) frames through a VOWorker; the gyro rate (if any) is fed
    before each frame, as the sensor loop does."""
    cam = InProcessCamera()
    cam.start()

    async def main() -> VOWorker:
        vo = VOWorker(cam, 0.2, shape=(240, 320), **vo_kwargs)
        vo.start()
        for img, ts in frames:
            if gyro_rate is not None:
                vo.feed_gyro(gyro_rate)
            cam.push(img, ts)
            await vo.caught_up(5.0)
        await vo.stop()
        return vo

    return asyncio.run(main())


def _sand(n: int, step_m: float, fps: float = 30.0) -> list:
    cfg = config.load()
    render = CameraRenderer(cfg.sensors.camera, cfg.sim.camera)
    return [(render.render_clean(k * step_m, 0.0, 0.0), k / fps) for k in range(n)]


def test_the_vo_config_reaches_estimate_motion() -> None:
    """sensors.vo is what the worker uses (--set sensors.vo.min_inliers=1000 rejects all)."""
    cfg = config.load(overrides=["sensors.vo.min_inliers=1000"])
    vo = _run_worker({"params": cfg.sensors.vo}, _sand(4, 0.0005))
    results = vo.take()
    assert len(results) == 3 and not any(e.ok for _, _, e in results)
    assert all("1000" in e.reason or "trackable" in e.reason for _, _, e in results)
    # The shipped config accepts the same frames.
    vo = _run_worker({"params": config.load().sensors.vo}, _sand(4, 0.0005))
    assert all(e.ok for _, _, e in vo.take())


def test_the_frame_interval_gates_speed_and_gives_velocity() -> None:
    cfg = config.load()
    # 0.5 mm in 1 ms is 0.5 m/s... more than max_speed_m_s allows once it is 2 mm.
    fast = _run_worker({"params": cfg.sensors.vo}, _sand(3, 0.002, fps=1000.0))
    assert [("implausible speed" in e.reason) for _, _, e in fast.take()] == [True, True]
    ok = _run_worker({"params": cfg.sensors.vo}, _sand(3, 0.0005))
    for _, span, e in ok.take():
        assert e.ok and span == pytest.approx(1 / 30)
        assert e.vbx_m_s == pytest.approx(0.0005 * 30, rel=0.05)


def test_the_gyro_fed_by_the_sensor_loop_gates_each_increment() -> None:
    cfg = config.load()
    frames = _sand(3, 0.0005)
    agree = _run_worker({"params": cfg.sensors.vo}, frames, gyro_rate=0.0)
    assert all(e.ok for _, _, e in agree.take())
    # 20 deg/s over a 1/30 s frame is 0.67 deg of yaw the images do not show.
    spin = _run_worker({"params": cfg.sensors.vo}, frames, gyro_rate=math.radians(20))
    reasons = [e.reason for _, _, e in spin.take()]
    assert len(reasons) == 2 and all("disagrees with gyro" in r for r in reasons)


def test_lockstep_frames_are_processed_by_the_sensor_step_after_its_gyro() -> None:
    """Lockstep: no worker task; a frame is processed only when the sensor step calls
    process_delivered() (after feeding that cycle's gyro), so the gyro a frame is judged by
    does not depend on thread timing; a frame already processed is not processed again."""
    cam = InProcessCamera()
    cam.start()
    frames = _sand(2, 0.0005)

    async def main() -> list:
        vo = VOWorker(cam, 0.2, shape=(240, 320), params=config.load().sensors.vo, lockstep=True)
        vo.start()
        assert vo._thread is None
        first = cam.push(*frames[0])
        vo.process_delivered()
        second = cam.push(*frames[1])
        await asyncio.sleep(0.05)
        assert vo.processed_seq == first.seq  # the second frame waits for the sensor step
        vo.feed_gyro(math.radians(20))
        vo.process_delivered()
        assert vo.processed_seq == second.seq
        vo.process_delivered()  # nothing new
        await vo.stop()
        return vo.take()

    results = asyncio.run(main())
    assert len(results) == 1 and "disagrees with gyro" in results[0][2].reason


def test_stop_ends_the_worker_thread_waiting_or_estimating() -> None:
    """Real time: stop() ends the worker thread at once while it waits for a frame (no frame
    ever came), and after its estimate when one is under way."""
    cam = InProcessCamera()
    cam.start()
    frames = _sand(2, 0.0005)

    async def main() -> tuple[bool, bool, int]:
        idle = VOWorker(cam, 0.2, shape=(240, 320))
        idle.start()
        await asyncio.sleep(0.02)
        await asyncio.wait_for(idle.stop(), 5.0)
        busy = VOWorker(cam, 0.2, shape=(240, 320), params=config.load().sensors.vo)
        busy.start()
        for img, ts in frames:
            cam.push(img, ts)
        await asyncio.wait_for(busy.stop(), 5.0)  # a pair may be in estimate_motion now
        return idle._thread.is_alive(), busy._thread.is_alive(), len(busy.take())

    idle_alive, busy_alive, n = asyncio.run(main())
    assert not idle_alive and not busy_alive and n <= 1


def test_a_frame_delivered_before_the_start_is_processed_and_recorded_in_take() -> None:
    """The worker starts from the camera's newest frame; on_frame (the recorder's, not
    thread-safe) is called by take(), in the caller's thread, not in the worker's."""
    cam = InProcessCamera()
    cam.start()
    frames = _sand(2, 0.0005)
    cam.push(*frames[0])
    recorded: list = []

    def on_frame(frame: object) -> None:
        recorded.append((frame.seq, threading.current_thread().name))

    async def main() -> list:
        vo = VOWorker(cam, 0.2, on_frame, shape=(240, 320), params=config.load().sensors.vo)
        vo.start()
        await vo.caught_up(5.0)
        assert recorded == []  # not from the worker's thread
        first = vo.take()
        cam.push(*frames[1])
        await vo.caught_up(5.0)
        out = first + vo.take()
        await vo.stop()
        return out

    results = asyncio.run(main())
    here = threading.current_thread().name
    assert recorded == [(1, here), (2, here)]
    assert len(results) == 1 and results[0][2].ok


class _BehindCamera:
    """A camera with a frame the worker has not processed: caught_up() waits."""

    class _Frame:
        seq = 7

    def latest(self) -> object:
        return self._Frame()


def test_caught_up_is_cancelled_even_as_progress_is_made() -> None:
    """A stop cancels the sensor step inside caught_up(); on Python 3.11 asyncio.wait_for
    dropped a cancel that arrived as the progress event was set, and the step waited on."""

    async def main() -> str:
        vo = VOWorker(_BehindCamera(), 0.2)  # not started: no task, no progress of its own
        waiting = asyncio.create_task(vo.caught_up(3.0))
        await asyncio.sleep(0.01)
        vo._progress.wake_all()  # progress and the cancel in the same loop iteration
        waiting.cancel()
        try:
            result = await waiting
        except asyncio.CancelledError:
            return "cancelled"
        return f"returned {result}"

    assert asyncio.run(main()) == "cancelled"
