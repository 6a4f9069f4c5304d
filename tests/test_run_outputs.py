"""Outputs a user can trust (issue 17): unique run directories, recovery after SIGKILL,
clocks that line can.log and the MCAP up, honest exit codes and console lines, saturation
counted per limit, warnings before the rover moves, one line instead of a traceback."""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rover_hil.cli import main
from rover_hil.errors import UsageError
from rover_hil.telemetry.reader import read_can_log, read_mcap, read_run
from rover_hil.telemetry.rundir import create_run_dir

ROOT = Path(__file__).resolve().parent.parent
CLI = str(ROOT / ".venv" / "bin" / "rover-hil")
# faulthandler: a child that dies of a signal (one SIGSEGV of an early-interrupted drive at
# load 4-8, round 5, with nothing on stderr) leaves its threads' Python stacks in the failure.
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT), "PYTHONFAULTHANDLER": "1"}
pytestmark = pytest.mark.timeout(600)


def _drive(out: Path, *args: str) -> tuple[int, dict]:
    # The ideal simulator: the saturation and warnings below were measured there.
    code = main(["drive", "--out", str(out), "--sim-profile", "ideal", *args])
    return code, json.loads((out / "summary.json").read_text())


def _stderr_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


# --------------------------------------------------------------------------- run directories
def test_run_directories_are_created_exclusively(tmp_path: Path) -> None:
    now = datetime(2026, 12, 12, 8, 15, 0, tzinfo=UTC)
    a = create_run_dir(None, "feedback", root=tmp_path / "runs", now=now)
    b = create_run_dir(None, "feedback", root=tmp_path / "runs", now=now)
    assert a.name == "20261212T081500Z-feedback" and b.name == "20261212T081500Z-feedback-2"
    with pytest.raises(UsageError, match="exists already"):
        create_run_dir(a, "feedback")
    (a / "summary.json").write_text("{}")
    (a / "notes.txt").write_text("mine")
    assert create_run_dir(a, "feedback", force=True) == a
    assert not (a / "summary.json").exists() and (a / "notes.txt").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(UsageError, match="not a directory"):
        create_run_dir(tmp_path / "file", "feedback", force=True)
    with pytest.raises(UsageError, match="cannot create"):
        create_run_dir(Path("/proc/rover-hil-run"), "feedback")


def test_two_drives_in_the_same_second_get_two_run_directories(tmp_path: Path) -> None:
    """Both with the default --out, started together; repeated until they did pick their
    directory in the same second (the collision case)."""
    for attempt in range(5):
        cwd = tmp_path / f"try{attempt}"
        cwd.mkdir()
        cmd = [CLI, "drive", "--duration", "1", "--no-camera", "--json"]
        procs = [
            subprocess.Popen(cmd, cwd=cwd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)
        ]  # fmt: skip
        outs = [p.communicate(timeout=300) for p in procs]
        assert [p.returncode for p in procs] == [0, 0], [e.splitlines()[-3:] for _, e in outs]
        dirs = [Path(json.loads(o)["run_dir"]) for o, _ in outs]
        stamps = {d.name.split("-")[0] for d in dirs}
        if len(stamps) == 1:
            break
    else:
        pytest.skip("the two drives never chose their directory in the same second")
    assert dirs[0] != dirs[1]
    assert sorted(d.name for d in dirs)[1].endswith("-feedback-2")
    for d in dirs:
        full = cwd / d
        with open(full / "telemetry.mcap", "rb") as f:
            assert sum(1 for _ in make_reader(f).iter_messages()) > 100
        s = json.loads((full / "summary.json").read_text())
        assert s["exit_reason"] == "duration"
        # each can.log is one run's, not two interleaved: one SYNC per sensor cycle (and a
        # few from the safe stop)
        frames = read_can_log(full / "can.log")
        cycles = s["loops"]["sensor"]["cycles"]
        assert cycles <= sum(f.arbitration_id == 0x080 for f in frames) < cycles + 20


def test_existing_out_is_refused_unless_force(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    out.mkdir()
    assert main(["drive", "--out", str(out), "--duration", "0.2", "--no-camera"]) == 2
    assert "exists already" in capsys.readouterr().err
    code, s = _drive(out, "--duration", "0.2", "--no-camera", "--force")
    assert code == 0 and s["exit_reason"] == "duration"


# --------------------------------------------------------------------------- recovery
def test_recover_a_drive_killed_with_sigkill(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    p = subprocess.Popen(
        [CLI, "drive", "--out", str(out)], env=ENV,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    mcap_path = out / "telemetry.mcap"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (
        not mcap_path.exists() or mcap_path.stat().st_size < 300_000
    ):
        time.sleep(0.2)
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    assert not (out / "summary.json").exists()
    # The standard reader gets nothing out of the cut file.
    with open(mcap_path, "rb") as f:
        try:
            standard = sum(1 for _ in make_reader(f).iter_messages())
        except Exception:  # noqa: BLE001 - any failure is "nothing readable"
            standard = 0
    assert standard == 0
    survived = read_mcap(mcap_path)
    assert not survived.complete and len(survived.records) > 1000

    assert main(["recover", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"{len(survived.records)} messages" in said and "telemetry.mcap.cut" in said
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages()) == len(survived.records)
        assert reader.get_summary().chunk_indexes  # indexed
    assert (out / "telemetry.mcap.cut").stat().st_size == survived.size_bytes
    data = read_run(out)
    assert data.complete and data.recovered is not None
    assert data.topics["/rover/pose"].t_s[0] == 0.0  # run time kept

    assert main(["report", str(out)]) == 0
    assert "recovered by `rover-hil recover`" in capsys.readouterr().out
    assert main(["replay", str(out)]) in (0, 1)
    assert "recovered by `rover-hil recover`" in capsys.readouterr().out
    assert main(["recover", str(out)]) == 2  # finalised now: nothing to recover
    assert "nothing to recover" in capsys.readouterr().err


# --------------------------------------------------------------------------- clocks
@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("clock") / "sim"
    assert main(["drive", "--out", str(out), "--duration", "2", "--no-camera"]) == 0
    return out


def _syncs(run_dir: Path) -> np.ndarray:
    """can.log times [epoch ns] of the SYNC frames (COB-ID 0x080)."""
    ts = [m.timestamp for m in read_can_log(run_dir / "can.log") if m.arbitration_id == 0x080]
    return np.round(np.asarray(ts) * 1e9).astype(np.int64)


def test_simulated_run_logs_epoch_times_and_maps_them_to_can_log(sim_run: Path) -> None:
    data = read_run(sim_run)
    summ = json.loads((sim_run / "summary.json").read_text())
    start = summ["time"]["wall_start_ns"]
    assert data.start_ns == start == int(data.clock["start_ns"])
    assert data.clock["clock"] == "simulated"
    assert abs(start - time.time_ns()) < 600e9  # an epoch time (Foxglove shows today)
    # raw log times: the recorded start plus simulated time, exactly
    mcap = read_mcap(sim_run / "telemetry.mcap")
    t_pose = [t for topic, _, t, _ in mcap.records if topic == "/rover/pose"]
    assert t_pose[0] == start and t_pose[1] == start + 20_000_000
    # the documented rule: a can.log frame belongs to the sensor cycle whose /clock
    # wall_time_ns is the last one at or before the frame's time
    clock = data.topics["/clock"]
    wall = np.array(clock.strings("wall_time_ns"), dtype=np.int64)  # ints: float64 has 53 bits
    assert np.all(np.diff(wall) > 0) and len(wall) == 101
    syncs = _syncs(sim_run)
    cycle = np.searchsorted(wall, syncs + 1000, side="right") - 1  # 1 us: can.log's rounding
    in_run = cycle[(cycle >= 0) & (cycle < len(wall) - 1)]
    counts = np.bincount(in_run, minlength=len(wall) - 1)
    assert np.all(counts == 1), counts  # one SYNC per cycle, in its own cycle
    # the summary's 1 Hz sim-to-wall samples are /clock's
    samples = dict((round(t, 6), w) for t, w in summ["time"]["sim_to_wall"])
    for t, w in zip(clock.t_s, wall, strict=True):
        if round(t, 6) in samples:
            assert samples[round(t, 6)] == w


def test_real_time_log_times_are_wall_clock_times(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    assert main(["drive", "--out", str(out), "--realtime", "--duration", "1.5", "--no-camera"]) == 0
    data = read_run(out)
    assert data.clock["clock"] == "wall"
    clock = data.topics["/clock"]
    log_ns = data.start_ns + np.round(clock.t_s * 1e9).astype(np.int64)
    wall = np.array(clock.strings("wall_time_ns"), dtype=np.int64)
    late_ms = (wall - log_ns) / 1e6  # the cycle woke this long after its deadline
    # ... which the loop measured itself (/loops/timing): the log time is the cycle's wall
    # deadline, whatever the lateness a busy host causes (a fixed bound failed at load 9).
    timing = data.topics["/loops/timing"]
    lateness = {
        round(float(t), 6): m["lateness_ms"]
        for t, m in zip(timing.t_s, timing.messages, strict=True)
        if m["loop"] == "sensor"
    }
    # (The cycle that ends the run is not in /loops/timing: it never finished.)
    both = [i for i, t in enumerate(clock.t_s) if round(float(t), 6) in lateness]
    measured = np.array([lateness[round(float(clock.t_s[i]), 6)] for i in both])
    assert len(both) >= len(clock.t_s) - 1 > 5  # a busy host skips deadlines (19 of 76 seen)
    assert np.median(np.abs(late_ms[both] - measured)) < 1.0
    syncs = _syncs(out)
    near = syncs[(syncs >= wall[0]) & (syncs <= wall[-1])]
    gap_ms = (near[:, None] - wall[None, :]) / 1e6
    nearest = np.min(np.abs(gap_ms), axis=1)  # each SYNC goes out as its cycle starts
    assert len(near) > 5 and np.median(nearest) < 1.0


# --------------------------------------------------------------------------- exit codes, lines
def test_console_last_line_says_why_the_run_ended(tmp_path: Path, capsys) -> None:
    out = tmp_path / "stop"
    code, s = _drive(out, "--duration", "6", "--no-camera", "--inject", "drop-node:3@0.5")
    text = capsys.readouterr().out.strip().splitlines()
    assert code == 1 and s["exit_reason"] == "heartbeat_lost"
    assert text[-1].startswith("run ended (heartbeat_lost, exit code 1): safety stop: a drive's")
    assert "node 3" in text[-1]


def test_json_output_names_the_run_directory(tmp_path: Path, capsys) -> None:
    out = tmp_path / "j"
    assert main(["drive", "--out", str(out), "--duration", "0.4", "--no-camera", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["run_dir"] == str(out)
    assert captured.err.strip().splitlines()[-1].startswith("run ended (duration, exit code 0)")


def test_saturation_is_counted_per_limit_and_named(tmp_path: Path, capsys) -> None:
    """At 10 deg feedback asks for more than the 30 deg steering limit at the start; the
    summary counts it per limit (controllers report info["clamps"]), the console warns,
    and a run ending far from the path (here: a tight threshold) names the limit."""
    out = tmp_path / "sat"
    code, s = _drive(out, "--duration", "3", "--set", "control.warnings.far_from_path_m=0.0001")
    err = capsys.readouterr().err
    assert code == 0 and "clamped_targets" not in s
    cl = s["clamped"]
    assert cl["control_steps"] == 15
    steer = cl["limits"]["steering_max_deg"]
    assert steer["steps"] > 0 and steer["share"] == round(steer["steps"] / 15, 4)
    assert sum(steer["wheel_steps"]) >= steer["steps"]
    assert "steering angle limit (30 deg) clamped the command" in err
    far = next(w for w in s["warnings"] if "from the path" in w)
    assert "saturated: steering angle limit" in far and far in err
    ctl = read_run(out).topics["/controller"]
    assert sum(len(c) for c in ctl.strings("clamps")) >= steer["steps"]


def test_library_log_lines_stay_off_the_console(tmp_path: Path, monkeypatch, capsys) -> None:
    from drivers.motors import MotorController

    real = MotorController.safe_stop

    async def noisy_stop(self) -> None:
        logging.getLogger("canopen.sdo.client").error("Transfer aborted by client")
        await real(self)

    monkeypatch.setattr(MotorController, "safe_stop", noisy_stop)
    out = tmp_path / "lib"
    assert main(["drive", "--out", str(out), "--duration", "0.4", "--no-camera"]) == 0
    err = capsys.readouterr().err
    assert "Transfer aborted" not in err
    assert f"library messages (1 from canopen) are in {out / 'run.log'}" in err
    assert "ERROR canopen.sdo.client" in (out / "run.log").read_text()
    for line in _stderr_lines(err):
        assert line.startswith(("rover-hil:", "t ", "run ended")), line


# --------------------------------------------------------------------------- warnings
def test_an_unholdable_slope_is_said_before_the_rover_moves(tmp_path: Path, capsys) -> None:
    """Feed-forward on 15 deg of toyoura: its plan cannot be made. drive says so before
    the first cycle and the run ends with a named reason, not a quiet exit 0."""
    out = tmp_path / "ff15"
    code, s = _drive(out, "--mode", "feedforward", "--slope", "15", "--duration", "2",
                     "--no-camera")  # fmt: skip
    err = _stderr_lines(capsys.readouterr().err)
    warn = next(i for i, line in enumerate(err) if "cannot hold 15 deg" in line)
    first_cycle = next(i for i, line in enumerate(err) if line.startswith("t "))
    assert warn < first_cycle
    assert "plan_unreachable" in err[warn]
    assert code == 1 and s["exit_reason"] == "plan_unreachable" and s["ended_by"] == "duration"
    assert re.search(r"in \d+ of 10 control steps: wheel 1", s["exit_detail"]), s["exit_detail"]


def test_no_camera_and_speed_warnings(tmp_path: Path, capsys) -> None:
    code, s = _drive(tmp_path / "nc", "--duration", "0.4", "--no-camera", "--speed", "0.12")
    err = capsys.readouterr().err
    assert code == 0
    assert "blind to sideslip" in err and "--speed 0.12 m/s is above 0.1 m/s" in err
    assert any("blind to sideslip" in w for w in s["warnings"])


def test_real_time_overruns_are_warned_about(tmp_path: Path, monkeypatch, capsys) -> None:
    from rover_hil.runtime import bridge as bridge_mod

    real = bridge_mod.Bridge._sensor_step

    async def slow(self, k: int, t: float) -> None:
        await real(self, k, t)
        time.sleep(0.045)  # more than two periods: deadlines are skipped

    monkeypatch.setattr(bridge_mod.Bridge, "_sensor_step", slow)
    code, s = _drive(tmp_path / "ov", "--realtime", "--duration", "1.5", "--no-camera")
    err = capsys.readouterr().err
    assert s["loops"]["sensor"]["overruns"] > 10
    assert "real time: the sensor loop missed" in err


# --------------------------------------------------------------------------- no tracebacks
def _one_line_process(args: list[str], code: int, message: str, **kw) -> None:
    r = subprocess.run([CLI, *args], capture_output=True, text=True, timeout=300, env=ENV, **kw)
    assert r.returncode == code, r.stderr
    lines = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert message in lines[0], lines[0]


@pytest.fixture
def one_line(monkeypatch, capsys):
    """The command's main() in this process (a traceback fails the test): exit code and one
    line on stderr. The command as its own process: _one_line_process, once per kind."""

    def check(args: list[str], code: int, message: str, cwd: Path | None = None) -> None:
        if cwd is not None:
            monkeypatch.chdir(cwd)
        assert main(args) == code
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in lines[0], lines
        assert message in lines[0], lines[0]

    return check


def test_out_that_cannot_be_a_run_directory_is_one_line(tmp_path: Path, one_line) -> None:
    (tmp_path / "afile").write_text("x")
    _one_line_process(
        ["drive", "--out", str(tmp_path / "afile")], 2, "exists and is not a directory"
    )
    one_line(["drive", "--out", "/proc/rover-hil/run"], 2, "--out /proc/rover-hil/run: cannot")
    one_line(["diagram", "--slope", "10", "--plot", str(tmp_path / "x.txt")], 2,
             "cannot write a .txt file")  # fmt: skip


def test_a_closed_pipe_is_one_line(tmp_path: Path) -> None:
    p = subprocess.Popen([CLI, "diagram", "--slope", "10"], env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    p.stdout.close()  # `| head` that has seen enough, before the first line
    err = p.stderr.read()
    p.wait(60)
    assert p.returncode == 141 and "Traceback" not in err
    assert err.strip().splitlines() == ["rover-hil: output cut short: standard output was closed"]


def _ours_installed(pid: int) -> bool:
    """Our handler is in place once SIGTERM is caught (Python alone catches only SIGINT)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = int(
        next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16
    )
    return bool(caught & (1 << (signal.SIGTERM - 1)))


@pytest.mark.parametrize("delay_s", [0.0, 0.3, 0.8, 1.6])
def test_an_early_ctrl_c_is_never_lost(delay_s: float, tmp_path: Path) -> None:
    """SIGINT from the first line of our code on: before the run directory exists, one line
    and exit 130 (nothing was written); after, the run stops safely with its files."""
    out = tmp_path / "run"
    p = subprocess.Popen([CLI, "drive", "--duration", "30", "--out", str(out)], env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 30
    while not _ours_installed(p.pid) and time.monotonic() < deadline:
        time.sleep(0.002)
    time.sleep(delay_s)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert "Traceback" not in stderr, stderr
    if p.returncode == 130:
        assert stderr.strip().splitlines()[-1] == "rover-hil: interrupted by SIGINT"
        assert not out.exists()
    else:
        assert p.returncode == 1, stderr
        s = json.loads((out / "summary.json").read_text())
        # the loops ended by the signal; under load the safe stop after it can fail (an SDO
        # answer late: no retry), which then is the exit reason
        assert s["ended_by"] == "signal" and s["exit_reason"] in ("signal", "safe_stop_failed")
        assert read_run(out, topics={"/clock"}).complete
        last = stdout.strip().splitlines()[-1]
        assert last.startswith(f"run ended ({s['exit_reason']}, exit code 1)")


# --------------------------------------------------------------------------- nonsense
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["drive", "--inject", "drop-node:9@5"], "--inject drop-node:9@5: no node 9 on this rover"),
        (["drive", "--radius", "2"], "--radius: only with --path arc"),
        (["drive", "--waypoints", "w.csv"], "--waypoints: only with --path waypoints"),
        (["drive", "--path", "waypoints", "--waypoints", "w.csv", "--length", "2"],
         "--length: a waypoints path is as long as its waypoints"),
        (["drive", "--slope", "45"], "--slope 45: the rover tips over on this slope"),
        (["drive", "--speed", "5"], "--speed 5: needs a wheel rate of 90.9 rad/s"),
        (["drive", "--force"], "--force: only with --out DIR"),
        (["soil", "fit", "--samples", "s.csv", "--sample-sigma-n", "-1"],
         "--sample-sigma-n -1: must be > 0 N"),
        (["soil", "fit", "--targets", "t.yaml", "--sample-sigma-n", "1"],
         "--sample-sigma-n: only with --samples"),
    ],
)  # fmt: skip
def test_nonsense_is_one_line_and_exit_2(
    args: list[str], message: str, tmp_path: Path, one_line
) -> None:
    (tmp_path / "w.csv").write_text("x_m,y_m\n0,0\n0.3,0\n")
    one_line(args, 2, message, cwd=tmp_path)


def test_a_fault_after_the_end_is_warned_about(tmp_path: Path, capsys) -> None:
    code, s = _drive(tmp_path / "late", "--duration", "0.4", "--no-camera", "--inject", "emcy:2@50")
    assert code == 0
    assert "--inject emcy:2@50: starts at 50 s, after the run ends" in capsys.readouterr().err


# --------------------------------------------------------------------------- help and docs
def _subparser(parser, *names: str):
    import argparse

    for name in names:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


def test_help_says_defaults(capsys) -> None:
    from rover_hil.cli import build_parser

    parser = build_parser()
    for cmd, flags in (
        (["drive"], ["--mode", "--path", "--soil", "--sim-soil", "--bus", "--length", "--out"]),
        (["diagram"], ["--soil", "--plot"]),
        (["report"], ["--compare", "--out"]),
        (["replay"], ["--tolerance", "--steering-tol", "--rate-tol"]),
        (["soil", "fit"], ["--base", "--params", "--sample-sigma-n"]),
    ):
        sub = _subparser(parser, *cmd)
        assert sub.description, cmd
        helps = {opt: a.help or "" for a in sub._actions for opt in a.option_strings}
        for flag in flags:
            assert "default" in helps[flag], (cmd, flag, helps[flag])
    with pytest.raises(SystemExit):
        main(["soil", "fit", "--help"])
    text = capsys.readouterr().out
    assert "load_n,slip_ratio,slip_angle_deg,fx_n,fy_n" in text and "fy_n " in text
    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    assert "Tolerances:" in capsys.readouterr().out


def test_the_docs_stand_alone() -> None:
    """No doc points at a file outside the repository (a user has no /work/shared)."""
    for doc in [*ROOT.glob("docs/*.md"), ROOT / "README.md"]:
        text = doc.read_text()
        assert "../shared" not in text and "/work/shared" not in text, doc
    model = (ROOT / "docs" / "model.md").read_text()
    for must in ("eq 6", "eq 15", "eq 26", "Table 1", "Table 5", "beta0"):
        assert must in model, must


def test_cli_module_installs_the_handler_first() -> None:
    """rover_hil/cli.py installs the signal handler before its other imports, as the
    program only (not in a process that merely imports it, like this one)."""
    src = (ROOT / "rover_hil" / "cli.py").read_text().split('"""', 2)[2]
    code = [line for line in src.splitlines() if line and not line.startswith("#")]
    assert code[:5] == [
        "from __future__ import annotations",
        "import sys",
        "from rover_hil import early_signals",
        'if __name__ == "__main__" or sys.argv[0].endswith("rover-hil"):',
        "    early_signals.install(record_only=True)",
    ]
    probe = "import rover_hil.cli, rover_hil.early_signals as e, signal; " \
        "print(e._deferred, signal.getsignal(signal.SIGINT) is e._handler)"  # fmt: skip
    r = subprocess.run([str(ROOT / ".venv/bin/python"), "-c", probe],
                       capture_output=True, text=True, env=ENV, timeout=60)  # fmt: skip
    assert r.stdout.split() == ["False", "False"], r.stderr
