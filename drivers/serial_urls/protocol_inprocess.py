"""`inprocess://NAME`: a serial line inside one Python process, as a pyserial port (the
built-in simulator's gyro and inclinometer lines; the counterpart of the `inprocess` CAN
interface, drivers/can_inprocess.py).

A line has two ends, each a pyserial port: `inprocess://NAME` (or `?end=host`) is the
computer's end, the one the bridge opens like any device path, and `inprocess://NAME?end=device`
the device's (the simulator writes its frames there). What one end writes the other reads.
The line exists while either end is open, so either may open first; an end can be open
once at a time (a second open is refused, like a busy tty).

Why not pyserial's `loop://`: it moves every byte through a `queue.Queue` on its own (a
put and a get, each a Python-level Condition, per byte: 37 of each per SYNC cycle for the
two lines); here a write appends the whole chunk to a bytearray under one Condition and a
read takes up to what it asked for at once.

Delivery in the writer's thread (`deliver_in_writer(receiver)`, lockstep only): instead of
being buffered for read(), each chunk the other end writes is handed to `receiver` by the
writing thread, before its write() returns (bytes already buffered first, then every
chunk in write order). A lockstep simulation's bridge uses it so that no reader thread has
to wake for bytes written in the event loop's own thread (the counterpart of the CAN bus's
dispatch in the sender, drivers/can_inprocess.py); read() then gets nothing.

pyserial's semantics otherwise: read(n) returns once n bytes are there, or at the timeout
with what is there (timeout None: blocks until n; 0: at once); cancel_read() and close()
end a blocked read at once. A read that waits is woken once, when its n bytes are there, not
for every chunk written before (`wakes_reader_at_size`: a paced 26-byte line comes in 5-13
chunks; drivers/serial_sensors reads a frame's bytes in one wake on such a port). No flow control, as on a 3-wire UART: bytes beyond the reading
end's `buffer_size` are lost (an overrun) and write() returns how many were taken. Line
settings (baud, parity, modem lines) are accepted and ignored.
"""

from __future__ import annotations

import threading
import time
import urllib.parse
from collections.abc import Callable
from typing import Any

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, to_bytes

__all__ = ["Serial"]

BUFFER_SIZE = 4096  # per direction, as loop:// (and a typical UART driver's)
ENDS = ("host", "device")


class _Line:
    """Both directions of one line and the Condition their readers wait on."""

    def __init__(self) -> None:
        self.cond = threading.Condition(threading.Lock())
        self.buffers = {"host": bytearray(), "device": bytearray()}  # bytes each end reads
        self.open_ends: set[str] = set()
        # deliver_in_writer(): who takes each end's bytes in the writer's thread, if anyone;
        # changed and called under `dispatch` (chunks in write order, never after detach).
        self.receivers: dict[str, Callable[[bytes], None] | None] = {"host": None, "device": None}
        self.dispatch = threading.Lock()
        # bytes a read blocked on each end waits for (0: none waits); a write wakes it at that
        self.wanted = {"host": 0, "device": 0}


_lines: dict[str, _Line] = {}
_lines_lock = threading.Lock()


def _parse(url: str) -> tuple[str, str]:
    """(line name, end) of an inprocess:// URL, or SerialException naming what is wrong."""
    parts = urllib.parse.urlsplit(url)
    form = '"inprocess://NAME[?end=host|device]"'
    if parts.scheme != "inprocess":
        raise SerialException(f"expected a URL of the form {form}, got {url!r}")
    name = parts.netloc + parts.path
    if not name:
        raise SerialException(f"{url!r}: the line needs a name ({form})")
    end = "host"
    for option, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        if option != "end" or values[-1] not in ENDS:
            raise SerialException(f"{url!r}: unknown option {option}={values[-1]!r} ({form})")
        end = values[-1]
    return name, end


class Serial(SerialBase):
    """One end of an in-process line (see the module docstring)."""

    wakes_reader_at_size = True  # a waiting read(n) is woken when n bytes are there, once

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.buffer_size = BUFFER_SIZE
        self._line: _Line | None = None
        self._name = ""
        self._end = "host"
        self._cancelled = False
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        name, end = _parse(self._port)
        with _lines_lock:
            line = _lines.setdefault(name, _Line())
            if end in line.open_ends:
                raise SerialException(f"inprocess://{name}: its {end} end is already open")
            line.open_ends.add(end)
        self._line, self._name, self._end = line, name, end
        self._reconfigure_port()
        self.is_open = True

    def close(self) -> None:
        line = self._line
        if self.is_open and line is not None:
            self.deliver_in_writer(None)
            self.is_open = False
            with _lines_lock:
                line.open_ends.discard(self._end)
                if not line.open_ends and _lines.get(self._name) is line:
                    del _lines[self._name]  # nobody left: its unread bytes go with it
            with line.cond:
                line.cond.notify_all()  # a read blocked on this port returns
        super().close()

    def _reconfigure_port(self) -> None:
        if not isinstance(self._baudrate, int) or not 0 < self._baudrate < 2**32:
            raise ValueError(f"invalid baudrate: {self._baudrate!r}")

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    def _checked(self) -> _Line:
        if not self.is_open or self._line is None:
            raise PortNotOpenError()
        return self._line

    # ------------------------------------------------------------------ data
    @property
    def in_waiting(self) -> int:
        """Bytes the other end wrote that this end has not read."""
        return len(self._checked().buffers[self._end])

    @property
    def out_waiting(self) -> int:
        """Bytes this end wrote that the other end has not read."""
        line = self._checked()
        return len(line.buffers["device" if self._end == "host" else "host"])

    def read(self, size: int = 1) -> bytes:
        line = self._checked()
        rx = line.buffers[self._end]
        with line.cond:
            if len(rx) < size and self._timeout != 0:
                self._cancelled = False
                deadline = None if self._timeout is None else time.monotonic() + self._timeout
                line.wanted[self._end] = size
                while len(rx) < size and self.is_open and not self._cancelled:
                    if deadline is None:
                        line.cond.wait()
                        continue
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    line.cond.wait(left)
                line.wanted[self._end] = 0
            data = bytes(rx[:size])
            del rx[:size]
        return data

    def write(self, data: Any) -> int:
        line = self._checked()
        data = to_bytes(data)
        other = "device" if self._end == "host" else "host"
        with line.dispatch:
            receiver = line.receivers[other]
            if receiver is not None:
                if data:
                    receiver(data)
                return len(data)
            tx = line.buffers[other]
            with line.cond:
                n = max(0, min(len(data), self.buffer_size - len(tx)))
                if n:
                    tx += data[:n] if n < len(data) else data
                    if len(tx) >= line.wanted[other]:  # a reader's bytes are all there
                        line.cond.notify_all()
            return n

    def deliver_in_writer(self, receiver: Callable[[bytes], None] | None) -> None:
        """Hand the bytes written to this end to `receiver` in the writer's thread (see the
        module docstring), the buffered ones now; None: buffer them for read() again."""
        line = self._checked()
        with line.dispatch:
            with line.cond:
                rx = line.buffers[self._end]
                pending = bytes(rx)
                rx.clear()
                line.receivers[self._end] = receiver
            if receiver is not None and pending:
                receiver(pending)

    def cancel_read(self) -> None:
        line = self._line
        if line is None:
            return
        with line.cond:
            self._cancelled = True
            line.cond.notify_all()

    def reset_input_buffer(self) -> None:
        line = self._checked()
        with line.cond:
            line.buffers[self._end].clear()

    def reset_output_buffer(self) -> None:
        line = self._checked()
        with line.cond:
            line.buffers["device" if self._end == "host" else "host"].clear()

    # Modem lines: a 3-wire line has none; report them as loop:// does (all asserted).
    @property
    def cts(self) -> bool:
        self._checked()
        return True

    @property
    def dsr(self) -> bool:
        self._checked()
        return True

    @property
    def ri(self) -> bool:
        self._checked()
        return False

    @property
    def cd(self) -> bool:
        self._checked()
        return True
