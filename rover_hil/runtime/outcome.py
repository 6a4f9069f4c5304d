"""How a drive ended, in words: every exit reason with its exit code and the line the
console prints, and the warnings a run's figures call for. docs/safety.md's table of exit
reasons is this table (tests/test_outcome.py holds them equal).

Pure: reads a summary dict, returns strings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

EXIT_OK, EXIT_FAILED = 0, 1


@dataclass(frozen=True)
class Reason:
    code: int
    words: str  # what the console says, before the run's own detail


EXIT_REASONS: dict[str, Reason] = {
    # The run did what it was asked.
    # The bridge can only judge its own estimate; the true pose may differ.
    "path_end": Reason(EXIT_OK, "the estimated pose reached the end of the path"),
    "duration": Reason(EXIT_OK, "ran for the --duration asked"),
    # Stopped on purpose.
    "signal": Reason(EXIT_FAILED, "stopped by a signal (Ctrl-C or SIGTERM): motors stopped"),
    # The supervisor's safety stops (docs/safety.md, first table).
    "heartbeat_lost": Reason(EXIT_FAILED, "safety stop: a drive's heartbeat stopped"),
    "emcy": Reason(EXIT_FAILED, "safety stop: a drive reported an emergency (EMCY)"),
    "fault": Reason(EXIT_FAILED, "safety stop: a drive entered FAULT"),
    "bus_error": Reason(EXIT_FAILED, "safety stop: CAN bus error"),
    "bus_off": Reason(EXIT_FAILED, "safety stop: the CAN controller went bus-off"),
    "boot_up": Reason(EXIT_FAILED, "safety stop: a drive rebooted mid-run and lost its setup"),
    "gyro_lost": Reason(EXIT_FAILED, "safety stop: the gyro went silent for too long"),
    "inclinometer_lost": Reason(
        EXIT_FAILED, "safety stop: the inclinometers went silent for too long"
    ),
    "vo_lost": Reason(EXIT_FAILED, "safety stop: visual odometry was lost for too long"),
    "control_overrun": Reason(
        EXIT_FAILED, "safety stop: the control loop missed too many deadlines in a row"
    ),
    "diverged": Reason(EXIT_FAILED, "safety stop: the rover is too far from the path"),
    "stuck": Reason(EXIT_FAILED, "safety stop: every wheel is slipping: the rover is stuck"),
    "drive_stall": Reason(EXIT_FAILED, "safety stop: a drive does not follow its wheel rate"),
    "telemetry": Reason(EXIT_FAILED, "safety stop: the telemetry cannot be written"),
    "lockstep_stall": Reason(
        EXIT_FAILED, "stopped: the simulated far end stopped answering (lockstep)"
    ),
    # The run went on but could not do what its mode promises.
    "plan_unreachable": Reason(
        EXIT_FAILED,
        "the feed-forward plan could not be made for this slope and soil: the model "
        "counter-steer was missing",
    ),
    # The end itself failed.
    "safe_stop_failed": Reason(
        EXIT_FAILED, "SAFETY: the safe stop failed: the motors may not be at rest"
    ),
    "drive_error": Reason(EXIT_FAILED, "the drives could not be brought up or commanded"),
}


def exit_code(reason: str) -> int:
    """The exit code of an exit reason (an unknown one is a failure)."""
    r = EXIT_REASONS.get(reason)
    return r.code if r is not None else EXIT_FAILED


def why_line(summary: dict[str, Any]) -> str:
    """The console's last line: why the run ended, in words, and the run's own detail."""
    reason = str(summary.get("exit_reason"))
    r = EXIT_REASONS.get(reason)
    words = r.words if r is not None else "ended for an unlisted reason"
    detail = summary.get("exit_detail") or ""
    code = exit_code(reason)
    tail = f": {detail}" if detail else ""
    return f"run ended ({reason}, exit code {code}): {words}{tail}"


# --------------------------------------------------------------------------- warnings
LIMIT_WORDS = {
    "steering_max_deg": "steering angle limit",
    "steering_rate_max_deg_s": "steering rate limit",
    "wheel_rate_max_rad_s": "wheel rate limit",
}


def _final_distance(summary: dict[str, Any]) -> tuple[float, str] | None:
    d = summary.get("distance_error_m") or {}
    v = d.get("final")
    if not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v), "ground truth" if summary.get("ground_truth") else "estimate"


def clamp_shares(summary: dict[str, Any]) -> dict[str, float]:
    """Share of control steps each limit clamped at least one wheel in."""
    cl = summary.get("clamped") or {}
    return {k: float(v.get("share") or 0.0) for k, v in (cl.get("limits") or {}).items()}


def end_warnings(summary: dict[str, Any], thresholds: Any, limits: Any = None) -> list[str]:
    """Warnings the run's figures call for: a limit that held too often, a run that ended
    far from the path (saying what held it back), real-time overruns. `thresholds`:
    config control.warnings; `limits`: config rover.limits (for the values in words)."""
    out: list[str] = []
    shares = clamp_shares(summary)
    steps = (summary.get("clamped") or {}).get("control_steps") or 0

    def limit_text(name: str) -> str:
        value = getattr(limits, name, None) if limits is not None else None
        shown = f" ({value:g} {_unit(name)})" if isinstance(value, int | float) else ""
        return f"{LIMIT_WORDS.get(name, name)}{shown}"

    for name, share in sorted(shares.items(), key=lambda kv: -kv[1]):
        if share > thresholds.clamp_share:
            out.append(
                f"the {limit_text(name)} clamped the command in {share * 100:.0f} % of "
                f"{steps} control steps (warning above {thresholds.clamp_share * 100:g} %): "
                "the controller asked for more than the rover can do"
            )
    fin = _final_distance(summary)
    if fin is not None and abs(fin[0]) > thresholds.far_from_path_m:
        held = [n for n, s in shares.items() if s > 0]
        cause = (
            "; saturated: "
            + ", ".join(f"{limit_text(n)} in {shares[n] * 100:.0f} % of steps" for n in held)
            if held
            else ""
        )
        est = ((summary.get("estimated") or {}).get("distance_error_m") or {}).get("final")
        says = (
            f", the estimate says {abs(est) * 1000:.1f} mm"
            if fin[1] == "ground truth" and isinstance(est, int | float)
            else ""
        )
        out.append(
            f"the run ended {abs(fin[0]) * 1000:.1f} mm from the path ({fin[1]}{says}; "
            f"warning beyond {thresholds.far_from_path_m * 1000:g} mm){cause}"
        )
    if summary.get("clock") == "wall":
        for loop, st in (summary.get("loops") or {}).items():
            over, cycles = st.get("overruns") or 0, st.get("cycles") or 0
            share = missed_share(over, cycles)
            if share > thresholds.overrun_share:
                out.append(
                    f"real time: the {loop} loop missed {over} of {over + cycles} deadlines "
                    f"({share * 100:.1f} %, warning above "
                    f"{thresholds.overrun_share * 100:g} %): the machine cannot keep up, "
                    "the run's timing is not the rover's"
                )
    return out


def missed_share(overruns: int, cycles: int) -> float:
    """Share of a real-time loop's deadlines that it missed: `overruns` deadlines skipped
    beside `cycles` run (a loop's summary counts both). 0 for a loop that never ran."""
    total = overruns + cycles
    return overruns / total if total else 0.0


def _unit(limit: str) -> str:
    return {"steering_max_deg": "deg", "steering_rate_max_deg_s": "deg/s"}.get(limit, "rad/s")
