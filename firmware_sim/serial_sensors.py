"""The far end of the two serial lines: an emulated yaw gyro, an emulated dual-axis
inclinometer, and the link that carries their bytes (a real kernel pty, an in-process
`inprocess://` line (drivers/serial_urls/protocol_inprocess.py), or pyserial's `loop://`).

Emulators only make bytes from the simulated truth at a given simulated time; they hold
no clock, so the same code serves real time and accelerated lockstep. Pacing at the baud's
byte rate is the link's job and is switched on only in real time.
"""

from __future__ import annotations

import errno
import fcntl
import itertools
import math
import os
import queue
import threading
import time
import tty
from typing import Literal

import numpy as np
import serial

from drivers.serial_frames import (
    BITS_PER_BYTE,
    GYRO_STATUS_SATURATED,
    GYRO_STATUS_VALID,
    encode_gyro,
    encode_inclinometer,
)
from drivers.serial_urls import protocol_inprocess  # noqa: F401  (registers inprocess://)
from rover_hil.config import Config


class GyroEmulator:
    """Vibrating-structure yaw gyro: measured = true + bias(t) + white noise, clipped to the
    range. The bias starts at `bias_deg_s` and random-walks with `bias_drift`; the white
    noise per sample is noise_density * sqrt(rate_hz) (rate averaged over one sample
    period, the usual discretisation of an angle random walk)."""

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        m = cfg.sim.sensors.gyro
        self._line(cfg, rng, m.noise_density_deg_s_per_sqrt_hz, m.range_deg_s)
        self._bias_deg_s = m.bias_deg_s
        self._drift = m.bias_drift_deg_s_per_sqrt_s

    def _line(
        self, cfg: Config, rng: np.random.Generator, noise_density: float, range_deg_s: float
    ) -> None:
        """What every gyro model shares: its random stream, the white noise per sample, the
        measuring range and the frame counter."""
        self._rng = rng
        self._sigma_deg_s = noise_density * math.sqrt(cfg.sensors.gyro.rate_hz)
        self._range = range_deg_s
        self._seq = 0
        self._t_last: float | None = None

    @property
    def bias_rad_s(self) -> float:
        """The current bias (ground truth for evaluation; never sent on the wire as such)."""
        return math.radians(self._bias_deg_s)

    def measure(self, t_s: float, true_yaw_rate_rad_s: float) -> tuple[float, int]:
        """(measured rate in deg/s, status byte) at simulated time t_s; advances the bias."""
        if self._t_last is not None and t_s > self._t_last:
            dt = t_s - self._t_last
            self._bias_deg_s += self._drift * math.sqrt(dt) * float(self._rng.standard_normal())
        self._t_last = t_s
        value = (
            math.degrees(true_yaw_rate_rad_s)
            + self._bias_deg_s
            + self._sigma_deg_s * float(self._rng.standard_normal())
        )
        return self._clip(value)

    def _clip(self, value: float) -> tuple[float, int]:
        """A reading beyond the measuring range: the range, flagged saturated."""
        if abs(value) > self._range:
            return math.copysign(self._range, value), GYRO_STATUS_VALID | GYRO_STATUS_SATURATED
        return value, GYRO_STATUS_VALID

    def frame(self, t_s: float, true_yaw_rate_rad_s: float) -> bytes:
        """The next binary frame (docs/protocol.md, "Serial: yaw gyro")."""
        value, status = self.measure(t_s, true_yaw_rate_rad_s)
        out = encode_gyro(self._seq, status, value)
        self._seq = (self._seq + 1) & 0xFF
        return out


class FieldGyroEmulator(GyroEmulator):
    """The field profile's gyro (config/sim.yaml field.gyro, a named data sheet's figures):
    measured = (1 + k) true + b0 + b(t) + white noise, clipped to the range, where k is this
    unit's scale-factor error, b0 its turn-on bias left after zeroing (both drawn once), b(t)
    its bias instability, a first-order Gauss-Markov process of sd `bias_instability` and
    correlation time tau starting at 0 (zeroed at the start), and the white noise the angle
    random walk per sample (noise density x sqrt(rate))."""

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        assert cfg.sim.field is not None
        m = cfg.sim.field.gyro
        self._line(cfg, rng, m.noise_density_deg_s_per_sqrt_hz, m.range_deg_s)
        self.scale_error = float(rng.normal(0.0, m.scale_factor_sd))
        self.turn_on_bias_deg_s = float(rng.normal(0.0, m.turn_on_bias_sd_deg_s))
        self._gm_deg_s = 0.0
        self._gm_sd = m.bias_instability_deg_s
        self._tau = m.bias_correlation_time_s

    @property
    def bias_rad_s(self) -> float:
        return math.radians(self.turn_on_bias_deg_s + self._gm_deg_s)

    def measure(self, t_s: float, true_yaw_rate_rad_s: float) -> tuple[float, int]:
        if self._t_last is not None and t_s > self._t_last:
            a = math.exp(-(t_s - self._t_last) / self._tau)
            n = float(self._rng.standard_normal())
            self._gm_deg_s = a * self._gm_deg_s + self._gm_sd * math.sqrt(1 - a * a) * n
        self._t_last = t_s
        value = (
            (1.0 + self.scale_error) * math.degrees(true_yaw_rate_rad_s)
            + self.turn_on_bias_deg_s
            + self._gm_deg_s
            + self._sigma_deg_s * float(self._rng.standard_normal())
        )
        return self._clip(value)


class InclinometerEmulator:
    """Dual-axis inclinometer: each axis = true angle + white noise, quantised to the
    configured resolution; X is roll (left side up > 0), Y is pitch (nose up > 0)."""

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        m = cfg.sim.sensors.inclinometer
        self._rng = rng
        self._noise = m.noise_deg
        self._res = m.resolution_deg

    def measure(self, t_s: float, roll_rad: float, pitch_rad: float) -> tuple[float, float]:
        """(X, Y) in degrees as the device would output them."""
        n = self._rng.standard_normal(2) * self._noise
        x = math.degrees(roll_rad) + float(n[0])
        y = math.degrees(pitch_rad) + float(n[1])
        return round(x / self._res) * self._res, round(y / self._res) * self._res

    def frame(self, t_s: float, roll_rad: float, pitch_rad: float) -> bytes:
        """The next ASCII line (docs/protocol.md, "Serial: inclinometer")."""
        return encode_inclinometer(*self.measure(t_s, roll_rad, pitch_rad))


class FieldInclinometerEmulator(InclinometerEmulator):
    """The field profile's inclinometer (config/sim.yaml field.inclinometer): the tilt it is
    given (the specific force's direction: SimRig passes it, acceleration included) through
    a first-order lag, plus this unit's zero offsets (drawn once), white noise, quantised."""

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        assert cfg.sim.field is not None
        m = cfg.sim.field.inclinometer
        self._rng = rng
        self._noise = m.noise_deg
        self._res = m.resolution_deg
        self._tau = m.time_constant_s
        self.offsets_deg = rng.normal(0.0, m.offset_sd_deg, 2)
        self._state: np.ndarray | None = None
        self._t_last: float | None = None

    def measure(self, t_s: float, roll_rad: float, pitch_rad: float) -> tuple[float, float]:
        x = np.degrees([roll_rad, pitch_rad])
        if self._state is None or self._t_last is None:
            self._state = x
        elif t_s > self._t_last:
            a = 1.0 - math.exp(-(t_s - self._t_last) / self._tau) if self._tau > 0 else 1.0
            self._state = self._state + a * (x - self._state)
        self._t_last = t_s
        out = self._state + self.offsets_deg + self._rng.standard_normal(2) * self._noise
        return (
            round(float(out[0]) / self._res) * self._res,
            round(float(out[1]) / self._res) * self._res,
        )


_line_numbers = itertools.count(1)  # inprocess:// line names unique within the process


class SerialLink:
    """The simulator's end of one serial line.

    mode="pty": a kernel pty pair in raw mode; the bridge opens `path` (= `bridge_end`) with
    pyserial. mode="inprocess": an `inprocess://` line (one chunk per write, no per-byte
    queue); the simulator holds its device end and the bridge opens the URL `bridge_end`
    (= `path`) as it would a device path. mode="loop": pyserial's `loop://` port (a queue
    put and get per byte; the built-in simulator's line before `inprocess`, kept for
    comparison: config sim.sensors.serial_line); the bridge reads the very object
    `bridge_end` (`path` is None). With pace=True, bytes leave at baud / 10 bytes per
    second (8N1) from a writer thread, as on a real UART (a pty delivers instantly
    otherwise); write() never blocks the caller. If the reader is not draining and the
    kernel or line buffer is full, bytes are dropped and counted in `overrun_bytes`, like a
    UART overrun.

    Faults: set_dropout(True) silences the device (its writes are dropped);
    inject_garbage(n, rng) sends n random bytes now; set_garbage(n, rng) prefixes n random
    bytes to every write until set_garbage(0).
    """

    def __init__(
        self,
        mode: Literal["pty", "loop", "inprocess"] = "pty",
        *,
        baud: int,
        pace: bool = False,
        name: str = "serial",
        quantum_s: float = 0.0,
    ) -> None:
        if baud <= 0:
            raise ValueError(f"{name}: baud must be > 0 (got {baud})")
        if quantum_s < 0:
            raise ValueError(f"{name}: pacing quantum must be >= 0 s (got {quantum_s})")
        # Paced bytes leave in bursts at most this far apart (never before they are due), as
        # a USB serial adapter delivers them; 0: each byte on its own.
        self.quantum_s = quantum_s
        self.name = name
        kind = mode
        self.kind = kind
        self.baud = baud
        self.pace = pace
        self.byte_time_s = BITS_PER_BYTE / baud
        self.bytes_written = 0
        self.dropped_bytes = 0  # silenced by a dropout
        self.overrun_bytes = 0  # lost because the far end's buffer was full
        self._dropout = False
        self._garbage_n = 0
        self._garbage_rng: np.random.Generator | None = None
        self._closed = False
        self._stopping = False  # tells the pacer to abandon its backlog
        self._lock = threading.Lock()
        self.path: str | None = None
        if kind == "pty":
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)  # no echo, no CR/LF mapping, no signals from 0x03
            flags = fcntl.fcntl(self._master, fcntl.F_GETFL)
            fcntl.fcntl(self._master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
            self.path = os.ttyname(self._slave)
            self.bridge_end: str | serial.SerialBase = self.path
        elif kind == "inprocess":
            self.path = f"inprocess://sim{next(_line_numbers)}-{name}"
            self._device = serial.serial_for_url(f"{self.path}?end=device", baudrate=baud)
            self.bridge_end = self.path
        elif kind == "loop":
            self._loop = serial.serial_for_url("loop://", baudrate=baud, timeout=0.05)
            self.bridge_end = self._loop
        else:
            raise ValueError(
                f"{name}: link mode must be 'pty', 'inprocess' or 'loop' (got {mode!r})"
            )
        # (time written, bytes): the line is busy from then on, however late the pacer runs.
        self._queue: queue.SimpleQueue[tuple[float, bytes] | None] = queue.SimpleQueue()
        self._pacer: threading.Thread | None = None
        if pace:
            self._pacer = threading.Thread(target=self._pace_loop, name=f"pace-{name}", daemon=True)
            self._pacer.start()

    # ------------------------------------------------------------------ faults
    def set_dropout(self, active: bool) -> None:
        self._dropout = bool(active)

    @property
    def dropout(self) -> bool:
        return self._dropout

    def set_garbage(self, n_bytes_per_write: int, rng: np.random.Generator | None = None) -> None:
        if n_bytes_per_write < 0:
            raise ValueError(f"{self.name}: garbage bytes per write must be >= 0")
        if n_bytes_per_write and rng is None:
            raise ValueError(f"{self.name}: set_garbage needs an rng")
        self._garbage_n = n_bytes_per_write
        self._garbage_rng = rng

    def inject_garbage(self, n_bytes: int, rng: np.random.Generator) -> None:
        self._send(rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes())

    # ------------------------------------------------------------------ data
    def write(self, data: bytes) -> None:
        """Send one frame (or any bytes) as the device would."""
        if self._dropout:
            self.dropped_bytes += len(data)
            return
        if self._garbage_n and self._garbage_rng is not None:
            g = self._garbage_rng.integers(0, 256, self._garbage_n, dtype=np.uint8).tobytes()
            data = g + data
        self._send(data)

    def _send(self, data: bytes) -> None:
        if self._closed or not data:
            return
        if self.pace:
            self._queue.put((time.monotonic(), bytes(data)))
        else:
            self._emit(data)

    def _emit(self, data: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            if self.kind == "pty":
                view = memoryview(data)
                while view:
                    try:
                        n = os.write(self._master, view)
                    except BlockingIOError:
                        self.overrun_bytes += len(view)
                        return
                    except OSError as e:
                        if e.errno == errno.EIO:  # no reader side at all
                            self.overrun_bytes += len(view)
                            return
                        raise
                    self.bytes_written += n
                    view = view[n:]
            elif self.kind == "inprocess":
                n = self._device.write(data)  # takes what fits in the bridge's buffer
                self.bytes_written += n
                self.overrun_bytes += len(data) - n
            else:
                room = self._loop.buffer_size - self._loop.in_waiting
                if len(data) > room:
                    self.overrun_bytes += len(data) - max(room, 0)
                    data = data[: max(room, 0)]
                if data:
                    self._loop.write(data)
                    self.bytes_written += len(data)

    def _pace_loop(self) -> None:
        # The line is busy until `free_at`; byte k of a chunk written at `written` has fully
        # arrived at start + (k + 1) * byte_time, start = max(written, free_at). Emit every
        # byte that is due, then sleep to the next (at least quantum_s: bursts).
        free_at = 0.0
        while True:
            item = self._queue.get()
            if item is None or self._stopping:
                return
            written, chunk = item
            start = max(written, free_at)
            sent = 0
            while sent < len(chunk):
                now = time.monotonic()
                due = min(len(chunk), int((now - start) / self.byte_time_s))
                if due > sent:
                    self._emit(chunk[sent:due])
                    sent = due
                    continue
                time.sleep(max(self.quantum_s, start + (sent + 1) * self.byte_time_s - now))
                if self._stopping:
                    return
            free_at = start + len(chunk) * self.byte_time_s

    def close(self) -> None:
        """Stop the pacer and release the pty or loop port; idempotent."""
        if self._closed:
            return
        self._stopping = True
        if self._pacer is not None:
            self._queue.put(None)
            self._pacer.join(timeout=2.0)
        with self._lock:
            self._closed = True
            if self.kind == "pty":
                os.close(self._master)
                os.close(self._slave)
            elif self.kind == "inprocess":
                self._device.close()
            else:
                self._loop.close()

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
