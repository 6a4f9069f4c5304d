"""Serial sensor readers (drivers/serial_sensors.py) against the emulated devices of
firmware_sim/serial_sensors.py over real kernel ptys (and over the in-process lines:
inprocess://, pyserial's loop://)."""

from __future__ import annotations

import asyncio
import math
import os
import time

import numpy as np
import pytest
import serial

from drivers.serial_frames import GYRO_FRAME_LEN, INCLINO_FRAME_LEN, encode_gyro
from drivers.serial_sensors import (
    GyroSample,
    InclinometerSample,
    SerialSensor,
    open_gyro,
    open_inclinometer,
)
from firmware_sim.serial_sensors import GyroEmulator, InclinometerEmulator, SerialLink
from rover_hil.config import load
from rover_hil.errors import ConfigError

pytestmark = pytest.mark.timeout(30)
PERIOD_S = 0.02  # 50 Hz, the sensors' configured rate (asserted below)


@pytest.fixture(scope="module")
def cfg():
    c = load()
    assert c.sensors.gyro.rate_hz == c.sensors.inclinometer.rate_hz == 1 / PERIOD_S
    return c


async def _stream(link: SerialLink, frames: list[bytes], sensor: SerialSensor) -> list:
    """Write frames at 50 Hz and collect what the reader makes available after each."""
    got = []
    for f in frames:
        before = sensor.count
        link.write(f)
        s = await sensor.wait_newer(before, timeout_s=0.5)
        got.append(s)
        await asyncio.sleep(PERIOD_S)
    return got


def test_gyro_streams_at_50hz_over_a_pty(cfg) -> None:
    baud = cfg.sensors.gyro.baud
    emu = GyroEmulator(cfg, np.random.default_rng(0))
    frames = [emu.frame(k * PERIOD_S, 0.2 * math.sin(k / 10)) for k in range(50)]

    async def run() -> None:
        with SerialLink("pty", baud=baud, pace=True, name="gyro") as link:
            assert link.path is not None and os.path.exists(link.path)
            sensor = open_gyro(link.path, baud)
            try:
                got = await _stream(link, frames, sensor)
            finally:
                sensor.close()
        assert all(isinstance(s, GyroSample) for s in got)
        assert [s.seq for s in got] == list(range(50))
        rx = [s.rx_time for s in got]
        assert rx == sorted(rx)
        st = sensor.stats
        assert (st["frames"], st["crc_errors"], st["gaps"], st["resyncs"]) == (50, 0, 0, 0)
        assert st["bytes"] == 50 * GYRO_FRAME_LEN

    asyncio.run(run())


def test_inclinometer_is_paced_at_the_baud_byte_rate_over_a_pty(cfg) -> None:
    baud = cfg.sensors.inclinometer.baud
    emu = InclinometerEmulator(cfg, np.random.default_rng(1))
    roll, pitch = math.radians(3.0), math.radians(-2.0)
    n = 20

    async def run() -> list:
        with SerialLink("pty", baud=baud, pace=True, name="inclinometer") as link:
            sensor = open_inclinometer(link.path, baud)
            try:
                # A burst of n lines must take at least n * 26 byte times to arrive
                # (a lower bound: host pauses can only make it later).
                t0 = time.monotonic()
                for k in range(n):
                    link.write(emu.frame(k * PERIOD_S, roll, pitch))
                last = await sensor.wait_newer(n - 1, timeout_s=2.0)
                assert last is not None
                assert last.rx_time - t0 >= n * INCLINO_FRAME_LEN * 10 / baud * 0.98
                return [last]
            finally:
                sensor.close()

    (last,) = asyncio.run(run())
    assert isinstance(last, InclinometerSample)
    assert math.degrees(last.roll_rad) == pytest.approx(3.0, abs=0.1)  # left side up
    assert math.degrees(last.pitch_rad) == pytest.approx(-2.0, abs=0.1)  # nose down


def test_garbage_on_the_line_is_survived(cfg) -> None:
    baud = cfg.sensors.gyro.baud
    rng = np.random.default_rng(2)
    frames = [encode_gyro(k, 1, float(k)) for k in range(40)]

    async def run() -> tuple[list, dict]:
        with SerialLink("pty", baud=baud, pace=False, name="gyro") as link:
            sensor = open_gyro(link.path, baud)
            try:
                got = []
                for k, f in enumerate(frames):
                    if k % 5 == 2:
                        link.inject_garbage(int(rng.integers(1, 60)), rng)
                    if k == 20:
                        link.write(b"\xa5\x5a\xa5")  # a false header right before a frame
                    if 25 <= k < 30:
                        link.set_garbage(7, rng)  # a noisy stretch: garbage glued to frames
                    else:
                        link.set_garbage(0)
                    before = sensor.count
                    link.write(f)
                    got.append(await sensor.wait_newer(before, timeout_s=0.5))
                    await asyncio.sleep(0.002)
                return got, sensor.stats
            finally:
                sensor.close()

    got, st = asyncio.run(run())
    assert [s.seq for s in got] == list(range(40))
    assert [math.degrees(s.yaw_rate_rad_s) for s in got] == pytest.approx(list(range(40)))
    assert st["frames"] == 40 and st["gaps"] == 0
    assert st["resyncs"] >= 8 + 5  # every injection broke sync at least once
    assert st["garbage_bytes"] > 0


def _reading(sensor) -> bool:
    """The sensor's reader thread is alive."""
    return sensor._thread is not None and sensor._thread.is_alive()


def _stale(sensor, max_age_s: float) -> bool:
    """Nothing received for more than max_age_s (by the samples' receive times)."""
    latest = sensor.latest()
    return latest is None or time.monotonic() - latest.rx_time > max_age_s


def test_silent_line_times_out_goes_stale_and_counts_the_gap(cfg) -> None:
    baud = cfg.sensors.gyro.baud
    emu = GyroEmulator(cfg, np.random.default_rng(3))

    async def run() -> None:
        with SerialLink("pty", baud=baud, name="gyro") as link:
            sensor = open_gyro(link.path, baud)
            try:
                assert _stale(sensor, 1.0)  # nothing yet
                assert await sensor.wait_newer(0, timeout_s=0.05) is None
                for k in range(5):
                    link.write(emu.frame(k * PERIOD_S, 0.0))
                s = await sensor.wait_newer(4, timeout_s=1.0)
                assert s is not None and s.seq == 4
                assert not _stale(sensor, 0.5)
                link.set_dropout(True)  # the device goes silent but keeps counting
                for k in range(5, 15):
                    link.write(emu.frame(k * PERIOD_S, 0.0))
                assert await sensor.wait_newer(sensor.count, timeout_s=0.15) is None
                assert _stale(sensor, 0.1)
                link.set_dropout(False)
                link.write(emu.frame(15 * PERIOD_S, 0.0))
                s = await sensor.wait_newer(5, timeout_s=1.0)
                assert s is not None and s.seq == 15
                assert not _stale(sensor, 0.5)
                st = sensor.stats
                assert (st["gaps"], st["lost"]) == (1, 10)
            finally:
                sensor.close()

    asyncio.run(run())


def test_close_is_clean_and_wakes_waiters(cfg) -> None:
    baud = cfg.sensors.inclinometer.baud

    async def run() -> None:
        with SerialLink("pty", baud=baud, name="inclinometer") as link:
            sensor = open_inclinometer(link.path, baud)
            assert _reading(sensor)
            waiter = asyncio.create_task(sensor.wait_newer(0, timeout_s=10.0))
            await asyncio.sleep(0.05)
            t0 = time.monotonic()
            sensor.close()
            assert await asyncio.wait_for(waiter, 2.0) is None
            assert time.monotonic() - t0 < 2.0  # did not sit out the 10 s timeout
            assert not _reading(sensor)
            sensor.close()  # idempotent
            assert await sensor.wait_newer(0, timeout_s=1.0) is None
            with pytest.raises(RuntimeError, match="closed"):
                sensor.start()

    asyncio.run(run())


def test_far_end_vanishing_is_counted_not_fatal(cfg) -> None:
    baud = cfg.sensors.gyro.baud
    link = SerialLink("pty", baud=baud, name="gyro")
    sensor = open_gyro(link.path, baud)
    try:
        link.close()  # the simulator exits: the pty master is gone
        deadline = time.monotonic() + 2.0
        while sensor.stats["read_errors"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sensor.stats["read_errors"] >= 1
        assert _reading(sensor)
    finally:
        sensor.close()
    assert not _reading(sensor)


def test_missing_port_is_a_one_line_config_error() -> None:
    with pytest.raises(ConfigError, match=r"gyro: cannot open serial port '/dev/nonexistent-tty'"):
        open_gyro("/dev/nonexistent-tty", 115200)


@pytest.mark.parametrize("mode", ["inprocess", "loop"])
def test_in_process_links(cfg, mode) -> None:
    emu = InclinometerEmulator(cfg, np.random.default_rng(4))
    baud = cfg.sensors.inclinometer.baud

    async def run() -> None:
        with SerialLink(mode, baud=baud, name="inclinometer") as link:
            sensor = open_inclinometer(link.bridge_end, baud)
            try:
                got = await _stream(
                    link, [emu.frame(k * PERIOD_S, 0.01 * k, 0.0) for k in range(10)], sensor
                )
            finally:
                sensor.close()
            noise = cfg.sim.sensors.inclinometer.noise_deg
            for k, s in enumerate(got):
                assert math.degrees(s.roll_rad) == pytest.approx(
                    math.degrees(0.01 * k), abs=10 * noise
                )

    asyncio.run(run())


def test_paced_bytes_leave_in_bursts_and_keep_up_with_the_line_rate(cfg) -> None:
    """With a pacing quantum (firmware-sim's sim.sensors.serial_pace_quantum_s) bytes still
    never arrive before the baud rate allows, and a stream at the sensor rate does not back
    up however coarse the bursts: the line's time runs on while the pacer sleeps."""
    baud = cfg.sensors.inclinometer.baud
    emu = InclinometerEmulator(cfg, np.random.default_rng(2))
    n = 25

    async def run() -> tuple[float, float, float]:
        with SerialLink("pty", baud=baud, pace=True, name="incl", quantum_s=0.03) as link:
            sensor = open_inclinometer(link.path, baud)
            try:
                t0 = time.monotonic()
                for k in range(n):
                    link.write(emu.frame(k * PERIOD_S, 0.01, 0.02))
                    await asyncio.sleep(PERIOD_S)
                last = await sensor.wait_newer(n - 1, timeout_s=2.0)
                assert last is not None
                return t0, time.monotonic(), last.rx_time
            finally:
                sensor.close()

    t0, t_end_writes, rx = asyncio.run(run())
    assert rx - t0 >= n * INCLINO_FRAME_LEN * 10 / baud * 0.98  # never early
    assert rx - t_end_writes < 0.2  # no backlog: the last frame came one burst after it was due
    with pytest.raises(ValueError, match="quantum"):
        SerialLink("loop", baud=baud, pace=True, quantum_s=-1.0)


@pytest.mark.parametrize("mode", ["inprocess", "pty"])
def test_a_paced_frame_is_read_in_about_one_wake_not_one_per_burst(cfg, mode) -> None:
    """At 19200 baud a 26-byte line takes 13.5 ms and arrives in ~1 ms bursts (the pacing
    quantum): the reader's read waits for the rest of a frame it has begun instead of waking
    for every burst (13 reads a frame before), and still gets every frame intact."""
    baud = cfg.sensors.inclinometer.baud
    emu = InclinometerEmulator(cfg, np.random.default_rng(5))
    n = 20

    async def run() -> tuple[int, dict]:
        with SerialLink(mode, baud=baud, pace=True, name="incl", quantum_s=0.001) as link:
            port = serial.serial_for_url(link.path, baud, timeout=0.02) if link.path else None
            ser = port if port is not None else link.bridge_end
            reads = 0
            read = ser.read

            def counted(size: int = 1) -> bytes:
                nonlocal reads
                reads += 1
                return read(size)

            ser.read = counted  # type: ignore[method-assign]
            sensor = open_inclinometer(ser, baud)
            try:
                await _stream(link, [emu.frame(k * PERIOD_S, 0.01, 0.02) for k in range(n)], sensor)
            finally:
                sensor.close()
                if port is not None:
                    port.close()
            return reads, sensor.stats

    reads, st = asyncio.run(run())
    assert (st["frames"], st["crc_errors"], st["framing_errors"], st["resyncs"]) == (n, 0, 0, 0)
    # Both wake a waiting read once n bytes are there (the pty by its VMIN): one a frame
    # (measured: 21 for 20 on both; the frame sleep read 3 a frame, 15-23 before it).
    assert reads <= 1.5 * n, f"{reads} reads for {n} frames"


def test_a_lockstep_wait_for_bytes_cuts_the_frame_sleep_short(cfg) -> None:
    """Lockstep writes at no baud rate and waits for exactly the bytes written (wait_bytes):
    a reader asleep in a frame it has begun (here 26 s: 10 baud) must not make it wait."""
    emu = InclinometerEmulator(cfg, np.random.default_rng(6))
    frame = emu.frame(0.0, 0.01, 0.02)

    async def run() -> tuple[bool, int]:
        with SerialLink("inprocess", baud=10, name="incl") as link:
            sensor = open_inclinometer(link.bridge_end, 10)
            try:
                link.write(frame[:5])
                deadline = time.monotonic() + 5.0
                while sensor.stats["bytes"] == 0 and time.monotonic() < deadline:
                    await asyncio.sleep(0.01)
                await asyncio.sleep(0.1)  # the reader is now asleep in the begun frame
                link.write(frame[5:])
                ok = await sensor.wait_bytes(len(frame), 5.0)
                return ok, sensor.count
            finally:
                sensor.close()

    assert asyncio.run(run()) == (True, 1)
