"""`inprocess`: a python-can interface for buses that live in one Python process (the bridge
and the built-in simulator), registered through python-can's `can.interface` entry point
(pyproject.toml), so `can.Bus(interface="inprocess", channel=...)` opens it and canopen, the
Notifier and the loggers use it as any other python-can bus.

Why not python-can's `virtual`: it deep-copies every frame once per receiver and hands it
over through a `queue.Queue` (a Python-level Condition per put and get); in the accelerated
simulation that was about a tenth of a SYNC cycle's CPU (docs/PERFORMANCE.md). Here a sent
frame is copied once into a `SharedFrame` that every receiver gets (the same object), through
a `queue.SimpleQueue` (C, no Python-level locking).

Frames shared between receivers must not change: a `SharedFrame` is a `can.Message` whose
attributes cannot be set (AttributeError) and whose `data` is `bytes`, not `bytearray`
(TypeError on item assignment). A receiver that wants to change a frame copies it first
(`copy.copy(frame)` gives a plain, mutable `can.Message`). The sender's own Message is never
kept, so it may reuse it after send(). python-can states no contract here; its maintainers
see a received Message as immutable (python-can PR #779), but code that receives, changes and
resends one exists (issue #1736): on this bus it fails at once, with the remedy named.

Semantics otherwise as `virtual`: every other bus on the channel receives each frame, in
send order per sender, with `is_rx` True, `channel` the channel and `timestamp` the time of
send() (unless `preserve_timestamps`); with `receive_own_messages` the sender gets its own
copy with `is_rx` False (before the others: an answer to a frame is never received before the
frame itself). No arbitration, no bitrate, no error frames, unbounded queues.

An own copy does not wake a recv() that is already waiting (the master's receive thread woke
for its own SYNC, then again for the drives' answers: a wake of 30-90 us of CPU per cycle for
a frame that only the can.log tap reads; docs/PERFORMANCE.md, "Round 4: fewer wakes in real
time"): it is received before the next frame of another node, which wakes the reader, or at
that wait's time-out, whichever comes first; a recv() that starts later gets it at once.
Received order is as above. Frames of other nodes are never held back.

Dispatch in the sender's thread (`hold()`, then `dispatch_in_sender(listeners)`): instead of
waiting in the queue for recv() (a Notifier thread), each frame for this bus is handed to
`listeners` (a Notifier's) by the thread that sent it, before its send() returns; one frame at
a time, in queue order, under this bus's dispatch lock (as a Notifier thread would). A
lockstep simulation uses it: the master's SYNC is then answered, and the answers handled, in
the master's own thread, with no thread hand-off (drivers/can_bus.connect_dispatching). A
listener's exception goes to its `on_error` and the log, never to the sender.

Stopping a Notifier without waiting out its receive time-out (`interrupt_recv()`, then
`notifier.stop()`, then `resume_recv()`; drivers/can_bus.disconnect_network): a python-can
Notifier thread checks for its stop only between two recv(timeout) calls, so its stop()
waited up to one time-out (canopen's NOTIFIER_CYCLE, 0.05 s here) per bus, twice per drive
(the master's and the simulated drives'). While interrupted, recv() returns None at once (a
recv() already waiting is woken); frames stay queued for the next reader.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import can
from can.typechecking import Channel

log = logging.getLogger(__name__)

# Message's slot setters, bound once per field: SharedFrame refuses __setattr__, so
# shared_frame() fills it through these (the alike lines below are one per field, named so
# that a frame costs no dict lookups).
_FIELDS = can.Message.__slots__[1:]  # all but __weakref__
_set = {name: getattr(can.Message, name).__set__ for name in _FIELDS}
_set_timestamp = _set["timestamp"]
_set_arbitration_id = _set["arbitration_id"]
_set_is_extended_id = _set["is_extended_id"]
_set_is_remote_frame = _set["is_remote_frame"]
_set_is_error_frame = _set["is_error_frame"]
_set_channel = _set["channel"]
_set_dlc = _set["dlc"]
_set_data = _set["data"]
_set_is_fd = _set["is_fd"]
_set_is_rx = _set["is_rx"]
_set_bitrate_switch = _set["bitrate_switch"]
_set_error_state_indicator = _set["error_state_indicator"]
_WAKE = object()  # queued by interrupt_recv(): never a frame, never dispatched
_INTERRUPTED_POLL_S = 0.0005  # recv() while interrupted: a short sleep, not a busy loop


class _Interrupted(Exception):
    """Raised out of _recv_internal to end BusABC.recv()'s wait loop early."""


class SharedFrame(can.Message):
    """A received frame that several receivers share: read-only (see the module docstring)."""

    __slots__ = ()

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(
            f"a frame of the inprocess bus is shared by its receivers and cannot be changed "
            f"(set {name!r}): copy.copy() it first"
        )

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"a frame of the inprocess bus cannot be changed (del {name!r})")


def shared_frame(msg: can.Message, timestamp: float, channel: Channel, is_rx: bool) -> SharedFrame:
    """A SharedFrame with `msg`'s content (data copied into bytes)."""
    f = object.__new__(SharedFrame)
    _set_timestamp(f, timestamp)
    _set_arbitration_id(f, msg.arbitration_id)
    _set_is_extended_id(f, msg.is_extended_id)
    _set_is_remote_frame(f, msg.is_remote_frame)
    _set_is_error_frame(f, msg.is_error_frame)
    _set_channel(f, channel)
    data = msg.data
    data = b"" if data is None or msg.is_remote_frame else bytes(data)
    _set_data(f, data)
    _set_dlc(f, msg.dlc if msg.dlc is not None else len(data))
    _set_is_fd(f, msg.is_fd)
    _set_is_rx(f, is_rx)
    _set_bitrate_switch(f, msg.bitrate_switch)
    _set_error_state_indicator(f, msg.error_state_indicator)
    return f


# channel -> the buses on it; replaced (never changed in place) under _lock, so that send()
# reads a consistent tuple without taking the lock
_channels: dict[Channel, tuple[InProcessBus, ...]] = {}
_lock = threading.Lock()


class InProcessBus(can.BusABC):
    """One node's connection to an in-process channel (any hashable name)."""

    def __init__(
        self,
        channel: Channel = "inprocess",
        receive_own_messages: bool = False,
        preserve_timestamps: bool = False,
        **kwargs: Any,
    ) -> None:
        kwargs.pop("bitrate", None)  # no wire: nothing to set (accepted as virtual does)
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_id = channel
        self.channel_info = f"in-process bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._can_protocol = can.CanProtocol.CAN_20
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()  # SharedFrame or _WAKE
        self._open = True
        self._wake = threading.Event()  # set: a held recv() returns (shutdown, interrupt)
        self._interrupted = False
        # hold() / dispatch_in_sender(): recv() gets nothing; senders dispatch to _listeners
        self._held = False
        self._listeners: Sequence[Callable[[can.Message], object]] | None = None
        self._dispatch_lock = threading.RLock()
        # Own copies not yet queued (see the module docstring): appended by the sender, moved
        # to the queue ahead of the next frame from another bus, or by recv().
        self._own: list[SharedFrame] = []
        self._own_lock = threading.Lock()
        with _lock:
            _channels[channel] = (*_channels.get(channel, ()), self)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As BusABC.recv; also None at once while interrupt_recv() is in force."""
        if self._interrupted:
            time.sleep(_INTERRUPTED_POLL_S)
            return None
        try:
            return super().recv(timeout)
        except _Interrupted:
            return None

    def _recv_internal(self, timeout: float | None) -> tuple[SharedFrame | None, bool]:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        if self._held:  # the senders dispatch this bus's frames
            self._wake.wait(timeout)
            if self._interrupted:
                raise _Interrupted
            return None, False
        if self._own:
            self._queue_own()
        try:
            frame = self._queue.get(timeout=timeout)
        except queue.Empty:
            if not self._own:
                return None, False
            self._queue_own()  # sent while this recv() waited: now, ahead of later frames
            frame = self._queue.get_nowait()
        if frame is _WAKE:
            if self._interrupted:
                raise _Interrupted
            return None, False  # a wake-up left over from an earlier interrupt
        return frame, False

    def interrupt_recv(self) -> None:
        """recv() returns None at once, also one already waiting, until resume_recv(): a
        Notifier's stop() then ends its thread without waiting out the receive time-out."""
        self._interrupted = True
        self._wake.set()
        self._queue.put(_WAKE)

    def resume_recv(self) -> None:
        """recv() waits for frames again (after interrupt_recv())."""
        self._interrupted = False
        if self._open:
            self._wake.clear()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        if self.receive_own_messages:
            own = shared_frame(msg, stamp, self.channel_id, False)
            if self._listeners is not None:  # dispatched in this thread: nobody to wake
                self._deliver(own)
            else:
                with self._own_lock:
                    self._own.append(own)
        frame = None
        for bus in _channels.get(self.channel_id, ()):
            if bus is not self:
                if frame is None:
                    frame = shared_frame(msg, stamp, self.channel_id, True)
                bus._deliver(frame)

    def _deliver(self, frame: SharedFrame) -> None:
        if self.receive_own_messages:
            # Own copies sent before this frame come first; under the lock, so that a frame
            # cannot overtake own copies another thread is moving to the queue right now.
            with self._own_lock:
                self._queue_own_locked()
                self._queue.put(frame)
        else:
            self._queue.put(frame)
        if self._listeners is not None:
            self._drain()

    def _queue_own(self) -> None:
        with self._own_lock:
            self._queue_own_locked()

    def _queue_own_locked(self) -> None:
        own, self._own = self._own, []
        for frame in own:
            self._queue.put(frame)

    def _drain(self) -> None:
        # Whoever holds the lock dispatches every queued frame, in order; a sender that
        # waited for the lock finds its frame dispatched already (before its send() returns).
        with self._dispatch_lock:
            listeners = self._listeners
            while listeners is not None:
                try:
                    frame = self._queue.get_nowait()
                except queue.Empty:
                    return
                if frame is _WAKE:
                    continue
                for listener in listeners:
                    try:
                        # a Listener's own method: Listener.__call__ is one more Python call
                        getattr(listener, "on_message_received", listener)(frame)
                    except Exception as e:  # a receiver's failure is not the sender's
                        _listener_failed(listener, frame, e)

    # ----------------------------------------------------------------- sender dispatch
    def hold(self) -> None:
        """recv() returns nothing from now on: frames wait for dispatch_in_sender(). Call it
        before the Notifier that will read this bus starts, so that it never gets a frame."""
        self._held = True

    def dispatch_in_sender(
        self, listeners: Sequence[Callable[[can.Message], object]] | None
    ) -> None:
        """Dispatch every frame for this bus to `listeners` (e.g. `notifier.listeners`, the
        list itself, so later add_listener() calls count) in the sending thread, the frames
        queued so far first. None: back to the queue and recv()."""
        with self._dispatch_lock:
            self._listeners = listeners
            self._held = listeners is not None
        if listeners is not None:
            self._queue_own()
            self._drain()

    def shutdown(self) -> None:
        super().shutdown()
        if not self._open:
            return
        self._open = False
        self._listeners = None
        self._wake.set()
        with _lock:
            rest = tuple(b for b in _channels.get(self.channel_id, ()) if b is not self)
            if rest:
                _channels[self.channel_id] = rest
            else:
                _channels.pop(self.channel_id, None)

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        with _lock:
            return [{"interface": "inprocess", "channel": ch} for ch in _channels]


def _listener_failed(listener: object, frame: can.Message, exc: Exception) -> None:
    """As a Notifier thread would: the listener's on_error, and the log."""
    log.warning("listener %s failed on frame 0x%03X: %s", listener, frame.arbitration_id, exc)
    on_error = getattr(listener, "on_error", None)
    if on_error is not None:
        try:
            on_error(exc)
        except Exception as e:
            log.warning("listener %s on_error failed: %s", listener, e)
