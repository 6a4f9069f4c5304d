"""Visual odometry on rendered sand frames of known motion (real OpenCV, real renderer)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from firmware_sim.camera import CameraRenderer
from rover_hil.config import load
from rover_hil.estimation.visual_odometry import (
    VOEstimate,
    VOParams,
    compose_increments,
    estimate_motion,
)


@pytest.fixture(scope="module")
def cfg():  # type: ignore[no-untyped-def]
    return load()


@pytest.fixture(scope="module")
def renderer(cfg):  # type: ignore[no-untyped-def]
    return CameraRenderer(cfg.sensors.camera, cfg.sim.camera)


def _truth(p1: tuple[float, float, float], p2: tuple[float, float, float]) -> np.ndarray:
    """(dx, dy) in the body frame of p1, and dyaw."""
    c, s = math.cos(p1[2]), math.sin(p1[2])
    wx, wy = p2[0] - p1[0], p2[1] - p1[1]
    return np.array([c * wx + s * wy, -s * wx + c * wy, p2[2] - p1[2]])


def _pair(renderer, p1, p2, seq, dt=1 / 30):  # type: ignore[no-untyped-def]
    """Two noisy frames; each blurred by the velocity that joins the two poses."""
    d = _truth(p1, p2)
    vbx, vby = d[0] / dt, d[1] / dt
    a = renderer.render(*p1, vbx, vby, seq=seq)
    b = renderer.render(*p2, vbx, vby, seq=seq + 1)
    return a, b, d


def test_known_motion_accuracy(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    px = cfg.sensors.camera.mm_per_px * 1e-3
    rng = np.random.default_rng(7)
    t_err, r_err = [], []
    for i in range(40):
        p1 = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-math.pi, math.pi))
        # Up to 8 px and 1.5 deg a frame: 0.05 m/s and 45 deg/s at 30 Hz.
        step = rng.uniform(-8, 8, 2) * px
        p2 = (p1[0] + step[0], p1[1] + step[1], p1[2] + math.radians(rng.uniform(-1.5, 1.5)))
        a, b, d = _pair(renderer, p1, p2, seq=2 * i + 1)
        e = estimate_motion(a, b, cfg.sensors.camera.mm_per_px, cfg.sensors.vo)
        assert e.ok, e.reason
        t_err.append(math.hypot(e.dx_m - d[0], e.dy_m - d[1]) / px)
        r_err.append(abs(math.degrees(e.dyaw_rad - d[2])))
        assert 0 < e.confidence <= 1
        assert abs(e.scale - 1) < 1e-3
    assert np.median(t_err) <= 0.05, np.median(t_err)
    assert np.median(r_err) <= 0.01, np.median(r_err)
    assert np.percentile(t_err, 95) <= 0.2  # no outliers hiding behind a good median


def test_axes_and_signs(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    """Heading 90 deg (body x = slope +y): drive forward, sideways left, turn CCW."""
    px = cfg.sensors.camera.mm_per_px * 1e-3
    base = (0.3, 0.2, math.pi / 2)
    cases = [
        ((0.3, 0.2 + 5 * px, math.pi / 2), (5, 0, 0)),  # forward
        ((0.3 - 4 * px, 0.2, math.pi / 2), (0, 4, 0)),  # to the rover's left
        ((0.3, 0.2, math.pi / 2 + math.radians(1)), (0, 0, 1)),  # CCW
    ]
    for p2, (fx, fy, fyaw) in cases:
        a = renderer.render(*base, seq=1)
        b = renderer.render(*p2, seq=2)
        e = estimate_motion(a, b, cfg.sensors.camera.mm_per_px)
        assert e.ok, e.reason
        assert e.dx_m / px == pytest.approx(fx, abs=0.1)
        assert e.dy_m / px == pytest.approx(fy, abs=0.1)
        assert math.degrees(e.dyaw_rad) == pytest.approx(fyaw, abs=0.02)


def test_large_shift_within_reach(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    """25 px a frame (0.15 m/s at 30 Hz, the wheel-rate limit) is still measured."""
    px = cfg.sensors.camera.mm_per_px * 1e-3
    p1 = (0.1, -0.4, 0.7)
    p2 = (0.1 + 25 * px * math.cos(0.7), -0.4 + 25 * px * math.sin(0.7), 0.7)
    a, b, d = _pair(renderer, p1, p2, seq=5)
    e = estimate_motion(a, b, cfg.sensors.camera.mm_per_px, dt_s=1 / 30)
    assert e.ok, e.reason
    assert math.hypot(e.dx_m - d[0], e.dy_m - d[1]) / px < 0.1
    assert e.vbx_m_s == pytest.approx(d[0] * 30, rel=1e-2)


def test_low_texture_rejected(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    px = cfg.sensors.camera.mm_per_px * 1e-3
    a = renderer.render(0.5, 0.5, 0.0, seq=11, low_texture=True)
    b = renderer.render(0.5 + 3 * px, 0.5, 0.0, seq=12, low_texture=True)
    e = estimate_motion(a, b, cfg.sensors.camera.mm_per_px, cfg.sensors.vo)
    assert not e.ok
    assert e.confidence == 0.0
    assert "low texture" in e.reason or "inliers" in e.reason
    # Without the texture gate, LK tracks noise and RANSAC still refuses it.
    loose = dataclasses.replace(cfg.sensors.vo, min_eig=0.0)
    e2 = estimate_motion(a, b, cfg.sensors.camera.mm_per_px, loose)
    assert not e2.ok and "inlier" in e2.reason, e2


@pytest.mark.parametrize("offset_px", [(400, 0), (0, 300), (1000, 700)])
def test_no_overlap_rejected(renderer, cfg, offset_px) -> None:  # type: ignore[no-untyped-def]
    px = cfg.sensors.camera.mm_per_px * 1e-3
    a = renderer.render(0.0, 0.0, 0.2, seq=21)
    b = renderer.render(offset_px[0] * px, offset_px[1] * px, 0.2, seq=22)
    e = estimate_motion(a, b, cfg.sensors.camera.mm_per_px, cfg.sensors.vo)
    assert not e.ok, e
    assert e.confidence == 0.0 and e.reason


@pytest.mark.parametrize("seed", [False, True])
def test_gyro_gate_and_seed(renderer, cfg, seed) -> None:  # type: ignore[no-untyped-def]
    params = dataclasses.replace(cfg.sensors.vo, gyro_seed=seed)
    px = cfg.sensors.camera.mm_per_px * 1e-3
    p1, p2 = (0.2, 0.1, 1.0), (0.2 + 2 * px, 0.1, 1.0 + math.radians(1.0))
    a, b, d = _pair(renderer, p1, p2, seq=31)
    mm = cfg.sensors.camera.mm_per_px
    plain = estimate_motion(a, b, mm, params)
    agree = estimate_motion(a, b, mm, params, gyro_dyaw_rad=d[2] + math.radians(0.05))
    assert agree.ok and agree.confidence > 0.5
    # The gate alone leaves an agreeing result as it was; the seed moves LK's start point
    # and the agreement weights the confidence.
    assert (agree == plain) is not seed
    off = estimate_motion(a, b, mm, params, gyro_dyaw_rad=d[2] + math.radians(1.0))
    assert not off.ok and "gyro" in off.reason
    # The fastest plausible turn (3 deg a frame = 90 deg/s) is tracked, seeded or not.
    p3 = (p1[0], p1[1], p1[2] + math.radians(3))
    a, b, d = _pair(renderer, p1, p3, seq=33)
    e = estimate_motion(a, b, mm, params, gyro_dyaw_rad=d[2])
    assert e.ok, e.reason
    assert abs(math.degrees(e.dyaw_rad - d[2])) < 0.02


def test_speed_gate(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    px = cfg.sensors.camera.mm_per_px * 1e-3
    a = renderer.render(0.0, 0.0, 0.0, seq=41)
    b = renderer.render(20 * px, 0.0, 0.0, seq=42)
    mm = cfg.sensors.camera.mm_per_px
    assert estimate_motion(a, b, mm, dt_s=1 / 30).ok  # 0.12 m/s
    e = estimate_motion(a, b, mm, dt_s=0.001)  # 4 m/s: impossible for this rover
    assert not e.ok and "speed" in e.reason
    tight = dataclasses.replace(VOParams(), max_scale_error=1e-9)
    assert "scale" in estimate_motion(a, b, mm, tight).reason


def test_deterministic_and_bad_input(renderer, cfg) -> None:  # type: ignore[no-untyped-def]
    a = renderer.render(0.0, 0.0, 0.0, seq=51)
    b = renderer.render(0.0004, 0.0, 0.0, seq=52)
    assert estimate_motion(a, b, 0.2) == estimate_motion(a, b, 0.2)
    with pytest.raises(ValueError, match="prev"):
        estimate_motion(np.dstack([a, a, a]), b, 0.2)
    with pytest.raises(ValueError, match="shapes differ"):
        estimate_motion(a, b[:-1], 0.2)
    with pytest.raises(ValueError, match="mm_per_px"):
        estimate_motion(a, b, 0.0)


def test_default_params_are_the_shipped_config(cfg) -> None:  # type: ignore[no-untyped-def]
    """estimate_motion(params=None) must behave exactly like config/sensors.yaml vo:."""
    assert VOParams() == cfg.sensors.vo


def test_a_cycles_increments_compose_in_the_first_frames_body_frame() -> None:
    fields = {f.name: 0 for f in dataclasses.fields(VOEstimate)}

    def est(dx: float, dyaw: float, conf: float, ok: bool = True) -> VOEstimate:
        return VOEstimate(
            **{
                **fields,
                "dx_m": dx,
                "dy_m": 0.0,
                "dyaw_rad": dyaw,
                "ok": ok,
                "confidence": conf,
                "reason": "",
            }
        )

    assert compose_increments([]) is None
    # A rejected pair: the chain breaks at its frame (a not-ok increment, not None, so that
    # the estimator restarts the chain there instead of adding the next pair to the old pose).
    for items in (
        [(0.0, 0.1, est(1.0, 0.0, 0.9, ok=False))],
        [(0.1, 0.1, est(1.0, 0.0, 0.9)), (0.15, 0.05, est(5.0, 0.0, 0.1, ok=False))],
    ):
        broken = compose_increments(items)
        assert broken is not None and not broken.ok and broken.confidence == 0.0
        assert broken.span_s == pytest.approx(sum(span for _, span, _ in items))
    inc = compose_increments(
        [
            (0.1, 0.1, est(1.0, math.pi / 2, 0.9)),
            (0.2, 0.1, est(1.0, 0.0, 0.7)),
        ]
    )
    assert inc is not None and inc.ok
    assert (inc.dx_m, inc.dy_m) == pytest.approx((1.0, 1.0))
    assert inc.dyaw_rad == pytest.approx(math.pi / 2)
    assert inc.confidence == 0.7 and inc.span_s == pytest.approx(0.2)
