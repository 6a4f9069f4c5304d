#!/usr/bin/env python3
"""The guest speed factor of the VM job, and every wall-clock limit derived from it.

Python under qemu's software emulation runs tens of times slower than on the host (30-50x
measured, and it follows the host's load), so a wall-clock limit tuned for the rover (a
0.3 s heartbeat timeout, a 2 s VO silence) says nothing about the code in the guest. The VM
job therefore measures one factor, F = guest wall time / host CPU time of the same fixed
workload (`measure-host` on the host just before the VM, `measure` in the guest: F then
follows the load on the guest, not a load spike on the host), and scales every
wall-clock limit of the configuration by it (`limits F`): the job checks function and
protocol, not timing (docs/vcan.md).

    tools/guest_speed.py measure                # seconds for the workload (best of 3, wall)
    tools/guest_speed.py measure-host           # the same in thread CPU time (the host's)
    tools/guest_speed.py factor HOST_S          # F: measure here, divide by HOST_S
    tools/guest_speed.py limits F [--config DIR] [--bus PROFILE]   # one --set KEY=VALUE a line
    tools/guest_speed.py job HOST_S OUT_DIR [--floor KEY=VALUE ...]
                                                # all of it at once, for the VM job (below)
    tools/guest_speed.py drive-s HOST_S MIN_S [--limits-to OUT_DIR]
                                                # the drive's length at F measured now [s]

`job` measures F and writes OUT_DIR/limits.txt (as `limits`), OUT_DIR/job-limits.txt (NAME=S
for each job limit) and last OUT_DIR/factor.txt (F; the host watches for it): one Python
start in the guest instead of four, each of which costs about a second at F 20.

`drive-s --limits-to OUT_DIR` also writes OUT_DIR/drive-limits.txt: the limits of the larger of
F at the job's start (OUT_DIR/factor.txt) and F now, for the drive, which comes minutes after F
was measured (at load 12-15 the guest then got slower and the drive lost feedback within
limits scaled by the start's F).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# Limits the VM job scales, config key -> kind. Each is a wall-clock bound on how long
# something may take or stay silent, in seconds ("s"), milliseconds ("ms") or counted in
# periods of a wall-clock loop ("n"). Limits on SYNC time (the bench's motion figures) and
# on simulated time are not here: they do not depend on the guest's speed.
WALL_CLOCK_LIMITS: dict[str, str] = {
    "drives.sdo_timeout_s": "s",
    "drives.state_timeout_s": "s",
    "drives.boot_timeout_s": "s",
    "drives.heartbeat_timeout_ms": "ms",
    "drives.bench.enable_max_s": "s",
    "drives.bench.disable_max_s": "s",
    "drives.bench.heartbeat_stop_margin_s": "s",
    "control.safety.feedback_timeout_s": "s",
    "control.safety.sensor_stale_samples": "n",
    "control.safety.vo_stale_frames": "n",
    "control.safety.gyro_max_dropout_s": "s",
    "control.safety.inclinometer_max_dropout_s": "s",
    "control.safety.vo_max_dropout_s": "s",
    "control.safety.max_consecutive_overruns": "n",
    "control.safety.max_slip_time_s": "s",
    "control.safety.stall_time_s": "s",
    "control.estimator.vo_timeout_s": "s",
    # firmware-sim's own: its heartbeat watchdog thread and when a late check is a stall.
    "sim.motors.watchdog_period_s": "s",
    "sim.motors.watchdog_stall_credit_s": "s",
    # ... and the wake-ups of its paced serial lines (bytes still leave only when due).
    "sim.sensors.serial_pace_quantum_s": "s",
}
# Wall-clock limits of the job script itself, native values [s] (scaled the same way).
JOB_LIMITS_S: dict[str, float] = {
    "ready_s": 10.0,  # firmware-sim prints "ready"
    "camera_s": 5.0,  # the V4L2 check collects its frames
}
# The job's real-time drive lasts this many native seconds times F measured just before it
# (`drive-s`; never less than the job's DRIVE_S): the camera must open and deliver frames and
# the loop must cycle within it at the guest's speed of that moment. A fixed 5 s gave one
# sensor cycle, or no VO frame, when the host's load had grown since the job's start.
DRIVE_NATIVE_S = 0.25
HEARTBEAT_MS_MAX = 65535  # 0x1016 carries 16 bits of milliseconds


def workload(clock=time.perf_counter) -> float:  # noqa: ANN001 (a time function)
    """A fixed mix of what the bridge's Python does (object churn, float maths, dicts);
    seconds it took on `clock`."""
    t0 = clock()
    acc = 0.0
    d: dict[int, float] = {}
    for i in range(200_000):
        x = math.sin(i * 1e-3) * math.cos(i * 2e-3)
        acc += x * x
        d[i & 1023] = acc
        if i % 7 == 0:
            acc = acc / (1.0 + abs(x))
    return clock() - t0


def measure(reps: int = 3) -> float:
    """The guest's figure: wall time, so that F includes what the host's load takes from the
    guest right now."""
    return min(workload() for _ in range(reps))


def measure_host(reps: int = 3) -> float:
    """The host's figure (HOST_S): this thread's CPU time, which the host's load does not
    inflate. On wall time, a host measured in a load spike (the suite's other worker starting
    beside the VM job, load 11) gave F 7.8 instead of 20-30, and the job's limits, scaled by
    that F, were too short for the guest: it overran."""
    return min(workload(time.thread_time) for _ in range(reps))


def limits(
    factor: float,
    config_dir: str | None = None,
    bus: str = "vcan",
    floors: dict[str, float] | None = None,
) -> list[str]:
    """`KEY=VALUE` for every WALL_CLOCK_LIMITS entry: its configured value times `factor`
    (never below the configured value, nor below `floors[KEY]` where given)."""
    from rover_hil import config

    floors = floors or {}
    unknown = sorted(set(floors) - set(WALL_CLOCK_LIMITS))
    if unknown:
        raise ValueError(f"--floor {unknown[0]}: not a wall-clock limit this tool scales")

    cfg = config.load(config_dir, bus=bus)
    f = max(1.0, factor)
    out = []
    for key, kind in WALL_CLOCK_LIMITS.items():
        node: object = cfg
        for part in key.split("."):
            node = getattr(node, part)
        value = float(node)  # type: ignore[arg-type]
        floor = floors.get(key, 0.0) / f  # so that value * f below is at least the floor
        value = max(value, floor)
        if kind == "ms":
            scaled = str(min(HEARTBEAT_MS_MAX, math.ceil(value * f)))
        elif kind == "n":
            scaled = str(math.ceil(value * f))
        else:
            scaled = f"{value * f:.6g}"
        out.append(f"{key}={scaled}")
    return out


def job_files(
    host_s: float,
    out: Path,
    config_dir: str | None = None,
    bus: str = "vcan",
    floors: dict[str, float] | None = None,
) -> float:
    """F measured here, and the job's files in `out` (see the module doc); F."""
    # Rounded as factor.txt holds it, so that the limits are that F's (the test checks them).
    factor = round(measure() / host_s, 3)
    (out / "limits.txt").write_text("\n".join(limits(factor, config_dir, bus, floors)) + "\n")
    job = [f"{k}={v * max(1.0, factor):.0f}" for k, v in JOB_LIMITS_S.items()]
    (out / "job-limits.txt").write_text("\n".join(job) + "\n")
    tmp = out / "factor.txt.new"
    tmp.write_text(f"{factor:.3f}\n")
    os.replace(tmp, out / "factor.txt")  # whole or absent for the host that polls it
    return factor


def drive_limits(factor_now: float, out: Path) -> float:
    """OUT/drive-limits.txt: the limits of max(F in OUT/factor.txt, `factor_now`); that F."""
    factor = round(max(float((out / "factor.txt").read_text()), factor_now), 3)
    (out / "drive-limits.txt").write_text("\n".join(limits(factor)) + "\n")
    return factor


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("measure")
    sub.add_parser("measure-host")
    fa = sub.add_parser("factor")
    fa.add_argument("host_s", type=float)
    li = sub.add_parser("limits")
    li.add_argument("factor", type=float)
    li.add_argument("--config", default=None)
    li.add_argument("--bus", default="vcan")
    dr = sub.add_parser("drive-s")
    dr.add_argument("host_s", type=float)
    dr.add_argument("min_s", type=int)
    dr.add_argument("--limits-to", type=Path, default=None, metavar="OUT_DIR")
    jb = sub.add_parser("job")
    jb.add_argument("host_s", type=float)
    jb.add_argument("out", type=Path)
    jb.add_argument("--config", default=None)
    jb.add_argument("--bus", default="vcan")
    jb.add_argument(
        "--floor", action="append", default=[], metavar="KEY=VALUE", help="never below VALUE"
    )
    args = ap.parse_args(argv)
    if args.cmd in ("factor", "job", "drive-s") and not args.host_s > 0:
        ap.error("HOST_S must be > 0")
    if args.cmd == "measure":
        print(f"{measure():.6f}")
    elif args.cmd == "measure-host":
        print(f"{measure_host():.6f}")
    elif args.cmd == "factor":
        print(f"{measure() / args.host_s:.3f}")
    elif args.cmd == "drive-s":
        # One repetition: the drive waits for it, and the load of this moment is the point.
        now = measure(reps=1) / args.host_s
        if args.limits_to is not None:
            drive_limits(now, args.limits_to)
        print(max(args.min_s, math.ceil(DRIVE_NATIVE_S * now)))
    elif args.cmd == "job":
        floors: dict[str, float] = {}
        for kv in args.floor:
            key, _, value = kv.partition("=")
            try:
                floors[key] = float(value)
            except ValueError:
                ap.error(f"--floor {kv}: not KEY=NUMBER")
        try:
            print(f"{job_files(args.host_s, args.out, args.config, args.bus, floors):.3f}")
        except ValueError as e:
            ap.error(str(e))
    else:
        print("\n".join(limits(args.factor, args.config, args.bus)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
