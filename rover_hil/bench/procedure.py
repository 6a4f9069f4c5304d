"""The motor bench procedure (`rover-hil bench`), against `firmware-sim` on vcan, real drives,
or (`--bus sim`) the built-in simulator started in this process.

Enumerate the nodes and read their identity (MotorController.start), then one motor at a
time: enable, the motion tests (drive motors: a velocity step and a ramp; steering motors:
position steps), disable; then the heartbeat-loss reaction of every selected motor at once
(the master's heartbeat is one for the whole bus) and the recovery. SYNC goes out at
control.loops.sensor_hz on the wall clock, on the deadlines of the bridge's real-time loops
(rover_hil.runtime.loops.Deadlines); motion figures are on SYNC time (k-th SYNC at k T, the
drives' time base), heartbeat reactions and state changes on the wall clock. Limits and test signals: config/drives.yaml `bench:`. The first
failure safe-stops every drive and ends the procedure; the remaining tests are reported as
skipped. docs/bench.md.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from rover_hil.bench.metrics import (
    overshoot_pct,
    rise_time,
    settle_time,
    steady_error,
)
from rover_hil.bench.results import FAIL, PASS, SKIP, BenchFailure, Check, TestResult
from rover_hil.config import Config
from rover_hil.errors import ConfigError, UsageError
from rover_hil.faults import FaultSpec
from rover_hil.runtime.loops import Deadlines, LoopStats, percentiles
from rover_hil.runtime.supervisor import FATAL_MOTOR_EVENTS
from rover_hil.sections import WHEEL_NAMES, BenchConfig

if TYPE_CHECKING:  # the drivers load only when a bench runs
    from rover_hil.runtime.rover_io import RoverIO

# Events that fail the running test (and so stop the bench). "state" changes are expected.
HEARTBEAT_EMCY = 0x8130  # CiA 301 heartbeat error: what a drive sends on master loss


# --------------------------------------------------------------------------- the SYNC loop
class _SyncLoop:
    """The bench's SYNC loop on the runtime's deadlines (rover_hil.runtime.loops.Deadlines:
    t0 + k T on the wall clock, a timerfd sleep, a deadline missed by a whole period skipped
    and counted, never caught up in a burst). The procedure drives it a cycle at a time and
    restarts the schedule after each pause for SDO work."""

    def __init__(self, bench: _Bench, clock: Callable[[], float] = time.monotonic) -> None:
        self.bench = bench
        self.clock = clock
        self.period = 1.0 / bench.cfg.control.loops.sensor_hz
        # lateness: SYNC sent - deadline; exec: SYNC sent -> the nodes' answers
        self.stats = LoopStats("sync", self.period)
        self.deadlines = Deadlines(self.stats, clock)
        self.sync_times: list[float] = []  # clock times of every SYNC sent
        self.intervals: list[float] = []  # between consecutive SYNCs of one schedule
        self._first = True  # the next SYNC starts a schedule: no interval before it

    def restart(self) -> None:
        """A pause for SDO work: the next cycle starts a new schedule (not an overrun)."""
        self.deadlines.restart()
        self._first = True

    async def cycle(self, targets: Callable[[], tuple[np.ndarray, np.ndarray]] | None) -> Any:
        """Wait for the next deadline, send the targets (RPDOs; None: none) and one SYNC,
        return the feedback."""
        mc = self.bench.mc
        wake = await self.deadlines.wait()
        if targets is not None:
            sent = targets()
            mc.set_targets(*sent)
            self.bench.sent = sent
        t_sync = self.clock()
        mc.sync()
        if not self._first:
            self.intervals.append(t_sync - self.sync_times[-1])
        self._first = False
        self.sync_times.append(t_sync)
        fb = await mc.wait_feedback(self.bench.cfg.control.safety.feedback_timeout_s)
        self.stats.record(t_sync - wake.deadline_s, self.clock() - t_sync)
        self.bench.record(t_sync, fb)
        self.bench.check_events(fb)
        return fb

    def close(self) -> None:
        self.deadlines.close()

    def summary(self) -> dict:
        iv = np.asarray(self.intervals) * 1e3
        return {
            "period_ms": round(self.period * 1e3, 6),
            "syncs": len(self.sync_times),
            "interval_ms": percentiles(iv, 3),
            "interval_min_ms": round(float(iv.min()), 3) if iv.size else None,
            "jitter_ms": percentiles(np.abs(iv - self.period * 1e3), 3),
            "lateness_ms": percentiles(self.stats.lateness_ms, 3),
            "overruns": self.stats.overruns,
        }


# --------------------------------------------------------------------------- the procedure
class _Bench:
    def __init__(
        self,
        cfg: Config,
        motor_ids: list[int],
        io: RoverIO,
        *,
        progress: Callable[[TestResult], None] | None,
        recorder: Any | None = None,
    ) -> None:
        self.cfg = cfg
        self.rec = recorder  # --live: a live-only RunRecorder (rover_hil.telemetry)
        self.sent: tuple[np.ndarray, np.ndarray] | None = None  # the last targets sent
        self.limits: BenchConfig = cfg.drives.bench  # type: ignore[assignment]
        self.motor_ids = motor_ids
        self.io = io
        self.progress = progress
        d = cfg.drives
        self.kind = {n: "drive" for n in d.drive_node_ids} | {n: "steer" for n in d.steer_node_ids}
        self.wheel = {n: i for i, n in enumerate(d.drive_node_ids)} | {
            n: i for i, n in enumerate(d.steer_node_ids)
        }
        self.mc: Any = None
        self.current: TestResult | None = None  # the test in progress
        self.sync_loop = _SyncLoop(self)
        self.steer_tgt = np.zeros(4)
        self.wheel_tgt = np.zeros(4)
        self.watch: set[int] = set()  # nodes whose TPDO answers are required
        self.silent: dict[int, int] = {}
        self.expect_emcy: set[int] = set()  # EMCY codes tolerated (heartbeat test)
        self.events: list[dict] = []
        self.emcy_seen: dict[int, list[int]] = {}
        self.t0 = time.monotonic()
        if recorder is not None:  # run time 0 of the live stream: now, on the wall clock
            recorder.start_clock(time.time_ns(), "wall")
        self.results = self._plan()
        self.nodes: list[dict] = []

    def _plan(self) -> dict[str, TestResult]:
        plan = [TestResult("enumerate", "enumerate", None)]
        for nid in self.motor_ids:
            label = f"node {nid}"
            plan.append(TestResult(f"{label} enable/disable", "enable_disable", nid))
            if self.kind[nid] == "drive":
                plan.append(TestResult(f"{label} velocity step", "velocity_step", nid))
                plan.append(TestResult(f"{label} velocity ramp", "velocity_ramp", nid))
            else:
                plan.append(TestResult(f"{label} position steps", "position_steps", nid))
        for nid in self.motor_ids:
            plan.append(TestResult(f"node {nid} heartbeat loss", "heartbeat_loss", nid))
        plan.append(TestResult("heartbeat recovery", "heartbeat_recovery", None))
        return {r.name: r for r in plan}

    def _result(self, name: str) -> TestResult:
        self.current = self.results[name]
        return self.current

    def _done(self, r: TestResult) -> None:
        if r.status == SKIP:
            r.conclude()
        if self.progress is not None:
            self.progress(r)
        if self.rec is not None:
            detail = f"{r.name}: {r.status}" + (f" ({r.detail})" if r.detail else "")
            self._live_event("test", None, detail)  # the name says the node

    # ----------------------------------------------------------------- live (--live)
    def _live_event(self, kind: str, node_id: int | None, detail: str) -> None:
        from rover_hil.telemetry import topics as tp

        t = max(0.0, time.monotonic() - self.t0)
        self.rec.log(tp.EVENTS, t, tp.SupervisorEvent(kind, node_id, detail))

    def record(self, t_mono: float, fb: Any) -> None:
        """One SYNC's targets and feedback to the live stream."""
        if self.rec is None:
            return
        from rover_hil.telemetry import topics as tp

        t = max(0.0, t_mono - self.t0)
        if self.sent is not None:
            steer, rate = self.sent
            self.rec.log(tp.WHEEL_TARGETS, t, tp.WheelTargets(list(map(float, steer)),
                                                              list(map(float, rate))))  # fmt: skip
        self.rec.log(
            tp.WHEEL_FEEDBACK,
            t,
            tp.WheelFeedback(
                steering_rad=[float(v) for v in fb.steering_rad],
                wheel_rate_rad_s=[float(v) for v in fb.wheel_rate_rad_s],
                torque_nm=[float(v) for v in fb.torque_nm],
                statusword={str(k): int(v) for k, v in fb.statusword.items()},
            ),
        )

    # ----------------------------------------------------------------- events
    def check_events(self, fb: Any) -> None:
        now = time.monotonic() - self.t0
        for ev in self.mc.drain_events():
            self.events.append(
                {"t_s": round(now, 4), "kind": ev.kind, "node_id": ev.node_id, "detail": ev.detail}
            )
            if self.rec is not None:
                self._live_event(ev.kind, ev.node_id, ev.detail)
            if ev.kind == "emcy" and ev.node_id is not None:
                code = _emcy_code(ev.detail)
                self.emcy_seen.setdefault(ev.node_id, []).append(code)
                if code in self.expect_emcy:
                    continue
            if ev.kind in FATAL_MOTOR_EVENTS:
                raise BenchFailure(ev.detail)
        limit = max(
            3, math.ceil(self.cfg.drives.heartbeat_timeout_ms / 1000 / self.sync_loop.period)
        )
        for nid in self.watch:
            if fb.fresh.get(nid):
                self.silent[nid] = 0
                continue
            self.silent[nid] = self.silent.get(nid, 0) + 1
            if self.silent[nid] >= limit:
                raise BenchFailure(
                    f"node {nid}: no TPDO answer to {self.silent[nid]} SYNCs in a row"
                )

    # ----------------------------------------------------------------- run
    async def run(self) -> dict:
        async with self.io as io:
            self.mc = io.motors
            try:
                await self._procedure()
            finally:
                self.sync_loop.close()
                try:
                    await self.mc.close()
                except Exception as e:  # closing must not hide the outcome
                    self.events.append({"kind": "close", "detail": str(e)})
        for r in self.results.values():
            if r.status == SKIP and not r.detail:
                r.detail = "not run (an earlier test failed)"
        return self.report()

    async def _procedure(self) -> None:
        from drivers.motors import MotorError

        r = self._result("enumerate")
        t = time.monotonic()
        try:
            await self.mc.start()
        except MotorError as e:
            r.fail(str(e))
            self._done(r)
            return
        boot_s = time.monotonic() - t
        for ev in self.mc.drain_events():  # boot-ups and state changes of bring-up: expected
            self.events.append({"kind": ev.kind, "node_id": ev.node_id, "detail": ev.detail})
        self.nodes = [self._identity(n) for n in sorted(self.kind)]
        found = sum(n["identity"] is not None for n in self.nodes)
        r.checks = [
            Check("nodes_found", float(found), float(len(self.kind)), ">="),
            Check("boot_s", boot_s, self.cfg.drives.boot_timeout_s, "<=", "s"),
        ]
        self._done(r)
        try:
            await self.mc.safe_stop()  # every motor disabled; each test enables its own
            for nid in self.motor_ids:
                await self._motor(nid)
            await self._heartbeat_loss()
        except (BenchFailure, MotorError) as e:
            # A test that failed its limits is concluded already; otherwise the running one
            # failed on an event, a silent node or a drive error.
            cur = self.current
            if cur is not None and cur.status == SKIP:
                cur.fail(str(e))
                self._done(cur)
            await self._safe_stop()

    async def _safe_stop(self) -> None:
        from drivers.motors import MotorError

        self.watch = set()
        try:
            await self.mc.safe_stop()
        except MotorError as e:
            self.events.append({"kind": "safe_stop", "detail": str(e)})

    def _identity(self, nid: int) -> dict:
        ident = self.mc.identity(nid)
        return {
            "node_id": nid,
            "kind": self.kind[nid],
            "wheel": WHEEL_NAMES[self.wheel[nid]],
            "identity": None
            if ident is None
            else dict(zip(("vendor_id", "product_code", "revision", "serial"), ident, strict=True)),
        }

    # ----------------------------------------------------------------- one motor
    def _targets(self, nid: int, value: float) -> tuple[np.ndarray, np.ndarray]:
        i = self.wheel[nid]
        if self.kind[nid] == "drive":
            self.wheel_tgt[i] = value
        else:
            self.steer_tgt[i] = value
        return self.steer_tgt, self.wheel_tgt

    def _measure(self, fb: Any, nid: int) -> float:
        i = self.wheel[nid]
        if self.kind[nid] == "drive":
            return float(fb.wheel_rate_rad_s[i])
        return float(fb.steering_rad[i])

    async def _answer(self, nid: int) -> Any:
        """One SYNC after SDO work, and the node's answer to it even if the master does not
        expect one (a disabled node is not awaited by wait_feedback)."""
        self.sync_loop.restart()
        fb = await self.sync_loop.cycle(lambda: (self.steer_tgt, self.wheel_tgt))
        deadline = time.monotonic() + self.cfg.control.safety.feedback_timeout_s
        while not fb.fresh.get(nid) and time.monotonic() < deadline:
            await asyncio.sleep(0.002)
            fb = self.mc.feedback()
        return fb

    async def _profile(
        self, nid: int, duration_s: float, target: Callable[[float], float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run target(t) for duration_s; samples (t, target, actual) of the node's fresh
        answers. t is SYNC time: the k-th SYNC of the profile is at k T. That is the drives'
        own time base (the simulator advances exactly one period per SYNC; a real drive
        assumes the SYNC period in its cyclic modes), so a late SYNC on a loaded host does
        not show as a slow motor. SYNC jitter is measured and reported separately."""
        period = self.sync_loop.period
        ts, tg, ys = [], [], []
        k = 0
        while True:
            t = k * period
            fb = await self.sync_loop.cycle(lambda t=t: self._targets(nid, target(t)))
            if fb.fresh.get(nid):
                state = fb.state[nid]
                if state != "OPERATION ENABLED":
                    raise BenchFailure(f"node {nid}: left OPERATION ENABLED ({state})")
                ts.append(t)
                tg.append(target(t))
                ys.append(self._measure(fb, nid))
            if t >= duration_s - 1e-9:
                break
            k += 1
        return np.asarray(ts), np.asarray(tg), np.asarray(ys)

    async def _motor(self, nid: int) -> None:
        limits = self.limits
        ed = self._result(f"node {nid} enable/disable")
        self.watch = set()
        t = time.monotonic()
        await self.mc.enable(nid)
        self.sync_loop.restart()
        fb = await self.sync_loop.cycle(lambda: self._targets(nid, 0.0))
        enable_s = time.monotonic() - t
        if fb.state.get(nid) != "OPERATION ENABLED":
            raise BenchFailure(f"node {nid}: TPDO shows {fb.state.get(nid)} after enable")
        self.watch = {nid}
        self.silent = {}
        if self.kind[nid] == "drive":
            await self._velocity_tests(nid)
        else:
            await self._position_tests(nid)
        self._targets(nid, 0.0)
        self.watch = set()
        ed = self._result(f"node {nid} enable/disable")
        t = time.monotonic()
        await self.mc.safe_stop()
        fb = await self._answer(nid)
        disable_s = time.monotonic() - t
        i = self.wheel[nid]
        rate = fb.wheel_rate_rad_s[i] if self.kind[nid] == "drive" else fb.steering_rate_rad_s[i]
        ed.checks = [
            Check("enable_s", enable_s, limits.enable_max_s, "<=", "s"),
            Check("disable_s", disable_s, limits.disable_max_s, "<=", "s"),
            Check("disabled", fb.state.get(nid) == "SWITCH ON DISABLED", True, "=="),
            Check("rate_at_rest_rad_s", abs(float(rate)), limits.standstill_rad_s, "<=", "rad_s"),
        ]
        self._done(ed)
        if ed.status == FAIL:
            raise BenchFailure(f"node {nid}: {ed.detail}")

    async def _velocity_tests(self, nid: int) -> None:
        limits = self.limits
        v = limits.drive_step_rad_s
        r = self._result(f"node {nid} velocity step")
        t, _, y = await self._profile(nid, limits.drive_step_hold_s, lambda _t: v)
        rise = rise_time(t, y, 0.0, v)
        sse = steady_error(t, y, v, limits.drive_step_hold_s - limits.steady_window_s)
        r.checks = [
            Check("rise_time_s", rise, limits.rise_time_max_s, "<=", "s"),
            Check(
                "steady_state_error_rad_s", sse, limits.steady_state_error_max_rad_s, "<=", "rad_s"
            ),
        ]
        r.figures = {"overshoot_pct": overshoot_pct(y, 0.0, v), "samples": int(t.size)}
        self._done(r)
        if r.status == FAIL:
            raise BenchFailure(f"node {nid} velocity step: {r.detail}")

        r = self._result(f"node {nid} velocity ramp")
        ramp_s = 2 * v / limits.drive_ramp_rad_s2
        total = ramp_s + limits.drive_ramp_hold_s
        t, tg, y = await self._profile(
            nid, total, lambda t: max(-v, v - limits.drive_ramp_rad_s2 * t)
        )
        sel = (t >= 0.5 * ramp_s) & (t <= ramp_s)
        err = float(np.max(np.abs(tg[sel] - y[sel]))) if np.any(sel) else None
        sse = steady_error(t, y, -v, total - limits.steady_window_s)
        r.checks = [
            Check("ramp_error_rad_s", err, limits.ramp_error_max_rad_s, "<=", "rad_s"),
            Check(
                "steady_state_error_rad_s", sse, limits.steady_state_error_max_rad_s, "<=", "rad_s"
            ),
        ]
        r.figures = {"ramp_s": ramp_s, "ramp_rad_s2": limits.drive_ramp_rad_s2}
        self._done(r)
        if r.status == FAIL:
            raise BenchFailure(f"node {nid} velocity ramp: {r.detail}")

    async def _position_tests(self, nid: int) -> None:
        limits = self.limits
        r = self._result(f"node {nid} position steps")
        step = math.radians(limits.steer_step_deg)
        band = math.radians(limits.settle_band_deg)
        prev = 0.0
        settle_all: list[float | None] = []
        over_all: list[float] = []
        steps = []
        for tgt in (step, -step, 0.0):
            t, _, y = await self._profile(nid, limits.steer_step_hold_s, lambda _t, g=tgt: g)
            st = settle_time(t, y, tgt, band)
            ov = overshoot_pct(y, prev, tgt)
            settle_all.append(st)
            over_all.append(ov)
            steps.append(
                {
                    "from_deg": round(math.degrees(prev), 4),
                    "to_deg": round(math.degrees(tgt), 4),
                    "settle_time_s": st,
                    "overshoot_pct": ov,
                    "final_error_deg": round(math.degrees(abs(y[-1] - tgt)), 5) if y.size else None,
                }
            )
            prev = tgt
        worst = None if any(s is None for s in settle_all) else max(settle_all)  # type: ignore[type-var]
        r.checks = [
            Check("settle_time_s", worst, limits.settle_time_max_s, "<=", "s"),
            Check("overshoot_pct", max(over_all), limits.overshoot_max_pct, "<=", "pct"),
        ]
        r.figures = {"steps": steps}
        self._done(r)
        if r.status == FAIL:
            raise BenchFailure(f"node {nid} position steps: {r.detail}")

    # ----------------------------------------------------------------- heartbeat loss
    async def _heartbeat_loss(self) -> None:
        limits = self.limits
        d = self.cfg.drives
        ids = self.motor_ids
        self.current = self.results[f"node {ids[0]} heartbeat loss"]
        for nid in ids:
            await self.mc.enable(nid)
        rate = limits.heartbeat_test_rate_rad_s
        for nid in ids:
            if self.kind[nid] == "drive":
                self._targets(nid, rate)
        self.watch = set(ids)
        self.silent = {}
        self.sync_loop.restart()
        spin_s = rate / d.drive_profile_accel_rad_s2 + limits.steady_window_s
        t_end = time.monotonic() + spin_s
        while time.monotonic() < t_end:
            await self.sync_loop.cycle(lambda: (self.steer_tgt, self.wheel_tgt))
        qs_ramp_s = rate / d.quick_stop_decel_rad_s2
        limit = d.heartbeat_timeout_ms / 1000.0 + qs_ramp_s + limits.heartbeat_stop_margin_s
        self.expect_emcy = {HEARTBEAT_EMCY}
        self.emcy_seen = {}
        reaction: dict[int, float] = {}
        stopped: dict[int, float] = {}
        t_suspend = time.monotonic()
        # The master falls silent but for SYNC: no heartbeat and no RPDOs (on a drive with
        # quick stop option code 5-8 an "enable operation" in an RPDO would take it out of
        # QUICK STOP ACTIVE again, CiA 402 transition 16). SYNC keeps the simulator's clock
        # running; on a rig the SYNC producer may be another device.
        # The drives watch the heartbeat on the wall clock: the reaction is wall time (to the
        # SYNC whose answer shows it). The quick-stop ramp after it is counted in SYNC time,
        # the drives' own time base (as the motion tests are).
        self.mc.suspend_heartbeat()
        period = self.sync_loop.period
        k = 0
        react_k: dict[int, int] = {}
        while True:
            fb = await self.sync_loop.cycle(None)
            k += 1
            t_sync = self.sync_loop.sync_times[-1] - t_suspend
            for nid in ids:
                if not fb.fresh.get(nid) or nid in stopped:
                    continue
                i = self.wheel[nid]
                if fb.state[nid] != "OPERATION ENABLED":
                    if nid not in reaction:
                        reaction[nid] = t_sync
                        react_k[nid] = k
                    speed = (
                        fb.wheel_rate_rad_s[i]
                        if self.kind[nid] == "drive"
                        else fb.steering_rate_rad_s[i]
                    )
                    if abs(float(speed)) <= limits.standstill_rad_s:
                        stopped[nid] = reaction[nid] + (k - react_k[nid]) * period
            if all(n in stopped and HEARTBEAT_EMCY in self.emcy_seen.get(n, []) for n in ids):
                break
            if t_sync > limit + 0.5 and k * period > limit + 0.5:
                break
        self.watch = set()
        self.expect_emcy = set()
        failed = []
        for nid in ids:
            r = self._result(f"node {nid} heartbeat loss")
            r.checks = [
                Check("stopped_s", stopped.get(nid), limit, "<=", "s"),
                Check("emcy_0x8130", HEARTBEAT_EMCY in self.emcy_seen.get(nid, []), True, "=="),
            ]
            r.figures = {"reaction_s": reaction.get(nid), "state": fb.state.get(nid)}
            self._done(r)
            if r.status == FAIL:
                failed.append(r)
        if failed:
            raise BenchFailure(f"{failed[0].name}: {failed[0].detail}")
        # Recovery: the master's heartbeat only comes back with a master (re)start, which
        # also brings every node back to OPERATION ENABLED.
        r = self._result("heartbeat recovery")
        for nid in ids:
            self._targets(nid, 0.0)
        t = time.monotonic()
        self.mc = await self.io.restart_motors()
        await self.mc.start()
        self.mc.drain_events()
        recover_s = time.monotonic() - t
        self.watch = set(ids)
        self.silent = {}
        self.sync_loop.restart()
        for _ in range(3):
            fb = await self.sync_loop.cycle(lambda: (self.steer_tgt, self.wheel_tgt))
        enabled = all(fb.state.get(n) == "OPERATION ENABLED" and fb.fresh.get(n) for n in ids)
        r.checks = [
            Check("recover_s", recover_s, d.boot_timeout_s, "<=", "s"),
            Check("enabled", enabled, True, "=="),
        ]
        self._done(r)
        self.watch = set()
        await self.mc.safe_stop()
        if r.status == FAIL:
            raise BenchFailure(f"heartbeat recovery: {r.detail}")

    # ----------------------------------------------------------------- report
    def report(self) -> dict:
        tests = list(self.results.values())
        failed = [r.name for r in tests if r.status == FAIL]
        b = self.cfg.bus
        return {
            "bus": {"profile": b.name, "interface": b.interface, "channel": b.channel},
            "simulator": self.io.far_end["simulator"],
            "motors": self.motor_ids,
            "nodes": self.nodes,
            "tests": [r.to_dict() for r in tests],
            "passed": not failed and all(r.status == PASS for r in tests),
            "failed": failed,
            "skipped": [r.name for r in tests if r.status == SKIP],
            "sync": self.sync_loop.summary(),
            "events": self.events[-200:],
            "duration_s": round(time.monotonic() - self.t0, 3),
        }


def _emcy_code(detail: str) -> int:
    # MotorController's EMCY detail: "node N (...): EMCY 0xCODE name (error register 0xRR)"
    try:
        return int(detail.split("EMCY 0x", 1)[1][:4], 16)
    except (IndexError, ValueError):
        return -1


# --------------------------------------------------------------------------- entry points
def check_bench_config(cfg: Config) -> BenchConfig:
    """The bench: section must exist and fit the rover's limits (ConfigError otherwise)."""
    limits = cfg.drives.bench
    where = "config/drives.yaml: bench"
    if limits is None:
        raise ConfigError(f"{where}: missing section (rover-hil bench needs its limits)")
    lim = cfg.rover.limits
    if limits.drive_step_rad_s > lim.wheel_rate_max_rad_s:
        raise ConfigError(
            f"{where}.drive_step_rad_s: must be <= rover limits.wheel_rate_max_rad_s "
            f"{lim.wheel_rate_max_rad_s:g} (got {limits.drive_step_rad_s:g})"
        )
    if limits.heartbeat_test_rate_rad_s > lim.wheel_rate_max_rad_s:
        raise ConfigError(
            f"{where}.heartbeat_test_rate_rad_s: must be <= rover limits.wheel_rate_max_rad_s "
            f"{lim.wheel_rate_max_rad_s:g} (got {limits.heartbeat_test_rate_rad_s:g})"
        )
    if limits.steer_step_deg > lim.steering_max_deg:
        raise ConfigError(
            f"{where}.steer_step_deg: must be <= rover limits.steering_max_deg "
            f"{lim.steering_max_deg:g} (got {limits.steer_step_deg:g})"
        )
    for key in ("drive_step_hold_s", "drive_ramp_hold_s", "steer_step_hold_s"):
        if limits.steady_window_s >= getattr(limits, key):
            raise ConfigError(
                f"{where}.steady_window_s: must be < {key} {getattr(limits, key):g} "
                f"(got {limits.steady_window_s:g})"
            )
    return limits


def select_motors(cfg: Config, requested: Sequence[int]) -> list[int]:
    d = cfg.drives
    known = list(d.drive_node_ids) + list(d.steer_node_ids)
    for nid in requested:
        if nid not in known:
            raise UsageError(
                f"--motor {nid}: not a node of drives.yaml "
                f"(drives {list(d.drive_node_ids)}, steering {list(d.steer_node_ids)})"
            )
    chosen = set(requested) if requested else set(known)
    return [n for n in known if n in chosen]


def run_bench(
    cfg: Config,
    motor_ids: list[int],
    *,
    io: RoverIO | None = None,
    faults: Sequence[FaultSpec] = (),
    progress: Callable[[TestResult], None] | None = None,
    recorder: Any | None = None,
) -> dict:
    """Run the bench against `io` (not yet open), by default the far end the bus profile
    names (rover_hil/backends.py: the built-in simulator for `--bus sim`); `faults` only
    for the built-in simulator."""
    check_bench_config(cfg)
    if io is None:
        from rover_hil.backends import rover_io

        io = rover_io(cfg, faults, realtime=True, sensors=False)
    bench = _Bench(cfg, motor_ids, io, progress=progress, recorder=recorder)
    return asyncio.run(bench.run())
