"""The safety supervisor: decides, every sensor cycle, whether the bridge can still vouch for
control. Its conditions, thresholds and actions are the table of docs/safety.md; a stop
decision makes the runtime quick-stop every drive, zero the targets and disable them.

It only observes (events, freshness, errors, timing) and answers; it never touches a driver.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rover_hil.sections import Safety

# Motor event kinds (drivers.motors.MotorEvent.kind) that end a run at once.
FATAL_MOTOR_EVENTS = {"heartbeat_lost", "emcy", "fault", "bus_error", "bus_off", "boot_up"}


@dataclass(frozen=True)
class Stop:
    reason: str  # short machine-readable cause, e.g. "heartbeat_lost"
    detail: str  # one line for the user


@dataclass
class SensorHealth:
    """How long a sensor has gone without a new sample, in run seconds."""

    name: str
    period_s: float
    stale_after_periods: int
    max_dropout_s: float
    last_sample_t: float | None = None
    stale_since: float | None = None

    def observe(self, t_s: float, got_new: bool) -> None:
        if got_new:
            self.last_sample_t = t_s
            self.stale_since = None
            return
        ref = self.last_sample_t if self.last_sample_t is not None else 0.0
        if self.stale_since is None and t_s - ref > self.stale_after_periods * self.period_s:
            self.stale_since = t_s

    @property
    def stale(self) -> bool:
        return self.stale_since is not None

    def dropout_exceeded(self, t_s: float) -> bool:
        return self.stale_since is not None and t_s - self.stale_since > self.max_dropout_s


@dataclass
class Supervisor:
    safety: Safety
    sensor_period_s: float
    camera_period_s: float
    stop: Stop | None = None
    events: list[dict] = field(default_factory=list)
    clamps: int = 0
    _slip_since: float | None = None
    _stall_acc: list = field(default_factory=lambda: [0.0] * 4)
    _stall_t: float | None = None
    feedback_missing_cycles: int = 0
    _missing: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        s = self.safety
        self.gyro = SensorHealth(
            "gyro", self.sensor_period_s, s.sensor_stale_samples, s.gyro_max_dropout_s
        )
        self.inclinometer = SensorHealth(
            "inclinometer",
            self.sensor_period_s,
            s.sensor_stale_samples,
            s.inclinometer_max_dropout_s,
        )
        self.vo = SensorHealth("vo", self.camera_period_s, s.vo_stale_frames, s.vo_max_dropout_s)

    # ------------------------------------------------------------------ observations
    def _trip(self, reason: str, detail: str) -> None:
        if self.stop is None:
            self.stop = Stop(reason, detail)

    def motor_event(self, t_s: float, kind: str, node_id: int | None, detail: str) -> None:
        self.events.append({"t_s": t_s, "kind": kind, "node_id": node_id, "detail": detail})
        if kind in FATAL_MOTOR_EVENTS:
            who = f"node {node_id}" if node_id is not None else "bus"
            self._trip(kind, f"{who}: {detail}" if detail else who)

    def sensors(self, t_s: float, gyro_new: bool, incl_new: bool, vo_new: bool) -> None:
        for health, new in (
            (self.gyro, gyro_new),
            (self.inclinometer, incl_new),
            (self.vo, vo_new),
        ):
            was = health.stale
            health.observe(t_s, new)
            if health.stale and not was:
                self.events.append(
                    {
                        "t_s": t_s,
                        "kind": f"{health.name}_stale",
                        "node_id": None,
                        "detail": "degraded",
                    }
                )
            elif was and not health.stale:
                self.events.append(
                    {"t_s": t_s, "kind": f"{health.name}_recovered", "node_id": None, "detail": ""}
                )
            if health.dropout_exceeded(t_s):
                self._trip(
                    f"{health.name}_lost",
                    f"{health.name} silent for more than {health.max_dropout_s:g} s",
                )

    def control_overruns(self, consecutive: int) -> None:
        if consecutive > self.safety.max_consecutive_overruns:
            self._trip(
                "control_overrun",
                f"control loop missed {consecutive} deadlines in a row "
                f"(limit {self.safety.max_consecutive_overruns})",
            )

    def feedback_missing(self, t_s: float, nodes: list[int]) -> None:
        """The nodes that did not answer this cycle's SYNC (their values are the last they
        sent, marked not fresh for the estimator and telemetry). Not a stop by itself: a
        node that stays silent loses its heartbeat, and that row stops the run. Logged when
        the set of silent nodes changes; cycles with a silent node are counted."""
        missing = tuple(nodes)
        if missing:
            self.feedback_missing_cycles += 1
        if missing == self._missing:
            return
        if missing:
            self.events.append(
                {
                    "t_s": t_s,
                    "kind": "feedback_missing",
                    "node_id": missing[0] if len(missing) == 1 else None,
                    "detail": f"no answer to the SYNC from node(s) {list(missing)}",
                }
            )
        else:
            self.events.append(
                {"t_s": t_s, "kind": "feedback_recovered", "node_id": None, "detail": ""}
            )
        self._missing = missing

    def estimate(self, t_s: float, lateral_error_m: float, slip_ratios: list[float]) -> None:
        if abs(lateral_error_m) > self.safety.max_lateral_error_m:
            self._trip(
                "diverged",
                f"estimated distance from the path {lateral_error_m:+.3f} m beyond "
                f"{self.safety.max_lateral_error_m:g} m",
            )
        if min(abs(s) for s in slip_ratios) > self.safety.max_slip_ratio:
            if self._slip_since is None:
                self._slip_since = t_s
            elif t_s - self._slip_since > self.safety.max_slip_time_s:
                self._trip(
                    "stuck",
                    f"every wheel above slip ratio {self.safety.max_slip_ratio:g} for "
                    f"{self.safety.max_slip_time_s:g} s",
                )
        else:
            self._slip_since = None

    def tracking(self, t_s: float, target_rad_s: list[float], actual_rad_s: list[float]) -> None:
        """A drive that does not follow its wheel-rate target (stuck wheel, torque limit,
        a drive that left OPERATION ENABLED) for stall_time_s stops the run. Time counts
        while the wheel misses a real target; it is forgotten only when the wheel follows
        one again (a near-zero target neither counts nor clears)."""
        s = self.safety
        dt = t_s - self._stall_t if self._stall_t is not None else 0.0
        self._stall_t = t_s
        for i, (w_t, w_a) in enumerate(zip(target_rad_s, actual_rad_s, strict=True)):
            err = abs(w_t - w_a)
            if err > s.stall_rate_error_rad_s and err > 0.5 * abs(w_t):
                self._stall_acc[i] += dt
                if self._stall_acc[i] > s.stall_time_s:
                    self._trip(
                        "drive_stall",
                        f"wheel {i + 1}: rate {w_a:+.3f} rad/s, target {w_t:+.3f} rad/s: not "
                        f"following for more than {s.stall_time_s:g} s",
                    )
            elif abs(w_t) >= s.stall_rate_error_rad_s:
                self._stall_acc[i] = 0.0

    def clamped(self, n: int) -> None:
        self.clamps += n

    def recorder_error(self, error: str | None) -> None:
        if error:
            self._trip("telemetry", f"telemetry cannot be written: {error}")

    def signal(self, name: str) -> None:
        self._trip("signal", f"{name} received")

    def lockstep_stall(self, detail: str) -> None:
        """Lockstep: a cycle's inputs did not come (the far end or a worker stopped)."""
        self._trip("lockstep_stall", detail)
