"""tools/guest_speed.py without a VM: the files `job` writes for the VM job, the drive's
length from F of the moment, and the one-line refusal of a bad host time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "guest_speed.py"
sys.path.insert(0, str(ROOT / "tools"))
import guest_speed  # noqa: E402

from rover_hil import config  # noqa: E402


def test_job_writes_the_limits_of_the_factor_it_writes(tmp_path: Path) -> None:
    """limits.txt and job-limits.txt are those of F as factor.txt holds it (3 decimals): the
    VM test checks the limits against factor.txt."""
    host_s = guest_speed.measure_host() / 7.3  # a guest about 7x slower than this host
    f = guest_speed.job_files(host_s, tmp_path)
    assert float((tmp_path / "factor.txt").read_text()) == f == round(f, 3) and f > 1
    assert not (tmp_path / "factor.txt.new").exists()
    lines = (tmp_path / "limits.txt").read_text().split()
    assert lines == guest_speed.limits(f)
    cfg = config.load(bus="vcan")
    got = dict(line.split("=", 1) for line in lines)
    assert float(got["control.safety.vo_max_dropout_s"]) == pytest.approx(
        cfg.control.safety.vo_max_dropout_s * f, rel=1e-5
    )
    job = dict(line.split("=") for line in (tmp_path / "job-limits.txt").read_text().split())
    assert job == {k: f"{v * f:.0f}" for k, v in guest_speed.JOB_LIMITS_S.items()}


def _tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True)


def test_the_drive_lasts_its_minimum_or_longer_on_a_slow_guest() -> None:
    fast = _tool("drive-s", "1000", "5")  # the workload is far faster than 1000 s
    assert fast.returncode == 0 and fast.stdout.strip() == "5"
    host_s = guest_speed.measure_host()
    slow = _tool("drive-s", f"{host_s / 200:.9f}", "5")  # F about 200: 0.25 s x F
    assert slow.returncode == 0 and int(slow.stdout) > 5


@pytest.mark.parametrize("cmd", [["job", "0", "/tmp"], ["drive-s", "-1", "5"], ["factor", "0"]])
def test_a_host_time_that_is_not_positive_is_refused_in_one_line(cmd: list[str]) -> None:
    r = _tool(*cmd)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().splitlines()[-1].endswith("error: HOST_S must be > 0")


def test_the_drives_limits_follow_the_slower_of_the_jobs_start_and_now(tmp_path: Path) -> None:
    """drive-s --limits-to: the drive's limits are those of max(F at the start, F now)."""
    cfg = config.load(bus="vcan")
    base = cfg.control.safety.vo_max_dropout_s

    def dropout_limit() -> float:
        lines = (tmp_path / "drive-limits.txt").read_text().split()
        return float(dict(line.split("=", 1) for line in lines)["control.safety.vo_max_dropout_s"])

    (tmp_path / "factor.txt").write_text("500.000\n")  # the start was slower than now
    r = _tool("drive-s", "1000", "5", "--limits-to", str(tmp_path))
    assert r.returncode == 0 and r.stdout.strip() == "5"
    assert (tmp_path / "drive-limits.txt").read_text().split() == guest_speed.limits(500.0)
    (tmp_path / "factor.txt").write_text("2.000\n")  # now is far slower: F about 200
    r = _tool(
        "drive-s", f"{guest_speed.measure_host() / 200:.9f}", "5", "--limits-to", str(tmp_path)
    )
    assert r.returncode == 0 and dropout_limit() > 20 * base


def test_a_floor_keeps_a_scaled_limit_from_going_below_it(tmp_path: Path) -> None:
    """job --floor KEY=VALUE: the limit is max(configured x F, VALUE); an unknown key or a
    value that is not a number is refused in one line."""
    cfg = config.load(bus="vcan")
    host_s = guest_speed.measure_host() / 2  # F about 2
    r = _tool(
        "job", f"{host_s:.9f}", str(tmp_path),
        "--floor", "drives.boot_timeout_s=1000", "--floor", "drives.sdo_timeout_s=0.001",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    f = float((tmp_path / "factor.txt").read_text())
    got = dict(line.split("=", 1) for line in (tmp_path / "limits.txt").read_text().split())
    assert float(got["drives.boot_timeout_s"]) == pytest.approx(1000, rel=1e-5)
    assert float(got["drives.sdo_timeout_s"]) == pytest.approx(
        cfg.drives.sdo_timeout_s * max(1.0, f), rel=1e-5
    )
    refusals = {
        "no.such_key=1": "--floor no.such_key: not a wall-clock limit this tool scales",
        "drives.sdo_timeout_s=x": "--floor drives.sdo_timeout_s=x: not KEY=NUMBER",
    }
    for bad, says in refusals.items():
        r = _tool("job", "1", str(tmp_path), "--floor", bad)
        assert r.returncode == 2 and r.stdout == ""
        assert r.stderr.strip().splitlines()[-1].endswith(f"error: {says}"), r.stderr
