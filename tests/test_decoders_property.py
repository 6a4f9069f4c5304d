"""Property-based tests of the decoders that face the wire and of config validation: any
input either decodes to exactly what was sent, or is counted / rejected with one line, and
nothing raises anything else."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from drivers.camera_frames import FrameDecoder
from firmware_sim.camera import encode_frame
from rover_hil import config
from rover_hil.validate import ConfigError

ROOT = Path(__file__).resolve().parent.parent


def _frame(seq: int) -> tuple[bytes, np.ndarray]:
    img = (np.arange(24 * 16, dtype=np.uint32).reshape(16, 24) * (seq + 3) % 251).astype(np.uint8)
    return encode_frame(img, 0.1 * seq, seq), img


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.booleans(), st.binary(min_size=0, max_size=64)), min_size=1, max_size=8),
    st.integers(1, 97),
)
def test_camera_stream_decodes_exactly_the_frames_sent(parts, chunk: int) -> None:
    """Frames interleaved with garbage, cut into arbitrary chunks: the decoder returns
    exactly the frames, in order (a fake frame would need two matching CRC-32s)."""
    stream = b""
    sent = []
    for i, (with_frame, garbage) in enumerate(parts):
        stream += garbage
        if with_frame:
            data, img = _frame(i)
            stream += data
            sent.append((i, img))
    dec = FrameDecoder()
    got = []
    for k in range(0, len(stream), chunk):
        got.extend(dec.feed(stream[k : k + chunk]))
    assert [f.seq for f in got] == [i for i, _ in sent]
    for f, (_, img) in zip(got, sent, strict=True):
        np.testing.assert_array_equal(f.image, img)


@settings(max_examples=40, deadline=None)
@given(st.binary(min_size=0, max_size=400))
def test_camera_decoder_survives_any_bytes(data: bytes) -> None:
    dec = FrameDecoder()
    dec.feed(data)  # must not raise
    good, _ = _frame(1)
    assert [f.seq for f in dec.feed(good)] == [1]


# --------------------------------------------------------------------------- PDO payloads
@pytest.fixture(scope="module")
def master():
    """A configured master (its TPDO map filled in) against the emulated drives."""
    import asyncio
    import uuid

    import can

    from drivers.motors import MotorController
    from firmware_sim.drives import MotorNodes

    cfg = config.load()
    channel = f"prop-{uuid.uuid4().hex}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    eds = ROOT / "config" / "drives.eds"
    drives = MotorNodes(sim_bus, cfg, eds)
    drives.start()
    mc = MotorController(cfg, bus, eds)
    loop = asyncio.new_event_loop()
    loop.run_until_complete(mc.start())
    yield mc
    loop.run_until_complete(mc.close())
    loop.close()
    drives.stop()
    bus.shutdown()
    sim_bus.shutdown()


@settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.sampled_from([0x181, 0x182, 0x285, 0x288]), st.binary(min_size=0, max_size=8))
def test_any_pdo_payload_is_decoded_or_counted(master, cob: int, data: bytes) -> None:
    before = dict(master.frame_errors)
    master._on_tpdo(cob, bytearray(data), 0.0)  # must not raise
    if len(data) < 6:  # TPDO1: statusword + position, TPDO2: velocity + torque: 6 bytes
        assert master.frame_errors.get("short_pdo", 0) == before.get("short_pdo", 0) + 1
    else:
        node = master.nodes[cob & 0x7F]
        a, b = struct.unpack_from("<Hi" if cob < 0x200 else "<ih", data)
        if cob < 0x200:
            assert (node.sw, node.pos) == (a, b)


# --------------------------------------------------------------------------- config
_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.sampled_from(
        [
            ("rover.yaml", ("wheel", "radius_m")),
            ("rover.yaml", ("limits", "steering_max_deg")),
            ("control.yaml", ("gains", "k1")),
            ("control.yaml", ("loops", "control_hz")),
            ("drives.yaml", ("drive_node_ids",)),
            ("sensors.yaml", ("camera", "width_px")),
            ("sim.yaml", ("plant", "step_s")),
            ("bus/sim.yaml", ("interface",)),
        ]
    ),
    _VALUES,
)
# found by Hypothesis: sensor_hz / control_hz overflowed to inf and round() traced back
@example(target=("control.yaml", ("loops", "control_hz")), value=2.225073858507e-311)
def test_config_accepts_or_names_the_key(tmp_path_factory, target, value) -> None:
    fname, keys = target
    d = tmp_path_factory.mktemp("cfg") / "config"
    shutil.copytree(ROOT / "config", d)
    path = d / fname
    raw = yaml.safe_load(path.read_text())
    node = raw
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    path.write_text(yaml.safe_dump(raw))
    try:
        config.load(d)
    except ConfigError as e:
        text = str(e)
        assert "\n" not in text
        assert text.startswith(str(path)), text
        assert ".".join(keys) in text or "node ids" in text or "loops" in text, text
