"""State estimation for the slope traversal controls: pose, body velocity, slips, slope.

One `Estimator.update(frame)` per 50 Hz sensor cycle. Pure and deterministic: time enters
only through `frame.dt_s`. The fusion is a complementary filter (docs/control.md, section
"Estimator"), chosen over a Kalman filter because every sensor here measures a different
state and the only cross-sensor redundancy is the yaw (gyro vs VO dyaw):

- yaw (heading "fused", the default): the gyro rate less a bias estimate, integrated. A
  second yaw is integrated from the VO dyaw alone; at each good VO increment the gap e = yaw - yaw_vo corrects the yaw by a
  small share (yaw_correction_gain, P) and the gyro bias (I, slow mode about
  bias_time_constant_s), so a constant gyro bias leaves no lasting yaw error. The gyro
  dominates the yaw in the short term, VO (a weak correction) in the long term.
  Heading "gyro" (control.estimator.heading, the paper's): the gyro integrated alone, no bias
  estimate, no VO correction; VO yaw is used only while the gyro is missing.
- position: each good VO increment (dx, dy), expressed in the body frame of the previous
  camera frame, is rotated by the fused yaw at that frame and added to the position of that
  frame (integrated in the slope frame); between VO frames the position is predicted with
  the body velocity. A frame whose pair VO rejected (a not-ok increment) is predicted the
  same way and becomes the anchor of the next increment, which starts at that frame: the
  rejected interval is covered by the velocity, not dropped.
- body velocity: VO increment / its time span, low-passed (velocity_time_constant_s).
- VO dropout (no good increment for vo_timeout_s): dead reckoning from encoders and gyro,
  each wheel's ground speed being r w (1 - s) with its last slip ratio and slip angle;
  slips are frozen at their last values; flagged "vo_stale".
- wheel velocities: the rigid twist (vbx, vby, yaw rate) at each wheel (kinematics), turned
  into the wheel's steered frame; slip ratio per eq 12, slip angle per eq 13, beta0 per eq 14.
- standstill (body speed and every wheel's r|w| below standstill_speed_m_s): every slip is
  defined 0 and "standstill" flagged; a moving wheel on a still body keeps its slip ratio
  (spinning in place is slip 1), with slip angles 0 (no direction of motion).
- slope: from roll and pitch (kinematics.slope_from_roll_pitch), low-passed.
- stale drive feedback (a wheel's drive or steering node missed the cycle's SYNC: its
  encoder values are the last ones it sent): that wheel's slips are held at their last
  values and it is left out of the dead reckoning; flagged "feedback_stale".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rover_hil.physics import kinematics
from rover_hil.sections import EstimatorConfig, RoverConfig

# Braking-regime dead reckoning divides by (1 + s); a locked, sliding wheel (s -> -1) says
# nothing about ground speed, so 1 + s is held at 0.1 or more (numerical guard).
_MIN_BRAKE_DENOM = 0.1


@dataclass(frozen=True)
class VOIncrement:
    """One visual odometry result: motion between two consecutive camera frames."""

    dx_m: float  # translation in the body frame of the previous camera frame
    dy_m: float
    dyaw_rad: float
    confidence: float  # 0..1
    ok: bool
    span_s: float | None = None  # time between the two frames; None: since the previous VO


@dataclass(frozen=True)
class SensorFrame:
    """The inputs of one 50 Hz sensor cycle. Missing sensors are None."""

    dt_s: float
    steering_rad: np.ndarray  # (4,) measured steering angles
    wheel_rate_rad_s: np.ndarray  # (4,) measured wheel angular rates (encoders)
    gyro_yaw_rate_rad_s: float | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None
    vo: VOIncrement | None = None  # a new VO increment this cycle, if any
    # Per wheel: both of its drives answered this cycle's SYNC. None: all fresh.
    feedback_fresh: tuple[bool, bool, bool, bool] | None = None


@dataclass(frozen=True)
class Estimate:
    t_s: float  # sum of dt_s since the start
    x_m: float
    y_m: float
    yaw_rad: float  # theta0, slope frame
    vbx_m_s: float  # body-frame velocity of the CG
    vby_m_s: float
    yaw_rate_rad_s: float  # bias-corrected gyro
    speed_m_s: float  # |v| of the CG
    beta0_rad: float  # vehicle slip angle, eq 14
    wheel_slip_ratio: np.ndarray  # (4,) eq 12
    wheel_slip_angle: np.ndarray  # (4,) eq 13, wheel frame
    wheel_velocity_m_s: np.ndarray  # (4, 2) wheel-frame (vx, vy) of the rigid twist
    slope_rad: float
    roll_rad: float
    pitch_rad: float
    gyro_bias_rad_s: float
    steering_rad: np.ndarray  # (4,) measured, passed through
    wheel_rate_rad_s: np.ndarray  # (4,) measured, passed through
    vo_age_s: float  # time since the last good VO increment
    dead_reckoned_m: float  # distance travelled without VO (quality: 0 while VO is good)
    flags: tuple[str, ...] = field(default=())  # vo_stale, standstill, gyro_missing, ...

    @property
    def vo_stale(self) -> bool:
        return "vo_stale" in self.flags

    @property
    def standstill(self) -> bool:
        return "standstill" in self.flags

    def to_dict(self) -> dict[str, object]:
        """JSON-serialisable form (floats and lists)."""
        out: dict[str, object] = {}
        for k, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                out[k] = v.tolist()
            elif isinstance(v, tuple):
                out[k] = list(v)
            else:
                out[k] = v
        return out


def _wheel_values(value: object, name: str) -> list[float]:
    """4 finite floats (a new list: the estimate must not alias the caller's array)."""
    try:  # a nested or non-numeric element fails float(): not 4 values either
        items = value.tolist() if isinstance(value, np.ndarray) else value
        vals: list[float] | None = list(map(float, items))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        vals = None
    if vals is None or len(vals) != 4:
        shape = np.shape(value)
        raise ValueError(f"sensor frame {name}: must have 4 values (got shape {shape})")
    if not all(map(math.isfinite, vals)):
        raise ValueError(f"sensor frame {name}: must be finite (got {vals})")
    return vals


def _fresh4(value: object) -> list[bool]:
    """Per-wheel feedback freshness: None means all fresh; otherwise 4 booleans."""
    if value is None:
        return [True] * 4
    vals = list(value)  # type: ignore[call-overload]
    if len(vals) != 4 or not all(isinstance(v, bool | np.bool_) for v in vals):
        raise ValueError(f"sensor frame feedback_fresh: must be 4 booleans (got {value!r})")
    return [bool(v) for v in vals]


def _finite_or_none(value: float | None, name: str) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"sensor frame {name}: must be finite or absent (got {value!r})")
    return v


def _estimate(**fields: Any) -> Estimate:
    """Estimate(**fields), without the frozen dataclass's object.__setattr__ for each of its
    21 fields (most of its cost: 4.7 -> 0.9 us, once a cycle); the same frozen object.
    tests/test_estimator.py checks that the update gives every field."""
    est = object.__new__(Estimate)
    est.__dict__.update(fields)
    return est


def _frozen(values: list) -> np.ndarray:
    """A new read-only array."""
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


class Estimator:
    """The complementary filter described in the module docstring."""

    def __init__(
        self,
        rover: RoverConfig,
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        params: EstimatorConfig,
    ) -> None:
        self.rover = rover
        self.p = params
        self._initial = tuple(float(v) for v in initial_pose)
        # Plain floats throughout: on 4-vectors numpy's per-call overhead was most of the
        # update's time (docs/PERFORMANCE.md).
        self._offsets = [
            (float(x), float(y)) for x, y in kinematics.wheel_offsets_body(rover.geometry)
        ]
        self.reset()

    def reset(self) -> None:
        x, y, yaw = self._initial
        self._t = 0.0
        self._x, self._y = x, y
        self._yaw = yaw
        self._bias = 0.0
        self._vx = self._vy = 0.0  # body velocity
        self._rate = 0.0
        self._vo_rate = 0.0  # yaw rate of the last good VO increment (gyro fallback)
        self._anchor_x, self._anchor_y = x, y  # pose at the previous camera frame
        self._anchor_yaw = yaw
        self._yaw_vo = yaw  # yaw integrated from VO dyaw alone (the yaw reference)
        self._since_vo = 0.0  # time since the previous VO increment (good or not)
        # The camera's chain starts at the initial pose: its first increment is from there.
        self._vo_age = 0.0
        self._vo_seen = False  # no VO increment yet: nothing has measured the body's motion
        self._dr = 0.0
        self._slope: float | None = None
        self._roll = 0.0
        self._pitch = 0.0
        self._s = [0.0] * 4
        self._beta = [0.0] * 4

    # ------------------------------------------------------------------ one cycle
    def update(self, frame: SensorFrame) -> Estimate:
        dt = float(frame.dt_s)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"sensor frame dt_s: must be a finite number > 0 (got {frame.dt_s!r})")
        steer = _wheel_values(frame.steering_rad, "steering_rad")
        wrate = _wheel_values(frame.wheel_rate_rad_s, "wheel_rate_rad_s")
        gyro = _finite_or_none(frame.gyro_yaw_rate_rad_s, "gyro_yaw_rate_rad_s")
        roll = _finite_or_none(frame.roll_rad, "roll_rad")
        pitch = _finite_or_none(frame.pitch_rad, "pitch_rad")
        flags: list[str] = []
        p = self.p
        r = self.rover.wheel.radius_m
        fresh = _fresh4(frame.feedback_fresh)
        if not all(fresh):
            flags.append("feedback_stale")

        self._t += dt
        self._since_vo += dt
        self._vo_age += dt

        # Yaw: the gyro, or without it the last VO yaw rate.
        if gyro is not None:
            self._rate = gyro - self._bias
        else:
            self._rate = self._vo_rate
            flags.append("gyro_missing")
        self._yaw += self._rate * dt

        vo = frame.vo
        stale_before = self._vo_age > p.vo_timeout_s
        placed_by_vo = False  # this cycle's position came from a VO increment
        if vo is not None:
            span = float(vo.span_s) if vo.span_s is not None else self._since_vo
            dx, dy, dyaw = float(vo.dx_m), float(vo.dy_m), float(vo.dyaw_rad)
            good = (
                bool(vo.ok)
                and float(vo.confidence) >= p.vo_min_confidence
                and math.isfinite(dx)
                and math.isfinite(dy)
                and math.isfinite(dyaw)
                and span > 0
            )
            if good and not stale_before:
                # PI complementary filter on yaw: the VO-integrated yaw is the reference,
                # the gap corrects the yaw (P) and the gyro bias (I); with gain g per VO
                # frame the bias loop's slow mode has about bias_time_constant_s.
                self._yaw_vo += dyaw
                if gyro is None:
                    self._yaw = self._yaw_vo
                elif p.heading == "fused":
                    e = self._yaw - self._yaw_vo
                    g = p.yaw_correction_gain
                    self._yaw -= g * e
                    self._bias += g * e / p.bias_time_constant_s
                else:
                    # heading "gyro" (the paper): the gyro alone; the VO yaw only follows it,
                    # to take over from here should the gyro drop out.
                    self._yaw_vo = self._yaw
                c, sn = math.cos(self._anchor_yaw), math.sin(self._anchor_yaw)
                self._x = self._anchor_x + (c * dx - sn * dy)
                self._y = self._anchor_y + (sn * dx + c * dy)
                a = span / (p.velocity_time_constant_s + span)
                self._vx += a * (dx / span - self._vx)
                self._vy += a * (dy / span - self._vy)
                self._vo_rate = dyaw / span
                self._vo_age = 0.0
                self._vo_seen = True
                self._dr = 0.0
                placed_by_vo = True
            else:
                # A rejected frame pair, or the first good one after a gap (its previous frame
                # is not the one the pose was anchored at): the VO chain restarts at this
                # frame, from the pose the cycle's dead reckoning gives below.
                self._yaw_vo = self._yaw
                if good:
                    self._vo_age = 0.0
            self._since_vo = 0.0

        stale = self._vo_age > p.vo_timeout_s
        if stale:
            flags.append("vo_stale")
            self._vx, self._vy = self._dead_reckoning_velocity(steer, wrate, fresh)
        if not placed_by_vo:
            # Between frames, and across a frame whose motion VO could not measure, the pose
            # moves on with the velocity (VO's, or the wheels' once VO is stale): a rejected
            # pair's interval is covered, not lost (the next increment starts at its frame).
            c, sn = math.cos(self._yaw), math.sin(self._yaw)
            step_x = (c * self._vx - sn * self._vy) * dt
            step_y = (sn * self._vx + c * self._vy) * dt
            self._x += step_x
            self._y += step_y
            if stale:
                self._dr += math.hypot(step_x, step_y)
        if vo is not None:
            # Every camera frame becomes the anchor of the next increment.
            self._anchor_x, self._anchor_y = self._x, self._y
            self._anchor_yaw = self._yaw

        vbx, vby, w = self._vx, self._vy, self._rate
        speed = math.hypot(vbx, vby)
        # Each wheel's velocity of the rigid twist (v + w x r_i), in its steered frame.
        wv = [
            kinematics.wheel_velocity_1(vbx, vby, w, off, d)
            for off, d in zip(self._offsets, steer, strict=True)
        ]
        thr = p.standstill_speed_m_s
        if stale:
            pass  # slips frozen: they are what the dead reckoning assumes
        elif speed < thr and all(abs(r * wr) < thr for wr in wrate):
            flags.append("standstill")
            self._s = [0.0] * 4
            self._beta = [0.0] * 4
        elif not self._vo_seen:
            # Slips stay 0 until VO has measured the body's motion: learnt from a velocity
            # nobody measured, a spinning-up wheel reads slip 1 and, frozen, holds the dead
            # reckoning at rest for good (a run without camera never got anywhere).
            pass
        else:
            # A wheel whose feedback is stale keeps its last slips: its encoders are old.
            self._s = [
                kinematics.slip_ratio_1(r * wr, vx) if ok else s
                for wr, (vx, _), ok, s in zip(wrate, wv, fresh, self._s, strict=True)
            ]
            self._beta = [
                (kinematics.slip_angle_1(vx, vy) if math.hypot(vx, vy) >= thr else 0.0) if ok else b
                for (vx, vy), ok, b in zip(wv, fresh, self._beta, strict=True)
            ]
        beta0 = kinematics.slip_angle_1(vbx, vby) if speed >= thr else 0.0

        if roll is not None and pitch is not None:
            ts, _ = kinematics.slope_from_roll_pitch(roll, pitch)
            if self._slope is None:
                self._slope = ts
            else:
                self._slope += dt / (p.slope_time_constant_s + dt) * (ts - self._slope)
            self._roll, self._pitch = roll, pitch
        if self._slope is None:
            flags.append("inclinometer_missing")

        return _estimate(
            t_s=self._t,
            x_m=self._x,
            y_m=self._y,
            yaw_rad=self._yaw,
            vbx_m_s=vbx,
            vby_m_s=vby,
            yaw_rate_rad_s=self._rate,
            speed_m_s=speed,
            beta0_rad=beta0,
            wheel_slip_ratio=_frozen(self._s),
            wheel_slip_angle=_frozen(self._beta),
            wheel_velocity_m_s=_frozen(wv),
            slope_rad=self._slope if self._slope is not None else 0.0,
            roll_rad=self._roll,
            pitch_rad=self._pitch,
            gyro_bias_rad_s=self._bias,
            steering_rad=_frozen(steer),
            wheel_rate_rad_s=_frozen(wrate),
            vo_age_s=self._vo_age,
            dead_reckoned_m=self._dr,
            flags=tuple(flags),
        )

    def _dead_reckoning_velocity(
        self, steer: list[float], wrate: list[float], fresh: list[bool]
    ) -> tuple[float, float]:
        """Body velocity from encoders and gyro with the last slips: each wheel's ground
        velocity in its frame is (vx, vx tan beta) with vx from its slip ratio (eq 12
        inverted), turned into the body frame; with the yaw rate known, the least-squares
        rigid twist through the wheels is the mean of v_i - omega x r_i. Wheels with stale
        feedback are left out; with none fresh the velocity is held."""
        r = self.rover.wheel.radius_m
        w = self._rate
        sx = sy = 0.0
        n = 0
        for d, wr, s, beta, (ox, oy), ok in zip(
            steer, wrate, self._s, self._beta, self._offsets, fresh, strict=True
        ):
            if not ok:
                continue
            n += 1
            rw = r * wr
            vx = rw * (1.0 - s) if s >= 0 else rw / max(1.0 + s, _MIN_BRAKE_DENOM)
            vy = vx * math.tan(beta)
            c, sn = math.cos(d), math.sin(d)
            sx += c * vx - sn * vy + w * oy
            sy += sn * vx + c * vy - w * ox
        if n == 0:
            return self._vx, self._vy
        return sx / n, sy / n
