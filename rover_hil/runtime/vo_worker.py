"""Visual odometry off the loops: the camera's frames, pair by pair, through
rover_hil.estimation.visual_odometry.estimate_motion in a worker thread (OpenCV releases the
GIL); the sensor loop takes the increments each cycle (rover_hil/runtime/bridge.py). In
lockstep the sensor step runs each frame's estimate itself: it waits for it anyway.

In real time the worker is one dedicated thread that the camera hands each frame to
(CameraSource.add_listener), not an asyncio task with run_in_executor: a frame then costs
one thread wake (this thread's) instead of two event-loop wakes (the frame, the result) and
a wake of whichever of the default pool's threads comes next, cold (docs/PERFORMANCE.md,
"Round 4: fewer wakes in real time"). What the thread shares with the loop (the gyro rates
fed, the results, the frames for `on_frame`) passes under one lock; `on_frame` (the
recorder's) is called in the loop's thread, from take().
"""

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
        self._thread: threading.Thread | None = None
        # Shared by the worker thread and the loop: _gyro_rates, results, _seen; and the
        # thread's wake-up (_newest, _stopping), so that a stop cannot slip between its check
        # and its wait.
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._newest: Any = None  # the newest frame the camera handed over
        self._stopping = False
        self._seen: list[Any] = []  # frames begun in the thread, for on_frame in take()
        self.error: BaseException | None = None  # what ended the worker thread, if anything
        self._progress = ThreadWaiters(threading.Lock())

    def start(self) -> None:
        if self.lockstep:  # the sensor step calls process_delivered()
            return
        self._newest = self.camera.latest()  # a frame delivered before the start counts
        self.camera.add_listener(self._frame_arrived)
        self._thread = threading.Thread(target=self._run, name="vo-worker", daemon=True)
        self._thread.start()

    def feed_gyro(self, yaw_rate_rad_s: float) -> None:
        """A new gyro sample of the sensor loop (raw rate, rad/s)."""
        with self._lock:
            self._gyro_rates.append(float(yaw_rate_rad_s))

    def _gyro_dyaw(self, span_s: float) -> float | None:
        with self._lock:
            rates, self._gyro_rates = self._gyro_rates, []
        if not rates or span_s <= 0:
            return None  # no gyro sample in the interval: nothing to agree with
        return sum(rates) / len(rates) * span_s

    def _frame_arrived(self, frame: Any) -> None:
        """The camera's thread: a new frame (only the newest is kept, as the camera does)."""
        with self._lock:
            self._newest = frame
            self._arrived.notify()

    def _run(self) -> None:
        try:
            while True:
                with self._lock:
                    while not self._stopping and (
                        self._newest is None or self._newest.seq <= self.processed_seq
                    ):
                        self._arrived.wait()
                    if self._stopping:
                        return
                    frame = self._newest
                pair = self._begin(frame)
                if pair is None:
                    continue
                span, args = pair
                w0 = time.perf_counter()
                self._end(frame, span, estimate_motion(*args), w0)
        except Exception as e:  # as the task it replaces: VO ends, the run goes on without
            self.error = e
            log.error("visual odometry worker failed: %s", e)
        finally:
            self._progress.wake_all()  # a caller of caught_up() learns that the worker ended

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
            with self._lock:
                self._gyro_rates = []
            self._done(frame.seq)
            return None
        if self.on_frame is not None:
            if self._thread is None:
                self.on_frame(frame)
            else:  # the recorder is the loop's: take() calls it there
                with self._lock:
                    self._seen.append(frame)
        if self._prev is None:
            with self._lock:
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
        with self._lock:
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
            if self._thread is not None and not self._thread.is_alive():
                return False
            return KEEP_WAITING

        return bool(await self._progress.wait(check, limit_s))

    def take(self) -> list[tuple[float, float, VOEstimate]]:
        """The increments since the last call; the frames the worker thread began since then
        go to on_frame first (in this, the loop's, thread)."""
        with self._lock:
            out, self.results = self.results, []
            seen, self._seen = self._seen, []
        for frame in seen:
            self.on_frame(frame)  # type: ignore[misc]  (only queued with an on_frame)
        return out

    async def stop(self) -> None:
        """Ends the worker thread: at once when it waits for a frame, after the estimate it
        is in otherwise (waited for in a helper thread, not in the loop)."""
        thread = self._thread
        if thread is None:
            return
        self.camera.remove_listener(self._frame_arrived)
        with self._lock:
            self._stopping = True
            self._arrived.notify()
        await asyncio.to_thread(thread.join)
