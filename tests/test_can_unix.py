"""The `unixsock` python-can interface (drivers/can_unix.py): a CAN bus between processes of
one machine without vcan, and on it the two-process run of the hardware path on this host:
`firmware-sim` in its own process with its ptys and camera socket, `rover-hil drive` through
the hardware builder, as the VM job does on SocketCAN (tests/test_vcan_two_process.py)."""

from __future__ import annotations

import json
import logging
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import can
import pytest

from drivers.can_unix import UnixSocketBus
from rover_hil.telemetry.reader import read_can_log

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _bus(tmp_path: Path, **kw: object) -> can.BusABC:
    return can.Bus(interface="unixsock", channel=str(tmp_path / "can"), **kw)


def test_frames_reach_every_other_bus_with_their_kind_and_the_sender_its_own_copy(
    tmp_path: Path,
) -> None:
    a = _bus(tmp_path, receive_own_messages=True)
    b, c = _bus(tmp_path), _bus(tmp_path)
    try:
        assert isinstance(a, UnixSocketBus)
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
    assert list((tmp_path / "can").iterdir()) == []  # every socket removed at shutdown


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


def test_a_socket_left_by_a_dead_process_is_removed_and_frames_go_on(tmp_path: Path) -> None:
    (tmp_path / "can").mkdir()
    stale = tmp_path / "can" / "99999-dead.can"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(stale))
    s.close()  # the file stays, nobody reads it: what a killed process leaves
    a, b = _bus(tmp_path), _bus(tmp_path)
    try:
        a.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        assert not stale.exists()
        assert b.recv(1.0).arbitration_id == 0x100
    finally:
        a.shutdown()
        b.shutdown()


def test_a_peer_that_does_not_read_loses_frames_and_the_sender_goes_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    a = _bus(tmp_path, send_timeout=0.01)
    deaf = _bus(tmp_path)
    try:
        with caplog.at_level(logging.WARNING, logger="drivers.can_unix"):
            for i in range(40):  # more than any datagram queue holds (net.unix.max_dgram_qlen)
                a.send(can.Message(arbitration_id=0x200, data=bytes([i]), is_extended_id=False))
        lost = [r for r in caplog.records if "does not read its frames" in r.getMessage()]
        assert len(lost) == 1  # once per peer
        first = deaf.recv(1.0)
        assert first is not None and first.data == b"\x00"  # what it kept is in order
    finally:
        a.shutdown()
        deaf.shutdown()


def test_frames_cross_between_two_processes(tmp_path: Path) -> None:
    """A child process echoes every frame with its identifier + 1."""
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(
                f"""
                import can
                bus = can.Bus(interface="unixsock", channel={str(tmp_path / "can")!r})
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


def test_a_real_time_drive_against_a_firmware_sim_process_on_this_host(tmp_path: Path) -> None:
    """The hardware builder end to end without a VM: CAN between two processes, the serial
    lines on ptys, the camera through firmware-sim's socket (VO on its frames)."""
    profile = tmp_path / "unix.yaml"
    profile.write_text(
        f"interface: unixsock\nchannel: {tmp_path / 'can'}\nbitrate: 1000000\n"
        f"sim_link_dir: {tmp_path / 'link'}\n"
    )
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
        out = tmp_path / "run"
        drive = subprocess.run(
            [str(BIN / "rover-hil"), "drive", "--bus", str(profile), "--realtime"]
            + ["--duration", "3", "--out", str(out), "--json"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert drive.returncode == 0, drive.stderr[-2000:]
        summary = json.loads(drive.stdout)
        assert summary["exit_reason"] == "duration" and summary["clock"] == "wall"
        assert summary["ground_truth"] is False  # no simulator in this process
        assert summary["vo"]["frames"] > 30  # the camera socket's frames reached VO
        frames = read_can_log(out / "can.log")
        senders = {f.arbitration_id - 0x180 for f in frames if 0x181 <= f.arbitration_id <= 0x188}
        assert senders == set(range(1, 9))  # TPDO1 of every drive came over the unix bus
    finally:
        sim.send_signal(signal.SIGINT)
        try:
            assert sim.wait(20) == 0, sim.stderr.read()[-2000:]
        finally:
            if sim.poll() is None:
                sim.kill()
    assert list((tmp_path / "can").iterdir()) == []  # both ends removed their sockets
