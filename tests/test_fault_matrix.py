"""The fault matrix of docs/safety.md, driven by firmware_sim's injection in closed loop:
each fault ends in its documented outcome (carry on within the accuracy goal, or a safe
stop with the reason), no exception escapes, and the run's files are complete."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from rover_hil.cli import main
from rover_hil.telemetry.reader import read_run

pytestmark = pytest.mark.timeout(300)

# fault spec, run length [s], event kinds that must appear
CONTINUE = [
    ("gyro-dropout@2+0.5", 6, {"gyro_stale", "gyro_recovered"}),
    ("serial-garbage:inclinometer@2+1", 6, set()),
    ("low-texture@2+1", 6, {"vo_stale", "vo_recovered"}),
]
STOP = [
    ("drop-node:3@2", "heartbeat_lost", "node 3"),
    # Heartbeats go by simulated time in lockstep: which stop comes first is the same in
    # every run. Down longer than the sim profile's 1 s consumer timeout: heartbeat_lost;
    # back after the default 0.5 s: the boot-up stops it.
    ("reboot-node:6@2+1.5", "heartbeat_lost", "node 6"),
    ("reboot-node:6@2", "boot_up", "node 6"),
    ("emcy:2@2", "emcy", "EMCY 0x2310"),
    ("stuck-wheel:3@2", "drive_stall", "wheel 3"),
    ("gyro-dropout@2", "gyro_lost", "gyro silent"),
    ("low-texture@2", "vo_lost", "vo silent"),
]


def _run(out: Path, *args: str) -> tuple[int, dict]:
    # The ideal simulator: the thresholds below judge its figures.
    code = main(["drive", "--out", str(out), "--json", "--sim-profile", "ideal", *args])
    return code, json.loads((out / "summary.json").read_text())


def _files_complete(out: Path) -> None:
    data = read_run(out, topics=["/rover/pose", "/supervisor/events"])
    assert data.complete and len(data.topics["/rover/pose"].messages) > 10
    frames = list(can.LogReader(str(out / "can.log")))
    assert len(frames) > 100


@pytest.mark.parametrize(("spec", "duration", "events"), CONTINUE, ids=[c[0] for c in CONTINUE])
def test_faults_the_bridge_rides_through(
    spec: str, duration: float, events: set, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    code, s = _run(out, "--duration", str(duration), "--inject", spec)
    assert code == 0 and s["exit_reason"] == "duration", s["exit_detail"]
    assert s["faults"] == [spec]
    # Within the feedback accuracy goal (0.03 m) and well inside it in fact.
    assert abs(s["distance_error_m"]["final"]) < 0.01
    kinds = {e["kind"] for e in s["events"]}
    assert events <= kinds, kinds
    _files_complete(out)


@pytest.mark.parametrize(("spec", "duration"), [("frame-loss:1%@0", 6), ("frame-loss:5%@0", 4)])
def test_frame_loss_rides_through_and_a_failed_safe_stop_is_a_safety_event(
    spec: str, duration: float, tmp_path: Path
) -> None:
    """Frame loss (5 % is the README's example): the run rides through it, but the safe stop
    at the end confirms each drive's state over SDO, which has no resend (drivers/motors.py),
    and a lost answer fails it. A failed safe stop is exit 1 with exit_reason
    safe_stop_failed and says why; a confirmed one is exit 0 (both can happen: the loss is
    random)."""
    out = tmp_path / "run"
    code, s = _run(out, "--duration", str(duration), "--inject", spec)
    assert s["faults"] == [spec]
    assert s["ended_by"] == "duration"
    assert abs(s["distance_error_m"]["final"]) < 0.01
    kinds = [e["kind"] for e in s["events"]]
    if "safe_stop_failed" in kinds:
        assert code == 1 and s["exit_reason"] == "safe_stop_failed", s
        assert "the run had ended: duration" in s["exit_detail"]
    else:
        assert code == 0 and s["exit_reason"] == "duration" and kinds[-1] == "safe_stop"
    _files_complete(out)


def test_a_failed_safe_stop_exits_1_and_says_so(tmp_path: Path, monkeypatch, capsys) -> None:
    """Deterministic: the drives' safe stop raises (as a lost SDO answer makes it)."""
    from drivers.motors import MotorController, MotorError

    async def failing_stop(self) -> None:
        raise MotorError("safe stop: node 4 (drive front-right): SDO read 0x6041:0 failed")

    monkeypatch.setattr(MotorController, "safe_stop", failing_stop)
    out = tmp_path / "run"
    assert main(["drive", "--out", str(out), "--duration", "1", "--no-camera"]) == 1
    text = capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["exit_reason"] == "safe_stop_failed" and s["ended_by"] == "duration"
    assert "node 4" in s["exit_detail"]
    last = text.strip().splitlines()[-1]
    assert last.startswith("run ended (safe_stop_failed, exit code 1): SAFETY: the safe stop")
    assert "node 4" in last


@pytest.mark.parametrize(("spec", "reason", "detail"), STOP, ids=[c[0] for c in STOP])
def test_faults_that_end_in_a_safe_stop(
    spec: str, reason: str, detail: str, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    code, s = _run(out, "--duration", "12", "--inject", spec)
    assert code == 1
    assert s["exit_reason"] == reason and detail in s["exit_detail"], s["exit_detail"]
    assert s["duration_s"] < 12
    kinds = [e["kind"] for e in s["events"]]
    assert kinds[-1] == "safe_stop", kinds[-5:]
    _files_complete(out)
    # The stop went out on the wire: a quick stop (controlword 0x0002 over SDO) to every
    # drive still answering.
    quick = {
        m.arbitration_id - 0x600
        for m in can.LogReader(str(out / "can.log"))
        if 0x601 <= m.arbitration_id <= 0x608 and bytes(m.data[:6]) == b"\x2b\x40\x60\x00\x02\x00"
    }
    assert len(quick) >= 7, quick
