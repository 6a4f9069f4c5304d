"""The seam between the runtime and whatever is at the far end of the wires.

The bridge, the drive session and the bench talk to a `RoverIO`: typed protocols for the
motors (targets out, feedback in, each node's answer marked fresh or not), the serial
sensors (yaw gyro, inclinometers), the camera (frames stamped by their driver) and one
lifetime, `async with io:`. Which far end it is (the rover's own drives and sensors, or an
emulation of them speaking the same protocols) is decided once, by the builders of
`rover_hil/backends.py`; nothing in the runtime asks. As in ros2_control, the loop owns
the timing and calls read and write on whatever hardware the configuration names.

`truth` is an optional tap on the true state, offered only by a far end that knows it.
Only telemetry and the end-of-run scoring read it; the estimator and the controller never
see it (they get sensor frames and estimates only).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import can
import numpy as np

from drivers.camera_frames import Frame
from drivers.motors import MotorEvent, MotorFeedback
from drivers.serial_frames import GyroSample, InclinometerSample
from drivers.thread_waiters import KEEP_WAITING, ThreadWaiters
from rover_hil.faults import FaultSpec

log = logging.getLogger(__name__)

T = TypeVar("T", covariant=True)


class Motors(Protocol):
    """The eight drives: one SYNC out, every node's answer in (drivers.motors)."""

    frame_errors: dict[str, int]

    async def start(self) -> None: ...
    def sync(self) -> None: ...
    async def wait_feedback(self, timeout_s: float) -> MotorFeedback: ...
    @property
    def sync_count(self) -> int: ...
    async def wait_received(self, n_frames: int, limit_s: float) -> MotorFeedback | None: ...
    def feedback(self) -> MotorFeedback: ...
    def set_targets(self, steering_rad: np.ndarray, wheel_rate_rad_s: np.ndarray) -> None: ...
    def drain_events(self) -> list[MotorEvent]: ...
    async def enable(self, node_id: int) -> None: ...
    def identity(self, node_id: int) -> tuple[int, int, int, int] | None: ...
    def suspend_heartbeat(self) -> None: ...
    def add_listener(self, listener: can.Listener) -> None: ...
    async def safe_stop(self) -> None: ...
    async def close(self) -> None: ...


class SerialSensor(Protocol[T]):
    """One serial line's decoded samples, newest kept (drivers.serial_sensors)."""

    @property
    def count(self) -> int: ...
    def latest(self) -> T | None: ...
    async def wait_newer(self, after_count: int, timeout_s: float) -> T | None: ...
    async def wait_bytes(self, n_bytes: int, limit_s: float) -> bool: ...
    @property
    def stats(self) -> dict[str, Any]: ...
    def close(self) -> None: ...


class Camera(Protocol):
    """Grey frames with the driver's timestamp, newest kept (drivers/camera.py)."""

    def latest(self) -> Frame | None: ...
    async def wait_newer(self, after_seq: int, timeout_s: float) -> Frame | None: ...
    def add_listener(self, fn: Callable[[Frame], None]) -> None: ...  # the VO worker's thread
    def remove_listener(self, fn: Callable[[Frame], None]) -> None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class CycleMark:
    """Lockstep: the far end's word that it has answered the SYNC it saw as number `sync`
    (1, 2, ...): by then it had sent `frames` CAN frames in all (every frame of this cycle
    among them) and written `serial_bytes[name]` bytes to each serial line in all."""

    sync: int
    frames: int
    serial_bytes: dict[str, int]


class CycleMarks:
    """Lockstep hand-over of CycleMarks, from the far end's thread to the runtime's event
    loop. The runtime waits for the mark of the SYNC it sent, then for exactly the frames and
    bytes the mark names: no wait depends on how fast the host is. Only `limit_s`, a safety
    limit far beyond any cycle (config lockstep_stall_limit_s), ends a wait without it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._marks: dict[int, CycleMark] = {}
        self._waiters = ThreadWaiters(self._lock)

    def mark(self, m: CycleMark) -> None:
        """The far end's thread: SYNC `m.sync` is answered."""
        with self._lock:
            self._marks[m.sync] = m
        self._waiters.wake_all()

    async def wait(self, sync: int, limit_s: float) -> CycleMark | None:
        """The mark of SYNC number `sync` (older marks are dropped), None after `limit_s`."""
        with self._lock:
            for old in [k for k in self._marks if k < sync]:
                del self._marks[old]
        return await self._waiters.wait(lambda: self._marks.get(sync, KEEP_WAITING), limit_s)


# The true state at the far end: t_s, x_m, y_m, yaw_rad, slip_ratio, slip_angle_rad, ...
TruthTap = Callable[[], dict]


class RoverIO:
    """The far end as the runtime sees it. Built (not yet open) by a builder of
    rover_hil/backends.py; `async with io:` opens every wire and closes them again in
    reverse order, whatever happened in between. Bring-up of the drives (NMT, CiA 402) is
    the user's step: `await io.motors.start()` inside the block.

    - `lockstep`: the far end advances only on SYNC, so the loops may run on simulated
      time; False: the wall clock. A lockstep far end reports each answered SYNC on
      `cycle_marks` (CycleMark), so that the loops wait for events, not for time.
    - `far_end`: what the run's summary and reports say about the far end (always the same
      keys; None where it does not apply).
    - `faults`: the faults the far end injects (empty where it injects none).
    """

    motors: Motors
    gyro: SerialSensor[GyroSample] | None
    inclinometer: SerialSensor[InclinometerSample] | None
    camera: Camera | None
    truth: TruthTap | None

    def __init__(
        self, *, lockstep: bool, far_end: dict[str, Any], faults: Sequence[FaultSpec] = ()
    ) -> None:
        self.lockstep = lockstep
        self.cycle_marks: CycleMarks | None = CycleMarks() if lockstep else None
        self.far_end = dict(far_end)
        self.faults = tuple(faults)
        self.gyro = self.inclinometer = None
        self.camera = None
        self.truth = None
        self._listeners: list[can.Listener] = []
        self._stack: contextlib.AsyncExitStack | None = None

    # ----------------------------------------------------------------- what a builder fills
    async def _open(self, stack: contextlib.AsyncExitStack) -> None:
        """Open the far end, the wires and the drivers; register each close on `stack`."""
        raise NotImplementedError

    def _new_motors(self, stack: contextlib.AsyncExitStack) -> Motors:
        """A master on a newly opened bus (its shutdown registered on `stack`)."""
        raise NotImplementedError

    # ----------------------------------------------------------------- lifetime
    async def __aenter__(self) -> RoverIO:
        stack = contextlib.AsyncExitStack()
        try:
            await self._open(stack)
            self.motors = self._new_motors(stack)
        except BaseException:
            await stack.aclose()
            raise
        self._stack = stack
        return self

    async def __aexit__(self, *exc: object) -> None:
        stack, self._stack = self._stack, None
        if stack is not None:
            await stack.aclose()

    def add_can_listener(self, listener: can.Listener) -> None:
        """Tap every frame of the master's bus (can.log), this master's and later ones'."""
        self._listeners.append(listener)
        if getattr(self, "motors", None) is not None:
            self.motors.add_listener(listener)

    async def restart_motors(self) -> Motors:
        """Close the master and bring up a new one on a fresh bus (the bench's heartbeat
        recovery: the master's heartbeat only comes back with a master restart). The new
        master is not started yet."""
        if self._stack is None:
            raise RuntimeError("restart_motors: the RoverIO is not open")
        await self.motors.close()
        self.motors = self._new_motors(self._stack)
        return self.motors

    def _with_listeners(self, motors: Motors) -> Motors:
        for listener in self._listeners:
            motors.add_listener(listener)
        return motors


def closing(
    stack: contextlib.AsyncExitStack, what: str, close: Callable[[], Awaitable[None] | None]
) -> None:
    """Register `close` on `stack`; its failure is logged, never raised: closing one part
    must neither hide why the run ended nor leave the other parts open."""

    async def run() -> None:
        try:
            result = close()
            if result is not None:
                await result
        except Exception as e:
            log.warning("%s: %s", what, e)

    stack.push_async_callback(run)
