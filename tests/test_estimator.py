"""Estimator on synthetic sensor data: slips, yaw with gyro bias, standstill, VO dropout."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rover_hil import config
from rover_hil.estimation.estimator import Estimate, Estimator, SensorFrame, VOIncrement
from rover_hil.physics import kinematics

CFG = config.load()
R = CFG.rover.wheel.radius_m
DT = 1.0 / CFG.control.loops.sensor_hz
VO_DT = 1.0 / CFG.sensors.camera.fps


class Truth:
    """A rover on a plane moving with a constant body twist; produces sensor frames."""

    def __init__(self, vbx, vby, w, slip, steering=(0.0,) * 4, slope_deg=10.0, bias=0.0):
        self.v = np.array([vbx, vby])
        self.w, self.slip, self.steer = w, slip, np.asarray(steering, float)
        self.slope, self.bias = math.radians(slope_deg), bias
        self.xy, self.yaw, self.t = np.zeros(2), 0.0, 0.0
        self.vo_xy, self.vo_yaw, self.next_vo = np.zeros(2), 0.0, VO_DT
        vw = kinematics.wheel_velocities_body(vbx, vby, w, CFG.rover.geometry)
        self.wheel_vx, self.wheel_vy = kinematics.to_wheel_frame(vw, self.steer)
        # Driving slip s = (r w - vx) / (r w)  ->  r w = vx / (1 - s).
        self.rate = self.wheel_vx / (1.0 - slip) / R

    def frame(self, vo_on: bool = True) -> SensorFrame:
        self.t += DT
        self.xy = self.xy + kinematics.rotation(self.yaw + 0.5 * self.w * DT) @ self.v * DT
        self.yaw += self.w * DT
        vo = None
        if self.t >= self.next_vo - 1e-12:
            self.next_vo += VO_DT
            d = kinematics.rotation(-self.vo_yaw) @ (self.xy - self.vo_xy)
            if vo_on:
                vo = VOIncrement(d[0], d[1], self.yaw - self.vo_yaw, 0.9, True)
            self.vo_xy, self.vo_yaw = self.xy.copy(), self.yaw
        roll, pitch = kinematics.roll_pitch_on_slope(self.slope, self.yaw)
        return SensorFrame(DT, self.steer, self.rate, self.w + self.bias, roll, pitch, vo)


def _est() -> Estimator:
    return Estimator(CFG.rover, params=CFG.control.estimator)


def _run(truth: Truth, seconds: float, est: Estimator | None = None, vo_on: bool = True):
    est = est or _est()
    e = None
    for _ in range(round(seconds / DT)):
        e = est.update(truth.frame(vo_on))
    return est, e


def test_straight_motion_with_known_slip() -> None:
    truth = Truth(0.014, -0.002, 0.0, slip=0.3)
    _, e = _run(truth, 6.0)
    np.testing.assert_allclose(e.wheel_slip_ratio, 0.3, atol=0.01)
    assert e.beta0_rad == pytest.approx(math.atan2(-0.002, 0.014), abs=0.005)
    np.testing.assert_allclose(e.wheel_slip_angle, e.beta0_rad, atol=1e-9)  # no yaw, no steer
    assert (e.x_m, e.y_m) == pytest.approx(tuple(truth.xy), abs=1e-3)
    assert e.slope_rad == pytest.approx(math.radians(10.0), abs=1e-6)
    assert e.flags == ()


def test_turning_steered_wheels_get_their_own_slips() -> None:
    steer = np.array([0.2, -0.1, -0.1, 0.15])
    truth = Truth(0.015, 0.001, 0.02, slip=0.2, steering=steer)
    _, e = _run(truth, 8.0)
    beta_true = kinematics.slip_angle(truth.wheel_vx, truth.wheel_vy)
    np.testing.assert_allclose(e.wheel_slip_angle, beta_true, atol=0.01)
    np.testing.assert_allclose(e.wheel_slip_ratio, 0.2, atol=0.02)
    assert e.yaw_rad == pytest.approx(truth.yaw, abs=1e-6)
    assert math.hypot(e.x_m - truth.xy[0], e.y_m - truth.xy[1]) < 2e-3


def test_gyro_bias_is_bounded_by_vo() -> None:
    bias = 0.01  # rad/s: 0.6 rad of drift in a minute if integrated raw
    truth = Truth(0.02, 0.0, 0.0, slip=0.1, bias=bias)
    est, e = _run(truth, 60.0)
    assert abs(e.yaw_rad - truth.yaw) < 0.05
    tau = CFG.control.estimator.bias_time_constant_s
    assert e.gyro_bias_rad_s == pytest.approx(bias, rel=2 * math.exp(-60.0 / tau) + 0.05)
    _, e2 = _run(truth, 60.0, est)
    assert abs(e2.yaw_rad - truth.yaw) < 0.01  # converged: the error keeps shrinking


def test_standstill_is_zero_slip_and_finite() -> None:
    est = _est()
    e = est.update(SensorFrame(DT, np.zeros(4), np.zeros(4), 0.0, 0.0, 0.0, None))
    assert "standstill" in e.flags
    np.testing.assert_array_equal(e.wheel_slip_ratio, 0.0)
    np.testing.assert_array_equal(e.wheel_slip_angle, 0.0)
    assert e.beta0_rad == 0.0 and e.speed_m_s == 0.0
    vals = [v for v in e.to_dict().values() if isinstance(v, float)]
    assert all(math.isfinite(v) for v in vals)
    # Tiny VO jitter at rest does not produce slip angles either.
    vo = VOIncrement(1e-5, -1e-5, 0.0, 0.9, True)
    for _ in range(20):
        e = est.update(SensorFrame(DT, np.zeros(4), np.zeros(4), 0.0, 0.0, 0.0, vo))
    assert e.standstill and np.all(e.wheel_slip_angle == 0.0)


def test_wheels_spinning_in_place_is_full_slip() -> None:
    truth = Truth(0.0, 0.0, 0.0, slip=0.0)
    truth.rate = np.full(4, 0.3)
    _, e = _run(truth, 1.0)
    assert "standstill" not in e.flags
    np.testing.assert_allclose(e.wheel_slip_ratio, 1.0)
    np.testing.assert_array_equal(e.wheel_slip_angle, 0.0)


def test_vo_dropout_is_flagged_and_bridged() -> None:
    truth = Truth(0.016, -0.0015, 0.0, slip=0.25)
    est, e = _run(truth, 6.0)
    assert not e.vo_stale
    _, e = _run(truth, 2.0, est, vo_on=False)
    assert e.vo_stale and e.dead_reckoned_m > 0.02
    # Encoders + gyro with the last slip ratios and slip angles keep the pose.
    assert math.hypot(e.x_m - truth.xy[0], e.y_m - truth.xy[1]) < 3e-3
    np.testing.assert_allclose(e.wheel_slip_ratio, 0.25, atol=0.01)  # frozen, not recomputed
    _, e = _run(truth, 1.0, est)
    assert not e.vo_stale and e.dead_reckoned_m == 0.0
    assert math.hypot(e.x_m - truth.xy[0], e.y_m - truth.xy[1]) < 3e-3


def test_a_rejected_frame_pair_is_bridged_not_lost() -> None:
    """A pair VO rejected (compose_increments gives a not-ok increment) breaks the chain at
    its frame: the pose moves on by dead reckoning across it and the next increment, which
    starts at that frame, is added from there. Its interval's motion is not dropped: before,
    every rejected pair lost its frame interval's travel (10 mm off here after the 30)."""
    truth = Truth(0.016, -0.0015, 0.0, slip=0.25)
    est, frames, rejected = _est(), 0, 0
    for _ in range(round(10.0 / DT)):
        f = truth.frame()
        if f.vo is not None:
            frames += 1
            if frames % 10 == 0:  # the pair ending at this frame rejected
                f = dataclasses.replace(f, vo=VOIncrement(0.0, 0.0, 0.0, 0.0, False, span_s=VO_DT))
                rejected += 1
        e = est.update(f)
    assert rejected == 30 and not e.vo_stale
    # Left: at most one frame's timing between the cycle and the frame (each rejected pair
    # alone would be 0.55 mm).
    assert math.hypot(e.x_m - truth.xy[0], e.y_m - truth.xy[1]) < 2e-3


def test_low_confidence_vo_is_ignored() -> None:
    est = _est()
    bad = VOIncrement(0.01, 0.0, 0.0, 0.0, True)  # confidence 0
    for _ in range(30):
        e = est.update(SensorFrame(DT, np.zeros(4), np.zeros(4), 0.0, 0.0, 0.0, bad))
    assert e.x_m == 0.0 and e.vo_stale


def test_deterministic_and_bad_input_named() -> None:
    a, b = Truth(0.01, 0.0, 0.01, 0.2), Truth(0.01, 0.0, 0.01, 0.2)
    _, ea = _run(a, 2.0)
    _, eb = _run(b, 2.0)
    assert ea.to_dict() == eb.to_dict()
    est = _est()
    with pytest.raises(ValueError, match="wheel_rate_rad_s"):
        est.update(SensorFrame(DT, np.zeros(4), np.zeros(3)))
    with pytest.raises(ValueError, match="dt_s"):
        est.update(SensorFrame(0.0, np.zeros(4), np.zeros(4)))
    with pytest.raises(ValueError, match="gyro_yaw_rate_rad_s"):
        est.update(SensorFrame(DT, np.zeros(4), np.zeros(4), float("nan")))
    e = est.update(SensorFrame(DT, np.zeros(4), np.zeros(4)))
    assert {"gyro_missing", "inclinometer_missing"} <= set(e.flags)


def test_without_any_vo_dead_reckoning_moves_with_the_wheels() -> None:
    """No camera at all: the estimate follows the encoders (slip assumed 0), not rest."""
    est = _est()
    r = est.rover.wheel.radius_m
    e = None
    for _ in range(100):  # 2 s at 0.2 rad/s, straight wheels, no VO ever
        e = est.update(SensorFrame(DT, np.zeros(4), np.full(4, 0.2), 0.0, 0.0, 0.0, None))
    assert e.vo_stale
    assert e.x_m == pytest.approx(2.0 * 0.2 * r, rel=0.15)


def test_stale_feedback_holds_that_wheels_slips_and_leaves_it_out_of_dead_reckoning() -> None:
    """A wheel whose drives missed the SYNC carries last cycle's encoder values: its slips
    are held, not recomputed from them, and dead reckoning uses the fresh wheels only."""
    import dataclasses

    truth = Truth(0.014, 0.0, 0.0, slip=0.3)
    est, e = _run(truth, 4.0)
    held = e.wheel_slip_ratio.copy()
    stale = (True, False, True, True)
    # Wheel 2's (stale) encoder now reads a spinning wheel: slip 1 if it were believed.
    f = truth.frame()
    rate = np.asarray(f.wheel_rate_rad_s, float).copy()
    rate[1] *= 5.0
    e2 = est.update(dataclasses.replace(f, wheel_rate_rad_s=rate, feedback_fresh=stale))
    assert "feedback_stale" in e2.flags
    assert e2.wheel_slip_ratio[1] == held[1]
    np.testing.assert_allclose(e2.wheel_slip_ratio[[0, 2, 3]], 0.3, atol=0.01)
    # Without VO: the body velocity comes from the fresh wheels' encoders alone.
    est, _ = _run(Truth(0.014, 0.0, 0.0, slip=0.3), 4.0)
    truth = Truth(0.014, 0.0, 0.0, slip=0.3)
    for _ in range(round((CFG.control.estimator.vo_timeout_s + 0.5) / DT)):
        f = truth.frame(vo_on=False)
        rate = np.asarray(f.wheel_rate_rad_s, float).copy()
        rate[1] = 0.0  # a stale reading of a wheel that stood still when last heard
        e3 = est.update(dataclasses.replace(f, wheel_rate_rad_s=rate, feedback_fresh=stale))
    assert "vo_stale" in e3.flags
    assert e3.vbx_m_s == pytest.approx(0.014, rel=0.05)
    # Believed, the stale zero would have pulled the mean of four wheels down by a quarter.
    with pytest.raises(ValueError, match="feedback_fresh"):
        est.update(dataclasses.replace(f, feedback_fresh=(True, False)))


def _gyro_heading() -> Estimator:
    p = dataclasses.replace(CFG.control.estimator, heading="gyro")
    return Estimator(CFG.rover, params=p)


def test_heading_gyro_integrates_the_gyro_alone_as_the_paper() -> None:
    """heading: gyro: a gyro bias b integrates to b t of heading error (no VO correction,
    no bias estimate), while fused keeps it bounded; the position still comes from VO."""
    bias = 0.002  # rad/s
    truth = Truth(0.02, 0.0, 0.01, slip=0.1, bias=bias)
    est, e = _run(truth, 30.0, _gyro_heading())
    assert e.yaw_rad - truth.yaw == pytest.approx(bias * 30.0, rel=1e-6)
    assert e.gyro_bias_rad_s == 0.0
    fused_truth = Truth(0.02, 0.0, 0.01, slip=0.1, bias=bias)
    _, f = _run(fused_truth, 30.0)
    assert abs(f.yaw_rad - fused_truth.yaw) < 0.2 * bias * 30.0
    # VO increments still place the rover (rotated by the drifting heading).
    assert math.hypot(e.x_m - truth.xy[0], e.y_m - truth.xy[1]) < 0.02


def test_heading_gyro_falls_back_to_vo_yaw_from_where_the_gyro_left_it() -> None:
    truth = Truth(0.02, 0.0, 0.02, slip=0.1, bias=0.001)
    est, e = _run(truth, 5.0, _gyro_heading())
    yaw_before, truth_before = e.yaw_rad, truth.yaw
    for _ in range(round(2.0 / DT)):  # 2 s without the gyro: VO dyaw carries the heading
        f = truth.frame()
        e = est.update(dataclasses.replace(f, gyro_yaw_rate_rad_s=None))
    assert "gyro_missing" in e.flags
    assert e.yaw_rad - yaw_before == pytest.approx(truth.yaw - truth_before, abs=2e-3)


def test_heading_option_is_validated() -> None:
    from rover_hil.errors import ConfigError

    with pytest.raises(ConfigError, match="estimator.heading: must be one of fused, gyro"):
        config.load(overrides=["control.estimator.heading=vo"])
    assert (
        config.load(overrides=["control.estimator.heading=gyro"]).control.estimator.heading
        == "gyro"
    )


def test_an_update_gives_every_field_of_estimate_in_its_order_and_stays_frozen() -> None:
    # update() builds its Estimate without the dataclass's __init__ (a cycle's cost)
    _, e = _run(Truth(0.01, 0.0, 0.01, 0.2), 0.5)
    names = [f.name for f in dataclasses.fields(Estimate)]
    assert list(vars(e)) == names  # to_dict() and the summaries keep the field order
    again = Estimate(**vars(e))
    assert again.to_dict() == e.to_dict() and repr(again) == repr(e)
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.x_m = 1.0  # type: ignore[misc]
