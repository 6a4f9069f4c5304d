"""Compare controllers on the paper's four error figures over seeds, with statistics.

Runs the real command, `rover-hil drive`, once per (slope, mode, seed) on the built-in
simulator (lockstep), through `rover-hil sweep`'s local pool (rover_hil/sweep/runner.py; a
sweep grid with these axes runs the same cases), and reports, per slope and pooled over the slopes, each figure's
mean +- sd over the seeds per mode beside the paper's (Tables 4 and 6), and for every pair
of modes a paired test over the seeds (paired t and Wilcoxon signed-rank, two-sided; the
pairs share a seed, hence the sand, the bed and every sensor error). "A < B" is printed
only where the chosen test gives p < 0.05; otherwise "no difference shown".

The figures are scored by default as the paper measured them, by the simulator's model of
its motion-capture camera (`--score mocap`, summary.json "motion_capture"); `--score
exact` uses the exact truth. Also reported: the final y of the exact pose (signed; the
no-control case must end downhill) and the exit reasons.

Each seed N sets the simulator seed (`--seed N`: sensor noise, and in the field profile the
sand, the bed and every drawn error) and the sand texture (`sim.camera.texture_seed=N`).

Usage:
  .venv/bin/python tools/compare_modes.py [--modes feedforward feedback merged none]
      [--slopes 5 10] [--seeds 8] [--seed-start 0] [--sim-profile field|ideal]
      [--heading gyro|fused] [--sim-soil NAME] [--score mocap|exact] [--test t|wilcoxon]
      [--set KEY=VALUE ...] [--jobs 2] [--out DIR] [--reuse] [-- EXTRA DRIVE ARGS]

Writes DIR/compare.json (every run's figures, the summaries and the tests) and prints the
tables; with --reuse a run whose summary.json is already in DIR is not run again.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from rover_hil import stats
from rover_hil.jsonable import jsonable
from rover_hil.sweep.runner import Job, LocalPool, RunSettings

RUN_TIME_LIMIT_S = 3600.0  # a run is about 35-120 s; a stuck one is reported, not waited on
# (name, summary key, scale to the printed unit)
FIGURES = (
    ("distance rms [mm]", ("distance_error_m", "rms"), 1e3),
    ("distance final [mm]", ("distance_error_m", "final"), 1e3),
    ("orientation rms [deg]", ("orientation_error_deg", "rms"), 1.0),
    ("orientation final [deg]", ("orientation_error_deg", "final"), 1.0),
)
FINAL_Y = "final y, exact [mm]"

# The paper's runs (Ishigami, Nagatani, Yoshida 2009): per slope, its two runs' four figures
# (orientation rms, final [deg]; distance rms, final [m]), Table 4 (feed-forward, cases A/B)
# and Table 6 (feedback, cases C/D). Averages are of these runs.
PAPER_RUNS = {
    "feedforward": {5.0: [(2.79, 3.24, 0.058, 0.096), (1.42, 0.88, 0.044, 0.077)],
                    10.0: [(2.25, 3.91, 0.051, 0.072), (1.31, 0.59, 0.049, 0.069)]},
    "feedback": {5.0: [(1.94, 2.72, 0.003, 0.001), (0.96, 0.74, 0.015, 0.014)],
                 10.0: [(5.03, 5.90, 0.009, 0.016), (2.18, 0.49, 0.015, 0.018)]},
}  # fmt: skip
PAPER_TABLE = {"feedforward": "Table 4", "feedback": "Table 6"}


def paper_figures(mode: str, slopes: list[float] | None) -> dict[str, stats.Summary] | None:
    """The paper's figures of a mode as Summaries over its runs (at these slopes, or all)."""
    runs = PAPER_RUNS.get(mode)
    if runs is None:
        return None
    chosen = [r for s, rs in runs.items() if slopes is None or s in slopes for r in rs]
    if not chosen:
        return None
    # Paper order: orientation rms, final, distance rms, final; ours: distance first, in mm.
    cols = {
        FIGURES[0][0]: [r[2] * 1e3 for r in chosen],
        FIGURES[1][0]: [r[3] * 1e3 for r in chosen],
        FIGURES[2][0]: [r[0] for r in chosen],
        FIGURES[3][0]: [r[1] for r in chosen],
    }
    return {k: stats.describe(v) for k, v in cols.items()}


def drive_args(mode: str, slope: float, seed: int, args: argparse.Namespace) -> list[str]:
    """The `rover-hil drive` arguments of one (mode, slope, seed) run."""
    argv = ["--mode", mode, "--slope", str(slope)]
    argv += ["--seed", str(seed), "--set", f"sim.camera.texture_seed={seed}"]
    for s in args.set:
        argv += ["--set", s]
    if args.heading:
        argv += ["--set", f"control.estimator.heading={args.heading}"]
    if args.sim_profile:
        argv += ["--sim-profile", args.sim_profile]
    if args.sim_soil:
        argv += ["--sim-soil", args.sim_soil]
    return argv + args.extra


def run_all(
    jobs: list[tuple[float, str, int]], args: argparse.Namespace, out: Path
) -> dict[tuple[float, str, int], dict]:
    """Every (slope, mode, seed) run's summary.json, run by the sweep's local pool (one drive
    process per run, `args.jobs` at a time); a run that ended by a safety stop still has one
    and is reported with its exit reason."""
    summaries: dict[tuple[float, str, int], dict] = {}
    todo: list[Job] = []
    names = {}
    for slope, mode, seed in jobs:
        name = f"{slope:g}deg-{mode}-seed{seed}"
        names[name] = (slope, mode, seed)
        summary_path = out / name / "summary.json"
        if args.reuse and summary_path.exists():
            summaries[names[name]] = json.loads(summary_path.read_text())
        else:
            todo.append((name, drive_args(mode, slope, seed, args), out / name))
    settings = RunSettings(time_limit_s=RUN_TIME_LIMIT_S, telemetry=True)
    for outcome in LocalPool(args.jobs).run(todo, settings):
        if outcome.summary is None:
            raise SystemExit(f"{outcome.name}: {outcome.status}: {outcome.detail}")
        summaries[names[outcome.name]] = outcome.summary
    return summaries


def figures(summary: dict, score: str) -> dict[str, float]:
    """The four figures (absolute values) scored by `score`, and the exact final y."""
    block = summary.get("motion_capture") if score == "mocap" else summary
    if not block:
        raise SystemExit(
            f"{summary.get('mode')} seed {summary.get('seed')}: no motion-capture figures "
            "in summary.json (use --score exact)"
        )
    out = {name: abs(float(block[k[0]][k[1]])) * scale for name, k, scale in FIGURES}
    pose = summary.get("final_pose") or {}
    out[FINAL_Y] = float(pose.get("y", float("nan"))) * 1e3
    return out


def compare(
    runs: dict[str, list[dict[str, float]]], test: str = "t", alpha: float = 0.05
) -> dict[str, Any]:
    """Per figure: each mode's Summary over its runs, and every pair's paired tests
    (runs[m][i] of every mode must be the same seed). Returns
    {"summary": {figure: {mode: Summary}}, "tests": {figure: [pair record, ...]}}."""
    modes = list(runs)
    names = [f[0] for f in FIGURES] + [FINAL_Y]
    out: dict[str, Any] = {"summary": {}, "tests": {}}
    for name in names:
        out["summary"][name] = {m: stats.describe([r[name] for r in runs[m]]) for m in modes}
        if name == FINAL_Y:
            continue
        pairs = []
        for a, b in itertools.combinations(modes, 2):
            va, vb = [r[name] for r in runs[a]], [r[name] for r in runs[b]]
            t, w = stats.paired_t(va, vb), stats.wilcoxon(va, vb)
            chosen = t if test == "t" else w
            if chosen.significant(alpha):
                verdict = f"{a} < {b}" if chosen.mean_difference < 0 else f"{b} < {a}"
            else:
                verdict = "no difference shown"
            pairs.append({"a": a, "b": b, "t": t, "wilcoxon": w, "verdict": verdict})
        out["tests"][name] = pairs
    return out


def _cell(s: stats.Summary | None) -> str:
    if s is None:
        return ""
    if s.n < 2:
        return f"{s.mean:.3g}"
    return f"{s.mean:.3g} +- {s.sd:.2g}"


def table(result: dict[str, Any], slopes: list[float] | None, test: str = "t") -> str:
    """The printed form of compare(): mean +- sd per mode, the paper's beside, the tests."""
    summ = result["summary"]
    modes = list(next(iter(summ.values())))
    paper = {m: paper_figures(m, slopes) for m in modes}
    paper_cols = [m for m in modes if paper[m]]
    head = f"{'figure (|value|, mean +- sd)':28s}" + "".join(f"{m:>20s}" for m in modes)
    head += "".join(f"{'paper ' + PAPER_TABLE[m]:>20s}" for m in paper_cols)
    lines = [head]
    for name, cells in summ.items():
        row = f"{name:28s}" + "".join(f"{_cell(cells[m]):>20s}" for m in modes)
        if name != FINAL_Y:
            row += "".join(f"{_cell(paper[m][name]):>20s}" for m in paper_cols)
        lines.append(row)
    n = next(iter(next(iter(summ.values())).values())).n
    lines.append("")
    lines.append(
        f"paired tests over the {n} seeds (two-sided; verdict by "
        f"{'paired t' if test == 't' else 'Wilcoxon'}, p < 0.05):"
    )
    for name, pairs in result["tests"].items():
        for pr in pairs:
            t, w = pr["t"], pr["wilcoxon"]
            lines.append(
                f"  {name:26s} {pr['a']:>11s} - {pr['b']:<11s} {t.mean_difference:+9.3g}  "
                f"t p {t.p:.2g}  Wilcoxon p {w.p:.2g}  -> {pr['verdict']}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1 :]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="+", default=["feedforward", "feedback", "merged", "none"])
    ap.add_argument("--slopes", nargs="+", type=float, default=[10.0])
    ap.add_argument("--seeds", type=int, default=8, help="number of seeds (default 8)")
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--sim-profile", choices=["ideal", "field"], default=None)
    ap.add_argument("--heading", choices=["gyro", "fused"], default=None)
    ap.add_argument("--sim-soil", default=None, help="simulated sand (default: the profile's)")
    ap.add_argument("--score", choices=["mocap", "exact"], default="mocap")
    ap.add_argument("--test", choices=["t", "wilcoxon"], default="t")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (default 2)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--reuse", action="store_true", help="keep runs already in --out")
    ap.add_argument(
        "--complete-only",
        action="store_true",
        help="compare only the seeds on which every mode reached the path's end (a run "
        "stopped early, e.g. by a VO loss, covers a shorter path); the dropped are listed",
    )
    args = ap.parse_args(argv)
    args.extra = extra
    if args.seeds < 1 or args.jobs < 1 or args.seed_start < 0:
        ap.error("--seeds and --jobs must be >= 1, --seed-start >= 0")
    out = args.out or Path(tempfile.mkdtemp(prefix="compare_modes-"))
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    jobs = [(sl, m, s) for sl in args.slopes for m in args.modes for s in seeds]
    summaries = run_all(jobs, args, out)
    report: dict[str, Any] = {"args": {k: v for k, v in vars(args).items() if k != "out"}}
    print(
        f"profile {args.sim_profile or 'as configured'}, heading {args.heading or 'as configured'}, "
        f"score {args.score}, seeds {seeds[0]}..{seeds[-1]}; runs in {out}"
    )
    groups = [[sl] for sl in args.slopes] + ([args.slopes] if len(args.slopes) > 1 else [])
    for group in groups:
        keys = [(sl, s) for sl in group for s in seeds]
        dropped = {}
        if args.complete_only:
            for sl, s in keys:
                ends = {m: summaries[(sl, m, s)]["exit_reason"] for m in args.modes}
                if any(e != "path_end" for e in ends.values()):
                    dropped[(sl, s)] = {m: e for m, e in ends.items() if e != "path_end"}
            keys = [k for k in keys if k not in dropped]
            if len(keys) < 2:
                raise SystemExit(f"{group}: fewer than 2 seeds on which every mode completed")
        runs = {
            m: [figures(summaries[(sl, m, s)], args.score) for sl, s in keys] for m in args.modes
        }
        result = compare(runs, args.test)
        label = " + ".join(f"{sl:g}" for sl in group) + " deg"
        print(f"\n== {label} (n {len(keys)} per mode)")
        for (sl, s), ends in dropped.items():
            why = ", ".join(f"{m} {e}" for m, e in ends.items())
            print(f"   dropped: {sl:g} deg seed {s} ({why})")
        print(table(result, group, args.test))
        exits = {
            m: sorted({summaries[(sl, m, s)]["exit_reason"] for sl in group for s in seeds})
            for m in args.modes
        }
        print("exit reasons: " + "; ".join(f"{m}: {', '.join(e)}" for m, e in exits.items()))
        report[label] = {
            "result": result,
            "runs": runs,
            "seeds": [list(k) for k in keys],
            "dropped": [[sl, s, ends] for (sl, s), ends in dropped.items()],
            "exit_reasons": exits,
        }
    (out / "compare.json").write_text(json.dumps(jsonable(report), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
