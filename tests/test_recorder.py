"""RunRecorder: round trips through independent readers, crash safety, full disk, full queue."""

from __future__ import annotations

import errno
import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import cv2
import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from rover_hil.telemetry import RunRecorder, read_can_log, read_run
from rover_hil.telemetry.reader import RunDirError, read_mcap

ROOT = Path(__file__).resolve().parent.parent


def _protobuf_class(schema) -> type:
    """A message class from a protobuf channel's own schema, with the protobuf package
    alone (not through rover_hil's decoder)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _mcap_messages(path: Path) -> list[tuple[str, str, str, int, object]]:
    """Every message through the `mcap` package's reader: JSON ones as dicts, protobuf
    ones as protobuf messages."""
    out = []
    classes: dict[str, type] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for sc, ch, m in reader.iter_messages(log_time_order=True):
            if ch.message_encoding == "protobuf":
                cls = classes.setdefault(sc.name, _protobuf_class(sc))
                msg: object = cls.FromString(m.data)
            else:
                msg = json.loads(m.data)
            out.append((ch.topic, sc.name, ch.message_encoding, m.log_time, msg))
    return out


def test_round_trip_through_the_mcap_reader_and_python_can(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "run", flush_interval_s=0.05, camera_every_n=3)
    targets = []
    for i in range(50):
        t = 0.02 * i
        rec.log_pose("/rover/pose", t, 0.01 * i, -0.002 * i, 0.1)
        payload = {"steering_rad": [0.1, 0.1, -0.1, -0.1], "wheel_rate_rad_s": np.full(4, 0.3 + i)}
        rec.log("/wheels/targets", t, payload)
        targets.append(payload)
        rec.log("/my/debug", t, {"k": i, "v": [1.5, float("nan")]})
    frames = [
        can.Message(
            arbitration_id=0x181 + i % 4,
            data=bytes([i, 255 - i]),
            is_extended_id=False,
            timestamp=1700000000.0 + i * 0.001,
        )  # fmt: skip
        for i in range(40)
    ]
    frames.append(can.Message(arbitration_id=0x701, is_remote_frame=True, is_extended_id=False,
                              timestamp=1700000001.0))  # fmt: skip
    listener = rec.can_listener()
    for f in frames:
        listener.on_message_received(f)
    rec.close()
    assert rec.error is None and rec.dropped == 0 and rec.rejected == 0

    msgs = _mcap_messages(tmp_path / "run" / "telemetry.mcap")
    by_topic: dict[str, list] = {}
    for topic, schema, enc, t_ns, data in msgs:
        # Foxglove's types in the SDK's protobuf encoding, ours in JSON
        assert enc == ("protobuf" if schema.startswith("foxglove.") else "json")
        by_topic.setdefault(topic, []).append((schema, t_ns, data))
    assert {k: len(v) for k, v in by_topic.items()} == {
        "/rover/pose": 50, "/wheels/targets": 50, "/my/debug": 50,
    }  # fmt: skip
    schema, t_ns, pose = by_topic["/rover/pose"][10]
    # Log times are epoch ns: the recorder's clock start plus run time (docs/telemetry.md).
    start = rec.origin_ns
    assert abs(start - time.time_ns()) < 60e9
    assert schema == "foxglove.PoseInFrame" and t_ns == start + 200_000_000
    sec, nsec = divmod(start + 200_000_000, 1_000_000_000)
    assert (pose.timestamp.seconds, pose.timestamp.nanos) == (sec, nsec)
    assert pose.frame_id == "slope"
    assert pose.pose.position.x == 0.01 * 10  # a double: the same float
    q = pose.pose.orientation
    assert 2 * np.arctan2(q.z, q.w) == pytest.approx(0.1)
    assert [d["wheel_rate_rad_s"] for _, _, d in by_topic["/wheels/targets"]] == [
        list(p["wheel_rate_rad_s"]) for p in targets
    ]
    assert by_topic["/my/debug"][3][2] == {"k": 3, "v": [1.5, None]}  # NaN is not JSON

    # every schema is named as Foxglove dispatches on: the SDK's own for its types, ours
    # valid JSON schemas titled with their name
    import foxglove.messages

    with open(tmp_path / "run" / "telemetry.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    for sc in summary.schemas.values():
        if sc.name.startswith("foxglove."):
            sdk = getattr(foxglove.messages, sc.name.split(".")[1]).get_schema()
            assert (sc.encoding, sc.data) == ("protobuf", sdk.data)
        else:
            assert sc.encoding == "jsonschema"
            assert json.loads(sc.data)["title"] == sc.name

    back = list(can.LogReader(str(tmp_path / "run" / "can.log")))
    assert len(back) == len(frames)
    for a, b in zip(frames, back, strict=True):
        assert (a.arbitration_id, bytes(a.data), a.is_remote_frame, a.is_extended_id) == (
            b.arbitration_id, bytes(b.data), b.is_remote_frame, b.is_extended_id,
        )  # fmt: skip
        assert b.timestamp == pytest.approx(a.timestamp, abs=1e-6)


def test_frames_from_a_real_virtual_bus_reach_can_log(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "run", flush_interval_s=0.05)
    rx = can.Bus(interface="virtual", channel="rec-test")
    tx = can.Bus(interface="virtual", channel="rec-test")
    notifier = can.Notifier(rx, [rec.can_listener()])
    try:
        for i in range(20):
            tx.send(can.Message(arbitration_id=0x200 + i, data=[i] * 8, is_extended_id=False))
        deadline = time.monotonic() + 5
        while rec.frames_written < 20 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        notifier.stop()
        rx.shutdown()
        tx.shutdown()
        rec.close()
    back = list(can.LogReader(str(tmp_path / "run" / "can.log")))
    assert [m.arbitration_id for m in back] == [0x200 + i for i in range(20)]
    assert all(bytes(m.data) == bytes([i] * 8) for i, m in enumerate(back))


def test_camera_frames_are_thinned_and_decodable(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "run", camera_every_n=3)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(10)]
    for i, img in enumerate(frames):
        rec.log_image("/camera/image", 0.1 * i, img)
    rec.close()
    run = read_run(tmp_path / "run")
    cam = run.topics["/camera/image"]
    assert cam.schema == "foxglove.CompressedImage"
    assert np.allclose(cam.t_s, [0.0, 0.3, 0.6, 0.9])  # calls 0, 3, 6, 9
    assert cam.messages[1]["format"] == "jpeg" and cam.messages[1]["frame_id"] == "camera"
    jpg = np.frombuffer(cam.messages[1]["data"], np.uint8)
    back = cv2.imdecode(jpg, cv2.IMREAD_GRAYSCALE)
    assert back.shape == (48, 64)
    assert np.mean(np.abs(back.astype(int) - frames[3].astype(int))) < 40  # lossy, same image


def test_bad_input_is_counted_not_raised_and_close_is_idempotent(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "run")
    rec.log("/x", -1.0, {"a": 1})
    rec.log("/x", float("nan"), {"a": 1})
    rec.log("/x", 1.0, {"a": object()})
    rec.log_image("/camera/image", 0.0, np.zeros((4, 4), np.float32))
    rec.log("/x", 2.0, {"a": 2})
    rec.close()
    rec.close()
    assert rec.rejected == 4 and rec.error is None
    assert [m["a"] for m in read_run(tmp_path / "run").topics["/x"].messages] == [2]
    rec.log("/x", 3.0, {"a": 3})  # after close: dropped, no exception
    assert rec.dropped == 1


def test_config_and_summary_files(tmp_path: Path, config_dir: Path) -> None:
    from rover_hil import config

    cfg = config.load(config_dir)
    rec = RunRecorder.from_config(tmp_path / "run", cfg.control.telemetry)
    rec.write_config(cfg.to_dict())
    rec.write_summary({"dropped": rec.dropped, "lateral_error_m": np.float64(0.01), "x": np.nan})
    rec.close()
    run = read_run(tmp_path / "run")
    assert run.config == cfg.to_dict()
    # libyaml writes it: the very text of PyYAML's own safe_dump, layout included
    assert (tmp_path / "run" / "config.yaml").read_text() == yaml.safe_dump(
        cfg.to_dict(), sort_keys=False, default_flow_style=None
    )
    assert run.summary == {"dropped": 0, "lateral_error_m": 0.01, "x": None}
    assert not list((tmp_path / "run").glob(".*.tmp"))


class _Disk(io.BufferedWriter):
    """A real file whose writes fail with ENOSPC past `budget` bytes, or block on `gate`."""

    def __init__(self, path: Path, budget: int | None = None, gate: threading.Event | None = None):
        super().__init__(io.FileIO(path, "w"))
        self.budget = budget
        self.gate = gate
        self.armed = False

    def write(self, b: bytes) -> int:  # type: ignore[override]
        if self.armed and self.gate is not None:
            self.gate.wait()
        if self.budget is not None:
            if len(b) > self.budget:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.budget -= len(b)
        return super().write(b)


def test_disk_full_sets_error_and_never_raises_into_the_caller(tmp_path: Path) -> None:
    disks: list[_Disk] = []

    def opener(path: Path) -> _Disk:
        disks.append(_Disk(path, budget=20_000 if path.name == "telemetry.mcap" else None))
        return disks[-1]

    rec = RunRecorder(tmp_path / "run", opener=opener, flush_interval_s=0.02, fsync=False)
    deadline = time.monotonic() + 10
    i = 0
    while rec.error is None and time.monotonic() < deadline:
        rec.log("/my/timing", 0.001 * i, {"loop": "sensor", "lateness_ms": 0.1, "exec_ms": i})
        i += 1
        if i % 100 == 0:
            time.sleep(0.01)  # let the writer run into the full disk
    assert rec.error is not None and "No space left" in rec.error
    before = rec.dropped
    for j in range(100):
        rec.log("/my/timing", 100.0 + j, {"loop": "sensor"})
    assert rec.dropped == before + 100
    rec.close()  # must not raise either
    assert rec.error is not None


def test_full_queue_drops_and_counts_without_blocking(tmp_path: Path) -> None:
    gate = threading.Event()
    disks: list[_Disk] = []

    def opener(path: Path) -> _Disk:
        disks.append(_Disk(path, gate=gate))
        return disks[-1]

    rec = RunRecorder(tmp_path / "run", opener=opener, queue_size=10, flush_interval_s=0.01,
                      fsync=False, chunk_size_bytes=64)  # fmt: skip
    for d in disks:
        d.armed = True  # from now on the "disk" hangs until the gate opens
    done = threading.Event()

    def producer() -> None:
        for i in range(200):
            rec.log("/x", 0.01 * i, {"i": i})
        done.set()

    th = threading.Thread(target=producer)
    th.start()
    finished = done.wait(10)  # a blocking log() would hang here until the gate opened
    gate.set()
    th.join()
    assert finished, "log() blocked on a stalled disk"
    rec.close()
    n = len(_mcap_messages(tmp_path / "run" / "telemetry.mcap"))
    assert rec.dropped >= 200 - 10 - 2  # the queue, plus what the writer held
    assert n + rec.dropped == 200


CHILD = textwrap.dedent(
    """
    import json, signal, sys, time
    import can
    from pathlib import Path
    from rover_hil.telemetry import RunRecorder
    rec = RunRecorder(Path(sys.argv[1]), flush_interval_s=float(sys.argv[2]))
    lst = rec.can_listener()
    n = 0
    def stop(signum, frame):
        rec.close()
        print(json.dumps({"logged": n, "dropped": rec.dropped, "error": rec.error}), flush=True)
        sys.exit(0)
    signal.signal(signal.SIGTERM, stop)
    t0 = time.monotonic()
    print("started", flush=True)
    while True:
        t = time.monotonic() - t0
        rec.log("/seq", t, {"i": n})
        lst.on_message_received(can.Message(arbitration_id=0x181, data=n.to_bytes(4, "little"),
                                            is_extended_id=False, timestamp=t))
        n += 1
        time.sleep(0.005)
    """
)


def _start_child(tmp_path: Path, flush_s: float) -> tuple[subprocess.Popen, float]:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, str(script), str(tmp_path / "run"), str(flush_s)],
        stdout=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    assert proc.stdout.readline().strip() == "started"
    return proc, time.monotonic()


def test_sigkill_leaves_everything_older_than_one_second_readable(tmp_path: Path) -> None:
    proc, t_start = _start_child(tmp_path, flush_s=0.25)
    time.sleep(3.0)
    t_kill = time.monotonic() - t_start  # child run time at the kill, give or take ms
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    proc.stdout.close()

    mcap = read_mcap(tmp_path / "run" / "telemetry.mcap")
    records, complete = mcap.records, mcap.complete
    assert not complete
    seq = [json.loads(d)["i"] for topic, _, _, d in records if topic == "/seq"]
    # the clock metadata survives the kill: run time comes back from epoch log times
    assert mcap.start_ns > 0
    t_last = (max(t for _, _, t, _ in records) - mcap.start_ns) * 1e-9
    assert seq == list(range(len(seq)))  # a contiguous prefix, nothing lost in between
    assert t_last >= t_kill - 1.0
    frames = read_can_log(tmp_path / "run" / "can.log")
    ids = [int.from_bytes(f.data, "little") for f in frames]
    assert ids == list(range(len(ids)))
    assert frames[-1].timestamp >= t_kill - 1.0
    run = read_run(tmp_path / "run")
    assert not run.complete and len(run.topics["/seq"]) == len(seq)


def test_sigterm_finalises_every_file(tmp_path: Path) -> None:
    proc, _ = _start_child(tmp_path, flush_s=0.5)
    time.sleep(1.5)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0
    report = json.loads(out.strip().splitlines()[-1])
    assert report["error"] is None
    msgs = _mcap_messages(tmp_path / "run" / "telemetry.mcap")  # needs the footer
    assert len(msgs) == report["logged"] - report["dropped"] > 50
    frames = list(can.LogReader(str(tmp_path / "run" / "can.log")))
    assert len(frames) == len(msgs)


def test_reader_refuses_what_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(RunDirError, match="no such run directory"):
        read_run(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunDirError, match="no telemetry.mcap"):
        read_run(tmp_path / "empty")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "telemetry.mcap").write_bytes(b"hello world, not mcap")
    with pytest.raises(RunDirError, match="not an MCAP file"):
        read_run(tmp_path / "bad")


def test_encode_takes_numpy_int_keys_and_non_finite() -> None:
    from rover_hil.telemetry.recorder import encode

    strided = np.arange(6.0).reshape(2, 3)[:, ::2]  # not C-contiguous: through the fallback
    payload = {
        "a": np.arange(3.0),
        1: np.float32(0.5),
        "b": strided,
        "c": (np.int64(7), float("inf")),
        "d": np.array([1.0, np.nan]),
    }
    assert json.loads(encode(payload)) == {
        "a": [0.0, 1.0, 2.0],
        "1": 0.5,
        "b": [[0.0, 2.0], [3.0, 5.0]],
        "c": [7, None],
        "d": [1.0, None],
    }


def test_descriptors_are_built_at_open_not_at_the_loops_first_message(tmp_path: Path) -> None:
    """The first protobuf descriptor (protobuf's import and pool: up to ~100 ms in a fresh
    process) is built when the recorder opens: the loops' first /log line and pose reuse it."""
    from rover_hil.telemetry import encoding, topics

    encoding._descriptor.cache_clear()
    rec = RunRecorder(tmp_path / "run", deferred_clock=True)
    built = encoding._descriptor.cache_info()
    assert built.currsize >= 5  # Log, PoseInFrame, FrameTransform, SceneUpdate, CompressedImage
    rec.start_clock(time.time_ns(), "wall")
    rec.log(topics.EVENTS, 0.0, topics.SupervisorEvent("state", None, "started"))
    rec.log_pose("/rover/pose", 0.02, 0.0, 0.0, 0.0)
    assert encoding._descriptor.cache_info().misses == built.misses  # nothing built since
    rec.close()
    run = read_run(tmp_path / "run")
    assert [len(run.topics[t].messages) for t in ("/log", "/rover/pose")] == [1, 1]


def test_close_wakes_the_writer_instead_of_waiting_out_its_drain_interval(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """close() sets an Event the writer waits on: with a 30 s drain interval it still returns
    at once, every message written (a close that slept out the interval would take 30 s)."""
    from rover_hil.telemetry import recorder

    monkeypatch.setattr(recorder, "DRAIN_INTERVAL_S", 30.0)
    rec = RunRecorder(tmp_path / "run", flush_interval_s=60.0)
    time.sleep(0.05)  # the writer is in its wait
    for i in range(100):
        rec.log("/my/debug", 0.01 * i, {"k": i})
    rec.close(timeout_s=5.0)  # a writer still waiting at 5 s: error "did not finish"
    assert rec.error is None and not rec._thread.is_alive()
    assert [m["k"] for m in read_run(tmp_path / "run").topics["/my/debug"].messages] == list(
        range(100)
    )


def test_messages_of_one_cycle_share_their_log_time_and_a_bad_time_is_rejected(
    tmp_path: Path,
) -> None:
    rec = RunRecorder(tmp_path / "run")
    rec.log("/x", 1.0, {"a": 1})
    rec.log("/x", 1.0, {"a": 2})
    rec.log("/x", np.zeros(2), {"a": 3})  # not a time: counted, not raised
    rec.log("/x", 2.0, {"a": 4})
    rec.close()
    assert rec.rejected == 1
    t = read_run(tmp_path / "run").topics["/x"].t_s
    assert [m["a"] for m in read_run(tmp_path / "run").topics["/x"].messages] == [1, 2, 4]
    assert t[0] == t[1] and t[2] - t[0] == pytest.approx(1.0)


def test_a_log_later_call_logs_its_messages_in_its_place_from_the_writer(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "run", flush_interval_s=0.05)
    main = threading.get_ident()
    threads: list[int] = []

    def tap(t: float, values: list[float]) -> None:
        threads.append(threading.get_ident())
        rec.log("/b", t, {"v": values})
        rec.log_pose("/pose", t, values[0], values[1], 0.5)

    for i in range(30):
        t = 0.02 * i
        rec.log("/a", t, {"i": i})
        rec.log_later(tap, t, [float(i), -float(i)])
        rec.log("/c", t, {"i": i})
    rec.close()
    msgs = _mcap_messages(tmp_path / "run" / "telemetry.mcap")
    # the writer made them (the loop only queued the call), in the call's place: the file
    # holds what calling tap() in the loop would have written, in the same order
    assert threads and main not in threads
    assert [m[0] for m in msgs] == ["/a", "/b", "/pose", "/c"] * 30
    assert [m[4]["v"] for m in msgs if m[0] == "/b"] == [[float(i), -float(i)] for i in range(30)]
    assert [m[4].pose.position.x for m in msgs if m[0] == "/pose"] == [float(i) for i in range(30)]
    assert rec.messages_written == 120 and rec.dropped == 0


def test_log_later_runs_at_once_before_the_clock_and_without_a_writer(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "run", deferred_clock=True)
    calls: list[int] = []
    rec.log_later(lambda: calls.append(threading.get_ident()))  # before start_clock()
    assert calls == [threading.get_ident()]
    rec.start_clock(time.time_ns(), "wall")
    rec.close()
    rec.log_later(lambda: calls.append(0))  # closed: at once, its messages dropped as any
    assert calls[-1] == 0


def test_a_log_later_tap_that_raises_stops_the_telemetry_and_names_itself(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "run", flush_interval_s=0.05)

    def broken_tap(t: float) -> None:
        raise KeyError("x_m")

    rec.log("/a", 0.0, {"i": 0})
    rec.log_later(broken_tap, 0.0)
    rec.close()
    assert rec.error is not None and "broken_tap" in rec.error and "KeyError" in rec.error
