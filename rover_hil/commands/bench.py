"""`rover-hil bench`: its arguments, and the report printed or as JSON. The procedure is
rover_hil/bench/procedure.py, its figures bench/metrics.py, the table bench/report.py
(docs/bench.md)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

from rover_hil import config as config_mod
from rover_hil.commands import live_args
from rover_hil.faults import parse_faults

if TYPE_CHECKING:
    from rover_hil.bench.results import TestResult


def register(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="bench test of the motors (built-in simulator, firmware-sim on vcan, or real drives)",
        description="Enumerate the drives and read their identity, then per motor: enable and "
        "disable, a velocity step and ramp (drive motors: rise time, steady-state error) or "
        "position steps (steering motors: settle time, overshoot), and the reaction to a lost "
        "master heartbeat. Prints a pass/fail table with the limits of config/drives.yaml "
        "bench:. Exit 0 all passed, 1 a test failed (the drives are safe-stopped), 2 usage.",
    )
    p.add_argument(
        "--bus",
        default="sim",
        metavar="PROFILE",
        help="bus profile in config/bus/ (default sim: the built-in simulator, no CAN needed)",
    )
    p.add_argument(
        "--motor",
        dest="motors",
        action="append",
        type=int,
        default=[],
        metavar="ID",
        help="CANopen node ID of a motor to test (repeatable; default: all of drives.yaml)",
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    p.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="FAULT",
        help="inject a fault into the built-in simulator (same syntax as drive --inject; "
        "times are simulator seconds)",
    )
    live_args.add_arguments(p)  # the bench live: wheel targets and feedback, events, results
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # The procedure's modules here, not at the top: `rover-hil` imports every command's
    # module, and a drive's start-up should not pay for the bench's.
    from rover_hil.bench.procedure import check_bench_config, run_bench, select_motors
    from rover_hil.bench.report import format_report

    faults = parse_faults(args.inject)
    cfg = config_mod.load(args.config, bus=args.bus, overrides=args.overrides)
    check_bench_config(cfg)
    motors = select_motors(cfg, args.motors)
    progress = None if args.json else _print_progress
    live = live_args.open_live(args, cfg.control.telemetry)
    rec = None
    if live is not None:
        from rover_hil.telemetry.recorder import RunRecorder

        rec = RunRecorder.from_config(None, cfg.control.telemetry, live=live, deferred_clock=True)
    try:
        report = run_bench(cfg, motors, faults=faults, progress=progress, recorder=rec)
    finally:
        if rec is not None:
            rec.close()  # stops the live server too
    if rec is not None:
        report["live"] = rec.live_stats()
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_report(report))
    return 0 if report["passed"] else 1


def _print_progress(r: TestResult) -> None:
    print(f"  {r.name}: {r.status}", file=sys.stderr, flush=True)
