"""Camera sources behind one interface: V4L2, the simulator's Unix socket or in-process slot.

Every source keeps only the LATEST frame (no queue of stale frames): `latest()` returns it
without blocking, `await wait_newer(after_seq, timeout_s)` waits for a frame newer than the
one the caller already has. Capture runs in a dedicated thread per source; waiting asyncio
tasks are woken with call_soon_threadsafe, so nothing blocks the event loop. A consumer with
a thread of its own (the VO worker) takes each frame through `add_listener(fn)` instead: fn
runs in the delivering thread, so the frame reaches that thread without a wake of the event
loop on the way (docs/PERFORMANCE.md, "Round 4: fewer wakes in real time").

Images are 2-D uint8 grey, axes as in docs/protocol.md "Camera socket" (columns = body +x,
rows = body -y). Timestamps are seconds: the driver's (V4L2 buffer time, CLOCK_MONOTONIC on
most drivers) or the simulator's clock (socket, in-process).
"""

from __future__ import annotations

import abc
import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.camera_frames import CameraError, Frame, FrameDecoder
from drivers.thread_waiters import KEEP_WAITING, ThreadWaiters
from rover_hil.sections import Camera as CameraConfig

log = logging.getLogger(__name__)

__all__ = ["CameraSource", "InProcessCamera", "SocketCamera", "V4L2Camera"]


# ----------------------------------------------------------------------------- latest slot
class _LatestSlot:
    """Thread-safe holder of the newest frame with asyncio waiters."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self._error: CameraError | None = None
        self._waiters = ThreadWaiters(self._lock)
        self._listeners: tuple[Callable[[Frame], None], ...] = ()  # replaced, never changed

    def put(self, frame: Frame) -> None:
        with self._lock:
            self._frame = frame
            listeners = self._listeners
        for fn in listeners:
            try:
                fn(frame)
            except Exception as e:  # a consumer's failure must not stop the capture
                log.warning("camera frame listener %r failed: %s", fn, e)
        self._waiters.wake_all()

    def add_listener(self, fn: Callable[[Frame], None]) -> None:
        with self._lock:
            self._listeners = (*self._listeners, fn)

    def remove_listener(self, fn: Callable[[Frame], None]) -> None:
        with self._lock:
            self._listeners = tuple(f for f in self._listeners if f is not fn)

    def fail(self, error: CameraError) -> None:
        with self._lock:
            self._error = error
        self._waiters.wake_all()

    @property
    def error(self) -> CameraError | None:
        return self._error

    def latest(self) -> Frame | None:
        with self._lock:
            return self._frame

    async def wait_newer(self, after_seq: int, timeout_s: float) -> Frame | None:
        def check() -> Frame | None:
            f = self._frame
            if f is not None and f.seq > after_seq:
                return f
            if self._error is not None:
                raise self._error
            return KEEP_WAITING

        return await self._waiters.wait(check, timeout_s)


# ----------------------------------------------------------------------------- interface
class CameraSource(abc.ABC):
    """One camera. start() before use; close() is idempotent."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._slot = _LatestSlot()

    @abc.abstractmethod
    def start(self) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first one."""
        return self._slot.latest()

    def add_listener(self, fn: Callable[[Frame], None]) -> None:
        """Call fn(frame) with every new frame, in the thread that delivers it (keep it
        short: it delays the capture); an exception it raises is logged, not raised."""
        self._slot.add_listener(fn)

    def remove_listener(self, fn: Callable[[Frame], None]) -> None:
        self._slot.remove_listener(fn)

    async def wait_newer(self, after_seq: int, timeout_s: float) -> Frame | None:
        """The first frame with seq > after_seq, or None after timeout_s.

        Raises CameraError if the source has failed (device gone, connection closed)."""
        return await self._slot.wait_newer(after_seq, timeout_s)

    @property
    def error(self) -> CameraError | None:
        """Why the source stopped, if it did."""
        return self._slot.error

    def __enter__(self) -> CameraSource:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _to_gray(img: np.ndarray) -> np.ndarray:
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    return img


# ----------------------------------------------------------------------------- in-process
class InProcessCamera(CameraSource):
    """The simulator's frames handed over in the same process (push() is a FrameSink)."""

    def __init__(self, name: str = "in-process camera") -> None:
        super().__init__(name)
        self._seq = 0
        self._lock = threading.Lock()

    def start(self) -> None:
        pass  # nothing to open: frames arrive through push()

    def close(self) -> None:
        pass

    def push(self, image: np.ndarray, timestamp_s: float, seq: int | None = None) -> Frame:
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError(f"{self.name}: frame must be a 2-D uint8 image")
        with self._lock:
            self._seq = self._seq + 1 if seq is None else seq
            frame = Frame(image, float(timestamp_s), self._seq)
        self._slot.put(frame)
        return frame


# ----------------------------------------------------------------------------- V4L2
class V4L2Camera(CameraSource):
    """A V4L2 device through cv2.VideoCapture, grabbed continuously in its own thread.

    The driver queues buffers (4 by default); a reader slower than the camera would get
    frames up to ~133 ms old, so the thread grabs every frame and keeps only the newest,
    with the driver's buffer timestamp (CAP_PROP_POS_MSEC).
    """

    # A device that fails this many grabs in a row is declared lost.
    MAX_CONSECUTIVE_FAILURES = 30

    def __init__(
        self,
        device: str,
        width_px: int,
        height_px: int,
        fps: float,
        buffer_size: int = 1,
        capture_factory: Callable[..., Any] | None = None,
    ) -> None:
        super().__init__(f"camera {device}")
        self.device = device
        self.width_px, self.height_px, self.fps = width_px, height_px, fps
        self.buffer_size = buffer_size
        self._factory = capture_factory or cv2.VideoCapture
        self._cap: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self.frames_captured = 0
        self.grab_failures = 0

    @classmethod
    def from_config(cls, cam: CameraConfig, **kw: Any) -> V4L2Camera:
        """The camera of config/sensors.yaml `camera:` (device, size, rate)."""
        return cls(cam.device, cam.width_px, cam.height_px, cam.fps, **kw)

    def start(self) -> None:
        target: int | str = int(self.device) if self.device.isdigit() else self.device
        cap = self._factory(target, cv2.CAP_V4L2)
        if cap is None or not cap.isOpened():
            raise CameraError(f"{self.name}: cannot open")
        self._cap = cap
        self._configure(cap)
        self._thread = threading.Thread(target=self._run, name=f"capture {self.name}", daemon=True)
        self._thread.start()

    def _configure(self, cap: Any) -> None:
        cap.set(cv2.CAP_PROP_BUFFERSIZE, self.buffer_size)
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height_px)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if (w, h) != (self.width_px, self.height_px):
            cap.release()
            raise CameraError(
                f"{self.name}: delivers {w}x{h}, config sensors.camera wants "
                f"{self.width_px}x{self.height_px}"
            )

    @staticmethod
    def _timestamp(cap: Any) -> float:
        ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        # Some backends report 0 / -1 when they have no buffer time: use our monotonic clock.
        return ms / 1000.0 if ms and ms > 0 else time.monotonic()

    def _run(self) -> None:
        cap = self._cap
        failures = 0
        while not self._stop.is_set():
            if not cap.grab():
                failures += 1
                self.grab_failures += 1
                if failures >= self.MAX_CONSECUTIVE_FAILURES:
                    self._slot.fail(
                        CameraError(f"{self.name}: {failures} grabs failed in a row (device lost?)")
                    )
                    return
                time.sleep(0.005)  # a device hiccup: retry shortly, do not spin
                continue
            failures = 0
            ok, img = cap.retrieve()
            if not ok or img is None:
                self.grab_failures += 1
                continue
            ts = self._timestamp(cap)
            self._seq += 1
            self.frames_captured += 1
            self._slot.put(Frame(_to_gray(img), ts, self._seq))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class SocketCamera(CameraSource):
    """Client of the simulator's frame server on a Unix socket (docs/protocol.md)."""

    RECV_BYTES = 1 << 18

    def __init__(self, path: str | Path, connect_timeout_s: float = 2.0) -> None:
        super().__init__(f"camera socket {path}")
        self.path = Path(path)
        self.connect_timeout_s = connect_timeout_s
        self.decoder = FrameDecoder()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._closing = False

    def start(self) -> None:
        deadline = time.monotonic() + self.connect_timeout_s
        while True:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.connect(str(self.path))
                break
            except (FileNotFoundError, ConnectionRefusedError) as e:
                s.close()
                if time.monotonic() >= deadline:
                    raise CameraError(
                        f"{self.name}: cannot connect within {self.connect_timeout_s:g} s "
                        f"({e.strerror})"
                    ) from None
                time.sleep(0.02)  # the simulator may still be starting
        self._sock = s
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        assert self._sock is not None
        sock = self._sock
        while True:
            try:
                data = sock.recv(self.RECV_BYTES)
            except OSError as e:
                if not self._closing:
                    self._slot.fail(CameraError(f"{self.name}: receive failed ({e})"))
                return
            if not data:
                if not self._closing:
                    err = self.decoder.eof_error()
                    msg = f"{err}" if err else f"{self.name}: server closed the connection"
                    self._slot.fail(CameraError(msg) if err is None else err)
                return
            for frame in self.decoder.feed(data):
                self._slot.put(frame)

    @property
    def protocol_errors(self) -> int:
        return self.decoder.errors

    def close(self) -> None:
        self._closing = True
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_RDWR)
            self._sock.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._sock = None
