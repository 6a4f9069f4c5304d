#!/usr/bin/env python3
"""Benchmark: serial sample latency, emulator write -> availability to the bridge, on real
ptys at 50 Hz, beside a bare pyserial readline baseline measured in the same run.

Latency is time.monotonic() at availability minus time.monotonic() just before the
emulator's os.write (the pty is written unpaced, so this is software overhead only; the
line time of a real UART, 10 bits per byte at the baud, comes on top for every method).

  baseline     a thread blocked in pyserial readline() on the ASCII inclinometer line
  ours/thread  SerialSensor: the reader thread's receipt stamp (rx_time) of a decoded sample
  ours/async   SerialSensor: when `await wait_newer()` returns in the asyncio loop

Usage: .venv/bin/python tools/bench_serial.py [--seconds 10] [--rate-hz 50]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import serial

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from drivers.serial_frames import encode_gyro, encode_inclinometer  # noqa: E402
from drivers.serial_sensors import open_gyro, open_inclinometer  # noqa: E402
from firmware_sim.serial_sensors import SerialLink  # noqa: E402


def _writer(link: SerialLink, frames: list[bytes], period_s: float, t_write: list[float]) -> None:
    """Write one frame per period on absolute deadlines, recording each write time."""
    t0 = time.monotonic() + 0.1
    for k, f in enumerate(frames):
        delay = t0 + k * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t_write[k] = time.monotonic()
        link.write(f)


def _inclino_frames(n: int) -> list[bytes]:
    # Frame k carries roll = k millidegrees, so the reader can tell which frame it got.
    return [encode_inclinometer(k * 0.001, 0.0) for k in range(n)]


def bench_baseline(n: int, period_s: float, baud: int) -> np.ndarray:
    with SerialLink("pty", baud=baud, name="baseline") as link:
        ser = serial.Serial(link.path, baud, timeout=1.0)
        t_write = [math.nan] * n
        t_avail = [math.nan] * n

        def reader() -> None:
            for _ in range(n):
                line = ser.readline()
                t = time.monotonic()
                if not line:
                    return
                k = round(float(line[2:9]) * 1000)
                if 0 <= k < n:
                    t_avail[k] = t

        th = threading.Thread(target=reader)
        th.start()
        _writer(link, _inclino_frames(n), period_s, t_write)
        th.join(timeout=5.0)
        ser.close()
    return np.array(t_avail) - np.array(t_write)


def bench_ours(kind: str, n: int, period_s: float, baud: int) -> tuple[np.ndarray, np.ndarray]:
    if kind == "inclinometer":
        frames = _inclino_frames(n)
        opener = open_inclinometer

        def index(s: object) -> int:
            return round(math.degrees(s.roll_rad) * 1000)  # type: ignore[attr-defined]
    else:
        frames = [encode_gyro(k & 0xFF, 1, float(k)) for k in range(n)]
        opener = open_gyro

        def index(s: object) -> int:
            return round(math.degrees(s.yaw_rate_rad_s))  # type: ignore[attr-defined]

    t_write = [math.nan] * n
    t_async = [math.nan] * n
    t_rx = [math.nan] * n

    async def consume(sensor) -> None:  # noqa: ANN001
        seen = 0
        while seen < n:
            s = await sensor.wait_newer(seen, timeout_s=1.0)
            now = time.monotonic()
            if s is None:
                return
            k = index(s)
            if 0 <= k < n:
                t_async[k] = now
                t_rx[k] = s.rx_time
            seen = sensor.count

    async def main() -> None:
        with SerialLink("pty", baud=baud, name=kind) as link:
            sensor = opener(link.path, baud)
            try:
                th = threading.Thread(target=_writer, args=(link, frames, period_s, t_write))
                th.start()
                await consume(sensor)
                th.join()
            finally:
                sensor.close()

    asyncio.run(main())
    w = np.array(t_write)
    return np.array(t_rx) - w, np.array(t_async) - w


def _pct(lat: np.ndarray) -> tuple[float, float, int]:
    ok = lat[np.isfinite(lat)]
    if ok.size == 0:
        return math.nan, math.nan, 0
    return float(np.percentile(ok, 50) * 1e3), float(np.percentile(ok, 99) * 1e3), int(ok.size)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--seconds", type=float, default=10.0, help="duration of each phase")
    ap.add_argument("--rate-hz", type=float, default=50.0, help="frame rate")
    ap.add_argument("--baud", type=int, default=19200, help="nominal baud (ptys ignore it)")
    args = ap.parse_args(argv)
    n = int(args.seconds * args.rate_hz)
    period = 1.0 / args.rate_hz
    print(f"serial latency, write -> available, pty, {args.rate_hz:g} Hz, {n} frames per phase")
    base = _pct(bench_baseline(n, period, args.baud))
    rows = [("baseline readline (inclinometer)", base)]
    for kind in ("inclinometer", "gyro"):
        rx, aw = bench_ours(kind, n, period, args.baud)
        rows.append((f"ours/thread rx_time ({kind})", _pct(rx)))
        rows.append((f"ours/async wait_newer ({kind})", _pct(aw)))
    print(
        f"{'method':40s} {'p50 ms':>8s} {'p99 ms':>8s} {'n':>6s} {'p50/base':>9s} {'p99/base':>9s}"
    )
    for name, (p50, p99, cnt) in rows:
        print(
            f"{name:40s} {p50:8.3f} {p99:8.3f} {cnt:6d} {p50 / base[0]:9.2f} {p99 / base[1]:9.2f}"
        )
    print(
        "n < frames: the reader keeps only the latest sample, so a frame superseded before the "
        "consumer woke (writer catching up after a host pause) is not timed"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
