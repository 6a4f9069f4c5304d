"""The `inprocess` python-can interface (drivers/can_inprocess.py): found through python-can's
`can.interface` entry point of the installed package, real CANopen traffic through it (the
master of drivers/motors.py against the emulated drives: SDO, NMT, PDO on SYNC, heartbeats),
and the read-only frames its receivers share."""

from __future__ import annotations

import asyncio
import copy
import struct
import subprocess
import sys
import threading
import time
import uuid
from importlib.metadata import entry_points
from pathlib import Path

import can
import numpy as np
import pytest

from drivers import cia402
from drivers.can_inprocess import InProcessBus, SharedFrame
from drivers.motors import MotorController
from firmware_sim.drives import MotorNodes
from rover_hil import config

pytestmark = pytest.mark.timeout(60)
EDS = Path(__file__).resolve().parent.parent / "config" / "drives.eds"


def _channel() -> str:
    return f"ip-{uuid.uuid4().hex}"


def _frame(can_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def test_the_entry_point_resolves_from_the_installed_package(tmp_path: Path) -> None:
    """A fresh interpreter outside the source tree opens the interface by name alone."""
    (ep,) = [e for e in entry_points(group="can.interface") if e.name == "inprocess"]
    assert ep.value == "drivers.can_inprocess:InProcessBus" and ep.load() is InProcessBus
    code = (
        "import can\n"
        "a = can.Bus(interface='inprocess', channel='c'); b = can.Bus(interface='inprocess', channel='c')\n"
        "a.send(can.Message(arbitration_id=0x123, data=b'\\x01', is_extended_id=False))\n"
        "m = b.recv(1.0)\n"
        "print(type(a).__module__, type(a).__name__, hex(m.arbitration_id), m.data.hex())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["drivers.can_inprocess", "InProcessBus", "0x123", "01"]


def test_receivers_share_one_read_only_frame_and_the_sender_keeps_its_own() -> None:
    ch = _channel()
    tx = can.Bus(interface="inprocess", channel=ch, receive_own_messages=True)
    rx1 = can.Bus(interface="inprocess", channel=ch)
    rx2 = can.Bus(interface="inprocess", channel=ch)
    other = can.Bus(interface="inprocess", channel=_channel())  # another channel: nothing
    try:
        msg = _frame(0x181, b"\x01\x02\x03")
        tx.send(msg)
        msg.data[0] = 0xFF  # the sender may reuse its Message: the frames already sent keep
        msg.arbitration_id = 0x999
        a, b, own = rx1.recv(1.0), rx2.recv(1.0), tx.recv(1.0)
        assert a is b and isinstance(a, SharedFrame) and isinstance(a, can.Message)
        assert (a.arbitration_id, bytes(a.data), a.dlc, a.is_rx, a.channel) == (
            0x181,
            b"\x01\x02\x03",
            3,
            True,
            ch,
        )
        assert own is not a and not own.is_rx and own.data == a.data
        with pytest.raises(TypeError):
            a.data[0] = 0  # bytes: a receiver cannot change what the others see
        with pytest.raises(AttributeError, match="copy.copy"):
            a.arbitration_id = 1
        mine = copy.copy(a)  # the documented way to a frame one may change
        mine.data[0] = 9
        mine.arbitration_id = 0x182
        assert type(mine) is can.Message and a.data[0] == 1 and a.arbitration_id == 0x181
        assert copy.deepcopy(a).equals(a)
        assert other.recv(0.05) is None and rx1.recv(0) is None
        # remote frames carry no data; order per sender is kept
        for i in range(5):
            tx.send(_frame(0x700 + i))
        tx.send(
            can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False)
        )
        got = [rx1.recv(1.0) for _ in range(6)]
        assert [m.arbitration_id for m in got] == [0x700, 0x701, 0x702, 0x703, 0x704, 0x701]
        assert got[-1].is_remote_frame and got[-1].data == b"" and got[-1].dlc == 1
    finally:
        for bus in (tx, rx1, rx2, other):
            bus.shutdown()


def test_filters_shutdown_and_a_closed_bus() -> None:
    ch = _channel()
    tx = can.Bus(interface="inprocess", channel=ch)
    rx = can.Bus(
        interface="inprocess",
        channel=ch,
        can_filters=[{"can_id": 0x080, "can_mask": 0x7FF, "extended": False}],
    )
    try:
        tx.send(_frame(0x181, b"\x00"))
        tx.send(_frame(0x080))
        assert rx.recv(1.0).arbitration_id == 0x080 and rx.recv(0.05) is None
        assert {"interface": "inprocess", "channel": ch} in InProcessBus._detect_available_configs()
        rx.shutdown()
        tx.send(_frame(0x080))  # nobody listens any more: fine, as on a wire
        with pytest.raises(can.CanOperationError):
            rx.recv(0)
    finally:
        tx.shutdown()
        rx.shutdown()
    with pytest.raises(can.CanOperationError):
        tx.send(_frame(0x080))
    assert {"interface": "inprocess", "channel": ch} not in InProcessBus._detect_available_configs()


def test_canopen_master_and_emulated_drives_through_it() -> None:
    """The master boots the eight emulated drives through the interface (NMT reset, boot-ups,
    SDO configuration and the CiA 402 walk, NMT start), streams PDOs on SYNC, sees the
    drives' heartbeats, and an NMT stop silences a node's PDOs. Every frame its listeners
    got is a SharedFrame."""
    cfg = config.load()
    ch = _channel()
    sim_bus = can.Bus(interface="inprocess", channel=ch)
    bus = can.Bus(interface="inprocess", channel=ch, receive_own_messages=True)
    drives = MotorNodes(sim_bus, cfg, EDS)
    drives.start()
    mc = MotorController(cfg, bus, EDS)
    seen: list[can.Message] = []

    class Tap(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            seen.append(msg)

    mc.add_listener(Tap())

    async def main() -> None:
        try:
            await mc.start()
            for nid in range(1, 9):
                assert drives.state(nid) is cia402.State.OPERATION_ENABLED
                assert mc.identity(nid)[3] == nid  # 0x1018:4 over SDO (expedited upload)
            # a segmented SDO upload (the device name, longer than 4 bytes)
            name = await asyncio.to_thread(lambda: mc.nodes[1].remote.sdo.upload(0x1008, 0))
            assert len(name) > 4
            rate = np.array([1.0, 1.2, 1.4, 1.6])
            mc.set_targets(np.zeros(4), rate)
            for _ in range(60):
                mc.sync()
                fb = await mc.wait_feedback(1.0)
            assert all(fb.fresh.values())
            np.testing.assert_allclose(fb.wheel_rate_rad_s, rate, atol=1e-3)
            await asyncio.sleep(0.3)  # heartbeats every heartbeat_producer_ms
            assert all(n.hb_last is not None and n.nmt_state == 0x05 for n in mc.nodes.values())
            mc.nodes[3].remote.nmt.send_command(0x02)  # NMT stop node 3: no PDOs from it
            await asyncio.sleep(0.05)
            # Node 3 is stale in every cycle; the others answer each SYNC, but a host pause
            # can hold their answers past one wait (load 2-3 beside a VM boot: nodes 7 and 8
            # late once), so a few cycles may pass until one shows all seven.
            for _ in range(5):
                mc.sync()
                fb = await mc.wait_feedback(0.3)
                assert 3 in fb.stale_nodes
                if fb.stale_nodes == [3]:
                    break
            assert fb.stale_nodes == [3] and drives.nmt_state(3) == "STOPPED"
        finally:
            await mc.close()

    try:
        asyncio.run(main())
    finally:
        drives.stop()
        bus.shutdown()
        sim_bus.shutdown()
    kinds = {m.arbitration_id >> 7 for m in seen}
    # NMT (own), SYNC (own), TPDO1-2, RPDO1, SDO response and request, heartbeat
    assert {0x0, 0x1, 0x3, 0x4, 0x5, 0xB, 0xC, 0xE} <= kinds, sorted(hex(k) for k in kinds)
    assert all(type(m) is SharedFrame for m in seen)
    boot_ups = [m for m in seen if m.arbitration_id >> 7 == 0xE and m.data == b"\x00"]
    assert {m.arbitration_id & 0x7F for m in boot_ups} == set(range(1, 9))
    sdo = [m for m in seen if 0x581 <= m.arbitration_id <= 0x588]
    assert sdo and all(m.is_rx and len(m.data) == 8 for m in sdo)
    scs = {struct.unpack_from("<B", m.data)[0] >> 5 for m in sdo}
    assert {2, 3, 0} <= scs  # upload and download responses, a segment


def test_dispatch_in_the_senders_thread() -> None:
    """hold() + dispatch_in_sender(): the frames queued so far, then every new one, reach the
    listeners in the sending thread before send() returns; the Notifier's thread gets none;
    a failing listener is reported to its on_error, not to the sender; None: queued again."""
    ch = _channel()
    tx = can.Bus(interface="inprocess", channel=ch)
    rx = can.Bus(interface="inprocess", channel=ch)
    got: list[tuple[int, int]] = []
    errors: list[Exception] = []

    class Record(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            got.append((msg.arbitration_id, threading.get_ident()))

    class Fail(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            raise ValueError("no")

        def on_error(self, exc: Exception) -> None:
            errors.append(exc)

    try:
        tx.send(_frame(0x100))  # queued before the switch
        rx.hold()
        notifier = can.Notifier(rx, [Record(), Fail()], timeout=0.01)
        time.sleep(0.05)
        assert got == []  # held: the Notifier's thread gets nothing
        rx.dispatch_in_sender(notifier.listeners)
        assert got == [(0x100, threading.get_ident())]  # the queued one, dispatched here
        done = threading.Event()

        def other() -> None:
            for i in range(1, 4):
                tx.send(_frame(0x100 + i))
            done.set()

        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert [i for i, _ in got] == [0x100, 0x101, 0x102, 0x103]
        assert {tid for _, tid in got[1:]} == {t.ident}  # in the sender's thread
        assert len(errors) == 4 and all(isinstance(e, ValueError) for e in errors)
        rx.dispatch_in_sender(None)
        tx.send(_frame(0x200))
        deadline = time.monotonic() + 2.0
        while len(got) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert got[-1][0] == 0x200 and got[-1][1] not in (threading.get_ident(), t.ident)
        notifier.stop()
    finally:
        tx.shutdown()
        rx.shutdown()


@pytest.mark.parametrize("interface", ["inprocess", "virtual"])
def test_lockstep_sync_is_answered_in_the_masters_thread(interface: str) -> None:
    """Master and drives on simulated time (lockstep) on this interface: sync() returns with
    every node's answer handled (no wait), in the thread that sent the SYNC; on python-can's
    virtual bus the same master still works, through the receive threads."""
    cfg = config.load()
    ch = _channel()
    sim_bus = can.Bus(interface=interface, channel=ch)
    bus = can.Bus(interface=interface, channel=ch, receive_own_messages=True)
    drives = MotorNodes(sim_bus, cfg, EDS, sync_clock=True)
    answered: list[int] = []
    drives.on_cycle_done = lambda sync, frames: answered.append(threading.get_ident())
    drives.start()
    mc = MotorController(cfg, bus, EDS, sync_clock=True)

    async def main() -> None:
        try:
            await mc.start()
            mc.set_targets(np.zeros(4), np.full(4, 1.0))
            for _ in range(20):
                mc.sync()
                if interface == "inprocess":
                    assert mc.feedback().stale_nodes == []  # answered within sync()
                    assert answered[-1] == threading.get_ident()
                fb = await mc.wait_feedback(2.0)
                assert fb.stale_nodes == []
        finally:
            await mc.close()

    try:
        asyncio.run(main())
    finally:
        drives.stop()
        bus.shutdown()
        sim_bus.shutdown()
    assert len(answered) >= 20
    if interface == "virtual":
        assert threading.get_ident() not in answered


def test_tpdo_samplers_give_what_the_object_dictionary_gives() -> None:
    """The drives sample their TPDOs through one call per entry (firmware_sim/drives.py
    _sampler): bit for bit what value() (the object dictionary's live values) gives, over
    random motor states, halves (round half to even) and the torque clip included."""
    cfg = config.load()
    ch = _channel()
    sim_bus = can.Bus(interface="inprocess", channel=ch)
    nodes = MotorNodes(sim_bus, cfg, EDS)
    rng = np.random.default_rng(7)
    try:
        m = nodes.motors
        cpr = nodes.units["drive"].counts_per_rad
        for trial in range(300):
            for arr in (m.theta, m.delta, m.w, m.delta_rate):
                arr[:] = rng.normal(0.0, 10.0 ** rng.integers(-3, 3), 4)
            m.torque[:] = rng.normal(0.0, 10.0 ** rng.integers(-2, 4), 4)
            if trial % 3 == 0:  # exact halves of a count
                m.theta[:] = (np.arange(4) + 0.5) / cpr
            checked = 0
            for node in nodes.nodes:
                for pdo in node.tpdos:
                    for sample, (index, sub, _bits) in zip(pdo.samplers, pdo.entries, strict=True):
                        got, want = sample(), node.value(index, sub)
                        assert got == want and type(got) is int, (node.id, hex(index), got, want)
                        checked += 1
            assert checked >= 8 * 4
    finally:
        sim_bus.shutdown()


def test_the_sim_profile_uses_it_and_virtual_still_names_the_builtin_simulator() -> None:
    from rover_hil import backends

    assert config.load(bus="sim").bus.interface == "inprocess"
    for interface in ("inprocess", "virtual"):
        cfg = config.load(bus="sim", overrides=[f"bus.interface={interface}"])
        assert backends.is_builtin(cfg)
        io = backends.rover_io(cfg)
        assert io.lockstep and io.far_end["simulator"] == "builtin"
    assert not backends.is_builtin(config.load(bus="vcan"))


def test_on_pythons_virtual_bus_a_run_is_bit_for_bit_the_recorded_one(tmp_path: Path) -> None:
    """The ideal reference was recorded on python-can's virtual bus (a receive thread per
    bus); the sim profile's inprocess bus (dispatch in the sender's thread) reproduces it in
    tests/test_ideal_reference.py. The other way round: on virtual a case still does."""
    import importlib.util
    import json

    root = Path(__file__).resolve().parent.parent
    spec = importlib.util.spec_from_file_location(
        "ideal_reference", root / "tools/ideal_reference.py"
    )
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)  # type: ignore[union-attr]
    if ref.unreproducible():
        pytest.skip(ref.unreproducible())
    name = "none-10deg"
    # On the recorded OpenBLAS kernels, in a child process (tools/ideal_reference.py).
    got = ref.run_cases({name: ref.CASES[name]}, ["--set", "bus.interface=virtual"])[name]
    assert "interface: virtual," in got["config_yaml"]  # the run's own config
    want = json.loads(ref.GOLDEN.read_text())[name]
    assert ref.compare(name, want, got) == []


def test_lockstep_bring_up_leaves_the_drives_as_a_full_pdo_rebuild_would() -> None:
    """Lockstep on this bus, the master brings the nodes up one by one in one thread, and a
    drive rebuilds its live PDOs only on writes that can change them (a COB-ID, or a record
    of a valid PDO): every drive ends OPERATION ENABLED with exactly the PDOs a rebuild from
    its object dictionary gives, after far fewer rebuilds than PDO writes."""
    cfg = config.load()
    ch = _channel()
    sim_bus = can.Bus(interface="inprocess", channel=ch)
    bus = can.Bus(interface="inprocess", channel=ch, receive_own_messages=True)
    drives = MotorNodes(sim_bus, cfg, EDS, sync_clock=True)
    rebuilds = {"n": 0}
    for drv in drives.nodes:
        rebuild = drv.rebuild_pdos

        def counted(rebuild=rebuild) -> None:
            rebuilds["n"] += 1
            rebuild()

        drv.rebuild_pdos = counted
    drives.start()
    mc = MotorController(cfg, bus, EDS, sync_clock=True)
    pdo_writes = []

    class PdoWrites(can.Listener):  # SDO download requests to 0x1400-0x1BFF
        def on_message_received(self, m: can.Message) -> None:
            if 0x601 <= m.arbitration_id <= 0x608 and m.data[0] >> 5 == 1:
                if 0x1400 <= struct.unpack_from("<H", m.data, 1)[0] <= 0x1BFF:
                    pdo_writes.append(m)

    mc.add_listener(PdoWrites())

    def layout(drv) -> tuple:
        tx = [(p.cob_id, p.trans_type, tuple(p.entries)) for p in drv.tpdos]
        rx = sorted((k, p.trans_type, tuple(p.entries)) for k, p in drv.rpdos.items())
        return tx, rx

    async def main() -> None:
        try:
            await mc.start()
            assert all(drives.state(n) is cia402.State.OPERATION_ENABLED for n in range(1, 9))
        finally:
            await mc.close()

    try:
        asyncio.run(main())
        for drv in drives.nodes:
            kept = layout(drv)
            assert kept[0] and kept[1]
            type(drv).rebuild_pdos(drv)
            assert layout(drv) == kept, drv.id
    finally:
        drives.stop()
        bus.shutdown()
        sim_bus.shutdown()
    assert len(pdo_writes) > 100 and rebuilds["n"] < len(pdo_writes) / 2


def test_an_own_copy_wakes_no_waiting_recv_and_still_comes_before_the_answer() -> None:
    """A recv() already waiting is not woken by the bus's own copy (a wake for a frame only
    the log reads); it gets that copy first when another node's frame wakes it, or at its
    time-out; a recv() that starts after the send gets it at once."""
    ch = _channel()
    master = can.Bus(interface="inprocess", channel=ch, receive_own_messages=True)
    drive = can.Bus(interface="inprocess", channel=ch)
    try:
        got: list = []
        waiting = threading.Thread(target=lambda: got.append((master.recv(5.0), time.monotonic())))
        waiting.start()
        time.sleep(0.05)  # the reader waits in recv()
        master.send(_frame(0x080))  # SYNC
        time.sleep(0.2)
        assert got == []  # not woken by its own copy
        assert drive.recv(1.0).arbitration_id == 0x080
        drive.send(_frame(0x181, b"\x01"))  # the answer wakes it: own SYNC first
        waiting.join(5.0)
        ((own, _),) = got
        assert own.arbitration_id == 0x080 and not own.is_rx
        answer = master.recv(0)
        assert answer.arbitration_id == 0x181 and answer.is_rx
        # A time-out with only an own copy sent meanwhile returns it.
        got.clear()
        waiting = threading.Thread(target=lambda: got.append((master.recv(0.3), time.monotonic())))
        t0 = time.monotonic()
        waiting.start()
        time.sleep(0.05)
        master.send(_frame(0x080))
        waiting.join(5.0)
        ((own, t_rx),) = got
        assert own.arbitration_id == 0x080 and not own.is_rx and t_rx - t0 >= 0.3
        # Not waiting: at once.
        master.send(_frame(0x080))
        assert master.recv(0).arbitration_id == 0x080
    finally:
        master.shutdown()
        drive.shutdown()
