"""The in-process serial line (drivers/serial_urls/protocol_inprocess.py) as a pyserial
port: real bytes through serial_for_url("inprocess://..."), pyserial's read semantics
(partial reads, timeouts, blocking), close and cancel_read ending a blocked read, overruns,
and the built-in simulator's link and fault injections over it."""

from __future__ import annotations

import asyncio
import itertools
import threading
import time

import numpy as np
import pytest
import serial

import drivers.serial_urls  # noqa: F401  (registers inprocess://)
from drivers.serial_frames import GYRO_FRAME_LEN
from drivers.serial_sensors import open_gyro
from firmware_sim.serial_sensors import GyroEmulator, SerialLink
from rover_hil.config import load

pytestmark = pytest.mark.timeout(30)
_names = itertools.count()


def _pair(**host_kw) -> tuple[serial.SerialBase, serial.SerialBase]:
    """(device end, host end) of a fresh line."""
    url = f"inprocess://test{next(_names)}"
    device = serial.serial_for_url(f"{url}?end=device", baudrate=115200)
    host = serial.serial_for_url(url, baudrate=115200, **host_kw)
    return device, host


def test_bytes_cross_in_both_directions_and_partial_reads_return_what_is_there() -> None:
    device, host = _pair(timeout=0.05)
    try:
        assert device.write(b"hello world") == 11
        assert (host.in_waiting, device.out_waiting) == (11, 11)
        assert host.read(5) == b"hello"
        t0 = time.monotonic()
        assert host.read(100) == b" world"  # fewer than asked: what there is, at the timeout
        assert time.monotonic() - t0 >= 0.04
        assert host.read(1) == b""  # nothing: empty at the timeout
        assert host.write(b"ack") == 3
        assert device.read(3) == b"ack"  # the other direction; the device reads it back
        assert host.in_waiting == 0 and device.in_waiting == 0
    finally:
        host.close()
        device.close()


def test_a_read_returns_as_soon_as_its_bytes_are_there_and_timeout_zero_never_blocks() -> None:
    device, host = _pair(timeout=5.0)
    try:
        threading.Timer(0.05, device.write, (b"abc",)).start()
        t0 = time.monotonic()
        assert host.read(3) == b"abc"
        assert time.monotonic() - t0 < 2.0  # woken by the write, not by the 5 s timeout
        host.timeout = 0
        device.write(b"xy")
        assert host.read(10) == b"xy"
        assert host.read(10) == b""
    finally:
        host.close()
        device.close()


class _CountedCondition(threading.Condition):
    """A Condition that counts the waits it serves (each one a thread wake)."""

    waits = 0

    def wait(self, timeout: float | None = None) -> bool:
        self.waits += 1
        return super().wait(timeout)


def test_a_waiting_read_is_woken_once_when_its_bytes_are_all_there() -> None:
    """A read(n) that waits is not woken for each chunk written before its n bytes are
    there (a paced line writes a frame in 5-13 chunks), and returns as soon as they are."""
    device, host = _pair(timeout=5.0)
    cond = host._line.cond = _CountedCondition(threading.Lock())
    try:
        got: list = []
        reader = threading.Thread(target=lambda: got.append((host.read(10), time.monotonic())))
        reader.start()
        time.sleep(0.05)
        for b in b"012345678":
            device.write(bytes([b]))
            time.sleep(0.005)
        t_last = time.monotonic()
        device.write(b"9")
        reader.join(5.0)
        ((data, t_rx),) = got
        assert data == b"0123456789" and t_rx - t_last < 2.0  # not the 5 s timeout
        assert cond.waits == 1
    finally:
        host.close()
        device.close()


@pytest.mark.parametrize("how", ["close", "cancel_read"])
def test_close_or_cancel_read_wakes_a_blocked_reader(how) -> None:
    device, host = _pair(timeout=None)  # blocks until its bytes come
    got: list[bytes] = []
    t = threading.Thread(target=lambda: got.append(host.read(10)))
    try:
        t.start()
        time.sleep(0.1)
        assert t.is_alive()
        getattr(host, how)()
        t.join(2.0)
        assert not t.is_alive() and got == [b""]
    finally:
        host.close()
        device.close()


def test_bytes_beyond_the_readers_buffer_are_lost_as_an_overrun() -> None:
    device, host = _pair(timeout=0)
    try:
        assert device.write(bytes(host.buffer_size - 10)) == host.buffer_size - 10
        assert device.write(b"0123456789abc") == 10  # what fits; the rest is lost
        assert len(host.read(10_000)) == host.buffer_size
    finally:
        host.close()
        device.close()


def test_an_end_opens_once_either_end_may_open_first_and_bad_urls_say_why() -> None:
    url = f"inprocess://test{next(_names)}"
    host = serial.serial_for_url(url, baudrate=9600, timeout=0.1)
    with pytest.raises(serial.SerialException, match="host end is already open"):
        serial.serial_for_url(url, baudrate=9600)
    device = serial.serial_for_url(f"{url}?end=device", baudrate=9600)
    device.write(b"late")
    assert host.read(4) == b"late"
    host.close()
    device.close()
    with pytest.raises(serial.SerialException, match="needs a name"):
        serial.serial_for_url("inprocess://", baudrate=9600)
    with pytest.raises(serial.SerialException, match="unknown option end='middle'"):
        serial.serial_for_url(f"{url}?end=middle", baudrate=9600)
    with pytest.raises(serial.PortNotOpenError):
        host.read(1)


def test_the_simulators_link_and_its_faults_over_an_inprocess_line() -> None:
    """Through SerialLink("inprocess") and the driver, as the built-in simulator wires them:
    frames decode, injected garbage is skipped and counted, a dropout sends nothing."""
    cfg = load()
    baud = cfg.sensors.gyro.baud
    emu = GyroEmulator(cfg, np.random.default_rng(1))
    rng = np.random.default_rng(2)

    async def run() -> tuple[dict, int]:
        with SerialLink("inprocess", baud=baud, name="gyro") as link:
            assert isinstance(link.bridge_end, str) and link.bridge_end.startswith("inprocess://")
            sensor = open_gyro(link.bridge_end, baud)  # opened like a device path
            try:
                for k in range(10):
                    if k == 3:
                        link.inject_garbage(40, rng)
                    link.set_dropout(k == 6)
                    link.write(emu.frame(0.02 * k, 0.1))
                    assert await sensor.wait_bytes(link.bytes_written, 5.0)
                return sensor.stats, link.dropped_bytes
            finally:
                sensor.close()

    st, dropped = asyncio.run(run())
    assert dropped == GYRO_FRAME_LEN
    assert st["samples"] == 9  # one of ten frames silenced
    assert st["garbage_bytes"] >= 40 - GYRO_FRAME_LEN and st["crc_errors"] == 0
    assert st["lost"] == 1  # the silenced frame's sequence number is missing


def test_delivery_in_the_writers_thread_keeps_order_and_detaches() -> None:
    device, host = _pair(timeout=0)
    got: list[tuple[bytes, str]] = []
    try:
        device.write(b"early")  # buffered before anyone takes delivery: handed over first
        host.deliver_in_writer(lambda b: got.append((b, threading.current_thread().name)))
        device.write(b"one")
        t = threading.Thread(target=device.write, args=(b"two",), name="writer")
        t.start()
        t.join()
        me = threading.current_thread().name
        assert got == [(b"early", me), (b"one", me), (b"two", "writer")]
        assert host.in_waiting == 0 and host.read(10) == b""  # delivered, not buffered
        host.deliver_in_writer(None)
        device.write(b"three")
        assert len(got) == 3 and host.read(10) == b"three"  # buffered for read() again
        taken: list[bytes] = []
        host.deliver_in_writer(taken.append)
        host.close()  # detaches: the receiver gets nothing after close
        device.write(b"four")
        assert taken == []
    finally:
        host.close()
        device.close()


def test_a_lockstep_sensor_decodes_in_the_writers_thread_without_a_reader_thread() -> None:
    """in_writer=True on an inprocess:// line: the simulator's write decodes the frame before
    it returns (no thread to wake), wait_bytes is then already satisfied; on loop:// (no
    delivery in the writer) the same call falls back to the reader thread."""
    cfg = load()
    baud = cfg.sensors.gyro.baud
    emu = GyroEmulator(cfg, np.random.default_rng(3))

    async def run(mode: str) -> tuple[int, int, bool]:
        with SerialLink(mode, baud=baud, name="gyro") as link:
            sensor = open_gyro(link.bridge_end, baud, in_writer=True)
            try:
                threads = sum(t.name == "serial-gyro" for t in threading.enumerate())
                link.write(emu.frame(0.0, 0.1))
                seen_at_once = sensor.count
                ok = await sensor.wait_bytes(link.bytes_written, 5.0)
                return threads, seen_at_once, ok and sensor.count == 1
            finally:
                sensor.close()

    assert asyncio.run(run("inprocess")) == (0, 1, True)
    threads, _, ok = asyncio.run(run("loop"))
    assert threads == 1 and ok


@pytest.mark.parametrize("realtime", [False, True])
def test_the_builtin_simulator_decodes_in_the_writer_only_in_lockstep(realtime) -> None:
    """The bridge's wiring (rover_hil/backends.py): lockstep on the built-in simulator takes
    delivery in the writer (no reader threads); a real-time run keeps the reader threads,
    the path hardware and the bridge's CPU budget use."""
    from rover_hil import backends

    cfg = load(bus="sim", overrides=["sim.profile=ideal"])

    async def run() -> tuple[set[str], bool]:
        async with backends.builtin_sim_io(cfg, realtime=realtime, camera=False) as io:
            names = {t.name for t in threading.enumerate()} & {
                "serial-gyro",
                "serial-inclinometer",
            }
            return names, io.cycle_marks is not None and isinstance(io.gyro.stats, dict)

    names, lockstep = asyncio.run(run())
    assert lockstep is not realtime
    assert names == (set() if not realtime else {"serial-gyro", "serial-inclinometer"})
