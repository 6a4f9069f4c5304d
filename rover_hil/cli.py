"""`rover-hil`: the command-line entry point. Parses arguments, loads the configuration and
hands over to one subcommand module; turns every expected failure into one line and an exit
code: 0 success, 1 safety stop or failed check, 2 usage or configuration error, 128 + N
interrupted by signal N before a run could stop safely (130 SIGINT, 143 SIGTERM), 141
standard output closed early (`| head`)."""

from __future__ import annotations

# First, before the imports below: a Ctrl-C from here on is turned into one line, or handed
# to the run's supervisor, never lost in a traceback (rover_hil/early_signals.py). Until
# main() runs it is only recorded: raised inside an import it would trace back. Only as the
# program itself: a process that imports this module (a test run) keeps its own Ctrl-C.
import sys

from rover_hil import early_signals

if __name__ == "__main__" or sys.argv[0].endswith("rover-hil"):
    early_signals.install(record_only=True)
    # The imports below and the commands' make only long-lived objects (modules, the
    # parser): no collection until the command runs (docs/PERFORMANCE.md, round 4,
    # start-up). Only as the program: a process that imports this module keeps its own.
    import gc

    gc.disable()

import argparse  # noqa: E402
import gc  # noqa: E402
import importlib  # noqa: E402
import os  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

from rover_hil import __version__, logs  # noqa: E402
from rover_hil.errors import ConfigError, SafetyStop, UsageError  # noqa: E402

# OpenCV's thread pool spins while it waits for work, by default: in a 50 Hz real-time drive
# with VO the pool took 3.8-5.0 % of a core, 1.3-1.6 % without the spin, at the same VO frame
# rate (docs/PERFORMANCE.md, round 3, budget); results do not depend on it. OpenCV reads
# these once, when it is imported, which the commands below do: so here, before them. A
# user's own setting wins.
for _var in ("OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER", "OPENCV_THREAD_POOL_ACTIVE_WAIT_MAIN"):
    os.environ.setdefault(_var, "0")
# Likewise OpenBLAS (numpy's, and the copy bundled with OpenCV): its worker thread spins for
# 2^28 cycles after it starts and after every threaded call before it sleeps, 40-50 ms of CPU
# per drive process beside the start-up on a 2-core machine (docs/PERFORMANCE.md, round 7,
# startup). 4 is the least it takes (2^4 cycles): it sleeps at once. What is computed, and
# by how many threads, is the same.
os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")

_AS_PROGRAM = __name__ == "__main__" or sys.argv[0].endswith("rover-hil")  # as above

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a tool cut off by `| head`

# Subcommand modules in rover_hil/commands/, in the order --help lists them.
COMMANDS: tuple[str, ...] = (
    "drive",
    "sweep",
    "diagram",
    "soil",
    "report",
    "replay",
    "recover",
    "bench",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse also prints usage)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rover-hil",
        description="Slope traversal controls for a 4WS/4WD planetary rover on sand, "
        "as a hardware-in-the-loop bridge (Ishigami, Nagatani, Yoshida 2009).",
        epilog="Exit codes: 0 success, 1 run ended by a safety stop or a failed check "
        "(docs/safety.md lists every exit reason), 2 usage or configuration error, 130/143 "
        "interrupted by SIGINT/SIGTERM before a run began, 141 output closed early.",
    )
    parser.add_argument("--version", action="version", version=f"rover-hil {__version__}")
    parser.add_argument(
        "--log-level",
        default="warning",
        choices=["debug", "info", "warning", "error"],
        help="logging verbosity on stderr (default: warning)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="DIR",
        help="configuration folder (default: the project's config/)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override one configuration value, e.g. --set rover.wheel.radius_m=0.06 "
        "(sections: rover, control, sensors, drives, sim, bus, soil, sim_soil); repeatable",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"rover_hil.commands.{name}").register(sub)
    # `--set` is also taken after the command (`rover-hil drive --set k=v`), where users
    # type it; both places add up, in order.
    for cmd in sub.choices.values():
        cmd.add_argument(
            "--set",
            dest="sub_overrides",
            action="append",
            default=[],
            metavar="KEY.PATH=VALUE",
            help="override one configuration value (as `rover-hil --set`); repeatable",
        )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    early_signals.install()
    try:
        early_signals.release()  # a signal during the imports: raised here, one line below
        return _main(argv)
    except early_signals.Interrupted as e:
        print(f"rover-hil: interrupted by {e.signal}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:  # someone else's handler raised it
        print("rover-hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # Whoever read our output stopped (`| head`): nothing more can go there; say so where
        # it can still be seen, and keep Python's exit-time flush from tracing back.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        print("rover-hil: output cut short: standard output was closed", file=sys.stderr)
        return EXIT_BROKEN_PIPE


def _main(argv: Sequence[str] | None) -> int:
    with early_signals.held():  # the commands' modules bring the C extensions
        parser = build_parser()
    args = parser.parse_args(argv)
    args.overrides = [*args.overrides, *getattr(args, "sub_overrides", [])]
    logs.setup(args.log_level)
    if _AS_PROGRAM:
        gc.enable()  # held off for the imports only
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler above
        if _AS_PROGRAM:
            _no_collection_at_exit()
        return code
    except (ConfigError, UsageError) as e:
        print(f"rover-hil: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except SafetyStop as e:
        print(f"rover-hil: stopped: {e}", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:
        raise
    except OSError as e:  # the machine refused (disk full, permissions): one line, not a trace
        where = f"{e.filename}: " if e.filename else ""
        print(f"rover-hil: error: {where}{e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE


def _no_collection_at_exit() -> None:
    """The command has returned, so it has closed what it opened: what is in memory now is
    left to the end of the process. The interpreter's shut-down would otherwise walk all of
    it in its full collections to free reference cycles that nothing needs any more (150-180
    ms of a drive's 170-220 ms exit; docs/PERFORMANCE.md, round 7, startup). Frozen, the
    modules' teardown still frees by reference count, and what is made after this (the
    threads' joins, atexit handlers) is collected as before. A command that raised keeps the
    full collections: its garbage may hold what it did not get to close."""
    gc.freeze()


if __name__ == "__main__":
    sys.exit(main())
