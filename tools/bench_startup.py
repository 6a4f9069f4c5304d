"""Fixed cost of one `rover-hil` process: start-up and shut-down around a drive's loops.

Every figure is a child process spawned from here: its wall time from spawn to exit and its
CPU time (user + sys, the child's own rusage from wait4), best and median of N runs. Cases:
- `rover-hil drive --path straight --no-camera --duration 0.02` (one sensor cycle: what is
  left is the process's fixed cost: imports, config, preflight, simulator construction,
  CANopen bring-up, telemetry files, shut-down);
- the same drive with the camera and VO (`bench_sim`'s with-VO case, one sensor cycle long:
  OpenCV, the simulated camera's construction, the start's sand that its first frame waits
  for, the camera's threads and their end);
- `rover-hil --help` and `rover-hil drive --help` (imports and argument parsing only).

Baselines, measured in the same invocation, runs interleaved with ours:
- the floor: a bare interpreter importing the third-party libraries a camera-less drive
  needs (FLOOR below); no drive process can cost less than its libraries;
- the camera's floor: the same with OpenCV (FLOOR_CAMERA), the floor of a with-camera drive
  (both floors with OpenBLAS's thread time-out that rover-hil sets for itself: FLOOR_ENV);
- `python -c pass`: the interpreter alone.
The camera's share (the with-camera drive less the camera-less one, best and median) is
printed beside what OpenCV's import alone adds to the floor, its part of that share that no
code of ours can remove.

`--compare DIR`: the same cases also from another checkout (e.g. a worktree of main with its
own .venv), run alternately with this one, and each of ours given as a ratio to its figure.
Both trees get their .pyc files written first (this machine sets PYTHONDONTWRITEBYTECODE,
and `make` compiles them too), so no run pays for compiling.

Usage: .venv/bin/python tools/bench_startup.py [--runs N] [--compare DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
# A camera-less drive's third-party imports: the CAN stack, the serial lines, the telemetry
# writer (the Foxglove SDK, protobuf for its descriptors, orjson), the config (PyYAML).
FLOOR = "import numpy, can, canopen, serial, yaml, orjson, foxglove, google.protobuf.descriptor_pb2"
FLOOR_CAMERA = FLOOR + ", cv2"  # a with-camera drive also needs OpenCV
NO_VO_LIMIT = ["--set", "control.safety.vo_max_dropout_s=1000000"]
DRIVE = ["drive", "--path", "straight", "--no-camera", "--duration", "0.02"]
DRIVE_CAMERA = ["drive", "--path", "straight", "--duration", "0.02"]
NO_CAMERA_CASE, CAMERA_CASE = "drive 0.02 s, no camera", "drive 0.02 s, camera + VO"


# The floors' interpreters get the library settings that rover-hil makes for itself before
# it imports them (rover_hil/cli.py): OpenBLAS's threads would spin otherwise, 50-180 ms of
# CPU of the floor that no drive pays.
FLOOR_ENV = {
    **os.environ,
    "OPENBLAS_THREAD_TIMEOUT": os.environ.get("OPENBLAS_THREAD_TIMEOUT", "4"),
}


def run_child(argv: list[str], cwd: Path, env: dict[str, str] | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of one child process; it must exit 0."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    proc.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {err.strip()[-400:]}")
    return wall, ru.ru_utime + ru.ru_stime


class Tree:
    """A checkout with its own .venv: its `rover-hil` and its python."""

    def __init__(self, root: Path, label: str) -> None:
        self.root, self.label = root, label
        self.bin = root / ".venv" / "bin"
        if not (self.bin / "rover-hil").exists():
            raise SystemExit(f"{root}: no .venv/bin/rover-hil (make .venv/.installed there)")
        subprocess.run(
            [str(self.bin / "python"), "-m", "compileall", "-q", "rover_hil", "drivers",
             "firmware_sim"], cwd=root, check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip

    def cases(self, work: Path) -> dict[str, object]:
        exe = str(self.bin / "rover-hil")

        def drive(argv: list[str]) -> tuple[float, float]:
            out = Path(tempfile.mkdtemp(dir=work)) / "run"
            try:
                return run_child([exe, *NO_VO_LIMIT, *argv, "--out", str(out)], self.root)
            finally:
                shutil.rmtree(out.parent, ignore_errors=True)

        return {
            NO_CAMERA_CASE: lambda: drive(DRIVE),
            CAMERA_CASE: lambda: drive(DRIVE_CAMERA),
            "rover-hil --help": lambda: run_child([exe, "--help"], self.root),
            "rover-hil drive --help": lambda: run_child([exe, "drive", "--help"], self.root),
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs of each case (default 5)")
    ap.add_argument("--compare", type=Path, default=None, metavar="DIR",
                    help="another checkout (with .venv) to run alternately, e.g. main")  # fmt: skip
    args = ap.parse_args()
    ours = Tree(ROOT, "ours")
    trees = [ours] + ([Tree(args.compare.resolve(), "other")] if args.compare else [])
    py = str(ours.bin / "python")
    work = Path(tempfile.mkdtemp(prefix="bench_startup-"))
    base = {
        "floor": lambda: run_child([py, "-c", FLOOR], ROOT, FLOOR_ENV),
        "floor with OpenCV": lambda: run_child([py, "-c", FLOOR_CAMERA], ROOT, FLOOR_ENV),
        "python -c pass": lambda: run_child([py, "-c", "pass"], ROOT),
    }
    cases = {t.label: t.cases(work) for t in trees}
    figures: dict[tuple[str, str], list[tuple[float, float]]] = {}
    load0 = os.getloadavg()
    try:
        for _ in range(args.runs):  # every case once per round: all see the same load
            for name, fn in base.items():
                figures.setdefault(("base", name), []).append(fn())
            for name in cases["ours"]:
                for t in trees:
                    figures.setdefault((t.label, name), []).append(cases[t.label][name]())
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load1 = os.getloadavg()

    def stat(key: tuple[str, str], i: int) -> tuple[float, float]:
        xs = [f[i] for f in figures[key]]
        return min(xs), statistics.median(xs)

    print(
        f"fixed cost of a rover-hil process, {args.runs} runs each, interleaved; child "
        f"rusage CPU (user+sys) and wall [ms], best / median; load {load0[0]:.2f} -> "
        f"{load1[0]:.2f}" + (f"; other = {args.compare}" if args.compare else "")
    )
    print(f'floor = `python -c "{FLOOR}"`; floor with OpenCV: the same and cv2')
    fb_cpu, fm_cpu = stat(("base", "floor"), 1)
    for name in base:
        c, w = stat(("base", name), 1), stat(("base", name), 0)
        print(f"baseline {name:24s}: CPU {c[0] * 1e3:6.0f} / {c[1] * 1e3:6.0f}  "
              f"wall {w[0] * 1e3:6.0f} / {w[1] * 1e3:6.0f}")  # fmt: skip
    for name in cases["ours"]:
        for t in trees:
            c, w = stat((t.label, name), 1), stat((t.label, name), 0)
            line = (
                f"{t.label:5s} {name:27s}: CPU {c[0] * 1e3:6.0f} / {c[1] * 1e3:6.0f}  "
                f"wall {w[0] * 1e3:6.0f} / {w[1] * 1e3:6.0f}  ratio CPU to floor "
                f"{c[0] / fb_cpu:5.2f} / {c[1] / fm_cpu:5.2f}"
            )
            if t is not ours:
                oc = stat(("ours", name), 1)
                line += f"  ours/other CPU {oc[0] / c[0]:5.2f} / {oc[1] / c[1]:5.2f}"
            print(line)
    print_camera_share(trees, stat)
    return 0


def print_camera_share(trees: list[Tree], stat: Any) -> None:
    """The camera's share of a drive's fixed cost: the with-camera drive less the camera-less
    one (CPU and wall, best and median), and its ratio to the floor's own camera share, what
    importing OpenCV alone adds to the floor."""

    def share(who: str, with_camera: str, without: str, i: int) -> tuple[float, float]:
        a, b = stat((who, with_camera), i), stat((who, without), i)
        return a[0] - b[0], a[1] - b[1]

    floor_cpu = share("base", "floor with OpenCV", "floor", 1)
    floor_wall = share("base", "floor with OpenCV", "floor", 0)
    print(
        f"the camera's share (with camera less without) [ms], best / median: floor (OpenCV's "
        f"import) CPU {floor_cpu[0] * 1e3:5.0f} / {floor_cpu[1] * 1e3:5.0f}  wall "
        f"{floor_wall[0] * 1e3:5.0f} / {floor_wall[1] * 1e3:5.0f}"
    )
    for t in trees:
        cpu = share(t.label, CAMERA_CASE, NO_CAMERA_CASE, 1)
        wall = share(t.label, CAMERA_CASE, NO_CAMERA_CASE, 0)
        print(
            f"{t.label:5s} drive: CPU {cpu[0] * 1e3:5.0f} / {cpu[1] * 1e3:5.0f}  wall "
            f"{wall[0] * 1e3:5.0f} / {wall[1] * 1e3:5.0f}  ratio CPU to the floor's "
            f"{cpu[0] / floor_cpu[0]:5.2f} / {cpu[1] / floor_cpu[1]:5.2f}"
        )


if __name__ == "__main__":
    sys.exit(main())
