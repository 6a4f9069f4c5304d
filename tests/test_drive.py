"""`rover-hil drive` end to end against the built-in simulator: real CANopen frames on a
python-can virtual bus, real serial frames, real rendered camera frames through OpenCV VO,
closed loop on simulated time. Each run is made once per module and shared by the tests."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rover_hil.cli import main
from rover_hil.telemetry.reader import read_run

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(600)

SUMMARY_KEYS = {
    "mode",
    "path",
    "slope_deg",
    "duration_s",
    "distance_error_m",
    "orientation_error_deg",
    "estimated",
    "final_pose",
    "loops",
    "faults",
    "exit_reason",
}


def drive(out: Path, *args: str) -> dict:
    """A run on the ideal simulator (the figures below were measured there)."""
    code = main(["drive", "--out", str(out), "--json", "--sim-profile", "ideal", *args])
    summary = json.loads((out / "summary.json").read_text())
    summary["_exit_code"] = code
    return summary


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The closed-loop runs the tests below judge, keyed by name (made lazily)."""
    cache: dict = {}
    base = tmp_path_factory.mktemp("drive")

    def get(name: str, *args: str) -> dict:
        if name not in cache:
            cache[name] = drive(base / name, *args)
            cache[name]["_dir"] = base / name
        return cache[name]

    return get  # type: ignore[return-value]


# The closed loop and the paper's baseline on 10 deg, on the shortest path that tells them
# apart (0.2 m, 22 and 18 s of rover time; the paper's 1 m took 113 s): without control the
# rover slides 54 mm downhill, with feedback it ends 0.7 mm from the path (measured).
SHORT_10DEG = ("--slope", "10", "--length", "0.2")


def test_feedback_on_10_deg_ends_on_the_path(runs) -> None:
    s = runs("feedback-short", "--mode", "feedback", *SHORT_10DEG)
    assert s["_exit_code"] == 0 and s["exit_reason"] == "path_end"
    assert SUMMARY_KEYS <= set(s)
    assert s["ground_truth"] is True and s["slope_deg"] == 10.0
    assert abs(s["final_pose"]["y"]) < 0.005
    assert abs(s["distance_error_m"]["final"]) < 0.005
    assert s["final_pose"]["x"] == pytest.approx(0.2, abs=0.01)
    for loop in ("sensor", "control"):
        timing = s["loops"][loop]
        assert set(timing) >= {"period_ms", "lateness_ms", "exec_ms", "overruns"}
        assert set(timing["exec_ms"]) == {"p50", "p99", "max"}
    assert s["loops"]["sensor"]["period_ms"] == pytest.approx(20.0)
    assert s["loops"]["control"]["period_ms"] == pytest.approx(200.0)


def test_same_seed_same_result_on_the_simulated_clock(runs) -> None:
    """Two runs with the same seed (camera and VO in the loop) agree to the last bit: the
    estimate in every sensor cycle, the truth and every command."""
    a, b = (runs(f"repeat-{i}", "--duration", "4", "--seed", "3") for i in (1, 2))
    for key in ("distance_error_m", "orientation_error_deg", "estimated", "final_pose"):
        assert a[key] == b[key], key
    ra, rb = read_run(a["_dir"]), read_run(b["_dir"])

    def content(m: dict) -> dict:  # Foxglove time stamps are wall-clock dates: runs differ
        return {k: v for k, v in m.items() if k != "timestamp"}

    for topic in ("/rover/pose", "/rover/ground_truth", "/vo", "/wheels/targets"):
        ma, mb = ra.topic(topic).messages, rb.topic(topic).messages
        assert len(ma) == len(mb) > 0, topic
        assert [content(m) for m in ma] == [content(m) for m in mb], topic
        assert np.array_equal(ra.topic(topic).t_s, rb.topic(topic).t_s), topic
    assert a["exit_reason"] == "duration" and a["duration_s"] == pytest.approx(4.0)
    c = runs("repeat-other-seed", "--duration", "4", "--seed", "4")
    assert c["estimated"] != a["estimated"]  # the seed does reach the sensors


def _field(out: Path, *args: str) -> dict:
    code = main(["drive", "--out", str(out), "--json", *args])  # field: the default profile
    summary = json.loads((out / "summary.json").read_text())
    summary["_exit_code"] = code
    return summary


def test_field_profile_same_seed_same_result_and_scored_by_motion_capture(tmp_path: Path) -> None:
    """The field profile (the default) is random per seed and deterministic within one: the
    sand, the bed, every drawn sensor error and the motion capture repeat bit for bit; the
    summary carries the exact and the motion-capture figures, and the table names both."""
    from rover_hil.commands.drive import format_table

    a, b = (_field(tmp_path / f"f{i}", "--duration", "3", "--seed", "3") for i in (1, 2))
    c = _field(tmp_path / "other", "--duration", "3", "--seed", "4")
    assert a["sim_profile"] == "field" and a["sim_soil"] == "toyoura-dense"
    for key in ("distance_error_m", "orientation_error_deg", "estimated", "motion_capture"):
        assert a[key] == b[key], key
    ra, rb = read_run(tmp_path / "f1"), read_run(tmp_path / "f2")

    def content(m: dict) -> dict:  # Foxglove time stamps are wall-clock dates: runs differ
        return {k: v for k, v in m.items() if k != "timestamp"}

    for topic in ("/rover/ground_truth", "/rover/mocap", "/estimator/input", "/wheels/targets"):
        ma, mb = ra.topic(topic).messages, rb.topic(topic).messages
        assert len(ma) == len(mb) > 0, topic
        assert [content(m) for m in ma] == [content(m) for m in mb], topic
    assert c["motion_capture"] != a["motion_capture"] and c["estimated"] != a["estimated"]
    mc = a["motion_capture"]
    assert mc["accuracy_m"] == 0.01 and mc["rate_hz"] == 30.0
    assert mc["samples"] == pytest.approx(3 * 30, abs=2)  # one error per new sample
    # Scored from the noisy samples: not the exact figures.
    assert mc["orientation_error_deg"]["rms"] != a["orientation_error_deg"]["rms"]
    text = format_table(a)
    assert "ground truth (exact)" in text and "motion capture 10 mm" in text
    assert "simulator profile field" in text


def test_no_control_slides_downhill(runs) -> None:
    s = runs("none-short", "--mode", "none", *SHORT_10DEG)
    assert s["exit_reason"] == "path_end"
    # The paper's baseline: steering 0, every wheel 0.3 rad/s; the rover slides down (54 mm
    # in 0.2 m measured, 31 mm rms), ten times farther than feedback ends from the path.
    assert s["final_pose"]["y"] <= -0.04
    assert s["distance_error_m"]["rms"] > 0.02
    fb = runs("feedback-short", "--mode", "feedback", *SHORT_10DEG)
    assert abs(fb["final_pose"]["y"]) < 0.1 * abs(s["final_pose"]["y"])


@pytest.mark.full  # a ranking of three full runs: make test-full
def test_merged_beats_both_when_the_model_is_right(runs) -> None:
    res = {m: runs(m, "--mode", m, "--slope", "10") for m in ("feedforward", "feedback", "merged")}
    rms = {m: s["distance_error_m"]["rms"] for m, s in res.items()}
    assert all(s["exit_reason"] == "path_end" for s in res.values())
    assert rms["merged"] < rms["feedback"] and rms["merged"] < rms["feedforward"], rms


def _abs_figures(s: dict) -> tuple[float, float, float, float]:
    """The paper's four error figures (Table 6), absolute: distance rms, final, orientation
    rms, final (ground truth)."""
    d, o = s["distance_error_m"], s["orientation_error_deg"]
    return abs(d["rms"]), abs(d["final"]), abs(o["rms"]), abs(o["final"])


def test_with_a_soil_mismatch_feedforward_drifts_uphill_and_feedback_corrects(runs) -> None:
    """The behaviour under the paper's model error, on the shortest run that shows it (0.2 m):
    the controller believes 'toyoura', the sand is 'toyoura-dense'. Feed-forward alone follows
    the wrong model uphill (measured y +26 mm here, +30 mm over 0.3 m; with the right soil
    -0.2 mm); feedback and merged, which see the error, stay on the path (0.2 and 0.02 mm). Their ranking is a statistic over seeds:
    test_merged_beats_both_with_a_soil_mismatch (make test-full)."""
    mm = ("--slope", "10", "--sim-soil", "toyoura-dense", "--length", "0.2")
    ff = runs("mm-short-feedforward", "--mode", "feedforward", *mm)
    assert ff["exit_reason"] == "path_end" and ff["sim_soil"] == "toyoura-dense"
    assert ff["final_pose"]["y"] > 0.015, ff["final_pose"]
    for mode in ("feedback", "merged"):
        s = runs(f"mm-short-{mode}", "--mode", mode, *mm)
        assert s["exit_reason"] == "path_end", s["exit_reason"]
        assert abs(s["final_pose"]["y"]) < 0.2 * ff["final_pose"]["y"], (mode, s["final_pose"])
        assert abs(s["distance_error_m"]["rms"]) < 0.2 * ff["distance_error_m"]["rms"], mode


@pytest.mark.full  # nine full runs, a mean over four seeds: make test-full
def test_merged_beats_both_with_a_soil_mismatch(runs) -> None:
    """The controller believes 'toyoura'; the simulated sand is 'toyoura-dense'. At 10 deg
    the feedback and merged errors are a fraction of a millimetre, the size of the visual
    odometry's drift, which changes with the sand texture: like the paper (Table 6, four
    runs each) the figures are the mean of four seeds (sensor noise and sand texture)."""
    mm = ("--slope", "10", "--sim-soil", "toyoura-dense")
    ff = runs("mm-feedforward", "--mode", "feedforward", *mm)
    assert ff["exit_reason"] == "path_end" and ff["sim_soil"] == "toyoura-dense"
    # Feed-forward alone follows the wrong model and drifts uphill (the paper's model error).
    assert ff["final_pose"]["y"] > 0.05
    mean = {}
    for mode in ("feedback", "merged"):
        figs = []
        for seed in range(4):
            s = runs(
                f"mm-{mode}-{seed}",
                *("--mode", mode, "--seed", str(seed), *mm),
                *("--set", f"sim.camera.texture_seed={seed}"),
            )
            assert s["exit_reason"] == "path_end" and s["sim_soil"] == "toyoura-dense"
            figs.append(_abs_figures(s))
        mean[mode] = [sum(col) / len(col) for col in zip(*figs, strict=True)]
    assert mean["merged"][0] < mean["feedback"][0], mean  # distance rms (the figure)
    assert mean["merged"][0] < 0.05 * abs(ff["distance_error_m"]["rms"]), mean
    # And the other three (measured, docs/control.md: 0.18 / 0.34 mm final, 0.14 / 0.16 deg
    # rms, 0.13 / 0.17 deg final, merged / feedback).
    for k, name in enumerate(("distance rms", "distance final", "orientation rms", "final")):
        assert mean["merged"][k] < mean["feedback"][k], (name, mean)


def test_arc_and_waypoint_paths_are_followed(runs, tmp_path: Path) -> None:
    # The same turn (0.27 rad) on half the path of the first version (0.4 m of r 1.5 m):
    # 17 s of rover time per run instead of 35.
    arc_args = ("--path", "arc", "--radius", "0.75", "--length", "0.2", "--slope", "5")
    arc = runs("arc", *arc_args)
    assert arc["exit_reason"] == "path_end" and arc["path"] == "arc"
    # Both pairs turn with the path (vd kappa, docs/control.md): measured 0.7 mm rms and
    # 0.8 mm at the end (0.5 / 0.6 mm on r 1.5 m over 0.4 m, where without that term eq 15
    # lagged 20 mm outward by the end).
    assert arc["distance_error_m"]["rms"] < 0.003
    assert abs(arc["distance_error_m"]["final"]) < 0.005
    assert math.radians(arc["final_pose"]["yaw_deg"]) == pytest.approx(0.2 / 0.75, abs=0.01)
    arc_m = runs("arc-merged", "--mode", "merged", *arc_args)
    assert arc_m["exit_reason"] == "path_end"
    assert abs(arc_m["distance_error_m"]["final"]) < 0.005
    # The arc turns left from heading 0: it ends at yaw 0.2 / 0.75 rad.
    assert math.radians(arc_m["final_pose"]["yaw_deg"]) == pytest.approx(0.2 / 0.75, abs=0.03)
    assert arc_m["distance_error_m"]["rms"] < arc["distance_error_m"]["rms"]
    wp = tmp_path / "wp.csv"
    wp.write_text("x_m,y_m\n0,0\n0.1,0\n0.2,0.015\n")  # measured 4.8 mm rms, 10 mm final
    s = runs("waypoints", "--path", "waypoints", "--waypoints", str(wp), "--slope", "5")
    assert s["exit_reason"] == "path_end" and s["path"] == "waypoints"
    assert s["distance_error_m"]["rms"] < 0.01
    assert abs(s["distance_error_m"]["final"]) < 0.02
    assert s["final_pose"]["x"] == pytest.approx(0.2, abs=0.01)


def test_the_collector_is_frozen_during_the_loops_only(monkeypatch, tmp_path: Path) -> None:
    """Bring-up objects are frozen out of the collector while the loops run (no full
    collection walks them mid-run), and given back afterwards."""
    import gc

    from rover_hil.commands import drive as drive_cmd

    seen: list[int] = []

    class Probe:
        def __init__(self, *args: object) -> None:
            pass

        def __call__(self, p: dict) -> None:
            seen.append(gc.get_freeze_count())

        def done(self) -> None:
            pass

    monkeypatch.setattr(drive_cmd, "_Progress", Probe)
    assert main(["drive", "--duration", "1", "--no-camera", "--out", str(tmp_path / "r")]) == 0
    assert seen and min(seen) > 1000  # every progress call saw the frozen bring-up objects
    assert gc.get_freeze_count() == 0


def test_realtime_sensor_loop_runs_while_the_controller_computes(monkeypatch, tmp_path) -> None:
    """In real time a slow controller update (a feed-forward re-plan takes tens of ms) runs
    off the event loop: the 50 Hz sensor steps go on meanwhile instead of waiting."""
    from rover_hil.runtime import bridge as bridge_mod
    from rover_hil.runtime import session as session_mod

    sensor_steps = [0]
    during: list[int] = []
    used: list[float] = []  # t_s of the estimate each update was given
    real_step = bridge_mod.Bridge._sensor_step

    async def counting_step(self, k: int, t: float) -> None:
        await real_step(self, k, t)
        sensor_steps[0] += 1

    real_make = session_mod.make_controller

    def slow_make(*args, **kwargs):
        ctl = real_make(*args, **kwargs)
        update = ctl.update

        def slow_update(est, path, dt):
            before = sensor_steps[0]
            used.append(est.t_s)
            time.sleep(0.1)  # five sensor periods
            during.append(sensor_steps[0] - before)
            return update(est, path, dt)

        ctl.update = slow_update
        return ctl

    monkeypatch.setattr(bridge_mod.Bridge, "_sensor_step", counting_step)
    monkeypatch.setattr(session_mod, "make_controller", slow_make)
    out = tmp_path / "r"
    code = main(["drive", "--realtime", "--duration", "2", "--no-camera", "--out", str(out)])
    assert code == 0
    assert len(during) >= 5
    # Inline, no sensor step could complete during an update: every entry would be 0.
    assert max(during) >= 2, during
    # The log names the estimate the command came from, not a newer one (replay uses it).
    # (The run may end during the last update: its command is never sent nor logged.)
    logged = [m["estimate_t_s"] for m in read_run(out).topics["/controller"].messages]
    assert len(used) - len(logged) in (0, 1) and logged == used[: len(logged)]


def test_table_shows_sub_millimetre_errors() -> None:
    from rover_hil.commands.drive import format_table

    errs = {"distance_error_m": {"rms": 0.00026, "final": -0.00018}}
    errs["orientation_error_deg"] = {"rms": 0.23, "final": 0.21}
    head = {"path_length_m": 1.0, "mode": "merged", "path": "straight", "slope_deg": 10.0}
    head |= {"duration_s": 116.3, "exit_reason": "path_end", "ground_truth": True}
    lines = format_table({**head, **errs, "estimated": errs}).splitlines()
    assert lines[0] == "mode merged, path straight 1 m, slope 10 deg, 116.3 s, exit: path_end"
    truth = lines[3].split()
    assert truth[:2] == ["ground", "truth"]
    # orientation rms, final; distance rms, final, each with its % (of pi/2, of the length)
    assert truth[2] == "0.23" and truth[10] == "0.0003" and truth[11:13] == ["(", "0.03"]
    assert truth[14] == "-0.0002" and lines[4].startswith("estimate")


def test_run_directory_holds_every_file(runs) -> None:
    s = runs("feedback-short", "--mode", "feedback", *SHORT_10DEG)
    d: Path = s["_dir"]
    for name in ("summary.json", "config.yaml", "telemetry.mcap", "can.log"):
        assert (d / name).stat().st_size > 0, name
    data = read_run(d, topics=["/rover/pose", "/rover/ground_truth", "/wheels/targets"])
    assert data.complete
    # Every cycle of the run: the truth at the sensor rate (50 Hz), the targets at 5 Hz.
    assert len(data.topics["/rover/ground_truth"].messages) == pytest.approx(
        50 * s["duration_s"], abs=2
    )
    assert len(data.topics["/wheels/targets"].messages) == pytest.approx(5 * s["duration_s"], abs=2)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--path", "arc"], "--path arc needs --radius M"),
        (["--path", "waypoints"], "--path waypoints needs --waypoints FILE"),
        (
            ["--path", "waypoints", "--waypoints", "/nonexistent.csv"],
            "--waypoints /nonexistent.csv: cannot read",
        ),
        (["--slope", "80"], "--slope 80.0: must be within -45..45 deg"),
        (["--speed", "-1"], "--speed -1.0: must be > 0 m/s"),
        (["--inject", "melt:1@2"], "--inject melt:1@2: unknown fault kind 'melt'"),
        (["--bus", "moon"], "config/bus/moon.yaml: file not found"),
        (["--soil", "clay"], "config/soil/clay.yaml: file not found"),
        (["--duration", "0"], "--duration 0.0: must be > 0 s"),
        # --set after the command is the same option as before it.
        (["--set", "moon.x=1"], "--set moon.x=1: unknown section 'moon'"),
        (["--set", "control.merged.heading_integral_gain=-1"], "heading_integral_gain"),
        (
            ["--set", "drives.quick_stop_option_code=5"],
            "quick_stop_option_code: must be one of 2, 6 (got 5)",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    args: list[str], message: str, tmp_path: Path, monkeypatch, capsys
) -> None:
    """In this process (cli.main, what the command runs): a traceback would fail the test;
    the command as its own process is checked below, once."""
    monkeypatch.chdir(ROOT)  # the messages name config/... relative to the working directory
    assert main(["drive", "--out", str(tmp_path / "x"), *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in lines[0]
    assert message in lines[0]
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_bad_input_to_the_command_process_is_one_line_and_exit_2(tmp_path: Path) -> None:
    """The same through `python -m rover_hil.cli`: its exit status, and nothing else on
    stderr (no import-time warning or traceback of the process itself)."""
    for args, message in (
        (["--slope", "80"], "--slope 80.0: must be within -45..45 deg"),
        (["--bus", "moon"], "config/bus/moon.yaml: file not found"),
    ):
        r = subprocess.run(
            [sys.executable, "-m", "rover_hil.cli", "drive", "--out", str(tmp_path / "x"), *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
        )
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in r.stderr
        assert message in lines[0]


def _poses_written(out: Path) -> int:
    """Poses already readable in a run's telemetry file (a file still being written reads up
    to its last complete chunk)."""
    if not (out / "telemetry.mcap").exists():
        return 0
    try:
        return len(read_run(out, topics=["/rover/pose"]).topics["/rover/pose"].messages)
    except Exception:  # not a single complete chunk yet
        return 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_safely_and_finalises_every_file(sig: signal.Signals, tmp_path: Path) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rover_hil.cli",
            "drive",
            "--realtime",
            "--duration",
            "60",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    # Signal once the run is under way: telemetry flowing, 60 poses written (an event, not a
    # wall-clock guess: on a busy host bring-up alone can take seconds). The hang guard only
    # ends a wait that nothing ends.
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and _poses_written(out) < 60:
        time.sleep(0.2)
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 1, stderr
    assert "Traceback" not in stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["exit_reason"] == "signal" and sig.name in s["exit_detail"]
    data = read_run(out, topics=["/rover/pose"])
    assert data.complete  # MCAP footer written: the file was finalised
    assert len(data.topics["/rover/pose"].messages) > 50
    assert (out / "can.log").stat().st_size > 0
    assert "exit: signal" in stdout


def test_a_simulator_that_fails_to_start_leaves_no_bus_open(monkeypatch) -> None:
    """builtin_sim_io (drive and bench): the far end's bus is shut if the simulator cannot
    be built or started, and the error reaches the caller unchanged."""
    import asyncio

    from drivers import can_bus
    from rover_hil import backends
    from rover_hil import config as config_mod

    opened = []
    real_open = can_bus.open_bus

    def recording_open(bus_cfg, **kw):
        bus = real_open(bus_cfg, **kw)
        opened.append(bus)
        return bus

    monkeypatch.setattr(can_bus, "open_bus", recording_open)

    def failing_factory(*args, **kwargs):
        raise RuntimeError("simulator broke")

    async def enter() -> None:
        async with backends.builtin_sim_io(config_mod.load(), factory=failing_factory):
            pass

    with pytest.raises(RuntimeError, match="simulator broke"):
        asyncio.run(enter())
    assert len(opened) == 1 and opened[0]._is_shutdown


def test_table_of_a_run_off_the_simulator_prints() -> None:
    """Off the built-in simulator slope_deg is null (and so is a figure nobody measured):
    the table says so instead of ending the run in a traceback."""
    from rover_hil.commands.drive import format_table

    nan_block = {
        "distance_error_m": {"rms": None, "final": None},
        "orientation_error_deg": {"rms": 0.5, "final": None},
    }
    s = {"path_length_m": 1.0, "mode": "feedback", "path": "straight", "slope_deg": None}
    s |= {"duration_s": 5.0, "exit_reason": "duration", "ground_truth": False}
    lines = format_table({**s, **nan_block, "estimated": nan_block}).splitlines()
    assert lines[0] == "mode feedback, path straight 1 m, slope not known, 5.0 s, exit: duration"
    assert lines[3].startswith("estimate") and lines[3].count("n/a") == 3
    assert "0.50" in lines[3]


def test_the_vo_settings_of_the_config_reach_the_running_system(runs, tmp_path: Path) -> None:
    """--set sensors.vo.min_inliers=1000 (more windows than the grid has) rejects every
    increment of the run: the VO settings are the ones the VO worker uses. The same run
    without it (the same-seed test's) rejects none."""
    s = drive(
        tmp_path / "r", "--duration", "1.5", "--seed", "3", "--set", "sensors.vo.min_inliers=1000"
    )
    assert s["vo"]["frames"] > 10 and s["vo"]["rejected"] == s["vo"]["frames"]
    ok = runs("repeat-1", "--duration", "4", "--seed", "3")
    assert ok["vo"]["frames"] > 10 and ok["vo"]["rejected"] == 0
