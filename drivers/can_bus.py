"""The python-can layer under canopen, shared by the master and the emulated drives.

- `open_bus`: a python-can bus from a bus profile (config/bus/NAME.yaml), any interface.
- `gate_canopen`: only classic CAN data frames with 11-bit identifiers reach a canopen
  Network. canopen dispatches on the arbitration ID alone, so a 29-bit J1939 frame with ID 0
  would be taken for an NMT command; remote and FD frames are no CANopen (CiA 301) either.
- `connect_network`: canopen's Network.connect(); on the in-process interface, optionally
  with every frame for it dispatched in the thread that sent it (lockstep: no hand-off).
- `PeriodicFrames`: periodic frames (heartbeats). Where the bus has a kernel timer (SocketCAN's
  broadcast manager) that sends them; elsewhere one schedule is served by a timer thread
  and, when that thread is late, by the caller's own periodic path (the SYNC path): never both.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import can

from drivers.can_inprocess import InProcessBus
from rover_hil.sections import BusConfig
from rover_hil.validate import ConfigError

log = logging.getLogger(__name__)

# Interfaces whose bitrate is set outside the process (ip link for SocketCAN): passing one
# to python-can would be ignored or rejected, so it is left out.
_NO_BITRATE = frozenset({"socketcan", "virtual", "inprocess", "localbus"})


class BusOpenError(ConfigError):
    """The bus of a profile cannot be opened: one line naming the profile, which the CLIs
    report as every configuration problem (exit code 2); no caller re-wraps it."""


def open_bus(bus_cfg: BusConfig, **extra: object) -> can.BusABC:
    """A python-can bus for `bus_cfg`; `extra` goes to can.Bus (e.g. receive_own_messages)."""
    kwargs: dict[str, object] = {"interface": bus_cfg.interface, "channel": bus_cfg.channel}
    if bus_cfg.interface not in _NO_BITRATE:
        kwargs["bitrate"] = bus_cfg.bitrate
    kwargs.update(extra)
    try:
        return can.Bus(**kwargs)  # type: ignore[arg-type]
    except (can.CanError, OSError, ImportError, ValueError) as e:
        detail = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise BusOpenError(
            f"bus profile {bus_cfg.name!r}: cannot open {bus_cfg.interface} channel "
            f"{bus_cfg.channel!r}: {detail}"
        ) from None


def is_canopen_frame(msg: can.Message) -> bool:
    """A classic CAN data frame with an 11-bit identifier: the only kind CiA 301 uses here."""
    return not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd)


class _Gate(can.Listener):
    """canopen's MessageListener with the frame kind checked first. A failing callback is
    logged as one line naming the frame (canopen's own listener logs only the exception)."""

    def __init__(self, network, on_foreign: Callable[[can.Message], None] | None) -> None:  # noqa: ANN001
        self.network = network
        self.on_foreign = on_foreign

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            if self.on_foreign is not None:
                self.on_foreign(msg)
            return
        try:
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        except Exception as e:  # a bad frame must not stop the receive thread
            log.warning("frame 0x%03X %s: %s", msg.arbitration_id, bytes(msg.data).hex(), e)

    # The Notifier calls the listener itself: Listener.__call__ would only add a Python call
    # per frame (docs/PERFORMANCE.md, "Round 3: the bridge's CPU in real time").
    __call__ = on_message_received

    def stop(self) -> None:
        pass


def gate_canopen(network, on_foreign: Callable[[can.Message], None] | None = None) -> None:  # noqa: ANN001
    """Make `network` (a canopen Network, before connect()) see CANopen frames only; other
    frames go to `on_foreign`. canopen builds its Notifier from `network.listeners`."""
    if network.notifier is not None:
        raise RuntimeError("gate_canopen must be called before Network.connect()")
    network.listeners = [_Gate(network, on_foreign)]


def connect_network(network, in_sender_thread: bool = False) -> bool:  # noqa: ANN001
    """`network.connect()` (a canopen Network on a given bus). With `in_sender_thread` and a
    bus that can (the `inprocess` interface), the frames for this network are dispatched to
    its Notifier's listeners by the thread that sent them, before that send returns: a
    lockstep SYNC is then answered, and the answers handled, in the master's own thread.
    True if so; on any other bus (or without the flag) the Notifier's thread dispatches."""
    bus = network.bus
    able = in_sender_thread and isinstance(bus, InProcessBus)
    if able:
        bus.hold()  # before the Notifier's thread starts: it never gets a frame
    network.connect()  # the bus is given: this only makes the bus's one Notifier
    if able:
        bus.dispatch_in_sender(network.notifier.listeners)
    return able


def disconnect_network(network) -> None:  # noqa: ANN001
    """Stop the network's Notifier (its listeners' stop()); frames queue on the bus again.
    On the in-process bus its thread is woken rather than left to finish its recv time-out."""
    bus = network.bus
    inprocess = isinstance(bus, InProcessBus)
    if inprocess:
        bus.dispatch_in_sender(None)
    if network.notifier is not None:
        if inprocess:
            bus.interrupt_recv()
        try:
            network.notifier.stop(1.0)
        finally:
            if inprocess:
                bus.resume_recv()


class PeriodicTask:
    """One periodic frame of a PeriodicFrames schedule (canopen's PeriodicMessageTask API:
    stop(), update()). Once handed to the kernel's timer, it forwards both there."""

    __slots__ = ("owner", "can_id", "data", "period", "due", "stopped", "kernel")

    def __init__(self, owner: PeriodicFrames, can_id: int, data: bytes, period: float, due: float):
        self.owner = owner
        self.can_id = can_id
        self.data = data
        self.period = period
        self.due = due
        self.stopped = False
        self.kernel: can.broadcastmanager.CyclicSendTaskABC | None = None

    def stop(self) -> None:
        self.owner._remove(self)

    def update(self, data: bytes) -> None:
        """New payload from the next frame on; the phase is kept."""
        with self.owner._lock:
            if bytes(data) == self.data:
                return
            self.data = bytes(data)
            if self.kernel is not None:
                msg = can.Message(arbitration_id=self.can_id, data=self.data, is_extended_id=False)
                self.kernel.modify_data(msg)  # type: ignore[attr-defined]


def _has_kernel_timer(bus: can.BusABC) -> bool:
    """Whether the bus's send_periodic is a kernel timer (SocketCAN's broadcast manager), not
    python-can's fallback of a thread per task (which starves with the process)."""
    probe = can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False)
    try:
        task = bus.send_periodic(probe, 1.0, store_task=False, autostart=False)
    except (can.CanError, OSError, NotImplementedError, ValueError):
        return False
    # not started, so there is nothing to stop
    return hasattr(task, "modify_data") and not isinstance(
        task, can.broadcastmanager.ThreadBasedCyclicSendTask
    )


class PeriodicFrames:
    """Periodic frames on one schedule: a timer thread sends each frame when due;
    `poll_late()` (called from another periodic path) sends those the thread has not sent
    `grace_s` after their due time. A frame is sent once per period whoever sends it, and
    never sooner than half a period after the previous one, so a consumer sees the configured
    period. With `bus` given and a kernel timer behind its send_periodic (SocketCAN), the
    first frame is sent by starting that timer (Linux's broadcast manager sends a frame when
    its timer starts), which then sends the rest: a starved Python process cannot delay them."""

    def __init__(
        self,
        send: Callable[[int, bytes], None],
        name: str,
        grace_s: float = 0.005,
        bus: can.BusABC | None = None,
    ):
        self._bus = bus if bus is not None and _has_kernel_timer(bus) else None
        self._send = send
        self._grace = grace_s
        self._tasks: list[PeriodicTask] = []  # on our schedule
        self._kernel: list[PeriodicTask] = []  # handed to the kernel's timer
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._next = float("inf")  # earliest due time of any task (read without the lock)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def kernel_timed(self) -> bool:
        return self._bus is not None

    def add(self, can_id: int, data: bytes, period: float) -> PeriodicTask:
        """Send `data` on `can_id` every `period` s, the first one a period from now."""
        if period <= 0:
            raise ValueError(f"period must be > 0 (got {period})")
        due = time.monotonic() + period
        task = PeriodicTask(self, can_id, bytes(data), period, due)
        with self._lock:
            self._tasks.append(task)
            self._next = min(self._next, due)
            self._wake.notify()
        return task

    def _remove(self, task: PeriodicTask) -> None:
        with self._lock:
            task.stopped = True
            if task.kernel is not None:
                task.kernel.stop()
                task.kernel = None
                self._kernel.remove(task)
            if task in self._tasks:
                self._tasks.remove(task)
            self._next = min((t.due for t in self._tasks), default=float("inf"))

    def poll_late(self, now: float | None = None) -> None:
        """Send the frames that are more than `grace_s` overdue (cheap when none is)."""
        now = time.monotonic() if now is None else now
        if now < self._next + self._grace:
            return
        self._send_due(now, self._grace)

    def _send_due(self, now: float, late_by: float) -> None:
        # Sent under the lock and the next due time taken from when the frame went out: a
        # sender descheduled between deciding and sending (a starved thread) cannot let the
        # other one put the next beat right behind a late one.
        with self._lock:
            for t in list(self._tasks):
                if now < t.due + late_by:
                    continue
                try:
                    if self._bus is not None:
                        msg = can.Message(
                            arbitration_id=t.can_id, data=t.data, is_extended_id=False
                        )
                        t.kernel = self._bus.send_periodic(msg, t.period, store_task=False)
                        self._tasks.remove(t)  # the kernel sends from here on
                        self._kernel.append(t)
                        continue
                    self._send(t.can_id, t.data)
                except (can.CanError, OSError, RuntimeError, ValueError) as e:
                    log.warning("periodic frame 0x%03X not sent: %s", t.can_id, e)
                now = time.monotonic()
                t.due = max(t.due + t.period, now + 0.5 * t.period)
            self._next = min((t.due for t in self._tasks), default=float("inf"))

    def _run(self) -> None:
        while True:
            with self._lock:
                if self._closed:
                    return
                wait = self._next - time.monotonic()
                if wait > 0:
                    self._wake.wait(min(wait, 1.0))
                    continue
            self._send_due(time.monotonic(), 0.0)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            for t in self._kernel:
                t.kernel.stop()  # type: ignore[union-attr]
                t.kernel = None
            self._kernel.clear()
            self._tasks.clear()
            self._next = float("inf")
            self._wake.notify()
        self._thread.join(timeout=1.0)
