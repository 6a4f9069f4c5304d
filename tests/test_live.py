"""The live stream (--live): a real WebSocket client (the `websockets` package, speaking the
Foxglove WebSocket protocol as Foxglove does) connects, subscribes, receives poses at the
rate they are logged, stalls, disconnects; the loops and the file never notice."""

from __future__ import annotations

import json
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from host_timing import kept_real_time  # pytest puts tests/ on sys.path (no __init__.py)
from test_layout import layout_topics  # pytest puts tests/ on sys.path (no __init__.py)
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from rover_hil.cli import main
from rover_hil.telemetry import RunRecorder, read_run
from rover_hil.telemetry import topics as tp
from rover_hil.telemetry.live import LiveServer, is_loopback
from rover_hil.telemetry.reader import read_mcap

ROOT = Path(__file__).resolve().parent.parent
SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30 accepts


class Viewer:
    """A minimal Foxglove WebSocket client: advertise -> subscribe -> binary message data
    (opcode 1, subscription id u32, log time u64, payload); opcode 2 is the server's time."""

    def __init__(self, address: str, rcvbuf: int | None = None) -> None:
        host, port = address.removeprefix("ws://").rsplit(":", 1)
        sock = socket.create_connection((host, int(port)), timeout=10)
        if rcvbuf is not None:  # a small window: a stalled viewer backs up fast
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock = sock
        # legacy=True: a connection without a `with` block (websockets 17)
        self.ws = connect(address, sock=sock, subprotocols=[SUBPROTOCOL], open_timeout=10,
                          max_size=None, legacy=True)  # fmt: skip
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.subs: dict[int, str] = {}  # subscription id -> topic
        self.received: list[tuple[str, int, bytes]] = []  # (topic, log time ns, payload)
        self.times: list[int] = []
        self.closed = False

    def _handle(self, m: bytes | str) -> None:
        if isinstance(m, str):
            msg = json.loads(m)
            if msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            return
        if m[0] == 2:  # the server's time (the run's log time): Foxglove's clock
            self.times.append(struct.unpack_from("<Q", m, 1)[0])
            return
        op, sid, t_ns = struct.unpack_from("<BIQ", m)
        if op == 1 and sid in self.subs:
            self.received.append((self.subs[sid], t_ns, bytes(m[13:])))

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                self._handle(self.ws.recv(timeout=left))
            except TimeoutError:
                return
            except ConnectionClosed:  # the run ended: the server is gone
                self.closed = True
                return

    def subscribe(self, *topics: str, timeout_s: float = 10.0) -> None:
        end = time.monotonic() + timeout_s
        while not all(t in self.channels for t in topics) and time.monotonic() < end:
            self.pump(0.05)
        missing = [t for t in topics if t not in self.channels]
        assert not missing, f"never advertised: {missing}"
        subs = []
        for t in topics:
            sid = len(self.subs) + 1
            self.subs[sid] = t
            subs.append({"id": sid, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def of(self, topic: str) -> list[tuple[int, bytes]]:
        return [(t, d) for tp_, t, d in self.received if tp_ == topic]

    def close(self) -> None:
        self.ws.close()

    def drop(self) -> None:
        """Disconnect without a closing handshake, as a crashed viewer does."""
        self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()


def _poses(viewer: Viewer, topic: str = "/rover/pose") -> list[float]:
    """The x of every received pose (decoded from the SDK's protobuf)."""
    from rover_hil.telemetry import encoding

    dec = encoding.Decoder(*encoding.channel_spec(topic, "foxglove.PoseInFrame"))
    return [dec(d)["pose"]["position"]["x"] for _, d in viewer.of(topic)]


def _producer(rec: RunRecorder, n: int, period_s: float, image: np.ndarray | None = None):
    """Logs n poses at `period_s` of wall time (x = i, run time i * 20 ms), a camera frame
    with each; returns the thread and the worst time one cycle's log calls took."""
    worst = [0.0]

    def run() -> None:
        for i in range(n):
            t0 = time.perf_counter()
            rec.log_pose("/rover/pose", 0.02 * i, float(i), 0.0, 0.0)
            if image is not None:
                rec.log_image("/camera/image", 0.02 * i, image)
            worst[0] = max(worst[0], time.perf_counter() - t0)
            time.sleep(period_s)

    th = threading.Thread(target=run)
    th.start()
    return th, worst


def test_a_viewer_receives_poses_at_the_rate_logged_and_the_latched_path(tmp_path: Path) -> None:
    live = LiveServer("127.0.0.1", 0)
    rec = RunRecorder(tmp_path / "run", live=live, flush_interval_s=0.1)
    rec.log_path(tp.PATH.name, 0.0, np.c_[np.linspace(0, 1, 5), np.zeros(5)])
    th, _ = _producer(rec, 100, 0.02)  # 2 s at 50 Hz
    viewer = Viewer(live.address)  # a channel is advertised with its first message
    viewer.subscribe("/rover/pose", "/path")  # the path was logged before: sent again
    t0 = time.monotonic()
    viewer.pump(1.5)
    elapsed = time.monotonic() - t0
    n_window = len(viewer.of("/rover/pose"))
    th.join()
    viewer.pump(0.5)
    viewer.close()
    rec.close()
    xs = _poses(viewer)
    assert len(viewer.of("/path")) == 1
    assert viewer.times and viewer.times == sorted(viewer.times)  # Foxglove's clock: run time
    # every pose from the first one received on, none lost, 20 ms apart in log time
    assert xs == [float(i) for i in range(int(xs[0]), 100)]
    times = np.diff([t for t, _ in viewer.of("/rover/pose")])
    assert np.all(times == 20_000_000)
    # and at the wall-clock rate they were logged (a generous band: a loaded host)
    assert 0.5 * 50 * elapsed <= n_window <= 100
    stats = live.stats()
    assert stats["clients"] == 1 and stats["subscriptions"] == 2 and stats["dropped"] == 0
    assert stats["sent"] == stats["offered"]


def test_a_stalled_viewer_loses_messages_but_not_the_loops_or_the_file(tmp_path: Path) -> None:
    live = LiveServer("127.0.0.1", 0, client_backlog=16)
    rec = RunRecorder(tmp_path / "run", live=live, camera_every_n=1, flush_interval_s=0.1)
    noise = np.random.default_rng(0).integers(0, 255, (480, 640), dtype=np.uint8)  # ~300 kB JPEG
    rec.log_pose("/rover/pose", 0.0, -1.0, 0.0, 0.0)  # advertises the channels
    rec.log_image("/camera/image", 0.0, noise)
    viewer = Viewer(live.address, rcvbuf=4096)
    viewer.subscribe("/rover/pose", "/camera/image")
    viewer.pump(0.2)
    viewer.received.clear()
    # The viewer stops reading (stalls) while 300 cycles are logged, as fast as they can be.
    th, worst = _producer(rec, 300, 0.0, noise)
    th.join(60)
    assert not th.is_alive()
    deadline = time.monotonic() + 30  # the live thread sends on: it never waits for a viewer
    while live.stats()["sent"] < live.stats()["offered"] and time.monotonic() < deadline:
        time.sleep(0.05)
    stats = live.stats()
    assert stats["sent"] == stats["offered"] == 602 and stats["dropped"] == 0
    viewer.pump(3.0)  # reading again: what the SDK still held, the oldest lost
    got = _poses(viewer)
    viewer.drop()  # and gone, without a goodbye
    rec.close()
    assert len(got) < 300, "a stalled viewer with a 16-message backlog lost nothing?"
    assert got == sorted(got)
    run = read_run(tmp_path / "run")
    assert rec.dropped == 0 and len(run.topics["/rover/pose"]) == 301  # the file has it all
    assert len(run.topics["/camera/image"]) == 301
    print(f"stalled viewer: received {len(got)} of 300 poses; worst cycle {worst[0] * 1e3:.1f} ms")


def test_a_stuck_live_thread_drops_and_counts_but_the_file_keeps_everything(
    tmp_path: Path,
) -> None:
    """The live thread cannot keep up (here: stuck in the SDK): its queue fills, what does
    not fit is dropped and counted (summary.json telemetry.live), the loops and the file go
    on; unstuck, it sends what it kept."""
    live = LiveServer("127.0.0.1", 0, queue_size=100)
    stuck, entered = threading.Event(), threading.Event()
    send = live._send

    def slow_send(item: tuple) -> None:
        entered.set()
        stuck.wait(30)
        send(item)

    live._send = slow_send  # type: ignore[method-assign]
    rec = RunRecorder(tmp_path / "run", live=live, flush_interval_s=0.1)
    rec.log_pose("/rover/pose", 0.0, 0.0, 0.0, 0.0)
    assert entered.wait(10)  # the live thread holds the first message
    t0 = time.perf_counter()
    for i in range(1, 501):
        rec.log_pose("/rover/pose", 0.02 * i, float(i), 0.0, 0.0)
    took = time.perf_counter() - t0
    stats = rec.live_stats()
    assert stats["offered"] == 501 and stats["dropped"] == 400  # 1 in hand, 100 queued
    stuck.set()
    rec.close()
    stats = rec.live_stats()
    assert stats["sent"] == 101 and stats["dropped"] == 400
    assert len(read_run(tmp_path / "run").topics["/rover/pose"]) == 501 and rec.dropped == 0
    assert took < 5.0  # 500 calls never waited for the stuck thread (about 2 ms unloaded)


def test_a_dropped_viewer_leaves_the_server_serving_the_next(tmp_path: Path) -> None:
    live = LiveServer("127.0.0.1", 0)
    rec = RunRecorder(None, live=live)
    th, _ = _producer(rec, 150, 0.01)
    first = Viewer(live.address)
    first.subscribe("/rover/pose")
    first.pump(0.3)
    first.drop()
    second = Viewer(live.address)
    second.subscribe("/rover/pose")
    second.pump(0.5)
    th.join()
    second.pump(0.3)
    second.close()
    rec.close()
    assert _poses(first) and _poses(second)
    assert live.stats()["clients"] == 2


def test_port_in_use_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        out = tmp_path / "run"
        code = main(["drive", "--duration", "0.2", "--out", str(out), "--live", str(port)])
    finally:
        taken.close()
    err = capsys.readouterr().err
    assert code == 2
    assert re.fullmatch(
        rf"rover-hil: error: --live {port}: cannot serve on 127.0.0.1:{port}: the port is "
        r"in use \(another rover-hil --live, or a Foxglove bridge\?\)\n",
        err,
    )
    assert not out.exists()  # refused before the run directory was made


def test_live_host_needs_live_and_a_non_loopback_host_is_warned_about(monkeypatch) -> None:
    import argparse

    from rover_hil.commands import live_args
    from rover_hil.errors import UsageError
    from rover_hil.sections import Telemetry

    tel = Telemetry(queue_size=100, flush_interval_s=0.5, camera_every_n=1, jpeg_quality=80)
    with pytest.raises(UsageError, match="--live-host: only with --live"):
        live_args.open_live(argparse.Namespace(live=None, live_host="127.0.0.1"), tel)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.1")
    assert not is_loopback("rover.local")

    class Fake:  # no socket is opened on another address by a test
        def __init__(self, host: str, port: int, **kw: object) -> None:
            self.address = f"ws://{host}:{port}"

    monkeypatch.setattr("rover_hil.telemetry.live.LiveServer", Fake)
    warned: list[str] = []
    monkeypatch.setattr(live_args.log, "warning", lambda fmt, *a: warned.append(fmt % a))
    live_args.open_live(argparse.Namespace(live=8765, live_host="0.0.0.0"), tel)
    assert warned and "unauthenticated" in warned[0] and "ws://0.0.0.0:8765" in warned[0]
    warned.clear()
    live_args.open_live(argparse.Namespace(live=8765, live_host="127.0.0.1"), tel)
    assert warned == []


def test_a_live_drive_streams_what_it_writes(tmp_path: Path) -> None:
    """`rover-hil drive --live` on the wall clock: a viewer gets the poses at 50 Hz, the
    same bytes as the MCAP, and summary.json counts it."""
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "rover_hil.cli", "drive", "--sim-profile", "ideal", "--realtime",
         "--duration", "6", "--out", str(out), "--live", "0", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        line = proc.stderr.readline()
        m = re.match(r"live: (ws://127\.0\.0\.1:\d+) \(in Foxglove", line)
        assert m, line
        viewer = Viewer(m.group(1))
        viewer.subscribe("/rover/pose", "/path", "/slips", "/wheels/feedback")
        w0 = time.time_ns()
        viewer.pump(2.0)
        w1 = time.time_ns()
        n_window = len(viewer.of("/rover/pose"))
        viewer.pump(60.0)  # to the end of the run, when the server goes
        assert viewer.closed
        viewer.close()
        stdout, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    summary = json.loads(stdout)
    assert summary["telemetry"]["live"]["clients"] == 1
    assert summary["telemetry"]["live"]["dropped"] == 0
    got = viewer.of("/rover/pose")
    steps = np.diff([t for t, _ in got])
    assert np.all(steps > 0) and np.all(steps % 20_000_000 == 0)
    loop = summary["loops"]["sensor"]
    if kept_real_time(loop["overruns"], loop["cycles"]):  # 50 Hz, unless the host could not
        assert np.median(steps) == 20_000_000
    else:  # a loaded host skips cycles (load 14: 4 in 5 steps were 40-180 ms): counted
        assert np.sum(steps // 20_000_000 - 1) > 0, loop
    # the same messages, byte for byte, as the file
    mcap = read_mcap(out / "telemetry.mcap")
    in_file = {(t, d) for topic, _, t, d in mcap.records if topic == "/rover/pose"}
    # while the viewer watched, it got what the run logged as the run logged it (the log
    # time is the wall clock here): all but the last 0.5 s of 50 Hz still in flight
    logged = sum(w0 <= t <= w1 for t, _ in in_file)
    assert logged >= 25 and n_window >= logged - 25, (n_window, logged)
    assert set(got) <= in_file and len(got) >= 0.5 * len(in_file)
    assert len(viewer.of("/path")) >= 1 and viewer.of("/slips")
    # docs/foxglove-layout.json opens this run: every topic it names is served and written
    named = set(layout_topics())
    assert named <= set(viewer.channels), named - set(viewer.channels)
    assert named <= {topic for topic, _, _, _ in mcap.records}


def _listening() -> set[str]:
    """This process's listening sockets: TCP in LISTEN, bound UDP, Unix sockets accepting
    connections (from /proc: the sockets among our file descriptors)."""
    ours = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            m = re.fullmatch(r"socket:\[(\d+)\]", os.readlink(f"/proc/self/fd/{fd}"))
        except OSError:
            continue
        if m:
            ours.add(m.group(1))
    found = set()
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{proto}") as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                local, state, inode = cols[1], cols[3], cols[9]
                listens = state == "0A" if proto.startswith("tcp") else not local.endswith(":0000")
                if inode in ours and listens:
                    found.add(f"{proto} {local}")
    with open("/proc/net/unix") as f:
        for line in f.readlines()[1:]:
            cols = line.split()
            if cols[6] in ours and int(cols[3], 16) & 0x10000:  # __SO_ACCEPTCON: listening
                found.add(f"unix {cols[7] if len(cols) > 7 else '(unnamed)'}")
    return found


def _sockets_during(argv: list[str]) -> tuple[int, set[str]]:
    """Run `rover-hil argv` here and collect every listening socket seen while it runs."""
    before = _listening()
    seen: set[str] = set()
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            seen.update(_listening())
            time.sleep(0.01)

    th = threading.Thread(target=watch)
    th.start()
    try:
        code = main(argv)
    finally:
        done.set()
        th.join()
    return code, seen - before


def test_nothing_listens_during_a_drive_without_live(tmp_path: Path, capsys) -> None:
    common = ["drive", "--sim-profile", "ideal", "--duration", "1", "--json"]
    code, opened = _sockets_during([*common, "--out", str(tmp_path / "a")])
    assert code == 0 and opened == set()
    # the check can see a listener: with --live it finds the live server's, on loopback
    code, opened = _sockets_during([*common, "--out", str(tmp_path / "b"), "--live", "0"])
    port = int(re.search(r"ws://127\.0\.0\.1:(\d+)", capsys.readouterr().err).group(1))
    assert code == 0 and opened == {f"tcp 0100007F:{port:04X}"}


def test_bench_live_streams_targets_feedback_and_results(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    short = ["--set", "drives.bench.drive_step_hold_s=0.5", "--set",
             "drives.bench.drive_ramp_hold_s=0.35", "--set", "drives.bench.steady_window_s=0.2"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "rover_hil.cli", *short, "bench", "--bus", "sim", "--motor", "1",
         "--live", "0", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        m = re.match(r"live: (ws://127\.0\.0\.1:\d+) ", proc.stderr.readline())
        assert m
        viewer = Viewer(m.group(1))
        viewer.subscribe("/log", "/wheels/feedback", timeout_s=30)
        viewer.subscribe("/wheels/targets", timeout_s=30)
        viewer.pump(60.0)  # to the end of the bench
        stdout, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    report = json.loads(stdout) if stdout.strip() else {}
    failed = [t for t in report.get("tests", []) if t["name"] in report.get("failed", [])]
    # the figures that failed, and SYNC's (at load 11, three suites at once, it failed once)
    assert proc.returncode == 0, (report.get("failed"), failed, report.get("sync"))
    assert report["live"]["clients"] == 1 and report["live"]["dropped"] == 0
    fb = viewer.of("/wheels/feedback")
    steps = np.diff([t for t, _ in fb]) / 1e6  # one per SYNC: 20 ms on the wall clock
    assert len(fb) > 50
    sync = report["sync"]
    if kept_real_time(sync["overruns"], sync["syncs"]):  # unless the host could not give 50 Hz
        assert 15 < np.median(steps) < 25  # (load 14: median 26 ms, the bench counted it)
    from rover_hil.telemetry import encoding

    dec = encoding.Decoder(*encoding.channel_spec("/log", "foxglove.Log"))
    lines = [dec(d)["message"] for _, d in viewer.of("/log")]
    assert "test: node 1 velocity ramp: pass" in lines, lines
    assert "test: heartbeat recovery: pass" in lines, lines
    assert viewer.of("/wheels/targets")


def test_close_wakes_the_live_thread_after_what_is_queued_is_sent(monkeypatch) -> None:
    """close() queues a wake-up behind what is queued: with a 30 s poll the thread still
    sends everything queued and ends at once (the old close waited out the poll)."""
    from rover_hil.telemetry import live as live_mod

    monkeypatch.setattr(live_mod, "_POLL_S", 30.0)
    live = LiveServer("127.0.0.1", 0)
    rec = RunRecorder(None, live=live)
    time.sleep(0.05)  # the thread is in its wait
    for i in range(50):
        rec.log_pose("/rover/pose", 0.02 * i, float(i), 0.0, 0.0)
    rec.close()  # joins the live thread for at most 5 s
    assert not live._thread.is_alive()
    stats = live.stats()
    assert stats["offered"] == 50 and stats["sent"] == 50 and stats["error"] is None
