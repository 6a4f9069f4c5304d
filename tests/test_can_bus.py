"""drivers/can_bus.py: the frame gate in front of canopen, and periodic frames on one schedule."""

from __future__ import annotations

import threading
import time
import uuid

import can
import canopen
import pytest

from drivers.can_bus import (
    PeriodicFrames,
    connect_network,
    disconnect_network,
    gate_canopen,
)


class _Sent:
    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, can_id: int, data: bytes) -> None:
        with self.lock:
            self.frames.append((time.monotonic(), can_id, bytes(data)))


def test_timer_and_poll_late_share_one_schedule() -> None:
    """Polled on every 'SYNC' (every 2 ms here), the frames still come once per period: the
    SYNC path sends only what the timer thread is late with (issue 18, item 9)."""
    sent = _Sent()
    frames = PeriodicFrames(sent, "test-periodic")
    try:
        frames.add(0x77F, b"\x05", 0.05)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            frames.poll_late()
            time.sleep(0.002)
    finally:
        frames.close()
    t = [f[0] for f in sent.frames]
    iv = [b - a for a, b in zip(t, t[1:], strict=False)]
    assert 14 <= len(t) <= 21 and min(iv) >= 0.025, (len(t), min(iv))
    assert t[0] - t0 >= 0.04  # the first one a period after add()


def test_a_late_beat_is_sent_once_whoever_sends_it() -> None:
    sent = _Sent()
    frames = PeriodicFrames(sent, "test-periodic")
    try:
        task = frames.add(0x701, b"\x7f", 5.0)
        later = time.monotonic() + 5.1  # the timer thread has not run yet: 'late'
        frames.poll_late(later)
        frames.poll_late(later)
        frames.poll_late(later + 1.0)  # within half a period of the one sent
        task.update(b"\x05")
        frames.poll_late(later + 5.0)
    finally:
        frames.close()
    assert [f[2] for f in sent.frames] == [b"\x7f", b"\x05"]


class _KernelBus(can.BusABC):
    """A bus whose periodic sending is done by 'the kernel' (like SocketCAN's BCM: a frame
    when the timer starts, then one per period)."""

    def __init__(self) -> None:
        super().__init__(channel="k")
        self.started: list = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise AssertionError("the kernel sends periodic frames, not send()")

    def _recv_internal(self, timeout):  # noqa: ANN001, ANN202
        return None, False

    def _send_periodic_internal(  # noqa: ANN202
        self,
        msgs,
        period,
        duration=None,
        autostart=True,
        modifier_callback=None,  # noqa: ANN001
    ):
        bus = self

        class Task(can.broadcastmanager.ModifiableCyclicTaskABC):
            def __init__(self) -> None:
                super().__init__(msgs, period)
                self.data: list[bytes] = [bytes(self.messages[0].data)]
                if autostart:
                    self.start()

            def start(self) -> None:
                bus.started.append(self)

            def stop(self) -> None:
                bus.started.remove(self)

            def modify_data(self, messages) -> None:  # noqa: ANN001
                self.data.append(bytes(messages.data))

        return Task()


def test_on_a_kernel_timer_bus_the_first_beat_starts_the_kernel_task() -> None:
    """On SocketCAN the broadcast manager times the heartbeat from the first beat on (a
    starved Python process cannot delay it: in the VM bring-up a thread-timed master
    heartbeat was late by more than 300 ms). Starting a BCM task sends a frame, so it is
    started when the first beat is due: one period after add(), as CiA 301 wants after a
    boot-up."""
    sent = _Sent()
    bus = _KernelBus()
    frames = PeriodicFrames(sent, "test-periodic", bus=bus)
    try:
        assert frames.kernel_timed
        task = frames.add(0x701, b"\x7f", 5.0)
        frames.poll_late(time.monotonic() + 1.0)
        assert bus.started == []  # not due yet
        frames.poll_late(time.monotonic() + 5.1)
        [kt] = bus.started
        task.update(b"\x7f")
        task.update(b"\x05")
        assert kt.data == [b"\x7f", b"\x05"]
        frames.poll_late(time.monotonic() + 20.0)
        assert len(bus.started) == 1  # the kernel sends from here on
        task.stop()
        assert bus.started == []
        frames.add(0x77F, b"\x05", 5.0)
        frames.poll_late(time.monotonic() + 5.1)
    finally:
        frames.close()
    assert bus.started == [] and sent.frames == []  # close() stops kernel tasks too
    bus.shutdown()
    v = can.Bus(interface="virtual", channel=uuid.uuid4().hex)  # a thread per task there
    try:
        frames = PeriodicFrames(sent, "test-periodic", bus=v)
        assert not frames.kernel_timed
        frames.close()
    finally:
        v.shutdown()


def test_the_gate_lets_only_classic_11_bit_data_frames_reach_canopen() -> None:
    channel = uuid.uuid4().hex
    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    foreign: list[can.Message] = []
    got: list[tuple[int, bytes]] = []
    gate_canopen(net, foreign.append)
    net.connect()
    net.subscribe(0x000, lambda cob, data, ts: got.append((cob, bytes(data))))
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        tx.send(can.Message(arbitration_id=0, data=b"\x80\x00", is_extended_id=True))
        tx.send(can.Message(arbitration_id=0, is_remote_frame=True, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0, data=b"\x02\x00", is_fd=True, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0, data=b"\x01\x00", is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while (len(got) < 1 or len(foreign) < 3) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        tx.shutdown()
        net.disconnect()
    assert got == [(0, b"\x01\x00")]
    assert [(m.is_extended_id, m.is_remote_frame, m.is_fd) for m in foreign] == [
        (True, False, False),
        (False, True, False),
        (False, False, True),
    ]


@pytest.mark.parametrize("in_sender_thread", [False, True])
def test_disconnect_wakes_the_notifier_instead_of_waiting_out_its_recv_timeout(
    in_sender_thread: bool,
) -> None:
    """On the in-process bus, disconnect_network ends the Notifier's thread at once: with a
    30 s receive time-out the old stop (join for at most 1 s) left it alive, waiting. A frame
    sent after the stop stays queued for the next reader, and recv() waits again."""
    bus = can.Bus(interface="inprocess", channel=f"wake-{uuid.uuid4().hex}")
    other = can.Bus(interface="inprocess", channel=bus.channel_id)
    try:
        net = canopen.Network(bus)
        net.NOTIFIER_CYCLE = 30.0
        before = set(threading.enumerate())
        connect_network(net, in_sender_thread=in_sender_thread)
        (reader,) = set(threading.enumerate()) - before
        time.sleep(0.05)  # the thread is in its recv() wait
        disconnect_network(net)  # the old stop joined for 1 s, then gave up
        assert not reader.is_alive()
        other.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        assert bus.recv(1.0).data == b"\x01"  # queued, not lost nor a wake-up marker
        t0 = time.monotonic()
        assert bus.recv(0.1) is None and time.monotonic() - t0 >= 0.09  # waits again
    finally:
        other.shutdown()
        bus.shutdown()
