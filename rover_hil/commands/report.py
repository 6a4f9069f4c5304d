"""`rover-hil report RUN_DIR [--compare RUN_DIR ...] [--out DIR]`: plots and tables of runs.

The table of each run is `drive`'s own (the paper's Table 6 form), computed from the
telemetry: the ground truth (/truth/slips) where the simulator logged it, the estimate
(/path/errors) always; for a finished run it equals the table `drive` printed. Then one
table of further figures with a column per run.

PNG plots (matplotlib, Agg), every one overlaying every run given (a colour per run; solid
the ground truth or the feedback, dashed the estimate or the target): trajectory against the
path (the paper's Figs. 20-21), lateral and heading errors over time, slip ratio and slip
angle per wheel, steering and wheel-rate targets against feedback with the limits, and loop
timing (lateness only for runs on the wall clock: on simulated time it is 0 by definition).
Field names come from rover_hil.telemetry.topics, the module the bridge writes them with.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rover_hil.commands.drive import format_table
from rover_hil.errors import UsageError
from rover_hil.runtime.scoring import error_figures
from rover_hil.telemetry import topics as tp

if TYPE_CHECKING:  # the reader (and the `mcap` package's) only when a report runs
    from rover_hil.telemetry.reader import RunData, TopicData

WHEELS = ("1 FL", "2 RL", "3 RR", "4 FR")
PLOTS = ("trajectory.png", "errors.png", "slips.png", "wheels.png", "timing.png")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help="plots and summary table of one run, several compared, or a sweep",
        description="Tables and PNG plots of a run directory written by `rover-hil drive`: "
        "the error table drive printed (Table 6 form, from the telemetry: ground truth where "
        "the simulator logged it), further figures, and trajectory, errors, slips, wheels and "
        "timing plots. With --compare every table gets a column and every plot a colour per "
        "run. Also reads runs cut short (SIGKILL) and recovered ones, and says so. Of a sweep "
        "directory (rover-hil sweep): box plots of its figures against each axis, one box per "
        "mode, and its aggregate table.",
        epilog="Exit codes: 0 written; 2 a missing or unreadable run directory, or an --out "
        "that cannot be written.",
    )
    p.add_argument(
        "run_dir",
        type=Path,
        metavar="RUN_DIR",
        help="run directory to report on, or a sweep directory",
    )
    p.add_argument(
        "--compare",
        type=Path,
        nargs="+",
        action="extend",
        default=[],
        metavar="RUN_DIR",
        help="further runs to overlay and tabulate beside RUN_DIR (default: none)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder for the PNGs and summary.txt (default: RUN_DIR/report)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rover_hil.sweep import plots as sweep_plots
    from rover_hil.telemetry.reader import read_run

    if sweep_plots.is_sweep_dir(args.run_dir):
        return _sweep_report(args)
    dirs = [args.run_dir, *args.compare]
    runs = [read_run(d) for d in dirs]  # RunDirError (a UsageError): one line, exit 2
    labels = _labels(dirs)
    out = args.out if args.out is not None else args.run_dir / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {out}: cannot create ({e.strerror})") from None
    for label, r in zip(labels, runs, strict=True):
        for note in r.notes:
            print(f"note: {label}: {note}")

    blocks = []
    for label, r in zip(labels, runs, strict=True):
        head = f"{label}:" if len(runs) > 1 else ""
        blocks.append("\n".join(x for x in (head, table6(r)) if x))
    table = format_table_rows(labels, [metrics(r) for r in runs])
    text = "\n\n".join([*blocks, table])
    print(text)
    try:
        (out / "summary.txt").write_text(text + "\n")
        written, skipped = make_plots(runs, labels, out)
    except OSError as e:
        raise UsageError(f"--out {out}: cannot write ({e.strerror})") from None
    for name in written:
        print(f"wrote {out / name}")
    for name, why in skipped:
        print(f"skipped {name}: {why}")
    return 0


def _sweep_report(args: argparse.Namespace) -> int:
    """A sweep directory: box plots of its figures per axis, and its aggregate table."""
    from rover_hil.sweep import plots as sweep_plots

    if args.compare:
        raise UsageError(f"{args.run_dir}: a sweep directory is reported alone (no --compare)")
    out = args.out if args.out is not None else args.run_dir / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {out}: cannot create ({e.strerror})") from None
    agg = args.run_dir / "aggregate.csv"
    if agg.is_file():
        print(agg.read_text().rstrip())
    written = sweep_plots.make_plots(args.run_dir, out)
    for name in written:
        print(f"wrote {out / name}")
    if not written:
        print(f"skipped plots: no successful run in {args.run_dir / 'results.csv'}")
    return 0


def _labels(dirs: list[Path]) -> list[str]:
    names = [d.resolve().name or str(d) for d in dirs]
    return [n if names.count(n) == 1 else f"{n}#{i + 1}" for i, n in enumerate(names)]


# --------------------------------------------------------------------------- what a run was
def describe(r: RunData) -> dict[str, Any]:
    """mode, path, slope, clock of a run: from summary.json, else config.yaml and the
    telemetry (a killed run has no summary)."""
    s = r.summary or {}
    cfg = r.config or {}
    ctl = r.topic(tp.CONTROLLER)
    mode = s.get("mode") or (ctl.strings("mode")[0] if ctl is not None else None)
    slope = s.get("slope_deg")
    if slope is None and "slope_deg" not in s:
        slope = ((cfg.get("sim") or {}).get("plant") or {}).get("slope_deg")
    clock = s.get("clock") or (r.clock or {}).get("clock")
    return {"mode": mode or "?", "path": s.get("path") or "?", "slope_deg": slope, "clock": clock}


def _slope_text(slope: Any) -> str:
    return f"{slope:g} deg" if isinstance(slope, int | float) else "slope ?"


def _series(td: TopicData | None, lat: str, head: str) -> list[tuple[float, float, float]]:
    if td is None:
        return []
    return list(zip(td.t_s.tolist(), td.array(lat).tolist(), td.array(head).tolist(), strict=True))


def figures(r: RunData) -> dict[str, Any]:
    """The figures `drive` puts in summary.json, computed from the telemetry."""
    truth = _series(r.topic(tp.GROUND_TRUTH), "lateral_error_m", "heading_error_rad")
    est = _series(r.topic(tp.PATH_ERRORS), "lateral_error_m", "heading_error_rad")
    d = describe(r)
    s = r.summary or {}
    ends = [float(t.t_s[-1]) for t in r.topics.values() if len(t)]
    length = s.get("path_length_m")
    if length is None:
        pts = r.topic(tp.PATH)
        xy = tp.path_points(pts.messages[-1]) if pts is not None else None
        length = float(np.sum(np.hypot(*np.diff(np.asarray(xy), axis=0).T))) if xy else math.nan
    out = {
        "mode": d["mode"],
        "path": d["path"],
        "path_length_m": length,
        "slope_deg": d["slope_deg"],
        "duration_s": s.get("duration_s", max(ends) if ends else math.nan),
        "exit_reason": s.get("exit_reason", "unknown (no summary.json)"),
        "ground_truth": bool(truth),
        **error_figures(truth if truth else est),
        "estimated": error_figures(est),
    }
    # The simulator's profile and its motion-capture figures (scored by the bridge from the
    # truth tap's samples) come from summary.json, as drive printed them.
    for key in ("sim_profile", "motion_capture"):
        if s.get(key):
            out[key] = s[key]
    return out


def table6(r: RunData) -> str:
    """drive's table of this run, from its telemetry."""
    f = figures(r)
    if f["slope_deg"] is None:  # a run on a real bus: no simulated slope
        f["slope_deg"] = math.nan
    return format_table(f)


# --------------------------------------------------------------------------- metrics
def _rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a**2))) if a.size else math.nan


def _maxabs(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.max(np.abs(a))) if a.size else math.nan


def _last(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a[-1]) if a.size else math.nan


def _xy_yaw(t: TopicData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = t.array("pose.position.x")
    y = t.array("pose.position.y")
    qz, qw = t.array("pose.orientation.z"), t.array("pose.orientation.w")
    return x, y, 2 * np.arctan2(qz, qw)


def _errors(r: RunData) -> tuple[str, TopicData] | None:
    """(source, topic) of the errors: the ground truth where logged, else the estimate."""
    gt = r.topic(tp.GROUND_TRUTH)
    if gt is not None:
        return "ground truth", gt
    pe = r.topic(tp.PATH_ERRORS)
    return ("estimate", pe) if pe is not None else None


def metrics(r: RunData) -> dict[str, float | str]:
    """Figures of one run for the comparison table (NaN where the run lacks the data)."""
    m: dict[str, float | str] = {}
    d = describe(r)
    m["mode"] = d["mode"]
    m["slope [deg]"] = d["slope_deg"] if d["slope_deg"] is not None else math.nan
    m["clock"] = d["clock"] or "?"
    ends = [float(t.t_s[-1]) for t in r.topics.values() if len(t)]
    m["duration [s]"] = max(ends) if ends else math.nan
    err = _errors(r)
    if err is not None:
        src, td = err
        lat, head = td.array("lateral_error_m"), td.array("heading_error_rad")
        m["errors from"] = src
        m["lateral error final [mm]"] = _last(lat) * 1e3
        m["lateral error RMS [mm]"] = _rms(lat) * 1e3
        m["lateral error max [mm]"] = _maxabs(lat) * 1e3
        m["heading error RMS [deg]"] = math.degrees(_rms(head))
        m["heading error max [deg]"] = math.degrees(_maxabs(head))
    gt, est = r.topic(tp.GROUND_TRUTH_POSE), r.topic(tp.POSE)
    if gt is not None:
        x, y, _ = _xy_yaw(gt)
        m["distance travelled [m]"] = float(np.nansum(np.hypot(np.diff(x), np.diff(y))))
    if gt is not None and est is not None:
        gx, gy, _ = _xy_yaw(gt)
        ex, ey, _ = _xy_yaw(est)
        # estimate at the truth's times (both topics come from the same 50 Hz loop)
        exi, eyi = np.interp(gt.t_s, est.t_s, ex), np.interp(gt.t_s, est.t_s, ey)
        m["estimate error final [mm]"] = _last(np.hypot(exi - gx, eyi - gy)) * 1e3
    sl = r.topic(tp.SLIPS)
    if sl is not None:
        m["slip ratio mean"] = float(np.nanmean(sl.array("slip_ratio")))
        m["slip angle |mean| [deg]"] = math.degrees(
            float(np.nanmean(np.abs(sl.array("slip_angle_rad"))))
        )
    cl = (r.summary or {}).get("clamped") or {}
    for limit, v in sorted((cl.get("limits") or {}).items()):
        m[f"clamped by {limit} [% of steps]"] = 100 * float(v.get("share") or 0)
    lt = r.topic(tp.LOOP_TIMING)
    if lt is not None and d["clock"] == "wall":
        loops = lt.strings("loop")
        late = lt.array("lateness_ms")
        for name in sorted({str(n) for n in loops}):
            sel = np.array([str(n) == name for n in loops])
            vals = late[sel & np.isfinite(late)]
            if vals.size:
                m[f"{name} lateness p50/p99 [ms]"] = (
                    f"{np.percentile(vals, 50):.2f}/{np.percentile(vals, 99):.2f}"
                )
    for key, value in _flat(r.summary or {}).items():
        if isinstance(value, str) and len(value) > 40:
            continue  # sentences (exit detail, the clock rule): in summary.json
        if isinstance(value, bool | int | float | str) or value is None:
            m[f"summary.{key}"] = value if value is not None else math.nan
    return m


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        elif not isinstance(v, list):
            out[key] = v
    return out


def _cell(v: Any) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.4g}"
    return str(v)


def format_table_rows(labels: list[str], rows: list[dict[str, Any]]) -> str:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    table = [["", *labels]] + [[k, *(_cell(r.get(k, math.nan)) for r in rows)] for k in keys]
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    lines = [
        "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True)))
        for row in table
    ]  # fmt: skip
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots
def _path_points(r: RunData) -> np.ndarray | None:
    p = r.topic(tp.PATH)
    if p is None:
        return None
    pts = tp.path_points(p.messages[-1])
    return np.array(pts, dtype=float) if pts else None


def _limits(r: RunData) -> dict[str, float]:
    lim = ((r.config or {}).get("rover") or {}).get("limits") or {}
    return {k: float(v) for k, v in lim.items() if isinstance(v, int | float)}


def make_plots(
    runs: list[RunData], labels: list[str], out: Path
) -> tuple[list[str], list[tuple[str, str]]]:
    """Write every plot the data allows; return (written names, [(skipped name, why)])."""
    from rover_hil.plotting import pyplot

    plt = pyplot()

    written: list[str] = []
    skipped: list[tuple[str, str]] = []
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colors = [palette[i % len(palette)] for i in range(len(runs))]
    desc = [describe(r) for r in runs]
    names = [
        f"{lab} ({d['mode']}, {_slope_text(d['slope_deg'])})"
        for lab, d in zip(labels, desc, strict=True)
    ]
    one = len(runs) == 1
    what = names[0] if one else f"{len(runs)} runs"

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)

    _trajectory(plt, runs, names, colors, what, save, skipped)
    _errors_plot(plt, runs, names, colors, what, save, skipped)
    _slips(plt, runs, names, colors, what, save, skipped)
    _wheels(plt, runs, names, colors, what, save, skipped)
    _timing(plt, runs, names, colors, desc, save, skipped)
    return written, skipped


def _each(runs, names, colors, kinds):
    """(topic data, run name, colour, line style, what) of every run for every (topic,
    style, what) in `kinds` that the run logged: every plot draws every run this way."""
    for r, name, c in zip(runs, names, colors, strict=True):
        for topic, style, what in kinds:
            td = r.topic(topic)
            if td is not None:
                yield td, name, c, style, what


def _trajectory(plt, runs, names, colors, what, save, skipped) -> None:
    if not any(r.topic(tp.GROUND_TRUTH_POSE) or r.topic(tp.POSE) for r in runs):
        skipped.append(("trajectory.png", "no /rover/ground_truth or /rover/pose"))
        return
    fig, ax = plt.subplots(figsize=(9, 5.5))
    drawn: list[np.ndarray] = []
    for r in runs:  # every distinct path once
        path = _path_points(r)
        if path is not None and not any(
            p.shape == path.shape and np.allclose(p, path) for p in drawn
        ):
            ax.plot(path[:, 0], path[:, 1], color="k", lw=2.5, alpha=0.3,
                    label="path" if not drawn else None)  # fmt: skip
            drawn.append(path)
    kinds = ((tp.GROUND_TRUTH_POSE, "-", "truth"), (tp.POSE, "--", "estimate"))
    for t, name, c, style, src in _each(runs, names, colors, kinds):
        x, y, _ = _xy_yaw(t)
        ax.plot(x, y, style, color=c, lw=1.4, label=f"{name} {src}")
        ax.plot(x[:1], y[:1], "o", color=c, ms=5)
        ax.plot(x[-1:], y[-1:], "s" if src == "truth" else "D", color=c, ms=6,
                mfc="none" if src == "estimate" else c)  # fmt: skip
    ax.plot([], [], "ko", ms=5, label="start")
    ax.plot([], [], "ks", ms=6, label="end (truth)")
    ax.plot([], [], "kD", ms=6, mfc="none", label="end (estimate)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x, along the level direction [m]")
    ax.set_ylabel("y, up the slope [m]")
    ax.set_title(f"Trajectory on the slope: {what}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "trajectory.png")


def _errors_plot(plt, runs, names, colors, what, save, skipped) -> None:
    if not any(r.topic(tp.PATH_ERRORS) or r.topic(tp.GROUND_TRUTH) for r in runs):
        skipped.append(("errors.png", "no /path/errors or /truth/slips"))
        return
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    kinds = ((tp.GROUND_TRUTH, "-", "truth"), (tp.PATH_ERRORS, "--", "estimate"))
    for td, name, c, style, src in _each(runs, names, colors, kinds):
        lat, head = td.array("lateral_error_m"), td.array("heading_error_rad")
        a1.plot(td.t_s, lat * 1e3, style, color=c, lw=1.2, label=f"{name} {src}")
        a2.plot(td.t_s, np.degrees(head), style, color=c, lw=1.2)
    for a in (a1, a2):
        a.axhline(0, color="k", lw=0.6)
        a.grid(alpha=0.3)
    a1.set_ylabel("lateral (distance) error [mm]")
    a2.set_ylabel("heading (orientation) error [deg]")
    a2.set_xlabel("run time [s]")
    a1.set_title(f"Errors against the path (solid: ground truth, dashed: estimate): {what}")
    a1.legend(fontsize=8)
    save(fig, "errors.png")


def _wheel_grid(plt, title: str) -> tuple[Any, Any]:
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.5), sharex=True)
    for w in range(4):
        axes[0, w].set_title(f"wheel {WHEELS[w]}", fontsize=10)
        axes[1, w].set_xlabel("run time [s]")
        for a in axes[:, w]:
            a.grid(alpha=0.3)
    fig.suptitle(title)
    return fig, axes


def _per_wheel(axes, td, keys, scales, style: dict, label: str) -> None:
    """Fields keys[0] (top row) and keys[1] (bottom row) of one topic, a panel per wheel."""
    for row, (key, scale) in enumerate(zip(keys, scales, strict=True)):
        a = td.array(key)
        if a.ndim != 2 or a.shape[1] != 4:
            continue
        for w in range(4):
            axes[row, w].plot(td.t_s, a[:, w] * scale, label=label if w == 0 else None, **style)


def _slips(plt, runs, names, colors, what, save, skipped) -> None:
    if not any(r.topic(tp.SLIPS) or r.topic(tp.GROUND_TRUTH) for r in runs):
        skipped.append(("slips.png", "no /slips"))
        return
    fig, axes = _wheel_grid(plt, f"Slips (solid: estimate, dotted: simulator truth): {what}")
    kinds = ((tp.SLIPS, "-", "estimate"), (tp.GROUND_TRUTH, ":", "truth"))
    for td, name, c, style, src in _each(runs, names, colors, kinds):
        _per_wheel(axes, td, ("slip_ratio", "slip_angle_rad"), (1.0, 180 / np.pi),
                   dict(color=c, lw=1.1, ls=style), f"{name} {src}")  # fmt: skip
    axes[0, 0].set_ylabel("slip ratio s_i [-]")
    axes[1, 0].set_ylabel("slip angle beta_i [deg]")
    axes[0, 0].legend(fontsize=7)
    save(fig, "slips.png")


def _wheels(plt, runs, names, colors, what, save, skipped) -> None:
    if not any(r.topic(tp.WHEEL_TARGETS) or r.topic(tp.WHEEL_FEEDBACK) for r in runs):
        skipped.append(("wheels.png", "no /wheels/targets or /wheels/feedback"))
        return
    fig, axes = _wheel_grid(
        plt, f"Drive targets (dashed) and feedback (solid), limits (grey): {what}"
    )
    kinds = ((tp.WHEEL_TARGETS, "--", "target"), (tp.WHEEL_FEEDBACK, "-", "feedback"))
    for td, name, c, style, src in _each(runs, names, colors, kinds):
        # targets are held until the next control step: draw them as steps
        ds = "steps-post" if src == "target" else "default"
        _per_wheel(axes, td, ("steering_rad", "wheel_rate_rad_s"), (180 / np.pi, 1.0),
                   dict(color=c, lw=1.1, ls=style, drawstyle=ds), f"{name} {src}")  # fmt: skip
    limits_drawn: set[tuple[int, float]] = set()
    for r in runs:
        lim = _limits(r)
        for row, key, text in ((0, "steering_max_deg", "steering limit"),
                               (1, "wheel_rate_max_rad_s", "wheel rate limit")):  # fmt: skip
            v = lim.get(key)
            if v is None or (row, v) in limits_drawn:
                continue
            limits_drawn.add((row, v))
            for w in range(4):
                for sign in (1, -1):
                    axes[row, w].axhline(sign * v, color="0.45", lw=1.0, ls="-.",
                                         label=f"{text} ±{v:g}" if w == 0 and sign > 0 else None)  # fmt: skip
    axes[0, 0].set_ylabel("steering angle [deg]")
    axes[1, 0].set_ylabel("wheel rate [rad/s]")
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    save(fig, "wheels.png")


def _timing(plt, runs, names, colors, desc, save, skipped) -> None:
    have = [r.topic(tp.LOOP_TIMING) for r in runs]
    if not any(t is not None for t in have):
        skipped.append(("timing.png", "no /loops/timing"))
        return
    realtime = [d["clock"] == "wall" for d in desc]
    panels = [("exec_ms", "execution time per iteration")]
    if any(realtime):  # lateness is 0 by definition on simulated time
        panels.insert(0, ("lateness_ms", "lateness (wake - deadline), wall-clock runs"))
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.5), squeeze=False)
    for (key, title), ax in zip(panels, axes[0], strict=True):
        for lt, name, c, rt in zip(have, names, colors, realtime, strict=True):
            if lt is None or (key == "lateness_ms" and not rt):
                continue
            loops = [str(n) for n in lt.strings("loop")]
            vals = lt.array(key)
            for loop, hatch in (("sensor", None), ("control", "//")):
                v = vals[[n == loop for n in loops]]
                v = v[np.isfinite(v)]
                if v.size:
                    ax.hist(v, bins=50, alpha=0.5, color=c, hatch=hatch,
                            label=f"{name} {loop} (n={v.size}, p99 {np.percentile(v, 99):.2f})")  # fmt: skip
        ax.set_yscale("log")
        ax.set_xlabel(f"{key.removesuffix('_ms')} [ms]")
        ax.set_ylabel("iterations")
        ax.set_title(title)
        ax.legend(fontsize=7)
    if not any(realtime):
        fig.suptitle("Loop timing (simulated time: no lateness to show)", fontsize=10)
    save(fig, "timing.png")
