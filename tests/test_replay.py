"""`rover-hil replay`: open-loop replay of real recorded runs (built-in simulator, lockstep and
wall clock) against their logged wheel commands."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from rover_hil import config as config_mod
from rover_hil import validate
from rover_hil.cli import main
from rover_hil.control.paths import ArcPath, PolylinePath, StraightPath
from rover_hil.telemetry import RunRecorder, read_run
from rover_hil.telemetry.replay import (
    ReplayInputError,
    path_from_run,
    path_from_spec,
    replay,
    sensor_frame,
)

ROOT = Path(__file__).resolve().parent.parent
EXE = ROOT / ".venv" / "bin" / "rover-hil"


def _drive(out: Path, *extra: str) -> Path:
    rc = main(["drive", "--out", str(out), "--json", *extra])
    assert rc == 0, f"drive {extra} failed"
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("replay")
    return {
        "feedback": _drive(base / "feedback", "--duration", "4"),
        "merged_arc": _drive(
            base / "merged_arc",
            "--duration",
            "2",
            "--mode",
            "merged",
            "--path",
            "arc",
            "--radius",
            "1.5",
        ),  # fmt: skip
        "realtime": _drive(base / "realtime", "--duration", "2", "--realtime"),
    }


def _replay_json(
    capsys: pytest.CaptureFixture[str], run_dir: Path, *extra: str, pre: tuple[str, ...] = ()
) -> tuple[int, dict]:
    """`rover-hil [pre] replay RUN_DIR [extra] --json`: exit code and the parsed report."""
    capsys.readouterr()
    rc = main([*pre, "replay", str(run_dir), *extra, "--json"])
    return rc, json.loads(capsys.readouterr().out)


def _logged(run_dir: Path, topic: str, key: str) -> np.ndarray:
    return read_run(run_dir, {topic}).topics[topic].array(key)


# --------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("name", ["feedback", "merged_arc", "realtime"])
def test_unchanged_controller_replays_exactly(runs, capsys, name) -> None:
    run_dir = runs[name]
    rc, rep = _replay_json(capsys, run_dir)
    targets = _logged(run_dir, "/wheels/targets", "steering_rad")
    frames = read_run(run_dir, {"/estimator/input"}).topics["/estimator/input"]
    assert rc == 0
    assert rep["identical"] is True
    assert rep["ticks_compared"] == len(targets) > 5
    assert rep["sensor_frames"] == len(frames)
    assert rep["association"] == "estimate_t_s"
    assert rep["first_exceeding"] is None and rep["ticks_exceeding"] == 0
    # Bit for bit, not merely within the tolerance.
    for q in ("steering_rad", "wheel_rate_rad_s"):
        assert rep["max_abs_diff"][q] == [0.0] * 4
        assert all(t[f"max_abs_diff_{q}"] == 0.0 for t in rep["ticks"])


def test_json_keys(runs, capsys) -> None:
    _, rep = _replay_json(capsys, runs["feedback"])
    assert set(rep) >= {
        "run_dir", "mode", "logged_mode", "identical", "ticks_compared", "ticks_exceeding",
        "sensor_frames", "association", "tolerance", "max_abs_diff", "first_exceeding",
        "ticks", "notes",
    }  # fmt: skip
    assert rep["mode"] == rep["logged_mode"] == "feedback"
    assert rep["tolerance"] == {"steering_rad": 1e-9, "wheel_rate_rad_s": 1e-9}
    tick = rep["ticks"][3]
    assert set(tick) == {
        "t_s", "estimate_t_s", "max_abs_diff_steering_rad", "max_abs_diff_wheel_rate_rad_s",
        "exceeds",
    }  # fmt: skip
    # Lockstep: the control step at t runs after the sensor step at t, whose estimate has
    # integrated k + 1 frames (the frame at t = 0 included): estimate time t + 1 / sensor_hz.
    assert tick["estimate_t_s"] == pytest.approx(tick["t_s"] + 0.02, abs=1e-9)


def test_text_output_identical(runs, capsys) -> None:
    capsys.readouterr()
    assert main(["replay", str(runs["feedback"])]) == 0
    out = capsys.readouterr().out
    assert "identical within tolerance" in out
    assert "20 control ticks compared, 201 sensor frames" in out


# --------------------------------------------------------------------------- differences
def test_changed_gain_reports_differences(runs, capsys) -> None:
    run_dir = runs["feedback"]
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    k1 = cfg["control"]["gains"]["k1"]
    gain = ("--set", f"control.gains.k1={k1 * 3 + 0.1}")
    rc, rep = _replay_json(capsys, run_dir, pre=gain)
    assert rc == 1
    assert rep["identical"] is False and rep["ticks_exceeding"] > 0
    first = rep["first_exceeding"]
    assert first is not None and first["quantity"] in ("steering_rad", "wheel_rate_rad_s")
    assert abs(first["replayed"] - first["logged"]) == pytest.approx(first["abs_diff"])
    assert first["abs_diff"] > 1e-9
    # Every tick before the first reported one is identical; the reported one is over.
    before = [t for t in rep["ticks"] if t["t_s"] < first["t_s"]]
    assert all(not t["exceeds"] for t in before)
    assert rep["ticks"][first["tick"]]["exceeds"]
    # The same change within a loose enough tolerance is no difference.
    loose = max(max(v) for v in rep["max_abs_diff"].values()) * 2
    rc2, rep2 = _replay_json(capsys, run_dir, "--tolerance", repr(loose), pre=gain)
    assert rc2 == 0 and rep2["identical"] and rep2["tolerance"]["steering_rad"] == loose
    # Per-quantity tolerance: loose on steering only still fails on the wheel rates.
    assert max(rep["max_abs_diff"]["wheel_rate_rad_s"]) > 1e-9  # k1 acts on the rates too
    rc3, _ = _replay_json(capsys, run_dir, "--steering-tol", repr(loose), pre=gain)
    assert rc3 == 1


def test_other_mode_differs_by_the_logged_command(runs, capsys) -> None:
    """--mode none commands steering 0 everywhere: the difference per wheel is exactly the
    largest logged steering angle of that wheel."""
    run_dir = runs["feedback"]
    rc, rep = _replay_json(capsys, run_dir, "--mode", "none")
    assert rc == 1 and rep["mode"] == "none" and rep["logged_mode"] == "feedback"
    steer = _logged(run_dir, "/wheels/targets", "steering_rad")
    assert rep["max_abs_diff"]["steering_rad"] == list(np.max(np.abs(steer), axis=0))
    assert any("differences expected" in n for n in rep["notes"])


def test_table_names_first_difference(runs, capsys) -> None:
    capsys.readouterr()
    rc = main(["--set", "control.gains.k2=5", "replay", str(runs["feedback"])])
    out = capsys.readouterr().out
    assert rc == 1
    assert "first difference over tolerance: tick" in out and "ticks differ" in out


# --------------------------------------------------------------------------- run directories
def test_killed_run_without_summary(runs, tmp_path, capsys) -> None:
    """A run killed before summary.json: the straight path comes from /path."""
    d = tmp_path / "killed"
    shutil.copytree(runs["feedback"], d)
    (d / "summary.json").unlink()
    rc, rep = _replay_json(capsys, d)
    assert rc == 0 and rep["max_abs_diff"]["steering_rad"] == [0.0] * 4
    assert any("summary.json" in n for n in rep["notes"])


def test_real_bus_like_run_without_ground_truth(runs, tmp_path, capsys) -> None:
    """A wall-clock run directory holding only what a real bus gives (no ground truth, no
    simulator fields in the summary) replays exactly."""
    src = read_run(runs["realtime"])
    assert src.summary["clock"] == "wall"
    d = tmp_path / "realbus"
    rec = RunRecorder(d, flush_interval_s=0.1)
    rec.write_config(src.config)
    for topic in ("/path", "/estimator/input", "/wheels/targets", "/controller"):
        td = src.topics[topic]
        for t, m in zip(td.t_s.tolist(), td.messages, strict=True):
            rec.log(topic, t, m)
    summary = {k: v for k, v in src.summary.items() if k not in ("final_pose",)}
    summary.update(ground_truth=False, slope_deg=None, sim_soil=None, seed=None)
    rec.write_summary(summary)
    rec.close()
    assert "/rover/ground_truth" not in read_run(d).topics
    rc, rep = _replay_json(capsys, d)
    assert rc == 0 and rep["identical"]
    assert rep["max_abs_diff"]["wheel_rate_rad_s"] == [0.0] * 4


def _one_line_error(argv: list[str]) -> str:
    p = subprocess.run([str(EXE), *argv], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


def test_exit_codes_subprocess(runs, tmp_path) -> None:
    p = subprocess.run(
        [str(EXE), "replay", str(runs["feedback"])], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 0, p.stderr
    assert "no such run directory" in _one_line_error(["replay", str(tmp_path / "nope")])
    bad = tmp_path / "corrupt"
    shutil.copytree(runs["feedback"], bad)
    (bad / "telemetry.mcap").write_bytes(b"this is not an mcap file")
    assert "not an MCAP file" in _one_line_error(["replay", str(bad)])


def test_bad_run_directories_exit_2(runs, tmp_path, capsys) -> None:
    src = runs["feedback"]
    # No config.yaml.
    d1 = tmp_path / "noconfig"
    shutil.copytree(src, d1)
    (d1 / "config.yaml").unlink()
    # A recorded value that fails validation: the error names the key.
    d2 = tmp_path / "badconfig"
    shutil.copytree(src, d2)
    cfg = yaml.safe_load((d2 / "config.yaml").read_text())
    cfg["control"]["gains"]["k3"] = -1.0
    (d2 / "config.yaml").write_text(yaml.safe_dump(cfg))
    # Not a run directory at all.
    d3 = tmp_path / "empty"
    d3.mkdir()
    # A run without /estimator/input.
    d4 = tmp_path / "noinput"
    rec = RunRecorder(d4, flush_interval_s=0.1)
    rec.write_config(yaml.safe_load((src / "config.yaml").read_text()))
    rec.log("/wheels/targets", 0.0, {"steering_rad": [0.0] * 4, "wheel_rate_rad_s": [0.0] * 4})
    rec.close()
    expect = {
        d1: "config.yaml",
        d2: "control.gains.k3: must be >= 0",
        d3: "not a run directory",
        d4: "no /estimator/input",
    }
    for d, text in expect.items():
        capsys.readouterr()
        assert main(["replay", str(d)]) == 2, d
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0], (d, err)
    capsys.readouterr()
    assert main(["--set", "control.nosuch.key=1", "replay", str(src)]) == 2
    assert main(["replay", str(src), "--tolerance", "-1"]) == 2


def test_corrupt_message_names_topic_and_time(runs) -> None:
    data = read_run(runs["feedback"])
    cfg = config_mod.from_dict(data.config, "config.yaml")
    path = path_from_run(data.summary, None)
    td = data.topics["/estimator/input"]
    frames = list(zip(td.t_s.tolist(), td.messages, strict=True))
    frames[7] = (frames[7][0], {**frames[7][1], "wheel_rate_rad_s": [0.1, 0.2, None, 0.3]})
    tg = data.topics["/wheels/targets"]
    targets = list(zip(tg.t_s.tolist(), tg.messages, strict=True))
    with pytest.raises(ReplayInputError, match=r"/estimator/input at t = 0\.140 s: wheel_rate"):
        replay(cfg, path, frames, targets, mode="feedback")


# --------------------------------------------------------------------------- pieces
def test_schedule_association_without_estimate_t_s(runs) -> None:
    """Runs recorded before /controller carried estimate_t_s: on the simulated clock the
    lockstep schedule (control after the sensor step of the same time) is exact too."""
    data = read_run(runs["merged_arc"])
    cfg = config_mod.from_dict(data.config, "config.yaml")

    def msgs(topic: str, drop: str | None = None) -> list:
        td = data.topics[topic]
        return [
            (t, {k: v for k, v in m.items() if k != drop})
            for t, m in zip(td.t_s.tolist(), td.messages, strict=True)
        ]

    rep = replay(
        cfg,
        path_from_run(data.summary, None),
        msgs("/estimator/input"),
        msgs("/wheels/targets"),
        msgs("/controller", drop="estimate_t_s"),
    )
    assert rep.association == "schedule" and rep.mode == "merged"
    assert rep.identical and float(np.max(rep.max_abs("steering_rad"))) == 0.0


def test_path_specs_round_trip() -> None:
    paths = [
        StraightPath(1.5, (0.2, -0.1), 0.3),
        ArcPath(2.0, 1.0, left=False, start=(0.5, 0.0), heading_rad=0.1),
        PolylinePath([(0.0, 0.0), (0.3, 0.0), (0.5, 0.1)]),
    ]
    for p in paths:
        q = path_from_spec(json.loads(json.dumps(p.describe())))
        assert type(q) is type(p) and q.length_m == p.length_m
        for x, y in ((0.1, 0.05), (0.4, -0.2), (1.0, 0.3)):
            assert q.closest(x, y) == p.closest(x, y)
    with pytest.raises(ReplayInputError, match="radius_m"):
        path_from_spec({"kind": "ArcPath", "length_m": 1.0})
    with pytest.raises(ReplayInputError, match="cannot rebuild the path"):
        path_from_run({"path": "arc"}, np.array([[0.0, 0.0], [0.1, 0.01]]))


def test_sensor_frame_parsing() -> None:
    msg = {
        "dt_s": 0.02,
        "steering_rad": [0.1, 0.2, 0.3, 0.4],
        "wheel_rate_rad_s": [1.0, 1.0, 1.0, 1.0],
        "gyro_yaw_rate_rad_s": None,
        "roll_rad": 0.17,
        "pitch_rad": -0.01,
        "vo": {"dx_m": 1e-3, "dy_m": 0.0, "dyaw_rad": 0.0, "confidence": 0.9, "ok": True,
               "span_s": 0.0333},
    }  # fmt: skip
    f = sensor_frame(msg, "x")
    assert f.gyro_yaw_rate_rad_s is None and f.vo is not None and f.vo.span_s == 0.0333
    assert f.steering_rad.tolist() == msg["steering_rad"]
    with pytest.raises(ReplayInputError, match="x: vo.ok"):
        sensor_frame({**msg, "vo": {**msg["vo"], "ok": 1}}, "x")
    with pytest.raises(ReplayInputError, match="steering_rad must be a list of 4"):
        sensor_frame({**msg, "steering_rad": [0.0] * 3}, "x")
    with pytest.raises(ReplayInputError, match="dt_s missing"):
        sensor_frame({k: v for k, v in msg.items() if k != "dt_s"}, "x")
    # Stale drive feedback is part of the estimator's input: replay gives it back.
    assert f.feedback_fresh is None
    stale = sensor_frame({**msg, "feedback_fresh": [True, False, True, True]}, "x")
    assert stale.feedback_fresh == (True, False, True, True)
    with pytest.raises(ReplayInputError, match="feedback_fresh"):
        sensor_frame({**msg, "feedback_fresh": [1, 0, 1, 1]}, "x")


def test_config_from_dict_round_trip(config_dir) -> None:
    cfg = config_mod.load(config_dir)
    again = config_mod.from_dict(yaml.safe_load(yaml.safe_dump(cfg.to_dict())), "c.yaml")
    assert again == cfg
    changed = config_mod.from_dict(cfg.to_dict(), "c.yaml", ["control.gains.k1=0.25"])
    assert changed.control.gains.k1 == 0.25 and changed.rover == cfg.rover
    with pytest.raises(validate.ConfigError, match="c.yaml: rover: missing section"):
        config_mod.from_dict({k: v for k, v in cfg.to_dict().items() if k != "rover"}, "c.yaml")
    # The error names the option that gave the value, beside the recorded file.
    with pytest.raises(
        validate.ConfigError,
        match=r"^c.yaml \(with --set control.loops.control_hz=7\): loops.control_hz: sensor_hz "
        "must be a whole multiple",
    ):
        config_mod.from_dict(cfg.to_dict(), "c.yaml", ["control.loops.control_hz=7"])
