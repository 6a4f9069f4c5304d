"""The bridge's own CPU budget: a real-time `rover-hil drive --realtime` (50 Hz, VO on the
camera's frames) against the built-in simulator, in this process, with the CPU time of
every thread measured (tools/thread_cpu.py). The simulator's threads (the drives' receive
thread, which also runs the plant and renders the camera, their heartbeat threads, the
serial pacers, the sand prefetch, the camera's noise worker) are left out; what remains is what the rover's computer
would run. Counted from the loops' start to their end (bring-up excluded).

Baseline in the same invocation: one core for the run's wall time (the figure is a share of
it), and the goal, <= 10 % of one core with VO at 30 frames/s (so that a computer 5x slower
still has half a core to spare).

OpenCV's thread pool ("native" threads) is shared by the bridge's VO and the simulator's
camera render in this one process, and counted in full as the bridge's: an upper bound.
`--split-pool` runs the drive a second time with VO's OpenCV work left out (each frame pair
rejected at once; the VO dropout limit lifted) and counts the pool's CPU of that run as the
render's: the total is then printed both ways.

`--far-end process` runs the far end as a rover's computer would see it: `firmware-sim` in a
process of its own, on the `localbus` bus (drivers/can_local.py) with its serial ptys and its
camera socket, and the bridge in this process on the hardware path (`--bus` a profile with
`sim_link_dir`). Then no simulator thread shares this process, its GIL or its OpenCV pool,
and every thread here is the bridge's (the far end's CPU is printed beside, from its rusage).

Usage: .venv/bin/python tools/bench_budget.py [--duration S] [--quick] [--split-pool]
       [--far-end {inprocess,process}]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
from bench_breakdown import _name_notifiers, run_loops  # noqa: E402
from thread_cpu import ThreadCPU, group  # noqa: E402

GOAL_SHARE = 0.10
# Threads of the far end (firmware_sim) and of this tool: not the bridge's.
NOT_BRIDGE = (
    "can receive: drives (far end)",
    "camera-noise",
    "drives-heartbeat",
    "pace-",
    "sand-prefetch",
    "thread-cpu-sampler",
)
# The bridge's threads, by what runs in them.
COMPONENT = {
    "MainThread": "event loop: sensor loop, estimator, supervisor, telemetry taps, SYNC",
    "control-compute": "controller (5 Hz, off the loop)",
    "asyncio": "visual odometry (executor)",
    "vo-worker": "visual odometry (worker thread)",
    "telemetry-writer": "telemetry writer (MCAP, can.log)",
    "can receive: master": "CAN master receive (TPDOs, heartbeats)",
    "master-heartbeat": "CAN master heartbeat timer",
    "serial-gyro": "serial line: gyro",
    "serial-inclinometer": "serial line: inclinometers",
}


def _component(thread: str) -> str:
    for key, name in COMPONENT.items():
        if thread.startswith(key):
            return name
    return f"other ({thread})"


POOL = "other (native python)"  # OpenCV's pool threads, by their kernel name


def _switches() -> dict[int, tuple[str, int]]:
    """Voluntary context switches (a thread's sleeps, i.e. its wakes) of every thread of this
    process now: tid -> (name, count). A thread wake costs 30-90 us of CPU on this VM
    (docs/PERFORMANCE.md, "Round 3: the bridge's CPU in real time")."""
    names = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    out: dict[int, tuple[str, int]] = {}
    for entry in os.scandir("/proc/self/task"):
        tid = int(entry.name)
        try:
            status = Path(f"/proc/self/task/{tid}/status").read_text()
        except OSError:
            continue
        for line in status.splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                out[tid] = (names.get(tid, "native python"), int(line.split()[1]))
    return out


class _Switches:
    """_switches() every half second and at stop(), each thread's last count kept: a thread
    that ends before the loops do (the VO worker's, stopped inside the run) still counts."""

    def __init__(self) -> None:
        self.last: dict[int, tuple[str, int]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="thread-cpu-sampler (switches)")

    def start(self) -> _Switches:
        self._thread.start()
        return self

    def _run(self) -> None:
        while True:
            self.last.update(_switches())
            if self._stop.wait(0.5):
                return

    def stop(self) -> dict[int, tuple[str, int]]:
        self._stop.set()
        self._thread.join()
        self.last.update(_switches())
        return self.last


@contextlib.contextmanager
def far_end_process(tmp: Path) -> Iterator[tuple[Path, subprocess.Popen]]:
    """`firmware-sim` in a child process on a private `localbus` bus; yields the bus profile
    the bridge drives on and the child. Stopped with SIGINT (its clean stop) at the end."""
    # config/bus/local.yaml, with a channel and link directory of this run's own
    settings = yaml.safe_load((ROOT / "config/bus/local.yaml").read_text())
    settings.update(channel=str(tmp / "can"), sim_link_dir=str(tmp / "link"))
    profile = tmp / "local-bus.yaml"
    profile.write_text(yaml.safe_dump(settings))
    child = subprocess.Popen(
        [str(Path(sys.executable).parent / "firmware-sim"), "--bus", str(profile)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for line in child.stdout:  # type: ignore[union-attr]
            if line.strip() == "ready":
                break
        else:
            raise SystemExit(f"firmware-sim ended before it was ready: {child.stderr.read()}")  # type: ignore[union-attr]
        yield profile, child
    finally:
        child.send_signal(signal.SIGINT)
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def measure(out: Path, duration: float, vo_opencv: bool = True, bus: Path | None = None) -> dict:
    """One real-time drive; `vo_opencv` False: VO's estimate_motion rejects every frame pair
    at once (no OpenCV work), for the render's share of OpenCV's pool. `bus`: a bus profile
    whose far end is a firmware-sim process."""
    box: dict = {}
    argv = ["drive", "--realtime", "--duration", f"{duration:g}", "--out", str(out), "--json"]
    if bus is not None:
        argv += ["--bus", str(bus)]
    if not vo_opencv:
        argv = ["--set", "control.safety.vo_max_dropout_s=1000000", *argv]
    from rover_hil.estimation.visual_odometry import _reject
    from rover_hil.runtime import vo_worker

    estimate = vo_worker.estimate_motion
    if not vo_opencv:
        vo_worker.estimate_motion = lambda *a, **kw: _reject("bench_budget: VO left out", 0)
    try:
        wall, s = run_loops(
            argv,
            on_start=lambda: box.update(
                sw0=_switches(), sampler=ThreadCPU(0.05).start(), switches=_Switches().start()
            ),
            on_end=lambda: box.update(cpu=box["sampler"].stop(), sw1=box["switches"].stop()),
        )
    finally:
        vo_worker.estimate_motion = estimate
    box["wall_s"] = wall
    bridge: dict[str, float] = {}
    sim = 0.0
    for thread, sec in box["cpu"].items():
        if any(thread.startswith(k) for k in NOT_BRIDGE):
            sim += sec
            continue
        comp = _component(group(thread))
        bridge[comp] = bridge.get(comp, 0.0) + sec
    # Wakes per component; a thread started with the loops counts from its start.
    wakes: dict[str, int] = {}
    for tid, (name, n1) in box["sw1"].items():
        if any(name.startswith(k) for k in NOT_BRIDGE):
            continue
        comp = _component(group(name))
        wakes[comp] = wakes.get(comp, 0) + n1 - box["sw0"].get(tid, (name, 0))[1]
    return {
        "wall_s": box["wall_s"],
        "bridge_wakes": wakes,
        "rover_s": s["duration_s"],
        "exit": s["exit_reason"],
        "vo_frames": s.get("vo", {}).get("frames"),
        "sensor_cycles": s["loops"]["sensor"]["cycles"],
        "sensor_overruns": s["loops"]["sensor"]["overruns"],
        "sensor_hz": 1e3 / s["loops"]["sensor"]["period_ms"],
        "bridge_cpu_s": bridge,
        "sim_cpu_s": sim,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of real-time drive")
    ap.add_argument("--quick", action="store_true", help="a 15 s drive")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    ap.add_argument(
        "--split-pool",
        action="store_true",
        help="a second drive without VO's OpenCV work: OpenCV's pool CPU left is the render's",
    )
    ap.add_argument(
        "--far-end",
        choices=["inprocess", "process"],
        default="inprocess",
        help="the simulator in this process (default) or as a firmware-sim process",
    )
    args = ap.parse_args()
    dur = 15.0 if args.quick else args.duration
    _name_notifiers()
    tmp = Path(tempfile.mkdtemp(prefix="bench_budget-"))
    far = ""
    if args.far_end == "process":
        with far_end_process(tmp) as (profile, child):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            r = measure(tmp / "run", dur, bus=profile)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the child has been reaped
        sim_cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
        far = (
            f"; far end: firmware-sim in its own process on the localbus bus, "
            f"{sim_cpu:.1f} s CPU over its life (start-up included)"
        )
    else:
        r = measure(tmp / "run", dur)
    wall = r["wall_s"]
    excluded = "this tool's sampler threads" if far else "simulator threads"
    total = sum(r["bridge_cpu_s"].values())
    share = total / wall
    fps = (r["vo_frames"] or 0) / wall
    # A loaded host makes the loop skip cycles (and so the simulator's camera frames): the
    # bridge then does less work, and its share looks smaller. Say how much of it was done.
    done = r["sensor_cycles"] / (wall * r["sensor_hz"])
    print(
        f"bridge CPU budget, rover-hil drive --realtime ({r['rover_s']:.1f} s, exit {r['exit']}, "
        f"VO {fps:.1f} frames/s, sensor cycles {r['sensor_cycles']} = {done:.0%} of "
        f"{r['sensor_hz']:g} Hz, "
        f"{r['sensor_overruns']} overruns); run in {tmp}{far}"
    )
    cycles = max(r["sensor_cycles"], 1)
    for comp, sec in sorted(r["bridge_cpu_s"].items(), key=lambda kv: -kv[1]):
        wakes = r["bridge_wakes"].get(comp)
        per = f"{wakes / cycles:5.2f}" if wakes is not None else "    -"
        print(
            f"  {comp:62s} {sec / wall:6.2%} of a core  ({sec:6.2f} s, "
            f"{sec / cycles * 1e3:5.2f} ms/cycle)  wakes/cycle {per}"
        )
    print(
        f"  per sensor cycle: {total / cycles * 1e3:.2f} ms CPU, "
        f"{sum(r['bridge_wakes'].values()) / cycles:.2f} voluntary switches of the bridge's threads"
    )
    print(
        f"bridge total: baseline one core for {wall:.1f} s wall, ours {share:6.2%} of it "
        f"({total:.2f} s CPU), ratio to goal {GOAL_SHARE:.0%}: {share / GOAL_SHARE:5.2f}  "
        f"[{'ok' if share <= GOAL_SHARE else 'MISSED'}]   ({excluded}, excluded: "
        f"{r['sim_cpu_s'] / wall:.1%})"
    )
    if args.split_pool:
        n = measure(tmp / "run-no-vo", dur, vo_opencv=False)
        render = n["bridge_cpu_s"].get(POOL, 0.0) / n["wall_s"]
        pool = r["bridge_cpu_s"].get(POOL, 0.0) / wall
        r["render_pool_share"] = render
        print(
            f"OpenCV's pool: {pool:6.2%} of a core; in a second drive without VO's OpenCV work "
            f"{render:6.2%} (the render's: {n['sensor_cycles']} cycles, VO skipped)"
        )
        print(
            f"bridge total without the render's share of the pool: {share - render:6.2%} of a "
            f"core, ratio to goal {GOAL_SHARE:.0%}: {(share - render) / GOAL_SHARE:5.2f}  "
            f"[{'ok' if share - render <= GOAL_SHARE else 'MISSED'}]"
        )
    if args.json:
        args.json.write_text(json.dumps({**r, "share": share}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
