"""A failure of the simulated rover itself (an exception in its model) ends the run on a
drive fault with a non-zero exit and says why, instead of a warning about a CAN frame and a
run that drives on with a simulation whose time and sensors stopped."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from firmware_sim import plant as plant_mod
from firmware_sim.simulator import EMCY_SIMULATOR_FAILED
from rover_hil.cli import main


def test_a_failing_plant_faults_the_drives_and_the_run_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    calls = {"n": 0, "after": 0}
    real_step = plant_mod.RoverPlant.step

    def failing_step(self, *args, **kwargs):  # noqa: ANN001, ANN202 - the plant's own signature
        calls["n"] += 1
        if calls["n"] == 60:  # SYNC 15 (4 substeps a SYNC)
            raise FloatingPointError("sinkage diverged")
        if calls["n"] > 60:
            calls["after"] += 1
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(plant_mod.RoverPlant, "step", failing_step)
    out = tmp_path / "run"
    code = main(
        ["drive", "--no-camera", "--sim-profile", "ideal", "--duration", "3", "--out", str(out)]
    )
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_reason"] == "emcy"
    assert f"EMCY 0x{EMCY_SIMULATOR_FAILED:04X}" in summary["exit_detail"]
    assert summary["duration_s"] < 1.0  # stopped at the failure, not at --duration
    assert calls["after"] == 0  # a dead model is not stepped again
    err = capsys.readouterr().err
    failed = [ln for ln in err.splitlines() if "the simulated rover failed" in ln]
    assert len(failed) == 1, err
    assert failed[0].startswith("rover-hil: error: the simulated rover failed at 0.280 s")
    assert "(FloatingPointError: sinkage diverged)" in failed[0]
    assert "Traceback" not in err and "frame 0x080" not in err
    log = (out / "run.log").read_text()
    assert "Traceback (most recent call last)" in log and "sinkage diverged" in log
