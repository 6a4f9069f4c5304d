"""`rover-hil drive`: the main job. Runs the paper's controls along a reference path against
the built-in simulator (default, simulated clock) or a real bus, and reports the paper's
error figures (Table 6 form) from ground truth when the simulator provides it and from the
estimate always."""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rover_hil import config as config_mod
from rover_hil import early_signals, logs
from rover_hil.commands import live_args, slope_override
from rover_hil.control.controllers import MODES
from rover_hil.control.paths import ReferencePath, load_waypoints, make_path
from rover_hil.errors import SafetyStop, UsageError
from rover_hil.faults import check_faults, help_text, parse_faults
from rover_hil.runtime.outcome import exit_code, why_line
from rover_hil.sim_sections import SLOPE_LIMIT_DEG

log = logging.getLogger(__name__)


PATHS = ("straight", "arc", "waypoints")
DEFAULT_LENGTH_M = 1.0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "drive",
        help="drive a reference path (built-in simulator by default)",
        description="Drive the rover along a reference path with the paper's controls and "
        "report orientation and distance errors (rms and final, Table 6 form). On the "
        "built-in simulator (--bus sim, the default) the run is on simulated time and the "
        "figures come from the ground truth; every run writes a run directory (--out).",
        epilog=help_text()
        + "\n\nExit codes: 0 the run ended as asked (path end, --duration); 1 a safety stop, "
        "a failed safe stop, an unreachable feed-forward plan or a drive error (docs/safety.md "
        "lists every exit reason with its console line); 2 a usage or configuration error; "
        "130/143 interrupted before the run began.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--path",
        choices=PATHS,
        default="straight",
        help="reference path from the origin along +x, the slope's level line (default: "
        "straight): straight (of --length), arc (of --radius, --length of arc) or waypoints "
        "(--waypoints)",
    )
    p.add_argument(
        "--radius",
        type=float,
        default=None,
        metavar="M",
        help="arc radius [m], > 0 turns left (uphill), < 0 right; --path arc only",
    )
    p.add_argument(
        "--waypoints",
        type=Path,
        default=None,
        metavar="FILE",
        help="polyline, CSV (x_m,y_m per line) or YAML (list of [x, y]); --path waypoints only",
    )
    p.add_argument(
        "--mode",
        choices=MODES,
        default="feedback",
        help="controller: feedback (the paper's sensor-based law, eqs 15-26), feedforward "
        "(its terramechanics-based steering, section 3.3), merged (both: docs/control.md), "
        "none (steering 0, fixed wheel rates: the paper's baseline) (default: feedback)",
    )
    p.add_argument(
        "--slope",
        type=float,
        default=None,
        metavar="DEG",
        help=f"slope of the simulated terrain, {-SLOPE_LIMIT_DEG:g}..{SLOPE_LIMIT_DEG:g} "
        "(default: config sim.plant.slope_deg, 10); the built-in simulator only",
    )
    p.add_argument(
        "--length",
        type=float,
        default=None,
        metavar="M",
        help=f"path length [m] of a straight path or an arc (default {DEFAULT_LENGTH_M:g})",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="M/S",
        help="desired speed vd (default: config control.reference.speed_m_s, 0.02, the paper's)",
    )
    p.add_argument(
        "--soil",
        default=None,
        metavar="NAME|PATH",
        help="soil the controller believes: a name in config/soil/ or a YAML file (default: "
        "config control.model.soil, toyoura)",
    )
    p.add_argument(
        "--sim-soil",
        default=None,
        metavar="NAME|PATH",
        help="soil of the simulated sand: a name in config/soil/ or a YAML file (default: "
        "config sim.plant.soil, toyoura); the built-in simulator only",
    )
    p.add_argument(
        "--sim-profile",
        choices=["ideal", "field"],
        default=None,
        help="built-in simulator profile: field (default: config sim.profile) or ideal "
        "(the controller's own model, near-perfect sensors; docs/simulator.md)",
    )
    p.add_argument(
        "--bus",
        default="sim",
        metavar="PROFILE",
        help="bus profile in config/bus/: sim (built-in simulator, in-process virtual bus), "
        "vcan (firmware-sim on vcan0), can0 (the rover) (default: sim)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="run on the wall clock (always on a real bus; default on --bus sim: simulated)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after this many run seconds (default: at the end of the path)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="N",
        help="simulator seed: sensor noise (default: config sim.seed, 0)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="run directory, created new (default: runs/<UTC time>-<mode>, -2, -3, ... "
        "when taken); an existing one is refused unless --force",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="with --out: replace the run files of an existing run directory",
    )
    p.add_argument("--json", action="store_true", help="print summary.json (and run_dir) on stdout")
    p.add_argument(
        "--no-camera",
        action="store_true",
        help="run without the camera / visual odometry (the estimate then cannot see sideslip)",
    )
    p.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="FAULT",
        help="inject a fault (built-in simulator), see below; repeatable",
    )
    live_args.add_arguments(p)
    p.set_defaults(func=run)


def _overrides(args: argparse.Namespace) -> list[str]:
    out = list(args.overrides)
    if args.slope is not None:
        out.append(slope_override(args.slope))
    if args.speed is not None:
        if not math.isfinite(args.speed) or args.speed <= 0:
            raise UsageError(f"--speed {args.speed}: must be > 0 m/s")
        out.append(f"control.reference.speed_m_s={args.speed}")
    if args.sim_profile is not None:
        out.append(f"sim.profile={args.sim_profile}")
    if args.seed is not None:
        if args.seed < 0:
            raise UsageError(f"--seed {args.seed}: must be >= 0")
        out.append(f"sim.seed={args.seed}")
    return out


def _check_path_args(args: argparse.Namespace) -> None:
    """Options of one path kind given with another are refused, not ignored."""
    if args.radius is not None and args.path != "arc":
        raise UsageError(f"--radius: only with --path arc (this path is {args.path})")
    if args.waypoints is not None and args.path != "waypoints":
        raise UsageError(f"--waypoints: only with --path waypoints (this path is {args.path})")
    if args.length is not None and args.path == "waypoints":
        raise UsageError("--length: a waypoints path is as long as its waypoints")
    if args.force and args.out is None:
        raise UsageError("--force: only with --out DIR (default run directories are always new)")


def _path(args: argparse.Namespace) -> Any:
    length = args.length if args.length is not None else DEFAULT_LENGTH_M
    if not math.isfinite(length) or length <= 0:
        raise UsageError(f"--length {length}: must be > 0 m")
    if args.path == "arc":
        if args.radius is None:
            raise UsageError("--path arc needs --radius M")
        if not math.isfinite(args.radius) or abs(args.radius) < 0.1:
            raise UsageError(f"--radius {args.radius}: must be at least 0.1 m in magnitude")
        return make_path("arc", length, radius_m=args.radius)
    if args.path == "waypoints":
        if args.waypoints is None:
            raise UsageError("--path waypoints needs --waypoints FILE")
        try:
            text = args.waypoints.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise UsageError(f"--waypoints {args.waypoints}: cannot read ({e})") from None
        fmt = "yaml" if args.waypoints.suffix in (".yaml", ".yml") else "csv"
        try:
            return load_waypoints(text, fmt)
        except ValueError as e:
            raise UsageError(f"{args.waypoints}: {e}") from None
    return make_path("straight", length)


def preflight(args: argparse.Namespace, cfg: Any, faults: list, builtin_sim: bool) -> list[str]:
    """What can be known before the rover moves: nonsense is refused (UsageError, exit 2),
    degraded runs are warned about (the warnings returned, printed before the start)."""
    warnings: list[str] = []
    d = cfg.drives
    nodes = {n: f"drive {i + 1}" for i, n in enumerate(d.drive_node_ids)}
    nodes |= {n: f"steering {i + 1}" for i, n in enumerate(d.steer_node_ids)}
    warnings += check_faults(faults, nodes, args.duration)
    vd = cfg.control.reference.speed_m_s
    limits, wheel = cfg.rover.limits, cfg.rover.wheel
    need = vd / wheel.radius_m
    if need > limits.wheel_rate_max_rad_s:
        raise UsageError(
            f"--speed {vd:g}: needs a wheel rate of {need:.3g} rad/s, above the limit "
            f"{limits.wheel_rate_max_rad_s:g} rad/s (config/rover.yaml limits."
            "wheel_rate_max_rad_s): the rover cannot go that fast"
        )
    if vd > cfg.control.warnings.speed_max_m_s:
        warnings.append(
            f"--speed {vd:g} m/s is above {cfg.control.warnings.speed_max_m_s:g} m/s (config "
            "control.warnings.speed_max_m_s; the paper drove at 0.02 m/s): the soil model and "
            "the gains (Table 5) were not made for it"
        )
    if not builtin_sim:
        ignored = [f for f, v in (("--slope", args.slope), ("--sim-soil", args.sim_soil),
                                  ("--seed", args.seed)) if v is not None]  # fmt: skip
        if ignored:
            warnings.append(
                f"{', '.join(ignored)}: set the built-in simulator, not bus {cfg.bus.name}: "
                "ignored (firmware-sim takes its own --slope and --soil)"
            )
    else:
        warnings += _slope_check(cfg, args.mode)
    if args.no_camera:
        warnings.append(
            "--no-camera: without visual odometry the estimate is dead reckoning from the "
            "wheel encoders and the gyro, blind to sideslip: the rover can drift down the "
            "slope while the estimate (and the feedback acting on it) shows no error"
        )
    return warnings


def _slope_check(cfg: Any, mode: str) -> list[str]:
    """The diagram at the simulated slope, before the rover moves: a slope the rover tips
    over on is refused; one the soils cannot hold in a straight line is warned about."""
    from rover_hil.control.feedforward import holds_straight_line
    from rover_hil.physics.loads import normal_loads

    slope_deg = cfg.sim.plant.slope_deg
    slope = math.radians(slope_deg)
    loads = normal_loads(cfg.rover, slope)
    if np.any(loads <= 0):
        lifted = ", ".join(f"wheel {i + 1} {loads[i]:+.1f} N" for i in np.flatnonzero(loads <= 0))
        raise UsageError(
            f"--slope {slope_deg:g}: the rover tips over on this slope (uphill wheel loads "
            f"{lifted}; `rover-hil diagram --slope {slope_deg:g}`)"
        )
    out = []
    for who, soil in (("the controller's soil", cfg.soil), ("the simulated sand", cfg.sim_soil)):
        # The plan's verdict from its coarse search: the refinement (2/5 of a plan's time,
        # twice per drive) only places steering angles (docs/PERFORMANCE.md, round 4).
        reachable, messages = holds_straight_line(cfg.rover, soil, slope)
        if not messages:
            continue
        wheels = ", ".join(str(i + 1) for i in np.flatnonzero(~reachable))
        if who == "the controller's soil" and mode in ("feedforward", "merged"):
            then = (
                "feed-forward has no counter-steer for them and the run will end with "
                "exit reason plan_unreachable"
            )
        elif who == "the controller's soil":
            then = "the controller's model says the rover will slide"
        else:
            then = "expect the rover to slide downhill whatever the controller does"
        out.append(
            f"{who} ({soil.name}) cannot hold {slope_deg:g} deg in a straight line (wheels "
            f"{wheels}; {messages[0]}): {then}"
        )
    return out


@dataclass(frozen=True)
class Prepared:
    """A drive, checked and configured, before the rover moves."""

    cfg: Any
    path: ReferencePath
    faults: list
    warnings: list[str]  # printed before the rover moves


def prepare(args: argparse.Namespace) -> Prepared:
    """Everything drive checks before the rover moves: the arguments, the configuration and
    the preflight (UsageError/ConfigError, one line, on the first problem). `rover-hil sweep`
    validates its cases with this, so a grid is refused for what drive would refuse."""
    faults = parse_faults(args.inject)
    if args.duration is not None and (not math.isfinite(args.duration) or args.duration <= 0):
        raise UsageError(f"--duration {args.duration}: must be > 0 s")
    _check_path_args(args)
    cfg = config_mod.load(
        args.config,
        bus=args.bus,
        soil=args.soil,
        sim_soil=args.sim_soil,
        overrides=_overrides(args),
    )
    path = _path(args)
    from rover_hil.backends import is_builtin  # light: the builders import lazily

    # --inject needs the built-in simulator (rover_io says so too); hardware runs on the wall
    # clock, the built-in simulator on simulated time unless --realtime.
    builtin = is_builtin(cfg)
    if faults and not builtin:
        raise UsageError(
            "--inject works with the built-in simulator only (use firmware-sim --inject)"
        )
    warnings = preflight(args, cfg, faults, builtin)
    return Prepared(cfg, path, faults, warnings)


def run(args: argparse.Namespace) -> int:
    # Start-up (imports, config, preflight, the session's objects) makes objects that live
    # as long as the run: no collection until _drive freezes them (a young-generation one
    # every 700 allocations found nothing to free; docs/PERFORMANCE.md, round 4, start-up).
    collecting = gc.isenabled()
    gc.disable()
    try:
        p = prepare(args)
        cfg, path, warnings = p.cfg, p.path, p.warnings
        from rover_hil.backends import rover_io  # heavy imports only when driving

        io = rover_io(cfg, p.faults, realtime=args.realtime, camera=not args.no_camera)
        # Bound before the run directory exists: a taken port is refused, nothing left behind.
        live = live_args.open_live(args, cfg.control.telemetry)
        try:
            return _drive(args, cfg, path, io, warnings, live, collecting)
        finally:
            if live is not None:
                live.close()  # the recorder has closed it already unless the run never started
    finally:
        if collecting:
            gc.enable()


def _drive(
    args: argparse.Namespace,
    cfg: Any,
    path: ReferencePath,
    io: Any,
    warnings: list[str],
    live: Any,
    collecting: bool,
) -> int:
    import asyncio

    from rover_hil.runtime.session import DriveSession
    from rover_hil.telemetry.rundir import LOG_NAME, create_run_dir

    # From its run directory on a run finishes what it starts: a signal is handed to the
    # supervisor, which stops the motors and finalises every file (early_signals.py).
    with early_signals.deferred():
        run_dir = create_run_dir(args.out, args.mode, force=args.force)
        with logs.run_log(run_dir / LOG_NAME) as held:
            for w in warnings:  # before the rover moves
                log.warning("%s", w)
            session = DriveSession(
                cfg,
                path,
                io,
                mode=args.mode,
                run_dir=run_dir,
                duration_s=args.duration,
                progress=_Progress(sys.stderr, path.length_m) if not args.json else None,
                path_kind=args.path,
                start_warnings=warnings,
                live=live,
            )
            # What is in memory now (modules, config, path, session) lives as long as the
            # run: frozen, the full collection the session makes before the loops
            # (runtime/session.py) walks only what the bring-up makes. The session unfreezes
            # all at its end; here too, if it never got that far.
            gc.freeze()
            if collecting:
                gc.enable()
            try:
                summary = asyncio.run(_run_with_signals(session))
            except SafetyStop as e:  # the drives never came up: no figures, but say why
                early_signals.install()
                print(f"run directory: {run_dir}")
                print(why_line({"exit_reason": "drive_error", "exit_detail": str(e)}))
                return exit_code("drive_error")
            finally:
                gc.unfreeze()
            library = dict(held)
    early_signals.install()  # asyncio put the default handlers back
    for w in summary.get("warnings", [])[len(warnings) :]:
        log.warning("%s", w)
    if library:
        counts = ", ".join(f"{n} from {lib}" for lib, n in sorted(library.items()))
        log.warning("library messages (%s) are in %s", counts, run_dir / LOG_NAME)
    if args.json:
        print(json.dumps({"run_dir": str(run_dir), **summary}, indent=2))
        print(why_line(summary), file=sys.stderr)
    else:
        print(format_table(summary))
        print(f"run directory: {run_dir}")
        print(why_line(summary))
    return exit_code(summary["exit_reason"])


async def _run_with_signals(session: Any) -> dict:
    """The session under asyncio's signal handlers; signals early_signals recorded before
    these handlers were in place are handed to it first."""
    import asyncio

    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, session.signal, signal.Signals(sig).name)
    for name in early_signals.take():
        session.signal(name)
    try:
        return await session.run()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


class _Progress:
    """A one-line live display on a terminal; plain lines every 5 run seconds otherwise."""

    def __init__(self, stream: Any, length_m: float) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.length_m = length_m
        self._last_plain = -math.inf

    def __call__(self, p: dict) -> None:
        slips = " ".join(f"{s:+.2f}" for s in p["slip"])
        line = (
            f"t {p['t_s']:6.1f} s  along {p['s_m']:5.3f}/{self.length_m:.3f} m  "
            f"le {p['le_m'] * 1000:+6.1f} mm  theta_e {p['theta_e_deg']:+5.2f} deg  slips {slips}"
        )
        if self.tty:
            self.stream.write("\r" + line + "\x1b[K")
            self.stream.flush()
        elif p["t_s"] - self._last_plain >= 5.0:
            self._last_plain = p["t_s"]
            self.stream.write(line + "\n")

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")


def format_table(summary: dict) -> str:
    """The paper's Table 6 form: orientation and distance error, rms and final, with %.

    Distance in m to 0.1 mm: the paper's figures are around 0.011 m, the simulator's are often
    below 1 mm, which three decimals would show as 0.000."""
    length = summary["path_length_m"]
    rows = []

    def cell(v: float | None, digits: int, full: float, pct_digits: int) -> str:
        # A figure the run could not measure is null in summary.json: "n/a", not a crash.
        if v is None:
            return f"{'n/a':>7} ({'':>5} %)"
        return f"{v:7.{digits}f} ({abs(v) / full * 100:5.{pct_digits}f} %)"

    def add(label: str, block: dict | None) -> None:
        if not block:
            return
        d, o = block["distance_error_m"], block["orientation_error_deg"]
        rows.append(
            f"{label:<22} {cell(o['rms'], 2, 90, 1)} {cell(o['final'], 2, 90, 1)}   "
            f"{cell(d['rms'], 4, length, 2)} {cell(d['final'], 4, length, 2)}"
        )

    truth = (
        {k: summary[k] for k in ("distance_error_m", "orientation_error_deg")}
        if summary.get("ground_truth")
        else None
    )
    mocap = summary.get("motion_capture")
    add("ground truth (exact)" if mocap else "ground truth", truth)
    if mocap:
        add(f"motion capture {mocap['accuracy_m'] * 1000:g} mm", mocap)
    add("estimate", summary.get("estimated"))
    # Off the built-in simulator nobody configured the slope: the table says so.
    slope = summary.get("slope_deg")
    slope_text = f"slope {slope:g} deg" if slope is not None else "slope not known"
    head = (
        f"mode {summary['mode']}, path {summary['path']} {length:g} m, {slope_text}, "
        f"{summary['duration_s']:.1f} s, exit: {summary['exit_reason']}"
    )
    if summary.get("sim_profile"):
        head += f", simulator profile {summary['sim_profile']}"
    cols = (
        f"{'':<22} {'orientation error [deg]':^35}   {'distance error [m]':^35}\n"
        f"{'':<22} {'rms':^17} {'final':^17}   {'rms':^17} {'final':^17}"
    )
    notes = []
    if mocap:
        notes.append(
            "exact: the simulator's true pose; motion capture: that pose as a stereo motion-\n"
            f"capture camera of {mocap['accuracy_m'] * 1000:g} mm accuracy at "
            f"{mocap['rate_hz']:g} Hz measures it (the paper's ground truth)"
        )
    return "\n".join([head, cols, *rows, *notes])
