"""Kinematics and slip definitions (eqs 12-14, 19-20)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rover_hil import config
from rover_hil.physics import kinematics

GEOM = config.load(soil="toyoura-table1", sim_soil="toyoura-table1").rover.geometry


def test_offsets_match_eqs_19_20() -> None:
    th = 0.3
    X = kinematics.wheel_offsets_world(GEOM, th)
    c, s = np.cos(th), np.sin(th)
    lf, lr, dl, dr = GEOM.lf_m, GEOM.lr_m, GEOM.dL_m, GEOM.dR_m
    expected = [
        (lf * c - dl * s, lf * s + dl * c),
        (-lr * c - dl * s, -lr * s + dl * c),
        (-lr * c + dr * s, -lr * s - dr * c),
        (lf * c + dr * s, lf * s - dr * c),
    ]
    np.testing.assert_allclose(X, expected, atol=1e-12)


def test_pure_rotation_moves_left_wheels_backward() -> None:
    v = kinematics.wheel_velocities_body(0.0, 0.0, 1.0, GEOM)
    # Counter-clockwise yaw: left wheels (y > 0) move backward, front wheels move left.
    assert v[0, 0] < 0 and v[1, 0] < 0 and v[2, 0] > 0 and v[3, 0] > 0
    assert v[0, 1] > 0 and v[3, 1] > 0 and v[1, 1] < 0 and v[2, 1] < 0


def test_slip_ratio_driving_and_braking() -> None:
    assert kinematics.slip_ratio(0.02, 0.01) == pytest.approx(0.5)
    assert kinematics.slip_ratio(0.01, 0.02) == pytest.approx(-0.5)
    assert kinematics.slip_ratio(0.02, 0.0) == pytest.approx(1.0)
    assert kinematics.slip_ratio(-0.02, -0.01) == pytest.approx(
        0.5
    )  # reverse driving mirrors forward


def test_slips_are_finite_and_zero_at_rest() -> None:
    assert kinematics.slip_ratio(0.0, 0.0) == 0.0
    assert kinematics.slip_angle(0.0, 0.0) == 0.0
    # Tiny creep stays bounded, not 0/0.
    assert abs(kinematics.slip_ratio(1e-6, -1e-6)) <= 1.0
    assert kinematics.slip_angle(0.0, 0.01) == pytest.approx(np.arctan(10.0))


@given(st.floats(-1, 1), st.floats(-1, 1))
def test_slip_ratio_always_in_range(rw: float, vx: float) -> None:
    s = float(kinematics.slip_ratio(rw, vx))
    assert -1.0 <= s <= 1.0


speeds = st.one_of(st.floats(-1, 1), st.sampled_from([0.0, -0.0, 1e-3, -1e-3, 5e-4, -5e-4]))


@given(speeds, speeds)
def test_one_wheel_slip_forms_equal_the_array_forms(a: float, b: float) -> None:
    """The estimator's plain-float forms are the same definitions: the slip ratio to the last
    bit, the slip angle within the one ulp by which numpy's and libm's atan may differ."""
    assert kinematics.slip_ratio_1(a, b) == float(kinematics.slip_ratio(a, b))
    ref = float(kinematics.slip_angle(a, b))
    assert abs(kinematics.slip_angle_1(a, b) - ref) <= math.ulp(ref)


@given(speeds, speeds, st.floats(-2, 2), st.floats(-1.5, 1.5))
def test_one_wheel_velocity_equals_the_array_forms(vbx, vby, rate, delta) -> None:
    """The estimator's per-wheel twist in the wheel frame is wheel_velocities_body then
    to_wheel_frame (within the ulps by which numpy's and libm's cos/sin may differ)."""
    offs = kinematics.wheel_offsets_body(GEOM)
    ax, ay = kinematics.to_wheel_frame(
        kinematics.wheel_velocities_body(vbx, vby, rate, GEOM), np.full(4, delta)
    )
    for i in range(4):
        vx, vy = kinematics.wheel_velocity_1(vbx, vby, rate, (offs[i, 0], offs[i, 1]), delta)
        assert vx == pytest.approx(ax[i], rel=1e-14, abs=1e-15)
        assert vy == pytest.approx(ay[i], rel=1e-14, abs=1e-15)


def test_wheel_frame_of_straight_wheel_is_body_frame() -> None:
    vx, vy = kinematics.to_wheel_frame(np.array([[1.0, 0.5]]), np.array([0.0]))
    assert (vx[0], vy[0]) == (1.0, 0.5)
    vx, vy = kinematics.to_wheel_frame(np.array([[1.0, 0.0]]), np.array([np.pi / 2]))
    assert vx[0] == pytest.approx(0.0, abs=1e-12) and vy[0] == pytest.approx(-1.0)


@given(st.floats(0.0, 0.6), st.floats(-np.pi, np.pi))
def test_roll_pitch_round_trip(slope: float, yaw: float) -> None:
    roll, pitch = kinematics.roll_pitch_on_slope(slope, yaw)
    s, y = kinematics.slope_from_roll_pitch(roll, pitch)
    assert s == pytest.approx(slope, abs=1e-9)
    if slope > 1e-6:
        assert np.cos(y - yaw) == pytest.approx(1.0, abs=1e-9)


def test_traversing_along_x_left_side_is_up() -> None:
    roll, pitch = kinematics.roll_pitch_on_slope(np.radians(10), 0.0)
    assert roll == pytest.approx(np.radians(10)) and pitch == pytest.approx(0.0)
