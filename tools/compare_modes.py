"""Compare controllers on the paper's four error figures, averaged over seeds.

Runs the real command, `rover-hil drive`, once per (mode, seed) on the built-in simulator
(lockstep, ground truth) and prints the paper's Table 6 figures (distance error rms and
final, orientation error rms and final; absolute values) as the mean over the seeds, per
mode, plus the per-seed figures. The paper averaged four runs per controller; one seed is
not enough here either: at 10 deg the feedback and merged errors are a fraction of a
millimetre, the size of the visual odometry's drift, which changes with the sand texture.
Each seed N sets both the sensor noise (`--seed N`) and the sand texture
(`sim.camera.texture_seed=N`).

Usage:
  .venv/bin/python tools/compare_modes.py [--modes feedback merged ...] [--seeds 4]
      [--slope 10] [--sim-soil NAME] [--jobs 2] [--out DIR] [-- EXTRA DRIVE ARGS]

Writes DIR/compare.json (every run's figures and the means) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
FIGURES = (
    ("distance rms [mm]", ("distance_error_m", "rms"), 1e3),
    ("distance final [mm]", ("distance_error_m", "final"), 1e3),
    ("orientation rms [deg]", ("orientation_error_deg", "rms"), 1.0),
    ("orientation final [deg]", ("orientation_error_deg", "final"), 1.0),
)


def run_one(mode: str, seed: int, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """One `rover-hil drive` run; its summary.json as a dict."""
    run_dir = out / f"{mode}-seed{seed}"
    cmd = [
        str(BIN / "rover-hil"),
        "--set",
        f"sim.camera.texture_seed={seed}",
        "drive",
        "--mode",
        mode,
        "--seed",
        str(seed),
        "--slope",
        str(args.slope),
        "--out",
        str(run_dir),
    ]
    if args.sim_soil:
        cmd += ["--sim-soil", args.sim_soil]
    cmd += args.extra
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{mode} seed {seed}: exit {p.returncode}: {p.stderr.strip()[-300:]}")
    return json.loads((run_dir / "summary.json").read_text())


def figure(summary: dict[str, Any], key: tuple[str, str], scale: float) -> float:
    return abs(float(summary[key[0]][key[1]])) * scale


def table(results: dict[str, list[dict[str, Any]]]) -> tuple[str, dict[str, dict[str, float]]]:
    """The printed table and the means {mode: {figure: mean}}."""
    means: dict[str, dict[str, float]] = {}
    lines = [f"{'figure (|value|, mean of seeds)':32s}" + "".join(f"{m:>14s}" for m in results)]
    for name, key, scale in FIGURES:
        row = {
            m: statistics.fmean(figure(s, key, scale) for s in runs) for m, runs in results.items()
        }
        for m, v in row.items():
            means.setdefault(m, {})[name] = v
        best = min(row, key=row.__getitem__)
        cells = "".join(f"{row[m]:14.3f}" for m in results)
        lines.append(f"{name:32s}{cells}   best: {best}")
    lines.append("")
    lines.append("per seed, distance rms [mm] / orientation rms [deg]:")
    for m, runs in results.items():
        cells = "  ".join(
            f"{figure(s, FIGURES[0][1], 1e3):.3f}/{figure(s, FIGURES[2][1], 1.0):.3f}" for s in runs
        )
        lines.append(f"  {m:12s} {cells}")
    return "\n".join(lines), means


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1 :]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="+", default=["feedforward", "feedback", "merged"])
    ap.add_argument("--seeds", type=int, default=4, help="seeds 0..N-1 (default 4)")
    ap.add_argument("--slope", type=float, default=10.0)
    ap.add_argument("--sim-soil", default=None, help="simulated sand (default: as the config)")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (default 2)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    args.extra = extra
    if args.seeds < 1 or args.jobs < 1:
        ap.error("--seeds and --jobs must be >= 1")
    out = args.out or Path(tempfile.mkdtemp(prefix="compare_modes-"))
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(m, s) for m in args.modes for s in range(args.seeds)]
    with ThreadPoolExecutor(max_workers=args.jobs) as ex:
        done = list(ex.map(lambda ms: run_one(ms[0], ms[1], args, out), jobs))
    results: dict[str, list[dict[str, Any]]] = {m: [] for m in args.modes}
    for (m, _), s in zip(jobs, done, strict=True):
        results[m].append(s)
    text, means = table(results)
    soil = args.sim_soil or "as configured"
    print(f"{args.slope:g} deg, sim soil {soil}, seeds 0..{args.seeds - 1}; runs in {out}")
    print(text)
    (out / "compare.json").write_text(
        json.dumps(
            {"slope_deg": args.slope, "sim_soil": args.sim_soil, "means": means, "runs": results},
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
