"""The test suite's wall time: `make test`'s pytest command (two pytest-xdist processes, the
`full` checks left out), timed from start to end, against the goal of 5 minutes on this
2-core machine. The ten slowest tests are printed too (pytest --durations).

Usage: .venv/bin/python tools/bench_suite.py [--jobs N]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GOAL_S = 300.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="pytest-xdist processes (make JOBS)")
    args = ap.parse_args()
    cmd = [sys.executable, "-m", "pytest", "-m", "not full", "-q", "-p", "no:cacheprovider"]
    cmd += ["-n", str(args.jobs), "--dist", "loadfile", "--no-loadscope-reorder", "--durations=10"]
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    lines = p.stdout.splitlines()
    summary = next((ln for ln in reversed(lines) if re.search(r"\d+ (passed|failed)", ln)), "")
    try:
        i = next(i for i, ln in enumerate(lines) if "slowest 10 durations" in ln)
        slow = [ln for ln in lines[i + 1 : i + 11] if ln.strip()]
    except StopIteration:
        slow = []
    print(f"make test (pytest -n {args.jobs}): {summary.strip('= ')}; load at start {load}")
    for ln in lines:  # which tests failed, from pytest's short summary (the time says nothing)
        if ln.startswith(("FAILED ", "ERROR ")):
            print(f"  {ln[:200]}")
    for ln in slow:
        print(f"  {ln}")
    print(
        f"suite wall time: goal {GOAL_S:.0f} s, ours {wall:.0f} s, ratio {wall / GOAL_S:.2f}  "
        f"[{'ok' if wall <= GOAL_S else 'MISSED'}]"
    )
    return 0 if p.returncode == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
