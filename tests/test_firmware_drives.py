"""The eight emulated CiA 402 drives, seen from a bare canopen master on a virtual bus.

Real CANopen frames: the test side is a canopen Network with RemoteNodes (SDO client) plus a
recorder of every raw frame; the drives are firmware_sim.drives.MotorNodes on another Bus
object of the same virtual channel.
"""

from __future__ import annotations

import struct
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers import cia402
from firmware_sim.drives import MotorNodes
from rover_hil import config

pytestmark = pytest.mark.timeout(60)
EDS = Path(__file__).resolve().parent.parent / "config" / "drives.eds"


class Recorder(can.Listener):
    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self.lock:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))

    def take(self, cob: int | None = None) -> list[tuple[float, int, bytes]]:
        with self.lock:
            out = [f for f in self.frames if cob is None or f[1] == cob]
        return out

    def clear(self) -> None:
        with self.lock:
            self.frames.clear()


class Rig:
    def __init__(self, cfg: config.Config) -> None:
        channel = f"fw-{uuid.uuid4().hex}"
        self.cfg = cfg
        self.sim_bus = can.Bus(interface="virtual", channel=channel)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.net = canopen.Network(self.bus)
        self.net.NOTIFIER_CYCLE = 0.05  # recv timeout of the notifier thread: quick shutdown
        self.rec = Recorder()
        self.nodes = {}
        for nid in (*cfg.drives.drive_node_ids, *cfg.drives.steer_node_ids):
            node = canopen.RemoteNode(nid, canopen.import_od(str(EDS), nid))
            node.sdo.RESPONSE_TIMEOUT = 0.2
            self.net.add_node(node)
            self.nodes[nid] = node
        self.net.connect()
        self.net.notifier.add_listener(self.rec)
        self.drives = MotorNodes(self.sim_bus, cfg, EDS)

    def send(self, cob: int, data: bytes) -> None:
        self.net.send_message(cob, data)

    def sync(self) -> None:
        self.send(cia402.SYNC_COB_ID, b"")

    def wait_frames(self, cob: int, n: int, timeout: float = 1.0) -> list:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.rec.take(cob)
            if len(got) >= n:
                return got
            time.sleep(0.002)
        return self.rec.take(cob)

    def sync_and_wait(self, n_tpdos: int) -> None:
        """One SYNC; wait until the drives answered (their SYNC handling is done)."""
        before = len([f for f in self.rec.take() if 0x180 <= f[1] < 0x300])
        self.sync()
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            now = len([f for f in self.rec.take() if 0x180 <= f[1] < 0x300])
            if now - before >= n_tpdos:
                return
            time.sleep(0.001)

    def enable(self, nid: int, mode: int) -> None:
        sdo = self.nodes[nid].sdo
        sdo[cia402.MODES_OF_OPERATION].raw = mode
        for cw in (cia402.CMD_SHUTDOWN, cia402.CMD_SWITCH_ON, cia402.CMD_ENABLE_OPERATION):
            sdo[cia402.CONTROLWORD].raw = cw
        assert cia402.decode_state(sdo[cia402.STATUSWORD].raw) is cia402.State.OPERATION_ENABLED

    def close(self) -> None:
        self.drives.stop()
        self.net.disconnect()
        self.sim_bus.shutdown()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig(config.load())
    r.drives.start()
    yield r
    r.close()


def test_boot_up_frames_and_heartbeat_after_start(rig: Rig) -> None:
    for nid in rig.nodes:
        boot = rig.wait_frames(0x700 + nid, 1)
        assert boot[0][2] == b"\x00"
        assert rig.drives.nmt_state(nid) == "PRE-OPERATIONAL"
        assert rig.drives.state(nid) is cia402.State.SWITCH_ON_DISABLED
    # EDS default 0x1017 = 1000 ms; write 50 ms and heartbeats (state 0x7F) speed up
    rig.nodes[1].sdo[cia402.PRODUCER_HEARTBEAT].raw = 50
    rig.rec.clear()
    hb = rig.wait_frames(0x701, 4, timeout=1.0)
    assert len(hb) >= 4 and all(f[2] == bytes([127]) for f in hb)
    assert hb[3][0] - hb[0][0] < 0.5


def test_sdo_expedited_segmented_and_aborts(rig: Rig) -> None:
    sdo = rig.nodes[3].sdo
    assert sdo[cia402.DEVICE_TYPE].raw & 0xFFFF == 402
    assert sdo[cia402.DEVICE_NAME].raw == "rover-hil emulated CiA 402 servo drive"  # segmented up
    assert sdo[cia402.IDENTITY][4].raw == 3  # serial number per unit
    label = "front-left drive, spare unit #2 from the bench"  # segmented download
    sdo[0x2001].raw = label
    assert sdo[0x2001].raw == label
    assert sdo[cia402.ENCODER_RESOLUTION][1].raw == rig.cfg.drives.encoder_counts_per_rev
    assert (
        sdo[cia402.GEAR_RATIO][1].raw / sdo[cia402.GEAR_RATIO][2].raw
        == rig.cfg.drives.drive_gear_ratio
    )
    with pytest.raises(SdoAbortedError) as e:
        sdo[cia402.MODES_OF_OPERATION].raw = 1  # profile position: not supported (0x6502)
    assert e.value.code == 0x06090030
    with pytest.raises(SdoAbortedError) as e:
        sdo[cia402.STATUSWORD].raw = 0
    assert e.value.code == 0x06010002  # read-only
    with pytest.raises(SdoAbortedError) as e:
        sdo.upload(0x5555, 0)
    assert e.value.code == 0x06020000


def test_nmt_gating_tpdos_only_when_operational(rig: Rig) -> None:
    rig.sync()
    time.sleep(0.05)
    assert [f for f in rig.rec.take() if 0x180 <= f[1] < 0x200] == []  # pre-operational
    rig.send(0, bytes([0x01, 0]))  # NMT start all
    rig.sync()
    tp = rig.wait_frames(0x181, 1)
    assert len(tp) == 1 and len(tp[0][2]) == 6  # EDS default TPDO1 = statusword + position
    sw, _pos = struct.unpack("<Hi", tp[0][2])
    assert cia402.decode_state(sw) is cia402.State.SWITCH_ON_DISABLED
    assert len(rig.wait_frames(0x188, 1)) == 1
    rig.send(0, bytes([0x02, 5]))  # NMT stop node 5: no PDO and no SDO
    rig.rec.clear()
    rig.sync()
    time.sleep(0.05)
    assert rig.rec.take(0x185) == [] and len(rig.rec.take(0x184)) == 1
    with pytest.raises(SdoCommunicationError):
        _ = rig.nodes[5].sdo[cia402.STATUSWORD].raw


def test_pdo_remapping_by_master_is_applied(rig: Rig) -> None:
    node = rig.nodes[2]
    node.tpdo.read()
    tp1 = node.tpdo[1]
    tp1.clear()
    tp1.add_variable(cia402.POSITION_ACTUAL)
    tp1.add_variable(cia402.STATUSWORD)
    tp1.add_variable(cia402.TORQUE_ACTUAL)
    tp1.trans_type = 2  # every second SYNC
    tp1.enabled = True
    tp1.save()
    with pytest.raises(SdoAbortedError) as e:  # mapping while the PDO is valid is refused
        node.sdo[cia402.TPDO_MAP][1].raw = cia402.mapping_entry(cia402.STATUSWORD, 0, 16)
    assert e.value.code == 0x08000022
    node.sdo[cia402.TPDO_COMM + 1][1].raw = cia402.PDO_NOT_VALID | 0x282
    node.sdo[cia402.TPDO_MAP + 1][0].raw = 0
    with pytest.raises(SdoAbortedError) as e:  # objects that cannot be mapped
        node.sdo[cia402.TPDO_MAP + 1][1].raw = cia402.mapping_entry(cia402.DEVICE_NAME, 0, 8)
    assert e.value.code == 0x06040041
    rig.send(0, bytes([0x01, 2]))
    for _ in range(4):
        rig.sync()
        time.sleep(0.01)
    frames = rig.wait_frames(0x182, 2)
    assert len(frames) == 2  # 4 SYNCs, transmission type 2
    pos, sw, torque = struct.unpack("<iHh", frames[0][2])
    assert pos == 0 and torque == 0
    assert cia402.decode_state(sw) is cia402.State.SWITCH_ON_DISABLED


def _map_feedback(rig: Rig, nid: int) -> None:
    """The rover's PDO layout, the EDS default mapping, written over SDO by canopen's own PDO
    configuration (disable, mapping, enable): the drives' remapping rules accept it."""
    node = rig.nodes[nid]
    for pdos in (node.tpdo, node.rpdo):
        pdos.read(from_od=True)
        pdos.save()
    assert [v.index for v in node.tpdo[1].map] == [cia402.STATUSWORD, cia402.POSITION_ACTUAL]
    assert [v.index for v in node.rpdo[1].map] == [cia402.CONTROLWORD, cia402.TARGET_VELOCITY]


def test_rpdo_actuated_on_next_sync_and_velocity_ramps(rig: Rig) -> None:
    cfg = rig.cfg
    u = cia402.units_for(cfg.drives, "drive", 30.0)
    _map_feedback(rig, 1)
    sdo = rig.nodes[1].sdo
    accel = 10.0
    sdo[cia402.PROFILE_ACCEL].raw = int(u.rad_s2_to_counts_s2(accel))
    rig.enable(1, cia402.MODE_PV)
    rig.send(0, bytes([0x01, 1]))
    target = int(u.rad_s_to_counts_s(2.0))
    rig.send(0x201, struct.pack("<Hi", cia402.CMD_ENABLE_OPERATION, target))
    time.sleep(0.02)
    assert sdo[cia402.TARGET_VELOCITY].raw == 0  # synchronous RPDO: not yet actuated
    period = 1.0 / cfg.control.loops.sensor_hz
    rates = []
    for _ in range(15):
        rig.sync_and_wait(2)
        rates.append(u.counts_s_to_rad_s(struct.unpack("<ih", rig.rec.take(0x281)[-1][2])[0]))
    assert sdo[cia402.TARGET_VELOCITY].raw == target
    rates = np.array(rates)
    assert np.all(np.diff(rates) >= -1e-9)
    # profile ramp: never faster than 10 rad/s^2, and it does reach the target
    assert np.all(np.diff(rates) <= accel * period * 1.01)
    assert abs(rates[-1] - 2.0) < 0.02
    assert rig.drives.wheel_rates_rad_s()[0] == pytest.approx(2.0, abs=0.02)
    sw = struct.unpack("<Hi", rig.rec.take(0x181)[-1][2])[0]
    assert sw & cia402.SW_TARGET_REACHED


def test_torque_limit_and_load_torque(rig: Rig) -> None:
    m = rig.cfg.sim.motors
    rig.drives.on_sync = None
    rig.enable(2, cia402.MODE_CSV)
    rig.nodes[2].sdo[cia402.TARGET_VELOCITY].raw = int(
        cia402.units_for(rig.cfg.drives, "drive", 30.0).rad_s_to_counts_s(1.0)
    )
    rig.drives.step(0.5)
    assert rig.drives.wheel_rates_rad_s()[1] == pytest.approx(1.0, abs=1e-3)
    rig.drives.set_load_torque(np.array([0.0, 0.5 * m.drive_torque_max_nm, 0.0, 0.0]))
    rig.drives.step(0.5)
    assert rig.drives.wheel_rates_rad_s()[1] == pytest.approx(1.0, abs=1e-3)  # holds it
    tq = cia402.units_for(rig.cfg.drives, "drive", 30.0).torque_to_nm(
        rig.nodes[2].sdo[cia402.TORQUE_ACTUAL].raw
    )
    assert tq == pytest.approx(0.5 * m.drive_torque_max_nm, rel=0.01)
    rig.drives.set_load_torque(np.array([0.0, 2.0 * m.drive_torque_max_nm, 0.0, 0.0]))
    rig.drives.step(0.05)
    assert rig.drives.wheel_rates_rad_s()[1] < 0.9  # beyond the limit it cannot hold
    assert rig.nodes[2].sdo[cia402.STATUSWORD].raw & cia402.SW_INTERNAL_LIMIT


def test_steering_rate_and_software_limits(rig: Rig) -> None:
    u = cia402.units_for(rig.cfg.drives, "steer", 30.0)
    sdo = rig.nodes[5].sdo
    lim = np.radians(20.0)
    sdo[cia402.SOFTWARE_LIMITS][1].raw = int(u.rad_to_counts(-lim))
    sdo[cia402.SOFTWARE_LIMITS][2].raw = int(u.rad_to_counts(lim))
    rig.enable(5, cia402.MODE_CSP)
    sdo[cia402.TARGET_POSITION].raw = int(u.rad_to_counts(np.radians(45.0)))
    rate = np.radians(rig.cfg.rover.limits.steering_rate_max_deg_s)
    rig.drives.step(0.1)
    assert rig.drives.steering_rad()[0] == pytest.approx(rate * 0.1, rel=0.02)  # slew limit
    rig.drives.step(2.0)
    assert rig.drives.steering_rad()[0] == pytest.approx(lim, abs=1e-4)  # stops at the limit
    assert sdo[cia402.STATUSWORD].raw & cia402.SW_INTERNAL_LIMIT
    assert u.counts_to_rad(sdo[cia402.POSITION_ACTUAL].raw) == pytest.approx(lim, abs=2e-5)


def test_master_heartbeat_loss_quick_stops_within_consumer_time(rig: Rig) -> None:
    # 20 heartbeat intervals: with 200 ms, a busy host that stretched one 50 ms sleep 4x
    # would expire the consumer between two beats and fail the test.
    timeout_ms = 1000
    sdo = rig.nodes[4].sdo
    sdo[cia402.CONSUMER_HEARTBEAT][1].raw = (127 << 16) | timeout_ms
    sdo[cia402.ABORT_CONNECTION].raw = 3  # quick stop
    rig.enable(4, cia402.MODE_PV)
    time.sleep(0.3)
    assert rig.rec.take(0x84) == []  # not armed before the first master heartbeat
    for _ in range(5):
        last = time.monotonic()
        rig.send(0x77F, b"\x05")
        time.sleep(0.05)
    emcy = rig.wait_frames(0x84, 1, timeout=10.0)  # a safety limit, not the expected time
    assert len(emcy) == 1
    code, reg = struct.unpack_from("<HB", emcy[0][2])
    assert code == 0x8130 and reg & 0x10
    assert emcy[0][0] - last >= timeout_ms / 1000.0 - 0.005
    assert rig.drives.state(4) is cia402.State.QUICK_STOP_ACTIVE
    assert rig.drives.state(1) is cia402.State.SWITCH_ON_DISABLED  # no consumer configured


@pytest.mark.parametrize(
    ("option", "after_enable", "at_rest"),
    [
        (2, cia402.State.QUICK_STOP_ACTIVE, cia402.State.SWITCH_ON_DISABLED),
        (6, cia402.State.OPERATION_ENABLED, cia402.State.OPERATION_ENABLED),
    ],
)
def test_quick_stop_option_code_decides_whether_enable_operation_leaves_it(
    rig: Rig, option: int, after_enable: cia402.State, at_rest: cia402.State
) -> None:
    """0x605A = 2 (our default): an "enable operation" that arrives during the quick stop
    ramp (e.g. an RPDO sent before the master saw the stop) cannot restart the wheel, and
    the drive ends in SWITCH ON DISABLED; 6: CiA 402 transition 16 re-enables it."""
    u = cia402.units_for(rig.cfg.drives, "drive", 30.0)
    sdo = rig.nodes[1].sdo
    sdo[cia402.QUICK_STOP_OPTION].raw = option
    rig.enable(1, cia402.MODE_PV)
    sdo[cia402.TARGET_VELOCITY].raw = int(u.rad_s_to_counts_s(2.0))
    rig.drives.step(1.0)
    assert rig.drives.wheel_rates_rad_s()[0] == pytest.approx(2.0, abs=0.02)
    sdo[cia402.CONTROLWORD].raw = cia402.CMD_QUICK_STOP
    rig.drives.step(0.02)  # ramping down: 2 rad/s at 20 rad/s^2 takes 0.1 s
    assert rig.drives.state(1) is cia402.State.QUICK_STOP_ACTIVE
    sdo[cia402.CONTROLWORD].raw = cia402.CMD_ENABLE_OPERATION  # the stale command
    assert rig.drives.state(1) is after_enable
    rig.drives.step(0.5)
    assert rig.drives.state(1) is at_rest
    w = rig.drives.wheel_rates_rad_s()[0]
    assert w == pytest.approx(0.0 if option == 2 else 2.0, abs=0.02)
    assert cia402.decode_state(sdo[cia402.STATUSWORD].raw) is at_rest


def test_emcy_fault_and_fault_reset(rig: Rig) -> None:
    sdo = rig.nodes[3].sdo
    rig.enable(3, cia402.MODE_PV)
    rig.drives.emcy(3, 0x2310)
    em = rig.wait_frames(0x83, 1)
    code, reg = struct.unpack_from("<HB", em[0][2])
    assert (code, reg) == (0x2310, 0x03)
    rig.drives.step(0.02)  # the fault reaction ends once the motor stands
    assert cia402.decode_state(sdo[cia402.STATUSWORD].raw) is cia402.State.FAULT
    assert sdo[cia402.ERROR_CODE].raw == 0x2310 and sdo[cia402.ERROR_REGISTER].raw == 0x03
    sdo[cia402.CONTROLWORD].raw = cia402.CMD_ENABLE_OPERATION  # ignored in FAULT
    assert cia402.decode_state(sdo[cia402.STATUSWORD].raw) is cia402.State.FAULT
    sdo[cia402.CONTROLWORD].raw = cia402.CMD_FAULT_RESET
    assert cia402.decode_state(sdo[cia402.STATUSWORD].raw) is cia402.State.SWITCH_ON_DISABLED
    assert sdo[cia402.ERROR_CODE].raw == 0
    em = rig.wait_frames(0x83, 2)
    assert struct.unpack_from("<H", em[1][2])[0] == 0x0000  # error reset EMCY


def test_drop_and_revive_node(rig: Rig) -> None:
    sdo = rig.nodes[6].sdo
    sdo[cia402.PRODUCER_HEARTBEAT].raw = 50
    rig.enable(6, cia402.MODE_CSP)
    rig.drives.drop_node(6)
    time.sleep(0.05)
    rig.rec.clear()
    time.sleep(0.2)
    assert rig.rec.take(0x706) == []
    with pytest.raises(SdoCommunicationError):
        _ = sdo[cia402.STATUSWORD].raw
    rig.drives.revive_node(6)
    boot = rig.wait_frames(0x706, 1)
    assert boot[0][2] == b"\x00"
    assert rig.drives.nmt_state(6) == "PRE-OPERATIONAL"
    assert cia402.decode_state(sdo[cia402.STATUSWORD].raw) is cia402.State.SWITCH_ON_DISABLED
    assert sdo[cia402.PRODUCER_HEARTBEAT].raw == 1000  # back to the EDS default: needs re-config
    assert sdo[cia402.MODES_DISPLAY].raw == 0


def test_nmt_reset_node_boots_again_with_defaults(rig: Rig) -> None:
    sdo = rig.nodes[7].sdo
    sdo[cia402.PRODUCER_HEARTBEAT].raw = 50
    rig.enable(7, cia402.MODE_CSP)
    rig.rec.clear()
    rig.send(0, bytes([0x81, 7]))
    boot = rig.wait_frames(0x707, 1)
    assert boot[0][2] == b"\x00"
    assert cia402.decode_state(sdo[cia402.STATUSWORD].raw) is cia402.State.SWITCH_ON_DISABLED
    assert sdo[cia402.PRODUCER_HEARTBEAT].raw == 1000


def test_frame_loss(rig: Rig) -> None:
    rig.send(0, bytes([0x01, 0]))
    rig.drives.set_frame_loss(0.5, np.random.default_rng(1))
    for _ in range(40):
        rig.sync()
        time.sleep(0.003)
    time.sleep(0.05)
    got = len([f for f in rig.rec.take() if 0x181 <= f[1] <= 0x188])
    # each TPDO needs its SYNC through (p = 0.5) and itself through (p = 0.5): 25 % of 320
    assert 40 < got < 130
    rig.drives.set_frame_loss(0.0, np.random.default_rng(1))
    rig.rec.clear()
    rig.sync_and_wait(8)
    assert len([f for f in rig.rec.take() if 0x181 <= f[1] <= 0x188]) == 8


def test_on_sync_is_called_before_tpdos_are_sampled(rig: Rig) -> None:
    u = cia402.units_for(rig.cfg.drives, "drive", 30.0)
    _map_feedback(rig, 1)
    rig.send(0, bytes([0x01, 1]))
    calls = []

    def on_sync() -> None:  # stands in for the simulator: moves the wheel by hand
        calls.append(time.monotonic())
        rig.drives.motors.theta[0] = 0.01 * len(calls)

    rig.drives.on_sync = on_sync
    for _ in range(3):
        rig.sync_and_wait(2)
    positions = [struct.unpack("<Hi", f[2])[1] for f in rig.rec.take(0x181)]
    assert len(calls) == 3
    assert positions == [int(u.rad_to_counts(0.01 * k)) for k in (1, 2, 3)]
