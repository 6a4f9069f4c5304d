"""`rover-hil report` on run directories written by RunRecorder."""

from __future__ import annotations

import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rover_hil.cli import main
from rover_hil.commands.report import PLOTS
from rover_hil.telemetry import RunRecorder

ROOT = Path(__file__).resolve().parent.parent
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def write_run(run_dir: Path, drift_m_s: float, seed: int = 0, seconds: float = 8.0) -> None:
    """A run along the path y = 0 whose truth drifts down the slope at `drift_m_s`."""
    rng = np.random.default_rng(seed)
    rec = RunRecorder(run_dir, flush_interval_s=0.05)
    rec.log_path("/path", 0.0, np.array([[0.0, 0.0], [0.2, 0.0]]))
    n = int(seconds * 50)
    for i in range(n):
        t = i / 50
        x, y, yaw = 0.02 * t, -drift_m_s * t, -0.05 * math.sin(t)
        ex, ey = x + rng.normal(0, 0.002), y + rng.normal(0, 0.002)
        rec.log_pose("/rover/ground_truth", t, x, y, yaw)
        rec.log_pose("/rover/pose", t, ex, ey, yaw + 0.01)
        rec.log_transform("/tf", t, ex, ey, yaw)
        rec.log("/path/errors", t, {"lateral_error_m": ey, "heading_error_rad": yaw + 0.01,
                                    "s_m": ex, "truth_lateral_error_m": y,
                                    "truth_heading_error_rad": yaw})  # fmt: skip
        s = 0.3 + 0.05 * np.sin(t + np.arange(4))
        rec.log("/slips", t, {"slip_ratio": s, "slip_angle_rad": np.full(4, 0.1 + 0.01 * t),
                              "beta0_rad": 0.08, "truth_slip_ratio": s + 0.01})  # fmt: skip
        rec.log("/wheels/feedback", t, {"steering_rad": np.full(4, 0.05 * math.sin(t)),
                                        "wheel_rate_rad_s": np.full(4, 0.3 + rng.normal(0, 0.01)),
                                        "torque_nm": np.zeros(4), "statusword": {"1": 0x1237}})  # fmt: skip
        rec.log("/loops/timing", t, {"loop": "sensor", "lateness_ms": abs(rng.normal(0.3, 0.1)),
                                     "exec_ms": 1.0, "overruns": 0})  # fmt: skip
        if i % 10 == 0:
            rec.log("/wheels/targets", t, {"steering_rad": np.full(4, 0.05 * math.sin(t)),
                                           "wheel_rate_rad_s": np.full(4, 0.3)})  # fmt: skip
            rec.log("/loops/timing", t, {"loop": "control", "lateness_ms": 0.5, "exec_ms": 3.0})
            rec.log("/controller", t, {"mode": "feedback", "gamma_f_rad": 0.01})
    rec.write_summary({"controller": "feedback", "dropped": rec.dropped,
                       "final_lateral_error_m": -drift_m_s * seconds})  # fmt: skip
    rec.close()
    assert rec.error is None and rec.dropped == 0


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("runs")
    write_run(base / "feedback", drift_m_s=0.001, seed=1)
    write_run(base / "none", drift_m_s=0.006, seed=2)
    return base / "feedback", base / "none"


def test_report_writes_every_plot_and_the_table(runs, tmp_path: Path, capsys) -> None:
    out = tmp_path / "rep"
    assert main(["report", str(runs[0]), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in PLOTS:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 20_000, name
    assert "skipped" not in text
    # the table carries the computed figures: truth lateral error ends at -0.001 * 7.98 s
    row = next(line for line in text.splitlines() if line.startswith("lateral error final"))
    assert float(row.split()[-1]) == pytest.approx(-0.001 * 7.98, rel=1e-3)
    assert "summary.controller" in text and (out / "summary.txt").is_file()


def test_compare_tabulates_runs_side_by_side(runs, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cmp"
    assert main(["report", str(runs[0]), "--compare", str(runs[1]), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    header = text.splitlines()[0].split()
    assert header == ["feedback", "none"]
    row = next(line for line in text.splitlines() if line.startswith("lateral error max"))
    fb, none = (float(v) for v in row.split()[-2:])
    assert fb == pytest.approx(0.001 * 7.98, rel=1e-3)
    assert none == pytest.approx(0.006 * 7.98, rel=1e-3)
    assert (out / "trajectory.png").stat().st_size > 20_000


def test_a_run_without_some_topics_reports_what_it_skipped(tmp_path: Path, capsys) -> None:
    rec = RunRecorder(tmp_path / "thin")
    for i in range(10):
        rec.log_pose("/rover/pose", i * 0.1, 0.01 * i, 0.0, 0.0)
    rec.close()
    assert main(["report", str(tmp_path / "thin")]) == 0
    text = capsys.readouterr().out
    assert (tmp_path / "thin" / "report" / "trajectory.png").is_file()
    assert "skipped slips.png: no /slips" in text


def test_missing_or_corrupt_run_dir_is_one_line_exit_2(tmp_path: Path) -> None:
    (tmp_path / "corrupt").mkdir()
    (tmp_path / "corrupt" / "telemetry.mcap").write_bytes(b"\x00" * 100)
    for target in (tmp_path / "nope", tmp_path / "corrupt"):
        p = subprocess.run(
            [str(ROOT / ".venv/bin/rover-hil"), "report", str(target)],
            capture_output=True, text=True, timeout=60,
            # the project root first: the editable install's finder may be stale
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )  # fmt: skip
        assert p.returncode == 2
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("rover-hil: error:"), p.stderr


def test_report_on_a_real_run_directory_writes_every_plot(tmp_path) -> None:
    """A run of the real bridge on the built-in simulator, then its report."""
    from rover_hil.cli import main as cli_main

    run_dir = tmp_path / "run"
    assert cli_main(["drive", "--duration", "3", "--out", str(run_dir), "--json"]) == 0
    out = tmp_path / "report"
    assert cli_main(["report", str(run_dir), "--out", str(out)]) == 0
    for name in ("trajectory.png", "errors.png", "slips.png", "wheels.png", "timing.png"):
        assert (out / name).stat().st_size > 10_000, name
