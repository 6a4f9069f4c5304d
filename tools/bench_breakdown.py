"""Where a SYNC cycle of the accelerated simulation goes: per-thread CPU time and a profile
by component, of `rover-hil drive --path straight` in lockstep (in this process, so that
every thread can be watched).

Two runs of the same drive (the field profile, as tools/bench_sim.py):
1. unprofiled: CPU time per thread (tools/thread_cpu.py, /proc/self/task) over the loops
   (bring-up and the end of the run left out), per SYNC cycle,
   beside the run's wall time per cycle. Wall minus the event loop's CPU is the time the
   bridge waited for the other threads (hand-offs and GIL waits: on one GIL only one thread
   runs Python at a time).
2. profiled: cProfile (CPU time, time.thread_time) in every thread; each function's own time is put in a
   component by its module (CAN master, drive emulation, bus delivery, plant, camera render,
   VO, estimator, controller, serial lines, telemetry, event loop); C functions (numpy,
   OpenCV, builtins) in the component of the Python function that called them. The profile
   slows the run down (about 2x): its shares are the figure, not its milliseconds.

The baseline in the same invocation is the run's own wall time per cycle (the sum of the
components' shares is 100 % of the profiled CPU).

Usage: .venv/bin/python tools/bench_breakdown.py [--duration S] [--camera] [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
from thread_cpu import ThreadCPU, group  # noqa: E402

# Before anything here imports OpenCV, as `rover-hil` itself does: the command's module sets
# OpenCV's thread-pool environment, which OpenCV reads once, when first imported. Loaded
# after it, the benchmarks would time a pool the command does not run.
import rover_hil.cli  # noqa: E402, F401

NO_VO_LIMIT = ["--set", "control.safety.vo_max_dropout_s=1000000"]

# (substring of the file path, component); the first match wins.
COMPONENTS: list[tuple[str, str]] = [
    ("can/interfaces/virtual", "bus delivery (python-can interface)"),
    ("drivers/can_inprocess", "bus delivery (python-can interface)"),
    ("/copy.py", "bus delivery (python-can interface)"),
    ("copyreg", "bus delivery (python-can interface)"),
    ("drivers/motors", "CAN master (drivers/motors.py)"),
    ("drivers/cia402", "CAN master (drivers/motors.py)"),
    ("drivers/can_bus", "CAN master (drivers/motors.py)"),
    ("canopen/", "canopen library (both sides)"),
    ("/can/", "python-can (notifier, messages)"),
    ("firmware_sim/drives", "drive emulation (firmware_sim/drives.py)"),
    ("firmware_sim/cia402", "drive emulation (firmware_sim/drives.py)"),
    ("firmware_sim/camera", "camera render (firmware_sim/camera.py)"),
    ("firmware_sim/serial", "serial lines (both ends)"),
    ("drivers/serial", "serial lines (both ends)"),
    ("serial/", "serial lines (both ends)"),
    ("firmware_sim/", "plant + field + terramechanics"),
    ("rover_hil/physics", "plant + field + terramechanics"),
    ("rover_hil/lut", "plant + field + terramechanics"),
    ("visual_odometry", "visual odometry"),
    ("drivers/camera", "camera driver"),
    ("rover_hil/estimation", "estimator"),
    ("rover_hil/control", "controller"),
    ("rover_hil/telemetry", "telemetry"),
    ("mcap", "telemetry"),
    ("rover_hil/runtime", "runtime (bridge, loops, supervisor)"),
    ("asyncio/", "event loop and thread hand-offs"),
    ("selectors", "event loop and thread hand-offs"),
    ("threading.py", "event loop and thread hand-offs"),
    ("queue.py", "event loop and thread hand-offs"),
    ("concurrent/", "event loop and thread hand-offs"),
    ("rover_hil/commands", "runtime (bridge, loops, supervisor)"),
    ("numpy/", "numpy's Python layer"),
]


def component(filename: str) -> str:
    for key, name in COMPONENTS:
        if key in filename:
            return name
    return "other Python"


SETS: list[str] = []  # --set KEY=VALUE of the command line, for every run (A/B comparisons)


def _drive_args(out: Path, duration: float, camera: bool) -> list[str]:
    args = ["drive", "--path", "straight", "--out", str(out), "--duration", f"{duration:g}"]
    sets = [x for kv in SETS for x in ("--set", kv)]
    if camera:
        return [*sets, *args, "--json"]
    return [*sets, *NO_VO_LIMIT, *args, "--no-camera", "--json"]


def _name_notifiers() -> None:
    """Tell the master's receive thread from the drives': both are python-can Notifiers on
    the same virtual channel (same name); canopen's Network subclass says which side."""
    import canopen

    connect = canopen.Network.connect

    def named(self, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        out = connect(self, *a, **kw)
        side = "drives (far end)" if type(self).__name__ == "_LossyNetwork" else "master"
        for t in getattr(self.notifier, "_readers", []):
            if isinstance(t, threading.Thread):
                t.name = f"can receive: {side}"
        return out

    canopen.Network.connect = named  # type: ignore[method-assign]


def run_loops(argv: list[str], on_start=None, on_end=None) -> tuple[float, dict]:  # noqa: ANN001
    """`rover-hil ARGV` in this process; the wall time of its loops (Bridge.run, bring-up
    and the end of the run excluded) and its summary. on_start/on_end: called there."""
    from rover_hil.cli import main
    from rover_hil.runtime import bridge as bridge_mod

    box: dict = {}
    run = bridge_mod.Bridge.run

    async def timed_run(self):  # noqa: ANN001, ANN202
        if on_start is not None:
            on_start()
        box["t0"] = time.perf_counter()
        try:
            return await run(self)
        finally:
            box["wall_s"] = time.perf_counter() - box["t0"]
            if on_end is not None:
                on_end()

    bridge_mod.Bridge.run = timed_run  # type: ignore[method-assign]
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            main(argv)
    finally:
        bridge_mod.Bridge.run = run  # type: ignore[method-assign]
    out = Path(argv[argv.index("--out") + 1])
    return box["wall_s"], json.loads((out / "summary.json").read_text())


def per_thread(out: Path, duration: float, camera: bool) -> dict:
    box: dict = {}
    wall, s = run_loops(
        _drive_args(out, duration, camera),
        on_start=lambda: box.setdefault("sampler", ThreadCPU(0.05).start()),
        on_end=lambda: box.setdefault("cpu", box["sampler"].stop()),
    )
    cpu = box["cpu"]
    cycles = round(s["duration_s"] * 50)
    by: dict[str, float] = {}
    for name, sec in cpu.items():
        if name != "thread-cpu-sampler":
            by[group(name)] = by.get(group(name), 0.0) + sec
    return {"wall_s": wall, "rover_s": s["duration_s"], "cycles": cycles, "cpu_s": by}


def _key(code: object) -> tuple[str, str]:
    """(file, function) of a profiler entry's code: a code object or a C function's name."""
    if isinstance(code, str):
        return ("~", code)
    return (code.co_filename, code.co_name)  # type: ignore[attr-defined]


def _snapshot(profiles: list[cProfile.Profile]) -> dict:
    """Own time of every function of every profile so far, and of the C functions each
    Python function called (getstats() reads a running profiler without stopping it)."""
    snap: dict = {}
    for i, prof in enumerate(profiles):
        for e in prof.getstats():
            k = (i, _key(e.code))
            own, subs = snap.get(k, (0.0, {}))
            subs = dict(subs)
            for sub in e.calls or ():
                if isinstance(sub.code, str):
                    subs[sub.code] = subs.get(sub.code, 0.0) + sub.inlinetime
            snap[k] = (own + e.inlinetime, subs)
    return snap


class _Profiles:
    """cProfile (CPU time) in the main thread and in every thread started while active;
    snapshots at the loops' start and end give the loops' own share."""

    def __init__(self) -> None:
        self.profiles: list[cProfile.Profile] = []
        self._orig = threading.Thread.run
        self.start: dict = {}
        self.end: dict = {}

    def __enter__(self) -> _Profiles:
        profiles, orig = self.profiles, self._orig

        def run(thread: threading.Thread) -> None:
            prof = cProfile.Profile(time.thread_time)  # CPU time: a blocked wait costs none
            profiles.append(prof)
            prof.enable()
            try:
                orig(thread)
            finally:
                prof.disable()

        threading.Thread.run = run  # type: ignore[method-assign]
        self.main = cProfile.Profile(time.thread_time)
        self.profiles.append(self.main)
        self.main.enable()
        return self

    def __exit__(self, *exc: object) -> None:
        self.main.disable()
        threading.Thread.run = self._orig  # type: ignore[method-assign]

    def mark_start(self) -> None:
        self.start = _snapshot(self.profiles)

    def mark_end(self) -> None:
        self.end = _snapshot(self.profiles)

    def _loops_only(self) -> dict[tuple[str, str], float]:
        """Own time per (file, function) during the loops; C functions at their caller."""
        out: dict[tuple[str, str], float] = {}
        for k, (own, subs) in self.end.items():
            own0, subs0 = self.start.get(k, (0.0, {}))
            _i, (filename, fn) = k
            if filename == "~":
                continue  # counted at its Python callers below
            out[(filename, fn)] = out.get((filename, fn), 0.0) + own - own0
            c = sum(v - subs0.get(name, 0.0) for name, v in subs.items())
            out[(filename, "(C calls)")] = out.get((filename, "(C calls)"), 0.0) + c
        return out

    def by_component(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for (filename, _fn), sec in self._loops_only().items():
            name = component(filename)
            out[name] = out.get(name, 0.0) + sec
        return out

    def other_files(self, n: int = 8) -> list[tuple[str, float]]:
        """The files whose own time went to "other Python" (to name new components)."""
        acc: dict[str, float] = {}
        for (filename, _fn), sec in self._loops_only().items():
            if component(filename) == "other Python":
                acc[filename] = acc.get(filename, 0.0) + sec
        return sorted(acc.items(), key=lambda kv: -kv[1])[:n]


def profiled(out: Path, duration: float, camera: bool) -> dict:
    with _Profiles() as p:
        wall, s = run_loops(
            _drive_args(out, duration, camera), on_start=p.mark_start, on_end=p.mark_end
        )
    own = p.by_component()
    other = p.other_files()
    return {"wall_s": wall, "cycles": round(s["duration_s"] * 50), "own_s": own, "other": other}


def report(name: str, a: dict, b: dict) -> list[str]:
    n = a["cycles"]
    wall_ms = a["wall_s"] / n * 1e3
    lines = [
        f"{name}: {a['rover_s']:.1f} s rover, {n} SYNC cycles, loops {a['wall_s']:.2f} s wall "
        f"(baseline: the run's own wall time per cycle {wall_ms:.3f} ms; "
        f"loops alone {a['rover_s'] / a['wall_s']:.2f}x real time)",
        "  CPU per SYNC cycle by thread (unprofiled run):",
    ]
    total = sum(a["cpu_s"].values())
    for thread, sec in sorted(a["cpu_s"].items(), key=lambda kv: -kv[1]):
        if sec / n * 1e3 >= 0.005:
            lines.append(f"    {thread:40s} {sec / n * 1e3:7.3f} ms  ({sec / total:5.1%})")
    lines.append(f"    {'all threads':40s} {total / n * 1e3:7.3f} ms  (wall {wall_ms:.3f} ms)")
    main_cpu = a["cpu_s"].get("MainThread", 0.0) / n * 1e3
    lines.append(
        f"    the event loop (MainThread) waited {wall_ms - main_cpu:.3f} ms per cycle for the "
        "other threads (hand-offs, GIL)"
    )
    own = b["own_s"]
    tot = sum(own.values())
    if not own:
        return lines
    lines.append(
        f"  profile by component (profiled run, {b['wall_s']:.1f} s wall, shares of its "
        "CPU; ms scaled to the unprofiled run's CPU per cycle):"
    )
    for comp, sec in sorted(own.items(), key=lambda kv: -kv[1]):
        share = sec / tot
        lines.append(f"    {comp:44s} {share:6.1%}  ~{share * total / n * 1e3:6.3f} ms")
    if b.get("other"):
        names = ", ".join(f"{Path(f).name} {sec / tot:.1%}" for f, sec in b["other"][:5])
        lines.append(f"    (other Python, largest: {names})")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="rover seconds per run")
    ap.add_argument("--camera", action="store_true", help="only the run with the camera and VO")
    ap.add_argument("--no-camera", action="store_true", help="only the run without camera")
    ap.add_argument("--quick", action="store_true", help="8 s runs")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="config override"
    )
    ap.add_argument("--no-profile", action="store_true", help="per-thread CPU only (quicker)")
    args = ap.parse_args()
    SETS.extend(args.set)
    dur = 8.0 if args.quick else args.duration
    _name_notifiers()
    tmp = Path(tempfile.mkdtemp(prefix="bench_breakdown-"))
    cases = [("no camera", False), ("with VO", True)]
    if args.camera:
        cases = [("with VO", True)]
    elif args.no_camera:
        cases = [("no camera", False)]
    figures = {}
    sets = f" with --set {' '.join(SETS)}" if SETS else ""
    print(f"per-cycle breakdown of rover-hil drive --path straight (lockstep){sets}; runs in {tmp}")
    for name, cam in cases:
        key = name.replace(" ", "_")
        a = per_thread(tmp / f"{key}-threads", dur, cam)
        if args.no_profile:
            b = {"wall_s": 0.0, "cycles": a["cycles"], "own_s": {}, "other": []}
        else:
            b = profiled(tmp / f"{key}-profile", dur, cam)
        figures[name] = {"threads": a, "profile": b}
        print("\n".join(report(name, a, b)))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
