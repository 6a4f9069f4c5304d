"""Accelerated simulation: wall time of `rover-hil drive --path straight` (lockstep on
simulated time against the built-in simulator) as a real-time factor, with and without the
camera / VO in the loop, and the peak RSS of each run.

Every run is the real command line (`rover-hil drive`, a child process); its wall time is
measured from spawn to exit, so interpreter start-up, config and LUT loading, bring-up and
the telemetry flush at the end are all included. Baselines, measured in the same invocation:
- real-time factor: real time itself (1x; the run takes exactly its rover time), and the
  goal (>= 8x with VO, >= 10x without);
- peak RSS: a bare interpreter that only imports what a drive run imports (numpy, OpenCV,
  canopen, python-can, scipy, mcap), i.e. the floor no run can get below.

Without the camera the estimator has no VO and the supervisor's VO dropout limit would end
the run after 2 s (`vo_lost`), so the camera-less run lifts that limit
(`--set control.safety.vo_max_dropout_s=...`) and runs for a fixed rover time.

This host runs at one of two speeds that alternate every few seconds (docs/PERFORMANCE.md,
round 5: a camera-less drive costs 68-72 or 105-130 ms of wall per rover second), so one run
says little. `--repeat N` makes every case N times, interleaved, and judges the goal on the
median run; each case also prints its pace per rover second over all its runs (wall ms per
rover second from each run's telemetry: the `/clock` mapping of simulated to wall time in
the MCAP's end metadata), so that a reader sees which speed the runs met.

A/B (`--ab KEY=VALUE`, repeatable): every run is made twice, interleaved, first with those
config overrides (A: e.g. the former implementation) and then without (B: today's), and each
B's real-time factor is printed as a ratio to its A of the same invocation.

Usage: .venv/bin/python tools/bench_sim.py [--duration S] [--full] [--quick] [--repeat N]
       [--ab KEY=VALUE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
GOAL_RTF = {"with VO": 8.0, "no camera": 10.0}  # issue 19's goals
NO_VO_LIMIT = ["--set", "control.safety.vo_max_dropout_s=1000000"]
IMPORT_FLOOR = "import numpy, cv2, canopen, can, mcap.writer, yaml"


def run_child(argv: list[str]) -> tuple[float, float, int]:
    """(wall s, peak RSS MiB, exit code) of one child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if proc.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}): {err.strip()[-400:]}")
    return wall, ru.ru_maxrss / 1024.0, proc.returncode  # Linux: ru_maxrss in KiB


def drive(out: Path, extra: list[str], sets: list[str] = ()) -> dict:  # type: ignore[assignment]
    """One `rover-hil [sets] drive --path straight --out OUT [extra]` run and its figures."""
    cmd = [str(BIN / "rover-hil"), *sets, "drive", "--path", "straight", "--out", str(out), *extra]
    wall, rss, rc = run_child(cmd)
    s = json.loads((out / "summary.json").read_text())
    pace = wall_ms_per_rover_second(out / "telemetry.mcap")
    return {
        "pace_ms": pace,
        "wall_s": wall,
        "rss_mib": rss,
        "rc": rc,
        "rover_s": float(s["duration_s"]),
        "exit": s["exit_reason"],
        "final": s.get("final_pose"),
        "exec_p50_ms": s["loops"]["sensor"]["exec_ms"]["p50"],
    }


def wall_ms_per_rover_second(mcap_path: Path) -> list[float]:
    """Wall ms each whole rover second of a lockstep run took (the recorder's sim-to-wall
    mapping, one point per rover second, in the MCAP's end metadata)."""
    from mcap.reader import make_reader

    with mcap_path.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    points = json.loads(meta["rover_hil.clock_end"]["sim_to_wall"])
    return [
        (w1 - w0) / 1e6 / (t1 - t0)
        for (t0, w0), (t1, w1) in zip(points, points[1:], strict=False)
        if t1 - t0 >= 1.0 - 1e-9
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=50.0, help="rover seconds per run")
    ap.add_argument(
        "--full", action="store_true", help="also time the default drive to the end of the path"
    )
    ap.add_argument("--quick", action="store_true", help="10 s runs, no full drive")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    ap.add_argument(
        "--repeat", type=int, default=1, metavar="N", help="runs per case, interleaved (median)"
    )
    ap.add_argument(
        "--ab",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="also run every case with this config override first (A), and compare",
    )
    args = ap.parse_args()
    dur = 10.0 if args.quick else args.duration
    tmp = Path(tempfile.mkdtemp(prefix="bench_sim-"))
    floor_wall, floor_rss, _ = run_child([sys.executable, "-c", IMPORT_FLOOR])
    cases = {
        "with VO": (["--duration", f"{dur:g}"], []),
        "no camera": (["--no-camera", "--duration", f"{dur:g}"], NO_VO_LIMIT),
    }
    if args.full and not args.quick:
        cases["with VO, to path end"] = ([], [])
    ab = [x for kv in args.ab for x in ("--set", kv)]
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1 (got {args.repeat})")
    every: dict[str, list[dict]] = {name: [] for name in cases}
    a_runs = {}
    for rep in range(args.repeat):
        for i, (name, (extra, sets)) in enumerate(cases.items()):
            if ab and rep == 0:
                a_runs[name] = drive(tmp / f"a{i}", extra, [*ab, *sets])
            every[name].append(drive(tmp / f"b{i}-{rep}", extra, sets))
    print(f"accelerated simulation (lockstep), rover-hil drive --path straight; runs in {tmp}")
    fig, runs = {}, {}
    for name, rs in every.items():
        for r in rs:
            r["rtf"] = r["rover_s"] / r["wall_s"]
        r = sorted(rs, key=lambda x: x["rtf"])[(len(rs) - 1) // 2]  # the median (lower)
        runs[name] = r
        rtf = r["rtf"]
        goal = GOAL_RTF.get(name, GOAL_RTF["with VO"])
        fig[name] = {**r, "runs": rs}
        of = (
            f", median of {len(rs)}: " + " ".join(f"{x['rtf']:.2f}" for x in rs)
            if len(rs) > 1
            else ""
        )
        print(
            f"sim RTF {name:22s}: baseline real time 1.0x, ours {rtf:6.2f}x "
            f"({r['rover_s']:.1f} s rover in {r['wall_s']:.2f} s wall), ratio to goal "
            f"{goal:g}x: {rtf / goal:5.2f}  [{'ok' if rtf >= goal else 'MISSED'}]  "
            f"exit {r['exit']}, sensor cycle p50 {r['exec_p50_ms']:.2f} ms{of}"
        )
    for name, rs in every.items():
        pace = [p for r in rs for p in r["pace_ms"]]
        if not pace:
            continue
        goal_ms = 1000.0 / GOAL_RTF.get(name, GOAL_RTF["with VO"])
        at_goal = sum(p <= goal_ms for p in pace) / len(pace)
        p10, p50, p90 = np.percentile(pace, [10, 50, 90], method="nearest")
        print(
            f"pace {name:25s}: wall ms per rover second over {len(pace)} s of {len(rs)} run(s): "
            f"p10 {p10:6.1f}, p50 {p50:6.1f}, p90 {p90:6.1f}; goal {goal_ms:.0f} ms (start-up excluded), "
            f"met in {100 * at_goal:.0f} % of the seconds"
        )
    for name, a in a_runs.items():
        rtf_a = a["rover_s"] / a["wall_s"]
        rtf_b = fig[name]["rtf"]
        fig[name]["ab"] = {**a, "rtf": rtf_a, "sets": args.ab}
        print(
            f"A/B {name:22s}: baseline A ({' '.join(args.ab)}) {rtf_a:6.2f}x, B (default) "
            f"{rtf_b:6.2f}x, ratio B/A {rtf_b / rtf_a:5.2f}  exit A {a['exit']}, "
            f"final pose A==B {a['final'] == fig[name]['final']}"
        )
    for name, r in runs.items():
        print(
            f"peak RSS {name:21s}: baseline import floor {floor_rss:6.1f} MiB, "
            f"ours {r['rss_mib']:6.1f} MiB, ratio {r['rss_mib'] / floor_rss:5.2f}"
        )
    if args.json:
        args.json.write_text(json.dumps({"floor_rss_mib": floor_rss, "runs": fig}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
