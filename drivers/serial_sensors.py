"""Async-facing readers of the serial yaw gyro and inclinometer.

One reader thread per port does blocking pyserial reads with a time-out (so the event
loop never blocks on serial I/O; pyserial-asyncio 0.6 does, see docs/facts.md), feeds the
bytes to the pure decoder of drivers/serial_frames.py, stamps samples with time.monotonic()
on receipt, keeps the latest one and wakes asyncio waiters with call_soon_threadsafe.

A frame at the line's baud rate trickles in over its byte times (26 bytes at 19200 baud:
13.5 ms), delivered a byte or a burst at a time. On a port that can do neither of the reads
below (pyserial's loop://, a socket), once a read has left the start of a frame pending, the
reader sleeps for the byte times of the rest of it before reading again, so
it wakes about once per frame instead of once per burst (docs/PERFORMANCE.md, "Bridge CPU
and telemetry"); the rest cannot have arrived earlier, so this costs no latency beyond the
sleep's own wake-up. On a port whose waiting read(n) wakes once, when n bytes are there
(`wakes_reader_at_size`: the `inprocess://` line), the reader instead asks for the bytes that
complete the frame begun (a whole frame at a boundary): one wake a frame, and still no
latency, since no frame can complete with fewer bytes. A posix tty (a serial device, a
pty) gets the same read by termios: with VTIME 0 the kernel reports it readable only once
VMIN bytes are there, so the reader sets VMIN to those bytes (at most 255) and pyserial's
read returns once per frame (docs/PERFORMANCE.md, "Round 5: a wake per frame on real serial
lines"). Bytes fewer than VMIN complete no frame, so no sample waits for them: those there
when a read starts are taken at once, those that come during it when the frame's rest comes
or the read times out or is cancelled (close(), a lockstep wait). On Linux the kernel still
wakes the thread waiting in poll() for every chunk that arrives (n_tty), only to find too
few bytes: a context switch, not a return into Python. A lockstep far end writes at no baud
rate at all and the bridge waits for its bytes (wait_bytes): that wait cuts the sleep or the
read short (on a tty: VMIN 1), and neither starts while it lasts.

Lockstep on an in-process line (`in_writer=True` and a port with `deliver_in_writer`, the
`inprocess://` lines of drivers/serial_urls): there is no reader thread; the simulator's
write hands its bytes to the same decoding step in its own thread (the event loop's, in
lockstep), so waiting for them needs no thread wake. Any other port gets the reader thread.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any, Generic, TypeVar

import serial

try:
    import fcntl
    import termios

    _TTY_ERRORS: tuple[type[BaseException], ...] = (termios.error,)
except ImportError:  # not posix: no tty reads by VMIN, the frame sleep instead
    termios = None  # type: ignore[assignment]
    _TTY_ERRORS = ()

import drivers.serial_urls  # noqa: F401  (pyserial opens inprocess:// URLs through it)
from drivers.serial_frames import (
    BITS_PER_BYTE,
    Decoder,
    GyroDecoder,
    GyroSample,
    InclinometerDecoder,
    InclinometerSample,
)
from drivers.thread_waiters import KEEP_WAITING, ThreadWaiters
from rover_hil.errors import ConfigError

__all__ = [
    "GyroSample",
    "InclinometerSample",
    "SerialSensor",
    "open_gyro",
    "open_inclinometer",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

# How often an idle reader re-checks its stop flag; close() ends a blocked read at once with
# cancel_read() where the port has it (pyserial's posix ports, inprocess://), so this bounds
# close() only on ports without (loop://). It adds no latency to data (a read returns as soon
# as a byte has arrived), and every time-out is a wake for nothing: at 0.02 s, half a wake per
# 50 Hz frame on a 50 Hz line (docs/PERFORMANCE.md, "Round 4: fewer wakes in real time").
READ_TIMEOUT_S = 0.25
# After a read error (device unplugged, pty master gone), wait this long before retrying so
# a dead port does not spin a core.
RETRY_DELAY_S = 0.1
# termios' VMIN is one byte (cc_t): a frame longer than this completes in two wakes.
VMIN_MAX = 255


class SerialSensor(Generic[T]):
    """Reader of one serial sensor port with one decoder.

    `port` is a device path or pyserial URL (opened and owned here) or an already open
    pyserial object such as a `loop://` port (borrowed: its timeout is set, it is not
    closed). Samples are timestamped with time.monotonic() when the read that completed
    them returned; several frames in one read share that stamp.
    """

    def __init__(
        self,
        port: str | serial.SerialBase,
        baud: int,
        decoder: Decoder[T],
        name: str,
        *,
        read_timeout_s: float = READ_TIMEOUT_S,
        in_writer: bool = False,
    ) -> None:
        if baud <= 0:
            raise ConfigError(f"{name}: baud must be > 0 (got {baud})")
        self.name = name
        self._decoder = decoder
        self._read_timeout_s = read_timeout_s
        self._byte_time_s = BITS_PER_BYTE / baud
        self._own = isinstance(port, str)
        self._port_name = port if isinstance(port, str) else str(getattr(port, "port", port))
        self._baud = baud
        if isinstance(port, str):
            self._ser: serial.SerialBase | None = self._open(port)
        else:
            self._ser = port
            self._ser.timeout = read_timeout_s
        self._lock = threading.Lock()
        self._latest: T | None = None
        self._count = 0
        self._bytes = 0  # bytes read and decoded so far
        self._bytes_target = float("inf")  # wait_bytes(): wake the waiter at this count
        self._read_errors = 0
        self._last_error = ""
        self._waiters = ThreadWaiters(self._lock)
        self._stop = threading.Event()
        self._nudge = threading.Event()  # ends the reader's frame sleep: close(), wait_bytes()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._in_writer = in_writer and hasattr(self._ser, "deliver_in_writer")
        self._delivering = False
        # A port whose waiting read(n) wakes once, when n bytes are there (inprocess://), is
        # read a frame at a time, and so is a posix tty by its VMIN (_read_tty); any other
        # (loop://: its read wakes per byte) gets the frame sleep below (module docstring).
        self._whole_reads = bool(getattr(self._ser, "wakes_reader_at_size", False))
        self._frame_rest = decoder.frame_len  # bytes that complete the frame begun
        # A posix tty: poll() reports it readable once VMIN bytes are there (module
        # docstring); the port it was looked up for, its fd (None: not such a port), the
        # VMIN the reader set (None: pyserial's own) and the one found before.
        self._tty_port: serial.SerialBase | None = None
        self._tty_fd: int | None = None
        self._vmin: int | None = None
        self._vmin_found = 0

    def _open(self, port: str) -> serial.SerialBase:
        try:
            return serial.serial_for_url(port, baudrate=self._baud, timeout=self._read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as e:
            raise ConfigError(f"{self.name}: cannot open serial port {port!r}: {e}") from None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> SerialSensor[T]:
        """Start the reader thread (idempotent); returns self."""
        if self._closed:
            raise RuntimeError(f"{self.name}: sensor is closed")
        if self._in_writer:
            if not self._delivering:
                self._delivering = True
                self._ser.deliver_in_writer(self._received)  # type: ignore[union-attr]
        elif self._thread is None:
            self._thread = threading.Thread(
                target=self._run, name=f"serial-{self.name}", daemon=True
            )
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the reader, close the port if owned, wake every waiter (they get None)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._nudge.set()
        ser = self._ser
        if self._delivering and ser is not None and ser.is_open:
            ser.deliver_in_writer(None)  # type: ignore[attr-defined]
        if ser is not None and hasattr(ser, "cancel_read"):
            try:
                ser.cancel_read()  # wake a blocked read at once
            except Exception:  # best effort: the read timeout ends the thread anyway
                pass
        if self._thread is not None:
            self._thread.join(timeout=max(1.0, 20 * self._read_timeout_s))
            if self._thread.is_alive():
                log.warning("%s: reader thread did not stop", self.name)
            else:
                self._restore_vmin()
        if self._own and ser is not None:
            ser.close()
        self._waiters.wake_all()

    def __enter__(self) -> SerialSensor[T]:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ reader thread
    def _run(self) -> None:
        while not self._stop.is_set():
            ser = self._ser
            try:
                if ser is None or not ser.is_open:
                    raise serial.SerialException("port is closed")
                whole = self._whole_reads and self._bytes_target == float("inf")
                tty = self._tty(ser)
                if tty is not None:
                    data = self._read_tty(ser, tty)
                    whole = True  # the kernel held it back till the frame's bytes were there
                elif whole:
                    # The bytes that complete the frame begun (a whole one at a boundary): no
                    # frame can complete with fewer, and the port wakes us once they are there.
                    data = ser.read(max(self._frame_rest, ser.in_waiting))
                else:
                    data = ser.read(ser.in_waiting or 1)
                    # A read that waited returns one byte; the rest of the burst that woke it
                    # is there too: taken now, not after a frame sleep that is a wake more.
                    more = ser.in_waiting if data else 0
                    if more:
                        data += ser.read(more)
            except (serial.SerialException, OSError, TypeError, *_TTY_ERRORS) as e:
                # TypeError: pyserial can raise it when the port is closed under a read;
                # termios.error: setting VMIN on a tty whose far end is gone.
                if self._stop.is_set():
                    break
                self._on_read_error(e)
                continue
            if not data:
                continue
            pending = self._received(data)
            self._frame_rest = self._decoder.frame_len - pending
            if pending and not whole and self._bytes_target == float("inf"):
                # The rest of this frame is at least its byte times away: sleep through them,
                # unless someone waits for bytes that are already written (lockstep).
                self._nudge.wait((self._decoder.frame_len - pending) * self._byte_time_s)
                self._nudge.clear()

    def _tty(self, ser: serial.SerialBase) -> int | None:
        """The fd of `ser` if it is a posix tty whose VMIN the reader may set, else None
        (looked up once per port object: a reopen after an error makes a new one)."""
        if ser is not self._tty_port:
            self._tty_port, self._tty_fd, self._vmin = ser, None, None
            fd = getattr(ser, "fd", None)
            if termios is not None and isinstance(fd, int) and hasattr(ser, "cancel_read"):
                try:
                    cc = termios.tcgetattr(fd)[6]
                    # The bytes below VMIN are taken by a read that must not wait for VMIN.
                    if not fcntl.fcntl(fd, fcntl.F_GETFL) & os.O_NONBLOCK:
                        cc = None
                except (*_TTY_ERRORS, OSError):  # not a tty (a socket://, a pipe)
                    cc = None
                # VTIME 0 only: with an inter-byte timeout (VTIME > 0) poll() is readable at
                # the first byte, whatever VMIN says.
                if cc is not None and cc[termios.VTIME] in (0, b"\x00"):
                    self._tty_fd = fd
                    found = cc[termios.VMIN]
                    self._vmin_found = found if isinstance(found, int) else ord(found)
        return self._tty_fd

    def _set_vmin(self, fd: int, vmin: int) -> None:
        if vmin == self._vmin:
            return
        attrs = termios.tcgetattr(fd)
        attrs[6][termios.VMIN] = vmin
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        self._vmin = vmin

    def _restore_vmin(self) -> None:
        """Give a port back with the VMIN it had (a borrowed one is read on by its owner)."""
        if self._tty_fd is None or self._vmin is None:
            return
        ser = self._tty_port
        if ser is None or not ser.is_open:
            return
        try:
            self._set_vmin(self._tty_fd, self._vmin_found)
        except (*_TTY_ERRORS, OSError):  # the far end is gone: nothing to give back
            pass

    def _read_tty(self, ser: serial.SerialBase, fd: int) -> bytes:
        """One read from a posix tty that wakes once the frame begun can be complete: VMIN
        is the bytes that complete it, so poll() inside pyserial's read reports nothing
        sooner (no frame can complete with fewer bytes: no latency, and a sample's stamp is
        the wake at its last byte). Bytes fewer than VMIN are not readable to poll(), but a
        read of the non-blocking fd returns them: those already there when the read starts
        are taken at once (they never wait for the rest), those that come during it when it
        times out or is cancelled (close(), a lockstep wait). A lockstep wait (wait_bytes)
        reads with VMIN 1, as bytes come."""
        lockstep = self._bytes_target != float("inf")
        want = 1 if lockstep else max(1, min(self._frame_rest, VMIN_MAX))
        self._set_vmin(fd, want)
        waiting = ser.in_waiting
        if 0 < waiting < want:
            return os.read(fd, waiting)  # pyserial's fd is non-blocking: what is there
        data = ser.read(max(want, waiting))
        if not data and not self._stop.is_set():
            waiting = ser.in_waiting
            if waiting:
                data = os.read(fd, waiting)
        return data

    def _received(self, data: bytes) -> int:
        """Decode bytes just read (the reader thread) or written (in_writer); the bytes of a
        begun frame left pending."""
        rx_time = time.monotonic()
        with self._lock:
            samples = self._decoder.feed(data, rx_time)
            self._bytes += len(data)
            pending = self._decoder.pending_bytes
            if samples:
                self._latest = samples[-1]
                self._count += len(samples)
                wake = True
            else:
                wake = self._bytes >= self._bytes_target
        if wake:
            self._waiters.wake_all()
        return pending

    def _on_read_error(self, e: BaseException) -> None:
        with self._lock:
            self._read_errors += 1
            first = self._last_error != str(e)
            self._last_error = str(e)
        if first:
            log.warning("%s: read error on %s: %s", self.name, self._port_name, e)
        self._stop.wait(RETRY_DELAY_S)
        if self._own and not self._stop.is_set():
            # A path we opened: the device may come back (USB replug, simulator restart).
            try:
                if self._ser is not None:
                    self._ser.close()
                self._ser = self._open(self._port_name)
            except ConfigError:
                pass

    # ------------------------------------------------------------------ consumers
    def latest(self) -> T | None:
        with self._lock:
            return self._latest

    @property
    def count(self) -> int:
        """Samples received so far."""
        with self._lock:
            return self._count

    async def wait_newer(self, after_count: int, timeout_s: float) -> T | None:
        """The latest sample once more than `after_count` samples have arrived, or None on
        timeout or close."""

        def check() -> T | None:
            if self._count > after_count:
                return self._latest
            return None if self._closed else KEEP_WAITING

        return await self._waiters.wait(check, timeout_s)

    async def wait_bytes(self, n_bytes: int, limit_s: float) -> bool:
        """Lockstep: wait until `n_bytes` bytes in all have been read and decoded (a lockstep
        far end says how many it wrote: rover_io.CycleMark); False after `limit_s` or on
        close. Every sample in those bytes is then in count and latest(). One waiter at a
        time (the sensor loop)."""

        def check() -> bool:
            if self._bytes >= n_bytes:
                self._bytes_target = float("inf")
                return True
            if self._closed:
                return False
            self._bytes_target = n_bytes  # the reader wakes us when it gets there
            self._nudge.set()  # and does not sleep through a frame it has begun
            if (self._whole_reads or self._tty_fd is not None) and self._ser is not None:
                self._ser.cancel_read()  # nor wait in a read for the rest of one
            return KEEP_WAITING

        return bool(await self._waiters.wait(check, limit_s))

    @property
    def stats(self) -> dict[str, Any]:
        """Decoder counters (frames, crc_errors, framing_errors, gaps, resyncs,
        garbage_bytes, bytes, and for the gyro lost/duplicates) plus samples and
        read_errors."""
        with self._lock:
            out: dict[str, Any] = dict(self._decoder.stats())
            out["samples"] = self._count
            out["read_errors"] = self._read_errors
            return out


def open_gyro(
    port_or_serial: str | serial.SerialBase,
    baud: int,
    *,
    name: str = "gyro",
    in_writer: bool = False,
) -> SerialSensor[GyroSample]:
    """A started reader of the binary yaw gyro (docs/protocol.md, "Serial: yaw gyro");
    in_writer: lockstep delivery on an in-process line (module docstring)."""
    return SerialSensor(port_or_serial, baud, GyroDecoder(), name, in_writer=in_writer).start()


def open_inclinometer(
    port_or_serial: str | serial.SerialBase,
    baud: int,
    *,
    name: str = "inclinometer",
    in_writer: bool = False,
) -> SerialSensor[InclinometerSample]:
    """A started reader of the ASCII inclinometer (docs/protocol.md, "Serial: inclinometer");
    in_writer: lockstep delivery on an in-process line (module docstring)."""
    decoder = InclinometerDecoder()
    return SerialSensor(port_or_serial, baud, decoder, name, in_writer=in_writer).start()
