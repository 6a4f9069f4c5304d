"""Safety supervisor decisions (docs/safety.md)."""

from __future__ import annotations

from rover_hil import config
from rover_hil.runtime.supervisor import Supervisor

SAFETY = config.load(soil="toyoura-table1", sim_soil="toyoura-table1").control.safety


def make() -> Supervisor:
    return Supervisor(SAFETY, 0.02, 1 / 30)


def test_heartbeat_loss_stops_at_once() -> None:
    s = make()
    s.drive_event(1.0, "heartbeat_lost", 3, "no heartbeat for 300 ms")
    assert s.stop is not None and s.stop.reason == "heartbeat_lost"
    assert "node 3" in s.stop.detail


def test_first_stop_reason_wins() -> None:
    s = make()
    s.drive_event(1.0, "emcy", 2, "0x2310 continuous over-current")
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
    assert "gyro" in s.degraded and s.stop is None
    while t < dropout_start + SAFETY.gyro_max_dropout_s + 0.2:
        s.sensors(t, False, True, True)
        t += 0.02
    assert s.stop is not None and s.stop.reason == "gyro_lost"


def test_recovered_sensor_leaves_degraded_mode() -> None:
    s = make()
    for i in range(10):
        s.sensors(i * 0.02, True, True, i < 2)
    assert "vo" in s.degraded
    s.sensors(0.22, True, True, True)
    assert "vo" not in s.degraded and s.stop is None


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
