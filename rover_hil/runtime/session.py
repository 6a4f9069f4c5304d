"""One drive run, wired: opens the far end's wires (a RoverIO from rover_hil/backends.py),
brings the drives up, starts telemetry, runs the bridge, safe-stops, writes the summary.
It never knows what is at the far end: whatever the summary says about it comes from the
RoverIO (`far_end`, `faults`, `lockstep`).
"""

from __future__ import annotations

import gc
import json
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rover_hil.config import Config
from rover_hil.control.controllers import make_controller
from rover_hil.control.paths import ReferencePath
from rover_hil.errors import SafetyStop, UsageError
from rover_hil.jsonable import jsonable
from rover_hil.runtime.bridge import Bridge, RunResult
from rover_hil.runtime.outcome import end_warnings
from rover_hil.runtime.rover_io import RoverIO
from rover_hil.runtime.scoring import error_figures
from rover_hil.telemetry import topics as tp
from rover_hil.telemetry.recorder import CLOCK_END_METADATA

log = logging.getLogger(__name__)


class DriveSession:
    """One run around the Bridge: everything before the loops start and after they end.

    Before: the recorder and the run's config.yaml, the RoverIO opened, the drives brought
    up, the controller made from the controller's own config sections. After: the RoverIO
    closed, the summary (figures, warnings, clock map) written. The Bridge in between owns
    the loops alone: it begins with the first SYNC and ends with the safe stop."""

    def __init__(
        self,
        cfg: Config,
        path: ReferencePath,
        io: RoverIO,
        *,
        mode: str,
        run_dir: Path,
        duration_s: float | None,
        progress: Callable[[dict], None] | None = None,
        path_kind: str = "straight",
        recorder_factory: Callable[[Path], Any] | None = None,
        start_warnings: list[str] | None = None,
        live: Any | None = None,
    ) -> None:
        # The arguments kept one attribute each (the `duplicates` report pairs this list by
        # shape with other constructors that keep theirs, e.g. drivers/can_bus.PeriodicTask).
        self.cfg = cfg
        self.path = path
        self.io = io
        self.mode = mode
        self.run_dir = run_dir
        self.duration_s = duration_s
        self.progress = progress
        self.path_kind = path_kind
        self.recorder_factory = recorder_factory
        self.start_warnings = list(start_warnings or [])  # said before the rover moved
        self.live = live  # rover_hil.telemetry.live.LiveServer (--live): the recorder feeds it
        self.bridge: Bridge | None = None
        self._signal: str | None = None

    def signal(self, name: str) -> None:
        """SIGINT/SIGTERM: the supervisor stops the run at the next sensor cycle."""
        self._signal = name
        if self.bridge is not None:
            self.bridge.supervisor.signal(name)

    async def run(self) -> dict:
        from drivers.motors import MotorError
        from rover_hil.telemetry.recorder import RunRecorder

        cfg = self.cfg
        io = self.io
        try:
            if self.recorder_factory is not None:
                rec = self.recorder_factory(self.run_dir)
            else:
                # The clock starts with the loops (Bridge.run): log times are wall-clock times.
                rec = RunRecorder.from_config(
                    self.run_dir, cfg.control.telemetry, deferred_clock=True, live=self.live
                )
            rec.write_config(cfg.to_dict())
        except OSError as e:
            raise UsageError(
                f"{self.run_dir}: cannot write the run's files ({e.strerror})"
            ) from None
        for f in io.faults:
            rec.log(
                tp.FAULTS, 0.0, tp.FaultInjected(f.kind, f.target, f.start_s, f.duration_s, f.text)
            )
        io.add_can_listener(rec.can_listener())
        result: RunResult | None = None
        error: str | None = None
        try:
            async with io:
                try:
                    await io.motors.start()
                    # Boot-ups and state changes of bring-up are expected; from here on not.
                    for ev in io.motors.drain_events():
                        rec.log(
                            tp.EVENTS,
                            0.0,
                            tp.SupervisorEvent(ev.kind, ev.node_id, ev.detail, "startup"),
                        )
                    controller = make_controller(self.mode, cfg.controller())
                    self.bridge = Bridge(
                        cfg,
                        self.path,
                        controller,
                        io,
                        rec,
                        duration_s=self.duration_s,
                        mode=self.mode,
                        progress=self.progress,
                    )
                    if self._signal:
                        self.bridge.supervisor.signal(self._signal)
                    rec.log_path(tp.PATH.name, 0.0, self.path.sample())
                    # A full collection walks every tracked object of the bring-up (config,
                    # object dictionaries, LUT, imports): a pause in the loops
                    # (docs/PERFORMANCE.md). Frozen, collections during the run walk only
                    # what the run itself creates.
                    gc.collect()
                    gc.freeze()
                    try:
                        result = await self.bridge.run()
                    finally:
                        gc.unfreeze()
                except MotorError as e:
                    error = str(e)
        finally:
            if self.progress is not None and hasattr(self.progress, "done"):
                self.progress.done()
        summary = self._summary(result, error, io.gyro, io.inclinometer, rec)
        # Malformed or unexpected CAN frames: counted, reported once per COB-ID, not fatal.
        motors = getattr(io, "motors", None)
        summary["can_frame_errors"] = dict(motors.frame_errors) if motors is not None else {}
        time_map = summary.get("time") or {}
        if hasattr(rec, "add_metadata") and time_map:
            rec.add_metadata(
                CLOCK_END_METADATA,
                {
                    "end_run_s": time_map.get("end_run_s"),
                    "end_wall_ns": time_map.get("end_wall_ns"),
                    "sim_to_wall": json.dumps(time_map.get("sim_to_wall")),
                },
            )
        rec.write_summary(summary)
        rec.close()
        if error is not None and result is None:
            raise SafetyStop(error)
        return summary

    def _summary(self, result, error, gyro, incl, rec) -> dict:
        cfg = self.cfg
        io = self.io
        s: dict[str, Any] = {
            "mode": self.mode,
            "path": self.path_kind,
            "path_length_m": self.path.length_m,
            "path_spec": self.path.describe(),  # enough to rebuild the path (rover-hil replay)
            "soil": cfg.soil.name,
            # What the far end says of itself (slope, sand, seed, profile: null off it).
            **io.far_end,
            "clock": "simulated" if io.lockstep else "wall",
            "camera": io.camera is not None,
        }
        faults = [f.text for f in io.faults]
        if result is None:
            s.update(
                {
                    "duration_s": 0.0,
                    "exit_reason": "drive_error",
                    "exit_detail": error,
                    "ground_truth": False,
                    **error_figures([]),
                    "estimated": error_figures([]),
                    "final_pose": None,
                    "loops": {},
                    "faults": faults,
                    "events": [],
                    "warnings": list(self.start_warnings),
                }
            )
            return jsonable(s)
        truth = bool(result.truth_errors)
        s["duration_s"] = round(result.duration_s, 4)
        s["ground_truth"] = truth
        s.update(error_figures(result.truth_errors if truth else result.errors))
        s["estimated"] = error_figures(result.errors)
        if result.mocap_errors and result.mocap is not None:
            # The paper's ground truth: the same figures as its motion-capture camera
            # would have measured them (the far end's model of it, through the truth tap).
            s["motion_capture"] = {
                **error_figures(result.mocap_errors),
                "accuracy_m": result.mocap.get("accuracy_m"),
                "rate_hz": result.mocap.get("rate_hz"),
                "samples": len(result.mocap_errors),
            }
        est = result.last_estimate
        if truth and result.final_truth:
            ft = result.final_truth
            s["final_pose"] = _pose(ft["x_m"], ft["y_m"], ft["yaw_rad"])
        elif est is not None:
            s["final_pose"] = _pose(est.x_m, est.y_m, est.yaw_rad)
        else:
            s["final_pose"] = None
        if est is not None:
            s["final_estimate"] = _pose(est.x_m, est.y_m, est.yaw_rad)
        s["loops"] = result.loops
        s["faults"] = faults
        s["exit_reason"] = result.exit_reason
        s["exit_detail"] = result.stop.detail if result.stop else ""
        s["ended_by"] = result.ended_by
        s["events"] = result.events[:200]
        s["clamped"] = _clamp_summary(result)
        s["time"] = _time_summary(result, not io.lockstep)
        s["vo"] = result.vo_stats
        s["serial"] = {
            "gyro": gyro.stats if gyro is not None else None,
            "inclinometer": incl.stats if incl is not None else None,
        }
        s["telemetry"] = {
            "dropped": getattr(rec, "dropped", 0),
            "error": getattr(rec, "error", None),
        }
        live = getattr(rec, "live_stats", None)
        if live is not None and live() is not None:
            s["telemetry"]["live"] = live()
        s["warnings"] = [
            *self.start_warnings,
            *end_warnings(s, cfg.control.warnings, cfg.rover.limits),
        ]
        return jsonable(s)


def _clamp_summary(result: RunResult) -> dict:
    """Saturation per limit: control steps in which the limit clamped at least one wheel,
    their share, and the count per wheel (1 FL, 2 RL, 3 RR, 4 FR)."""
    n = result.control_steps
    return {
        "control_steps": n,
        "limits": {
            limit: {
                "steps": k,
                "share": round(k / n, 4) if n else 0.0,
                "wheel_steps": list(result.clamp_wheel_steps.get(limit, [0, 0, 0, 0])),
            }
            for limit, k in sorted(result.clamp_steps.items())
        },
    }


def _time_summary(result: RunResult, realtime: bool) -> dict:
    """The run's clock (docs/telemetry.md, "Clocks"): wall-clock start, the rule that gives
    MCAP log times, and sim-to-wall samples (1 Hz; /clock in the MCAP has every cycle)."""
    from datetime import UTC, datetime

    start = result.clock_start_ns
    if start is None:
        return {}
    end_t, end_wall = result.clock_end if result.clock_end else (0.0, start)
    samples = [[t, w] for t, w in result.clock_samples]
    if not samples or samples[-1][0] != end_t:
        samples.append([end_t, end_wall])
    return {
        "clock": "wall" if realtime else "simulated",
        "wall_start_ns": start,
        "wall_start_utc": datetime.fromtimestamp(start / 1e9, UTC)
        .isoformat(timespec="microseconds")
        .replace("+00:00", "Z"),
        "rule": "MCAP log_time_ns = wall_start_ns + round(run_time_s * 1e9)",
        "end_run_s": end_t,
        "end_wall_ns": end_wall,
        "sim_to_wall": samples,
    }


def _pose(x: float, y: float, yaw: float) -> dict:
    return {"x": round(x, 5), "y": round(y, 5), "yaw_deg": round(math.degrees(yaw), 4)}
