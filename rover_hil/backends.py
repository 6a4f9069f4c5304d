"""The far ends a run can talk to, and the one place that decides which: the builders of
the runtime's RoverIO (rover_hil/runtime/rover_io.py). The runtime never knows which one it
got; everything that depends on it lives here.

- `hardware_io(cfg)`: the rover. The bus profile's CAN interface and channel, the serial
  ports and the V4L2 camera of config/sensors.yaml. A bus profile with `sim_link_dir` is
  the two-process case (firmware-sim on vcan0, say): the serial lines are the ptys and the
  camera is the frame socket firmware-sim links into that folder; everything else is as on
  the rover.
- `builtin_sim_io(cfg, faults)`: firmware_sim in this process, found through the
  `rover_hil.simulators` entry point that firmware_sim registers (pyproject.toml), so
  rover_hil never imports it. A private in-process channel per run (two runs in one
  process never cross-talk), serial lines and camera handed over in memory, fault
  injection, the truth tap, and lockstep: the simulator advances only on SYNC, so a run may
  go on simulated time.
- `rover_io(cfg, faults)`: the choice. A bus profile on an in-process interface
  (`inprocess`, drivers/can_inprocess.py, config/bus/sim.yaml; or python-can's `virtual`)
  has no far end but the built-in simulator; any other is hardware.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Protocol

from rover_hil.config import Config
from rover_hil.errors import UsageError
from rover_hil.faults import FaultSpec
from rover_hil.runtime.rover_io import CycleMark, Motors, RoverIO, closing

# The summary and the bench report name the far end with these keys, whichever it is.
HARDWARE_FAR_END: dict[str, Any] = {
    "simulator": None,
    "slope_deg": None,
    "sim_soil": None,
    "seed": None,
    "sim_profile": None,
}


class InProcessFarEnd(Protocol):
    """What the built-in simulator (firmware_sim.simulator:create_in_process) offers."""

    gyro_port: Any  # what drivers.serial_sensors.open_gyro accepts (path or serial object)
    inclinometer_port: Any

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def truth(self) -> dict: ...


SimFactory = Callable[..., InProcessFarEnd]


def builtin_simulator() -> SimFactory:
    """The factory behind the `rover_hil.simulators:builtin` entry point."""
    for ep in entry_points(group="rover_hil.simulators"):
        if ep.name == "builtin":
            return ep.load()
    raise UsageError(
        "the built-in simulator is not installed (entry point rover_hil.simulators:builtin); "
        "install the project with pip install -e ."
    )


# In-process python-can interfaces: nothing but the built-in simulator can be at their far end.
IN_PROCESS_INTERFACES = frozenset({"inprocess", "virtual"})


def is_builtin(cfg: Config) -> bool:
    """True if the bus profile's far end is the built-in simulator."""
    return cfg.bus.interface in IN_PROCESS_INTERFACES


def rover_io(
    cfg: Config,
    faults: Sequence[FaultSpec] = (),
    *,
    realtime: bool = False,
    camera: bool = True,
    sensors: bool = True,
) -> RoverIO:
    """The RoverIO for the configured bus profile (see the module docstring). `realtime`:
    the built-in simulator paces its serial lines and the run goes on the wall clock
    (hardware always does); `sensors`: open the serial sensors and the camera (the bench
    needs the motors only); `camera`: open the camera too."""
    if is_builtin(cfg):
        return builtin_sim_io(cfg, faults, realtime=realtime, camera=camera, sensors=sensors)
    if faults:
        raise UsageError(
            "--inject works with the built-in simulator only (use firmware-sim --inject)"
        )
    return hardware_io(cfg, camera=camera, sensors=sensors)


# --------------------------------------------------------------------------- shared parts
class _IO(RoverIO):
    cfg: Config
    _early_bus: Any = None  # the master's bus, opened before the far end started

    def _master_bus(self, stack: contextlib.AsyncExitStack) -> Any:
        from drivers.can_bus import open_bus

        # Own frames too, so that can.log holds every frame of the run (SYNC, RPDOs, SDO).
        bus = open_bus(self.cfg.bus, receive_own_messages=True)
        closing(stack, "bus shutdown", bus.shutdown)
        return bus

    def _new_motors(self, stack: contextlib.AsyncExitStack) -> Motors:
        from drivers.motors import MotorController

        bus, self._early_bus = self._early_bus, None
        if bus is None:
            bus = self._master_bus(stack)
        # A lockstep far end: the heartbeats go by simulated time on both sides.
        mc = MotorController(self.cfg, bus=bus, sync_clock=self.lockstep)
        closing(stack, "motor close", mc.close)
        return self._with_listeners(mc)


def _open_serial(
    io: RoverIO, cfg: Config, stack: contextlib.AsyncExitStack, gyro_port: Any, incl_port: Any
) -> None:
    from drivers.serial_sensors import open_gyro, open_inclinometer

    # Lockstep: an in-process line hands its bytes over in the simulator's (writer's) thread.
    lockstep = io.cycle_marks is not None
    io.gyro = open_gyro(gyro_port, cfg.sensors.gyro.baud, in_writer=lockstep)
    closing(stack, "gyro close", io.gyro.close)
    io.inclinometer = open_inclinometer(
        incl_port, cfg.sensors.inclinometer.baud, in_writer=lockstep
    )
    closing(stack, "inclinometer close", io.inclinometer.close)


def _start_camera(io: RoverIO, stack: contextlib.AsyncExitStack, camera: Any) -> None:
    from drivers.camera_frames import CameraError

    try:
        camera.start()
    except CameraError as e:
        camera.close()
        raise UsageError(str(e)) from None
    closing(stack, "camera close", camera.close)
    io.camera = camera


# --------------------------------------------------------------------------- the rover
class _HardwareIO(_IO):
    def __init__(self, cfg: Config, *, camera: bool, sensors: bool) -> None:
        super().__init__(lockstep=False, far_end=HARDWARE_FAR_END)
        self.cfg = cfg
        self._use_camera = camera and sensors
        self._sensors = sensors

    async def _open(self, stack: contextlib.AsyncExitStack) -> None:
        cfg = self.cfg
        link = Path(cfg.bus.sim_link_dir) if cfg.bus.sim_link_dir else None
        if self._sensors:
            if link is not None:
                gyro, incl = str(link / "gyro"), str(link / "inclinometer")
            else:
                gyro, incl = cfg.sensors.gyro.port, cfg.sensors.inclinometer.port
            _open_serial(self, cfg, stack, gyro, incl)
        if self._use_camera:
            from drivers.camera import SocketCamera, V4L2Camera

            cam = (
                SocketCamera(link / "camera.sock")
                if link is not None
                else V4L2Camera.from_config(cfg.sensors.camera)
            )
            _start_camera(self, stack, cam)


def hardware_io(cfg: Config, *, camera: bool = True, sensors: bool = True) -> RoverIO:
    """The rover's own drives and sensors (or firmware-sim behind `sim_link_dir`)."""
    return _HardwareIO(cfg, camera=camera, sensors=sensors)


# --------------------------------------------------------------------------- built-in sim
class _BuiltinSimIO(_IO):
    def __init__(
        self,
        cfg: Config,
        faults: Sequence[FaultSpec],
        *,
        realtime: bool,
        camera: bool,
        sensors: bool,
        factory: SimFactory | None,
    ) -> None:
        super().__init__(
            lockstep=not realtime,
            far_end={
                "simulator": "builtin",
                "slope_deg": cfg.sim.plant.slope_deg,
                "sim_soil": cfg.sim_soil.name,
                "seed": cfg.sim.seed,
                "sim_profile": cfg.sim.profile,
            },
            faults=faults,
        )
        # A private in-process channel per run: two runs in one process never cross-talk.
        bus = dataclasses.replace(cfg.bus, channel=f"{cfg.bus.channel}-{os.getpid()}-{id(self)}")
        self.cfg = dataclasses.replace(cfg, bus=bus)
        self._realtime = realtime
        self._use_camera = camera and sensors
        self._sensors = sensors
        self._factory = factory

    async def _open(self, stack: contextlib.AsyncExitStack) -> None:
        from drivers.can_bus import open_bus

        cfg = self.cfg
        factory = self._factory or builtin_simulator()
        sim_bus = open_bus(cfg.bus)
        closing(stack, "far-end bus shutdown", sim_bus.shutdown)
        camera = None
        if self._use_camera:  # drivers.camera brings OpenCV: a run without camera skips it
            from drivers.camera import InProcessCamera

            camera = InProcessCamera()
        marks = self.cycle_marks
        extra: dict[str, Any] = {}
        if marks is not None:

            def on_cycle(sync: int, frames: int, serial_bytes: dict[str, int]) -> None:
                marks.mark(CycleMark(sync, frames, serial_bytes))

            extra["on_cycle"] = on_cycle
        sim = factory(
            cfg,
            sim_bus,
            slope_rad=math.radians(cfg.sim.plant.slope_deg),
            seed=cfg.sim.seed,
            faults=list(self.faults),
            pace_serial=self._realtime,
            camera_sinks=[camera.push] if camera is not None else [],
            **extra,
        )
        # The master's bus joins the channel before the far end sends its first frame: a
        # CycleMark counts the far end's frames from its start, the master from its bus's.
        self._early_bus = self._master_bus(stack)
        sim.start()
        closing(stack, "simulator stop", sim.stop)
        self.truth = sim.truth
        if self._sensors:
            _open_serial(self, cfg, stack, sim.gyro_port, sim.inclinometer_port)
        if camera is not None:
            _start_camera(self, stack, camera)


def builtin_sim_io(
    cfg: Config,
    faults: Sequence[FaultSpec] = (),
    *,
    realtime: bool = False,
    camera: bool = True,
    sensors: bool = True,
    factory: SimFactory | None = None,
) -> RoverIO:
    """firmware_sim in this process (`factory`: the entry point's, or a test's wrapper)."""
    return _BuiltinSimIO(
        cfg, faults, realtime=realtime, camera=camera, sensors=sensors, factory=factory
    )
