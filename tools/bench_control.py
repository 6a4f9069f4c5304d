"""Control compute per 5 Hz cycle: 10 estimator updates (50 Hz) + one controller update.

Prints p50/p99 of that figure for each controller beside a trivial baseline measured in
the same run (10 + 1 bare numpy 4-vector updates), and their ratio. Target: p99 <= 1 ms.
Also printed: one estimator update + the controller, the chain that runs back to back
when a control step follows its sensor step (the other nine updates run in earlier 20 ms
sensor cycles).
Usage: .venv/bin/python tools/bench_control.py [--cycles N]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from rover_hil import config
from rover_hil.control.controllers import MODES, make_controller
from rover_hil.control.paths import make_path
from rover_hil.estimation.estimator import Estimator, SensorFrame, VOIncrement
from rover_hil.physics import kinematics


def frames(cfg: config.Config, n: int, seed: int = 0) -> list[SensorFrame]:
    """Synthetic 50 Hz frames of a rover sliding slightly on a 10 deg slope, VO at 30 Hz."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / cfg.control.loops.sensor_hz
    vo_dt = 1.0 / cfg.sensors.camera.fps
    roll, pitch = kinematics.roll_pitch_on_slope(math.radians(10.0), 0.0)
    out, t, next_vo = [], 0.0, vo_dt
    for _ in range(n):
        t += dt
        vo = None
        if t >= next_vo:
            next_vo += vo_dt
            vo = VOIncrement(0.02 * vo_dt, -0.002 * vo_dt, 0.0, 0.9, True)
        out.append(
            SensorFrame(
                dt,
                np.full(4, 0.1),
                np.full(4, 0.5) + 0.01 * rng.standard_normal(4),
                0.001 * rng.standard_normal(),
                roll,
                pitch,
                vo,
            )
        )
    return out


def pct(a: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(a) * 1e3, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    args = ap.parse_args()
    cfg = config.load()
    per = round(cfg.control.loops.sensor_hz / cfg.control.loops.control_hz)
    dtc = 1.0 / cfg.control.loops.control_hz
    data = frames(cfg, args.cycles * per)
    path = make_path("straight", 1e6)  # never reaches the end
    a, b = np.zeros(4), np.ones(4)

    base: list[float] = []
    for _ in range(args.cycles):
        t0 = time.perf_counter()
        for _ in range(per + 1):
            a = 0.5 * a + b
        base.append(time.perf_counter() - t0)
    b50, b99 = pct(base, 50), pct(base, 99)
    print(f"{'baseline (11 numpy 4-vector updates)':40s} p50 {b50:7.4f} ms  p99 {b99:7.4f} ms")
    for mode in MODES:
        est = Estimator(cfg.rover, params=cfg.control.estimator)
        ctl = make_controller(mode, cfg.controller())
        times: list[float] = []
        chain: list[float] = []  # the last estimator update + the controller
        it = iter(data)
        # Warm-up cycle outside the figure: the feed-forward plan for a new slope is computed
        # once (tens of ms) and cached; it is reported separately.
        t0 = time.perf_counter()
        for _ in range(per):
            e = est.update(next(it))
        ctl.update(e, path, dtc)
        first = time.perf_counter() - t0
        for _ in range(args.cycles - 1):
            t0 = time.perf_counter()
            for _ in range(per - 1):
                est.update(next(it))
            t1 = time.perf_counter()
            e = est.update(next(it))
            ctl.update(e, path, dtc)
            t2 = time.perf_counter()
            times.append(t2 - t0)
            chain.append(t2 - t1)
        p50, p99 = pct(times, 50), pct(times, 99)
        print(
            f"{'estimator x' + str(per) + ' + ' + mode:40s} p50 {p50:7.4f} ms  p99 {p99:7.4f} ms"
            f"  ratio p99 {p99 / b99:6.0f}x  first cycle {first * 1e3:7.2f} ms"
            f"  {'OK' if p99 <= 1.0 else 'OVER 1 ms'}"
        )
        c50, c99 = pct(chain, 50), pct(chain, 99)
        print(
            f"{'  estimator x1 + ' + mode + ' (one chain)':40s} p50 {c50:7.4f} ms  p99 {c99:7.4f} ms"
            f"  {'OK' if c99 <= 1.0 else 'OVER 1 ms'}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
