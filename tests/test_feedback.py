"""The feedback law (eqs 15-26): signs, one rigid twist, eq 24/26, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_hil import config
from rover_hil.control import feedback
from rover_hil.physics import kinematics

CFG = config.load()
G, R, GAINS, LIM = CFG.rover.geometry, CFG.rover.wheel.radius_m, CFG.control.gains, CFG.rover.limits
VD = CFG.control.reference.speed_m_s


def _fit_twist(steering: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares body twist (vx, vy, w) through four wheel velocity vectors (body
    frame, along each wheel's heading) and the worst residual."""
    vb = np.stack([speed * np.cos(steering), speed * np.sin(steering)], -1)
    off = kinematics.wheel_offsets_body(G)
    a = np.zeros((8, 3))
    a[0::2, 0] = 1
    a[0::2, 2] = -off[:, 1]
    a[1::2, 1] = 1
    a[1::2, 2] = off[:, 0]
    sol = np.linalg.lstsq(a, vb.reshape(-1), rcond=None)[0]
    return sol, float(np.max(np.abs(a @ sol - vb.reshape(-1))))


def test_left_of_path_turns_right() -> None:
    rate = feedback.front_pair_rate(GAINS, VD, le=0.02, theta_e=0.0, theta_e_dot=0.0)
    assert rate < 0
    m = feedback.maneuver(
        G,
        R,
        0.0,
        feedback.desired_heading(0.0, np.full(4, rate), 0.2),
        np.full(4, rate),
        VD,
        np.zeros(4),
        np.zeros(4),
    )
    assert m.steering_rad[0] < 0 and m.steering_rad[3] < 0  # front pair steers right
    assert m.steering_rad[1] > 0 and m.steering_rad[2] > 0  # rear swings out: clockwise turn
    # Reversing, the same side error needs the opposite turn (v0 signed in the k1 term).
    assert feedback.front_pair_rate(GAINS, -VD, 0.02, 0.0, 0.0) > 0


def test_heading_error_is_corrected_by_both_pairs() -> None:
    for te, ted in [(0.1, 0.0), (0.0, 0.05), (0.1, 0.05)]:
        assert feedback.front_pair_rate(GAINS, VD, 0.0, te, ted) < 0
        assert feedback.rear_pair_rate(GAINS, VD, 0.0, te, ted) < 0
        assert feedback.front_pair_rate(GAINS, VD, 0.0, -te, -ted) > 0


def test_downhill_sideslip_makes_rear_pair_counter_steer_uphill() -> None:
    rate = feedback.rear_pair_rate(GAINS, VD, beta0=-0.1, theta_e=0.0, theta_e_dot=0.0)
    assert rate < 0
    m = feedback.maneuver(
        G, R, 0.0, np.zeros(4), feedback.per_wheel(0.0, rate), VD, np.zeros(4), np.zeros(4)
    )
    assert m.steering_rad[1] > 0 and m.steering_rad[2] > 0  # rear wheels point uphill (left)
    np.testing.assert_allclose(m.steering_rad[[0, 3]], 0.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(-0.3, 0.3),
    st.floats(-0.2, 0.2),
)
def test_commanded_wheel_velocities_are_one_rigid_twist(theta0, theta_e, theta_e_dot) -> None:
    # Without a path or sideslip error the two pairs ask for the same turn (k2 = k5 and
    # k3 = k6 in Table 5) and, without slip terms, the four wheel velocities must be the
    # velocity field of ONE rigid body: this is what fixes the "+" before dX_i, dY_i.
    rf = feedback.front_pair_rate(GAINS, VD, 0.0, theta_e, theta_e_dot)
    rr = feedback.rear_pair_rate(GAINS, VD, 0.0, theta_e, theta_e_dot)
    assert rf == pytest.approx(rr)
    rates = feedback.per_wheel(rf, rr)
    td = feedback.desired_heading(theta0, rates, 0.2)
    m = feedback.maneuver(G, R, theta0, td, rates, VD, np.zeros(4), np.zeros(4))
    twist, resid = _fit_twist(m.steering_rad, m.speed_m_s)
    assert resid < 1e-12
    assert twist[2] == pytest.approx(rf, abs=1e-12)
    assert math.hypot(twist[0], twist[1]) == pytest.approx(VD)
    # ... and the body-frame velocities are those kinematics gives for that twist.
    expect = kinematics.wheel_velocities_body(twist[0], twist[1], twist[2], G)
    got = np.stack([m.speed_m_s * np.cos(m.steering_rad), m.speed_m_s * np.sin(m.steering_rad)], -1)
    np.testing.assert_allclose(got, expect, atol=1e-12)
    # Wheel rates follow eq 23 with beta = 0.
    np.testing.assert_allclose(m.wheel_rate_rad_s, m.speed_m_s / R, atol=1e-12)


def test_minus_sign_of_the_extracted_text_is_not_rigid() -> None:
    """The "-" reading breaks the rigid twist, the "+" one (ours) does not."""
    th, w = 0.4, 0.05
    off = kinematics.wheel_offsets_world(G, th)
    d = feedback.wheel_offset_rates(G, th, np.full(4, w))
    minus = np.stack([VD * np.cos(th) - d[:, 0], VD * np.sin(th) - d[:, 1]], -1)
    plus = feedback.desired_wheel_velocities(G, th, np.full(4, th), np.full(4, w), VD)
    rigid = np.array([VD * np.cos(th), VD * np.sin(th)]) + w * np.stack([-off[:, 1], off[:, 0]], -1)
    np.testing.assert_allclose(plus, rigid, atol=1e-15)
    assert np.max(np.abs(minus - rigid)) > 1e-3


def test_slip_angle_is_subtracted_and_wheel_rate_uses_cos_beta() -> None:
    beta = np.array([-0.2, -0.1, 0.05, 0.0])  # sliding downhill: velocity right of wheel
    m = feedback.maneuver(G, R, 0.0, np.zeros(4), np.zeros(4), VD, beta, np.zeros(4))
    np.testing.assert_allclose(m.steering_rad, -beta, atol=1e-12)
    # With the wheel turned by -beta and slipping by beta its velocity is along x: eq 24.
    np.testing.assert_allclose(m.speed_m_s, VD, rtol=1e-12)
    np.testing.assert_allclose(m.wheel_rate_rad_s, VD * np.cos(beta) / R, rtol=1e-12)


def test_eq24_branch_and_reversal() -> None:
    # Velocity straight sideways (phi = 90 deg): the y branch; backwards: wheel reversed.
    v = np.array([[0.0, 0.02], [-0.02, 0.0], [0.02, 0.0], [-0.01, -0.01]])
    d, sign, hold = feedback.steering_angles(v, 0.0, np.zeros(4), np.zeros(4))
    assert np.all(np.abs(d) <= math.pi / 2) and not hold.any()
    sp = feedback.wheel_speeds(v, 0.0, d, np.zeros(4))
    np.testing.assert_allclose(np.abs(sp), np.hypot(v[:, 0], v[:, 1]), rtol=1e-12)
    np.testing.assert_array_equal(np.sign(sp), sign)
    # Zero desired velocity: hold the previous angle, stop.
    prev = np.array([0.1, -0.1, 0.2, 0.0])
    m = feedback.maneuver(G, R, 0.3, np.full(4, 0.3), np.zeros(4), 0.0, np.zeros(4), prev)
    np.testing.assert_array_equal(m.steering_rad, prev)
    np.testing.assert_array_equal(m.wheel_rate_rad_s, 0.0)


def test_eq26_regulates_slip_toward_s_ref() -> None:
    s_ref = CFG.control.reference.slip_ratio
    w = np.full(4, 0.4)
    s = np.array([s_ref, s_ref + 0.2, s_ref - 0.2, 0.0])
    out, f = feedback.slip_compensation(w, s, s_ref)
    assert out[0] == pytest.approx(0.4)  # at the reference: unchanged
    assert out[1] < 0.4  # slipping more than s_ref: slowed (eq 26 as printed)
    assert out[2] > 0.4  # slipping less: sped up
    assert f[3] == pytest.approx(1 / (1 - s_ref))
    assert np.all(np.diff(feedback.slip_compensation(w, np.linspace(0, 1, 4), s_ref)[0]) < 0)
    # Braking slip is taken as 0: the factor stays finite and positive.
    _, fneg = feedback.slip_compensation(w, np.full(4, -1.0), s_ref)
    np.testing.assert_allclose(fneg, 1 / (1 - s_ref))
    with pytest.raises(ValueError, match="s_ref"):
        feedback.maneuver(
            G, R, 0.0, np.zeros(4), np.zeros(4), VD, np.zeros(4), np.zeros(4), s_ref=0.3
        )


def test_limits_are_clamped_and_reported() -> None:
    smax = math.radians(LIM.steering_max_deg)
    step = math.radians(LIM.steering_rate_max_deg_s) * 0.2
    req = np.array([smax + 0.2, 0.0, step * 0.5, -step * 2])
    rate = np.array([0.1, LIM.wheel_rate_max_rad_s * 2, 0.1, 0.1])
    prev = np.array([smax, 0.0, 0.0, 0.0])
    d, w, clamps = feedback.apply_limits(req, rate, prev, LIM, 0.2)
    assert d[0] == pytest.approx(smax) and d[2] == pytest.approx(step * 0.5)
    assert d[3] == pytest.approx(-step)
    assert w[1] == pytest.approx(LIM.wheel_rate_max_rad_s)
    got = {(c["wheel"], c["limit"]) for c in clamps}
    assert got == {
        (1, "steering_max_deg"),
        (4, "steering_rate_max_deg_s"),
        (2, "wheel_rate_max_rad_s"),
    }
    c4 = next(c for c in clamps if c["wheel"] == 4)
    assert c4["requested"] == pytest.approx(math.degrees(-step * 2))
    # A clamped wheel drives only the share of the wanted velocity along its heading.
    assert w[3] == pytest.approx(0.1 * math.cos(-step * 2 + step))
    assert w[0] == pytest.approx(0.1 * math.cos(0.2))
    d2, w2, c2 = feedback.apply_limits(d, w, d, LIM, 0.2)
    assert c2 == [] and np.array_equal(d2, d)
