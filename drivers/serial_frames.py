"""Byte-exact frame formats of the two serial sensors (docs/protocol.md, "Serial: yaw gyro"
and "Serial: inclinometer"): the encoders the simulator uses and the incremental decoders
the bridge uses, so that both ends share one definition.

Decoders are pure: `feed(data, rx_time)` takes whatever bytes arrived and returns the
samples completed by them. They resynchronise after garbage by scanning for the next header
and, when a candidate frame is rejected, resume the scan one byte later (a rejected
candidate may hide the start of a real frame). They count frames, CRC errors, discarded
bytes, resynchronisations and (gyro) sequence gaps. Device units (deg/s, deg) exist only
here; samples carry radians.
"""

from __future__ import annotations

import binascii
import math
import re
import struct
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

# ---------------------------------------------------------------------- protocol constants
# These define the wire format (docs/protocol.md); they are not tunable parameters.
BITS_PER_BYTE = 10  # 8N1 framing: start bit + 8 data bits + stop bit

GYRO_HEADER = b"\xa5\x5a"
GYRO_FRAME_LEN = 10
GYRO_STATUS_VALID = 0x01  # rate is a measurement (self-test passed, warm)
GYRO_STATUS_SATURATED = 0x02  # true rate beyond the measuring range: value is clipped
GYRO_STATUS_BIT_FAIL = 0x04  # built-in test failed: value must not be used

INCLINO_HEADER = b"X="
INCLINO_FRAME_LEN = 26  # X=+01.234,Y=-00.456*HHHH\r\n
INCLINO_MAX_DEG = 99.999  # widest value the fixed-width field +DD.DDD can carry
INCLINO_LSB_DEG = 0.001  # the field's resolution
_INCLINO_RE = re.compile(rb"X=([+-]\d\d\.\d\d\d),Y=([+-]\d\d\.\d\d\d)\*([0-9A-F]{4})\r\n")


# ---------------------------------------------------------------------- CRC-16/CCITT-FALSE
def crc16_ccitt(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR.
    Check value: crc16_ccitt(b"123456789") == 0x29B1."""
    # binascii's CRC-CCITT is this CRC with the initial value given: C, 0.2 us for a line
    # against 5.6 us for a table loop in Python (every frame, both ends).
    return binascii.crc_hqx(data, 0xFFFF)


# ---------------------------------------------------------------------- samples
@dataclass(frozen=True)
class GyroSample:
    """Yaw rate about the body z axis (slope normal), > 0 counter-clockwise seen from above."""

    yaw_rate_rad_s: float
    seq: int
    status: int
    rx_time: float


@dataclass(frozen=True)
class InclinometerSample:
    """roll > 0 left side up, pitch > 0 nose up (rover_hil.physics.kinematics)."""

    roll_rad: float
    pitch_rad: float
    rx_time: float


# ---------------------------------------------------------------------- encoders
def encode_gyro(seq: int, status: int, rate_deg_s: float) -> bytes:
    """One 10-byte gyro frame; `rate_deg_s` is rounded to float32 on the wire."""
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"gyro frame: seq must be 0..255 (got {seq})")
    if not 0 <= status <= 0xFF:
        raise ValueError(f"gyro frame: status must be 0..255 (got {status})")
    body = GYRO_HEADER + struct.pack(">BBf", seq, status, rate_deg_s)
    return body + struct.pack(">H", crc16_ccitt(body))


def _field(v: float) -> str:
    v = min(INCLINO_MAX_DEG, max(-INCLINO_MAX_DEG, v))
    return f"{v:+07.3f}"


def encode_inclinometer(x_deg: float, y_deg: float) -> bytes:
    """One 26-byte ASCII line: X (roll) and Y (pitch) in degrees, clipped to +-99.999."""
    if not (math.isfinite(x_deg) and math.isfinite(y_deg)):
        raise ValueError(f"inclinometer line: angles must be finite (got {x_deg}, {y_deg})")
    body = f"X={_field(x_deg)},Y={_field(y_deg)}".encode("ascii")
    return body + b"*" + f"{crc16_ccitt(body):04X}".encode("ascii") + b"\r\n"


# ---------------------------------------------------------------------- decoders
S = TypeVar("S", covariant=True)


class Decoder(Protocol[S]):
    """What SerialSensor needs from a decoder."""

    def feed(self, data: bytes, rx_time: float = 0.0) -> list[S]: ...

    def stats(self) -> dict[str, int]: ...

    @property
    def frame_len(self) -> int:
        """Bytes in one frame."""
        ...

    @property
    def pending_bytes(self) -> int:
        """Bytes held back as the possible start of a frame not yet complete (< frame_len)."""
        ...


class _FixedFrameDecoder:
    """Scanner for fixed-length frames that begin with a fixed header."""

    header: bytes = b""
    length: int = 0

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False
        self.bytes = 0  # bytes fed
        self.frames = 0  # frames accepted
        self.crc_errors = 0  # well-formed candidates whose CRC did not match
        self.framing_errors = 0  # candidates with a header but malformed contents
        self.garbage_bytes = 0  # bytes discarded while hunting for a frame
        self.resyncs = 0  # runs of discarded bytes (each one loss of sync)

    def _discard(self, n: int) -> None:
        if n <= 0:
            return
        self.garbage_bytes += n
        if not self._discarding:
            self.resyncs += 1
            self._discarding = True

    def _parse(self, frame: bytes, rx_time: float) -> Any | None:
        raise NotImplementedError  # each format defines its own

    def feed(self, data: bytes, rx_time: float = 0.0) -> list[Any]:
        """Bytes in (any chunking), completed samples out, stamped with `rx_time`."""
        buf = self._buf
        buf += data
        self.bytes += len(data)
        out: list[Any] = []
        pos = 0
        hlen = len(self.header)
        while True:
            i = buf.find(self.header, pos)
            if i < 0:
                # Keep a tail that may be the first bytes of a header split across reads.
                keep = max(pos, len(buf) - (hlen - 1))
                self._discard(keep - pos)
                pos = keep
                break
            self._discard(i - pos)
            pos = i
            if len(buf) - pos < self.length:
                break  # wait for the rest of this candidate
            sample = self._parse(bytes(buf[pos : pos + self.length]), rx_time)
            if sample is None:
                self._discard(1)  # rejected: the next header may start inside it
                pos += 1
                continue
            out.append(sample)
            self.frames += 1
            self._discarding = False
            pos += self.length
        del buf[:pos]
        return out

    @property
    def frame_len(self) -> int:
        return self.length

    @property
    def pending_bytes(self) -> int:
        """Bytes held back as the possible start of a frame not yet complete."""
        return len(self._buf)

    # Each decoder's stats() lists the counters it keeps (the gyro's adds its sequence
    # counters to these): alike in shape, not the same counters.
    def stats(self) -> dict[str, int]:
        return {
            "bytes": self.bytes,
            "frames": self.frames,
            "crc_errors": self.crc_errors,
            "framing_errors": self.framing_errors,
            "garbage_bytes": self.garbage_bytes,
            "resyncs": self.resyncs,
        }


class GyroDecoder(_FixedFrameDecoder):
    """Binary gyro frames -> GyroSample; tracks the 8-bit sequence counter."""

    header = GYRO_HEADER
    length = GYRO_FRAME_LEN

    def __init__(self) -> None:
        super().__init__()
        self.gaps = 0  # times the sequence jumped by more than one
        self.lost = 0  # frames missing by the counter (mod 256: a gap of 256+ aliases)
        self.duplicates = 0  # same sequence number twice in a row
        self._last_seq: int | None = None

    def _parse(self, frame: bytes, rx_time: float) -> GyroSample | None:
        (crc,) = struct.unpack_from(">H", frame, 8)
        if crc16_ccitt(frame[:8]) != crc:
            self.crc_errors += 1
            return None
        seq, status, rate_deg_s = struct.unpack_from(">BBf", frame, 2)
        if not math.isfinite(rate_deg_s):
            self.framing_errors += 1
            return None
        if self._last_seq is not None:
            step = (seq - self._last_seq) & 0xFF
            if step == 0:
                self.duplicates += 1
            elif step != 1:
                self.gaps += 1
                self.lost += step - 1
        self._last_seq = seq
        return GyroSample(math.radians(rate_deg_s), seq, status, rx_time)

    def stats(self) -> dict[str, int]:
        return {
            **super().stats(),
            "gaps": self.gaps,
            "lost": self.lost,
            "duplicates": self.duplicates,
        }


class InclinometerDecoder(_FixedFrameDecoder):
    """ASCII inclinometer lines -> InclinometerSample (X = roll, Y = pitch)."""

    header = INCLINO_HEADER
    length = INCLINO_FRAME_LEN

    def _parse(self, frame: bytes, rx_time: float) -> InclinometerSample | None:
        m = _INCLINO_RE.fullmatch(frame)
        if m is None:
            self.framing_errors += 1
            return None
        if crc16_ccitt(frame[:19]) != int(m.group(3), 16):
            self.crc_errors += 1
            return None
        x_deg, y_deg = float(m.group(1)), float(m.group(2))
        return InclinometerSample(math.radians(x_deg), math.radians(y_deg), rx_time)

    def stats(self) -> dict[str, int]:
        # The line has no sequence counter: losses show as silence (the supervisor's dropout rows).
        return {**super().stats(), "gaps": 0}
