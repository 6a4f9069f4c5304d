"""The end of a `rover-hil` process: a command that returned leaves the interpreter's exit
collections out (rover_hil/cli.py `_no_collection_at_exit`), one that raised keeps them; and
what that relies on, that a drive leaves no open file or socket to the collector."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
from pathlib import Path

from rover_hil import cli

NO_VO_LIMIT = ["--set", "control.safety.vo_max_dropout_s=1000000"]
# As the program (cli's _AS_PROGRAM parts): main() and then what is frozen at the exit.
PROBE = (
    "import sys, gc; sys.argv[0] = 'rover-hil'; import rover_hil.cli as c; "
    "code = c.main(sys.argv[1:]); print('frozen', gc.get_freeze_count()); sys.exit(code)"
)


def _as_program(*argv: str) -> tuple[int, int]:
    """(exit code, objects frozen when main() returned) of rover-hil run as the program."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=300
    )
    frozen = [line for line in out.stdout.splitlines() if line.startswith("frozen ")]
    assert frozen, out.stderr
    return out.returncode, int(frozen[-1].split()[1])


def test_a_command_that_returned_leaves_the_exit_collections_out(tmp_path: Path) -> None:
    code, frozen = _as_program(
        *NO_VO_LIMIT, "drive", "--no-camera", "--duration", "0.02", "--out", str(tmp_path / "r")
    )
    assert code == 0
    assert frozen > 10_000  # everything the drive process holds: modules, config, ...
    assert (tmp_path / "r" / "summary.json").is_file()


def test_a_command_that_raised_keeps_them(tmp_path: Path) -> None:
    code, frozen = _as_program("drive", "--speed", "-1", "--out", str(tmp_path / "r"))
    assert code == 2  # the usage error
    assert frozen == 0


def test_imported_the_module_never_freezes(tmp_path: Path) -> None:
    """A process that imports cli (this test run) keeps its own collector."""
    before = gc.get_freeze_count()
    argv = [*NO_VO_LIMIT, "drive", "--no-camera", "--duration", "0.02"]
    assert cli.main([*argv, "--out", str(tmp_path / "r")]) == 0
    assert gc.get_freeze_count() == before


def _fds() -> dict[str, str]:
    out = {}
    for fd in os.listdir("/proc/self/fd"):
        try:
            out[fd] = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:  # the listing's own descriptor, closed by now
            pass
    return out


def test_a_drive_leaves_no_file_open(tmp_path: Path) -> None:
    """What the exit no longer collects must hold nothing that a finaliser would still have
    to flush or close: a drive with the camera, returned, has closed every file, socket and
    pipe it opened, before any collection could have closed one for it."""
    gc.collect()
    before = _fds()
    gc.disable()  # the drive enables the collector itself; here none runs after its return
    try:
        code = cli.main([*NO_VO_LIMIT, "drive", "--duration", "0.02", "--out", str(tmp_path / "r")])
        left = {fd: what for fd, what in _fds().items() if before.get(fd) != what}
    finally:
        gc.enable()
    assert code == 0
    assert left == {}
