"""Eight emulated CiA 402 drives on one canopen Network: the far end of the CAN wire.

Each drive is a canopen LocalNode (SDO server, NMT slave, heartbeat producer, EMCY producer)
plus the glue LocalNode lacks (docs/protocol.md, CAN): the CiA 402 state machine
(firmware_sim/cia402.py) driven by the controlword, PDO maps written over SDO checked on every
write (CiA 301 remapping rules) and applied, TPDOs sampled and sent on SYNC, synchronous
RPDOs actuated on the next SYNC, NMT gating (PDOs only when OPERATIONAL, no SDO or EMCY when
STOPPED), boot-up after NMT reset, the master heartbeat consumer 0x1016 with the 0x6007
reaction, the error register 0x1001 and EMCY per active error (an error reset EMCY when one
clears), COB-ID SYNC 0x1005 and COB-ID EMCY 0x1014, software position limits 0x607D.
Frames that are not CANopen (29-bit, remote, FD) never reach a node (drivers/can_bus.py);
NMT frames whose DLC is not 2, SDO requests whose DLC is not 8 are ignored.

The motors themselves (velocity and position loops, ramps, limits, load torque) are the pure
firmware_sim/motor_model.py; this module converts the object dictionary's device units into
its setpoints once per write, powers its motors by the CiA 402 states and reports its motion
quantised by the encoder.

Lockstep: on every SYNC the drives actuate the RPDOs received since the previous SYNC, then
call `on_sync` (the simulator advances the plant and the motors by one SYNC period), then
sample and send their TPDOs. With no `on_sync` the drives step their own motors by one SYNC
period (1 / control.loops.sensor_hz), so they also move standalone. In lockstep on the
in-process bus all of it runs in the thread that sent the SYNC (the master's), not in this
bus's receive thread (drivers/can_bus.connect_network).
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import canopen
import numpy as np
from canopen.sdo import SdoAbortedError

from drivers import cia402
from drivers.can_bus import (
    PeriodicFrames,
    PeriodicTask,
    connect_network,
    disconnect_network,
    gate_canopen,
)
from drivers.eds import load_od
from firmware_sim import cia402 as state_machine
from firmware_sim.motor_model import MotorModel
from rover_hil.config import Config

log = logging.getLogger(__name__)

# SDO abort codes (CiA 301)
ABORT_COMMAND = 0x05040001  # command specifier not valid or unknown
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_CANNOT_MAP = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_VALUE_RANGE = 0x06090030
ABORT_STATE = 0x08000022  # data cannot be transferred because of the present device state

# CiA 301 NMT commands a slave executes; the library also knows CiA 320's sleep/standby.
NMT_COMMANDS = frozenset({0x01, 0x02, 0x80, 0x81, 0x82})
OPERATIONAL, STOPPED = "OPERATIONAL", "STOPPED"  # canopen's NmtSlave.state names
# EMCY codes of the communication errors the drives detect (CiA 301)
EMCY_HEARTBEAT, EMCY_PDO_SHORT, EMCY_PDO_LONG, EMCY_SYNC_LENGTH = 0x8130, 0x8210, 0x8220, 0x8240
# Active-error causes that a reset communication clears (the fault is the application's).
_COMM_CAUSES = frozenset({"heartbeat", "rpdo_length", "sync_length"})


def _restricted_cob_id(cob: int) -> bool:
    """CiA 301's restricted CAN-IDs (NMT, SDO, heartbeat defaults and reserved ranges)."""
    return (
        cob <= 0x07F
        or 0x101 <= cob <= 0x180
        or 0x581 <= cob <= 0x5FF
        or 0x601 <= cob <= 0x67F
        or 0x6E0 <= cob <= 0x6FF
        or cob >= 0x701
    )


def _check_cob_id(value: int, old: int, fixed_bits: int = 0x3FFFFFFF) -> None:
    """A COB-ID write (PDO, EMCY): 11-bit, not restricted, and bits 0-29 unchanged while
    both the old and the new value are valid (CiA 301: clear the valid bit first)."""
    if value & cia402.COB_ID_29_BIT or value & 0x1FFFF800 or _restricted_cob_id(value & 0x7FF):
        raise SdoAbortedError(ABORT_VALUE_RANGE)
    valid = not value & cia402.PDO_NOT_VALID and not old & cia402.PDO_NOT_VALID
    if valid and (value ^ old) & fixed_bits:
        raise SdoAbortedError(ABORT_VALUE_RANGE)


class _LossyNetwork(canopen.Network):
    """canopen Network of the drives: frames (both directions) can be dropped at random
    (fault injection), and periodic frames (LocalNode's heartbeats) go on one schedule."""

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus)
        self.loss = 0.0
        self._rng: np.random.Generator | None = None
        self._rng_lock = threading.Lock()
        self.periodic: PeriodicFrames | None = None
        self.frames_sent = 0  # every frame put on the bus, any thread (lockstep marks)
        self.on_lost_sync: Callable[[], None] | None = None
        self.sync_frames: _SyncTimeFrames | None = None  # lockstep: beats on simulated time

    def _lost(self) -> bool:
        with self._rng_lock:
            return self._rng is not None and self._rng.random() < self.loss

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if self.loss and self._lost():
            return
        self._send_counted(can_id, data, remote)

    def _send_counted(self, can_id: int, data: bytes, remote: bool = False) -> None:
        # canopen's Network.send_message, with the count taken under the same lock as the
        # send: a count read under that lock covers exactly the frames already queued.
        msg = can.Message(
            is_extended_id=can_id > 0x7FF, arbitration_id=can_id, data=data, is_remote_frame=remote
        )
        with self.send_lock:
            self.bus.send(msg)
            self.frames_sent += 1
        self.check()

    def send_messages(self, frames: list[tuple[int, bytes]]) -> None:
        """send_message() of each (can_id, data) in order (a SYNC's 16 TPDOs), under one hold
        of the send lock and with one check() after them, not one of each per frame."""
        with self.send_lock:
            for can_id, data in frames:
                if self.loss and self._lost():
                    continue
                self.bus.send(
                    can.Message(is_extended_id=can_id > 0x7FF, arbitration_id=can_id, data=data)
                )
                self.frames_sent += 1
        self.check()

    def sent(self) -> int:
        """Frames sent so far (all of them queued on the bus)."""
        with self.send_lock:
            return self.frames_sent

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.loss and self._lost():
            if can_id == cia402.SYNC_COB_ID and self.on_lost_sync is not None:
                self.on_lost_sync()  # a lost SYNC is still a cycle the master waits for
            return
        super().notify(can_id, data, timestamp)

    def send_periodic(
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> PeriodicTask:
        """LocalNode's heartbeat producer: the first heartbeat one period after the call
        (the boot-up frame counts as the first, CiA 301), then every period: from one timer
        thread for all drives (the SYNC path sends a beat that thread is late with), on
        SocketCAN from the kernel's timer after the first."""
        if self.sync_frames is not None:
            return self.sync_frames.add(can_id, bytes(data or b""), period)  # type: ignore[return-value]
        if self.periodic is None:
            raise RuntimeError("drives not started: no periodic frames")
        return self.periodic.add(can_id, bytes(data or b""), period)

    def send_unlossy(self, can_id: int, data: bytes) -> None:
        """Heartbeats: frame-loss injection spares them (docs/protocol.md)."""
        self._send_counted(can_id, data)


class _SyncTimeTask:
    """One periodic frame on simulated time (canopen's PeriodicMessageTask API)."""

    __slots__ = ("owner", "can_id", "data", "period", "due")

    def __init__(self, owner: _SyncTimeFrames, can_id: int, data: bytes, period: float):
        self.owner, self.can_id, self.data, self.period = owner, can_id, data, period
        self.due = owner.now + period  # the first one a period on (the boot-up counts)

    def stop(self) -> None:
        with self.owner.lock:
            if self in self.owner.tasks:
                self.owner.tasks.remove(self)

    def update(self, data: bytes) -> None:
        self.data = bytes(data)


class _SyncTimeFrames:
    """Lockstep: the drives' heartbeats on simulated time (SYNCs seen x the SYNC period),
    sent from the SYNC path, so that a seeded run sees the same beats however busy the host
    is. In real time the heartbeats come from a timer thread (PeriodicFrames)."""

    def __init__(self, send: Callable[[int, bytes], None]) -> None:
        self.send = send
        self.now = 0.0
        self.lock = threading.Lock()
        self.tasks: list[_SyncTimeTask] = []

    def add(self, can_id: int, data: bytes, period: float) -> _SyncTimeTask:
        task = _SyncTimeTask(self, can_id, data, period)
        with self.lock:
            self.tasks.append(task)
        return task

    def tick(self, now: float) -> None:
        """Simulated time is `now`: send every frame that is due."""
        with self.lock:
            self.now = now
            due = [t for t in self.tasks if now >= t.due - 1e-9]
            for t in due:
                t.due = max(t.due + t.period, now + 0.5 * t.period)
        for t in due:
            self.send(t.can_id, t.data)


class _Pdo:
    """One valid PDO as configured in the object dictionary (communication + mapping records)."""

    __slots__ = (
        "number",
        "cob_id",
        "trans_type",
        "entries",
        "struct",
        "sizes",
        "count",
        "samplers",
    )

    def __init__(self, layout: cia402.PdoLayout):
        self.number = layout.number
        self.cob_id = layout.cob_id
        self.trans_type = layout.trans_type
        self.entries = list(layout.entries)  # [(index, subindex, bits)]
        self.struct = layout.codec
        self.sizes = [b // 8 for _, _, b in layout.entries]
        self.count = 0  # SYNCs since the last transmission
        self.samplers: tuple[Callable[[], int], ...] = ()  # a TPDO's entries, sampled on SYNC


class _MotorNode:
    """One emulated motor node: LocalNode + CiA 402 glue. Motion state lives in MotorNodes arrays."""

    def __init__(self, array: MotorNodes, node_id: int, kind: str, wheel: int, eds: str):
        self.array = array
        self.id = node_id
        self.kind = kind  # "drive" | "steer"
        self.wheel = wheel
        self.node = canopen.LocalNode(node_id, load_od(eds, node_id))
        self.od = self.node.object_dictionary
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.alive = True
        self.nmt_state = self.node.nmt.state  # kept in step with every NMT change we make
        self.state = cia402.State.NOT_READY_TO_SWITCH_ON
        self.cw = 0
        self.error_code = 0  # 0x603F: the fault's code until fault reset
        self.errors: dict[str, int] = {}  # active error causes -> their EMCY code
        self.error_register = 0  # 0x1001: the bits of every active error
        self.emcy_valid = True  # 0x1014 bit 31 clear
        self.mode = 0
        self.quick_stop_option = 0  # 0x605A as last written (MotorNodes._load_params)
        self.tpdos: list[_Pdo] = []
        self.rpdos: dict[int, _Pdo] = {}
        self.pending: dict[int, bytes] = {}
        self.hb_producer: int | None = None  # node id whose heartbeat 0x1016 consumes
        self.hb_time_s = 0.0
        self.hb_last: float | None = None  # armed once the first heartbeat came (CiA 301)
        self.internal_limit = False
        self.target_reached = False
        self._subscribed: list[tuple[int, Callable]] = []
        self._load_comm()

    # ----------------------------------------------------------------- object dictionary
    def value(self, index: int, subindex: int = 0) -> int:
        """A numeric object's current value (live values from the motor model)."""
        live = self.array._live(self, index)
        if live is not None:
            return live
        obj = self.od[index] if subindex == 0 else self.od[index][subindex]
        if subindex == 0 and not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = self.od[index][0]
        return obj.decode_raw(self.node.get_data(index, subindex))

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        if index == cia402.IDENTITY and subindex == 4:
            return self.id  # serial number: one per unit
        if index == cia402.ENCODER_RESOLUTION and subindex in (1, 2):
            return (self.array.cfg.drives.encoder_counts_per_rev, 1)[subindex - 1]
        if index == cia402.GEAR_RATIO and subindex in (1, 2):
            return cia402.gear_fraction(self.array.gear[self.kind])[subindex - 1]
        return self.array._live(self, index)

    def _on_write(
        self, index: int, subindex: int, od: canopen.objectdictionary.ODVariable, data: bytes
    ) -> None:
        with self.array._lock:
            if index == cia402.CONTROLWORD:
                (cw,) = struct.unpack("<H", data)
                self.array._controlword(self, cw)
            elif index == cia402.MODES_OF_OPERATION:
                (mode,) = struct.unpack("<b", data)
                if mode not in self.array.modes:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                self.mode = mode
                self.array._load_params(self)
            elif index == cia402.ABORT_CONNECTION:
                (code,) = struct.unpack("<h", data)
                if not 0 <= code <= 3:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
            elif index == cia402.CONSUMER_HEARTBEAT and subindex == 1:
                (entry,) = struct.unpack("<I", data)
                self._consume_heartbeat((entry >> 16) & 0x7F, entry & 0xFFFF)
            elif index == cia402.COB_ID_SYNC:
                # A SYNC consumer on the default COB-ID only: the simulator's clock is one
                # SYNC, so neither another COB-ID nor producing SYNC (bit 30) is supported.
                (value,) = struct.unpack("<I", data)
                if value & 0x7FFFFFFF != cia402.SYNC_COB_ID:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
            elif index == cia402.COB_ID_EMCY:
                (value,) = struct.unpack("<I", data)
                _check_cob_id(value, self._get_int(cia402.COB_ID_EMCY, 0))
                self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
                self._load_comm()
            elif 0x1400 <= index <= 0x1BFF:
                self._check_pdo_write(index, subindex, data)
                # Only valid PDOs are live (rebuild_pdos skips the others): a write to an
                # invalid PDO's records other than its COB-ID changes none of them. The master
                # maps each PDO while it is invalid: 2 of its ~8 writes rebuild.
                comm = index & ~0x200  # 0x16xx -> 0x14xx, 0x1Axx -> 0x18xx
                live = (index == comm and subindex == 1) or not (
                    self._get_int(comm, 1) & cia402.PDO_NOT_VALID
                )
                self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
                if live:
                    self.rebuild_pdos()
            elif index in (cia402.TARGET_VELOCITY, cia402.TARGET_POSITION):
                # every SYNC's RPDO: the target alone (the other parameters are unchanged)
                self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
                # what value(index) would read back: these bytes, decoded by their object
                self.array._load_target(self, index, od.decode_raw(data))
            elif index in _PARAMS:
                self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
                self.array._load_params(self)

    def _check_pdo_write(self, index: int, subindex: int, data: bytes) -> None:
        """CiA 301 on every write to 0x14xx/0x16xx/0x18xx/0x1Axx: the COB-ID's bits 0-29 are
        fixed while the PDO is valid; the mapping is written only while the PDO is invalid,
        its entries only while sub-index 0 is 0; entries map existing, PDO-mappable objects
        with their own length, readable ones into TPDOs, writable ones into RPDOs; at most 64
        bits (8 entries); transmission types 1-240 (TPDO), 0-240 or 254/255 (RPDO)."""
        tx = index >= 0x1800
        comm = (cia402.TPDO_COMM if tx else cia402.RPDO_COMM) + (index & 0x1FF)
        cob_now = self._get_int(comm, 1)
        if index & 0x0200:  # a mapping record
            if not cob_now & cia402.PDO_NOT_VALID:
                raise SdoAbortedError(ABORT_STATE)  # disable the PDO first
            if subindex == 0:
                (n,) = struct.unpack("<B", data)
                if n > len(self.od[index]) - 1:
                    raise SdoAbortedError(ABORT_PDO_TOO_LONG)
                bits = sum(self._mapped_bits(self._get_int(index, k), tx) for k in range(1, n + 1))
                if bits > 64:
                    raise SdoAbortedError(ABORT_PDO_TOO_LONG)
            else:
                if self._get_int(index, 0) != 0:
                    raise SdoAbortedError(ABORT_STATE)  # set sub-index 0 to 0 first
                (entry,) = struct.unpack("<I", data)
                if entry:  # 0 clears an entry beyond sub-index 0
                    self._mapped_bits(entry, tx)
        elif subindex == 1:
            (value,) = struct.unpack("<I", data)
            _check_cob_id(value, cob_now, fixed_bits=0x1FFFFFFF)  # bit 30 (RTR): don't care
        elif subindex == 2:
            (tt,) = struct.unpack("<B", data)
            ok = 1 <= tt <= 240 if tx else (tt <= 240 or tt >= 254)
            if not ok:  # TPDOs: SYNC-cyclic only; event-driven/RTR TPDOs are not implemented
                raise SdoAbortedError(ABORT_VALUE_RANGE)

    def _mapped_bits(self, entry: int, transmit: bool) -> int:
        """The length of a mapping entry's object, or abort 0x06040041 if it cannot be mapped."""
        idx, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            obj = self.od[idx]
            if not isinstance(obj, canopen.objectdictionary.ODVariable):
                obj = obj[sub]
            elif sub != 0:
                raise KeyError(sub)
        except KeyError:
            raise SdoAbortedError(ABORT_CANNOT_MAP) from None
        usable = obj.readable if transmit else obj.writable
        if not obj.pdo_mappable or not usable or len(obj) != bits:
            raise SdoAbortedError(ABORT_CANNOT_MAP)
        return bits

    def _get_int(self, index: int, subindex: int) -> int:
        obj = self.od[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[subindex]
        return obj.decode_raw(self.node.get_data(index, subindex))

    def _load_comm(self) -> None:
        """Communication objects the glue keeps in Python: COB-ID EMCY (0x1014)."""
        cob = self._get_int(cia402.COB_ID_EMCY, 0)
        self.node.emcy.cob_id = cob & 0x7FF
        self.emcy_valid = not cob & cia402.PDO_NOT_VALID

    def rebuild_pdos(self) -> None:
        """Apply the PDO communication and mapping records of the object dictionary."""
        for cob, cb in self._subscribed:
            self.array.network.unsubscribe(cob, cb)
        self._subscribed = []
        self.tpdos, self.rpdos, self.pending = [], {}, {}
        for tx in (True, False):
            for layout in cia402.pdo_layouts(self.od, self._get_int, tx):
                if not layout.valid:
                    continue
                pdo = _Pdo(layout)
                if tx:
                    pdo.samplers = tuple(self.array._sampler(self, i, s) for i, s, _ in pdo.entries)
                    self.tpdos.append(pdo)
                else:
                    self.rpdos[pdo.cob_id] = pdo
                    self.array.network.subscribe(pdo.cob_id, self._on_rpdo)
                    self._subscribed.append((pdo.cob_id, self._on_rpdo))

    # ----------------------------------------------------------------- errors and EMCY
    def raise_error(self, cause: str, code: int) -> None:
        """An error becomes active: 0x1001 gains its bits, EMCY with its code (CiA 301)."""
        if self.errors.get(cause) == code:
            return
        self.errors[cause] = code
        self._error_changed(code)

    def clear_error(self, cause: str, silent: bool = False) -> None:
        """An error is gone: 0x1001 loses its bits, EMCY 0x0000 (error reset) with the
        error register of what remains."""
        if self.errors.pop(cause, None) is not None:
            self._error_changed(0, silent)

    def _error_changed(self, code: int, silent: bool = False) -> None:
        reg = 0
        for c in self.errors.values():
            reg |= cia402.error_register_for(c)
        self.error_register = reg
        if not silent and self.alive and self.emcy_valid and self.nmt_state != STOPPED:
            self.node.emcy.send(code, reg)

    # ----------------------------------------------------------------- CAN services
    def on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.alive or self.nmt_state == STOPPED or len(data) != 8:
            return  # CiA 301: every SDO frame has 8 data bytes
        if data[0] >> 5 >= 5:
            # block transfer (5, 6: not supported) and the undefined 7; the abort names the
            # request's object (canopen's server would name the previous transfer's)
            index, subindex = struct.unpack_from("<HB", data, 1)
            self.node.sdo.send_response(struct.pack("<BHBI", 0x80, index, subindex, ABORT_COMMAND))
            return
        self.node.sdo.on_request(can_id, data, timestamp)

    def on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """NMT node control (CiA 301): DLC 2, one of the five commands, for us or for all."""
        if not self.alive or len(data) != 2:
            return
        cmd, target = data[0], data[1]
        if target not in (0, self.id) or cmd not in NMT_COMMANDS:
            return
        with self.array._lock:
            if cmd in (0x81, 0x82):
                self.reset(application=cmd == 0x81)
                return
            self.node.nmt.on_command(can_id, data, timestamp)  # state and heartbeat byte
            self.nmt_state = self.node.nmt.state
            if cmd == 0x01:
                for pdo in self.tpdos:
                    pdo.count = 0

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.alive or self.nmt_state != OPERATIONAL:
            return
        pdo = self.rpdos.get(can_id)
        if pdo is None:
            return
        if len(data) != pdo.struct.size:  # CiA 301: not processed, EMCY 0x8210 / 0x8220
            with self.array._lock:
                short = len(data) < pdo.struct.size
                self.raise_error("rpdo_length", EMCY_PDO_SHORT if short else EMCY_PDO_LONG)
            return
        if self.errors and "rpdo_length" in self.errors:
            with self.array._lock:
                self.clear_error("rpdo_length")
        if pdo.trans_type <= 240:
            self.pending[can_id] = bytes(data)  # actuated on the next SYNC (CiA 301)
        else:
            self.actuate(pdo, bytes(data))

    def actuate(self, pdo: _Pdo, data: bytes) -> None:
        off = 0
        for (idx, sub, _bits), size in zip(pdo.entries, pdo.sizes, strict=True):
            self.node.set_data(idx, sub, data[off : off + size])
            off += size

    def _consume_heartbeat(self, producer: int, time_ms: int) -> None:
        self.hb_producer = producer if time_ms and producer else None
        self.hb_time_s = time_ms / 1000.0
        self.hb_last = None
        self.clear_error("heartbeat")  # supervision starts afresh
        if self.hb_producer is not None:
            self.array._watch_heartbeat(self.hb_producer)

    def on_heartbeat(self, producer: int) -> None:
        if self.alive and producer == self.hb_producer:
            self.hb_last = self.array.clock()
            if self.errors and "heartbeat" in self.errors:
                with self.array._lock:
                    self.clear_error("heartbeat")  # the master is back

    # ----------------------------------------------------------------- life cycle
    def reset(self, application: bool) -> None:
        """NMT reset node (application) or reset communication, then boot up again."""
        nmt = self.node.nmt
        nmt.stop_heartbeat()
        store = self.node.data_store
        for index in list(store):
            if application or index < 0x2000:
                del store[index]
        for cause in list(self.errors):  # 0x1001 is a communication object; the fault stays
            if application or cause in _COMM_CAUSES:
                self.clear_error(cause, silent=True)
        if application:
            self.state = state_machine.after_initialisation()
            self.cw = 0
            self.error_code = 0
            self.mode = 0
            self.array._power_stage_off(self)
        self.hb_producer, self.hb_last = None, None
        self._load_comm()
        self.rebuild_pdos()
        self.array._load_params(self)
        nmt.send_command(0x81)  # INITIALISING: sends the boot-up frame
        nmt.send_command(0x80)  # -> PRE-OPERATIONAL; heartbeat per 0x1017, one period on
        self.nmt_state = nmt.state

    def fault(self, code: int) -> None:
        """A fault (transition 13): 0x603F = code until fault reset, EMCY, 0x1001."""
        self.error_code = code
        self.state = state_machine.on_fault(self.state)
        self.raise_error("fault", code)


# The states in which a powered motor ramps to standstill (quick stop, fault reaction).
_STOPPING = frozenset({cia402.State.QUICK_STOP_ACTIVE, cia402.State.FAULT_REACTION_ACTIVE})
# Objects whose value the motor model or the state machine reads (cached on write).
_PARAMS = frozenset(
    {
        cia402.QUICK_STOP_OPTION,
        cia402.SOFTWARE_LIMITS,
        cia402.MAX_PROFILE_VELOCITY,
        cia402.PROFILE_ACCEL,
        cia402.PROFILE_DECEL,
        cia402.QUICK_STOP_DECEL,
    }
)


class MotorNodes:
    """The eight motor nodes of config/drives.yaml (four wheel drive and four steering motor
    controllers, CiA 402) on one canopen Network over `bus`."""

    def __init__(
        self, bus: can.BusABC, cfg: Config, eds_path: Path, *, sync_clock: bool = False
    ) -> None:
        self.cfg = cfg
        # Lockstep: heartbeats produced and supervised on simulated time (SYNCs seen), as the
        # master does; False: the wall clock, with a timer and a supervisor thread.
        self.sync_clock = sync_clock
        self.bus = bus
        self.network = _LossyNetwork(bus)
        self.network.NOTIFIER_CYCLE = 0.05  # recv timeout of the notifier thread: quick stop()
        gate_canopen(self.network)  # 29-bit, remote and FD frames never reach a node
        self._bad_sync = False  # a SYNC with data was refused: its EMCYs await a good one
        self._lock = threading.RLock()
        self.on_sync: Callable[[], None] | None = None
        # Lockstep: (SYNC number, frames sent in all) once a SYNC is answered (or lost).
        self.on_cycle_done: Callable[[int, int], None] | None = None
        self._syncs_seen = 0
        self.network.on_lost_sync = self._lost_sync
        self.sync_period_s = 1.0 / cfg.control.loops.sensor_hz
        d = cfg.drives
        self.gear = {"drive": d.drive_gear_ratio, "steer": d.steer_gear_ratio}
        self.modes = (cia402.MODE_PV, cia402.MODE_CSV, cia402.MODE_CSP)
        rated = float(load_od(eds_path)[cia402.RATED_TORQUE].default)
        self.units = {k: cia402.units_for(d, k, rated) for k in ("drive", "steer")}
        self.nodes: list[_MotorNode] = []
        self.by_id: dict[int, _MotorNode] = {}
        for kind, ids in (("drive", d.drive_node_ids), ("steer", d.steer_node_ids)):
            for wheel, nid in enumerate(ids):
                drv = _MotorNode(self, nid, kind, wheel, str(eds_path))
                self.nodes.append(drv)
                self.by_id[nid] = drv
        self._by_kind = tuple(
            sorted((n for n in self.nodes if n.kind == kind), key=lambda n: n.wheel)
            for kind in ("drive", "steer")
        )
        # the motors, output side; the object dictionary's parameters are converted into
        # its setpoint arrays once per write (_load_params)
        self.motors = MotorModel(cfg.sim.motors, cfg.rover)
        self._watched: set[int] = set()
        self._sync_count = 0
        self._stop = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._started = False
        for drv in self.nodes:
            self._attach(drv)
            drv.rebuild_pdos()
            self._load_params(drv)
        self.network.subscribe(cia402.SYNC_COB_ID, self._on_sync)

    # ----------------------------------------------------------------- public API
    def start(self) -> None:
        """Connect, boot every drive (boot-up frame, PRE-OPERATIONAL, heartbeat)."""
        if self._started:
            return
        # Lockstep on the in-process bus: a SYNC is answered in the thread that sent it (the
        # master's), no hand-off to a receive thread; else this bus's Notifier thread.
        connect_network(self.network, in_sender_thread=self.sync_clock)
        if self.sync_clock:
            self.network.sync_frames = _SyncTimeFrames(self.network.send_unlossy)
        else:
            self.network.periodic = PeriodicFrames(
                self.network.send_unlossy, name="drives-heartbeat-producer", bus=self.bus
            )
        self._started = True
        with self._lock:
            for drv in self.nodes:
                if drv.alive:
                    drv.reset(application=True)
        self._stop.clear()
        if not self.sync_clock:
            self._supervisor = threading.Thread(
                target=self._supervise, name="drives-heartbeat-consumer", daemon=True
            )
            self._supervisor.start()

    def stop(self) -> None:
        """Stop heartbeats and the supervisor; the bus stays open (its owner shuts it down)."""
        if not self._started:
            return
        self._stop.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=1.0)
        for drv in self.nodes:
            drv.node.nmt.stop_heartbeat()
        if self.network.periodic is not None:
            self.network.periodic.close()
            self.network.periodic = None
        disconnect_network(self.network)
        self._started = False

    def step(self, dt: float) -> None:
        """Advance every motor by dt seconds."""
        if dt <= 0:
            return
        enabled, stopping = cia402.State.OPERATION_ENABLED, _STOPPING
        with self._lock:
            # Per substep (4 per SYNC): the drive and steering nodes in wheel order, made once.
            drive_nodes, steer_nodes = self._by_kind
            follow = [drv.state is enabled for drv in drive_nodes]
            ramp_down = [drv.state in stopping for drv in drive_nodes]
            s_follow = [drv.state is enabled for drv in steer_nodes]
            flags = self.motors.step(dt, follow, ramp_down, s_follow)
            w = self.motors.w.tolist()
            # the flags are Python bools already (comparisons in the motor model)
            for drv, reached, saturated, rate in zip(
                drive_nodes, flags.drive_reached, flags.drive_saturated, w, strict=True
            ):
                drv.target_reached = reached
                drv.internal_limit = saturated
                # below 1e-9 rad/s: the last ramp step under a soil torque leaves a
                # float residue (1e-16) that never reaches exactly 0
                if drv.state in stopping and abs(rate) < 1e-9:
                    self._stopped(drv)
            for drv, reached, limited in zip(
                steer_nodes, flags.steer_reached, flags.steer_limited, strict=True
            ):
                drv.target_reached = reached
                drv.internal_limit = limited
                if drv.state in stopping:  # the steering holds its angle at once
                    self._stopped(drv)

    def _stopped(self, drv: _MotorNode) -> None:
        """A stopping ramp (fault reaction, quick stop) has ended: the motor stands."""
        if drv.state is cia402.State.FAULT_REACTION_ACTIVE:
            drv.state = state_machine.on_fault_reaction_done(drv.state)
        else:
            drv.state = state_machine.on_quick_stop_done(drv.state, drv.quick_stop_option)

    def lock_wheel(self, wheel: int, locked: bool) -> None:
        """Stuck-wheel fault: the wheel (0..3) cannot turn; its motor stalls at the torque
        limit, and its encoder shows it."""
        self.motors.locked[wheel] = locked

    def wheel_rates_rad_s(self) -> np.ndarray:
        return self.motors.w.copy()

    def wheel_angles_rad(self) -> np.ndarray:
        return self.motors.theta.copy()

    def steering_rad(self) -> np.ndarray:
        return self.motors.delta.copy()

    def set_load_torque(self, torque_nm: np.ndarray) -> None:
        """Soil torque opposing each wheel's positive rotation [N m], wheel order."""
        t = np.asarray(torque_nm, dtype=float)
        if t.shape != (4,) or not all(map(math.isfinite, t.tolist())):
            raise ValueError(f"load torque must be 4 finite values (got {t!r})")
        with self._lock:
            self.motors.load = t.copy()

    def state(self, node_id: int) -> cia402.State:
        return self._node(node_id).state

    def nmt_state(self, node_id: int) -> str:
        return self._node(node_id).node.nmt.state

    def drop_node(self, node_id: int) -> None:
        """The node loses power: no frames, no answers, motor unpowered."""
        drv = self._node(node_id)
        with self._lock:
            if not drv.alive:
                return
            drv.alive = False
            drv.node.nmt.stop_heartbeat()
            drv.state = cia402.State.NOT_READY_TO_SWITCH_ON
            self._power_stage_off(drv)
            # restore LocalNode's own subscriptions so that remove_network() finds them
            self.network.unsubscribe(drv.node.sdo.rx_cobid, drv.on_sdo)
            self.network.subscribe(drv.node.sdo.rx_cobid, drv.node.sdo.on_request)
            self.network.unsubscribe(cia402.NMT_COB_ID, drv.on_nmt)
            self.network.subscribe(cia402.NMT_COB_ID, drv.node.nmt.on_command)
            del self.network[node_id]

    def revive_node(self, node_id: int) -> None:
        """Power comes back: the node boots (boot-up frame, PRE-OPERATIONAL, defaults)."""
        drv = self._node(node_id)
        with self._lock:
            if drv.alive:
                return
            self._attach(drv)
            drv.alive = True
            drv.reset(application=True)

    def emcy(self, node_id: int, code: int) -> None:
        """A device fault: FAULT REACTION ACTIVE -> FAULT, 0x603F = code, EMCY frame."""
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"EMCY code must be 0x0001..0xFFFF (got {code:#x})")
        drv = self._node(node_id)
        with self._lock:
            if drv.alive:
                drv.fault(code)

    def set_frame_loss(self, fraction: float, rng: np.random.Generator) -> None:
        """Drop this fraction of the frames the drives send and receive (heartbeats excepted)."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"frame loss must be within 0..1 (got {fraction})")
        with self.network._rng_lock:
            self.network._rng = rng
            self.network.loss = fraction

    # ----------------------------------------------------------------- internals
    def _node(self, node_id: int) -> _MotorNode:
        try:
            return self.by_id[node_id]
        except KeyError:
            raise ValueError(f"no drive with node id {node_id}") from None

    def _attach(self, drv: _MotorNode) -> None:
        self.network.add_node(drv.node)
        # SDO server and NMT slave behind our checks (NMT state, DLC): swap LocalNode's
        # subscriptions for ours, which call them
        self.network.unsubscribe(drv.node.sdo.rx_cobid, drv.node.sdo.on_request)
        self.network.subscribe(drv.node.sdo.rx_cobid, drv.on_sdo)
        self.network.unsubscribe(cia402.NMT_COB_ID, drv.node.nmt.on_command)
        self.network.subscribe(cia402.NMT_COB_ID, drv.on_nmt)

    def _watch_heartbeat(self, producer: int) -> None:
        if producer not in self._watched:
            self._watched.add(producer)
            self.network.subscribe(cia402.HEARTBEAT_BASE + producer, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        producer = can_id - cia402.HEARTBEAT_BASE
        for drv in self.nodes:
            drv.on_heartbeat(producer)

    def clock(self) -> float:
        """The drives' clock: simulated time (SYNCs seen x period) in lockstep, else wall."""
        if self.sync_clock:
            return self._syncs_seen * self.sync_period_s
        return time.monotonic()

    def _supervise(self) -> None:
        prev = time.monotonic()
        period = self.cfg.sim.motors.watchdog_period_s
        credit_after = self.cfg.sim.motors.watchdog_stall_credit_s
        while not self._stop.wait(period):
            now = time.monotonic()
            # A real drive's watchdog never stalls; this thread does when the host pauses
            # the process or other threads hold the GIL (docs/protocol.md, Heartbeat). Time
            # this check could not run is not the master's silence: credit it.
            stall = now - prev - period
            prev = now
            self._check_consumers(now, stall if stall > credit_after else 0.0)

    def _check_consumers(self, now: float, credit: float = 0.0) -> None:
        with self._lock:
            for drv in self.nodes:
                if credit and drv.hb_last is not None:
                    drv.hb_last = min(now, drv.hb_last + credit)
                last = drv.hb_last
                if not drv.alive or last is None or now - last <= drv.hb_time_s:
                    continue
                drv.hb_last = None  # re-armed by the next heartbeat
                self._heartbeat_lost(drv)

    def _sync_clock_tick(self) -> None:
        """Lockstep, on every SYNC seen (lost ones too: a drive's clock runs on): the
        master's heartbeat checked and the drives' own sent, on simulated time."""
        now = self.clock()
        self._check_consumers(now)
        frames = self.network.sync_frames
        if frames is not None:
            frames.tick(now)

    def _heartbeat_lost(self, drv: _MotorNode) -> None:
        """CiA 301: EMCY 0x8130, an active communication error until the heartbeat is back;
        CiA 402 0x6007: 1 fault (the error is the fault's), 2 disable voltage, 3 quick stop."""
        option = drv.value(cia402.ABORT_CONNECTION)
        log.info("node %d: master heartbeat lost, 0x6007 = %d", drv.id, option)
        if option == 1:
            drv.fault(EMCY_HEARTBEAT)
            return
        if option == 2:
            drv.state = state_machine.next_state(drv.state, state_machine.Command.DISABLE_VOLTAGE)
        elif option == 3:
            drv.state = state_machine.next_state(drv.state, state_machine.Command.QUICK_STOP)
        drv.raise_error("heartbeat", EMCY_HEARTBEAT)

    def _controlword(self, drv: _MotorNode, cw: int) -> None:
        cmd = state_machine.decode_command(cw, drv.cw)
        drv.cw = cw
        old = drv.state
        drv.state = state_machine.next_state(old, cmd, drv.quick_stop_option)
        if old is cia402.State.FAULT and drv.state is not cia402.State.FAULT:
            drv.error_code = 0
            drv.clear_error("fault")  # error reset EMCY with what remains in 0x1001

    def _power_stage_off(self, drv: _MotorNode) -> None:
        if drv.kind == "drive":
            self.motors.power_off(drv.wheel)

    def _load_params(self, drv: _MotorNode) -> None:
        """Device-unit parameters of the object dictionary -> SI arrays (once per write)."""
        # 0x605A: every controlword (each SYNC's RPDO) asks the state machine's next state
        drv.quick_stop_option = drv.value(cia402.QUICK_STOP_OPTION)
        u = self.units[drv.kind]
        i = drv.wheel
        vmax = drv.value(cia402.MAX_PROFILE_VELOCITY)
        if drv.kind == "drive":
            self.motors.target_w[i] = float(u.counts_s_to_rad_s(drv.value(cia402.TARGET_VELOCITY)))
            self.motors.v_max[i] = float(u.counts_s_to_rad_s(vmax))
            self.motors.accel[i] = float(u.counts_s2_to_rad_s2(drv.value(cia402.PROFILE_ACCEL)))
            self.motors.decel[i] = float(u.counts_s2_to_rad_s2(drv.value(cia402.PROFILE_DECEL)))
            self.motors.qs_decel[i] = float(
                u.counts_s2_to_rad_s2(drv.value(cia402.QUICK_STOP_DECEL))
            )
            if drv.mode == cia402.MODE_CSV:  # no profile ramp in cyclic modes
                self.motors.accel[i] = self.motors.decel[i] = np.inf
        else:
            self.motors.target_delta[i] = float(u.counts_to_rad(drv.value(cia402.TARGET_POSITION)))
            self.motors.s_rate_max[i] = float(u.counts_s_to_rad_s(vmax))
            lo = drv.value(cia402.SOFTWARE_LIMITS, 1)
            hi = drv.value(cia402.SOFTWARE_LIMITS, 2)
            enabled = lo < hi  # CiA 402 drives: equal limits switch the limit off
            self.motors.lo[i] = float(u.counts_to_rad(lo)) if enabled else -np.inf
            self.motors.hi[i] = float(u.counts_to_rad(hi)) if enabled else np.inf

    def _load_target(self, drv: _MotorNode, index: int, value: int) -> None:
        """A target write of `value` (device units): what _load_params makes of it, and only
        that."""
        i = drv.wheel
        if drv.kind == "drive" and index == cia402.TARGET_VELOCITY:
            u = self.units["drive"]
            self.motors.target_w[i] = float(u.counts_s_to_rad_s(value))
        elif drv.kind != "drive" and index == cia402.TARGET_POSITION:
            u = self.units[drv.kind]
            self.motors.target_delta[i] = float(u.counts_to_rad(value))

    def _live(self, drv: _MotorNode, index: int) -> int | None:
        """Values that come from the drive's state and motor, not from the data store."""
        if index == cia402.STATUSWORD:
            return state_machine.statusword(
                drv.state, target_reached=drv.target_reached, internal_limit=drv.internal_limit
            )
        u = self.units[drv.kind]
        i = drv.wheel
        drive = drv.kind == "drive"
        if index == cia402.POSITION_ACTUAL:
            return int(u.rad_to_counts(self.motors.theta[i] if drive else self.motors.delta[i]))
        if index == cia402.VELOCITY_ACTUAL:
            return int(
                u.rad_s_to_counts_s(self.motors.w[i] if drive else self.motors.delta_rate[i])
            )
        if index == cia402.TORQUE_ACTUAL:
            return (
                int(u.nm_to_torque(self.motors.torque[i])) if drive else 0
            )  # steering: not modelled
        if index == cia402.ERROR_CODE:
            return drv.error_code
        if index == cia402.ERROR_REGISTER:
            return drv.error_register
        if index == cia402.MODES_DISPLAY or index == cia402.MODES_OF_OPERATION:
            return drv.mode
        if index == cia402.CONTROLWORD:
            return drv.cw
        return None

    def _sampler(self, drv: _MotorNode, index: int, sub: int) -> Callable[[], int]:
        """What drv.value(index, sub) returns, as one call with the lookups made once (16
        TPDOs per SYNC). Bit for bit the values of _live: the same float operations, numpy's
        rint and Python's round both round half to even (tests/test_can_inprocess.py)."""
        m = self.motors
        i = drv.wheel
        u = self.units[drv.kind]
        drive = drv.kind == "drive"
        if index == cia402.STATUSWORD:
            statusword = state_machine.statusword
            return lambda: statusword(
                drv.state, target_reached=drv.target_reached, internal_limit=drv.internal_limit
            )
        cpr = u.counts_per_rad
        if index == cia402.POSITION_ACTUAL:
            if drive:
                return lambda: round(float(m.theta[i]) * cpr)
            return lambda: round(float(m.delta[i]) * cpr)
        if index == cia402.VELOCITY_ACTUAL:
            if drive:
                return lambda: round(float(m.w[i]) * cpr)
            return lambda: round(float(m.delta_rate[i]) * cpr)
        if index == cia402.TORQUE_ACTUAL:
            if not drive:
                return lambda: 0  # steering torque: not modelled (_live's 0)
            g, rated = u.gear_ratio, u.rated_torque_mnm
            return lambda: min(
                32767, max(-32768, round(float(m.torque[i]) * 1000.0 / g / rated * 1000.0))
            )
        return lambda: drv.value(index, sub)

    def _lost_sync(self) -> None:
        self._syncs_seen += 1
        try:
            if self.sync_clock:
                self._sync_clock_tick()
        finally:
            self._sync_done()

    def _sync_done(self) -> None:
        """SYNC number _syncs_seen dealt with: every frame it caused is on the bus."""
        if self.on_cycle_done is not None:
            self.on_cycle_done(self._syncs_seen, self.network.sent())

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._syncs_seen += 1
        try:
            if self.sync_clock:
                self._sync_clock_tick()
            self._answer_sync(data)
        finally:
            self._sync_done()

    def _answer_sync(self, data: bytearray) -> None:
        if data:  # no SYNC counter (0x1019): CiA 301 expects DLC 0
            self._refuse_sync()
            return
        with self._lock:
            if self._bad_sync:
                self._bad_sync = False
                for drv in self.nodes:
                    drv.clear_error("sync_length")
            self._sync_count += 1
            for drv in self.nodes:
                if drv.pending and drv.alive:
                    for cob, raw in list(drv.pending.items()):
                        pdo = drv.rpdos.get(cob)
                        if pdo is not None:
                            drv.actuate(pdo, raw)
                    drv.pending.clear()
            if self.on_sync is not None:
                self.on_sync()
            else:
                self.step(self.sync_period_s)
            out = []
            for drv in self.nodes:
                if not drv.alive or drv.nmt_state != OPERATIONAL:
                    continue
                for pdo in drv.tpdos:
                    pdo.count += 1
                    if pdo.count < pdo.trans_type:
                        continue
                    pdo.count = 0
                    values = [sample() for sample in pdo.samplers]
                    out.append((pdo.cob_id, pdo.struct.pack(*values)))
        self.network.send_messages(out)  # outside the lock: the supervisor may need it
        # LocalNode's heartbeat timer is a Python thread; when the simulator shares a process
        # with a busy bridge (accelerated lockstep) it wakes later than a consumer's timeout
        # (docs/protocol.md, Heartbeat). A real drive's heartbeat comes from a hardware
        # timer: a beat the thread is late with goes out here.
        periodic = self.network.periodic
        if periodic is not None:
            periodic.poll_late()

    def _refuse_sync(self) -> None:
        """A SYNC with data is not processed: EMCY 0x8240 until the next good SYNC."""
        with self._lock:
            self._bad_sync = True
            for drv in self.nodes:
                if drv.alive:
                    drv.raise_error("sync_length", EMCY_SYNC_LENGTH)
