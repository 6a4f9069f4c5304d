"""Rigid-body kinematics of the four-wheel rover and the paper's slip definitions (eqs 12-14,
19-20). Wheel order: 1 front-left, 2 rear-left, 3 rear-right, 4 front-right (index 0..3).

Frames: slope frame (x along the level traverse direction, y up the slope, z normal);
body frame xb forward, yb left; a wheel's frame is the body frame turned by its steering
angle delta_i (positive counter-clockwise seen from above, i.e. toward the left).
"""

from __future__ import annotations

import math

import numpy as np

from rover_hil.sections import Geometry

# Below this speed [m/s] the slip definitions are regularised (they are singular at rest).
# 1 mm/s is well under the 20 mm/s of the experiments and above encoder noise.
LOW_SPEED_M_S = 1e-3


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle(s) into [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def wheel_offsets_body(geom: Geometry) -> np.ndarray:
    """(4, 2) wheel contact points relative to the CG in the body frame."""
    return np.array(
        [
            [geom.lf_m, geom.dL_m],
            [-geom.lr_m, geom.dL_m],
            [-geom.lr_m, -geom.dR_m],
            [geom.lf_m, -geom.dR_m],
        ]
    )


def rotation(yaw: float | np.ndarray) -> np.ndarray:
    """2x2 rotation body -> slope frame (stacked over a leading axis if yaw is an array)."""
    c, s = np.cos(yaw), np.sin(yaw)
    if np.ndim(c) == 0:  # one heading (the simulator, every SYNC): one array, no np.stack
        return np.array(((c, -s), (s, c)))
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def wheel_offsets_world(geom: Geometry, yaw: float) -> np.ndarray:
    """(4, 2) offsets (X_i, Y_i) of eqs 19-20 in the slope frame at heading `yaw`."""
    return wheel_offsets_body(geom) @ rotation(yaw).T


def wheel_velocities_body(vbx: float, vby: float, yaw_rate: float, geom: Geometry) -> np.ndarray:
    """(4, 2) wheel-centre velocities in the body frame for one rigid twist: v + w x r."""
    r = wheel_offsets_body(geom)
    return np.stack([vbx - yaw_rate * r[:, 1], vby + yaw_rate * r[:, 0]], axis=-1)


def to_wheel_frame(v_body: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame wheel velocities (..., 2) -> (vx, vy) in each wheel's steered frame."""
    c, s = np.cos(delta), np.sin(delta)
    vx = c * v_body[..., 0] + s * v_body[..., 1]
    vy = -s * v_body[..., 0] + c * v_body[..., 1]
    return vx, vy


def _reg(d: np.ndarray, eps: float) -> np.ndarray:
    """Denominator with its sign kept and its magnitude at least eps (sign(0) taken as +)."""
    sign = np.where(d < 0, -1.0, 1.0)
    return sign * np.maximum(np.abs(d), eps)


def slip_ratio(
    r_omega: np.ndarray | float, vx: np.ndarray | float, eps: float = LOW_SPEED_M_S
) -> np.ndarray:
    """Eq 12: s = (r w - vx)/(r w) when |r w| >= |vx| (driving), else (r w - vx)/vx
    (braking); clipped to [-1, 1]. Near rest the denominator is held at eps, so s -> 0
    smoothly when both speeds vanish instead of 0/0."""
    rw = np.asarray(r_omega, dtype=float)
    v = np.asarray(vx, dtype=float)
    denom = np.where(np.abs(rw) >= np.abs(v), rw, v)
    return np.clip((rw - v) / _reg(denom, eps), -1.0, 1.0)


def slip_angle(
    vx: np.ndarray | float, vy: np.ndarray | float, eps: float = LOW_SPEED_M_S
) -> np.ndarray:
    """atan(vy / vx): eq 13 for a wheel (wheel frame), eq 14 for the vehicle (body frame).
    |vx| is held at eps or more, so at rest the angle is 0 and with pure side motion it tends
    to +-90 deg with the sign of vy (for vx >= 0)."""
    v = np.asarray(vx, dtype=float)
    return np.arctan(np.asarray(vy, dtype=float) / _reg(v, eps))


def _reg_1(d: float, eps: float) -> float:
    """_reg for one float."""
    return -max(-d, eps) if d < 0 else max(d, eps)


# One-wheel forms on plain floats, for the 50 Hz estimator: on 4-vectors numpy's per-call
# overhead was most of its time. The definitions are those above; tests hold them equal.
def slip_ratio_1(r_omega: float, vx: float, eps: float = LOW_SPEED_M_S) -> float:
    """slip_ratio (eq 12) of one wheel."""
    denom = r_omega if abs(r_omega) >= abs(vx) else vx
    return min(1.0, max(-1.0, (r_omega - vx) / _reg_1(denom, eps)))


def slip_angle_1(vx: float, vy: float, eps: float = LOW_SPEED_M_S) -> float:
    """slip_angle (eq 13 for a wheel, eq 14 for the vehicle) on plain floats."""
    return math.atan(vy / _reg_1(vx, eps))


def wheel_velocity_1(
    vbx: float, vby: float, yaw_rate: float, offset: tuple[float, float], delta: float
) -> tuple[float, float]:
    """wheel_velocities_body then to_wheel_frame for one wheel at body-frame `offset` with
    steering angle `delta`: its (vx, vy) in its steered frame."""
    bx, by = vbx - yaw_rate * offset[1], vby + yaw_rate * offset[0]
    c, s = math.cos(delta), math.sin(delta)
    return c * bx + s * by, -s * bx + c * by


def roll_pitch_on_slope(slope_rad: float, yaw_rad: float) -> tuple[float, float]:
    """What the two inclinometers read on a plane slope (each axis measured on its own).

    Gravity in the body frame is g (-sin ts sin yaw, -sin ts cos yaw, -cos ts): driving along
    +x the left side is uphill. Conventions: pitch > 0 nose up, roll > 0 left side up, so
    sin(pitch) = sin(ts) sin(yaw) and sin(roll) = sin(ts) cos(yaw).
    """
    s = np.sin(slope_rad)
    return float(np.arcsin(s * np.cos(yaw_rad))), float(np.arcsin(s * np.sin(yaw_rad)))


def slope_from_roll_pitch(roll_rad: float, pitch_rad: float) -> tuple[float, float]:
    """Inverse of roll_pitch_on_slope: (slope angle, heading yaw relative to the level line).

    The slope is fixed by sin^2 ts = sin^2 roll + sin^2 pitch; the yaw is only defined on a
    slope (returned as 0 on level ground)."""
    sr, sp = np.sin(roll_rad), np.sin(pitch_rad)
    s = min(1.0, float(np.hypot(sr, sp)))
    yaw = float(np.arctan2(sp, sr)) if s > 0 else 0.0
    return float(np.arcsin(s)), yaw
