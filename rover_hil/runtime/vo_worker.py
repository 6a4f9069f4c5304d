"""Visual odometry off the loops: the camera's frames, pair by pair, through
rover_hil.estimation.visual_odometry.estimate_motion in a worker thread (OpenCV releases the
GIL); the sensor loop takes the increments each cycle (rover_hil/runtime/bridge.py). In
lockstep the sensor step runs each frame's estimate itself: it waits for it anyway."""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.thread_waiters import KEEP_WAITING, ThreadWaiters
from rover_hil.estimation.visual_odometry import VOEstimate, VOParams, estimate_motion

log = logging.getLogger(__name__)


class VOWorker:
    """Runs visual odometry off the loops (in a worker thread: OpenCV releases the GIL),
    frame by frame, and hands the increments to the sensor loop.

    Each pair of frames goes to estimate_motion with the VO parameters (config/sensors.yaml
    vo:), the frame interval from the camera's own timestamps (speed and yaw-rate gates)
    and the gyro's yaw over it (gyro-agreement gate): the mean of the gyro rates the sensor
    loop fed since the previous frame, times the interval. `lockstep`: no worker task; the
    sensor step processes each cycle's frame itself (process_delivered) once it has fed that
    cycle's gyro sample, so the gyro a frame is judged by does not depend on thread timing."""

    def __init__(
        self,
        camera: Any,
        mm_per_px: float,
        on_frame: Callable[[Any], None] | None = None,
        shape: tuple[int, int] | None = None,
        params: VOParams | None = None,
        lockstep: bool = False,
    ) -> None:
        self.camera = camera
        self.on_frame = on_frame
        self.shape = shape  # (height, width) frames must have; None: any
        self.params = params
        self.lockstep = lockstep
        self.bad_frames = 0
        self.bad_frame_reasons: dict[str, int] = {}
        self.mm_per_px = mm_per_px
        self._gyro_rates: list[float] = []
        self.results: list[tuple[float, float, VOEstimate]] = []  # (frame time, span, estimate)
        self.processed_seq = -1
        self.exec_ms: list[float] = []
        self.rejected = 0
        self._prev = None
        self._task: asyncio.Task | None = None
        # The one waiter mechanism of the drivers (it waits through asyncio.wait, which keeps a
        # stop's cancel that Python 3.11's wait_for could drop as progress is made).
        self._progress = ThreadWaiters(threading.Lock())

    def start(self) -> None:
        if not self.lockstep:  # in lockstep the sensor step calls process_delivered()
            self._task = asyncio.create_task(self._run())

    def feed_gyro(self, yaw_rate_rad_s: float) -> None:
        """A new gyro sample of the sensor loop (raw rate, rad/s)."""
        self._gyro_rates.append(float(yaw_rate_rad_s))

    def _gyro_dyaw(self, span_s: float) -> float | None:
        rates, self._gyro_rates = self._gyro_rates, []
        if not rates or span_s <= 0:
            return None  # no gyro sample in the interval: nothing to agree with
        return sum(rates) / len(rates) * span_s

    async def _run(self) -> None:
        try:
            await self._frames()
        finally:
            self._progress.wake_all()  # a caller of caught_up() learns that the worker ended

    async def _frames(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            frame = await self.camera.wait_newer(self.processed_seq, 0.5)
            if frame is None:
                continue
            pair = self._begin(frame)
            if pair is None:
                continue
            span, args = pair
            w0 = time.perf_counter()
            est = await loop.run_in_executor(None, estimate_motion, *args)
            self._end(frame, span, est, w0)

    def process_delivered(self) -> None:
        """Lockstep: the camera's newest frame, if not processed yet, processed here and now
        (the sensor step calls it once it has fed that cycle's gyro). In lockstep nothing
        else may run until the frame is processed, so handing it to an executor thread
        buys no overlap, only thread hand-offs (docs/PERFORMANCE.md, "Round 3: VO in
        lockstep")."""
        frame = self.camera.latest()
        if frame is None or frame.seq <= self.processed_seq:
            return
        pair = self._begin(frame)
        if pair is not None:
            span, args = pair
            w0 = time.perf_counter()
            self._end(frame, span, estimate_motion(*args), w0)

    def _begin(self, frame: Any) -> tuple[float, tuple] | None:
        """A new frame: checked, recorded; the interval to the previous frame and
        estimate_motion's arguments for the pair, or None if there is nothing to estimate
        (a bad frame, the first of a chain: those are dealt with here)."""
        bad = self._check(frame.image)
        if bad:
            # Counted and skipped; the next good frame restarts the chain (VO goes
            # stale meanwhile and the supervisor's VO rows decide).
            self.bad_frames += 1
            self.bad_frame_reasons[bad] = self.bad_frame_reasons.get(bad, 0) + 1
            if self.bad_frames == 1:
                log.warning("camera frame %d rejected: %s", frame.seq, bad)
            self._prev = None
            self._gyro_rates = []
            self._done(frame.seq)
            return None
        if self.on_frame is not None:
            self.on_frame(frame)
        if self._prev is None:
            self._gyro_rates = []
            self._prev = frame
            self._done(frame.seq)
            return None
        span = frame.timestamp_s - self._prev.timestamp_s
        gyro = self._gyro_dyaw(span)
        return span, (
            self._prev.image,
            frame.image,
            self.mm_per_px,
            self.params,
            gyro,
            span if span > 0 else None,
        )

    def _end(self, frame: Any, span: float, est: VOEstimate, w0: float) -> None:
        """The estimate of the pair _begin made (w0: when it was started, perf_counter)."""
        self.exec_ms.append((time.perf_counter() - w0) * 1e3)
        if not est.ok:
            self.rejected += 1
        self.results.append((frame.timestamp_s, span, est))
        self._prev = frame
        self._done(frame.seq)

    def _done(self, seq: int) -> None:
        self.processed_seq = seq
        self._progress.wake_all()

    def _check(self, image: Any) -> str:
        """Why a frame cannot be used ('' if it can): wrong type, size or channels."""
        if not isinstance(image, np.ndarray):
            return f"not an image ({type(image).__name__})"
        if image.dtype != np.uint8:
            return f"pixel type {image.dtype}, not uint8"
        if image.ndim != 2:
            return f"{image.ndim} dimensions, not a grey image"
        if self.shape is not None and image.shape != self.shape:
            return f"size {image.shape[1]}x{image.shape[0]}, not {self.shape[1]}x{self.shape[0]}"
        return ""

    async def caught_up(self, limit_s: float) -> bool:
        """The worker task (not lockstep): wait until every frame the camera has delivered
        is processed; False if that has not happened after `limit_s` or the worker ended."""

        def check() -> Any:
            latest = self.camera.latest()
            if latest is None or latest.seq <= self.processed_seq:
                return True
            if self._task is not None and self._task.done():
                return False
            return KEEP_WAITING

        return bool(await self._progress.wait(check, limit_s))

    def take(self) -> list[tuple[float, float, VOEstimate]]:
        out, self.results = self.results, []
        return out

    async def stop(self) -> None:
        # Cancelled until it has ended: a cancel can be lost inside a library's wait (Python
        # 3.11's wait_for), and one lost cancel must not keep the run from ending.
        while self._task is not None and not self._task.done():
            self._task.cancel()
            await asyncio.wait((self._task,), timeout=0.5)
        if self._task is not None:
            await asyncio.gather(self._task, return_exceptions=True)
