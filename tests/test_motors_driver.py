"""The async CiA 402 master (drivers/motors.py) against firmware_sim's drives, virtual bus."""

from __future__ import annotations

import asyncio
import struct
import time
import uuid
from collections.abc import Awaitable, Callable
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from drivers import cia402
from drivers.motors import MotorController, MotorError, MotorFeedback
from firmware_sim.drives import MotorNodes
from rover_hil import config

pytestmark = pytest.mark.timeout(60)
EDS = Path(__file__).resolve().parent.parent / "config" / "drives.eds"


def run(
    body: Callable[[MotorController, MotorNodes, config.Config], Awaitable[None]],
    overrides: list[str] = (),  # type: ignore[assignment]
    before_start: Callable[[MotorNodes], None] | None = None,
    start: bool = True,
) -> None:
    cfg = config.load(overrides=list(overrides))
    channel = f"mc-{uuid.uuid4().hex}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    drives = MotorNodes(sim_bus, cfg, EDS)
    drives.start()
    if before_start:
        before_start(drives)
    mc = MotorController(cfg, bus, EDS)

    async def main() -> None:
        try:
            if start:
                await mc.start()
            await body(mc, drives, cfg)
        finally:
            await mc.close()

    try:
        asyncio.run(main())
    finally:
        drives.stop()
        bus.shutdown()
        sim_bus.shutdown()


async def cycles(mc: MotorController, n: int, timeout: float = 0.2) -> MotorFeedback:
    fb = mc.feedback()
    for _ in range(n):
        mc.sync()
        fb = await mc.wait_feedback(timeout)
    return fb


def test_boot_configure_enable_and_stream() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        events = mc.drain_events()
        assert {e.node_id for e in events if e.kind == "boot_up"} == set(range(1, 9))
        for nid in range(1, 9):
            assert drives.state(nid) is cia402.State.OPERATION_ENABLED
            assert drives.nmt_state(nid) == "OPERATIONAL"
            assert mc.identity(nid)[3] == nid  # serial number from 0x1018
        steer = np.radians([10.0, -5.0, 5.0, -10.0])
        rate = np.array([1.0, 1.2, 1.4, 1.6])
        mc.set_targets(steer, rate)
        fb = await cycles(mc, 60)
        assert all(fb.fresh.values())
        assert set(fb.state.values()) == {"OPERATION ENABLED"}
        np.testing.assert_allclose(fb.wheel_rate_rad_s, rate, atol=1e-3)
        q = 2 * np.pi / (cfg.drives.encoder_counts_per_rev * cfg.drives.steer_gear_ratio)
        np.testing.assert_allclose(fb.steering_rad, steer, atol=q)

    run(body)


def test_targets_are_used_from_the_next_sync_and_clipped_to_limits() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        lim = cfg.rover.limits
        mc.set_targets(np.radians([80.0, 0, 0, 0]), np.array([50.0, 0, 0, 0]))
        assert np.all(drives.wheel_rates_rad_s() == 0)  # nothing moves before the SYNC
        fb = await cycles(mc, 1)
        period = 1.0 / cfg.control.loops.sensor_hz
        assert 0 < fb.wheel_rate_rad_s[0] <= cfg.drives.drive_profile_accel_rad_s2 * period + 1e-3
        fb = await cycles(mc, 100)
        assert fb.wheel_rate_rad_s[0] == pytest.approx(lim.wheel_rate_max_rad_s, abs=1e-3)
        assert np.degrees(fb.steering_rad[0]) == pytest.approx(lim.steering_max_deg, abs=0.01)
        with pytest.raises(ValueError, match="wheel_rate_rad_s"):
            mc.set_targets(np.zeros(4), np.array([0.0, np.nan, 0, 0]))

    run(body)


def test_boot_timeout_names_the_missing_nodes() -> None:
    def drop(drives: MotorNodes) -> None:
        drives.drop_node(3)
        drives.drop_node(6)

    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        with pytest.raises(MotorError) as e:
            await mc.start()
        msg = str(e.value)
        assert "\n" not in msg
        assert "node 3 (drive rear-right)" in msg and "node 6 (steering rear-left)" in msg
        assert "node 1 " not in msg and "0.3 s" in msg

    run(body, ["drives.boot_timeout_s=0.3"], before_start=drop, start=False)


# Waits for what a thread delivers end on the event, or at this safety limit (only a broken
# implementation reaches it): a fixed sleep that a busy host's scheduler can outlast made
# these tests fail at load 12+ on 2 cores.
EVENT_LIMIT_S = 30.0


async def until_event(mc: MotorController, kind: str, node_id: int) -> tuple[float, list]:
    """Poll the master's events until one of `kind` for `node_id` comes: (monotonic time it
    was seen, every event drained meanwhile). Fails at EVENT_LIMIT_S."""
    seen: list = []
    t_end = time.monotonic() + EVENT_LIMIT_S
    while time.monotonic() < t_end:
        seen += mc.drain_events()
        if any(e.kind == kind and e.node_id == node_id for e in seen):
            return time.monotonic(), seen
        await asyncio.sleep(0.02)
    raise AssertionError(f"no {kind} of node {node_id} within {EVENT_LIMIT_S} s: {seen}")


def test_heartbeat_loss_freshness_and_reboot() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        await cycles(mc, 2)
        mc.drain_events()
        drives.drop_node(2)
        t_drop = time.monotonic()  # node 2's last heartbeat was before this
        fb = await cycles(mc, 1, timeout=1.0)  # node 2 is still awaited: the whole 1 s
        assert not fb.fresh[2] and fb.fresh[1]  # stale node visible
        t_lost, events = await until_event(mc, "heartbeat_lost", 2)
        # Never before the consumer time-out after node 2's last heartbeat, which came at
        # most one producer period before the drop (a lower bound holds on any host).
        d = cfg.drives
        assert t_lost - t_drop >= (d.heartbeat_timeout_ms - d.heartbeat_producer_ms) / 1000.0
        lost = [e for e in events if e.kind == "heartbeat_lost"]
        assert [e.node_id for e in lost] == [2] and "node 2" in lost[0].detail
        t0 = time.monotonic()
        fb = await cycles(mc, 1, timeout=10.0)  # node 2 no longer awaited: not the 10 s
        assert time.monotonic() - t0 < 5.0 and not fb.fresh[2] and fb.fresh[3]
        drives.revive_node(2)
        await until_event(mc, "boot_up", 2)  # a fatal event for the run (the supervisor)

    run(body)


def test_emcy_fault_event() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        mc.set_targets(np.zeros(4), np.full(4, 1.0))
        await cycles(mc, 20)
        mc.drain_events()
        drives.emcy(4, 0x2310)
        fb = await cycles(mc, 10)
        assert fb.state[4] == "FAULT"
        ev = mc.drain_events()
        emcy = [e for e in ev if e.kind == "emcy"]
        assert emcy and emcy[0].node_id == 4 and "continuous over-current" in emcy[0].detail
        assert any(e.kind == "fault" and e.node_id == 4 for e in ev)
        mc.set_targets(np.zeros(4), np.full(4, 1.0))
        await cycles(mc, 3)
        assert drives.state(4) is cia402.State.FAULT  # RPDOs do not clear a fault

    run(body)


def test_safe_stop_quick_stops_then_disables() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        mc.set_targets(np.radians([5.0] * 4), np.full(4, 2.0))
        await cycles(mc, 40)
        assert np.all(drives.wheel_rates_rad_s() > 1.9)
        await mc.safe_stop()  # the runtime's loop is not running: safe_stop keeps SYNC going
        for nid in range(1, 9):
            assert drives.state(nid) is cia402.State.SWITCH_ON_DISABLED
        one_count_s = 2 * np.pi / (cfg.drives.encoder_counts_per_rev * cfg.drives.drive_gear_ratio)
        np.testing.assert_allclose(drives.wheel_rates_rad_s(), 0.0, atol=one_count_s)
        assert all(not e.kind == "emcy" for e in mc.drain_events())

    run(body)


def test_master_heartbeat_loss_makes_the_drives_quick_stop() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        mc.set_targets(np.zeros(4), np.full(4, 1.0))
        await cycles(mc, 10)
        # CiA 301: a consumer is armed by the first heartbeat it sees after configuration
        await asyncio.sleep(2 * cfg.drives.master_heartbeat_ms / 1000.0)
        mc.drain_events()
        mc.suspend_heartbeat()
        t_stop = time.monotonic()
        # SYNC goes on (the loop's) until every drive has reacted, or the safety limit.
        fb = await cycles(mc, 1)
        while set(fb.state.values()) != {"SWITCH ON DISABLED"}:
            assert time.monotonic() - t_stop < EVENT_LIMIT_S, fb.state
            await asyncio.sleep(0.02)
            fb = await cycles(mc, 1)
        # Not before the consumer time-out after the master's last heartbeat, which came at
        # most one heartbeat period before t_stop.
        d = cfg.drives
        assert time.monotonic() - t_stop >= (d.heartbeat_timeout_ms - d.master_heartbeat_ms) / 1e3
        fb = await cycles(mc, 20)
        # 0x605A = 2: after the quick stop ramp every drive is in SWITCH ON DISABLED, where
        # no stale "enable operation" can restart it.
        assert set(fb.state.values()) == {"SWITCH ON DISABLED"}
        np.testing.assert_allclose(fb.wheel_rate_rad_s, 0.0, atol=1e-3)
        ev = mc.drain_events()
        hb = {e.node_id for e in ev if e.kind == "emcy" and "heartbeat" in e.detail}
        assert hb == set(range(1, 9))

    run(body)


def test_frame_loss_shows_in_freshness() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        drives.set_frame_loss(0.3, np.random.default_rng(4))
        stale = 0
        for _ in range(20):
            fb = await cycles(mc, 1, timeout=0.02)
            stale += sum(not f for f in fb.fresh.values())
        drives.set_frame_loss(0.0, np.random.default_rng(4))
        assert stale > 0
        fb = await cycles(mc, 1)
        assert all(fb.fresh.values())

    run(body)


def test_frame_loss_shows_in_wheel_freshness_and_stale_nodes() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        fb = await cycles(mc, 1)
        assert fb.wheel_fresh == (True,) * 4 and fb.stale_nodes == []
        drives.drop_node(3)  # drive motor of wheel 3 (rear-right)
        fb = await cycles(mc, 1, timeout=0.05)
        assert fb.stale_nodes == [3]
        assert fb.wheel_fresh == (True, True, False, True)

    run(body)


def test_torque_of_each_node_is_converted_with_its_own_rated_torque() -> None:
    """0x6076 is read per node; a node with a different motor must not be converted with
    the first node's rated torque. The emulated drive keeps encoding per mille of the EDS
    value whatever 0x6076 says, so node 2's reading, decoded with the doubled rated torque
    the master read from it, is twice the physical torque."""
    rated = int(canopen.import_od(str(EDS))[cia402.RATED_TORQUE].default)

    def double_node_2(drives: MotorNodes) -> None:
        drives.by_id[2].node.set_data(cia402.RATED_TORQUE, 0, struct.pack("<I", 2 * rated))

    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        drives.set_load_torque(np.array([0.3, 0.3, 0.3, 0.3]))
        mc.set_targets(np.zeros(4), np.full(4, 1.0))
        fb = await cycles(mc, 40)
        physical = drives.motors.torque.copy()
        assert np.all(np.abs(physical) > 0.05)
        u = cfg.drives
        step = rated / 1000.0 * 1e-3 * u.drive_gear_ratio  # one per mille, wheel side [N m]
        np.testing.assert_allclose(fb.torque_nm[[0, 2, 3]], physical[[0, 2, 3]], atol=step)
        assert fb.torque_nm[1] == pytest.approx(2 * physical[1], abs=2 * step)

    run(body, before_start=double_node_2)


def test_wait_feedback_returns_when_every_answer_came_before_the_wait() -> None:
    """Regression: the answers to a SYNC can all arrive before wait_feedback() is called
    (an in-process simulator is that fast); this once deadlocked on the master's lock."""

    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        for _ in range(5):
            mc.sync()
            deadline = time.monotonic() + 2.0
            while mc._pending > 0 and time.monotonic() < deadline:
                time.sleep(0.001)  # block the loop: the answers land before we wait
            assert mc._pending <= 0
            fb = await asyncio.wait_for(mc.wait_feedback(1.0), 2.0)
            assert all(fb.fresh.values())

    run(body)


def test_malformed_and_unexpected_frames_are_counted_not_fatal() -> None:
    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        intruder = can.Bus(interface="virtual", channel=mc.bus.channel_info.split()[-1])
        try:
            mc.drain_events()
            for _ in range(3):
                intruder.send(
                    can.Message(arbitration_id=0x18A, data=bytes(8), is_extended_id=False)
                )
            intruder.send(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
            intruder.send(can.Message(arbitration_id=0x123, data=b"\xff", is_extended_id=False))
            intruder.send(can.Message(arbitration_id=0x081, data=b"\x10", is_extended_id=False))
            fb = await cycles(mc, 10)
        finally:
            intruder.shutdown()
        assert all(fb.fresh.values())  # the real drives still stream
        assert mc.frame_errors == {
            "unknown_node": 3,
            "short_pdo": 1,
            "unexpected_cob_id": 1,
            "short_emcy": 1,
        }
        kinds = [e.kind for e in mc.drain_events()]
        assert kinds.count("malformed_frame") == 4  # once per COB-ID and kind
        assert not {"bus_error", "bus_off", "emcy"} & set(kinds)

    run(body)


def test_foreign_frames_never_reach_canopen_and_are_counted() -> None:
    """29-bit, remote and FD frames on a shared bus (J1939, vendor tools) are not CANopen:
    an extended 0x701#00 is no boot-up, 0x081 no EMCY, 0x181 no TPDO (issue 18, item 1)."""

    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        intruder = can.Bus(interface="virtual", channel=mc.bus.channel_info.split()[-1])
        try:
            await cycles(mc, 2)
            mc.drain_events()
            for cob, data in ((0x701, b"\x00"), (0x081, bytes([0x10, 0x23, 1, 0, 0, 0, 0, 0]))):
                intruder.send(can.Message(arbitration_id=cob, data=data, is_extended_id=True))
            intruder.send(can.Message(arbitration_id=0x181, data=bytes(6), is_extended_id=True))
            intruder.send(can.Message(arbitration_id=0x000, data=b"\x80\x00", is_extended_id=True))
            intruder.send(
                can.Message(arbitration_id=0x702, is_remote_frame=True, is_extended_id=False)
            )
            intruder.send(
                can.Message(arbitration_id=0x183, data=bytes(6), is_fd=True, is_extended_id=False)
            )
            fb = await cycles(mc, 10)
        finally:
            intruder.shutdown()
        assert all(fb.fresh.values()) and set(fb.state.values()) == {"OPERATION ENABLED"}
        assert {drives.nmt_state(n) for n in range(1, 9)} == {"OPERATIONAL"}  # no 0x80 at all
        assert mc.frame_errors == {"foreign_frame": 6}
        kinds = [e.kind for e in mc.drain_events()]
        assert kinds.count("malformed_frame") == 6
        assert not {"boot_up", "emcy", "state", "fault"} & set(kinds)

    run(body)


def test_the_watchdog_alone_finds_a_lost_heartbeat() -> None:
    """Nothing calls sync() or drain_events() (which check too): the watchdog's timer must
    still find the loss, within the consumer time-out plus its period and slack."""

    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        await cycles(mc, 2)
        mc.drain_events()
        drives.drop_node(3)
        t_end = time.monotonic() + EVENT_LIMIT_S
        while time.monotonic() < t_end:
            if any(e.kind == "heartbeat_lost" and e.node_id == 3 for e in list(mc._events)):
                return
            await asyncio.sleep(0.02)
        raise AssertionError(f"no heartbeat_lost of node 3 within {EVENT_LIMIT_S} s")

    run(body)


def test_wait_received_is_for_a_lockstep_master_only() -> None:
    """A real-time master does not count received frames (no lock per frame for it)."""

    async def body(mc: MotorController, drives: MotorNodes, cfg: config.Config) -> None:
        with pytest.raises(RuntimeError, match="lockstep"):
            await mc.wait_received(1, 0.1)

    run(body, start=False)
