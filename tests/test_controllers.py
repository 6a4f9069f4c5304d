"""Controllers: baseline, feedback, feed-forward and merged, on hand-made estimates."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from rover_hil import config
from rover_hil.control import controllers
from rover_hil.control.feedforward import feedforward_plan
from rover_hil.control.paths import ArcPath, StraightPath
from rover_hil.estimation.estimator import Estimate
from rover_hil.physics import kinematics

CFG = config.load()
CCFG = CFG.controller()
VD = CFG.control.reference.speed_m_s
R = CFG.rover.wheel.radius_m
DT = 1.0 / CFG.control.loops.control_hz
PATH = StraightPath(1.0)


def est(
    x=0.3,
    y=0.0,
    yaw=0.0,
    v=VD,
    vby=0.0,
    rate=0.0,
    beta=None,
    slip=None,
    slope_deg=10.0,
    flags=(),
    steering=None,
) -> Estimate:
    z = np.zeros(4)
    speed = math.hypot(v, vby)
    return Estimate(
        t_s=0.0,
        x_m=x,
        y_m=y,
        yaw_rad=yaw,
        vbx_m_s=v,
        vby_m_s=vby,
        yaw_rate_rad_s=rate,
        speed_m_s=speed,
        beta0_rad=math.atan2(vby, v) if speed else 0.0,
        wheel_slip_ratio=z if slip is None else np.asarray(slip, float),
        wheel_slip_angle=z if beta is None else np.asarray(beta, float),
        wheel_velocity_m_s=np.zeros((4, 2)),
        slope_rad=math.radians(slope_deg),
        roll_rad=0.0,
        pitch_rad=0.0,
        gyro_bias_rad_s=0.0,
        steering_rad=z if steering is None else steering,
        wheel_rate_rad_s=z,
        vo_age_s=0.0,
        dead_reckoned_m=0.0,
        flags=tuple(flags),
    )


@dataclasses.dataclass(frozen=True)
class FakePlan:
    steering_rad: np.ndarray
    wheel_rate_rad_s: np.ndarray
    slip_ratio: np.ndarray
    messages: tuple[str, ...] = ()


class Planner:
    """Stands in for the terramechanics planner where a test needs exact, chosen values."""

    def __init__(self, steer=(0.10, 0.11, 0.12, 0.09)) -> None:
        self.steer = np.array(steer)
        self.calls: list[float] = []

    def __call__(self, rover, soil, slope_rad, speed):
        self.calls.append(slope_rad)
        st = math.copysign(1.0, slope_rad) * self.steer
        return FakePlan(st, speed * np.cos(st) / rover.wheel.radius_m, np.full(4, 0.2))


def test_none_is_the_paper_baseline() -> None:
    c = controllers.make_controller("none", CCFG)
    cmd = c.update(est(y=0.1, yaw=0.3), PATH, DT)
    np.testing.assert_array_equal(cmd.steering_rad, 0.0)
    np.testing.assert_array_equal(cmd.wheel_rate_rad_s, CFG.control.baseline.wheel_rate_rad_s)


def test_feedback_left_of_path_turns_right_and_heading_error_corrected() -> None:
    c = controllers.make_controller("feedback", CCFG)
    cmd = c.update(est(y=0.01), PATH, DT)
    assert cmd.info["theta_d_dot_rad_s"]["front"] < 0
    assert cmd.steering_rad[0] < 0 and cmd.steering_rad[3] < 0
    c.reset()
    cmd = c.update(est(yaw=0.1), PATH, DT)  # pointing left of the path tangent
    assert cmd.info["theta_d_dot_rad_s"]["front"] < 0 and cmd.info["theta_d_dot_rad_s"]["rear"] < 0
    assert cmd.steering_rad[0] < 0 and cmd.steering_rad[1] > 0  # clockwise turn
    c.reset()
    right = c.update(est(y=-0.01, yaw=-0.1), PATH, DT)
    assert right.steering_rad[0] > 0 and right.steering_rad[3] > 0


def test_feedback_commands_one_rigid_twist() -> None:
    c = controllers.make_controller("feedback", CCFG)
    cmd = c.update(est(yaw=0.05, rate=0.01, slip=np.full(4, 0.3)), PATH, DT)
    # Equal slips give equal eq 26 factors, so the wheel velocities (r w along each wheel)
    # must still be the velocity field of one body twist.
    v = R * cmd.wheel_rate_rad_s
    vb = np.stack([v * np.cos(cmd.steering_rad), v * np.sin(cmd.steering_rad)], -1)
    off = kinematics.wheel_offsets_body(CFG.rover.geometry)
    a = np.zeros((8, 3))
    a[0::2, 0], a[0::2, 2], a[1::2, 1], a[1::2, 2] = 1, -off[:, 1], 1, off[:, 0]
    sol = np.linalg.lstsq(a, vb.reshape(-1), rcond=None)[0]
    assert np.max(np.abs(a @ sol - vb.reshape(-1))) < 1e-12
    assert sol[2] == pytest.approx(cmd.info["theta_d_dot_rad_s"]["front"], rel=1e-9)


def test_feedback_counter_steers_measured_slip_and_limits_report() -> None:
    c = controllers.make_controller("feedback", CCFG)
    cmd = c.update(est(beta=np.full(4, -0.1)), PATH, DT)
    np.testing.assert_allclose(cmd.steering_rad, 0.1, atol=1e-9)
    c.reset()
    big = c.update(est(y=0.2), PATH, DT)  # far off: more steering than the limits allow
    limits = {cl["limit"] for cl in big.info["clamps"]}
    assert "steering_rate_max_deg_s" in limits
    step = math.radians(CFG.rover.limits.steering_rate_max_deg_s) * DT
    assert np.all(np.abs(big.steering_rad) <= step + 1e-12)
    json.dumps(big.info)  # JSON-serialisable


def test_end_of_path_stops_the_wheels() -> None:
    for mode in ("feedback", "feedforward", "merged"):
        c = controllers.make_controller(mode, CCFG, planner=Planner())
        cmd = c.update(est(x=1.2), PATH, DT)
        assert cmd.info["at_end"] and np.all(cmd.wheel_rate_rad_s == 0.0)


def test_feedforward_applies_plan_relative_to_path() -> None:
    pl = Planner()
    c = controllers.make_controller("feedforward", CCFG, planner=pl)
    cmd = c.update(est(y=0.05, yaw=0.02), PATH, DT)  # open loop: errors are ignored
    np.testing.assert_allclose(cmd.steering_rad, pl.steer, atol=1e-12)
    np.testing.assert_allclose(cmd.wheel_rate_rad_s, VD * np.cos(pl.steer) / R, rtol=1e-9)
    c.update(est(slope_deg=10.05), PATH, DT)
    assert len(pl.calls) == 1  # inside one replan step: the plan is reused
    # Along -x the right side is uphill: the planner gets a negative cross slope.
    back = controllers.make_controller("feedforward", CCFG, planner=pl)
    cmd = back.update(est(x=0.7, yaw=math.pi), StraightPath(1.0, (1.0, 0.0), math.pi), DT)
    assert pl.calls[-1] < 0 and np.all(cmd.steering_rad < 0)
    # Up the fall line there is no cross slope at all.
    up = controllers.make_controller("feedforward", CCFG, planner=pl)
    up.update(est(yaw=math.pi / 2, x=0.0, y=0.3), StraightPath(1.0, heading_rad=math.pi / 2), DT)
    assert pl.calls[-1] == pytest.approx(0.0, abs=1e-12)


def test_feedforward_follows_arc_curvature_in_open_loop() -> None:
    pl = Planner(steer=(0.0, 0.0, 0.0, 0.0))
    arc = ArcPath(2.0, 1.0, left=True)
    c = controllers.make_controller("feedforward", CCFG, planner=pl)
    cmd = c.update(est(x=0.0, slope_deg=0.0), arc, DT)
    # A left turn of radius 2 m: front pair left, rear pair right, yaw rate vd / R.
    assert cmd.steering_rad[0] > 0 and cmd.steering_rad[1] < 0
    # Body-frame wheel velocity: the CG moves toward the desired heading theta0 + w dt
    # (eqs 15-16 integrated over one period), plus w x r at the front-left wheel.
    g, w = CFG.rover.geometry, VD / 2.0
    vx, vy = VD * math.cos(w * DT) - w * g.dL_m, VD * math.sin(w * DT) + w * g.lf_m
    assert cmd.steering_rad[0] == pytest.approx(math.atan2(vy, vx), rel=1e-9)


def test_feedback_follows_the_tangent_turning_on_an_arc() -> None:
    """On the arc, at zero errors, both pairs turn at vd kappa, the twist whose radius is the
    path's, even when slip makes the measured v0 smaller than vd (no lag to build up)."""
    arc = ArcPath(2.0, 1.0, left=True)
    c = controllers.make_controller("feedback", CCFG)
    cmd = c.update(est(x=0.0, slope_deg=0.0, v=0.6 * VD, rate=0.6 * VD / 2.0), arc, DT)
    rates = cmd.info["theta_d_dot_rad_s"]
    assert rates["front"] == pytest.approx(VD / 2.0, rel=1e-9)
    assert rates["rear"] == pytest.approx(VD / 2.0, rel=1e-9)
    assert cmd.steering_rad[0] > 0 and cmd.steering_rad[1] < 0
    # On the straight path nothing is added: the paper's eqs 15-16 alone.
    s = controllers.make_controller("feedback", CCFG).update(est(), PATH, DT)
    assert s.info["theta_d_dot_rad_s"] == {"front": 0.0, "rear": 0.0}


def test_merged_starts_from_the_model_and_learns_the_model_error() -> None:
    pl = Planner()
    c = controllers.make_controller("merged", CCFG, planner=pl)
    first = c.update(est(v=0.0, flags=("standstill",)), PATH, DT)
    np.testing.assert_allclose(first.steering_rad, pl.steer, atol=1e-9)  # counter-steer at t=0
    fbc = controllers.make_controller("feedback", CCFG)
    assert np.all(fbc.update(est(v=0.0, flags=("standstill",)), PATH, DT).steering_rad == 0.0)
    # The real sand needs 0.05 rad more than the model: the wheels keep measuring it.
    meas = -(pl.steer + 0.05)
    for _ in range(200):
        cmd = c.update(est(beta=meas, steering=pl.steer + 0.05), PATH, DT)
    np.testing.assert_allclose(cmd.info["beta_model_error_rad"], -0.05, atol=1e-4)
    np.testing.assert_allclose(cmd.steering_rad, pl.steer + 0.05, atol=1e-3)
    # Untrusted estimates (VO stale) leave the learnt correction untouched.
    held = c.update(est(beta=np.zeros(4), flags=("vo_stale",)), PATH, DT)
    assert held.info["beta_model_error_rad"] == cmd.info["beta_model_error_rad"]


def test_merged_integrates_a_standing_heading_error_within_its_limit() -> None:
    m = CFG.control.merged
    c = controllers.make_controller("merged", CCFG, planner=Planner(steer=(0, 0, 0, 0)))
    yaw = 0.005  # rover heading 0.005 rad left of the path, on the path
    first = c.update(est(yaw=yaw), PATH, DT)
    assert first.info["heading_integral_rad_s"] == pytest.approx(
        -m.heading_integral_gain * yaw * DT
    )
    for _ in range(50):
        cmd = c.update(est(yaw=yaw), PATH, DT)
    # Still growing linearly (51 periods), turning the rover right, harder than P alone.
    i51 = cmd.info["heading_integral_rad_s"]
    assert i51 == pytest.approx(-m.heading_integral_gain * yaw * 51 * DT, rel=1e-9)
    assert cmd.info["theta_d_dot_rad_s"]["front"] < first.info["theta_d_dot_rad_s"]["front"] < 0
    # Untrusted estimates do not integrate; the anti-windup limit bounds it; reset clears it.
    held = c.update(est(yaw=yaw, flags=("vo_stale",)), PATH, DT)
    assert held.info["heading_integral_rad_s"] == i51
    for _ in range(500):
        cmd = c.update(est(yaw=0.5), PATH, DT)
    assert cmd.info["heading_integral_rad_s"] == pytest.approx(-m.heading_integral_limit_rad_s)
    c.reset()
    assert c.update(est(yaw=0.0), PATH, DT).info["heading_integral_rad_s"] == 0.0


def test_merged_acts_on_path_error_from_standstill() -> None:
    c = controllers.make_controller("merged", CCFG, planner=Planner(steer=(0, 0, 0, 0)))
    cmd = c.update(est(v=0.0, y=0.01, flags=("standstill",)), PATH, DT)
    assert cmd.info["theta_d_dot_rad_s"]["front"] < 0 and cmd.steering_rad[0] < 0


def test_real_planner_counter_steers_uphill() -> None:
    plan = feedforward_plan(CFG.rover, CFG.soil, math.radians(10.0), VD)
    c = controllers.make_controller("feedforward", CCFG)
    cmd = c.update(est(), PATH, DT)
    assert np.all(cmd.steering_rad > 0)  # uphill (left) on a slope rising to +y
    if plan.reachable.all():
        step = math.radians(CFG.rover.limits.steering_rate_max_deg_s) * DT
        np.testing.assert_allclose(cmd.steering_rad, np.minimum(plan.steering_rad, step))
    json.dumps(cmd.info)


def test_make_controller_rejects_unknown_mode() -> None:
    with pytest.raises(ValueError, match="--mode"):
        controllers.make_controller("pid", CCFG)
    with pytest.raises(ValueError, match="dt_s"):
        controllers.make_controller("none", CCFG).update(est(), PATH, 0.0)


def test_make_controller_refuses_the_whole_config() -> None:
    # The whole Config carries the simulated sand and slope: a controller must not get it.
    with pytest.raises(TypeError, match="ControllerConfig"):
        controllers.make_controller("feedback", CFG)  # type: ignore[arg-type]
