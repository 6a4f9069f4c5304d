"""`rover-hil report` on run directories written by RunRecorder through the topic module
(rover_hil.telemetry.topics): the writer and the report name fields alike or fail."""

from __future__ import annotations

import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rover_hil.cli import main
from rover_hil.commands import report
from rover_hil.commands.report import PLOTS
from rover_hil.telemetry import RunRecorder, read_run
from rover_hil.telemetry import topics as tp

ROOT = Path(__file__).resolve().parent.parent
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
LIMITS = {"steering_max_deg": 30.0, "steering_rate_max_deg_s": 60.0, "wheel_rate_max_rad_s": 3.0}


def write_run(
    run_dir: Path,
    drift_m_s: float,
    seed: int = 0,
    seconds: float = 8.0,
    mode: str = "feedback",
    clock: str = "simulated",
) -> None:
    """A run along the path y = 0 whose truth drifts down the slope at `drift_m_s`."""
    rng = np.random.default_rng(seed)
    rec = RunRecorder(run_dir, flush_interval_s=0.05)
    rec.write_config({"rover": {"limits": LIMITS}, "sim": {"plant": {"slope_deg": 10.0}}})
    rec.log_path(tp.PATH.name, 0.0, np.array([[0.0, 0.0], [0.2, 0.0]]))
    n = int(seconds * 50)
    for i in range(n):
        t = i / 50
        x, y, yaw = 0.02 * t, -drift_m_s * t, -0.05 * math.sin(t)
        ex, ey = x + rng.normal(0, 0.002), y + rng.normal(0, 0.002)
        rec.log_pose(tp.GROUND_TRUTH_POSE.name, t, x, y, yaw)
        rec.log_pose(tp.POSE.name, t, ex, ey, yaw + 0.01)
        rec.log_transform(tp.TF.name, t, ex, ey, yaw)
        rec.log(tp.PATH_ERRORS, t, tp.PathErrors(ey, yaw + 0.01, ex))
        s = list(0.3 + 0.05 * np.sin(t + np.arange(4)))
        rec.log(tp.SLIPS, t, tp.Slips(s, [0.1 + 0.01 * t] * 4, 0.08))
        rec.log(tp.GROUND_TRUTH, t, tp.GroundTruth([v + 0.01 for v in s], [0.1] * 4, y, yaw))
        steer = [0.05 * math.sin(t)] * 4
        rate = [0.3 + rng.normal(0, 0.01)] * 4
        rec.log(tp.WHEEL_FEEDBACK, t, tp.WheelFeedback(steer, rate, [0.0] * 4, {"1": 0x1237}))
        late = abs(rng.normal(0.3, 0.1)) if clock == "wall" else 0.0
        rec.log(tp.LOOP_TIMING, t, tp.LoopTiming("sensor", late, 1.0, 0))
        if i % 10 == 0:
            rec.log(tp.WHEEL_TARGETS, t, tp.WheelTargets(steer, [0.3] * 4))
            rec.log(
                tp.LOOP_TIMING, t, tp.LoopTiming("control", 0.5 if clock == "wall" else 0.0, 3.0, 0)
            )
            rec.log(tp.CONTROLLER, t, tp.ControllerStep(mode, t, [], {"gamma_f_rad": 0.01}))
    rec.write_summary({"mode": mode, "slope_deg": 10.0, "clock": clock, "controller": mode,
                       "dropped": rec.dropped, "final_lateral_error_m": -drift_m_s * seconds})  # fmt: skip
    rec.close()
    assert rec.error is None and rec.dropped == 0 and rec.rejected == 0


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    base = tmp_path_factory.mktemp("runs")
    write_run(base / "feedback", drift_m_s=0.001, seed=1)
    write_run(base / "none", drift_m_s=0.006, seed=2, mode="none")
    write_run(base / "wall", drift_m_s=0.002, seed=3, clock="wall")
    return base / "feedback", base / "none", base / "wall"


def test_report_writes_every_plot_and_the_table(runs, tmp_path: Path, capsys) -> None:
    out = tmp_path / "rep"
    assert main(["report", str(runs[0]), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in PLOTS:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 20_000, name
    assert "skipped" not in text
    # the figures are the ground truth's (/truth/slips), not the estimate's
    assert "errors from" in text and "ground truth" in text.split("errors from")[1].splitlines()[0]
    row = next(line for line in text.splitlines() if line.startswith("lateral error final"))
    assert float(row.split()[-1]) == pytest.approx(-0.001 * 7.98 * 1e3, rel=1e-3)  # mm
    assert "summary.controller" in text and (out / "summary.txt").is_file()
    # drive's own table heads the report: ground truth and estimate rows
    lines = text.splitlines()
    assert lines[0].startswith("mode feedback, path ") and "slope 10 deg" in lines[0]
    assert lines[3].startswith("ground truth") and lines[4].startswith("estimate")


def test_compare_tabulates_runs_side_by_side(runs, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cmp"
    assert main(["report", str(runs[0]), "--compare", str(runs[1]), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    header = next(line for line in text.splitlines() if line.split() == ["feedback", "none"])
    assert header
    row = next(line for line in text.splitlines() if line.startswith("lateral error max"))
    fb, none = (float(v) for v in row.split()[-2:])
    assert fb == pytest.approx(0.001 * 7.98e3, rel=1e-3)
    assert none == pytest.approx(0.006 * 7.98e3, rel=1e-3)
    assert (out / "trajectory.png").stat().st_size > 20_000


def _figures(monkeypatch, runs: list[Path], tmp_path: Path) -> dict[str, object]:
    """Every figure make_plots saves, by file name (savefig intercepted, nothing rendered:
    the figures' content is what these tests judge, and drawing the PNGs was 60 % of the
    time; test_report_writes_every_plot_and_the_table writes the files for real)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figs: dict[str, object] = {}

    def keep(self, fname, *a, **kw):
        figs[Path(fname).name] = self

    monkeypatch.setattr(Figure, "savefig", keep)
    data = [read_run(r) for r in runs]
    report.make_plots(data, report._labels(runs), tmp_path)
    return figs


def _legend_texts(fig) -> str:
    texts = []
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            texts += [t.get_text() for t in leg.get_texts()]
    return "\n".join(texts)


def test_every_plot_overlays_every_run(runs, tmp_path: Path, monkeypatch) -> None:
    figs = _figures(monkeypatch, list(runs), tmp_path)
    assert set(figs) == set(PLOTS)
    for name, fig in figs.items():
        legend = _legend_texts(fig)
        for label in ("feedback", "none", "wall"):
            assert f"{label} (" in legend, (name, label, legend)


def test_plot_defects_are_gone(runs, tmp_path: Path, monkeypatch) -> None:
    """Lateral error in mm; trajectory titled with mode and slope and its ends marked;
    steering with its limit lines; lateness only for runs on the wall clock."""
    figs = _figures(monkeypatch, [runs[0]], tmp_path)
    err = figs["errors.png"].axes[0]
    assert "[mm]" in err.get_ylabel()
    assert np.nanmax(np.abs(err.get_lines()[0].get_ydata())) == pytest.approx(7.98, rel=0.01)
    traj = figs["trajectory.png"].axes[0]
    assert "feedback" in traj.get_title() and "10 deg" in traj.get_title()
    assert "end (truth)" in _legend_texts(figs["trajectory.png"])
    steer = figs["wheels.png"].axes[0]
    levels = {round(float(line.get_ydata()[0]), 6) for line in steer.get_lines()
              if len(set(line.get_ydata())) == 1}  # fmt: skip
    assert {30.0, -30.0} <= levels
    sim_timing = [ax.get_title() for ax in figs["timing.png"].axes]
    assert not any("lateness" in t for t in sim_timing), sim_timing
    figs = _figures(monkeypatch, [runs[2]], tmp_path)
    assert any("lateness" in ax.get_title() for ax in figs["timing.png"].axes)


def test_writer_and_readers_share_one_definition(tmp_path: Path) -> None:
    """A field that is not in the topic module can be neither written nor read."""
    rec = RunRecorder(tmp_path / "r")
    rec.log(tp.PATH_ERRORS, 0.0, {"lateral_error_m": 0.0, "heading_error_rad": 0.0, "s_m": 0.0,
                                  "truth_lateral_error_m": 0.0})  # fmt: skip
    rec.log(tp.PATH_ERRORS, 0.02, tp.PathErrors(0.001, 0.0, 0.0))
    rec.log(tp.PATH_ERRORS, 0.04, tp.Slips([0.0] * 4, [0.0] * 4, 0.0))  # wrong payload
    rec.close()
    assert rec.rejected == 2
    td = read_run(tmp_path / "r").topics["/path/errors"]
    assert len(td) == 1 and td.array("lateral_error_m")[0] == 0.001
    with pytest.raises(KeyError, match="truth_lateral_error_m"):
        td.array("truth_lateral_error_m")


def test_a_run_without_some_topics_reports_what_it_skipped(tmp_path: Path, capsys) -> None:
    rec = RunRecorder(tmp_path / "thin")
    for i in range(10):
        rec.log_pose(tp.POSE.name, i * 0.1, 0.01 * i, 0.0, 0.0)
    rec.close()
    assert main(["report", str(tmp_path / "thin")]) == 0
    text = capsys.readouterr().out
    assert (tmp_path / "thin" / "report" / "trajectory.png").is_file()
    assert "skipped slips.png: no /slips" in text


def test_a_run_from_before_epoch_log_times_still_opens(tmp_path: Path, capsys) -> None:
    """Runs recorded before the clock rule logged run time itself, from 0, and had no
    rover_hil.clock metadata: they read as before."""
    from mcap.writer import Writer

    from rover_hil.telemetry.recorder import encode

    d = tmp_path / "old"
    d.mkdir()
    with open(d / "telemetry.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("rover_hil.PathErrors", "jsonschema", b"{}")
        ch = w.register_channel("/path/errors", "json", sid)
        for i in range(50):
            t_ns = i * 20_000_000
            w.add_message(ch, log_time=t_ns, publish_time=t_ns,
                          data=encode({"lateral_error_m": -0.001 * i, "heading_error_rad": 0.0,
                                       "s_m": 0.0}))  # fmt: skip
        w.finish()
    data = read_run(d)
    assert data.start_ns == 0 and data.topics["/path/errors"].t_s[-1] == pytest.approx(0.98)
    assert main(["report", str(d)]) == 0
    assert "errors from" in capsys.readouterr().out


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


def test_report_of_a_simulated_run_shows_ground_truth_and_drives_table(tmp_path, capsys) -> None:
    """The real bridge on the built-in simulator: report's table is the one drive printed,
    ground truth row included, and every plot is written."""
    run_dir = tmp_path / "run"
    assert main(["drive", "--duration", "3", "--out", str(run_dir)]) == 0
    drive_out = capsys.readouterr().out.splitlines()
    out = tmp_path / "report"
    assert main(["report", str(run_dir), "--out", str(out)]) == 0
    report_out = capsys.readouterr().out.splitlines()
    assert drive_out[3].startswith("ground truth")
    assert report_out[:5] == drive_out[:5]
    for name in PLOTS:
        assert (out / name).stat().st_size > 10_000, name
