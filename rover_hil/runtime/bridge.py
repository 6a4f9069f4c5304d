"""The bridge: wires the drivers to the pure core in a strict read -> update -> write cycle.

Sensor loop (50 Hz): SYNC -> drive feedback -> gyro, inclinometers, VO -> estimator ->
supervisor. Control loop (5 Hz): path errors -> controller -> targets to the drives.
Data flows one way; telemetry taps each stage; the supervisor's stop ends the run with a
safe stop of every drive. The drivers come as a RoverIO (rover_hil/runtime/rover_io.py);
the bridge never asks what is at its far end.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from rover_hil.config import Config
from rover_hil.control.controllers import Controller, WheelCommand
from rover_hil.control.paths import ReferencePath
from rover_hil.estimation.estimator import Estimate, Estimator, SensorFrame
from rover_hil.estimation.visual_odometry import compose_increments
from rover_hil.jsonable import jsonable
from rover_hil.physics.kinematics import wrap_angle
from rover_hil.runtime.loops import LockstepScheduler, Loop, RealtimeScheduler, StopRun
from rover_hil.runtime.rover_io import RoverIO
from rover_hil.runtime.supervisor import Stop, Supervisor
from rover_hil.runtime.vo_worker import VOWorker
from rover_hil.telemetry import topics as tp
from rover_hil.telemetry.sensor_frames import frame_payload

log = logging.getLogger(__name__)


class Recorder(Protocol):
    """What the bridge logs through (RunRecorder). A recorder may also offer
    start_clock(origin_ns, kind): the bridge calls it when the loops start; and
    log_later(fn, *args): the per-cycle taps then go through it (else they run at once)."""

    def log(self, topic: str | tp.Topic, t_s: float, payload: Any) -> None: ...
    def log_pose(self, topic: str, t_s: float, x: float, y: float, yaw: float) -> None: ...
    def log_image(self, topic: str, t_s: float, image: np.ndarray) -> None: ...

    @property
    def error(self) -> str | None: ...


@dataclass
class RunResult:
    exit_reason: str
    stop: Stop | None
    duration_s: float
    last_estimate: Estimate | None = None  # the latest (the estimates themselves are logged)
    errors: list[tuple[float, float, float]] = field(default_factory=list)  # t, le, theta_e
    truth_errors: list[tuple[float, float, float]] = field(default_factory=list)
    final_truth: dict | None = None
    # The truth as the far end's motion-capture model measured it (truth()["mocap"]), one
    # entry per new sample: what the paper's ground truth would have scored.
    mocap_errors: list[tuple[float, float, float]] = field(default_factory=list)
    mocap: dict | None = None  # the last sample (its accuracy and rate)
    loops: dict = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
    vo_stats: dict = field(default_factory=dict)
    ended_by: str = ""  # why the loops ended, before the safe stop (path_end, a stop reason)
    safe_stop_error: str | None = None
    control_steps: int = 0  # control steps that sent a command
    clamp_steps: dict[str, int] = field(default_factory=dict)  # limit -> steps it clamped in
    clamp_wheel_steps: dict[str, list[int]] = field(default_factory=dict)  # per wheel
    plan_unreachable_steps: int = 0  # feed-forward steps whose plan was unreachable
    plan_messages: tuple[str, ...] = ()  # the planner's reasons (last unreachable plan)
    clock_start_ns: int | None = None  # wall clock at run time 0 [epoch ns]
    clock_samples: list[tuple[float, int]] = field(default_factory=list)  # (t_s, wall ns), 1 Hz
    clock_end: tuple[float, int] | None = None  # the last sensor cycle's (t_s, wall ns)


def _call_now(fn: Callable[..., Any], *args: Any) -> None:
    fn(*args)


class Bridge:
    """The loops of one run: from the first SYNC to the safe stop, nothing before or after.

    It is handed open wires (a RoverIO whose drives are up), a controller and a recorder by
    the DriveSession, runs the sensor and control steps on the scheduler until the path's
    end, the duration or a supervisor stop, safe-stops the drives and returns a RunResult;
    opening and closing the wires, the run directory and the summary are the session's."""

    def __init__(
        self,
        cfg: Config,
        path: ReferencePath,
        controller: Controller,
        io: RoverIO,
        recorder: Recorder | None,
        *,
        duration_s: float | None,
        mode: str = "",
        progress: Callable[[dict], None] | None = None,
    ) -> None:
        if io.gyro is None or io.inclinometer is None:
            raise ValueError("Bridge: the RoverIO was opened without its serial sensors")
        self.cfg = cfg
        self.path = path
        self.controller = controller
        self.io = io
        self.rec = recorder
        self.lockstep = io.lockstep
        self.duration_s = duration_s
        self.truth = io.truth  # telemetry and scoring only: never the estimator's input
        self.mode = mode
        self.progress = progress
        loops = cfg.control.loops
        self.sensor_period = 1.0 / loops.sensor_hz
        self.control_period = 1.0 / loops.control_hz
        self.estimator = Estimator(cfg.rover, params=cfg.control.estimator)
        self.supervisor = Supervisor(
            cfg.control.safety, self.sensor_period, 1.0 / cfg.sensors.camera.fps
        )
        on_frame = None
        if recorder is not None:
            rec = recorder

            def on_frame(frame: Any) -> None:  # the recorder keeps 1 in camera_every_n
                rec.log_image(tp.CAMERA.name, frame.timestamp_s, frame.image)

        cam = cfg.sensors.camera
        self.vo = (
            VOWorker(
                io.camera,
                cam.mm_per_px,
                on_frame,
                shape=(cam.height_px, cam.width_px),
                params=cfg.sensors.vo,
                lockstep=self.lockstep,
            )
            if io.camera
            else None
        )
        self.est: Estimate | None = None
        self.result = RunResult("running", None, 0.0)
        self._gyro_count = 0
        self._incl_count = 0
        self._last_cmd: WheelCommand | None = None
        self._last_cmd_rates: list[float] = []  # its wheel rates as floats (supervisor.tracking)
        self._feedback_timeout_s = cfg.control.safety.feedback_timeout_s
        # The per-cycle taps build and encode their payloads in the recorder's writer thread
        # where it can (RunRecorder.log_later), else here.
        self._later: Callable[..., None] = getattr(recorder, "log_later", None) or _call_now
        self._sensor_loop: Loop | None = None
        self._control_loop: Loop | None = None
        self._t = 0.0
        self._last_k: int | None = None
        self._compute: concurrent.futures.ThreadPoolExecutor | None = None
        self._clock_every = max(1, round(1.0 / self.sensor_period))  # one sample per second

    # ----------------------------------------------------------------- the two loops
    async def _sensor_step(self, k: int, t: float) -> None:
        wall_ns = time.time_ns()  # before the SYNC: the cycle's frames in can.log come later
        self._t = t
        self._last_k, k_prev = k, self._last_k
        self.result.clock_end = (t, wall_ns)
        if k % self._clock_every == 0:
            self.result.clock_samples.append((t, wall_ns))
        if self.rec is not None:
            self.rec.log(tp.CLOCK, t, tp.ClockTick(wall_ns))
        sup = self.supervisor
        motors = self.io.motors
        motors.sync()
        if self.lockstep:
            fb, gyro_s, incl_s = await self._lockstep_inputs()
        else:
            fb = await motors.wait_feedback(self._feedback_timeout_s)
            gyro_s, incl_s = self._serial_samples()
        vo_items: list = []
        if self.vo is not None:
            if gyro_s is not None:
                self.vo.feed_gyro(gyro_s.yaw_rate_rad_s)
            if self.lockstep:
                # Deterministic only if every frame is processed before the cycle goes on.
                self.vo.process_delivered()
            vo_items = self.vo.take()
        for kind, node, detail in self._drain_motor_events():
            sup.motor_event(t, kind, node, detail)
        # A node that missed this SYNC: its values are its last ones (marked, not believed).
        sup.feedback_missing(t, fb.stale_nodes)
        # Without a camera there is no VO to lose: the supervisor watches it only with one.
        vo_new = any(e.ok for _, _, e in vo_items) if self.vo is not None else True
        sup.sensors(t, gyro_s is not None, incl_s is not None, vo_new)
        frame = SensorFrame(
            # Skipped cycles (real-time overruns) are time the estimator must still cover.
            dt_s=self.sensor_period * (k - k_prev if k_prev is not None else 1),
            steering_rad=np.asarray(fb.steering_rad, dtype=float),
            wheel_rate_rad_s=np.asarray(fb.wheel_rate_rad_s, dtype=float),
            gyro_yaw_rate_rad_s=None if gyro_s is None else gyro_s.yaw_rate_rad_s,
            roll_rad=None if incl_s is None else incl_s.roll_rad,
            pitch_rad=None if incl_s is None else incl_s.pitch_rad,
            vo=compose_increments(vo_items),
            feedback_fresh=None if all(fb.wheel_fresh) else tuple(fb.wheel_fresh),
        )
        est = self.estimator.update(frame)
        self.est = est
        if self.rec is not None:
            # The estimator's exact input, so that `rover-hil replay` can run it again.
            self._later(self._log_estimator_input, t, frame)
        pp = self.path.closest(est.x_m, est.y_m)
        theta_e = wrap_angle(est.yaw_rad - pp.tangent_rad)
        self.result.errors.append((t, pp.lateral_error_m, theta_e))
        self.result.last_estimate = est
        sup.estimate(t, pp.lateral_error_m, list(est.wheel_slip_ratio))
        # one list of the measured rates for the supervisor and /wheels/feedback (the
        # payload is encoded in log(), and tracking only reads it)
        rates = tp.floats(fb.wheel_rate_rad_s)
        if self._last_cmd is not None:
            sup.tracking(t, self._last_cmd_rates, rates)
        if self.rec is not None:
            sup.recorder_error(self.rec.error)
            self._later(
                self._record_sensor, t, fb, rates, est, pp, theta_e, gyro_s, incl_s, vo_items
            )
        if self.truth is not None:
            self._record_truth(t)
        if self._control_loop is not None:
            sup.control_overruns(self._control_loop.stats.take_peak())
        if sup.stop is not None:
            self.result.ended_by = sup.stop.reason
            raise StopRun
        if self.duration_s is not None and t >= self.duration_s:
            self.result.exit_reason = "duration"
            raise StopRun
        if pp.at_end:
            self.result.exit_reason = "path_end"
            raise StopRun

    async def _control_step(self, k: int, t: float) -> None:
        est = self.est  # this step's estimate: a sensor step may replace self.est meanwhile
        if est is None:
            return
        if self._compute is None:
            cmd = self.controller.update(est, self.path, self.control_period)
        else:
            # In real time the controller runs off the event loop: a feed-forward re-plan
            # takes tens of ms (docs/architecture.md), which inline would stall the 50 Hz loop.
            # The controller only reads the estimate it is given (immutable) and the path.
            cmd = await asyncio.get_running_loop().run_in_executor(
                self._compute, self.controller.update, est, self.path, self.control_period
            )
        clamps = cmd.info.get("clamps", [])
        self._count_outcome(cmd.info, clamps)
        self.io.motors.set_targets(cmd.steering_rad, cmd.wheel_rate_rad_s)
        self._last_cmd = cmd
        self._last_cmd_rates = tp.floats(cmd.wheel_rate_rad_s)  # read, never changed
        if self.rec is not None:
            self.rec.log(
                tp.WHEEL_TARGETS,
                t,
                tp.WheelTargets(tp.floats(cmd.steering_rad), self._last_cmd_rates),
            )
            # estimate_t_s: which estimate this command came from (in real time the control
            # step may run before or after the sensor step of the same deadline); replay uses it.
            internals = {k: v for k, v in cmd.info.items() if k not in ("mode", "clamps")}
            self.rec.log(
                tp.CONTROLLER,
                t,
                tp.ControllerStep(
                    mode=self.mode,
                    estimate_t_s=est.t_s,
                    clamps=[tp.Clamp(**jsonable(c)) for c in clamps],
                    internals=jsonable(internals),
                ),
            )
        if self.progress is not None and self.result.errors:
            _, le, th = self.result.errors[-1]
            self.progress(
                {
                    "t_s": t,
                    "s_m": self.path.closest(est.x_m, est.y_m).s_m,
                    "le_m": le,
                    "theta_e_deg": math.degrees(th),
                    "slip": tp.floats(est.wheel_slip_ratio),
                }
            )

    def _count_outcome(self, info: dict, clamps: list[dict]) -> None:
        """Saturation per limit (controllers report every clamp in info["clamps"]) and
        feed-forward plans that could not be made, for the summary."""
        r = self.result
        r.control_steps += 1
        if clamps:
            self.supervisor.clamped(len(clamps))
            for limit in {str(c["limit"]) for c in clamps}:
                r.clamp_steps[limit] = r.clamp_steps.get(limit, 0) + 1
            for c in clamps:
                per_wheel = r.clamp_wheel_steps.setdefault(str(c["limit"]), [0, 0, 0, 0])
                per_wheel[int(c["wheel"]) - 1] += 1
        plan = info.get("feedforward")
        if isinstance(plan, dict) and plan.get("reachable") is False:
            r.plan_unreachable_steps += 1
            r.plan_messages = tuple(plan.get("messages") or ())

    def _serial_samples(self) -> tuple[Any, Any]:
        """The newest gyro and inclinometer samples of this cycle, None if nothing new."""
        gyro, incl = self.io.gyro, self.io.inclinometer
        gyro_s = gyro.latest() if gyro.count > self._gyro_count else None
        self._gyro_count = gyro.count
        incl_s = incl.latest() if incl.count > self._incl_count else None
        self._incl_count = incl.count
        return gyro_s, incl_s

    async def _lockstep_inputs(self) -> tuple[Any, Any, Any]:
        """Lockstep: the cycle's drive feedback and serial samples, waited for by event. The
        far end marks each SYNC it has answered with the frames and serial bytes it had
        written by then (CycleMark); the cycle waits for that mark and then for exactly those
        frames and bytes, so what it reads never depends on how busy the host is. A wait
        that lockstep_stall_limit_s does not end stops the run (lockstep_stall)."""
        limit = self.cfg.control.safety.lockstep_stall_limit_s
        marks = self.io.cycle_marks
        if marks is None:
            raise RuntimeError("Bridge: a lockstep RoverIO without cycle_marks")
        n = self.io.motors.sync_count
        mark = await marks.wait(n, limit)
        if mark is None:
            self._lockstep_stall(f"the far end did not answer SYNC {n}")
        fb = await self.io.motors.wait_received(mark.frames, limit)
        if fb is None:
            self._lockstep_stall(f"the frames answering SYNC {n} did not arrive")
        for sensor, name in ((self.io.gyro, "gyro"), (self.io.inclinometer, "inclinometer")):
            if not await sensor.wait_bytes(mark.serial_bytes.get(name, 0), limit):
                self._lockstep_stall(f"the {name} bytes of SYNC {n} did not arrive")
        gyro_s, incl_s = self._serial_samples()
        return fb, gyro_s, incl_s

    def _lockstep_stall(self, why: str) -> None:
        limit = self.cfg.control.safety.lockstep_stall_limit_s
        self.supervisor.lockstep_stall(f"{why} within lockstep_stall_limit_s {limit:g} s")
        self.result.ended_by = "lockstep_stall"
        raise StopRun

    def _drain_motor_events(self) -> list[tuple[str, int | None, str]]:
        events = []
        for ev in self.io.motors.drain_events():
            events.append((ev.kind, ev.node_id, ev.detail))
            if self.rec is not None:
                self.rec.log(tp.EVENTS, self._t, tp.SupervisorEvent(ev.kind, ev.node_id, ev.detail))
        return events

    # ----------------------------------------------------------------- telemetry taps
    # One rec.log(topic, t, payload) per topic, each payload built field by field: alike by
    # shape (the `duplicates` report pairs them), each a different topic of topics.py.
    def _record_sensor(self, t, fb, rates, est, pp, theta_e, gyro_s, incl_s, vo_items) -> None:
        rec = self.rec
        rec.log_pose(tp.POSE.name, t, est.x_m, est.y_m, est.yaw_rad)
        rec.log_transform(tp.TF.name, t, est.x_m, est.y_m, est.yaw_rad)
        rec.log(
            tp.WHEEL_FEEDBACK,
            t,
            tp.WheelFeedback(
                steering_rad=tp.floats(fb.steering_rad),
                wheel_rate_rad_s=rates,
                torque_nm=tp.floats(fb.torque_nm),
                statusword={str(k): v for k, v in fb.statusword.items()},
                fresh={str(k): bool(v) for k, v in fb.fresh.items()},
            ),
        )
        rec.log(
            tp.SLIPS,
            t,
            tp.Slips(
                tp.floats(est.wheel_slip_ratio),
                tp.floats(est.wheel_slip_angle),
                float(est.beta0_rad),
            ),
        )
        rec.log(tp.PATH_ERRORS, t, tp.PathErrors(pp.lateral_error_m, theta_e, pp.s_m))
        rec.log(
            tp.ATTITUDE,
            t,
            tp.Attitude(
                roll_deg=math.degrees(est.roll_rad),
                pitch_deg=math.degrees(est.pitch_rad),
                yaw_deg=math.degrees(est.yaw_rad),
                slope_deg=math.degrees(est.slope_rad),
            ),
        )
        if gyro_s is not None:
            rec.log(tp.GYRO, t, tp.GyroSample(gyro_s.yaw_rate_rad_s))
        if incl_s is not None:
            rec.log(tp.INCLINOMETER, t, tp.InclinometerSample(incl_s.roll_rad, incl_s.pitch_rad))
        for ts, _span, e in vo_items:
            rec.log(
                tp.VO,
                t,
                tp.VOResult(ts, e.dx_m, e.dy_m, e.dyaw_rad, e.confidence, bool(e.ok), e.reason),
            )

    def _log_estimator_input(self, t: float, frame: SensorFrame) -> None:
        self.rec.log(tp.ESTIMATOR_INPUT, t, frame_payload(frame))

    def _record_truth(self, t: float) -> None:
        truth = self.truth()  # a new dict of new lists every call (SimRig.truth)
        pp = self.path.closest(truth["x_m"], truth["y_m"])
        th = wrap_angle(truth["yaw_rad"] - pp.tangent_rad)
        self.result.truth_errors.append((t, pp.lateral_error_m, th))
        self.result.final_truth = truth
        mc = truth.get("mocap")
        new_mc = None
        if mc is not None and (self.result.mocap is None or mc["seq"] != self.result.mocap["seq"]):
            mp = self.path.closest(mc["x_m"], mc["y_m"])
            self.result.mocap_errors.append(
                (t, mp.lateral_error_m, wrap_angle(mc["yaw_rad"] - mp.tangent_rad))
            )
            self.result.mocap = new_mc = mc
        if self.rec is not None:
            self._later(self._log_truth, t, truth, pp, th, new_mc)

    def _log_truth(self, t: float, truth: dict, pp: Any, th: float, mc: dict | None) -> None:
        """The truth's taps: the new motion-capture sample if any, then the ground truth."""
        rec = self.rec
        if mc is not None:
            rec.log_pose(tp.MOCAP_POSE.name, t, mc["x_m"], mc["y_m"], mc["yaw_rad"])
        rec.log_pose(tp.GROUND_TRUTH_POSE.name, t, truth["x_m"], truth["y_m"], truth["yaw_rad"])
        rec.log(
            tp.GROUND_TRUTH,
            t,
            tp.GroundTruth(
                slip_ratio=tp.floats(truth.get("slip_ratio", [])),
                slip_angle_rad=tp.floats(truth.get("slip_angle_rad", [])),
                lateral_error_m=pp.lateral_error_m,
                heading_error_rad=th,
            ),
        )

    # ----------------------------------------------------------------- the run
    async def run(self) -> RunResult:
        self._sensor_loop = Loop("sensor", self.sensor_period, self._sensor_step)
        self._control_loop = Loop("control", self.control_period, self._control_step)
        loops = [self._sensor_loop, self._control_loop]
        sched = LockstepScheduler(loops) if self.lockstep else RealtimeScheduler(loops)
        if not self.lockstep:  # in lockstep inline: one thread hand-off fewer per cycle
            self._compute = concurrent.futures.ThreadPoolExecutor(1, "control-compute")
        if self.vo is not None:
            self.vo.start()
        # Run time 0 is now, on the wall clock: the log times of the telemetry are this plus
        # run time (real or simulated); held messages (bring-up events, the path) go out.
        # The wall stamp and the real-time loops' monotonic origin are read together: the
        # recorder's start-up below takes a millisecond or more, which would otherwise sit
        # between them and shift every log time from its cycle's deadline.
        self.result.clock_start_ns = time.time_ns()
        t0 = time.monotonic()
        start_clock = getattr(self.rec, "start_clock", None)
        if start_clock is not None:
            start_clock(self.result.clock_start_ns, "simulated" if self.lockstep else "wall")
        try:
            if isinstance(sched, RealtimeScheduler):
                await sched.run(t0=t0)
            else:
                await sched.run()
        finally:
            if self._compute is not None:
                # Not waited for: the safe stop below must not queue behind a re-plan. A step
                # cancelled mid-update leaves its result unused, so no target goes out.
                self._compute.shutdown(wait=False, cancel_futures=True)
            if self.vo is not None:
                await self.vo.stop()
            try:
                await self.io.motors.safe_stop()
                self.supervisor.events.append(
                    {"t_s": self._t, "kind": "safe_stop", "node_id": None, "detail": "done"}
                )
            except Exception as e:  # a stop must not mask why the run ended
                log.error("safe stop failed: %s", e)
                self.result.safe_stop_error = str(e) or type(e).__name__
                self.supervisor.events.append(
                    {"t_s": self._t, "kind": "safe_stop_failed", "node_id": None, "detail": str(e)}
                )
        self._outcome()
        self.result.duration_s = self._t
        if self.rec is not None:  # how the run ended, beside the drive events already logged
            r = self.result
            detail = f"{r.exit_reason}: {r.stop.detail}" if r.stop else r.exit_reason
            ended = tp.SupervisorEvent("exit", None, detail)
            self.rec.log(tp.EVENTS, self._t, ended)
        self.result.loops = {
            "sensor": self._sensor_loop.stats.summary(),
            "control": self._control_loop.stats.summary(),
        }
        self.result.events = self.supervisor.events
        if self.vo is not None:
            ex = np.asarray(self.vo.exec_ms) if self.vo.exec_ms else np.zeros(1)
            self.result.vo_stats = {
                "frames": len(self.vo.exec_ms),
                "rejected": self.vo.rejected,
                "bad_frames": self.vo.bad_frames,
                "bad_frame_reasons": dict(self.vo.bad_frame_reasons),
                "exec_ms_p50": round(float(np.percentile(ex, 50)), 3),
                "exec_ms_p99": round(float(np.percentile(ex, 99)), 3),
            }
        if self.rec is not None:
            # Per-cycle samples are written after the run, not from inside the loops.
            for name, lp in (("sensor", self._sensor_loop), ("control", self._control_loop)):
                st = lp.stats
                for t, late, ex in zip(st.times_s, st.lateness_ms, st.exec_ms, strict=True):
                    self.rec.log(tp.LOOP_TIMING, t, tp.LoopTiming(name, late, ex, st.overruns))
                self.rec.log(tp.LOOP_SUMMARY, self._t, tp.LoopSummary(loop=name, **st.summary()))
        return self.result

    def _outcome(self) -> None:
        """The run's exit reason: the supervisor's stop, else the end the loops reached; a
        plan that could not be made names itself; a failed safe stop overrides them all
        (the motors may still run: the one thing a user must not miss)."""
        r = self.result
        stop = self.supervisor.stop
        if stop is not None:
            r.exit_reason, r.stop = stop.reason, stop
        r.ended_by = r.exit_reason
        if r.exit_reason in ("path_end", "duration") and r.plan_unreachable_steps:
            why = r.plan_messages[0] if r.plan_messages else "no plan"
            r.exit_reason = "plan_unreachable"
            r.stop = Stop(
                "plan_unreachable",
                f"in {r.plan_unreachable_steps} of {r.control_steps} control steps: {why} "
                f"(the run reached {r.ended_by})",
            )
        if r.safe_stop_error is not None:
            before = f"{r.exit_reason}" + (f": {r.stop.detail}" if r.stop else "")
            r.exit_reason = "safe_stop_failed"
            r.stop = Stop("safe_stop_failed", f"{r.safe_stop_error} (the run had ended: {before})")
