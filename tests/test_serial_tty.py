"""The serial reader on a real kernel tty (a pty here): it sets termios VMIN to the bytes
that complete the frame begun, so that its read wakes once a frame can be complete
(drivers/serial_sensors.py, the module docstring). What must hold whatever the chunking:
every sample the decoder would give for the same byte stream, stamped no later than its
last byte; bytes that complete no frame still reach the decoder (at the read's time-out,
at once for a lockstep wait); close() prompt; a borrowed port given back as it was."""

from __future__ import annotations

import asyncio
import dataclasses
import fcntl
import os
import termios
import time

import numpy as np
import pytest
import serial

from drivers.serial_frames import (
    GYRO_FRAME_LEN,
    INCLINO_FRAME_LEN,
    GyroDecoder,
    InclinometerDecoder,
    encode_gyro,
    encode_inclinometer,
)
from drivers.serial_sensors import SerialSensor, open_gyro, open_inclinometer
from firmware_sim.serial_sensors import SerialLink

pytestmark = pytest.mark.timeout(30)
PERIOD_S = 0.02  # 50 Hz
INCLINO_BAUD = 19200
GYRO_BAUD = 115200


class RecordingDecoder:
    """A decoder that keeps every sample it gives, to compare with one fed all at once."""

    def __init__(self, inner: GyroDecoder | InclinometerDecoder) -> None:
        self.inner = inner
        self.samples: list = []

    def feed(self, data: bytes, rx_time: float = 0.0) -> list:
        out = self.inner.feed(data, rx_time)
        self.samples.extend(out)
        return out

    def stats(self) -> dict[str, int]:
        return self.inner.stats()

    @property
    def frame_len(self) -> int:
        return self.inner.frame_len

    @property
    def pending_bytes(self) -> int:
        return self.inner.pending_bytes


class CountedPort:
    """A pty opened with pyserial whose read() calls are counted (each is a wake)."""

    def __init__(self, path: str, baud: int) -> None:
        self.port = serial.serial_for_url(path, baud, timeout=0.25)
        self.reads = 0
        read = self.port.read

        def counted(size: int = 1) -> bytes:
            self.reads += 1
            return read(size)

        self.port.read = counted  # type: ignore[method-assign]


def _vmin(port: serial.SerialBase) -> int:
    return int(termios.tcgetattr(port.fd)[6][termios.VMIN])


async def _until(cond, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(0.002)
    return True


@pytest.mark.parametrize("kind", ["gyro", "inclinometer"])
def test_paced_whole_frames_are_one_read_each(kind: str) -> None:
    """At the line's baud rate in 1 ms bursts (13 for an inclinometer line), the reader
    reads each frame once, at its last byte (the frame sleep read 3-3.5 times a frame)."""
    baud = GYRO_BAUD if kind == "gyro" else INCLINO_BAUD
    frames = [
        encode_gyro(k, 1, 0.5 * k) if kind == "gyro" else encode_inclinometer(0.01 * k, -0.02 * k)
        for k in range(40)
    ]
    opener = open_gyro if kind == "gyro" else open_inclinometer

    async def run() -> tuple[int, list, dict, list[float]]:
        with SerialLink("pty", baud=baud, pace=True, name=kind, quantum_s=0.001) as link:
            counted = CountedPort(link.path, baud)
            sensor = opener(counted.port, baud)
            lags = []
            try:
                await asyncio.sleep(0.05)
                reads0 = counted.reads
                got = []
                for f in frames:
                    before = sensor.count
                    t = time.monotonic()
                    link.write(f)
                    s = await sensor.wait_newer(before, timeout_s=1.0)
                    got.append(s)
                    # The frame's last byte is due len * byte time after the write.
                    lags.append(s.rx_time - (t + len(f) * 10 / baud))
                    await asyncio.sleep(PERIOD_S)
                return counted.reads - reads0, got, sensor.stats, lags
            finally:
                sensor.close()
                counted.port.close()

    reads, got, st, lags = asyncio.run(run())
    assert (st["frames"], st["crc_errors"], st["resyncs"], st["garbage_bytes"]) == (40, 0, 0, 0)
    ref = GyroDecoder() if kind == "gyro" else InclinometerDecoder()
    want = ref.feed(b"".join(frames))
    assert [dataclasses.replace(s, rx_time=0.0) for s in got] == want
    assert min(lags) >= -0.002  # never before the last byte can have come (pacer's quantum)
    # (Measured: 40 reads for 40 frames; 120-140 with the frame sleep.)
    assert reads <= 1.25 * len(frames), f"{reads} reads for {len(frames)} frames"


def _messy_stream(kind: str, rng: np.random.Generator) -> bytes:
    """Good frames with, between them: random garbage, a frame that lost a byte, a frame
    with a bad check, a false header, a header split across the garbage, and a frame cut
    short by the next (a resync inside a begun frame)."""
    if kind == "gyro":
        frame = [encode_gyro(k, 1, 0.25 * k) for k in range(30)]
        header = b"\xa5\x5a"
    else:
        frame = [encode_inclinometer(0.01 * k, 0.5 - 0.02 * k) for k in range(30)]
        header = b"X="
    out = bytearray()
    for k, f in enumerate(frame):
        case = k % 6
        if case == 1:
            out += rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        elif case == 2:
            cut = int(rng.integers(0, len(f)))
            f = f[:cut] + f[cut + 1 :]  # a lost byte
        elif case == 3:
            other = b"0" if f[-3:-2] != b"0" else b"1"  # still a hex digit: a CRC error
            bad = other if kind == "inclinometer" else bytes([f[-3] ^ 0x10])
            f = f[:-3] + bad + f[-2:]  # a bad check
        elif case == 4:
            out += header + rng.integers(0, 256, 5, dtype=np.uint8).tobytes()  # false start
        elif case == 5:
            out += f[: len(f) // 2]  # cut short: the next frame follows at once
        out += f
    return bytes(out)


@pytest.mark.parametrize("kind", ["gyro", "inclinometer"])
def test_a_messy_stream_in_any_chunks_decodes_as_the_whole_stream_does(kind: str) -> None:
    """Garbage, lost bytes, bad checks, false headers and frames cut short, written in
    random chunks at random gaps: the samples (values and order) and every decoder counter
    are those of the decoder fed the whole stream at once, and every byte is decoded,
    the last partial ones too (at the read's time-out)."""
    rng = np.random.default_rng(19)
    stream = _messy_stream(kind, rng)
    tail = stream[:7] if kind == "gyro" else stream[:19]  # ends the stream mid-frame
    stream += tail
    ref = GyroDecoder() if kind == "gyro" else InclinometerDecoder()
    want = ref.feed(stream)
    baud = GYRO_BAUD if kind == "gyro" else INCLINO_BAUD

    async def run() -> tuple[list, dict]:
        with SerialLink("pty", baud=baud, name=kind) as link:
            rec = RecordingDecoder(GyroDecoder() if kind == "gyro" else InclinometerDecoder())
            sensor = SerialSensor(link.path, baud, rec, kind, read_timeout_s=0.05).start()
            try:
                pos = 0
                while pos < len(stream):
                    n = int(rng.integers(1, 30))
                    link.write(stream[pos : pos + n])
                    pos += n
                    await asyncio.sleep(float(rng.uniform(0, 0.004)))
                assert await _until(lambda: sensor.stats["bytes"] == len(stream))
                return rec.samples, sensor.stats
            finally:
                sensor.close()

    got, st = asyncio.run(run())
    assert [dataclasses.replace(s, rx_time=0.0) for s in got] == want
    assert [s.rx_time for s in got] == sorted(s.rx_time for s in got)
    assert {k: v for k, v in st.items() if k not in ("samples", "read_errors")} == ref.stats()
    assert st["resyncs"] > 0 and st["crc_errors"] > 0  # the stream did exercise them


def test_a_line_gone_silent_mid_frame() -> None:
    """Half a line, then silence: the half is decoded at the read's time-out (it completes
    nothing); a new whole line after it is a sample at once, the half counted as garbage."""
    first = encode_inclinometer(1.0, 2.0)
    second = encode_inclinometer(3.0, 4.0)

    async def run() -> None:
        with SerialLink("pty", baud=INCLINO_BAUD, name="incl") as link:
            sensor = SerialSensor(
                link.path, INCLINO_BAUD, InclinometerDecoder(), "incl", read_timeout_s=0.1
            ).start()
            try:
                await asyncio.sleep(0.05)
                link.write(first[:12])
                t = time.monotonic()
                assert await _until(lambda: sensor.stats["bytes"] == 12, timeout_s=2.0)
                assert time.monotonic() - t < 0.1 + 0.5  # the read's time-out, and slack
                assert sensor.count == 0
                t = time.monotonic()
                link.write(second)
                s = await sensor.wait_newer(0, timeout_s=1.0)
                assert s is not None and s.rx_time - t < 0.05
                assert s.roll_rad == pytest.approx(np.radians(3.0))
                st = sensor.stats
                assert (st["frames"], st["garbage_bytes"], st["bytes"]) == (1, 12, 12 + 26)
                # And a line whose rest comes late completes when it comes.
                link.write(first[:20])
                await asyncio.sleep(0.3)
                t = time.monotonic()
                link.write(first[20:])
                s = await sensor.wait_newer(1, timeout_s=1.0)
                assert s is not None and s.rx_time - t < 0.05
                assert s.roll_rad == pytest.approx(np.radians(1.0))
            finally:
                sensor.close()

    asyncio.run(run())


def test_bytes_there_when_a_read_starts_are_decoded_at_once() -> None:
    """Bytes already waiting when the reader starts a read, fewer than its VMIN (the rest
    of a line begun), are taken at once (a non-blocking read), not at the 10 s time-out."""

    async def run() -> tuple[float, int]:
        with SerialLink("pty", baud=INCLINO_BAUD, name="incl") as link:
            port = serial.serial_for_url(link.path, INCLINO_BAUD, timeout=0.5)
            link.write(encode_inclinometer(1.0, 2.0)[:9])
            assert await _until(lambda: port.in_waiting == 9)
            sensor = SerialSensor(
                port, INCLINO_BAUD, InclinometerDecoder(), "incl", read_timeout_s=10.0
            )
            t = time.monotonic()
            sensor.start()
            try:
                assert await _until(lambda: sensor.stats["bytes"] == 9)
                waited = time.monotonic() - t
                assert await _until(lambda: _vmin(port) == INCLINO_FRAME_LEN - 9)
                return waited, sensor.count
            finally:
                sensor.close()
                port.close()

    waited, count = asyncio.run(run())
    assert waited < 2.0 and count == 0


def test_close_while_a_frame_is_begun_is_prompt_and_gives_the_port_back() -> None:
    """close() cancels the read waiting for a frame's rest (here with a 10 s time-out), and
    a borrowed port gets its VMIN back, so that its owner's reads behave as before."""

    async def run() -> None:
        with SerialLink("pty", baud=GYRO_BAUD, name="gyro") as link:
            port = serial.serial_for_url(link.path, GYRO_BAUD, timeout=0.5)
            vmin_before = _vmin(port)
            sensor = SerialSensor(port, GYRO_BAUD, GyroDecoder(), "gyro", read_timeout_s=10.0)
            sensor.start()
            try:
                assert await _until(lambda: _vmin(port) == GYRO_FRAME_LEN)
                link.write(encode_gyro(1, 1, 1.0)[:4])
                assert await _until(
                    lambda: sensor.stats["bytes"] == 0 and _vmin(port) == GYRO_FRAME_LEN
                )
                t = time.monotonic()
                sensor.close()
                assert time.monotonic() - t < 2.0  # not the 10 s time-out
                assert _vmin(port) == vmin_before
                t = time.monotonic()
                assert port.read(4) == encode_gyro(1, 1, 1.0)[:4]
                assert time.monotonic() - t < 0.4  # read at once, not at the 0.5 s time-out
            finally:
                sensor.close()
                port.close()

    asyncio.run(run())


def test_a_lockstep_wait_takes_the_bytes_of_a_begun_frame_at_once() -> None:
    """wait_bytes for bytes that complete no frame (here 5 of a 26-byte line, a 10 s read
    time-out) must not wait for the rest of the frame: it cancels the read, the reader
    takes them with VMIN 1; the rest then completes the sample."""
    frame = encode_inclinometer(0.5, -0.5)

    async def run() -> tuple[bool, float, int]:
        with SerialLink("pty", baud=INCLINO_BAUD, name="incl") as link:
            sensor = SerialSensor(
                link.path, INCLINO_BAUD, InclinometerDecoder(), "incl", read_timeout_s=10.0
            ).start()
            try:
                await asyncio.sleep(0.05)
                link.write(frame[:5])
                await asyncio.sleep(0.05)  # the reader waits with VMIN 26
                t = time.monotonic()
                ok = await sensor.wait_bytes(5, 5.0)
                waited = time.monotonic() - t
                link.write(frame[5:])
                assert await sensor.wait_bytes(len(frame), 5.0)
                return ok, waited, sensor.count
            finally:
                sensor.close()

    ok, waited, count = asyncio.run(run())
    assert ok and waited < 2.0 and count == 1


def test_ports_that_are_not_ttys_keep_their_own_reads() -> None:
    """loop:// (no fd) and inprocess:// (its own whole-frame reads) never get VMIN."""
    with SerialLink("loop", baud=INCLINO_BAUD, name="incl") as link:
        sensor = open_inclinometer(link.bridge_end, INCLINO_BAUD)
        try:
            link.write(encode_inclinometer(0.1, 0.2))
            deadline = time.monotonic() + 5.0
            while sensor.count == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert sensor.count == 1
            assert sensor._tty_fd is None  # noqa: SLF001
        finally:
            sensor.close()


def test_a_tty_with_a_blocking_fd_keeps_the_frame_sleep() -> None:
    """The bytes below VMIN are taken by a read that must not wait: on a blocking fd that
    read would wait for VMIN, so such a port is read as before, frames intact."""
    with SerialLink("pty", baud=GYRO_BAUD, name="gyro") as link:
        port = serial.serial_for_url(link.path, GYRO_BAUD, timeout=0.25)
        flags = fcntl.fcntl(port.fd, fcntl.F_GETFL)
        fcntl.fcntl(port.fd, fcntl.F_SETFL, flags & ~os.O_NONBLOCK)
        vmin_before = _vmin(port)
        sensor = open_gyro(port, GYRO_BAUD)
        try:
            for k in range(3):
                link.write(encode_gyro(k, 1, 1.0))
            deadline = time.monotonic() + 5.0
            while sensor.count < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert sensor.count == 3
            assert sensor._tty_fd is None and _vmin(port) == vmin_before  # noqa: SLF001
        finally:
            sensor.close()
            port.close()
