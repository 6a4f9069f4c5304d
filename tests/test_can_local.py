"""The `localbus` python-can interface (drivers/can_local.py): a CAN bus between processes of
one machine without vcan, and on it the two-process runs of the hardware path on this host:
`firmware-sim` in its own process with its ptys and camera socket, `rover-hil drive` and
`rover-hil bench` through the hardware builder, as the VM job does on SocketCAN (tests/test_vcan_two_process.py)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
import yaml

from drivers.can_local import LocalBus
from rover_hil.telemetry.reader import read_can_log

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _profile(tmp_path: Path) -> Path:
    """config/bus/local.yaml, with a channel and link directory of this test's own."""
    settings = yaml.safe_load((ROOT / "config/bus/local.yaml").read_text())
    settings.update(channel=str(tmp_path / "can"), sim_link_dir=str(tmp_path / "link"))
    profile = tmp_path / "local.yaml"
    profile.write_text(yaml.safe_dump(settings))
    return profile


def _bus(tmp_path: Path, **kw: object) -> can.BusABC:
    return can.Bus(interface="localbus", channel=str(tmp_path / "can"), **kw)


def test_frames_reach_every_other_bus_with_their_kind_and_the_sender_its_own_copy(
    tmp_path: Path,
) -> None:
    a = _bus(tmp_path, receive_own_messages=True)
    b, c = _bus(tmp_path), _bus(tmp_path)
    try:
        assert isinstance(a, LocalBus)
        sent = [
            can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF, data=b"\x01", is_extended_id=True),
            can.Message(arbitration_id=0x601, is_remote_frame=True, dlc=8, is_extended_id=False),
            can.Message(arbitration_id=0x123, data=bytes(12), is_fd=True, bitrate_switch=True),
        ]
        for m in sent:
            a.send(m)
        for bus, rx in ((a, False), (b, True), (c, True)):
            got = [bus.recv(1.0) for _ in sent]
            assert all(g is not None for g in got)
            for g, m in zip(got, sent, strict=True):
                assert g.equals(
                    m, timestamp_delta=None, check_channel=False, check_direction=False
                ), (g, m)
                assert g.is_rx is rx and g.channel == str(tmp_path / "can")
            assert bus.recv(0.05) is None  # each frame once
        b.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
        assert a.recv(1.0).arbitration_id == 0x701 and c.recv(1.0).arbitration_id == 0x701
        assert b.recv(0.05) is None  # no own copy without receive_own_messages
    finally:
        for bus in (a, b, c):
            bus.shutdown()
    assert list((tmp_path / "can").iterdir()) == []  # every announcement removed at shutdown


def test_a_bus_that_joins_later_gets_the_next_frame(tmp_path: Path) -> None:
    a = _bus(tmp_path)
    try:
        a.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))  # nobody there
        b = _bus(tmp_path)
        try:
            a.send(can.Message(arbitration_id=0x081, data=b"\x01", is_extended_id=False))
            assert b.recv(1.0).arbitration_id == 0x081
        finally:
            b.shutdown()
        a.send(can.Message(arbitration_id=0x082, data=b"", is_extended_id=False))  # b gone
    finally:
        a.shutdown()


def test_an_announcement_left_by_a_dead_process_is_removed_and_frames_go_on(
    tmp_path: Path,
) -> None:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    (tmp_path / "can").mkdir()
    stale = tmp_path / "can" / f"{dead.stdout.strip()}-9.can"  # what a killed process leaves
    stale.touch()
    a, b = _bus(tmp_path), _bus(tmp_path)
    try:
        a.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        assert not stale.exists()
        assert b.recv(1.0).arbitration_id == 0x100
    finally:
        a.shutdown()
        b.shutdown()


def test_a_bus_that_does_not_read_loses_its_own_frames_only(tmp_path: Path) -> None:
    """As on SocketCAN: its queue overflows, the sender never waits, the others get all."""
    a, deaf, other = _bus(tmp_path), _bus(tmp_path), _bus(tmp_path)
    try:
        t0 = time.monotonic()
        for i in range(2000):  # more than a socket's default receive buffer holds
            a.send(can.Message(arbitration_id=0x200, data=i.to_bytes(2, "little")))
            if i % 100 == 99:  # the reading bus reads as it goes
                got = [other.recv(1.0) for _ in range(100)]
                assert [int.from_bytes(m.data, "little") for m in got] == list(range(i - 99, i + 1))
        assert time.monotonic() - t0 < 10.0  # never blocked on the deaf one
        kept = []
        while (m := deaf.recv(0.05)) is not None:
            kept.append(int.from_bytes(m.data, "little"))
        assert 0 < len(kept) < 2000 and kept == list(range(len(kept)))  # the first, in order
    finally:
        for bus in (a, deaf, other):
            bus.shutdown()


def test_frames_cross_between_two_processes(tmp_path: Path) -> None:
    """A child process echoes every frame with its identifier + 1."""
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(
                f"""
                import can
                bus = can.Bus(interface="localbus", channel={str(tmp_path / "can")!r})
                print("ready", flush=True)
                while True:
                    m = bus.recv(5.0)
                    if m is None or m.arbitration_id == 0x7FF:
                        break
                    bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data,
                                         is_extended_id=False))
                bus.shutdown()
                """
            ),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    a = _bus(tmp_path)
    try:
        assert child.stdout.readline().strip() == "ready"
        for i in range(20):
            a.send(can.Message(arbitration_id=0x100 + 2 * i, data=bytes([i]), is_extended_id=False))
        got = [a.recv(5.0) for _ in range(20)]
        assert [(m.arbitration_id, m.data) for m in got] == [
            (0x101 + 2 * i, bytes([i])) for i in range(20)
        ]
        a.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
        assert child.wait(10) == 0
    finally:
        a.shutdown()
        if child.poll() is None:
            child.kill()


@pytest.fixture
def firmware_sim(tmp_path: Path) -> Iterator[Path]:
    """A firmware-sim process (ideal profile, camera on) on a private local bus; yields the
    bus profile. Afterwards: it stopped cleanly on SIGINT, no announcement is left."""
    profile = _profile(tmp_path)
    sim = subprocess.Popen(
        [str(BIN / "firmware-sim"), "--bus", str(profile), "--sim-profile", "ideal"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = []
        for line in sim.stdout:
            lines.append(line)
            if line.strip() == "ready":
                break
        assert lines and lines[-1].strip() == "ready", (lines, sim.stderr.read())
        yield profile
    finally:
        sim.send_signal(signal.SIGINT)
        try:
            assert sim.wait(20) == 0, sim.stderr.read()[-2000:]
        finally:
            if sim.poll() is None:
                sim.kill()
    assert list((tmp_path / "can").iterdir()) == []  # both ends removed their announcements


def _rover_hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / "rover-hil"), *args], cwd=ROOT, capture_output=True, text=True, timeout=180
    )


def test_a_real_time_drive_against_a_firmware_sim_process_on_this_host(
    firmware_sim: Path, tmp_path: Path
) -> None:
    """The hardware builder end to end without a VM: CAN between two processes, the serial
    lines on ptys, the camera through firmware-sim's socket (VO on its frames)."""
    out = tmp_path / "run"
    drive = _rover_hil(
        "drive", "--bus", str(firmware_sim), "--realtime", "--duration", "3", "--out", str(out),
        "--json",
    )  # fmt: skip
    assert drive.returncode == 0, drive.stderr[-2000:]
    summary = json.loads(drive.stdout)
    assert summary["exit_reason"] == "duration" and summary["clock"] == "wall"
    assert summary["ground_truth"] is False  # no simulator in this process
    assert summary["vo"]["frames"] > 30  # the camera socket's frames reached VO
    frames = read_can_log(out / "can.log")
    senders = {f.arbitration_id - 0x180 for f in frames if 0x181 <= f.arbitration_id <= 0x188}
    assert senders == set(range(1, 9))  # TPDO1 of every drive came over the local bus


def test_the_motor_bench_against_a_firmware_sim_process_on_this_host(firmware_sim: Path) -> None:
    """The bench opens a second bus beside the session's (its SYNC and heartbeat checks):
    neither may stall the simulator's answers (as Unix datagram sockets did: docs/vcan.md)."""
    bench = _rover_hil(
        "bench", "--bus", str(firmware_sim), "--motor", "1", "--motor", "5", "--json"
    )
    report = json.loads(bench.stdout) if bench.stdout.strip() else {}
    assert bench.returncode == 0, (report.get("failed"), bench.stderr[-2000:])
