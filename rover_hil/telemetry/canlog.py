"""can.log: every CAN frame in candump log format (`candump -L`), readable by can-utils and
python-can's LogReader.

Two halves, so that no disk I/O happens on the notifier thread that feeds canopen:
`CanLogListener` is the python-can Listener added to the bus's Notifier; it only hands each
frame to a non-blocking sink (the recorder's queue). `CandumpFile` is driven by the
recorder's writer thread and formats lines with python-can's own CanutilsLogWriter.
"""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Callable
from typing import BinaryIO

import can

log = logging.getLogger(__name__)


class CanLogListener(can.Listener):
    """A Listener that passes every received frame to `sink` (which must not block)."""

    def __init__(self, sink: Callable[[can.Message], None]) -> None:
        self._sink = sink
        # The sink itself as this listener's method: what a Notifier (or the in-process bus's
        # dispatch) looks up and calls per frame is then the sink, one Python call fewer.
        self.on_message_received = sink  # type: ignore[method-assign]

    def on_message_received(self, msg: can.Message) -> None:
        self._sink(msg)

    def __call__(self, msg: can.Message) -> None:  # Listener.__call__: the sink, at once
        self._sink(msg)

    def on_error(self, exc: Exception) -> None:  # the Notifier's thread died on `exc`
        log.error("CAN notifier error while logging: %s", exc)

    def stop(self) -> None:
        """Nothing to release: the recorder owns the file (RunRecorder.close)."""


class CandumpFile:
    """Writes frames as candump log lines to a binary stream; flush() makes them durable.

    The lines are python-can's CanutilsLogWriter's, byte for byte (tests/test_canlog.py): the
    common frames (classic CAN, not an error frame) are formatted here and written in
    batches, the writer thread's largest cost per frame otherwise (about 20 frames per 50 Hz
    cycle, on the GIL the cycle needs); error and FD frames go through CanutilsLogWriter."""

    _BATCH = 1024  # lines held before they go to the text stream (and at every flush)

    def __init__(self, raw: BinaryIO, channel: str = "can0") -> None:
        # newline="\n": candump lines end in LF on every platform
        self._text = io.TextIOWrapper(raw, encoding="ascii", newline="\n")  # type: ignore[arg-type]
        self._raw = raw
        self._writer = can.io.CanutilsLogWriter(self._text, channel=channel)
        self._channel = channel
        self._lines: list[str] = []
        self._names: dict[object, str] = {}  # msg.channel -> the channel as the line names it
        self.frames = 0

    def write(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_fd:
            self._write_lines()  # the lines in order
            self._writer.on_message_received(msg)
            self.frames += 1
            return
        # CanutilsLogWriter's timestamp: never below the first frame's (its last_timestamp is
        # set once, by the first frame, and never moves).
        first = self._writer.last_timestamp
        if first is None:
            first = self._writer.last_timestamp = msg.timestamp or 0.0
        ts = msg.timestamp
        if ts is None or ts < first:
            ts = first
        ch = msg.channel
        name = self._names.get(ch) if type(ch) is str else None
        if name is None:
            name = self._channel_name(ch)
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        eol = " R\n" if msg.is_rx else " T\n"
        data = "R" if msg.is_remote_frame else msg.data.hex().upper()
        self._lines.append(f"({ts:f}) {name} {ident}#{data}{eol}")
        self.frames += 1
        if len(self._lines) >= self._BATCH:
            self._write_lines()

    def _channel_name(self, ch: object) -> str:
        """CanutilsLogWriter's channel field: the frame's channel, else ours; a number N as canN."""
        name = ch if ch is not None else self._channel
        if isinstance(name, int) or (isinstance(name, str) and name.isdigit()):
            name = f"can{name}"
        if type(ch) is str:
            self._names[ch] = str(name)
        return str(name)

    def _write_lines(self) -> None:
        if self._lines:
            self._text.write("".join(self._lines))
            self._lines.clear()

    def flush(self, fsync: bool) -> None:
        self._write_lines()
        self._text.flush()
        if fsync:
            _fsync(self._raw)

    def close(self) -> None:
        self._write_lines()
        self._text.close()


def _fsync(stream: object) -> None:
    fileno = getattr(stream, "fileno", None)
    if fileno is None:
        return
    try:
        fd = fileno()
    except (OSError, ValueError, io.UnsupportedOperation):
        return  # not backed by a file descriptor (e.g. a test double)
    os.fsync(fd)
