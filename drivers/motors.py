"""Async CiA 402 master for the rover's eight motors (canopen over any python-can bus).

Boot: wait for boot-up or heartbeat of every node (NMT reset communication first, so every
live node answers with a boot-up), read identity and units, configure over SDO (mode,
heartbeat producer/consumer, 0x6007, limits, PDO maps), NMT start, walk CiA 402 to
OPERATION ENABLED. The walk uses SDO controlword writes, not canopen's BaseNode402: that
never sends a SYNC-type controlword RPDO before it is started and would time out. NMT and
SYNC frames come from canopen's NMT master and SyncProducer.

Cycle: `sync()` sends ONE SYNC (the runtime's 50 Hz loop is the SYNC timer); the drives
answer with their TPDOs (statusword, position, velocity, torque); `wait_feedback()` returns
once every enabled node answered the latest SYNC. `set_targets()` sends each node's RPDO
(controlword, target) which the drives actuate on the next SYNC. The PDO layout is the EDS's
default mapping (config/drives.eds), read once here and written to every drive at boot; the
frames are packed and unpacked here (canopen's PDO objects cost too much per SYNC).

Supervision: heartbeat consumer per node on the wall clock, EMCY decoded to names, bus
errors and bus-off, boot-ups, state changes: MotorEvent objects for the safety supervisor.

Threads: canopen's Notifier thread runs the frame callbacks; they only update small state
under a lock and wake the event loop once per SYNC cycle. In lockstep on the in-process bus
(drivers/can_inprocess.py) they run in the thread that sent the frame instead: the drives
answer a SYNC, and these callbacks handle the answers, before sync() returns. Blocking SDO
transfers run in worker threads (asyncio.to_thread), one per node in parallel.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
import numpy as np
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers import cia402
from drivers.can_bus import PeriodicFrames, connect_network, disconnect_network, gate_canopen
from drivers.eds import load_od
from drivers.thread_waiters import KEEP_WAITING, ThreadWaiters
from rover_hil.config import Config
from rover_hil.sections import WHEEL_NAMES

log = logging.getLogger(__name__)

DEFAULT_EDS = Path(__file__).resolve().parent.parent / "config" / "drives.eds"
STALL_CREDIT_MIN_S = 0.05  # a heartbeat check later than this counts as our own stall
WATCHDOG_PERIOD_S = 0.02  # heartbeat timeout check; detection latency <= this + the slack
WATCHDOG_SLACK_S = 0.005  # the watchdog's check after the latest one, whoever made it
STATE_POLL_S = 0.005  # statusword polling during the CiA 402 walk
CAN_ERR_BUSOFF = 0x040  # SocketCAN error class bit in an error frame's ID
# The TPDO objects the feedback needs (each lands on _Node.sw, .pos, .vel, .torque).
_FEEDBACK = (
    cia402.STATUSWORD,
    cia402.POSITION_ACTUAL,
    cia402.VELOCITY_ACTUAL,
    cia402.TORQUE_ACTUAL,
)
_COUNTED = -1  # _Node.tpdos_received once the node's answer to the latest SYNC is complete


_STATE_NAMES: dict[int, str] = {}  # statusword -> its state's name (at most 2**16 entries)


def _state_name(sw: int) -> str:
    """The name of the CiA 402 state a statusword shows, decoded once per statusword: the
    feedback names eight of them every SYNC, nearly always the same ones."""
    name = _STATE_NAMES.get(sw)
    if name is None:
        st = cia402.decode_state(sw)
        name = _STATE_NAMES[sw] = st.value if st else f"UNDEFINED 0x{sw:04X}"
    return name


class MotorError(Exception):
    """A motor node or bus failure; the message is one line naming the node and the object."""


@dataclass(frozen=True)
class MotorFeedback:
    steering_rad: np.ndarray  # (4,) steering angles, wheel order
    wheel_rate_rad_s: np.ndarray  # (4,)
    torque_nm: np.ndarray  # (4,) drive motors, wheel side
    steering_rate_rad_s: np.ndarray  # (4,)
    statusword: dict[int, int]
    state: dict[int, str]
    fresh: dict[int, bool]  # the node answered the latest SYNC
    # Per wheel: its drive and its steering node both answered the latest SYNC. A stale
    # wheel's values above are the last ones its nodes sent.
    wheel_fresh: tuple[bool, bool, bool, bool] = (True, True, True, True)

    @property
    def stale_nodes(self) -> list[int]:
        """The nodes that did not answer the latest SYNC, in node order."""
        return sorted(n for n, ok in self.fresh.items() if not ok)


@dataclass(frozen=True)
class MotorEvent:
    kind: str  # heartbeat_lost, emcy, emcy_reset, bus_error, bus_off, boot_up, fault, state,
    # malformed_frame
    node_id: int | None
    detail: str
    wall_time: float  # time.time()


class _Node:
    """Master-side view of one motor node (a wheel drive or a steering motor controller)."""

    def __init__(
        self, nid: int, kind: str, wheel: int, remote: canopen.RemoteNode, mode: int, eds: str
    ) -> None:
        self.id = nid
        self.kind = kind
        self.wheel = wheel
        self.remote = remote
        where = f"{Path(eds).name} for {self.name}"
        self.tpdos, self.rpdos, self.rpdo = _layout(remote.object_dictionary, mode, where)
        self.all_tpdos = (1 << len(self.tpdos)) - 1  # tpdos_received of a complete answer
        self.cw_first = self.rpdo.indices[0] == cia402.CONTROLWORD
        self.units: cia402.Units | None = None
        self.cw = cia402.CMD_DISABLE_VOLTAGE  # the controlword every RPDO carries
        self.sw = 0
        self.state: cia402.State | None = None
        self.pos = self.vel = self.torque = 0
        self.tpdos_received = 0  # bit k: TPDO k+1 received since the latest SYNC
        self.node_sync = 0  # the SYNC the latest complete answer belongs to
        self.hb_last: float | None = None
        self.nmt_state: int | None = None
        self.present = False
        self.booted = False
        self.lost = False
        self.active = False  # configured, started, enabled: expected to answer SYNCs
        self.identity: tuple[int, int, int, int] | None = None

    @property
    def name(self) -> str:
        motor = "drive" if self.kind == "drive" else "steering"
        return f"node {self.id} ({motor} {WHEEL_NAMES[self.wheel]})"


def _layout(
    od: canopen.ObjectDictionary, mode: int, eds: str
) -> tuple[list[cia402.PdoLayout], list[cia402.PdoLayout], cia402.PdoLayout]:
    """The node's PDOs from the EDS's default mapping: the valid TPDOs (every SYNC; together
    they carry the feedback), every RPDO, and the one RPDO that carries the controlword and
    the target of `mode` (the master makes it valid and the others invalid)."""
    value = cia402.eds_value(od)
    tpdos = [t for t in cia402.pdo_layouts(od, value, transmit=True) if t.valid]
    rpdos = cia402.pdo_layouts(od, value, transmit=False)
    mapped = {i for t in tpdos for i in t.indices}
    missing = [f"0x{i:04X}" for i in _FEEDBACK if i not in mapped]
    if missing:
        raise MotorError(f"{eds}: no valid TPDO maps {', '.join(missing)} (feedback needs it)")
    for t in tpdos:
        if t.trans_type != cia402.SYNC_TRANSMISSION:
            raise MotorError(f"{eds}: TPDO{t.number} transmission type {t.trans_type}, not 1")
    target = cia402.TARGET_VELOCITY if mode in cia402.VELOCITY_MODES else cia402.TARGET_POSITION
    for r in rpdos:
        if sorted(r.indices) == sorted((cia402.CONTROLWORD, target)) and r.trans_type <= 240:
            return tpdos, rpdos, r
    raise MotorError(
        f"{eds}: no synchronous RPDO maps exactly 0x6040 and 0x{target:04X} (mode {mode})"
    )


# What a drive of ours may send: EMCY, TPDO1-4, SDO response, heartbeat (function codes of
# the CiA 301 predefined connection set, COB-ID >> 7).
_FROM_DRIVE = frozenset(
    base >> 7
    for base in (
        cia402.EMCY_BASE,
        *cia402.PREDEFINED_TPDO_BASE,
        cia402.SDO_RESPONSE_BASE,
        cia402.HEARTBEAT_BASE,
    )
)


class _ErrorListener(can.Listener):
    """Error frames become bus events; frames nobody on our bus should send (unknown node,
    unexpected COB-ID) are counted and reported once per COB-ID, never fatal."""

    def __init__(self, master: MotorController) -> None:
        self.master = master
        # The TPDO COB-IDs of our nodes (16 frames per SYNC): the checks below find nothing
        # in a classic frame of one of them, whatever its data, so they are not made.
        self._tpdo_cobs = frozenset(
            base + node for base in cia402.PREDEFINED_TPDO_BASE for node in master.nodes
        )

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id in self._tpdo_cobs and not (
            msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame or msg.is_fd
        ):
            return
        if msg.is_error_frame:
            kind = "bus_off" if msg.arbitration_id & CAN_ERR_BUSOFF else "bus_error"
            self.master._emit(kind, None, f"error frame 0x{msg.arbitration_id:X} {msg.data.hex()}")
            return
        if not msg.is_rx:
            return  # our own transmissions (receive_own_messages)
        if msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
            # Never reaches canopen (drivers/can_bus.gate_canopen): J1939 or vendor traffic
            # on a shared bus, or a master of another kind. Counted, not acted on.
            what = "29-bit" if msg.is_extended_id else ("remote" if msg.is_remote_frame else "FD")
            self.master._malformed("foreign_frame", msg.arbitration_id, f"{what} frame ignored")
            return
        cob = msg.arbitration_id
        func, node = cob >> 7, cob & 0x7F
        if func in _FROM_DRIVE and node != 0:
            if node not in self.master.nodes:
                self.master._malformed("unknown_node", cob, f"from node {node}, not one of ours")
            elif func == 0x1 and len(msg.data) != 8:
                # Checked here: canopen's own EMCY consumer raises on it before ours runs.
                self.master._malformed("short_emcy", cob, f"EMCY has {len(msg.data)} bytes, not 8")
            elif func == 0xE and len(msg.data) != 1:
                self.master._malformed("bad_heartbeat", cob, f"heartbeat has {len(msg.data)} bytes")
        elif cob not in (cia402.SYNC_COB_ID, cia402.NMT_COB_ID):
            self.master._malformed("unexpected_cob_id", cob, "no drive sends this")

    __call__ = on_message_received  # what the Notifier calls: one Python call fewer a frame

    def on_error(self, exc: Exception) -> None:
        self.master._emit("bus_error", None, f"receive failed: {exc}")


class _ReceivedCounter(can.Listener):
    """Counts the frames of the other nodes, after canopen's dispatch (the gate comes first
    and never raises): once counted, a frame's callbacks have run (wait_received). In the
    Notifier's listeners from its start: frames already queued when it starts count too."""

    def __init__(self, master: MotorController) -> None:
        self.master = master

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_rx:
            # the master's count, in place (a call fewer on every frame of the other nodes)
            m = self.master
            with m._lock:
                m._received += 1
                wake = m._received >= m._received_target
            if wake:
                m._waiters.wake_all()

    __call__ = on_message_received


class MotorController:
    """The CANopen master of the eight motor nodes of config/drives.yaml."""

    def __init__(
        self,
        cfg: Config,
        bus: can.BusABC,
        eds_path: Path | None = None,
        *,
        sync_clock: bool = False,
    ) -> None:
        """`bus`: opened by its owner (rover_hil/backends.py), who also shuts it down.
        `sync_clock` (a lockstep far end): the heartbeats, ours and the nodes', go by
        simulated time, SYNCs sent x the SYNC period (the sensor loop's); False: the wall
        clock, as on the rover."""
        self.cfg = cfg
        d = cfg.drives
        self._sync_clock = sync_clock
        self._sync_period_s = 1.0 / cfg.control.loops.sensor_hz
        self._beat_due: float | None = None  # sync_clock: when our next heartbeat is due
        self.bus = bus
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05  # recv timeout of the notifier thread: quick close()
        gate_canopen(self.network)  # 29-bit, remote, FD frames: _ErrorListener counts them
        if sync_clock:  # only lockstep waits on the count (wait_received): no lock per frame else
            self.network.listeners.append(_ReceivedCounter(self))
        eds = str(eds_path or DEFAULT_EDS)
        self.nodes: dict[int, _Node] = {}
        for kind, ids in (("drive", d.drive_node_ids), ("steer", d.steer_node_ids)):
            mode = d.drive_mode if kind == "drive" else d.steer_mode
            for wheel, nid in enumerate(ids):
                remote = canopen.RemoteNode(nid, load_od(eds, nid))
                remote.sdo.RESPONSE_TIMEOUT = d.sdo_timeout_s
                self.network.add_node(remote)
                self.nodes[nid] = _Node(nid, kind, wheel, remote, mode, eds)
        self._drive_nodes = [self.nodes[n] for n in d.drive_node_ids]
        # feedback(): whether the drives' Units agree, for the Units objects (by id) it was
        # found for (a dataclass comparison of four Units every cycle otherwise)
        self._torque_units_key: tuple[int, ...] = ()
        self._torque_units_held: list[cia402.Units] = []
        self._torque_units_agree = False
        self._steer_nodes = [self.nodes[n] for n in d.steer_node_ids]
        self._lock = threading.Lock()
        self._events: collections.deque[MotorEvent] = collections.deque()
        # TPDO COB-ID -> (node, its tpdos_received bit, codec, then the slot of the statusword,
        # position, velocity and torque in the unpacked values, -1 if not in this TPDO)
        self._tpdo: dict[int, tuple] = {}
        self._sync_count = 0
        self._pending = 0
        self._waiters = ThreadWaiters(self._lock)  # wait_feedback(), wait_received()
        self._received = 0  # frames from the other nodes since the bus was opened
        self._received_target = float("inf")  # wait_received(): wake the waiter at this count
        self._last_sync_time = 0.0
        self._beats: PeriodicFrames | None = None
        self._hb_task = None  # the heartbeat's task (PeriodicFrames.add)
        # The heartbeat watchdog: a timer WATCHDOG_PERIOD_S after the latest check, whoever
        # made it (sync() and drain_events() check every cycle), on this loop and thread.
        self._watch_loop: asyncio.AbstractEventLoop | None = None
        self._watch_thread: int | None = None
        self._watch_timer: asyncio.TimerHandle | None = None
        self._connected = False
        self._in_sender = False  # frames dispatched in the sending thread (connect_network)
        self._extra_listeners: list[can.Listener] = []
        self.frame_errors: dict[str, int] = {}  # malformed / unexpected frames by kind
        self._malformed_seen: set[tuple[str, int]] = set()
        self._last_check = 0.0
        self._hb_timeout_s = d.heartbeat_timeout_ms / 1000.0
        self._limits = cfg.rover.limits

    # ----------------------------------------------------------------- boot
    async def start(self) -> None:
        """Boot, configure and enable all eight drives; MotorError on any failure."""
        d = self.cfg.drives
        self._connect()
        self.network.nmt.send_command(0x82)  # reset communication, all nodes (node id 0)
        deadline = time.monotonic() + d.boot_timeout_s
        while time.monotonic() < deadline:
            if all(n.present for n in self.nodes.values()):
                break
            await asyncio.sleep(0.01)
        missing = [n for n in self.nodes.values() if not n.present]
        if missing:
            names = ", ".join(n.name for n in missing)
            raise MotorError(
                f"boot: no boot-up or heartbeat within {d.boot_timeout_s:g} s from {names}"
            )
        if self._sync_clock:
            self._beat_due = 0.0  # the first with the first SYNC, then by simulated time
        else:
            # The master's heartbeat (state OPERATIONAL) every master_heartbeat_ms: a timer
            # thread, sync() sending a beat that thread is late with (never both: one
            # schedule); on SocketCAN the kernel's timer from the first beat on.
            self._beats = PeriodicFrames(self._send_frame, name="master-heartbeat", bus=self.bus)
            self._hb_task = self._beats.add(
                cia402.HEARTBEAT_BASE + d.master_node_id, b"\x05", d.master_heartbeat_ms / 1000.0
            )
        if self._in_sender:
            # Each SDO is answered in the requesting thread: no bus wait to overlap, and eight
            # threads would only contend for the bus's dispatch lock; a thread hop per step
            # cost more than the steps under load (docs/PERFORMANCE.md, "Start-up and
            # shut-down waits"). Node by node in drives.yaml order, in one worker thread;
            # the first failure ends the bring-up.
            await asyncio.to_thread(self._bring_up_in_turn)
        else:
            await asyncio.gather(*(self._bring_up(n) for n in self.nodes.values()))
        if not self._sync_clock:  # on simulated time sync() and drain_events() check
            self._watch_loop = asyncio.get_running_loop()
            self._watch_thread = threading.get_ident()
            self._check_heartbeats()  # arms the watchdog

    async def _bring_up(self, n: _Node) -> None:
        await asyncio.to_thread(self._configure, n)
        n.remote.nmt.send_command(0x01)  # NMT start
        await asyncio.to_thread(self._enable, n)
        self._activated(n)

    def _bring_up_in_turn(self) -> None:
        for n in self.nodes.values():
            self._configure(n)
            n.remote.nmt.send_command(0x01)  # NMT start
            self._enable(n)
            self._activated(n)

    def _activated(self, n: _Node) -> None:
        with self._lock:
            n.booted = False
            n.active = True
        self._send_rpdo(n, 0)  # prime RPDO1: controlword as walked, zero target

    def _configure(self, n: _Node) -> None:
        d = self.cfg.drives
        devtype = self._read(n, cia402.DEVICE_TYPE, 0, "device type")
        if devtype & 0xFFFF != cia402.DEVICE_PROFILE_402:
            raise MotorError(f"{n.name}: 0x1000 device type 0x{devtype:08X} is not CiA 402")
        n.identity = tuple(self._read(n, cia402.IDENTITY, k, "identity") for k in (1, 2, 3, 4))
        cpr = self._read(n, cia402.ENCODER_RESOLUTION, 1, "encoder increments")
        revs = self._read(n, cia402.ENCODER_RESOLUTION, 2, "motor revolutions")
        g_motor = self._read(n, cia402.GEAR_RATIO, 1, "gear motor revolutions")
        g_shaft = self._read(n, cia402.GEAR_RATIO, 2, "gear shaft revolutions")
        gear = d.drive_gear_ratio if n.kind == "drive" else d.steer_gear_ratio
        if revs == 0 or g_shaft == 0 or cpr / revs != d.encoder_counts_per_rev:
            raise MotorError(
                f"{n.name}: 0x608F encoder resolution {cpr}/{revs} != drives.yaml "
                f"encoder_counts_per_rev {d.encoder_counts_per_rev}"
            )
        if abs(g_motor / g_shaft - gear) > 1e-6 * gear:
            raise MotorError(
                f"{n.name}: 0x6091 gear ratio {g_motor}/{g_shaft} != drives.yaml {gear:g}"
            )
        rated = self._read(n, cia402.RATED_TORQUE, 0, "motor rated torque")
        if rated <= 0:
            raise MotorError(f"{n.name}: 0x6076 motor rated torque is 0")
        u = cia402.units_for(d, n.kind, float(rated))
        n.units = u
        w = self._write
        w(n, cia402.PRODUCER_HEARTBEAT, 0, d.heartbeat_producer_ms, "producer heartbeat time")
        w(n, cia402.CONSUMER_HEARTBEAT, 1, (d.master_node_id << 16) | d.heartbeat_timeout_ms,
          "consumer heartbeat time")  # fmt: skip
        w(n, cia402.ABORT_CONNECTION, 0, d.abort_connection_option, "abort connection option")
        mode = d.drive_mode if n.kind == "drive" else d.steer_mode
        w(n, cia402.MODES_OF_OPERATION, 0, mode, "modes of operation")
        shown = self._read(n, cia402.MODES_DISPLAY, 0, "modes of operation display")
        if shown != mode:
            raise MotorError(f"{n.name}: 0x6061 shows mode {shown}, 0x6060 was set to {mode}")
        qs = int(u.rad_s2_to_counts_s2(d.quick_stop_decel_rad_s2))
        w(n, cia402.QUICK_STOP_DECEL, 0, qs, "quick stop deceleration")
        w(n, cia402.QUICK_STOP_OPTION, 0, d.quick_stop_option_code, "quick stop option code")
        if n.kind == "drive":
            vmax = int(u.rad_s_to_counts_s(self._limits.wheel_rate_max_rad_s))
            acc = int(u.rad_s2_to_counts_s2(d.drive_profile_accel_rad_s2))
            w(n, cia402.MAX_PROFILE_VELOCITY, 0, vmax, "max profile velocity")
            w(n, cia402.PROFILE_ACCEL, 0, acc, "profile acceleration")
            w(n, cia402.PROFILE_DECEL, 0, acc, "profile deceleration")
            w(n, cia402.TARGET_VELOCITY, 0, 0, "target velocity")
        else:
            vmax = int(u.rad_s_to_counts_s(np.radians(self._limits.steering_rate_max_deg_s)))
            lim = int(u.rad_to_counts(np.radians(self._limits.steering_max_deg)))
            w(n, cia402.MAX_PROFILE_VELOCITY, 0, vmax, "max profile velocity")
            w(n, cia402.SOFTWARE_LIMITS, 1, -lim, "min position limit")
            w(n, cia402.SOFTWARE_LIMITS, 2, lim, "max position limit")
            w(n, cia402.TARGET_POSITION, 0, 0, "target position")
        for t in n.tpdos:
            self._map_pdo(n, t, cia402.PDO_NO_RTR)
        for rp in n.rpdos:
            if rp is n.rpdo:
                self._map_pdo(n, rp, 0)
            else:  # the set-point PDO of the other mode: off
                w(n, rp.comm, 1, cia402.PDO_NOT_VALID | rp.cob_id, f"RPDO{rp.number} COB-ID (off)")
        with self._lock:
            for bit, t in enumerate(n.tpdos):
                slots = tuple(t.indices.index(i) if i in t.indices else -1 for i in _FEEDBACK)
                self._tpdo[t.cob_id] = (n, 1 << bit, t.codec, *slots)

    def _map_pdo(self, n: _Node, pdo: cia402.PdoLayout, flags: int) -> None:
        """CiA 301's procedure: PDO invalid, mapping count 0, entries, count, PDO valid."""
        w = self._write
        name = f"0x{pdo.comm:04X}"
        w(n, pdo.comm, 1, cia402.PDO_NOT_VALID | flags | pdo.cob_id, f"{name} COB-ID (disable)")
        w(n, pdo.comm, 2, pdo.trans_type, f"{name} transmission type")
        w(n, pdo.mapping, 0, 0, f"0x{pdo.mapping:04X} number of entries")
        for k, (index, sub, bits) in enumerate(pdo.entries, start=1):
            w(
                n,
                pdo.mapping,
                k,
                cia402.mapping_entry(index, sub, bits),
                f"0x{pdo.mapping:04X} entry {k}",
            )
        w(n, pdo.mapping, 0, len(pdo.entries), f"0x{pdo.mapping:04X} number of entries")
        w(n, pdo.comm, 1, flags | pdo.cob_id, f"{name} COB-ID (enable)")

    def _sdo_var(self, n: _Node, index: int, sub: int) -> canopen.variable.Variable:
        obj = n.remote.sdo[index]
        return obj[sub] if not isinstance(obj.od, canopen.objectdictionary.ODVariable) else obj

    def _read(self, n: _Node, index: int, sub: int, what: str) -> int:
        try:
            return self._sdo_var(n, index, sub).raw
        except (SdoAbortedError, SdoCommunicationError, KeyError) as e:
            raise MotorError(f"{n.name}: SDO read 0x{index:04X}:{sub} {what} failed: {e}") from None

    def _write(self, n: _Node, index: int, sub: int, value: int, what: str) -> None:
        try:
            self._sdo_var(n, index, sub).raw = value
        except (SdoAbortedError, SdoCommunicationError, KeyError) as e:
            raise MotorError(
                f"{n.name}: SDO write 0x{index:04X}:{sub} {what} = {value} failed: {e}"
            ) from None

    # ----------------------------------------------------------------- CiA 402 walk
    def _state_now(self, n: _Node) -> cia402.State | None:
        return cia402.decode_state(self._read(n, cia402.STATUSWORD, 0, "statusword"))

    def _command(
        self, n: _Node, cw: int, expect: cia402.State, what: str, also: cia402.State | None = None
    ) -> None:
        """Write a controlword; wait until 0x6041 shows `expect` (or `also`)."""
        self._write(n, cia402.CONTROLWORD, 0, cw, f"controlword ({what})")
        n.cw = cw
        deadline = time.monotonic() + self.cfg.drives.state_timeout_s
        while True:
            state = self._state_now(n)
            if state is expect or (also is not None and state is also):
                return
            if time.monotonic() > deadline:
                shown = state.value if state else "an undefined state"
                raise MotorError(
                    f"{n.name}: 0x6041 statusword shows {shown} after {what}, "
                    f"expected {expect.value}"
                )
            time.sleep(STATE_POLL_S)

    def _enable(self, n: _Node) -> None:
        S = cia402.State
        state = self._state_now(n)
        if state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            self._fault_reset(n)
            state = S.SWITCH_ON_DISABLED
        if state is S.OPERATION_ENABLED:
            n.cw = cia402.CMD_ENABLE_OPERATION
            return
        if state is S.QUICK_STOP_ACTIVE:
            self._command(n, cia402.CMD_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, "disable voltage")
            state = S.SWITCH_ON_DISABLED
        if state is S.SWITCH_ON_DISABLED:
            self._command(n, cia402.CMD_SHUTDOWN, S.READY_TO_SWITCH_ON, "shutdown")
            state = S.READY_TO_SWITCH_ON
        if state is S.READY_TO_SWITCH_ON:
            self._command(n, cia402.CMD_SWITCH_ON, S.SWITCHED_ON, "switch on")
        self._command(n, cia402.CMD_ENABLE_OPERATION, S.OPERATION_ENABLED, "enable operation")

    def _fault_reset(self, n: _Node) -> None:
        self._write(
            n, cia402.CONTROLWORD, 0, cia402.CMD_DISABLE_VOLTAGE, "controlword (before reset)"
        )
        self._command(n, cia402.CMD_FAULT_RESET, cia402.State.SWITCH_ON_DISABLED, "fault reset")
        n.cw = cia402.CMD_DISABLE_VOLTAGE

    async def enable(self, node_id: int) -> None:
        """Walk one node to OPERATION ENABLED (e.g. after a quick stop)."""
        n = self._node(node_id)
        await asyncio.to_thread(self._enable, n)
        with self._lock:
            n.active = True

    # ----------------------------------------------------------------- cycle
    def sync(self) -> None:
        """Transmit one SYNC now; the TPDOs answering it are collected for wait_feedback()."""
        self._check_heartbeats()
        with self._lock:
            self._sync_count += 1
            pending = 0
            for n in self.nodes.values():
                n.tpdos_received = 0
                pending += n.active
            self._pending = pending
            sim_now = self._sync_count * self._sync_period_s
        self._last_sync_time = now = time.monotonic()
        if self._beat_due is not None and sim_now >= self._beat_due - 1e-9:
            # sync_clock: our heartbeat by simulated time, before the SYNC (the drives check
            # it on the SYNC)
            d = self.cfg.drives
            self._send_frame(cia402.HEARTBEAT_BASE + d.master_node_id, b"\x05")
            self._beat_due = sim_now + d.master_heartbeat_ms / 1000.0
        try:
            self.network.sync.transmit()
        except can.CanError as e:
            self._emit("bus_error", None, f"send SYNC 0x{cia402.SYNC_COB_ID:03X} failed: {e}")
        # A heartbeat the timer thread is late with goes out here: a busy host starves that
        # thread beyond the drives' heartbeat timeout (docs/protocol.md, Heartbeat). One
        # schedule: the period stays what master_heartbeat_ms says.
        if self._beats is not None:
            self._beats.poll_late(now)

    async def wait_feedback(self, timeout_s: float) -> MotorFeedback:
        """Feedback once every enabled node answered the latest SYNC, or at the timeout."""
        await self._waiters.wait(lambda: True if self._pending <= 0 else KEEP_WAITING, timeout_s)
        return self.feedback()  # takes the lock itself

    @property
    def sync_count(self) -> int:
        """SYNC frames sent so far (the number of the latest)."""
        with self._lock:
            return self._sync_count

    async def wait_received(self, n_frames: int, limit_s: float) -> MotorFeedback | None:
        """Lockstep: feedback once `n_frames` frames from the other nodes have arrived and
        been handled since this master's bus was opened (a lockstep far end says how many it
        sent: rover_io.CycleMark), None if they have not after `limit_s` (a safety limit,
        not a cycle time: the caller ends the run). One waiter at a time (the sensor loop).
        Only with sync_clock: the frames are counted for a lockstep far end only."""
        if not self._sync_clock:
            raise RuntimeError("wait_received: a lockstep (sync_clock) master only")

        def check() -> bool:
            if self._received >= n_frames:
                self._received_target = float("inf")
                return True
            self._received_target = n_frames  # the receive thread wakes us there, not before
            return KEEP_WAITING

        done = await self._waiters.wait(check, limit_s)
        return self.feedback() if done else None

    def feedback(self) -> MotorFeedback:
        dn, sn = self._drive_nodes, self._steer_nodes
        with self._lock:
            count = self._sync_count
            statusword: dict[int, int] = {}
            fresh: dict[int, bool] = {}
            for n in self.nodes.values():
                statusword[n.id] = n.sw
                fresh[n.id] = n.node_sync == count
            steer_pos, steer_vel = [n.pos for n in sn], [n.vel for n in sn]
            wheel_vel, torque = [n.vel for n in dn], [n.torque for n in dn]
        du, su = self._units(dn), self._units(sn)
        names = _STATE_NAMES
        return MotorFeedback(
            steering_rad=su.counts_to_rad_array(steer_pos),
            wheel_rate_rad_s=du.counts_to_rad_array(wheel_vel),
            # Torque is per mille of each node's own rated torque (0x6076, read per node).
            torque_nm=self._torques(dn, torque),
            steering_rate_rad_s=su.counts_to_rad_array(steer_vel),
            statusword=statusword,
            state={i: names.get(sw) or _state_name(sw) for i, sw in statusword.items()},
            fresh=fresh,
            wheel_fresh=tuple(  # type: ignore[arg-type]
                [fresh[d.id] and fresh[st.id] for d, st in zip(dn, sn, strict=True)]
            ),
        )

    def _torques(self, nodes: list[_Node], per_mille: list[int]) -> np.ndarray:
        fallback = self._units(nodes)  # a node not configured yet has sent nothing (0)
        units = [n.units or fallback for n in nodes]
        key = tuple(map(id, units))
        if key != self._torque_units_key:
            # held with their ids: no other object can take one of them while they are kept
            self._torque_units_key, self._torque_units_held = key, units
            self._torque_units_agree = all(u == fallback for u in units)
        if self._torque_units_agree:
            # One conversion for the four (elementwise: the same floats as one per node); the
            # per-node path below only when the rated torques differ.
            return fallback.torque_to_nm_array(per_mille)
        return np.array([float(u.torque_to_nm(v)) for u, v in zip(units, per_mille, strict=True)])

    def _units(self, nodes: list[_Node]) -> cia402.Units:
        for n in nodes:
            if n.units is not None:
                return n.units
        raise MotorError("feedback: drives not configured yet (call start() first)")

    def set_targets(self, steering_rad: np.ndarray, wheel_rate_rad_s: np.ndarray) -> None:
        """Send RPDO1 to every enabled node; the drives use the targets from the next SYNC."""
        s = np.asarray(steering_rad, dtype=float)
        w = np.asarray(wheel_rate_rad_s, dtype=float)
        for name, v in (("steering_rad", s), ("wheel_rate_rad_s", w)):
            if v.shape != (4,) or not np.all(np.isfinite(v)):
                raise ValueError(f"set_targets: {name} must be 4 finite values (got {v!r})")
        lim = self._limits
        s = np.clip(s, -np.radians(lim.steering_max_deg), np.radians(lim.steering_max_deg))
        w = np.clip(w, -lim.wheel_rate_max_rad_s, lim.wheel_rate_max_rad_s)
        sc = self._units(self._steer_nodes).rad_to_counts(s).tolist()
        wc = self._units(self._drive_nodes).rad_s_to_counts_s(w).tolist()
        for nodes, counts in ((self._drive_nodes, wc), (self._steer_nodes, sc)):
            for n, c in zip(nodes, counts, strict=True):
                if n.active:
                    self._send_rpdo(n, c)

    def _send_rpdo(self, n: _Node, target: int) -> None:
        r = n.rpdo
        data = r.codec.pack(n.cw, target) if n.cw_first else r.codec.pack(target, n.cw)
        self._send(can.Message(arbitration_id=r.cob_id, data=data, is_extended_id=False))

    def _send_frame(self, can_id: int, data: bytes) -> None:
        self._send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def _send(self, msg: can.Message) -> None:
        try:
            with self.network.send_lock:
                self.bus.send(msg)
        except can.CanError as e:
            self._emit("bus_error", None, f"send 0x{msg.arbitration_id:03X} failed: {e}")

    # ----------------------------------------------------------------- receive callbacks
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        entry = self._tpdo.get(can_id)
        if entry is None:
            return
        n, bit, st, i_sw, i_pos, i_vel, i_torque = entry
        if len(data) < st.size:
            self._malformed(
                "short_pdo", can_id, f"{n.name}: TPDO 0x{can_id:03X} has {len(data)} bytes"
            )
            return
        values = st.unpack_from(data)
        complete = False
        change = None
        with self._lock:
            # Plain attribute stores, no loop: this runs 16 times per SYNC.
            if i_sw >= 0:
                sw = values[i_sw]
                if sw != n.sw or n.state is None:
                    change = (n.state, cia402.decode_state(sw))
                    n.state = change[1]
                n.sw = sw
            if i_pos >= 0:
                n.pos = values[i_pos]
            if i_vel >= 0:
                n.vel = values[i_vel]
            if i_torque >= 0:
                n.torque = values[i_torque]
            n.tpdos_received |= bit
            if n.tpdos_received == n.all_tpdos:
                n.tpdos_received = _COUNTED  # counted once
                n.node_sync = self._sync_count
                if n.active:
                    self._pending -= 1
                    complete = self._pending == 0
        if change is not None and change[0] is not change[1]:
            self._state_changed(n, *change)
        if complete:
            self._waiters.wake_all()

    def _state_changed(self, n: _Node, old: cia402.State | None, new: cia402.State | None) -> None:
        S = cia402.State
        name = new.value if new else f"undefined statusword 0x{n.sw:04X}"
        detail = f"{n.name}: {old.value if old else 'unknown'} -> {name}"
        if new in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            self._emit("fault", n.id, detail)
        else:
            self._emit("state", n.id, detail)
        if old is S.OPERATION_ENABLED and n.cw == cia402.CMD_ENABLE_OPERATION:
            # the drive left OPERATION ENABLED on its own (heartbeat loss, fault): stop asking
            # for it, so that it does not re-enable by itself; only enable() asks again
            n.cw = (
                cia402.CMD_QUICK_STOP if new is S.QUICK_STOP_ACTIVE else cia402.CMD_DISABLE_VOLTAGE
            )

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        n = self.nodes.get(can_id - cia402.HEARTBEAT_BASE)
        if n is None or not data:
            return
        state = data[0] & 0x7F
        now = self._clock()
        events = []
        with self._lock:
            n.hb_last = now
            n.present = True
            n.nmt_state = state
            if n.lost:
                n.lost = False
                events.append(("state", f"{n.name}: heartbeat back (NMT state {state})"))
            if state == 0:
                n.booted = True
                if n.active:
                    n.active = False  # it lost its configuration: no longer awaited
                events.append(("boot_up", f"{n.name}: boot-up"))
        for kind, detail in events:
            self._emit(kind, n.id, detail)

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        n = self.nodes.get(can_id - cia402.EMCY_BASE)
        if n is None or len(data) < 3:
            return  # counted by _ErrorListener
        code, reg = struct.unpack_from("<HB", data)
        self._emit(
            "emcy" if code else "emcy_reset",  # 0x0000: an error went away (CiA 301)
            n.id,
            f"{n.name}: EMCY 0x{code:04X} {cia402.emcy_name(code)} (error register 0x{reg:02X})",
        )

    def _clock(self) -> float:
        """The heartbeats' clock: simulated time with sync_clock, else the wall clock."""
        if self._sync_clock:
            return self._sync_count * self._sync_period_s
        return time.monotonic()

    def _check_heartbeats(self) -> None:
        if not self._connected:
            return
        loop = self._watch_loop
        if loop is not None and threading.get_ident() == self._watch_thread:
            # A check puts the watchdog's off: while the sensor loop checks every cycle the
            # watchdog never fires, a wake of the event loop fewer per cycle (docs/
            # PERFORMANCE.md, "Round 3: the bridge's CPU in real time"). Re-armed only when
            # due within half a period (the SYNC's check re-arms it, not drain_events' right
            # after); the slack keeps it from racing the next SYNC's check.
            timer = self._watch_timer
            if timer is None or timer.when() - loop.time() < WATCHDOG_PERIOD_S / 2:
                if timer is not None:
                    timer.cancel()
                self._watch_timer = loop.call_later(
                    WATCHDOG_PERIOD_S + WATCHDOG_SLACK_S, self._check_heartbeats
                )
        now = self._clock()
        # If this process could not check for a while (host pause, GIL, a blocked loop),
        # heartbeats that arrived in that time may not be processed yet, and an in-process
        # simulator was paused too: the stall is credited, not blamed on the nodes. A node
        # that is really gone is still found, one stall later. (Simulated time has no stalls.)
        stall = (
            now - self._last_check - WATCHDOG_PERIOD_S - WATCHDOG_SLACK_S
            if self._last_check
            else 0.0
        )
        if self._sync_clock:
            stall = 0.0
        self._last_check = now
        lost = []
        with self._lock:
            for n in self.nodes.values():
                if stall > STALL_CREDIT_MIN_S and n.hb_last is not None:
                    n.hb_last = min(now, n.hb_last + stall)
                if n.hb_last is not None and not n.lost and now - n.hb_last > self._hb_timeout_s:
                    n.lost = True
                    n.active = False
                    lost.append((n, now - n.hb_last))
        for n, age in lost:
            self._emit(
                "heartbeat_lost",
                n.id,
                f"{n.name}: no heartbeat for {age:.3f} s (timeout {self._hb_timeout_s:g} s)",
            )

    def _stop_watchdog(self) -> None:
        self._watch_loop = self._watch_thread = None
        if self._watch_timer is not None:
            self._watch_timer.cancel()
            self._watch_timer = None

    def _emit(self, kind: str, node_id: int | None, detail: str) -> None:
        self._events.append(MotorEvent(kind, node_id, detail, time.time()))

    def _malformed(self, kind: str, cob_id: int, detail: str) -> None:
        """Count a frame that should not be there; report each COB-ID's first one."""
        with self._lock:
            self.frame_errors[kind] = self.frame_errors.get(kind, 0) + 1
            first = (kind, cob_id) not in self._malformed_seen
            self._malformed_seen.add((kind, cob_id))
        if first:
            self._emit("malformed_frame", None, f"{kind} 0x{cob_id:03X}: {detail}")

    def drain_events(self) -> list[MotorEvent]:
        """Every event since the previous call, oldest first."""
        self._check_heartbeats()
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    # ----------------------------------------------------------------- stop
    async def safe_stop(self) -> None:
        """Quick stop all, zero targets, wait for the wheels to stand, then disable voltage."""
        nodes = [n for n in self.nodes.values() if n.present and not n.lost]
        errors: list[str] = []

        async def each(fn, n: _Node) -> None:  # noqa: ANN001
            try:
                await asyncio.to_thread(fn, n)
            except MotorError as e:
                errors.append(str(e))

        await asyncio.gather(*(each(self._quick_stop, n) for n in nodes))
        for n in nodes:
            if n.active:
                self._send_rpdo(n, 0)
        d = self.cfg.drives
        period = 1.0 / self.cfg.control.loops.sensor_hz
        ramp_s = self._limits.wheel_rate_max_rad_s / d.quick_stop_decel_rad_s2
        deadline = time.monotonic() + 2.0 * ramp_s + d.state_timeout_s
        drive_nodes = [n for n in nodes if n.kind == "drive"]
        while time.monotonic() < deadline and drive_nodes:
            if time.monotonic() - self._last_sync_time > 2 * period:
                self.sync()  # the runtime loop is not running: keep the drives' clock going
            vel = await asyncio.gather(
                *(asyncio.to_thread(self._read, n, cia402.VELOCITY_ACTUAL, 0, "velocity") for n in drive_nodes),
                return_exceptions=True,
            )  # fmt: skip
            if all(isinstance(v, int) and v == 0 for v in vel):
                break
            await asyncio.sleep(period)
        await asyncio.gather(*(each(self._disable, n) for n in nodes))
        with self._lock:
            for n in nodes:
                n.active = False
        if errors:
            raise MotorError(
                f"safe stop: {errors[0]}"
                + (f" (+{len(errors) - 1} more)" if len(errors) > 1 else "")
            )

    def _quick_stop(self, n: _Node) -> None:
        state = self._state_now(n)
        if state is cia402.State.OPERATION_ENABLED:
            # With 0x605A = 2 a drive already at rest passes QUICK STOP ACTIVE at once and
            # shows SWITCH ON DISABLED by the time we look.
            self._command(
                n, cia402.CMD_QUICK_STOP, cia402.State.QUICK_STOP_ACTIVE, "quick stop",
                also=cia402.State.SWITCH_ON_DISABLED,
            )  # fmt: skip

    def _disable(self, n: _Node) -> None:
        state = self._state_now(n)
        if state not in (
            cia402.State.FAULT,
            cia402.State.FAULT_REACTION_ACTIVE,
            cia402.State.SWITCH_ON_DISABLED,
        ):
            self._command(
                n, cia402.CMD_DISABLE_VOLTAGE, cia402.State.SWITCH_ON_DISABLED, "disable voltage"
            )
        else:
            n.cw = cia402.CMD_DISABLE_VOLTAGE

    async def close(self) -> None:
        """Safe stop if enabled, switch off the drives' consumer, stop heartbeat, disconnect."""
        if not self._connected:
            return
        try:
            if any(n.active for n in self.nodes.values()):
                await self.safe_stop()
        except MotorError as e:
            log.warning("%s", e)
        alive = [n for n in self.nodes.values() if n.present and not n.lost and n.units]
        for n in alive:  # so that our heartbeat stopping is not taken for a lost master
            try:
                await asyncio.to_thread(
                    self._write, n, cia402.CONSUMER_HEARTBEAT, 1, 0, "consumer heartbeat time"
                )
            except MotorError as e:
                log.warning("%s", e)
        self._stop_watchdog()
        if self._hb_task is not None:
            self._hb_task.stop()
            self._hb_task = None
        if self._beats is not None:
            self._beats.close()
            self._beats = None
        disconnect_network(self.network)
        self._connected = False

    # ----------------------------------------------------------------- misc
    def _connect(self) -> None:
        if self._connected:
            return
        # Lockstep on the in-process bus: the drives' answers are handled in the thread that
        # sent the SYNC (theirs is the same one), no hand-off to a receive thread.
        self._in_sender = connect_network(self.network, in_sender_thread=self._sync_clock)
        self.network.notifier.add_listener(_ErrorListener(self))
        for listener in self._extra_listeners:
            self.network.notifier.add_listener(listener)
        for n in self.nodes.values():
            self.network.subscribe(cia402.HEARTBEAT_BASE + n.id, self._on_heartbeat)
            self.network.subscribe(cia402.EMCY_BASE + n.id, self._on_emcy)
            for t in n.tpdos:
                self.network.subscribe(t.cob_id, self._on_tpdo)
        self._connected = True

    def add_listener(self, listener: can.Listener) -> None:
        """Tap every frame of the bus (e.g. the telemetry's can.log): python-can allows one
        Notifier per bus, and canopen's Network owns it."""
        self._extra_listeners.append(listener)
        if self._connected:
            self.network.notifier.add_listener(listener)

    def _node(self, node_id: int) -> _Node:
        try:
            return self.nodes[node_id]
        except KeyError:
            raise MotorError(f"node {node_id}: not one of the drives in drives.yaml") from None

    def identity(self, node_id: int) -> tuple[int, int, int, int] | None:
        """0x1018 (vendor, product, revision, serial) as read at configuration."""
        return self._node(node_id).identity

    def suspend_heartbeat(self) -> None:
        """Stop the master's heartbeat (fault injection: the drives must react per 0x6007)."""
        self._beat_due = None
        if self._hb_task is not None:
            self._hb_task.stop()
            self._hb_task = None
