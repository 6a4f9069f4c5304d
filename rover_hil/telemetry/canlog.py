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

    def on_message_received(self, msg: can.Message) -> None:
        self._sink(msg)

    __call__ = on_message_received  # what the Notifier calls: one Python call fewer a frame

    def on_error(self, exc: Exception) -> None:  # the Notifier's thread died on `exc`
        log.error("CAN notifier error while logging: %s", exc)

    def stop(self) -> None:
        """Nothing to release: the recorder owns the file (RunRecorder.close)."""


class CandumpFile:
    """Writes frames as candump log lines to a binary stream; flush() makes them durable."""

    def __init__(self, raw: BinaryIO, channel: str = "can0") -> None:
        # newline="\n": candump lines end in LF on every platform
        self._text = io.TextIOWrapper(raw, encoding="ascii", newline="\n")  # type: ignore[arg-type]
        self._raw = raw
        self._writer = can.io.CanutilsLogWriter(self._text, channel=channel)
        self.frames = 0

    def write(self, msg: can.Message) -> None:
        self._writer.on_message_received(msg)
        self.frames += 1

    def flush(self, fsync: bool) -> None:
        self._text.flush()
        if fsync:
            _fsync(self._raw)

    def close(self) -> None:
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
