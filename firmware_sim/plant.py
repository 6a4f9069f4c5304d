"""The rover on sand: a rigid body on an inclined plane, pushed by four wheels and gravity.

Drake-style separation: this plant knows nothing of motors, CAN or sensors. Its inputs are the
steering angles and wheel rates the (simulated) motors actually have; its outputs are the
ground truth the sensors and the evaluation sample. Equations, integration scheme and the
low-speed treatment are in docs/simulator.md, section "Plant"; the short version:

- State (x, y, yaw, vbx, vby, yaw_rate): pose in the slope frame, twist in the body frame.
  M (dv/dt + w x v) = sum of wheel forces + gravity in the plane, Iz dw/dt = wheel moments.
- Wheel forces come from an injected force model (normally the terramechanics lookup table),
  called on the paper's slip ratio and slip angle of each wheel.
- Normal loads: moment balance of a rigid body with its CG at height H, fed with the wheel
  forces of the previous substep (static load transfer on the slope plus the dynamic one).
- Integration: implicit (backward) Euler on the twist, solved by Newton iterations with a
  finite-difference Jacobian of the wheel forces; pose by semi-implicit Euler from the new
  twist. The contact is far too stiff for explicit steps of 5 ms (see the docs).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rover_hil.config import DEFAULT_CONFIG_DIR
from rover_hil.physics import kinematics
from rover_hil.sections import RoverConfig
from rover_hil.sim_sections import Plant, SimConfig
from rover_hil.validate import build
from rover_hil.yaml_files import read_yaml

# force_model(load_n, slip_ratio, slip_angle_rad) -> (fx, fy, sinkage_m, torque_nm), each an
# array shaped like its inputs. fx: drawbar pull along the wheel heading; fy: side force with
# the sign of the slip angle (the soil pushes the wheel against its lateral velocity); torque:
# resistive torque about the axle. Must accept 1-D arrays of any length (the plant evaluates
# 12 wheel states at once: the current ones and two finite-difference perturbations).
ForceModel = Callable[[np.ndarray, np.ndarray, np.ndarray], Any]

# Numerical-method constants (not physics, so not in config):
# finite-difference step of the force Jacobian, relative to the wheel's speed scale: small
# against the slip ranges over which the table changes slope, large against rounding.
_FD_REL = 1e-3
# A Newton step that turns a wheel's lateral velocity from |tan beta| above this to the other
# side is cut back to the sign change: the force there is saturated and the local Jacobian
# says nothing about the far side (the stick-slip transition, as in Drake's TAMSI solver).
_LATERAL_LINEAR = 0.1
# Loads below this share of a static wheel load scale the wheel's force to zero smoothly
# (a wheel lifting off), instead of asking the force model about near-zero loads.
_LIFT_OFF_SHARE = 0.02
# Largest change of a wheel's slip ratio and slip angle [rad] one Newton iterate may make.
_INV_DSLIP = 1 / 0.25
_INV_DBETA = 1 / 0.25
_le = operator.le
# v8's elements in the 12-state layout: (vx, vx, vx) then (vy, vy, vy)
_STATES24 = np.array([0, 1, 2, 3] * 3 + [4, 5, 6, 7] * 3)


def _solve3(a: tuple, b: tuple) -> tuple[float, float, float]:
    """Cramer's rule for the 3x3 Newton system (pure floats: 5x faster than numpy here)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        raise FloatingPointError("plant Newton matrix is singular")
    b0, b1, b2 = b
    x0 = (b0 * c00 + b1 * (a02 * a21 - a01 * a22) + b2 * (a01 * a12 - a02 * a11)) / det
    x1 = (b0 * c01 + b1 * (a00 * a22 - a02 * a20) + b2 * (a02 * a10 - a00 * a12)) / det
    x2 = (b0 * c02 + b1 * (a01 * a20 - a00 * a21) + b2 * (a00 * a11 - a01 * a10)) / det
    return x0, x1, x2


@dataclass(frozen=True)
class PlantState:
    """Pose in the slope frame and twist in the body frame (xb forward, yb left)."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    vbx_m_s: float = 0.0
    vby_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0


def default_plant_params(config_dir: Any = DEFAULT_CONFIG_DIR) -> Plant:
    """config/sim.yaml `plant:` of the given config folder."""
    from pathlib import Path

    path = Path(config_dir) / "sim.yaml"
    raw = read_yaml(path)
    if not isinstance(raw, dict) or "plant" not in raw:
        return build(SimConfig, raw, str(path)).plant  # reports what is wrong
    return build(Plant, raw["plant"], str(path), "plant")


class RoverPlant:
    """Four-wheel rover on a plane slope of angle `slope_rad` (y up the slope)."""

    def __init__(
        self,
        rover: RoverConfig,
        slope_rad: float,
        force_model: ForceModel,
        state: PlantState | None = None,
        step_s: float | None = None,
        params: Plant | None = None,
    ) -> None:
        self._params = params if params is not None else default_plant_params()
        self._step_s = float(step_s if step_s is not None else self._params.step_s)
        if not 0 < self._step_s <= 0.005:
            raise ValueError(f"plant step_s: must be in (0, 0.005] s (got {self._step_s:g})")
        if not math.isfinite(slope_rad) or abs(slope_rad) >= math.pi / 2:
            raise ValueError(f"plant slope_rad: must be finite and below 90 deg (got {slope_rad})")
        self._rover = rover
        self._model = force_model
        self._slope = float(slope_rad)
        g = rover.geometry
        self._m = g.mass_kg
        self._iz = g.yaw_inertia_kg_m2
        self._h = g.H_m
        self._radius = rover.wheel.radius_m
        weight = rover.weight_n
        self._w_sin = weight * math.sin(self._slope)  # gravity along -y in the plane
        self._weight = weight
        self._gravity_xy: tuple[float, float] | None = None  # field: a tilted local plane
        self._nz = weight * math.cos(self._slope)  # total normal load
        self._eps = self._params.force_low_speed_m_s
        self._tol = self._params.newton_tolerance
        self._max_it = self._params.newton_max_iterations
        self._lift_floor = _LIFT_OFF_SHARE * self._nz / 4
        # The scalar operands of the wheel-force expressions as arrays of the 12 states' length
        # (the first 4 for 4 states): the same float64 values, without numpy converting a
        # Python scalar at every call (a third of a 12-element ufunc call's cost).
        c12 = np.array([[self._eps] * 12, [1.0] * 12, [-1.0] * 12, [0.0] * 12])
        self._consts = {12: tuple(c12), 4: tuple(c12[:, :4])}  # eps, 1, -1, 0
        self._fd_rel4 = np.full(4, _FD_REL)
        self._mass_diag = np.array([self._m, self._m, self._iz])

        r = kinematics.wheel_offsets_body(g)
        self._rx, self._ry = r[:, 0].copy(), r[:, 1].copy()
        self._rxy = list(zip(self._rx.tolist(), self._ry.tolist(), strict=True))
        # The load balance's constants, as Python floats (the per-substep work is float math).
        self._lr, self._dR = g.lr_m, g.dR_m
        self._axle_base, self._track = g.lf_m + g.lr_m, g.dL_m + g.dR_m
        self._stuck_any = False
        self._g_key = b""  # the steering angles G was last built for (their bytes)

        st = state if state is not None else PlantState()
        self._q = np.array([st.vbx_m_s, st.vby_m_s, st.yaw_rate_rad_s], dtype=float)
        self._x, self._y, self._yaw = float(st.x_m), float(st.y_m), float(st.yaw_rad)
        self._t = 0.0
        self._stuck = np.zeros(4, dtype=bool)
        self._delta = np.zeros(4)
        self._rw = np.zeros(4)
        self._set_inputs(self._delta, self._rw)
        # Wheel force sum of the last substep, for the load transfer; start from static balance.
        sy, cy = math.sin(self._yaw), math.cos(self._yaw)
        self._f_sum = (self._w_sin * sy, self._w_sin * cy)
        self._loads = self._compute_loads()
        self._f_lin: tuple | None = None  # last substep's wheel forces, linearised
        self._g8_used = self._g8
        self._torque = np.zeros(4)
        self._sinkage = np.zeros(4)
        self._iterations = 0

    # ------------------------------------------------------------------ inputs
    def _set_inputs(self, delta: np.ndarray, rw: np.ndarray) -> None:
        """Steering and wheel rims' speeds are constant over one step(): precompute the map G
        from the body twist (vbx, vby, w) to each wheel's wheel-frame velocity."""
        self._delta = delta
        self._rw = np.where(self._stuck, 0.0, rw) if self._stuck_any else rw
        key = delta.tobytes()
        if key != self._g_key:  # G depends on the steering alone, which often holds still
            self._g_key = key
            self._set_g(delta)
        self._rw_changed()

    def _set_g(self, delta: np.ndarray) -> None:
        # Rows of G in Python floats, one array at the end: the same products and sums as the
        # element-wise numpy expressions, without a dozen small-array calls per substep.
        gx: list[float] = []
        gy: list[float] = []
        for c, s, (rx, ry) in zip(
            np.cos(delta).tolist(), np.sin(delta).tolist(), self._rxy, strict=True
        ):
            gx += (c, s, -c * ry + s * rx)  # vx_i = gx_i . q
            gy += (-s, c, s * ry + c * rx)  # vy_i = gy_i . q
        g8 = np.array(gx + gy).reshape(8, 3)  # (vx; vy) = g8 q
        self._g8 = g8
        self._g8t = g8.T
        self._gx, self._gy = g8[:4], g8[4:]
        # G's rows stacked for the 12-state Jacobian, (gx; gx) and (gy; gy): the same floats
        # in one array (not two row gathers and a stack)
        self._gxxyy = np.array(gx + gx + gy + gy).reshape(2, 8, 3)

    def _rw_changed(self) -> None:
        self._jac: np.ndarray | None = None  # inputs changed: the Jacobian must be rebuilt
        rw = self._rw
        self._rw3 = np.concatenate((rw, rw, rw))
        self._absrw3 = absrw3 = np.abs(self._rw3)
        self._rw_scale = np.maximum(absrw3[:4], self._consts[4][0])  # |rw|, at least eps

    def set_surface_gradient(self, dh_dx: float, dh_dy: float) -> None:
        """The field profile's undulating bed: the plane the wheels rest on rises by dh_dx
        and dh_dy [m/m] along the slope frame's x and y. Gravity in that plane (first order
        in the gradient: the normal loads are left at the nominal plane's)."""
        ts = self._slope
        w = self._weight
        self._gravity_xy = (
            -w * math.cos(ts) * dh_dx / math.sqrt(1 + dh_dx * dh_dx),
            -w * (math.sin(ts) + math.cos(ts) * dh_dy) / math.sqrt(1 + dh_dy * dh_dy),
        )

    def set_wheel_stuck(self, index: int, stuck: bool) -> None:
        """Stuck-wheel fault, wheel index 0..3 (wheel 1..4): the wheel is LOCKED in the sand.
        Its rim no longer turns whatever the motor does (rate taken as 0), so it drags: slip
        ratio -1 while the rover moves. The motor model sees the soil torque on it through
        wheel_load_torques() and `wheel_stuck` to stall its drive."""
        if not 0 <= index < 4:
            raise ValueError(f"stuck wheel index: must be 0..3 (got {index})")
        self._stuck[index] = bool(stuck)
        self._stuck_any = bool(self._stuck.any())
        self._rw = np.where(self._stuck, 0.0, self._rw)
        self._rw_changed()

    @property
    def wheel_stuck(self) -> np.ndarray:
        return self._stuck.copy()

    # ------------------------------------------------------------------ physics
    def _compute_loads(self) -> list[float]:
        """Normal loads from the moment balances about the axles and the side contact lines,
        with the wheel force sum (fx, fy) standing for gravity plus inertia at the CG height:
        front share (lr - H fx / Nz) / (lf + lr), left share (dR - H fy / Nz) / (dL + dR),
        each wheel Nz x its axle share x its side share, the factorisation of
        rover_hil.physics.loads.normal_loads (which this equals at rest, any heading)."""
        fx, fy = self._f_sum
        front = (self._lr - self._h * fx / self._nz) / self._axle_base
        left = (self._dR - self._h * fy / self._nz) / self._track
        # A share outside [0, 1] is a wheel pair lifting off (tipping): clamp, carry nothing.
        # (Each "b if b > a else a" / "b if b < a else a" below is max(a, b) / min(a, b) as
        # Python's builtins choose, NaN included, without the calls: 4 substeps per SYNC.)
        front = 0.0 if 0.0 > front else front
        front = 1.0 if 1.0 < front else front
        left = 0.0 if 0.0 > left else left
        left = 1.0 if 1.0 < left else left
        rear, right = 1.0 - front, 1.0 - left
        nz = self._nz
        loads = [nz * front * left, nz * rear * left, nz * rear * right, nz * front * right]
        floor = self._lift_floor
        # What the force model is asked about (never a near-zero load) and the factor taking
        # a lifting wheel's force smoothly to zero; stacked for the 12-state evaluation.
        asked = [floor if floor > v else v for v in loads]
        lift = [1.0 if 1.0 < r else r for r in [v / floor for v in loads]]
        both = np.array(asked * 3 + lift * 3)
        self._loads3, self._lift3 = both[:12], both[12:]
        return loads  # as floats: an array only when asked for (normal_loads_n)

    def _wheel_forces(
        self, vx: np.ndarray, vy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Soil force on each wheel in its wheel frame (fx along the heading, fy left), for
        4 wheel states, or 12 (the 4 and two finite-difference perturbations). Returns
        (fx, fy, sinkage, torque)."""
        n = vx.shape[0]
        full = n == 12
        rw = self._rw3 if full else self._rw3[:n]
        # The wheel model describes a wheel rolling forwards. A wheel whose dominant speed
        # (the denominator of eq 12) is negative is the same wheel turned by 180 deg:
        # evaluate it mirrored (both slips are invariant) and turn its forces back.
        # The slips are those of kinematics.slip_ratio / slip_angle (eps = this plant's
        # low-speed scale), fused with the mirror sign for speed; a test checks the identity.
        absrw = self._absrw3 if full else self._absrw3[:n]
        eps_, one, minus_one, zero = self._consts[n]
        absvx = np.abs(vx)
        absden = np.maximum(absrw, absvx)
        sign = np.where(np.where(absrw >= absvx, rw, vx) < zero, minus_one, one)
        s = np.minimum(np.maximum((rw - vx) / (sign * np.maximum(absden, eps_)), minus_one), one)
        beta = np.arctan(sign * vy / np.maximum(absvx, eps_))
        out = self._model(self._loads3 if full else self._loads3[:n], s, beta)
        # Below eps of travel speed the model's rolling resistance would flip with the travel
        # direction (a Coulomb step): ramp it, so that at rest with still wheels it vanishes.
        lift = self._lift3 if full else self._lift3[:n]
        ramp = sign * np.minimum(absden / eps_, one) * lift
        fx = ramp * out[0]
        fy = -sign * lift * out[1]
        return fx, fy, out[2], ramp * out[3]

    def _substep(self, dt: float) -> None:
        q_n = self._q
        q = q_n
        m, iz = self._m, self._iz
        vbx_n, vby_n, w_n = q_n.tolist()
        g8, g8t = self._g8, self._g8t
        eps, tol = self._eps, self._tol
        sy, cy = math.sin(self._yaw), math.cos(self._yaw)
        if self._gravity_xy is None:
            gx_, gy_ = -self._w_sin * sy, -self._w_sin * cy  # gravity in the body frame
        else:
            wx, wy = self._gravity_xy
            gx_, gy_ = wx * cy + wy * sy, -wx * sy + wy * cy

        for it in range(1, self._max_it + 1):  # noqa: B007 - `it` is reported
            v8 = g8 @ q
            vx, vy = v8[:4], v8[4:]
            scale = np.maximum(np.abs(vx), self._rw_scale)
            if self._jac is None or it > 1:
                # Fresh Jacobian: forces at q and at q + h along each wheel's vx and vy.
                h = self._fd_rel4 * scale
                # (vx, vx + h, vx; vy, vy, vy + h): one gather of v8 and two in-place adds
                v24 = v8.take(_STATES24)
                v24[4:8] += h
                v24[20:24] += h
                fx, fy, sink, torque = self._wheel_forces(v24[:12], v24[12:])
                # [variant, component, wheel]: both differences in one subtract and divide
                f = np.concatenate((fx, fy)).reshape(2, 3, 4).transpose(1, 0, 2)
                f0 = f[0]
                dfxy = (f[1:] - f0) / h  # d(fx, fy)/dvx and d(fx, fy)/dvy per wheel
                self._dfxy = dfxy  # d/dvx and d/dvy, (2, 4) each, C-contiguous
                # Jacobian of the generalised wheel force: sum G_i^T K_i G_i. The two terms
                # of K G (dfx gxx + dfy gyy) as one product and one two-term sum a + b (what
                # add.reduce over the two made of them, without a reduction's iterator).
                terms = dfxy.reshape(2, 8, 1) * self._gxxyy
                kg = terms[0] + terms[1]
                self._jac = g8t @ kg
                self._jac_list = self._jac.tolist()
            else:
                # Simplified Newton: the last substep's Jacobian (same inputs, converged in
                # one iterate there), forces at q only.
                fx, fy, sink, torque = self._wheel_forces(vx, vy)
                f0 = np.concatenate((fx, fy)).reshape(2, 4)
            q_w = g8t @ f0.ravel()  # generalised wheel force sum G_i^T f_i
            j = self._jac_list
            # Backward Euler residual on the body-frame (rotating) equations
            # m (dvbx/dt - w vby) = Fx, m (dvby/dt + w vbx) = Fy, Iz dw/dt = Mz, and Newton.
            vbx, vby, w = q.tolist()
            qw = q_w.tolist()
            rhs = (
                dt * (qw[0] + gx_ + m * w * vby) - m * (vbx - vbx_n),
                dt * (qw[1] + gy_ - m * w * vbx) - m * (vby - vby_n),
                dt * qw[2] - iz * (w - w_n),
            )
            dtm = dt * m
            lhs = (
                (m - dt * j[0][0], -dt * j[0][1] - dtm * w, -dt * j[0][2] - dtm * vby),
                (-dt * j[1][0] + dtm * w, m - dt * j[1][1], -dt * j[1][2] + dtm * vbx),
                (-dt * j[2][0], -dt * j[2][1], iz - dt * j[2][2]),
            )
            step = np.array(_solve3(lhs, rhs))
            dv = g8 @ step
            # Globalisation (Newton alone cycles across the knees of the force curves):
            # at most 1/_INV_DSLIP of slip ratio and 1/_INV_DBETA rad of slip angle per
            # iterate, and a stop at a lateral sign change that starts where the side force is
            # saturated (stick-slip, as in Drake's TAMSI solver); the next iterate linearises
            # there. The tests of the common case (no sign change, converged) are float
            # comparisons of 8 values, so they run on Python floats.
            dvl = dv.tolist()
            v8l = v8.tolist()
            vxl, vyl = v8l[:4], v8l[4:]
            dvyl = dvl[4:]
            cross = [
                vyi * (vyi + dvyi) < 0 and abs(vyi) > _LATERAL_LINEAR * max(abs(vxi), eps)
                for vxi, vyi, dvyi in zip(vxl, vyl, dvyl, strict=True)
            ]
            if not any(cross):
                tols = [tol * si for si in scale.tolist()]
                if all(map(_le, map(abs, dvl), tols + tols)):  # |dv_i| <= tol scale_i, all
                    q = q + step
                    break  # converged (the common case: one iterate)
                vxa = np.maximum(np.abs(vx), eps)
                w8 = np.concatenate((_INV_DSLIP / scale, _INV_DBETA * vxa / (vxa * vxa + vy * vy)))
                ratio = float((np.abs(dv) * w8).max())
                alpha = 1.0 / ratio if ratio > 1.0 else 1.0
            else:
                alpha = min(
                    1.0,
                    min(abs(vyi) / abs(d) for vyi, d, c in zip(vyl, dvyl, cross, strict=True) if c),
                )
            step = alpha * step
            q = q + step
        self._iterations = it
        # Wheel forces at the accepted twist, linearised about the last iterate (lazily).
        self._f_lin = (f0, self._dfxy, step)
        self._g8_used = g8
        q_eff = q_w + self._jac @ step
        if it > 1:
            self._jac = None  # a hard substep: start the next one with a fresh Jacobian
        self._torque, self._sinkage = torque[:4], sink[:4]
        self._q = q
        # Pose: semi-implicit Euler with the new twist, rotated at the mid-step heading.
        vbx, vby, w = q.tolist()
        yaw_mid = self._yaw + 0.5 * dt * w
        c, s = math.cos(yaw_mid), math.sin(yaw_mid)
        self._x += dt * (c * vbx - s * vby)
        self._y += dt * (s * vbx + c * vby)
        self._yaw += dt * w
        self._t += dt
        # Load transfer for the next substep from the wheel forces that acted in this one.
        self._f_sum = tuple(q_eff.tolist()[:2])
        self._loads = self._compute_loads()

    def step(self, dt: float, steering_rad: np.ndarray, wheel_rate_rad_s: np.ndarray) -> None:
        """Advance by dt [s] in equal substeps of at most step_s, with the motors' actual
        steering angles [rad] and wheel rates [rad/s] (index 0..3 = wheel 1..4) held."""
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f"plant step dt: must be finite and >= 0 (got {dt})")
        delta = np.asarray(steering_rad, dtype=float)
        rate = np.asarray(wheel_rate_rad_s, dtype=float)
        if (
            delta.shape != (4,)
            or rate.shape != (4,)
            or not all(map(math.isfinite, delta.tolist() + rate.tolist()))
        ):  # one test of both in the common case; the message names the culprit
            for name, arr in (("steering_rad", delta), ("wheel_rate_rad_s", rate)):
                if arr.shape != (4,) or not all(map(math.isfinite, arr.tolist())):
                    raise ValueError(f"plant step {name}: must be 4 finite values (got {arr!r})")
        self._set_inputs(delta.copy(), self._radius * rate)
        if dt == 0:
            return
        n = max(1, math.ceil(dt / self._step_s - 1e-9))
        h = dt / n
        for _ in range(n):
            self._substep(h)

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> PlantState:
        vbx, vby, w = self._q.tolist()
        return PlantState(self._x, self._y, self._yaw, vbx, vby, w)

    @property
    def time_s(self) -> float:
        return self._t

    @property
    def slope_rad(self) -> float:
        return self._slope

    @property
    def yaw_rate_rad_s(self) -> float:
        """Rotation rate about the slope normal (= the body z axis): what the gyro measures."""
        return float(self._q[2])

    @property
    def newton_iterations(self) -> int:
        """Newton iterations of the last substep (diagnostics, benchmarks)."""
        return self._iterations

    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) in the slope frame [m, m, rad]."""
        return self._x, self._y, self._yaw

    def body_velocity_world(self) -> np.ndarray:
        """CG velocity (vx, vy) in the slope frame [m/s]."""
        return kinematics.rotation(self._yaw) @ self._q[:2]

    def wheel_velocities(self) -> tuple[np.ndarray, np.ndarray]:
        """Each wheel centre's velocity in its own steered frame (vx, vy) [m/s]."""
        return self._gx @ self._q, self._gy @ self._q

    def wheel_slips(self) -> tuple[np.ndarray, np.ndarray]:
        """True slip ratios and slip angles [rad] of eqs 12-14 with the project's regularisation
        (kinematics.LOW_SPEED_M_S): the ground truth an estimator is judged against."""
        vx, vy = self.wheel_velocities()
        return kinematics.slip_ratio(self._rw, vx), kinematics.slip_angle(vx, vy)

    def normal_loads_n(self) -> np.ndarray:
        """Normal load on each wheel [N] (used in the last substep's forces)."""
        return np.array(self._loads)

    def wheel_forces_wheel_frame(self) -> np.ndarray:
        """(4, 2) soil force on each wheel in its steered frame [N]: along the heading, left."""
        if self._f_lin is None:
            return np.zeros((4, 2))
        f0, (dfx, dfy), step = self._f_lin
        step8 = self._g8_used @ step
        return (f0 + dfx * step8[:4] + dfy * step8[4:]).T.copy()

    def wheel_forces_body(self) -> np.ndarray:
        """(4, 2) soil force on each wheel in the body frame (xb forward, yb left) [N]."""
        c, s = np.cos(self._delta), np.sin(self._delta)
        f = self.wheel_forces_wheel_frame()
        fx, fy = f[:, 0], f[:, 1]
        return np.column_stack([c * fx - s * fy, s * fx + c * fy])

    def wheel_load_torques(self) -> np.ndarray:
        """Soil torque on each wheel about its axle [N m], positive when it opposes forward
        rotation: the torque the drive must deliver to hold the wheel's rate."""
        return self._torque.copy()

    def wheel_sinkages_m(self) -> np.ndarray:
        return self._sinkage.copy()

    def roll_pitch(self) -> tuple[float, float]:
        """(roll, pitch) [rad] the inclinometers see at this heading on this slope."""
        return kinematics.roll_pitch_on_slope(self._slope, self._yaw)
