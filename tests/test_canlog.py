"""can.log's lines are python-can's CanutilsLogWriter's, byte for byte (canlog.CandumpFile
formats the common frames itself and batches them)."""

from __future__ import annotations

import io

import can

from drivers.can_inprocess import shared_frame
from rover_hil.telemetry.canlog import CandumpFile


def _frames() -> list[can.Message]:
    m = can.Message
    plain = m(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False, timestamp=10.5)
    return [
        plain,
        shared_frame(plain, 10.25, "rover-hil-1-2", True),  # before the first: held at it
        m(arbitration_id=0x80, data=b"", is_extended_id=False, timestamp=11.0, is_rx=False),
        m(arbitration_id=0x1ABCDE, data=b"\x01\xff", is_extended_id=True, timestamp=11.1),
        m(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False, timestamp=12),
        m(arbitration_id=0x20000080, is_error_frame=True, data=bytes(8), timestamp=12.5),
        m(arbitration_id=0x123, data=bytes(12), is_fd=True, bitrate_switch=True, timestamp=13.0),
        m(arbitration_id=0x281, data=b"\xab", is_extended_id=False, timestamp=None),
        m(arbitration_id=0x281, data=b"\xab", is_extended_id=False, channel=3, timestamp=14.0),
        m(arbitration_id=0x281, data=b"\xab", is_extended_id=False, channel="7", timestamp=15.0),
        m(arbitration_id=0x281, data=b"\xab", is_extended_id=False, channel="vcan0", timestamp=1),
        shared_frame(plain, 1798162223.2603552, "rover-hil-1-2", True),
        shared_frame(plain, 1798162223.2603557, "rover-hil-1-2", False),
    ]


def _python_can(frames: list[can.Message], channel: str) -> bytes:
    raw = io.BytesIO()
    text = io.TextIOWrapper(raw, encoding="ascii", newline="\n")
    w = can.io.CanutilsLogWriter(text, channel=channel)
    for f in frames:
        w.on_message_received(f)
    text.flush()
    return raw.getvalue()


def _ours(frames: list[can.Message], channel: str, flush_every: int) -> bytes:
    raw = io.BytesIO()
    f = CandumpFile(raw, channel=channel)
    for i, msg in enumerate(frames, 1):
        f.write(msg)
        if i % flush_every == 0:
            f.flush(fsync=False)
    f.flush(fsync=False)
    assert f.frames == len(frames)
    return raw.getvalue()


def test_lines_are_python_cans_byte_for_byte() -> None:
    frames = _frames()
    for channel in ("can0", "5"):
        want = _python_can(frames, channel)
        assert want.count(b"\n") == len(frames)
        for every in (1, 3, len(frames) + 1):
            assert _ours(frames, channel, every) == want, (channel, every)


def test_the_first_frame_sets_the_floor_of_the_timestamps_also_when_it_is_an_error_frame() -> None:
    err = can.Message(arbitration_id=0x20000080, is_error_frame=True, data=bytes(8), timestamp=5)
    frames = [err, *_frames()]
    assert _ours(frames, "can0", 2) == _python_can(frames, "can0")


def test_lines_reach_the_stream_by_flush_and_in_batches() -> None:
    raw = io.BytesIO()
    f = CandumpFile(raw)
    msg = can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False, timestamp=1.0)
    f.write(msg)
    f._text.flush()
    assert raw.getvalue() == b""  # held until a flush or a full batch
    f.flush(fsync=False)
    assert raw.getvalue() == b"(1.000000) can0 181#01 R\n"
    for _ in range(CandumpFile._BATCH):
        f.write(msg)
    f._text.flush()
    assert raw.getvalue().count(b"\n") == 1 + CandumpFile._BATCH
    f.close()
