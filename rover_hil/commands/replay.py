"""`rover-hil replay RUN_DIR [--mode MODE] [--tolerance X] [--json]`: run the estimator and
the controller again over a run's logged sensor data (open loop) and report where the new
wheel commands differ from the logged ones; for regression after a change to the control
law (docs/replay.md).

The configuration is the run's own config.yaml (validated as the config folder is), with
the global --set overrides applied on top; --config is not used. Exit 0: every command
identical within tolerance; 1: differences; 2: a missing, corrupt or unusable run directory.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from rover_hil import config as config_mod
from rover_hil.control.controllers import MODES
from rover_hil.errors import UsageError
from rover_hil.telemetry import topics as tp
from rover_hil.telemetry.replay import (
    ReplayInputError,
    Tolerance,
    format_report,
    path_from_run,
    replay,
)

TOPICS = {t.name for t in (tp.ESTIMATOR_INPUT, tp.WHEEL_TARGETS, tp.CONTROLLER, tp.PATH)}
# Bit-exact replays are expected; these only absorb nothing-but-rounding (comparison only).
DEFAULT_TOLERANCE = Tolerance()


def register(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="re-run estimator and controller over a run's logged sensor data and diff commands",
        description="Replay a run open loop: feed every logged /estimator/input frame to a "
        "fresh estimator, call the controller at the run's control ticks and compare its "
        "steering and wheel-rate commands with the logged /wheels/targets. The run's "
        "config.yaml is used, with --set overrides on top (e.g. --set control.gains.k1=0.5).",
        epilog="Tolerances: a replayed command counts as the logged one when every wheel's "
        "steering differs by at most the steering tolerance and every wheel rate by at most the "
        "rate tolerance. An unchanged controller reproduces every command bit for bit (the "
        "difference is exactly 0): the defaults only absorb rounding. Exit codes: 0 identical "
        "within tolerance, 1 commands differ, 2 bad run directory (docs/replay.md).",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run directory to replay")
    p.add_argument(
        "--mode",
        choices=MODES,
        default=None,
        help="controller to replay with (default: the run's own)",
    )
    p.add_argument(
        "--tolerance",
        type=float,
        default=None,
        metavar="X",
        help="one tolerance for both quantities, in rad and rad/s "
        f"(default {DEFAULT_TOLERANCE.steering_rad:g} rad, "
        f"{DEFAULT_TOLERANCE.wheel_rate_rad_s:g} rad/s)",
    )
    p.add_argument(
        "--steering-tol",
        type=float,
        default=None,
        metavar="RAD",
        help="largest steering difference per wheel still counted as the same command "
        f"(default: --tolerance, else {DEFAULT_TOLERANCE.steering_rad:g} rad)",
    )
    p.add_argument(
        "--rate-tol",
        type=float,
        default=None,
        metavar="RAD/S",
        help="largest wheel-rate difference per wheel still counted as the same command "
        f"(default: --tolerance, else {DEFAULT_TOLERANCE.wheel_rate_rad_s:g} rad/s)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def _tolerance(args: argparse.Namespace) -> Tolerance:
    vals = {}
    for name, flag, default in (
        ("steering_rad", "--steering-tol", DEFAULT_TOLERANCE.steering_rad),
        ("wheel_rate_rad_s", "--rate-tol", DEFAULT_TOLERANCE.wheel_rate_rad_s),
    ):
        own = getattr(args, flag.lstrip("-").replace("-", "_"))
        v, used_flag = (own, flag) if own is not None else (args.tolerance, "--tolerance")
        if v is None:
            v = default
        elif not (math.isfinite(v) and v >= 0):
            raise UsageError(f"{used_flag} {v}: must be a finite number >= 0")
        vals[name] = float(v)
    return Tolerance(**vals)


def load_run_config(data: Any, run_dir: Path, overrides: list[str]) -> config_mod.Config:
    """The run's Config from its config.yaml (as read_run parsed it) plus overrides."""
    from rover_hil.telemetry.reader import RunDirError
    from rover_hil.telemetry.recorder import CONFIG_NAME

    if data is None:
        raise RunDirError(f"{run_dir}: no readable {CONFIG_NAME}: cannot rebuild the configuration")
    return config_mod.from_dict(data, str(run_dir / CONFIG_NAME), overrides)


def _messages(run: Any, topic: str) -> list[tuple[float, Any]]:
    td = run.topic(topic)
    return [] if td is None else list(zip(td.t_s.tolist(), td.messages, strict=True))


def _path_points(run: Any) -> Any:
    td = run.topic(tp.PATH)
    if td is None:
        return None
    try:
        return tp.path_points(td.messages[0])
    except (KeyError, IndexError, TypeError, ValueError, AttributeError):
        return None


def run(args: argparse.Namespace) -> int:
    # The reader (and the `mcap` package's) here, not at the top: `rover-hil` imports every
    # command's module, and a drive never reads a run back.
    from rover_hil.telemetry.reader import RunDirError, read_run

    tol = _tolerance(args)
    run_dir: Path = args.run_dir
    data = read_run(run_dir, topics=TOPICS)  # RunDirError (a UsageError): one line, exit 2
    cfg = load_run_config(data.config, run_dir, list(args.overrides))
    frames = _messages(data, tp.ESTIMATOR_INPUT.name)
    targets = _messages(data, tp.WHEEL_TARGETS.name)
    if not frames:
        raise RunDirError(f"{run_dir}: no /estimator/input messages: nothing to replay")
    if not targets:
        raise RunDirError(f"{run_dir}: no /wheels/targets messages: nothing to compare")
    try:
        path = path_from_run(data.summary, _path_points(data))
        report = replay(
            cfg,
            path,
            frames,
            targets,
            _messages(data, tp.CONTROLLER.name),
            mode=args.mode or (data.summary or {}).get("mode"),
            tolerance=tol,
        )
    except ReplayInputError as e:
        raise RunDirError(f"{run_dir}: {e}") from None
    if not report.ticks:
        raise RunDirError(f"{run_dir}: no control tick could be replayed")
    notes = list(data.notes)
    summary = data.summary
    if summary is None:
        notes.append("no summary.json (run killed?)")
    else:
        dropped = (summary.get("telemetry") or {}).get("dropped") or 0
        if dropped:
            notes.append(f"the run dropped {dropped} telemetry messages: the replay may diverge")
    report.notes[:0] = notes
    if args.json:
        print(json.dumps({"run_dir": str(run_dir), **report.to_dict()}, indent=2))
    else:
        print(format_report(report, str(run_dir)))
    return 0 if report.identical else 1
