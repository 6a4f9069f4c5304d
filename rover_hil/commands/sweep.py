"""`rover-hil sweep GRID.yaml`: an experiment matrix of seeded drives, on a local pool of
processes or a Dask cluster, with the results per run and aggregated per condition.

Every case is validated as `drive` would validate it before any run starts (a bad grid is
one line and exit 2); each case then runs as its own `rover-hil drive` process with a time
limit, so one run that fails, hangs or ends in a safety stop is recorded with its reason
and the sweep goes on. docs/sweep.md has the grid format and the output files.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import shutil
import signal
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import orjson

from rover_hil.errors import ConfigError, UsageError
from rover_hil.yaml_files import read_yaml

if TYPE_CHECKING:
    from rover_hil.sweep import grid as grid_mod
    from rover_hil.sweep import results as res
    from rover_hil.sweep import runner

# The sweep's own modules (grid, results, runner and what they import) are imported by the
# functions that use them: `rover-hil` registers every command in every process, and a
# drive's start-up should not pay for them (docs/PERFORMANCE.md, round 4, start-up).

GRID_COPY = "grid.yaml"
RESULTS = "results.csv"
AGGREGATE = "aggregate.csv"
COMPARISONS = "comparisons.csv"
SWEEP_JSON = "sweep.json"
RUNS = "runs"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "sweep",
        help="an experiment matrix of seeded drives (local pool or Dask cluster)",
        description="Run every case of a grid (axes x fixed settings) as one `drive` on the "
        "built-in simulator, each in its own run directory under the sweep directory; write "
        "results.csv (one row per run), aggregate.csv (mean, sd, min, max, n per condition) "
        "and comparisons.csv (modes paired on the same seeds: paired t and Wilcoxon p), and "
        "print the tables, beside the paper's figures where the grid gives them. "
        "Grid format: docs/sweep.md; the paper's matrix: config/sweeps/paper.yaml.",
        epilog="Exit codes: 0 every run succeeded, 1 at least one run failed, timed out or "
        "ended in a safety stop (recorded in results.csv), 2 a bad grid or option, 130 "
        "interrupted (--resume continues).",
    )
    p.add_argument("grid", type=Path, metavar="GRID.yaml", help="the sweep's grid file")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="runs at once (default: the cores this process may use)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask distributed cluster: tcp://HOST:PORT of its scheduler, or 'local' "
        "for a LocalCluster on 127.0.0.1 (needs pip install 'rover-hil[cluster]')",
    )
    p.add_argument(
        "--shared-out",
        type=Path,
        default=None,
        metavar="PATH",
        help="with --scheduler: workers write run directories here (a path every worker and "
        "this machine share) instead of sending them back",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="sweep directory (default sweeps/<UTC>-<grid name>/); must not exist unless --resume",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the sweep in --out: runs whose summary matches their case are kept",
    )
    p.add_argument("--json", action="store_true", help="print sweep.json on stdout, no progress")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------- validation
def load_grid(path: Path) -> grid_mod.Grid:
    from rover_hil.sweep import grid as grid_mod

    try:
        data = read_yaml(path)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    try:
        return grid_mod.parse_grid(data, str(path))
    except grid_mod.GridError as e:
        raise UsageError(str(e)) from None


def _drive_args(argv: list[str], config_dir: Path | None) -> argparse.Namespace:
    """The case's arguments parsed by the real `drive` parser (argparse's complaint, which
    it would print, becomes the error's text)."""
    from rover_hil.cli import build_parser

    head = ["--config", str(config_dir)] if config_dir else []
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = build_parser().parse_args([*head, "drive", *argv])
    except SystemExit:
        text = err.getvalue().strip().splitlines()
        raise UsageError(text[-1].split("error: ", 1)[-1] if text else "bad arguments") from None
    args.overrides = [*args.overrides, *getattr(args, "sub_overrides", [])]
    return args


def check_case(case: grid_mod.Case, config_dir: Path | None) -> None:
    """Validate one case as `drive` validates its arguments and configuration before the
    rover moves (drive.prepare), without driving; UsageError/ConfigError with drive's line."""
    from rover_hil.commands import drive

    drive.prepare(_drive_args(case.argv(), config_dir))


def _error(case: grid_mod.Case, config_dir: Path | None, cache: dict) -> str | None:
    from rover_hil.sweep import grid as grid_mod

    # The seed only seeds the simulator (the grid checks it is an integer >= 0): cases that
    # differ in nothing else are validated once.
    key = tuple((k, grid_mod._text(v)) for k, v in case.params.items() if k != "seed")
    if key not in cache:
        try:
            check_case(case, config_dir)
            cache[key] = None
        except (UsageError, ConfigError) as e:
            cache[key] = str(e)
    return cache[key]


def validate(grid: grid_mod.Grid, source: Path, config_dir: Path | None) -> None:
    """Every case checked before any run starts. A bad value is named by its axis: each
    axis value is tried on a base case (every other axis at its first value) before the
    combinations are, so the line says which axis and value drive refuses."""
    from rover_hil.sweep import grid as grid_mod

    cache: dict = {}
    base = grid.cases[0]
    axes = {k: [] for k in grid.axes}
    for c in grid.cases:
        for k in grid.axes:
            if k in c.params and c.params[k] not in axes[k]:
                axes[k].append(c.params[k])

    def variant(key: str, value: object) -> grid_mod.Case:
        return grid_mod.Case({**base.params, key: value}, base.axes)

    def without(key: str) -> grid_mod.Case:
        params = {k: v for k, v in base.params.items() if k != key}
        return grid_mod.Case(params, tuple(a for a in base.axes if a != key))

    base_error = _error(base, config_dir, cache)
    for key, values in axes.items():
        for value in values:
            err = base_error if value == base.params.get(key) else None
            if err is not None:
                # The base fails: it is this value's fault if another value of the axis passes,
                # or the base passes without the axis (its key itself is refused).
                others_pass = any(
                    _error(variant(key, v), config_dir, cache) is None for v in values
                )
                if not others_pass and _error(without(key), config_dir, cache) is not None:
                    continue
            else:
                err = _error(variant(key, value), config_dir, cache)
            if err is not None:
                raise UsageError(f"{source}: axes.{key} = {grid_mod._text(value)}: {err}")
    if base_error is not None:
        raise UsageError(f"{source}: fixed: {base_error}")
    for case in grid.cases:
        err = _error(case, config_dir, cache)
        if err is not None:
            raise UsageError(f"{source}: case {case.name}: {err}")


# --------------------------------------------------------------------------- the sweep
class Progress:
    """Runs done / total, failures and ETA on stderr: one updating line on a terminal,
    a line per run otherwise."""

    def __init__(self, total: int, workers: int, stream: Any = sys.stderr) -> None:
        self.total, self.workers, self.stream = total, workers, stream
        self.tty = stream.isatty()
        self.done = self.failed = 0
        self.t0 = time.monotonic()

    def __call__(self, o: runner.Outcome) -> None:
        self.done += 1
        self.failed += o.status != "ok"
        elapsed = time.monotonic() - self.t0
        left = self.total - self.done
        eta = elapsed / self.done * left if self.done else math.nan
        bar_w = 24
        filled = int(bar_w * self.done / max(self.total, 1))
        line = (
            f"sweep [{'#' * filled}{'.' * (bar_w - filled)}] {self.done}/{self.total} runs, "
            f"{self.failed} failed, ETA {_duration(eta)}"
        )
        if self.tty:
            self.stream.write("\r" + line + "\x1b[K")
        else:
            self.stream.write(f"{line}  ({o.name}: {o.status}, {o.wall_s:.1f} s)\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.done:
            self.stream.write("\n")


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "-"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _out_dir(args: argparse.Namespace) -> Path:
    if args.out is not None:
        out = args.out
        if args.resume:
            if not (out / GRID_COPY).is_file():
                raise UsageError(f"--resume: {out} is not a sweep directory (no {GRID_COPY})")
            return out
        if out.exists():
            raise UsageError(f"--out {out}: already exists (use --resume to continue that sweep)")
        return out
    if args.resume:
        raise UsageError("--resume needs --out DIR (the sweep to continue)")
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    base = Path("sweeps") / f"{stamp}-{args.grid.stem}"
    out, i = base, 1
    while out.exists():
        i += 1
        out = base.with_name(f"{base.name}-{i}")
    return out


def _workers(args: argparse.Namespace) -> int:
    if args.workers is not None:
        if args.workers < 1:
            raise UsageError(f"--workers {args.workers}: must be >= 1")
        return args.workers
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _executor(args: argparse.Namespace, workers: int) -> runner.LocalPool | runner.DaskPool:
    from rover_hil.sweep import runner

    if args.scheduler is None:
        if args.shared_out is not None:
            raise UsageError("--shared-out works with --scheduler only")
        return runner.LocalPool(workers)
    from rover_hil import early_signals

    try:
        with early_signals.held():  # Dask brings C extensions (msgpack, psutil)
            import dask.distributed  # noqa: F401
    except ImportError:
        raise UsageError(
            "--scheduler needs Dask: pip install 'rover-hil[cluster]' (dask[distributed])"
        ) from None
    scheduler = args.scheduler
    if scheduler != "local" and "://" not in scheduler:
        raise UsageError(f"--scheduler {scheduler}: expected tcp://HOST:PORT or local")
    shared = str(args.shared_out.resolve()) if args.shared_out is not None else None
    try:
        return runner.DaskPool(scheduler, workers, shared)
    except (OSError, TimeoutError) as e:
        raise UsageError(f"--scheduler {scheduler}: cannot connect ({e})") from None


def run(args: argparse.Namespace) -> int:
    from rover_hil.sweep import results as res
    from rover_hil.sweep import runner

    grid = load_grid(args.grid)
    config_dir = args.config.resolve() if args.config is not None else None
    validate(grid, args.grid, config_dir)
    workers = _workers(args)
    out = _out_dir(args)
    if args.resume:
        if (out / GRID_COPY).read_bytes() != args.grid.read_bytes():
            raise UsageError(f"--resume: {args.grid} is not the grid {out} was started with")
    else:
        out.mkdir(parents=True)
        shutil.copyfile(args.grid, out / GRID_COPY)
    executor = _executor(args, workers)
    settings = runner.RunSettings(
        grid.time_limit_s, grid.telemetry, str(config_dir) if config_dir else None
    )
    runs_dir = out / RUNS
    if args.shared_out is not None:
        runs_dir = args.shared_out.resolve()
    by_name = {c.name: c for c in grid.cases}
    outcomes: dict[str, runner.Outcome] = {}
    jobs = []
    for case in grid.cases:
        kept = runner.finished(runs_dir / case.name, case.params) if args.resume else None
        if kept is not None:
            outcomes[case.name] = kept
        else:
            jobs.append((case.name, case.argv(), runs_dir / case.name))
    progress = None if args.json else Progress(len(jobs), workers)
    if progress is not None and outcomes:
        print(f"sweep: resuming, {len(outcomes)} of {len(grid.cases)} runs kept", file=sys.stderr)

    def rows() -> list[dict]:
        return [
            res.result_row(by_name[n].params, outcomes[n], grid.axes)
            for n in by_name
            if n in outcomes
        ]

    interrupted: list[str] = []

    def on_signal(signum: int, _frame: Any) -> None:
        interrupted.append(signal.Signals(signum).name)
        executor.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    try:
        for o in executor.run(jobs, settings):
            if o.status == "interrupted":
                continue  # not a result: --resume runs it again
            outcomes[o.name] = o
            runner.write_case_file(runs_dir / o.name, by_name[o.name].params, o)
            _write(out / RESULTS, res.to_csv(rows()))
            if progress is not None:
                progress(o)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        executor.close()
        if progress is not None:
            progress.close()
    wall = time.monotonic() - t0
    table = rows()
    _write(out / RESULTS, res.to_csv(table))
    aggs = res.aggregate(table, grid.axes)
    comps = res.compare_modes(table, grid.axes)
    refs = res.reference_rows(grid.reference, aggs)
    _write(out / AGGREGATE, res.to_csv([_agg_row(a) for a in aggs]))
    _write(out / COMPARISONS, res.to_csv([_comp_row(c) for c in comps]))
    failed = {n: o for n, o in outcomes.items() if o.status != "ok"}
    missing = [n for n in by_name if n not in outcomes]
    doc = {
        "grid": str(args.grid),
        "description": grid.description,
        "sweep_dir": str(out),
        "runs_dir": str(runs_dir),
        "cases": len(grid.cases),
        "done": len(outcomes),
        "failed": {n: {"status": o.status, "detail": o.detail} for n, o in failed.items()},
        "not_run": missing,
        "interrupted": bool(interrupted),
        "workers": workers,
        "scheduler": args.scheduler or "local-pool",
        "wall_s": round(wall, 3),  # of this invocation: a resumed sweep ran only the rest
        "runs_this_invocation": len(jobs),
        "aggregate": [_agg_row(a) for a in aggs],
        "comparisons": [_comp_row(c) for c in comps],
        "reference": [_ref_row(r) for r in refs],
    }
    # orjson writes NaN (an undefined sd or p) as null.
    text = orjson.dumps(doc, option=orjson.OPT_INDENT_2).decode()
    _write(out / SWEEP_JSON, text + "\n")
    if args.json:
        print(text)
    else:
        # The exact figures, and those the grid's reference scores (e.g. the paper's, as its
        # motion capture measured them) so that the comparisons printed are the ones it judges.
        # The four figures of the paper's tables are always printed (all are in the CSVs).
        shown = (
            *res.FIGURE_SUFFIXES,
            *(f for r in grid.reference for f in (r.get("figures") or {})),
        )
        print(res.format_tables(aggs, comps, refs, figures=tuple(dict.fromkeys(shown))))
        for n, o in failed.items():
            print(f"run {n}: {o.status}: {o.detail}")
        print(
            f"sweep directory: {out} ({len(outcomes)}/{len(grid.cases)} runs, {len(failed)} failed)"
        )
    if interrupted:
        print(
            f"rover-hil: sweep interrupted ({interrupted[0]}): {len(missing)} runs not done; "
            f"rover-hil sweep {args.grid} --out {out} --resume continues",
            file=sys.stderr,
        )
        return 130
    return 1 if failed else 0


def _cond(cond: tuple) -> dict[str, Any]:
    return {f"axis.{k}": v for k, v in cond}


def _agg_row(a: res.Aggregate) -> dict[str, Any]:
    s = a.summary
    return {
        **_cond(a.condition),
        "figure": a.figure,
        "n": s.n,
        "mean": s.mean,
        "sd": s.sd,
        "min": s.min,
        "max": s.max,
        "runs": a.runs,
        "failed": a.failed,
    }


def _comp_row(c: res.Comparison) -> dict[str, Any]:
    return {
        **_cond(c.condition),
        "figure": c.figure,
        "a": c.a,
        "b": c.b,
        "n": c.t.n,
        "mean_diff": c.t.mean_difference,
        "t": c.t.statistic,
        "p_t": c.t.p,
        "wilcoxon_w": c.w.statistic,
        "p_wilcoxon": c.w.p,
        "verdict": c.verdict,
    }


def _ref_row(r: dict[str, Any]) -> dict[str, Any]:
    s = r["ours"]
    return {
        "source": r["source"],
        **_cond(r["condition"]),
        "figure": r["figure"],
        "paper": r["paper"],
        "mean": s.mean,
        "sd": s.sd,
        "n": s.n,
    }
