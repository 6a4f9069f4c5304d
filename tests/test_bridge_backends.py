"""One bridge test suite, run against every backend (as python-can runs one back-to-back
suite against each interface): start-up, a short drive, stale feedback, safe stop and
shutdown, each against

- `builtin`: the built-in simulator in this process (backends.builtin_sim_io: lockstep on
  simulated time, serial lines and camera handed over in memory, the truth tap);
- `hardware`: the hardware builder (backends.hardware_io), exactly as on the rover, wired to
  a separate far end through real OS parts: serial ptys and the camera's Unix socket linked
  into the bus profile's sim_link_dir, real CANopen frames on a python-can bus (virtual: the
  kernel here has no CAN; the VM job of tests/test_vcan_two_process.py runs this builder on
  SocketCAN vcan0 with a V4L2 camera from the guest kernel's vivid driver).

The far end is firmware_sim in both cases, so the suite can look at the drives from the far
side (states, wheel rates) and silence a node's PDOs the same way for both.
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from drivers import cia402
from firmware_sim.simulator import create_in_process, create_linked
from rover_hil import backends, config
from rover_hil.control.paths import make_path
from rover_hil.runtime.rover_io import RoverIO
from rover_hil.runtime.session import DriveSession
from rover_hil.telemetry.reader import read_run

pytestmark = pytest.mark.timeout(180)
DRIVE_S = 3.0
NODES = range(1, 9)


@dataclasses.dataclass
class Backend:
    name: str
    cfg: config.Config
    make_io: Callable[[], RoverIO]
    rigs: list  # the far end's SimRig(s), once they exist
    stop_far_end: Callable[[], None] = lambda: None  # builtin: the RoverIO stops it

    @property
    def rig(self) -> Any:
        return self.rigs[-1]


@pytest.fixture(params=["builtin", "hardware"])
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    # The sim bus profile: its 1 s heartbeat timeout because both far ends here share this
    # interpreter with the bridge (config/bus/sim.yaml says why). The ideal simulator
    # profile: this suite judges the bridge and its wires, not the field profile's errors
    # (tests/test_field*.py do), so every VO frame is expected to be accepted. The hardware
    # backend runs on the wall clock in this interpreter beside its far end: on a busy host
    # its 5 Hz loop can miss 5 deadlines in a row (control_overrun, which the supervisor's
    # tests judge); this suite judges the wires, so it allows more.
    overrides = ["sim.profile=ideal", "control.safety.max_consecutive_overruns=1000"]
    base = config.load(bus="sim", overrides=overrides)
    if request.param == "builtin":
        rigs: list = []

        def factory(cfg, bus, **kw):  # noqa: ANN001, ANN003
            rig = create_in_process(cfg, bus, **kw)
            rigs.append(rig)
            return rig

        yield Backend("builtin", base, lambda: backends.builtin_sim_io(base, factory=factory), rigs)
        return
    link = tmp_path / "link"
    bus_cfg = dataclasses.replace(
        base.bus,
        name="linked",
        channel=f"hw-{uuid.uuid4().hex}",
        sim_link_dir=str(link),
    )
    cfg = dataclasses.replace(base, bus=bus_cfg)
    far_bus = can.Bus(interface=bus_cfg.interface, channel=bus_cfg.channel)
    far = create_linked(cfg, far_bus, link)
    far.start()
    stopped: list[bool] = []

    def stop() -> None:
        if not stopped:
            stopped.append(True)
            far.stop()
            far_bus.shutdown()

    try:
        yield Backend("hardware", cfg, lambda: backends.hardware_io(cfg), [far.rig], stop)
    finally:
        stop()


class MutePdos:
    """Far-end fault: `node`'s TPDOs are lost for `syncs` SYNC periods from arm() on (its
    heartbeat and SDO still answer), as a frame lost to bus load would be."""

    def __init__(self, rig: Any, node: int, syncs: int) -> None:
        self.rig, self.syncs = rig, syncs
        self.cobs = {base + node for base in cia402.TPDO_BASE}
        self.net = rig.drives.network
        self._send = self.net.send_message
        self.net.send_message = self.send
        self._send_all = self.net.send_messages  # a SYNC's TPDOs go out through this one
        self.net.send_messages = self.send_all
        self.until: int | None = None
        self.dropped = 0

    def arm(self) -> None:
        if self.until is None:
            self.until = self.rig.sync_count + self.syncs

    def _muted(self, can_id: int) -> bool:
        if self.until is not None and can_id in self.cobs and self.rig.sync_count <= self.until:
            self.dropped += 1
            return True
        return False

    def send(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if not self._muted(can_id):
            self._send(can_id, data, remote)

    def send_all(self, frames: list[tuple[int, bytes]]) -> None:
        self._send_all([(can_id, data) for can_id, data in frames if not self._muted(can_id)])


class Progress:
    """The drive's progress callback (every control step): runs `at(t_s)` once t_s >= t."""

    def __init__(self, t: float, at: Callable[[float], None]) -> None:
        self.t, self.at, self.fired = t, at, None

    def __call__(self, info: dict) -> None:
        if self.fired is None and info["t_s"] >= self.t:
            self.fired = info["t_s"]
            self.at(info["t_s"])


def drive(
    b: Backend, out: Path, *, duration: float = DRIVE_S, progress: Any = None
) -> tuple[dict, DriveSession]:
    session = DriveSession(
        b.cfg,
        make_path("straight", 1.0),
        b.make_io(),
        mode="feedback",
        run_dir=out,
        duration_s=duration,
        progress=progress,
    )
    if progress is not None and hasattr(progress, "bind"):
        progress.bind(session)
    return asyncio.run(session.run()), session


# --------------------------------------------------------------------------- start-up
def test_start_up_brings_every_wire_up(backend: Backend) -> None:
    """Every drive enabled and answering, both serial lines and the camera delivering."""

    async def main() -> dict:
        async with backend.make_io() as io:
            await io.motors.start()
            fb = None
            frames = []
            for _ in range(12):  # the far end produces its samples on SYNC
                io.motors.sync()
                fb = await io.motors.wait_feedback(backend.cfg.control.safety.feedback_timeout_s)
                f = io.camera.latest()
                if f is not None and (not frames or f.seq != frames[-1].seq):
                    frames.append(f)
            gyro = await io.gyro.wait_newer(0, 2.0)
            incl = await io.inclinometer.wait_newer(0, 2.0)
            return {"fb": fb, "frames": frames, "gyro": gyro, "incl": incl}

    r = asyncio.run(main())
    fb = r["fb"]
    assert fb.stale_nodes == [] and fb.wheel_fresh == (True,) * 4
    assert {fb.state[n] for n in NODES} == {"OPERATION ENABLED"}
    assert r["gyro"] is not None and abs(r["gyro"].yaw_rate_rad_s) < 0.1
    assert r["incl"] is not None
    cam = backend.cfg.sensors.camera
    frames = r["frames"]
    assert len(frames) >= 2
    assert all(f.image.shape == (cam.height_px, cam.width_px) for f in frames)
    stamps = [f.timestamp_s for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))


# --------------------------------------------------------------------------- a short drive
def test_a_short_drive_moves_the_rover_along_the_path(backend: Backend, tmp_path: Path) -> None:
    s, _ = drive(backend, tmp_path / "run")
    assert s["exit_reason"] == "duration", s.get("exit_detail")
    assert s["clock"] == ("simulated" if backend.name == "builtin" else "wall")
    # Ground truth only where the far end offers the tap; the estimate always.
    assert s["ground_truth"] is (backend.name == "builtin")
    vd = backend.cfg.control.reference.speed_m_s
    est = s["final_estimate"]
    # Forward along the path (in real time a loaded host costs cycles, hence the wide band).
    assert 0.1 * vd * DRIVE_S < est["x"] < 2.0 * vd * DRIVE_S and abs(est["y"]) < 0.01
    truth = backend.rig.truth()  # the far end's own view agrees
    assert abs(truth["x_m"] - est["x"]) < 0.01
    assert s["serial"]["gyro"]["frames"] > 0 and s["serial"]["inclinometer"]["frames"] > 0
    assert s["vo"]["frames"] > 10 and s["vo"]["rejected"] == 0
    assert not any(e["kind"] == "feedback_missing" for e in s["events"])


# --------------------------------------------------------------------------- stale feedback
def test_stale_feedback_reaches_estimator_telemetry_and_supervisor(
    backend: Backend, tmp_path: Path
) -> None:
    """Node 3 (drive, wheel 3) misses a few SYNCs: the run goes on; the cycles are marked
    (estimator input, /wheels/feedback), the supervisor logs it and its recovery."""
    mute: list[MutePdos] = []

    def at(_t: float) -> None:
        mute.append(MutePdos(backend.rig, 3, 3))
        mute[-1].arm()

    out = tmp_path / "run"
    s, _ = drive(backend, out, progress=Progress(0.6, at))
    assert mute and mute[0].dropped > 0
    assert s["exit_reason"] == "duration", s.get("exit_detail")
    kinds = [(e["kind"], e["node_id"]) for e in s["events"]]
    assert ("feedback_missing", 3) in kinds and ("feedback_recovered", None) in kinds
    assert kinds.index(("feedback_missing", 3)) < kinds.index(("feedback_recovered", None))
    data = read_run(out, topics={"/estimator/input", "/wheels/feedback"})
    fresh = data.topics["/estimator/input"].strings("feedback_fresh")
    assert [True, True, False, True] in fresh
    assert fresh[0] is None and fresh[-1] is None  # fresh before and after
    node3 = data.topics["/wheels/feedback"].strings("fresh.3")
    assert False in node3 and node3[-1] is True


# --------------------------------------------------------------------------- safe stop
class StopAt(Progress):
    """SIGTERM (as the CLI's handler passes it) once the rover is under way."""

    def __init__(self, t: float) -> None:
        super().__init__(t, self._stop)
        self.session: DriveSession | None = None
        self.rates: np.ndarray | None = None

    def bind(self, session: DriveSession) -> None:
        self.session = session

    def _stop(self, _t: float) -> None:
        assert self.session is not None
        self.session.signal("SIGTERM")


def test_a_stop_quick_stops_and_disables_every_drive(backend: Backend, tmp_path: Path) -> None:
    stop = StopAt(1.0)
    s, _ = drive(backend, tmp_path / "run", duration=30.0, progress=stop)
    assert stop.fired is not None
    assert s["exit_reason"] == "signal" and "SIGTERM" in s["exit_detail"]
    assert s["events"][-1]["kind"] == "safe_stop"
    drives = backend.rig.drives
    # Seen from the far end: every drive switched off, every wheel at rest.
    assert {drives.state(n) for n in NODES} == {cia402.State.SWITCH_ON_DISABLED}
    np.testing.assert_allclose(drives.wheel_rates_rad_s(), 0.0, atol=1e-6)
    assert s["duration_s"] < 5.0  # it stopped at once, not at the 30 s duration


# --------------------------------------------------------------------------- shutdown
def test_shutdown_closes_every_wire_and_thread(backend: Backend, tmp_path: Path) -> None:
    before = set(threading.enumerate())
    s, session = drive(backend, tmp_path / "run", duration=1.0)
    assert s["exit_reason"] == "duration"
    io = session.io
    # The far end saw an orderly goodbye: no drive in FAULT, none left enabled.
    assert {backend.rig.drives.state(n) for n in NODES} == {cia402.State.SWITCH_ON_DISABLED}
    # Threads the far end started for this run (a client connection, heartbeat timers) go
    # with it; any other thread still alive was left behind by the bridge side.
    backend.stop_far_end()
    deadline = time.monotonic() + 5.0
    while True:
        left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert [t.name for t in left] == []
    assert io.motors.bus._is_shutdown  # the master's bus (python-can)
