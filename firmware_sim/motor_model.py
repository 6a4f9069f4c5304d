"""The eight motors of the emulated drives, output side, in SI: pure dynamics, no CAN.

Drive motors (wheel side): a first-order velocity loop with a profile ramp (acceleration or
deceleration, or the quick-stop deceleration while stopping), an acceleration limit and a
torque limit against the soil's load torque; unpowered, the self-locking gear brakes the
wheel at the acceleration limit; a wheel locked in the sand stalls. Steering motors: a
first-order position loop with a slew-rate limit inside the software angle limits.

firmware_sim/drives.py owns the CANopen side: it converts the object dictionary's device
units into the setpoint arrays here (once per write), tells step() which motors are powered
from the CiA 402 states, and reads the motion back for the TPDOs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rover_hil.sections import RoverConfig
from rover_hil.sim_sections import SimMotors

MAX_SUBSTEP_S = 0.005  # motor integration step (same bound as the plant's)


@dataclass(frozen=True)
class StepFlags:
    """What one step() leaves the status words to say, per wheel (wheel order)."""

    drive_reached: list[bool]  # |target - actual| within one sub-step's ramp
    drive_saturated: list[bool]  # the torque limit cut what the loop asked for
    steer_reached: list[bool]  # within one sub-step's slew of the target angle
    steer_limited: list[bool]  # the target lies beyond a software angle limit


class MotorModel:
    """Four drive motors and four steering motors, wheel order; state and setpoints are
    public arrays (the drives' object dictionary writes the setpoints)."""

    def __init__(self, motors: SimMotors, rover: RoverConfig) -> None:
        self.torque_max = motors.drive_torque_max_nm
        self.accel_max = motors.drive_accel_max_rad_s2
        self.inertia = motors.drive_inertia_kg_m2
        self.tau_v = motors.drive_velocity_tau_s
        self.tau_p = motors.steer_position_tau_s
        rate_deg = motors.steer_rate_max_deg_s or rover.limits.steering_rate_max_deg_s
        self.steer_rate_max = math.radians(rate_deg)
        z = np.zeros
        # motion state
        self.w, self.theta, self.torque, self.load = z(4), z(4), z(4), z(4)
        self.delta, self.delta_rate = z(4), z(4)
        # setpoints and limits (from the object dictionary)
        self.target_w, self.target_delta = z(4), z(4)
        self.v_max, self.accel, self.decel, self.qs_decel = z(4), z(4), z(4), z(4)
        self.s_rate_max = z(4)
        self.lo, self.hi = np.full(4, -np.inf), np.full(4, np.inf)
        self.locked = [False] * 4  # stuck-wheel fault: wheel index -> locked
        self._gains: dict[float, tuple[float, float]] = {}  # step h -> (velocity, steering)

    def step(
        self, dt: float, follow: list[bool], ramp_down: list[bool], s_follow: list[bool]
    ) -> StepFlags:
        """Advance every motor by dt > 0 seconds. `follow`: the drive motor tracks its target
        (operation enabled); `ramp_down`: it ramps to standstill, powered (quick stop, fault
        reaction); neither: unpowered. `s_follow`: the steering motor tracks its target."""
        n = max(1, math.ceil(dt / MAX_SUBSTEP_S - 1e-9))
        h = dt / n
        # Plain floats per wheel: on 4-element arrays numpy's per-call overhead dominated
        # (this runs 4x per SYNC); IEEE float64 either way, so the results are the same.
        # Every array is read once through tolist() (not 40 scalar reads and float()s).
        inertia, tmax, amax = self.inertia, self.torque_max, self.accel_max
        # exact discrete first-order velocity loop; stopping ramps (quick stop, fault
        # reaction) follow the ramp alone, so that they end at standstill; the gains depend
        # on h alone (the same h every substep in a run): computed once per h
        gains = self._gains.get(h)
        if gains is None:
            gains = self._gains[h] = (
                1.0 - math.exp(-h / self.tau_v),
                1.0 - math.exp(-h / self.tau_p),
            )
        v_gain, s_gain = gains
        reached, saturated, s_reached, s_limited = [], [], [], []
        w_all, th_all, tq_all = self.w.tolist(), self.theta.tolist(), self.torque.tolist()
        locked = self.locked
        d_all, dr_all = self.delta.tolist(), self.delta_rate.tolist()
        steer_rate_max = self.steer_rate_max
        for (
            i,
            load,
            v_max,
            target_w,
            accel,
            decel,
            qs_decel,
            lo,
            hi,
            t_delta,
            s_rate_max,
        ) in zip(
            range(4),
            self.load.tolist(),
            self.v_max.tolist(),
            self.target_w.tolist(),
            self.accel.tolist(),
            self.decel.tolist(),
            self.qs_decel.tolist(),
            self.lo.tolist(),
            self.hi.tolist(),
            self.target_delta.tolist(),
            self.s_rate_max.tolist(),
            strict=True,
        ):
            rd = ramp_down[i]
            powered = follow[i] or rd
            w, theta, torque = w_all[i], th_all[i], tq_all[i]
            # Each "x = lo if lo > x; x = hi if hi < x" below is min(max(x, lo), hi), as
            # Python's min and max choose (the first argument unless the other is strictly
            # beyond it): the same floats, NaN and signed zeros included, without the calls.
            if follow[i]:
                w_cmd = target_w
                if -v_max > w_cmd:
                    w_cmd = -v_max
                if v_max < w_cmd:
                    w_cmd = v_max
            else:
                w_cmd = 0.0
            speeding_up = abs(w_cmd) > abs(w) and w_cmd * w >= 0
            ramp = qs_decel if rd else (accel if speeding_up else decel)
            if amax < ramp:  # min(ramp, amax)
                ramp = amax
            gain = 1.0 if rd else v_gain
            delta, delta_rate = d_all[i], dr_all[i]
            if s_follow[i]:  # min(max(t_delta, lo), hi)
                tgt = t_delta
                if lo > tgt:
                    tgt = lo
                if hi < tgt:
                    tgt = hi
            else:
                tgt = delta
            s_rate = s_rate_max
            if steer_rate_max < s_rate:  # min(s_rate_max, steer_rate_max)
                s_rate = steer_rate_max
            s_lo, s_hi = -s_rate * h, s_rate * h
            sat = False
            ramp_lo, ramp_hi = -ramp * h, ramp * h
            for _ in range(n):
                want = (w_cmd - w) * gain
                if ramp_lo > want:
                    want = ramp_lo
                if ramp_hi < want:
                    want = ramp_hi
                t_need = inertia * want / h + load
                t_motor = t_need
                if -tmax > t_motor:
                    t_motor = -tmax
                if tmax < t_motor:
                    t_motor = tmax
                sat = sat or (powered and abs(t_need) > tmax)
                if powered:
                    w_new = w + (t_motor - load) / inertia * h
                    torque = t_motor
                else:
                    # unpowered: the self-locking gear brakes the wheel at the ramp limit
                    sign = 1.0 if w > 0 else (-1.0 if w < 0 else 0.0)
                    w_new = sign * max(abs(w) - amax * h, 0.0)
                    torque = 0.0
                if locked[i]:
                    w_new = 0.0  # a wheel locked in the sand: the motor stalls
                theta += 0.5 * (w + w_new) * h
                w = w_new
                step = (tgt - delta) * s_gain
                if s_lo > step:
                    step = s_lo
                if s_hi < step:
                    step = s_hi
                delta += step
                delta_rate = step / h
            w_all[i], th_all[i], tq_all[i], d_all[i], dr_all[i] = (
                w,
                theta,
                torque,
                delta,
                delta_rate,
            )
            reached.append(abs(w_cmd - w) <= amax * h)
            saturated.append(sat)
            s_reached.append(abs(tgt - delta) <= s_rate * h)
            s_limited.append(s_follow[i] and (t_delta < lo or t_delta > hi))
        # The new motion state, one array (rows: one call, not five); each attribute a row of
        # it, replaced every step like the separate arrays were
        self.w, self.theta, self.torque, self.delta, self.delta_rate = np.array(
            (w_all, th_all, tq_all, d_all, dr_all)
        )
        return StepFlags(reached, saturated, s_reached, s_limited)

    def power_off(self, wheel: int) -> None:
        """The drive motor's power stage switches off: no torque from the next instant."""
        self.torque[wheel] = 0.0
