"""Serial frame formats (docs/protocol.md): encoders and decoders of drivers/serial_frames.py,
and the emulators of firmware_sim/serial_sensors.py that produce the bytes."""

from __future__ import annotations

import itertools
import math
import struct
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.serial_frames import (
    GYRO_FRAME_LEN,
    GYRO_HEADER,
    GYRO_STATUS_SATURATED,
    GYRO_STATUS_VALID,
    INCLINO_FRAME_LEN,
    GyroDecoder,
    InclinometerDecoder,
    crc16_ccitt,
    encode_gyro,
    encode_inclinometer,
)
from firmware_sim.serial_sensors import GyroEmulator, InclinometerEmulator, SerialLink
from rover_hil.config import load


@pytest.fixture(scope="module")
def cfg():
    return load()


# ---------------------------------------------------------------------- the documented bytes
def test_crc_is_ccitt_false_check_value() -> None:
    assert crc16_ccitt(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE
    assert crc16_ccitt(b"") == 0xFFFF  # init, no final XOR


def test_crc_equals_the_bitwise_definition() -> None:
    """crc16_ccitt is binascii's C routine: the same CRC as the definition, bit by bit."""

    def bitwise(data: bytes) -> int:
        crc = 0xFFFF
        for byte in data:
            crc ^= byte << 8
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        return crc

    rng = np.random.default_rng(7)
    for n in (1, 2, 8, 19, 64):
        for _ in range(50):
            data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            assert crc16_ccitt(data) == crc16_ccitt(bytearray(data)) == bitwise(data)


def test_worked_examples_of_protocol_doc() -> None:
    assert encode_gyro(7, 0x01, 1.5) == bytes.fromhex("a55a07013fc000005a50")
    assert encode_inclinometer(1.234, -0.456) == b"X=+01.234,Y=-00.456*0F7B\r\n"
    assert len(encode_gyro(0, 0, 0.0)) == GYRO_FRAME_LEN
    assert len(encode_inclinometer(-89.9, 0.0)) == INCLINO_FRAME_LEN


def test_units_and_signs_decode_to_radians() -> None:
    (g,) = GyroDecoder().feed(encode_gyro(3, GYRO_STATUS_VALID, -90.0), rx_time=1.5)
    assert g.yaw_rate_rad_s == pytest.approx(-math.pi / 2)
    assert (g.seq, g.status, g.rx_time) == (3, GYRO_STATUS_VALID, 1.5)
    (i,) = InclinometerDecoder().feed(encode_inclinometer(10.0, -5.0))
    assert i.roll_rad == pytest.approx(math.radians(10.0))
    assert i.pitch_rad == pytest.approx(math.radians(-5.0))


def test_encoders_reject_out_of_range_fields() -> None:
    with pytest.raises(ValueError, match="seq"):
        encode_gyro(256, 0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        encode_inclinometer(float("nan"), 0.0)
    # Beyond the field's width the value saturates instead of breaking the fixed layout.
    line = encode_inclinometer(123.0, -500.0)
    assert line.startswith(b"X=+99.999,Y=-99.999*")


# ---------------------------------------------------------------------- round trips
@given(
    st.integers(0, 255),
    st.integers(0, 255),
    st.floats(width=32, allow_nan=False, allow_infinity=False),
)
def test_gyro_round_trip(seq: int, status: int, rate: float) -> None:
    (s,) = GyroDecoder().feed(encode_gyro(seq, status, rate))
    assert (s.seq, s.status) == (seq, status)
    assert s.yaw_rate_rad_s == math.radians(rate)  # float32 values pass unchanged


@given(st.floats(-99.999, 99.999), st.floats(-99.999, 99.999))
def test_inclinometer_round_trip_within_half_an_lsb(x: float, y: float) -> None:
    (s,) = InclinometerDecoder().feed(encode_inclinometer(x, y))
    assert abs(math.degrees(s.roll_rad) - x) <= 0.0005 + 1e-9
    assert abs(math.degrees(s.pitch_rad) - y) <= 0.0005 + 1e-9


# ---------------------------------------------------------------------- garbage and resync
def _valid_alone(decoder_cls: type, window: bytes) -> bool:
    return len(decoder_cls().feed(window)) == 1


def _check_stream(
    decoder_cls: type, frames: list[bytes], garbages: list[bytes], cuts: list[int]
) -> GyroDecoder | InclinometerDecoder:
    """Interleave garbage and valid frames, feed in arbitrary chunks, and compare with the
    frames put in. Exact unless the stream itself holds CRC-valid windows that are not the
    inserted frames (garbage that legitimately fakes a frame): each such window may add one
    sample and cost at most one real frame (the one it overlaps)."""
    stream = bytearray(garbages[0])
    starts = []
    for f, g in zip(frames, garbages[1:], strict=True):
        starts.append(len(stream))
        stream += f + g
    stream = bytes(stream)
    length = decoder_cls.length
    fakes = sum(
        1
        for p in range(len(stream) - length + 1)
        if p not in set(starts) and _valid_alone(decoder_cls, stream[p : p + length])
    )
    dec = decoder_cls()
    got = []
    edges = sorted({min(c, len(stream)) for c in cuts} | {0, len(stream)})
    for a, b in itertools.pairwise(edges):
        got += dec.feed(stream[a:b])
    expected = [decoder_cls().feed(f)[0] for f in frames]
    if fakes == 0:
        assert got == expected
        assert dec.frames == len(frames)
        # Trailing garbage may still be held as a possible frame start.
        assert dec.garbage_bytes + dec.pending_bytes == sum(map(len, garbages))
    else:
        missing = Counter(expected) - Counter(got)
        extra = Counter(got) - Counter(expected)
        assert sum(missing.values()) <= fakes
        assert sum(extra.values()) <= fakes
    assert dec.bytes == len(stream)
    return dec


gyro_frames = st.builds(
    encode_gyro,
    st.integers(0, 255),
    st.integers(0, 255),
    st.floats(width=32, allow_nan=False, allow_infinity=False),
)
# Garbage that is hard on a scanner: random bytes, lone headers, truncated frames, and
# whole valid frames (which garbage can legitimately contain).
gyro_garbage = st.one_of(
    st.binary(max_size=40),
    st.just(GYRO_HEADER),
    st.builds(lambda f, k: f[:k], gyro_frames, st.integers(1, GYRO_FRAME_LEN - 1)),
    st.builds(lambda a, f: a + f, st.binary(max_size=5), gyro_frames),
    st.lists(st.sampled_from([0xA5, 0x5A, 0x00, 0xFF]), max_size=30).map(bytes),
)


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_gyro_frames_survive_interleaved_garbage(data: st.DataObject) -> None:
    frames = data.draw(st.lists(gyro_frames, max_size=12))
    garbages = data.draw(st.lists(gyro_garbage, min_size=len(frames) + 1, max_size=len(frames) + 1))
    cuts = data.draw(st.lists(st.integers(0, 600), max_size=20))
    _check_stream(GyroDecoder, frames, garbages, cuts)


inclino_frames = st.builds(
    encode_inclinometer, st.floats(-99.999, 99.999), st.floats(-99.999, 99.999)
)
inclino_garbage = st.one_of(
    st.binary(max_size=40),
    st.text(alphabet="XY=+-.,*0123456789ABCDEF\r\n", max_size=40).map(str.encode),
    st.builds(lambda f, k: f[:k], inclino_frames, st.integers(1, INCLINO_FRAME_LEN - 1)),
    st.builds(lambda a, f: a + f, st.binary(max_size=5), inclino_frames),
)


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_inclinometer_lines_survive_interleaved_garbage(data: st.DataObject) -> None:
    frames = data.draw(st.lists(inclino_frames, max_size=10))
    garbages = data.draw(
        st.lists(inclino_garbage, min_size=len(frames) + 1, max_size=len(frames) + 1)
    )
    cuts = data.draw(st.lists(st.integers(0, 800), max_size=20))
    _check_stream(InclinometerDecoder, frames, garbages, cuts)


def test_resyncs_count_each_run_of_garbage() -> None:
    frames = [encode_gyro(i, 1, float(i)) for i in range(4)]
    stream = b"\x00\x01" + frames[0] + frames[1] + b"\xa5\x5a\x99" + frames[2] + frames[3]
    dec = GyroDecoder()
    out = [s for b in stream for s in dec.feed(bytes([b]))]  # one byte at a time
    assert [s.seq for s in out] == [0, 1, 2, 3]
    assert dec.resyncs == 2
    assert dec.garbage_bytes == 5
    assert dec.crc_errors == 1  # the lone header was tried as a frame and failed its CRC


# ---------------------------------------------------------------------- corruption
def _flip(frame: bytes, bits: tuple[int, ...]) -> bytes:
    b = bytearray(frame)
    for k in bits:
        b[k // 8] ^= 0x80 >> (k % 8)
    return bytes(b)


def test_gyro_rejects_every_error_of_up_to_three_bits() -> None:
    # CRC-16/CCITT has Hamming distance 4 at this length: all 1-3 bit errors are caught.
    frame = encode_gyro(42, GYRO_STATUS_VALID, -12.5)
    nbits = 8 * GYRO_FRAME_LEN
    for w in (1, 2, 3):
        for bits in itertools.combinations(range(nbits), w):
            assert GyroDecoder().feed(_flip(frame, bits)) == [], bits


def test_inclinometer_rejects_every_error_of_up_to_two_bits() -> None:
    frame = encode_inclinometer(-3.141, 27.183)
    nbits = 8 * INCLINO_FRAME_LEN
    for w in (1, 2):
        for bits in itertools.combinations(range(nbits), w):
            assert InclinometerDecoder().feed(_flip(frame, bits)) == [], bits


@given(
    st.sampled_from([GyroDecoder, InclinometerDecoder]),
    st.data(),
)
def test_odd_weight_errors_and_short_bursts_are_rejected(
    dec_cls: type, data: st.DataObject
) -> None:
    # The generator x^16+x^12+x^5+1 has the factor x+1 (odd-weight errors always caught) and
    # degree 16 (every burst of <= 16 bits caught): byte swaps and substitutions included.
    if dec_cls is GyroDecoder:
        frame = data.draw(gyro_frames)
    else:
        frame = data.draw(inclino_frames)
    nbits = 8 * len(frame)
    w = data.draw(st.sampled_from([1, 3, 5, 7]))
    bits = tuple(
        data.draw(st.lists(st.integers(0, nbits - 1), min_size=w, max_size=w, unique=True))
    )
    assert dec_cls().feed(_flip(frame, bits)) == []
    start = data.draw(st.integers(0, nbits - 16))
    pattern = data.draw(st.integers(1, 0xFFFF))
    burst = tuple(start + k for k in range(16) if pattern >> k & 1)
    assert dec_cls().feed(_flip(frame, burst)) == []


def test_corrupted_frame_among_valid_ones_is_dropped_and_counted() -> None:
    frames = [encode_gyro(i, 1, 0.25 * i) for i in range(5)]
    bad = bytearray(frames[2])
    bad[5] ^= 0x10
    dec = GyroDecoder()
    out = dec.feed(frames[0] + frames[1] + bytes(bad) + frames[3] + frames[4])
    assert [s.seq for s in out] == [0, 1, 3, 4]
    assert dec.crc_errors == 1
    assert (dec.gaps, dec.lost) == (1, 1)


def test_random_multibyte_corruption_false_accept_rate_is_about_2_pow_minus_16() -> None:
    # Replace the whole payload and CRC of a real frame with random bytes: a frame-shaped
    # error the CRC can only catch with probability 1 - 2^-16.
    rng = np.random.default_rng(1)
    n = 60_000
    junk = rng.integers(0, 256, (n, GYRO_FRAME_LEN - 2), dtype=np.uint8)
    accepted = sum(1 for row in junk if GyroDecoder().feed(GYRO_HEADER + row.tobytes()))
    # Expected n / 65536 = 0.92; P(Poisson(0.92) > 8) < 1e-6.
    assert accepted <= 8


# ---------------------------------------------------------------------- sequence counter
def test_gyro_sequence_gaps_wrap_and_duplicates() -> None:
    dec = GyroDecoder()
    seqs = [250, 251, 252, 253, 254, 255, 0, 1, 4, 4, 5]
    dec.feed(b"".join(encode_gyro(s, 1, 0.0) for s in seqs))
    assert dec.frames == len(seqs)
    assert (dec.gaps, dec.lost, dec.duplicates) == (1, 2, 1)  # 1 -> 4 lost 2 and 3


def test_nonfinite_rate_is_rejected_even_with_a_good_crc() -> None:
    body = GYRO_HEADER + struct.pack(">BBf", 1, 1, float("nan"))
    frame = body + struct.pack(">H", crc16_ccitt(body))
    dec = GyroDecoder()
    assert dec.feed(frame) == []
    assert dec.framing_errors == 1


# ---------------------------------------------------------------------- emulators
def _decode_all(dec_cls: type, chunks: list[bytes]) -> list:
    dec = dec_cls()
    return [s for c in chunks for s in dec.feed(c)]


def test_gyro_emulator_bias_noise_and_sequence(cfg) -> None:
    m = cfg.sim.sensors.gyro
    fs = cfg.sensors.gyro.rate_hz
    emu = GyroEmulator(cfg, np.random.default_rng(2))
    true = 0.1  # rad/s counter-clockwise
    n = 3000
    out = _decode_all(GyroDecoder, [emu.frame(k / fs, true) for k in range(n)])
    assert [s.seq for s in out] == [k & 0xFF for k in range(n)]
    err = np.degrees([s.yaw_rate_rad_s for s in out]) - math.degrees(true)
    sigma = m.noise_density_deg_s_per_sqrt_hz * math.sqrt(fs)
    # The bias drifts by about K sqrt(T) over the run; the mean must stay within that plus
    # the noise's standard error (5 sigma each).
    drift = m.bias_drift_deg_s_per_sqrt_s * math.sqrt(n / fs)
    assert abs(err.mean() - m.bias_deg_s) < 5 * drift + 5 * sigma / math.sqrt(n)
    # Successive differences remove the slow bias: their std is sqrt(2) sigma.
    d = np.diff(err)
    assert np.std(d) / math.sqrt(2) == pytest.approx(sigma, rel=0.1)
    assert all(s.status == GYRO_STATUS_VALID for s in out)


def test_gyro_bias_random_walk_grows_as_sqrt_time(cfg) -> None:
    from dataclasses import replace

    g = replace(
        cfg.sim.sensors.gyro, noise_density_deg_s_per_sqrt_hz=0.0, bias_drift_deg_s_per_sqrt_s=0.01
    )
    c = replace(cfg, sim=replace(cfg.sim, sensors=replace(cfg.sim.sensors, gyro=g)))
    rng = np.random.default_rng(3)
    t_end, runs = 8.0, 300
    finals = []
    for _ in range(runs):
        emu = GyroEmulator(c, rng)
        for t in np.arange(0.0, t_end + 1e-9, 0.02):
            emu.frame(float(t), 0.0)
        finals.append(math.degrees(emu.bias_rad_s) - g.bias_deg_s)
    var = np.var(finals)
    # Sample variance of 300 normals: relative std sqrt(2/300) = 8 %; allow 4 of those.
    assert var == pytest.approx(g.bias_drift_deg_s_per_sqrt_s**2 * t_end, rel=0.33)


def test_gyro_saturates_beyond_range(cfg) -> None:
    emu = GyroEmulator(cfg, np.random.default_rng(4))
    big = math.radians(cfg.sim.sensors.gyro.range_deg_s * 2)
    (s,) = GyroDecoder().feed(emu.frame(0.0, -big))
    assert s.status & GYRO_STATUS_SATURATED
    assert math.degrees(s.yaw_rate_rad_s) == pytest.approx(-cfg.sim.sensors.gyro.range_deg_s)


def test_inclinometer_emulator_noise_quantisation_and_signs(cfg) -> None:
    m = cfg.sim.sensors.inclinometer
    emu = InclinometerEmulator(cfg, np.random.default_rng(5))
    roll, pitch = math.radians(4.0), math.radians(-7.5)  # left side up, nose down
    out = _decode_all(InclinometerDecoder, [emu.frame(k * 0.02, roll, pitch) for k in range(2000)])
    x = np.degrees([s.roll_rad for s in out])
    y = np.degrees([s.pitch_rad for s in out])
    assert x.mean() == pytest.approx(4.0, abs=5 * m.noise_deg / math.sqrt(2000) + m.resolution_deg)
    assert y.mean() == pytest.approx(-7.5, abs=5 * m.noise_deg / math.sqrt(2000) + m.resolution_deg)
    q = m.resolution_deg**2 / 12  # quantisation adds its own variance
    assert np.std(x) == pytest.approx(math.sqrt(m.noise_deg**2 + q), rel=0.1)
    steps = np.round(x / m.resolution_deg, 6)
    assert np.allclose(steps, np.round(steps), atol=1e-3)


# ---------------------------------------------------------------------- in-process link
def test_loop_link_carries_frames_and_faults() -> None:
    link = SerialLink("loop", baud=115200, name="gyro")
    try:
        port = link.bridge_end
        link.write(encode_gyro(0, 1, 1.0))
        link.set_dropout(True)
        link.write(encode_gyro(1, 1, 1.0))
        link.set_dropout(False)
        link.inject_garbage(33, np.random.default_rng(6))
        link.write(encode_gyro(2, 1, 1.0))
        data = port.read(port.in_waiting)
        dec = GyroDecoder()
        assert [s.seq for s in dec.feed(data)] == [0, 2]
        assert (dec.gaps, dec.lost) == (1, 1)
        assert link.dropped_bytes == GYRO_FRAME_LEN
        assert dec.bytes == 2 * GYRO_FRAME_LEN + 33
    finally:
        link.close()
