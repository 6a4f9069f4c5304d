"""`rover-hil bench` against firmware_sim's drives on a python-can virtual bus (the built-in
simulator, real CANopen frames), with and without injected faults, plus the pure analysis."""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from firmware_sim.simulator import create_in_process
from rover_hil import config
from rover_hil.backends import builtin_sim_io
from rover_hil.bench import metrics, procedure
from rover_hil.cli import main
from rover_hil.faults import parse_fault
from rover_hil.runtime import loops

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parent.parent
CLI = Path(sys.executable).parent / "rover-hil"
# Shorter holds than the default bench (still long enough to settle): the file stays fast.
SHORT = [
    "--set",
    "drives.bench.drive_step_hold_s=0.5",
    "--set",
    "drives.bench.drive_ramp_hold_s=0.35",
    "--set",
    "drives.bench.steer_step_hold_s=0.65",
    "--set",
    "drives.bench.steady_window_s=0.2",
]


def _bench_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict]:
    rc = main([*SHORT, "bench", "--bus", "sim", "--json", *args])
    out = capsys.readouterr().out
    return rc, json.loads(out)


def _checks(test: dict) -> dict[str, dict]:
    return {c["name"]: c for c in test["checks"]}


# --------------------------------------------------------------------------- passing bench
def test_bench_passes_against_the_simulator(capsys: pytest.CaptureFixture[str]) -> None:
    rc, rep = _bench_json(capsys, "--motor", "1", "--motor", "5")
    failed = [t for t in rep["tests"] if t["name"] in rep["failed"]]
    assert rc == 0, (rep["failed"], failed, rep["sync"])  # the figures that failed, and SYNC's
    assert set(rep) >= {"bus", "motors", "nodes", "tests", "passed", "failed", "skipped", "sync"}
    assert rep["passed"] is True and rep["failed"] == [] and rep["skipped"] == []
    assert rep["motors"] == [1, 5] and rep["simulator"] == "builtin"
    # enumeration: all eight nodes with their identity (the simulator's serial = node ID)
    assert [n["node_id"] for n in rep["nodes"]] == list(range(1, 9))
    assert all(n["identity"]["serial"] == n["node_id"] for n in rep["nodes"])
    names = [t["name"] for t in rep["tests"]]
    assert names == [
        "enumerate",
        "node 1 enable/disable",
        "node 1 velocity step",
        "node 1 velocity ramp",
        "node 5 enable/disable",
        "node 5 position steps",
        "node 1 heartbeat loss",
        "node 5 heartbeat loss",
        "heartbeat recovery",
    ]
    for t in rep["tests"]:
        assert t["status"] == "pass" and t["checks"], t
        for c in t["checks"]:
            assert set(c) == {"name", "value", "limit", "op", "unit", "passed"} and c["passed"]

    cfg = config.load(bus="sim")
    d, bc = cfg.drives, cfg.drives.bench
    by = {t["name"]: t for t in rep["tests"]}
    # The drive's profile ramp (0x6083) sets the rise: 10 % -> 90 % of the step at that rate.
    rise = _checks(by["node 1 velocity step"])["rise_time_s"]["value"]
    expected = 0.8 * bc.drive_step_rad_s / d.drive_profile_accel_rad_s2
    assert expected * 0.9 <= rise <= expected + 2.0 / cfg.control.loops.sensor_hz
    # The steering slews at the rate limit: the 2 x step swing cannot settle sooner.
    settle = _checks(by["node 5 position steps"])["settle_time_s"]["value"]
    assert settle >= 2 * bc.steer_step_deg / cfg.rover.limits.steering_rate_max_deg_s - 0.03
    # The drives stop on the lost heartbeat, not before its timeout can have elapsed.
    for nid in (1, 5):
        hb = by[f"node {nid} heartbeat loss"]
        stopped = _checks(hb)["stopped_s"]["value"]
        assert stopped >= (d.heartbeat_timeout_ms - d.master_heartbeat_ms) / 1000.0
        assert _checks(hb)["emcy_0x8130"]["value"] is True
    s = rep["sync"]
    assert s["period_ms"] == pytest.approx(1000.0 / cfg.control.loops.sensor_hz)
    assert s["syncs"] > 100 and s["interval_ms"]["p50"] == pytest.approx(s["period_ms"], rel=0.25)


# --------------------------------------------------------------------------- injected faults
def test_a_drive_that_cannot_accelerate_fails_with_exit_1() -> None:
    # A motor limit of the simulated drive far below the bench's step: the step never rises.
    r = subprocess.run(
        [str(CLI), *SHORT, "--set", "sim.motors.drive_accel_max_rad_s2=1.0"]
        + ["bench", "--bus", "sim", "--motor", "2", "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=90,
    )
    assert r.returncode == 1, r.stderr
    rep = json.loads(r.stdout)
    assert rep["passed"] is False and rep["failed"] == ["node 2 velocity step"]
    step = next(t for t in rep["tests"] if t["name"] == "node 2 velocity step")
    assert _checks(step)["rise_time_s"]["passed"] is False
    # the procedure ended there: the rest is reported, not run
    assert "node 2 velocity ramp" in rep["skipped"] and "heartbeat recovery" in rep["skipped"]


def _run_with_fault(spec: str, motors: list[int]) -> tuple[dict, list]:
    cfg = config.load(bus="sim", overrides=[s for s in SHORT if s != "--set"])
    rigs: list = []

    def factory(cfg_, bus, **kw):  # noqa: ANN001, ANN003
        rig = create_in_process(cfg_, bus, **kw)
        rigs.append(rig)
        return rig

    io = builtin_sim_io(cfg, [parse_fault(spec)], realtime=True, sensors=False, factory=factory)
    rep = procedure.run_bench(cfg, motors, io=io)
    return rep, rigs


def test_an_emcy_fails_the_running_test_and_safe_stops_every_drive() -> None:
    from drivers import cia402

    rep, rigs = _run_with_fault("emcy:3@0.3", [3])
    assert rep["passed"] is False and rep["failed"] == ["node 3 velocity step"]
    failed = next(t for t in rep["tests"] if t["name"] == "node 3 velocity step")
    assert "EMCY 0x2310" in failed["detail"] and "node 3" in failed["detail"]
    drives = rigs[0].drives
    for nid in range(1, 9):
        assert drives.state(nid) is not cia402.State.OPERATION_ENABLED
    assert drives.state(3) is cia402.State.FAULT
    np.testing.assert_allclose(drives.wheel_rates_rad_s(), 0.0, atol=1e-3)


def test_a_dropped_node_fails_the_bench(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main([*SHORT, "bench", "--bus", "sim", "--motor", "6", "--inject", "drop-node:6@0.5"])
    out = capsys.readouterr().out
    assert rc == 1
    row = next(line for line in out.splitlines() if line.startswith("node 6 position steps"))
    assert "FAIL" in row
    last = out.strip().splitlines()[-1]
    assert last.startswith("FAILED:") and "node 6 position steps" in last and "node 6" in last


# --------------------------------------------------------------------------- usage errors
def test_unknown_motor_is_a_one_line_usage_error() -> None:
    r = subprocess.run(
        [str(CLI), "bench", "--bus", "sim", "--motor", "9"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--motor 9" in r.stderr


def test_missing_bench_section_and_bad_limits_are_config_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cdir = tmp_path / "config"
    shutil.copytree(ROOT / "config", cdir)
    text = (cdir / "drives.yaml").read_text()
    (cdir / "drives.yaml").write_text(text.split("\nbench:")[0] + "\n")
    assert main(["--config", str(cdir), "bench", "--bus", "sim"]) == 2
    err = capsys.readouterr().err
    assert "bench" in err and err.count("\n") == 1
    assert main(["--set", "drives.bench.steer_step_deg=60", "bench", "--bus", "sim"]) == 2
    assert "steer_step_deg" in capsys.readouterr().err


def test_inject_needs_the_builtin_simulator(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--bus", "vcan", "--inject", "emcy:1@1"]) == 2
    assert "built-in simulator" in capsys.readouterr().err


@pytest.mark.skipif(os.path.exists("/sys/class/net/vcan0"), reason="vcan0 exists here")
def test_an_absent_can_device_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--bus", "vcan"]) == 2
    err = capsys.readouterr().err
    assert "vcan0" in err and err.count("\n") == 1


# --------------------------------------------------------------------------- the SYNC loop
def test_the_sync_loop_skips_a_stall_by_the_runtimes_deadline_rule(monkeypatch) -> None:
    """The bench's SYNCs go out on the bridge's own deadlines (runtime/loops.py Deadlines):
    after a stall every deadline the wake is a whole period late for is an overrun, and the
    next SYNC waits for the next deadline still ahead. (The bench's former ticker sent it at
    once, 15 ms late, and counted 3.) On an injected clock that only sleeping advances, the
    same fake sleep as tests/test_loops.py's skip test (kept beside each test it drives)."""
    now = [0.0]
    real_sleep = asyncio.sleep

    async def fake_sleep(delay: float, *args: object) -> None:
        now[0] += max(delay, 1e-9)  # sleep(0) too moves time on: the spin-wait ends
        await real_sleep(0)

    monkeypatch.setattr(asyncio, "sleep", fake_sleep)

    class Master:
        def __init__(self) -> None:
            self.syncs: list[float] = []

        def sync(self) -> None:
            self.syncs.append(now[0])

        def set_targets(self, steering: np.ndarray, rates: np.ndarray) -> None:
            pass

        async def wait_feedback(self, timeout_s: float) -> str:
            if len(self.syncs) == 2:
                now[0] += 0.095  # the answers to SYNC 2 come past four more 20 ms deadlines
            return "feedback"

    cfg = config.load(bus="sim")
    assert cfg.control.loops.sensor_hz == 50
    seen: list[str] = []
    bench = SimpleNamespace(
        cfg=cfg, mc=Master(), sent=None, record=lambda t, fb: seen.append(fb),
        check_events=lambda fb: None,
    )  # fmt: skip
    sync_loop = procedure._SyncLoop(bench, clock=lambda: now[0])  # type: ignore[arg-type]
    assert isinstance(sync_loop.deadlines, loops.Deadlines) and sync_loop.deadlines.timer is None

    async def five() -> None:
        for _ in range(5):
            await sync_loop.cycle(lambda: (np.zeros(4), np.zeros(4)))

    asyncio.run(five())
    assert bench.mc.syncs == pytest.approx([0.0, 0.02, 0.12, 0.14, 0.16])
    assert len(seen) == 5 and bench.sent is not None
    s = sync_loop.summary()
    assert s["overruns"] == 4 and s["syncs"] == 5
    assert s["lateness_ms"]["max"] == pytest.approx(0.0, abs=1e-3)
    assert sync_loop.stats.take_peak() == 4
    # A restart (a pause for SDO work) starts a new schedule: not an overrun, no interval.
    sync_loop.restart()
    now[0] += 1.0
    asyncio.run(five())
    assert sync_loop.summary()["overruns"] == 4 and len(sync_loop.intervals) == 4 + 4


@pytest.mark.skipif(sys.platform != "linux", reason="timerfd is Linux only")
def test_the_sync_loop_sleeps_on_the_runtimes_timerfd_on_the_wall_clock() -> None:
    bench = SimpleNamespace(cfg=config.load(bus="sim"))
    sync_loop = procedure._SyncLoop(bench)  # type: ignore[arg-type]
    timer = sync_loop.deadlines.timer
    assert timer is not None and timer.fd >= 0
    sync_loop.close()
    assert timer.fd == -1


# --------------------------------------------------------------------------- analysis
def test_rise_settle_and_overshoot_of_known_responses() -> None:
    t = np.arange(0.0, 2.0, 0.001)
    tau = 0.1
    y = 2.0 * (1 - np.exp(-t / tau))  # first order: 10-90 % rise = tau ln 9
    assert metrics.rise_time(t, y, 0.0, 2.0) == pytest.approx(tau * math.log(9), abs=1e-3)
    assert metrics.rise_time(t, y, 0.0, 3.0) is None  # never reaches 90 % of 3
    # settled within 2 % of the final value: exp(-t/tau) <= 0.02
    assert metrics.settle_time(t, y, 2.0, 0.04) == pytest.approx(-tau * math.log(0.02), abs=2e-3)
    assert metrics.overshoot_pct(y, 0.0, 2.0) == 0.0
    # second order, damping zeta: overshoot exp(-pi zeta / sqrt(1 - zeta^2))
    zeta, wn = 0.3, 20.0
    wd = wn * math.sqrt(1 - zeta**2)
    y2 = 1 - np.exp(-zeta * wn * t) * (
        np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)
    )
    ov = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert metrics.overshoot_pct(y2, 0.0, 1.0) == pytest.approx(ov, rel=1e-3)
    # a downward step: overshoot is below the target
    assert metrics.overshoot_pct(1 - y2, 1.0, 0.0) == pytest.approx(ov, rel=1e-3)
    # still outside the band at the end: not settled
    assert metrics.settle_time(t, y, 2.5, 0.1) is None
