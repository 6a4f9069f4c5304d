"""`make bench`: every benchmark of tools/ in one invocation, each printing one line per
figure with its baseline, our figure and their ratio (measured in the same run), then the
lot written into docs/PERFORMANCE.md between the `bench:begin` / `bench:end` markers with
the machine description. The rest of that file (what was changed for each gain) is kept.

Usage: .venv/bin/python tools/bench_all.py [--quick] [--no-write]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "PERFORMANCE.md"
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def machine_speed() -> float:
    """ms of thread CPU for a fixed Python workload (tools/guest_speed.py's, best of 5): this
    machine kind's speed moved about 2x within one evening, so a figure from another day or
    machine is only comparable scaled by this."""
    sys.path.insert(0, str(ROOT / "tools"))
    import guest_speed

    return 1000.0 * min(guest_speed.workload(time.thread_time) for _ in range(5))


def machine() -> str:
    import cv2
    import numpy

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"- date: {datetime.datetime.now().isoformat(timespec='seconds')}\n"
        f"- nproc: {os.cpu_count()}, CPU: {cpu}, load average at start: "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}\n"
        f"- {platform.system()} {platform.release()}, Python {platform.python_version()}, "
        f"numpy {numpy.__version__}, OpenCV {cv2.__version__}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (about 2 minutes)")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/PERFORMANCE.md")
    args = ap.parse_args()
    q = args.quick
    work = Path(tempfile.mkdtemp(prefix="bench-"))
    py = sys.executable
    benches = [
        (
            "Loop timing (real time)",
            ["tools/bench_loops.py", "--keep", str(work)] + (["--quick"] if q else []),
        ),
        (
            "CAN frames and bus load",
            ["tools/bench_bus.py", "--can-log", str(work / "realtime-idle" / "can.log")],
        ),
        (
            "Accelerated simulation and memory",
            ["tools/bench_sim.py"] + (["--quick"] if q else ["--full", "--repeat", "3"]),
        ),
        (
            "CAN cycle alone (a floor of the accelerated simulation)",
            ["tools/bench_can.py"] + (["--cycles", "500", "--seconds", "2"] if q else []),
        ),
        ("Plant alone (the other floor)", ["tools/bench_plant.py"]),
        (
            "Control compute per 5 Hz cycle",
            ["tools/bench_control.py"] + (["--cycles", "500"] if q else []),
        ),
        (
            "Visual odometry",
            ["tools/bench_vo.py"] + (["--pairs", "20", "--paced-s", "1"] if q else []),
        ),
        ("Terramechanics", ["tools/bench_terramechanics.py"]),
        (
            "Telemetry per message and per 50 Hz cycle (Foxglove SDK against orjson + mcap)",
            ["tools/bench_telemetry.py"] + (["--cycles", "500", "--paced", "150"] if q else []),
        ),
        (
            "Start-up and shut-down of one rover-hil process",
            ["tools/bench_startup.py"] + (["--runs", "3"] if q else []),
        ),
        (
            "Sweep throughput, overhead and Dask",
            ["tools/bench_sweep.py"] + (["--duration", "4", "--seeds", "2"] if q else []),
        ),
        (
            "Where a SYNC cycle goes (accelerated simulation)",
            ["tools/bench_breakdown.py"] + (["--quick"] if q else []),
        ),
        (
            "The bridge's own CPU (real time, with VO)",
            ["tools/bench_budget.py"] + (["--quick"] if q else []),
        ),
        (
            "The bridge's own CPU, firmware-sim in a process of its own (real time, with VO)",
            ["tools/bench_budget.py", "--far-end", "process"] + (["--quick"] if q else []),
        ),
    ]
    if not q:  # five minutes on its own
        benches.append(("Test suite (make test)", ["tools/bench_suite.py"]))
    speed_start = machine_speed()
    parts = [
        f"Measured by `make bench{'-quick' if q else ''}` "
        f"(`tools/bench_all.py{' --quick' if q else ''}`).\n\n{machine()}\n"
        f"- machine speed (a fixed Python workload, ms of thread CPU, best of 5; lower is "
        f"faster): {speed_start:.1f} at the start, SPEED_END at the end\n"
    ]
    failed = 0
    for title, cmd in benches:
        print(f"== {title}: {' '.join(cmd)}", flush=True)
        t0 = time.perf_counter()
        p = subprocess.run([py, *cmd], cwd=ROOT, capture_output=True, text=True)
        out = p.stdout.rstrip()
        print(out, flush=True)
        if p.returncode != 0:
            failed += 1
            out += f"\n(exit {p.returncode}) {p.stderr.strip()[-600:]}"
            print(p.stderr, file=sys.stderr)
        parts.append(
            f"### {title}\n\n`{' '.join(cmd)}` ({time.perf_counter() - t0:.0f} s)\n\n"
            f"```\n{out}\n```\n"
        )
    speed_end = machine_speed()
    print(f"machine speed: {speed_start:.1f} ms at the start, {speed_end:.1f} ms at the end")
    parts[0] = parts[0].replace("SPEED_END", f"{speed_end:.1f}")
    if not args.no_write:
        block = f"{BEGIN}\n## Figures\n\n" + "\n".join(parts) + f"{END}"
        text = DOC.read_text() if DOC.exists() else f"# Performance\n\n{BEGIN}\n{END}\n"
        if BEGIN in text and END in text:
            head, rest = text.split(BEGIN, 1)
            text = head + block + rest.split(END, 1)[1]
        else:
            text = text.rstrip() + "\n\n" + block + "\n"
        DOC.write_text(text)
        print(f"wrote {DOC}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
