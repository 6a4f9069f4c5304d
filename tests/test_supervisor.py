"""Safety supervisor decisions (docs/safety.md)."""

from __future__ import annotations

from rover_hil import config
from rover_hil.runtime.supervisor import Supervisor

SAFETY = config.load(soil="toyoura-table1", sim_soil="toyoura-table1").control.safety


def make() -> Supervisor:
    return Supervisor(SAFETY, 0.02, 1 / 30)


def test_heartbeat_loss_stops_at_once() -> None:
    s = make()
    s.motor_event(1.0, "heartbeat_lost", 3, "no heartbeat for 300 ms")
    assert s.stop is not None and s.stop.reason == "heartbeat_lost"
    assert "node 3" in s.stop.detail


def test_first_stop_reason_wins() -> None:
    s = make()
    s.motor_event(1.0, "emcy", 2, "0x2310 continuous over-current")
    s.signal("SIGINT")
    assert s.stop.reason == "emcy"


def test_stale_gyro_is_degraded_then_fatal() -> None:
    s = make()
    t = 0.0
    for _ in range(50):
        s.sensors(t, True, True, True)
        t += 0.02
    dropout_start = t
    while t < dropout_start + 0.1:
        s.sensors(t, False, True, True)
        t += 0.02
    assert [e["kind"] for e in s.events] == ["gyro_stale"] and s.stop is None
    while t < dropout_start + SAFETY.gyro_max_dropout_s + 0.2:
        s.sensors(t, False, True, True)
        t += 0.02
    assert s.stop is not None and s.stop.reason == "gyro_lost"


def test_recovered_sensor_leaves_degraded_mode() -> None:
    s = make()
    for i in range(10):
        s.sensors(i * 0.02, True, True, i < 2)
    assert [e["kind"] for e in s.events] == ["vo_stale"]
    s.sensors(0.22, True, True, True)
    assert [e["kind"] for e in s.events] == ["vo_stale", "vo_recovered"] and s.stop is None


def test_divergence_and_overruns() -> None:
    s = make()
    s.estimate(1.0, SAFETY.max_lateral_error_m * 0.9, [0.2] * 4)
    assert s.stop is None
    s.control_overruns(SAFETY.max_consecutive_overruns)
    assert s.stop is None
    s.control_overruns(SAFETY.max_consecutive_overruns + 1)
    assert s.stop.reason == "control_overrun"
    s2 = make()
    s2.estimate(1.0, -(SAFETY.max_lateral_error_m + 0.01), [0.2] * 4)
    assert s2.stop.reason == "diverged"


def test_all_wheels_spinning_for_long_is_stuck() -> None:
    s = make()
    t = 0.0
    while t < SAFETY.max_slip_time_s + 0.5:
        s.estimate(t, 0.0, [1.0, 0.99, 1.0, 1.0])
        t += 0.02
    assert s.stop.reason == "stuck"


def test_telemetry_error_stops() -> None:
    s = make()
    s.recorder_error(None)
    assert s.stop is None
    s.recorder_error("[Errno 28] No space left on device")
    assert s.stop.reason == "telemetry"


def test_a_wheel_that_does_not_follow_its_target_stops_the_run() -> None:
    s = make()
    t = 0.0
    while t < SAFETY.stall_time_s + 0.5:
        s.tracking(t, [0.4, 0.4, 0.4, 0.4], [0.39, 0.41, 0.0, 0.4])
        t += 0.02
    assert s.stop is not None and s.stop.reason == "drive_stall"
    assert s.stop.detail.startswith("wheel 3:")


def test_a_wheel_ramping_to_its_target_is_not_stalled() -> None:
    s = make()
    t = 0.0
    while t < 3 * SAFETY.stall_time_s:
        s.tracking(t, [0.4] * 4, [min(0.4, t)] * 4)  # 1 rad/s^2 ramp: follows within 0.4 s
        t += 0.02
    assert s.stop is None


def test_stall_time_is_not_forgotten_while_the_target_is_near_zero() -> None:
    s = make()
    t = 0.0
    while t < 2 * SAFETY.stall_time_s + 1.0:  # only half of the time counts
        # Wheel 3 locked; the controller's target for it alternates between 0.4 and 0.
        w3 = 0.4 if int(t / 0.2) % 2 == 0 else 0.0
        s.tracking(t, [0.4, 0.4, w3, 0.4], [0.4, 0.4, 0.0, 0.4])
        t += 0.02
    assert s.stop is not None and s.stop.reason == "drive_stall"


def test_missing_feedback_is_logged_on_change_counted_and_not_a_stop() -> None:
    s = make()
    s.feedback_missing(0.00, [])
    s.feedback_missing(0.02, [3])
    s.feedback_missing(0.04, [3])
    s.feedback_missing(0.06, [3, 7])
    assert s.stop is None
    s.feedback_missing(0.08, [])
    kinds = [(e["t_s"], e["kind"], e["node_id"]) for e in s.events]
    assert kinds == [
        (0.02, "feedback_missing", 3),
        (0.06, "feedback_missing", None),
        (0.08, "feedback_recovered", None),
    ]
    assert "[3, 7]" in s.events[1]["detail"]
    assert s.feedback_missing_cycles == 3
