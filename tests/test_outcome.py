"""How a drive ends, in words: rover_hil/runtime/outcome.py against docs/safety.md and the
supervisor's own reasons."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from rover_hil.config import load
from rover_hil.runtime.outcome import (
    EXIT_REASONS,
    end_warnings,
    exit_code,
    missed_share,
    why_line,
)
from rover_hil.runtime.supervisor import FATAL_MOTOR_EVENTS

ROOT = Path(__file__).resolve().parent.parent


def _doc_table() -> dict[str, tuple[int, str]]:
    text = (ROOT / "docs" / "safety.md").read_text()
    section = text.split("## How a run ends: exit reasons", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"^\| `([a-z_]+)` \| (\d+) \| (.+?) \| .+ \|$", line)
        if m:
            rows[m[1]] = (int(m[2]), m[3])
    return rows


def test_docs_list_every_exit_reason_with_its_code_and_words() -> None:
    assert _doc_table() == {k: (r.code, r.words) for k, r in EXIT_REASONS.items()}


def _supervisor_reasons() -> set[str]:
    """Every reason the supervisor can stop with: _trip("...") literals, the fatal drive
    events and the sensors' f"{name}_lost"."""
    tree = ast.parse((ROOT / "rover_hil" / "runtime" / "supervisor.py").read_text())
    out = set(FATAL_MOTOR_EVENTS)
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", "") == "_trip"
            and isinstance(node.args[0], ast.Constant)
        ):
            out.add(node.args[0].value)
    out |= {f"{name}_lost" for name in ("gyro", "inclinometer", "vo")}
    return out


def test_every_reason_a_run_can_end_with_is_listed() -> None:
    missing = _supervisor_reasons() - set(EXIT_REASONS)
    assert not missing
    for reason in ("path_end", "duration", "plan_unreachable", "safe_stop_failed", "drive_error"):
        assert reason in EXIT_REASONS


def test_exit_codes_and_the_last_line() -> None:
    assert exit_code("path_end") == exit_code("duration") == 0
    assert exit_code("safe_stop_failed") == exit_code("heartbeat_lost") == 1
    assert exit_code("no-such-reason") == 1
    line = why_line({"exit_reason": "vo_lost", "exit_detail": "vo silent for more than 2 s"})
    assert line == (
        "run ended (vo_lost, exit code 1): safety stop: visual odometry was lost for too "
        "long: vo silent for more than 2 s"
    )


def test_end_warnings_name_saturation_and_overruns() -> None:
    cfg = load()
    w = cfg.control.warnings
    summary = {
        "clock": "wall",
        "ground_truth": True,
        "distance_error_m": {"rms": 0.1, "final": -0.155},
        "estimated": {"distance_error_m": {"rms": 0.001, "final": 0.0004}},
        "clamped": {
            "control_steps": 100,
            "limits": {"steering_max_deg": {"steps": 80, "share": 0.8, "wheel_steps": [80] * 4}},
        },
        "loops": {"sensor": {"cycles": 300, "overruns": 73}, "control": {"cycles": 30}},
    }
    out = end_warnings(summary, w, cfg.rover.limits)
    assert out[0].startswith("the steering angle limit (30 deg) clamped the command in 80 %")
    assert "ended 155.0 mm from the path (ground truth, the estimate says 0.4 mm" in out[1]
    assert "saturated: steering angle limit (30 deg) in 80 % of steps" in out[1]
    assert "the sensor loop missed 73 of 373 deadlines" in out[2]
    summary["clock"] = "simulated"  # no lateness on simulated time
    assert len(end_warnings(summary, w, cfg.rover.limits)) == 2


def test_the_missed_share_counts_skipped_deadlines_among_all_deadlines() -> None:
    """One definition for the runtime's warning and the real-time tests (tests/host_timing)."""
    from host_timing import kept_real_time

    assert missed_share(0, 0) == 0.0 and missed_share(0, 50) == 0.0
    assert missed_share(73, 227) == 73 / 300
    assert kept_real_time(10, 90) and not kept_real_time(11, 90)
