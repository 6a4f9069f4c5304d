"""Benchmark of the CAN cycle on an in-process python-can bus (master and drives in one process).

The interface is the built-in simulator's (config/bus/sim.yaml: `inprocess`) unless
`--interface` names another (`virtual`: python-can's own, for comparison).

Measures, in the same run:
- baseline: a bare SYNC -> one-reply round trip between two Bus objects (no canopen),
- ours: sync() -> wait_feedback() of drivers.motors.MotorController against
  firmware_sim.drives.MotorNodes (8 nodes, 16 TPDOs per SYNC), as fast as possible
  (the accelerated lockstep case): cycles/s, round trip p50/p99, frames per cycle,
- CPU of the whole process per cycle at 50 Hz in real time (master + emulated drives), and
  SYNC period jitter of an asyncio 50 Hz loop calling sync().

Usage: .venv/bin/python tools/bench_can.py [--cycles N] [--seconds S]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np

from drivers.motors import MotorController
from firmware_sim.drives import MotorNodes
from rover_hil import config

EDS = Path(__file__).resolve().parent.parent / "config" / "drives.eds"


class _Counter(can.Listener):
    def __init__(self) -> None:
        self.n = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.n += 1


def baseline(n: int, interface: str) -> list[float]:
    """Bare python-can: SYNC out, a reply from a thread, back: the floor of any round trip."""
    ch = uuid.uuid4().hex
    a = can.Bus(interface=interface, channel=ch)
    b = can.Bus(interface=interface, channel=ch)
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            m = b.recv(0.05)
            if m is not None:
                b.send(can.Message(arbitration_id=0x181, data=b"\0" * 6, is_extended_id=False))

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    sync = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
    rtt = []
    for _ in range(n):
        t0 = time.perf_counter()
        a.send(sync)
        a.recv(1.0)
        rtt.append(time.perf_counter() - t0)
    stop.set()
    t.join()
    a.shutdown()
    b.shutdown()
    return rtt


async def ours(cfg: config.Config, n: int, seconds: float, interface: str) -> dict[str, float]:
    ch = uuid.uuid4().hex
    sim_bus = can.Bus(interface=interface, channel=ch)
    bus = can.Bus(interface=interface, channel=ch)
    spy = can.Bus(interface=interface, channel=ch)
    counter = _Counter()
    spy_notifier = can.Notifier(spy, [counter], timeout=0.05)
    drives = MotorNodes(sim_bus, cfg, EDS)
    drives.start()
    mc = MotorController(cfg, bus, EDS)
    await mc.start()
    out: dict[str, float] = {}
    try:
        mc.set_targets(np.radians([5.0, 5, -5, -5]), np.full(4, 1.0))
        rtt = []
        stale = 0
        f0 = counter.n
        t_start = time.perf_counter()
        c_start = time.process_time()
        for _ in range(n):
            t0 = time.perf_counter()
            mc.sync()
            fb = await mc.wait_feedback(0.5)
            rtt.append(time.perf_counter() - t0)
            stale += sum(not v for v in fb.fresh.values())
        wall = time.perf_counter() - t_start
        cpu = time.process_time() - c_start
        await asyncio.sleep(0.05)
        out["frames_per_cycle"] = (counter.n - f0) / n
        out["cycles_per_s"] = n / wall
        out["cpu_ms_per_cycle_fast"] = cpu / n * 1e3
        out["rtt_p50_ms"] = statistics.median(rtt) * 1e3
        out["rtt_p99_ms"] = float(np.percentile(rtt, 99)) * 1e3
        out["stale_answers"] = stale

        # real time: the 50 Hz loop is the SYNC timer
        period = 1.0 / cfg.control.loops.sensor_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        sends = []
        c0 = time.process_time()
        k = 0
        while k < int(seconds / period):
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            sends.append(time.perf_counter())
            mc.sync()
            await mc.wait_feedback(period / 2)
            mc.set_targets(np.radians([5.0, 5, -5, -5]), np.full(4, 1.0))
            k += 1
        cpu_rt = time.process_time() - c0
        periods = np.diff(sends) * 1e3
        out["cpu_ms_per_cycle_50hz"] = cpu_rt / k * 1e3
        out["cpu_percent_one_core_50hz"] = cpu_rt / (k * period) * 100
        out["sync_period_mean_ms"] = float(periods.mean())
        out["sync_period_sd_ms"] = float(periods.std())
        out["sync_period_p99_abs_err_ms"] = float(np.percentile(np.abs(periods - period * 1e3), 99))
    finally:
        await mc.close()
        drives.stop()
        spy_notifier.stop()
        for b in (spy, bus, sim_bus):
            b.shutdown()
    return out


async def lockstep(cfg: config.Config, n: int, interface: str) -> dict[str, float]:
    """The accelerated simulation's own CAN cycle: master and drives on simulated time
    (sync_clock, as `rover-hil drive` in lockstep), the master's bus with its own frames (as
    the run's can.log has them), set_targets + sync + wait_feedback per cycle. On the
    `inprocess` interface the drives answer in the master's thread (no hand-off)."""
    ch = uuid.uuid4().hex
    sim_bus = can.Bus(interface=interface, channel=ch)
    bus = can.Bus(interface=interface, channel=ch, receive_own_messages=True)
    drives = MotorNodes(sim_bus, cfg, EDS, sync_clock=True)
    drives.start()
    mc = MotorController(cfg, bus, EDS, sync_clock=True)
    await mc.start()
    try:
        steer, rate = np.radians([5.0, 5, -5, -5]), np.full(4, 1.0)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            mc.set_targets(steer, rate)
            mc.sync()
            await mc.wait_feedback(0.5)
            mc.drain_events()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        await mc.close()
        drives.stop()
        bus.shutdown()
        sim_bus.shutdown()
    return {"cycles_per_s": n / wall, "cpu_ms_per_cycle": cpu / n * 1e3}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--interface", default=None, help="python-can interface (default: sim's)")
    args = ap.parse_args()
    cfg = config.load()
    interface = args.interface or cfg.bus.interface
    base = baseline(args.cycles, interface)
    res = asyncio.run(ours(cfg, args.cycles, args.seconds, interface))
    ls = asyncio.run(lockstep(cfg, args.cycles, interface))
    b50 = statistics.median(base) * 1e3
    print(f"python-can interface {interface!r}")
    print(f"baseline bare python-can SYNC->1 reply round trip: p50 {b50:.3f} ms")
    print(
        f"ours sync()->wait_feedback() (8 nodes, 16 TPDOs): p50 {res['rtt_p50_ms']:.3f} ms, "
        f"p99 {res['rtt_p99_ms']:.3f} ms, ratio to baseline p50 {res['rtt_p50_ms'] / b50:.1f}"
    )
    print(
        f"accelerated lockstep: {res['cycles_per_s']:.0f} cycles/s "
        f"({res['cycles_per_s'] / 50:.0f}x real time at 50 Hz), "
        f"CPU {res['cpu_ms_per_cycle_fast']:.3f} ms/cycle (master + 8 drives), "
        f"stale answers {res['stale_answers']:.0f}"
    )
    print(
        f"lockstep on simulated time (as rover-hil drive): {ls['cycles_per_s']:.0f} cycles/s "
        f"({ls['cycles_per_s'] / 50:.0f}x real time at 50 Hz), "
        f"CPU {ls['cpu_ms_per_cycle']:.3f} ms/cycle (master + 8 drives, set_targets + sync)"
    )
    print(
        f"frames per SYNC cycle: {res['frames_per_cycle']:.2f} (SYNC + RPDOs + TPDOs + heartbeats)"
    )
    print(
        f"50 Hz real time: CPU {res['cpu_ms_per_cycle_50hz']:.3f} ms/cycle = "
        f"{res['cpu_percent_one_core_50hz']:.1f} % of one core (master + drives, whole process); "
        f"SYNC period mean {res['sync_period_mean_ms']:.3f} ms sd {res['sync_period_sd_ms']:.3f} ms "
        f"p99 |err| {res['sync_period_p99_abs_err_ms']:.3f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
