"""CiA 301 / CiA 402 conformance from raw frames (tools/canopen_conformance.py), both ends.

Part 1: the emulated drives as a black box on python-can's virtual bus. The test side sends
and reads raw frames only; the one piece of project code it runs is the simulator's drives.
Part 2: the master's side, judged from the can.log of a real-time run by the same rules.
Part 3 (marked vcan): part 1 against `firmware-sim` on SocketCAN vcan0 in the qemu VM of
tools/vcan-vm, the checker on a raw AF_CAN socket, and part 2 on the can.log of a drive there.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from host_timing import kept_real_time  # pytest puts tests/ on sys.path (no __init__.py)
from vm_timing import VM_LOCK_WAIT_S  # ours may first wait for another suite's VM

from rover_hil import config

ROOT = Path(__file__).resolve().parent.parent
EDS = ROOT / "config" / "drives.eds"
_spec = importlib.util.spec_from_file_location(
    "canopen_conformance", ROOT / "tools" / "canopen_conformance.py"
)
cc = importlib.util.module_from_spec(_spec)
sys.modules["canopen_conformance"] = cc  # dataclasses look their module up while being built
_spec.loader.exec_module(cc)

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def wire() -> Iterator[object]:
    from firmware_sim.drives import MotorNodes  # the system under test: started, not used

    channel = f"conf-{uuid.uuid4().hex}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    drives = MotorNodes(sim_bus, config.load(), EDS)
    drives.start()
    w = cc.Wire(cc.PythonCanPort(can.Bus(interface="virtual", channel=channel)), range(1, 9))
    try:
        yield w
    finally:
        w.close()
        drives.stop()
        sim_bus.shutdown()


@pytest.mark.parametrize("check", cc.CHECKS, ids=[c.name for c in cc.CHECKS])
def test_drives_conform(wire, check) -> None:  # noqa: ANN001
    [result] = cc.run_checks(wire, [check.name])
    assert result["passed"], f"{check.name} ({check.cia}): {result['detail']}"


def test_every_numbered_deviation_has_a_check() -> None:
    """Issue 18's deviations 1-9: 1-8 are the drives' (checks here), 9 the master's (part 2)."""
    assert {c.deviation for c in cc.CHECKS if c.deviation} == set(range(1, 9))
    assert len({c.name for c in cc.CHECKS}) == len(cc.CHECKS)


def test_the_checker_fails_a_broken_device() -> None:
    """The suite can fail: a bare canopen LocalNode (no glue) breaks the boot-up rule."""
    import canopen

    channel = f"conf-bad-{uuid.uuid4().hex}"
    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    net.connect()
    net.create_node(1, str(EDS))
    w = cc.Wire(cc.PythonCanPort(can.Bus(interface="virtual", channel=channel)), [1], scale=0.3)
    try:
        [result] = cc.run_checks(w, ["boot_up"])
    finally:
        w.close()
        net.disconnect()
    assert not result["passed"] and "boot-up" in result["detail"]


# --------------------------------------------------------------------------- part 2: master
@pytest.fixture(scope="module")
def realtime_can_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """can.log of a short real-time drive on the built-in simulator (every frame of the run)."""
    from rover_hil.cli import main

    out = tmp_path_factory.mktemp("conf-drive") / "run"
    code = main(["drive", "--realtime", "--duration", "3", "--no-camera", "--out", str(out)])
    assert code == 0, (
        (out / "summary.json").read_text() if (out / "summary.json").exists() else code
    )
    return out / "can.log"


def master_report(can_log: Path, check_sync_period: bool = True):  # noqa: ANN201
    cfg = config.load()
    d = cfg.drives
    return cc.check_master_log(
        cc.frames_from_log(str(can_log)),
        nodes=[*d.drive_node_ids, *d.steer_node_ids],
        master_id=d.master_node_id,
        sync_period_s=1.0 / cfg.control.loops.sensor_hz,
        heartbeat_period_s=d.master_heartbeat_ms / 1000.0,
        check_sync_period=check_sync_period,
    )


def kept_its_period(run: Path) -> bool:
    """The run's sensor loop met at least 90 % of its deadlines (its summary.json): only then
    is the SYNC interval the master's choice rather than what a loaded host left it (a suite
    beside another at load 14: cycles took 24 ms of a 20 ms period, 59 of 91 overran)."""
    loop = json.loads((run / "summary.json").read_text())["loops"]["sensor"]
    return kept_real_time(loop["overruns"], loop["cycles"])


def test_master_follows_cia_301_and_402_in_its_can_log(realtime_can_log: Path) -> None:
    """Reset communication first; per node boot-up, configuration, NMT start, the walk
    shutdown -> switch on -> enable operation; SYNC at 20 ms; the master's heartbeat at its
    100 ms (deviation 9: it was sent from the timer and the SYNC path, ~13.5/s). The SYNC
    period is judged when the loop kept its deadlines (the run says whether it did); on a host
    too loaded for 50 Hz, one SYNC per sensor cycle run, and tools/bench_loops.py the timing."""
    run = realtime_can_log.parent
    on_time = kept_its_period(run)
    rep = master_report(realtime_can_log, check_sync_period=on_time)
    failed = {k: v for k, v in rep.checks.items() if v}
    assert rep.passed, failed
    assert set(rep.checks) >= {"nmt_start_after_configuration", "controlword_sequence",
                               "sync", "master_heartbeat"}  # fmt: skip
    f = rep.figures
    assert f["heartbeat_per_s"] <= 11.0 and f["heartbeat_interval_min_ms"] >= 30.0, f
    if not on_time:
        cycles = json.loads((run / "summary.json").read_text())["loops"]["sensor"]["cycles"]
        # bring-up sends a few SYNCs before the loop's first cycle (94 for 91 cycles, load 14)
        assert cycles <= f["sync_count"] <= cycles + 10, (f["sync_count"], cycles)


def test_master_log_check_can_fail(tmp_path: Path) -> None:
    """The log check is not vacuous: a doubled heartbeat and a start before configuration
    are reported."""
    F = cc.Frame
    frames = [F(0.0, 0x000, bytes([0x82, 0])), F(0.01, 0x701, b"\x00"), F(0.02, 0x000, b"\x01\x01")]
    frames += [
        F(0.03, 0x601, bytes([0x23, 0x00, 0x18, 1, 0x81, 1, 0, 0])),
        F(0.031, 0x581, bytes(8)),
    ]
    frames += [F(0.04 + 0.02 * k, 0x080, b"") for k in range(20)]
    frames += [F(0.05 + 0.05 * k, 0x77F, b"\x05") for k in range(10)]  # 20/s at 100 ms
    rep = cc.check_master_log(frames, [1], 0x7F, 0.02, 0.1)
    assert not rep.passed
    assert "communication objects written" in rep.checks["nmt_start_after_configuration"]
    assert rep.checks["master_heartbeat"] and rep.checks["controlword_sequence"]
    assert not rep.checks["sync"]


# --------------------------------------------------------------------------- part 3: vcan0
VM = ROOT / "tools" / "vcan-vm"
VM_JOB = ROOT / "tools" / "canopen_conformance_vm.sh"
VM_SCALE = 10  # wall-clock allowances in the qemu TCG guest (Python 30-50x slower there)
VM_TIMEOUT_S = 900


# make test-full: the same checks run on the virtual bus in make test (test_drives_conform),
# and the SocketCAN transport in its VM by tests/test_vcan_two_process.py; a second VM boot
# (2-3 minutes of TCG emulation) is the slowest item of the fast suite.
@pytest.mark.full
@pytest.mark.vcan
@pytest.mark.timeout(VM_LOCK_WAIT_S + VM_TIMEOUT_S + 120)
def test_conformance_on_socketcan_vcan0_in_the_vm(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Part 1 against `firmware-sim --bus vcan` as its own process on a real SocketCAN vcan0
    (the checker on a raw AF_CAN socket), and part 2 on the can.log of a drive there."""
    check = subprocess.run([sys.executable, str(VM), "--check"], capture_output=True, text=True)
    if check.returncode != 0:
        pytest.skip((check.stdout + check.stderr).strip() or "vcan-vm --check failed silently")
    out = tmp_path / "out"
    out.mkdir()
    from firmware_sim.simulator import build_wheel_tables
    from rover_hil import config
    from rover_hil.lut_cache import default_cache_dir

    # The job's firmware-sim (default profile) finds its tables in this machine's cache,
    # which the guest sees read-only: built there, each would take 20x its time here.
    build_wheel_tables(config.load(bus="vcan"))
    sys.path.insert(0, str(ROOT / "tools"))
    import guest_speed  # the drive's limits scale by F, as the VM job's (docs/vcan.md)

    env = dict(os.environ, ROVER_HIL_CACHE=str(default_cache_dir()))
    env["HOST_S"] = f"{guest_speed.measure_host():.6f}"
    r = subprocess.run(
        [sys.executable, str(VM), "--timeout", str(VM_TIMEOUT_S), "--rw", str(out)]
        + ["--script", str(VM_JOB), "--", str(out), str(VM_SCALE)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=VM_LOCK_WAIT_S + VM_TIMEOUT_S + 60,
    )

    def tail(name: str) -> str:
        f = out / name
        return f"--- {name}\n" + (
            "\n".join(f.read_text().splitlines()[-15:]) if f.exists() else "(missing)"
        )

    diag = "\n".join(
        tail(n) for n in ("sim.err", "conformance.out", "conformance.err", "drive.err")
    )
    assert (out / "conformance.json").exists(), f"exit {r.returncode}\n{r.stderr[-2000:]}\n{diag}"
    rep = json.loads((out / "conformance.json").read_text())
    assert rep["port"] == "socketcan vcan0" and rep["kernel"] != os.uname().release
    failed = [f"{x['name']}: {x['detail']}" for x in rep["results"] if not x["passed"]]
    assert not failed, "\n".join(failed)
    assert {x["name"] for x in rep["results"]} == {c.name for c in cc.CHECKS}
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stderr[-2000:]}\n{diag}"
    master = master_report(out / "run" / "can.log", check_sync_period=False)
    assert master.passed, {k: v for k, v in master.checks.items() if v}
    times = dict(line.split() for line in (out / "times.txt").read_text().splitlines())
    t = {k: float(v) for k, v in times.items()}
    with capsys.disabled():
        print(
            f"\nconformance on vcan0 (qemu TCG, scale {VM_SCALE}): {len(rep['results'])} checks "
            f"passed in {rep['seconds']:.1f} s (firmware-sim start included: "
            f"{t['conformance_done'] - t['start']:.1f} s), drive {t['drive_done'] - t['conformance_done']:.1f} s; "
            f"master: {', '.join(f'{k} {v:.1f}' for k, v in master.figures.items())}"
        )
