"""`firmware-sim` as users start it: it comes up, prints and links its serial ptys and
camera socket, stops cleanly on SIGTERM; bad input is one line and exit 2."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(120)


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "firmware_sim.cli", *args]


def test_comes_up_links_its_ends_and_stops_on_sigterm(tmp_path: Path) -> None:
    links = tmp_path / "links"
    p = subprocess.Popen(
        _cmd("--bus", "sim", "--link-dir", str(links)),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("ready"):
            break
    assert lines and lines[-1].startswith("ready"), "".join(lines) + p.stderr.read()
    for name in ("gyro", "inclinometer"):
        link = links / name
        assert link.is_symlink() and os.readlink(link).startswith("/dev/pts/")
        assert any(line.startswith(f"{name}: /dev/pts/") for line in lines)
    assert (links / "camera.sock").exists()
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert "firmware-sim: stopped after" in out and "Traceback" not in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--inject", "melt@1"], "--inject melt@1: unknown fault kind 'melt'"),
        (["--slope", "80"], "--slope 80.0: must be within -45..45 deg"),
        (["--bus", "moon"], "config/bus/moon.yaml: file not found"),
        (["--bus", "sim"], "bus profile sim has no sim_link_dir: give --link-dir DIR"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str) -> None:
    r = subprocess.run(_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr
