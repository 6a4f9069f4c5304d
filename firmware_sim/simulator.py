"""The simulated rover: eight drive firmwares, the plant on sand, the sensors and the
faults, advanced in lockstep with the master's SYNC.

On every SYNC frame the drives call `on_sync`, which advances motors and plant by one SYNC
period, writes the serial sensors' samples, renders the camera frames that fell in the
period and applies the fault schedule; only then do the drives sample and send their
TPDOs. So the same simulator runs in real time (the master sends SYNC on the wall clock) or
as fast as the master can go (the master's clock is simulated), with no second code path.

Ground truth is kept here (`truth()`) for evaluation and never enters a sensor path; it
carries the exact pose and, under "mocap", the pose as the paper's motion-capture camera
measures it (firmware_sim.mocap).

Profiles (config sim.profile): "ideal" is the reference simulator (the plant runs the
controller's own wheel-force table, the sensors are near perfect); "field" adds
firmware_sim.field (soil field, undulating bed, lugged wheels, steering offsets, backlash,
dig-in) and the field sensor models. The ideal code path is kept as it was, bit for bit.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from firmware_sim.drives import MotorNodes
from firmware_sim.mocap import MotionCapture
from firmware_sim.plant import PlantState, RoverPlant
from firmware_sim.serial_sensors import (
    FieldGyroEmulator,
    FieldInclinometerEmulator,
    GyroEmulator,
    InclinometerEmulator,
    SerialLink,
)
from rover_hil.config import Config
from rover_hil.faults import FaultSpec
from rover_hil.lut_cache import load_or_build_table
from rover_hil.physics.kinematics import roll_pitch_on_slope

log = logging.getLogger(__name__)

EDS_PATH = Path(__file__).resolve().parent.parent / "config" / "drives.eds"
# CiA 301 error code "internal software": what the drives report when the model fails.
EMCY_SIMULATOR_FAILED = 0x6100


def build_wheel_tables(cfg: Config, *, seed: int = 0, slope_rad: float = 0.0) -> None:
    """Make sure the wheel-force tables a SimRig of this configuration loads are in the cache
    (rover_hil/lut_cache.py), building the missing ones now. For a process that starts later
    where building is slow or the cache cannot be written: the VM job's firmware-sim, in a
    guest that runs Python 20x slower on a read-only view of this machine's cache, would
    otherwise build its table there (about 24 s against 1 s here)."""
    if cfg.sim.profile == "field":
        from firmware_sim.field import FieldRig

        FieldRig(cfg, seed, slope_rad=slope_rad)  # its packed table, one table per level
    else:
        load_or_build_table(cfg.sim_soil, cfg.rover.wheel, cfg.rover.environment.gravity_m_s2)


@dataclass
class _FaultState:
    spec: FaultSpec
    started: bool = False
    ended: bool = False


class SimRig:
    """Everything on the far side of the wires, for one run."""

    def __init__(
        self,
        cfg: Config,
        bus: can.BusABC,
        *,
        slope_rad: float,
        seed: int = 0,
        faults: list[FaultSpec] = (),  # type: ignore[assignment]
        serial_mode: str = "inprocess",  # "inprocess" | "loop" | "pty"
        pace_serial: bool = False,
        camera_sinks: list[Any] = (),  # type: ignore[assignment]  # callables (image, t_s, seq)
        # Lockstep (the bridge on simulated time): called with (SYNC number, frames sent,
        # serial bytes written) once a SYNC is answered; the drives' heartbeats then run on
        # simulated time too. None: real time.
        on_cycle: Any = None,
    ) -> None:
        self.cfg = cfg
        self.slope_rad = slope_rad
        self.period_s = 1.0 / cfg.control.loops.sensor_hz
        self.rng = np.random.default_rng(seed)
        self.field: Any = None
        if cfg.sim.profile == "field":
            from firmware_sim.field import FieldRig

            self.field = FieldRig(cfg, seed, slope_rad=slope_rad)
            rover, force_model = self.field.rover, self.field.force_model
            gyro_cls, incl_cls = FieldGyroEmulator, FieldInclinometerEmulator
        else:
            table = load_or_build_table(
                cfg.sim_soil, cfg.rover.wheel, cfg.rover.environment.gravity_m_s2
            )
            rover, force_model = cfg.rover, table.evaluate
            gyro_cls, incl_cls = GyroEmulator, InclinometerEmulator
        self.plant = RoverPlant(
            rover, slope_rad, force_model, step_s=cfg.sim.plant.step_s, params=cfg.sim.plant
        )
        # Frames are rendered only when someone looks: a run without VO skips the cost.
        sinks = list(camera_sinks)
        self.camera = None
        if sinks:  # firmware_sim.camera brings OpenCV: imported only for a camera
            from firmware_sim.camera import CameraSim
        if sinks and self.field is not None:
            self.camera = CameraSim(
                cfg.sensors.camera,
                cfg.sim.camera,
                sinks,
                errors=self.field.camera,
                conditions=self.field.camera_conditions,
            )
        elif sinks:
            self.camera = CameraSim(cfg.sensors.camera, cfg.sim.camera, sinks)
        if self.camera is not None:
            # The sand under the start pose (and, in the background, around it), from now on,
            # beside the drives' construction and the bridge's start-up.
            st = self.plant.state
            self.camera.warm_up(st.x_m, st.y_m, st.yaw_rad)
        self.drives = MotorNodes(bus, cfg, EDS_PATH, sync_clock=on_cycle is not None)
        self.drives.on_sync = self._on_sync
        self.gyro = gyro_cls(cfg, np.random.default_rng(self.rng.integers(1 << 63)))
        self.inclinometer = incl_cls(cfg, np.random.default_rng(self.rng.integers(1 << 63)))
        self.mocap = MotionCapture(cfg.sim.mocap, seed) if cfg.sim.mocap is not None else None
        quantum = cfg.sim.sensors.serial_pace_quantum_s
        self.gyro_link, self.incl_link = (
            SerialLink(
                mode=serial_mode, baud=port.baud, pace=pace_serial, name=name, quantum_s=quantum
            )
            for name, port in (
                ("gyro", cfg.sensors.gyro),
                ("inclinometer", cfg.sensors.inclinometer),
            )
        )
        self._lockstep = on_cycle is not None
        if on_cycle is not None:
            # Lockstep: once a SYNC is answered, the bridge learns what it may wait for (the
            # frames and serial bytes written so far) instead of guessing how long it takes.
            links = (("gyro", self.gyro_link), ("inclinometer", self.incl_link))

            def cycle_done(sync: int, frames: int) -> None:
                on_cycle(sync, frames, {name: ln.bytes_written for name, ln in links})

            self.drives.on_cycle_done = cycle_done
        self.faults = [_FaultState(f) for f in faults]
        self.t_s = 0.0
        self.sync_count = 0
        self.failure: str | None = None  # why the simulated rover died, once it has
        self._lock = threading.Lock()
        self._truth: dict = {}
        self._update_truth()

    # ------------------------------------------------------------------ lifecycle
    @property
    def gyro_port(self) -> Any:
        return self.gyro_link.bridge_end

    @property
    def inclinometer_port(self) -> Any:
        return self.incl_link.bridge_end

    def start(self) -> None:
        if self.camera is not None and not self._lockstep:
            # Real time: no SYNC may wait for the start's sand. Lockstep: the first frame
            # waits for it, while the bridge brings the drives up.
            self.camera.wait_warmed_up()
        self.drives.start()

    def stop(self) -> None:
        self.drives.stop()
        self.gyro_link.close()
        self.incl_link.close()
        if self.camera is not None:
            self.camera.close()  # its warm-up, tile prefetch and noise threads

    # ------------------------------------------------------------------ lockstep
    def _on_sync(self) -> None:
        """One SYNC period of simulated time (runs in the CAN receive thread). If the
        simulated rover itself fails (an exception in the plant, the field or a sensor
        model), it is dead from then on: logged once with its traceback, and every drive
        faults with EMCY 0x6100 (CiA 301: internal software), as a real drive's firmware
        would, so that the bridge stops the run on a drive fault instead of driving on
        with a simulation whose time and sensors stopped."""
        if self.failure is not None:
            return
        try:
            self._advance()
        except Exception as e:  # noqa: BLE001 - any failure of the model ends the model
            self.failure = f"{type(e).__name__}: {e}"
            log.error(  # the console line gets the exception's text, the run log its traceback
                "the simulated rover failed at %.3f s (SYNC %d); its drives fault (EMCY 0x%04X)",
                self.t_s,
                self.sync_count + 1,
                EMCY_SIMULATOR_FAILED,
                exc_info=True,
            )
            for node_id in self.drives.by_id:
                self.drives.emcy(node_id, EMCY_SIMULATOR_FAILED)

    def _advance(self) -> None:
        """Motors, plant, sensors and truth by one SYNC period."""
        dt = self.period_s
        t_end = self.t_s + dt
        self._apply_faults(t_end)
        # Motors and plant in substeps so that the soil torque feeds the motor model.
        n = max(1, math.ceil(dt / self.cfg.sim.plant.step_s - 1e-9))
        h = dt / n
        field, plant, drives = self.field, self.plant, self.drives
        if field is not None:
            field.contact(plant, dt)
        for _ in range(n):
            drives.step(h)
            if field is None:
                plant.step(h, drives.steering_rad(), drives.wheel_rates_rad_s())
            else:
                steer, rate = field.drivetrain(
                    drives.steering_rad(), drives.wheel_angles_rad(), drives.wheel_rates_rad_s()
                )
                plant.step(h, steer, rate)
            drives.set_load_torque(plant.wheel_load_torques())
        self.t_s = t_end
        self.sync_count += 1
        st = plant.state
        if field is None:
            roll, pitch = roll_pitch_on_slope(self.slope_rad, st.yaw_rad)
        else:
            roll, pitch = field.attitude(self.plant, dt)
        self.gyro_link.write(self.gyro.frame(t_end, st.yaw_rate_rad_s))
        self.incl_link.write(self.inclinometer.frame(t_end, roll, pitch))
        if self.camera is not None:
            vx, vy = self.plant.body_velocity_world()
            self.camera.step(t_end, st.x_m, st.y_m, st.yaw_rad, vx, vy, st.yaw_rate_rad_s)
        self._update_truth(st)

    def _update_truth(self, st: PlantState | None = None) -> None:
        """The truth at the plant's state `st` (read from the plant when not given)."""
        if st is None:
            st = self.plant.state
        s, b = self.plant.wheel_slips()
        if self.mocap is not None:
            self.mocap.update(self.t_s, st.x_m, st.y_m, st.yaw_rad)
        with self._lock:
            self._truth = {
                "t_s": self.t_s,
                "x_m": st.x_m,
                "y_m": st.y_m,
                "yaw_rad": st.yaw_rad,
                "vbx_m_s": st.vbx_m_s,
                "vby_m_s": st.vby_m_s,
                "yaw_rate_rad_s": st.yaw_rate_rad_s,
                "slip_ratio": s.tolist(),  # the same Python floats as float() of each
                "slip_angle_rad": b.tolist(),
            }
            if self.mocap is not None and self.mocap.latest is not None:
                self._truth["mocap"] = dict(self.mocap.latest)

    def truth(self) -> dict:
        with self._lock:
            return dict(self._truth)

    # ------------------------------------------------------------------ faults
    def _apply_faults(self, t: float) -> None:
        for fs in self.faults:
            f = fs.spec
            if not fs.started and t >= f.start_s:
                fs.started = True
                log.info("fault %s starts at %.2f s", f.text, t)
                self._fault(f, True)
            if fs.started and not fs.ended and f.duration_s is not None:
                if t >= f.start_s + f.duration_s:
                    fs.ended = True
                    self._fault(f, False)

    def _fault(self, f: FaultSpec, on: bool) -> None:
        k = f.kind
        if k == "drop-node":
            if on:
                self.drives.drop_node(int(f.target))
            else:
                self.drives.revive_node(int(f.target))
        elif k == "reboot-node":
            if on:
                self.drives.drop_node(int(f.target))
                # Boots again after the drop's duration, or half a second by default.
                delay = f.duration_s if f.duration_s is not None else 0.5
                self.faults.append(
                    _FaultState(FaultSpec("revive-node", f.target, self.t_s + delay, None, f.text))
                )
        elif k == "revive-node":
            if on:
                self.drives.revive_node(int(f.target))
        elif k == "emcy":
            if on:
                self.drives.emcy(int(f.target), 0x2310)
        elif k == "frame-loss":
            self.drives.set_frame_loss(float(f.target) / 100.0 if on else 0.0, self.rng)
        elif k == "stuck-wheel":
            self.plant.set_wheel_stuck(int(f.target) - 1, on)
            self.drives.lock_wheel(int(f.target) - 1, on)
        elif k == "gyro-dropout":
            self.gyro_link.set_dropout(on)
        elif k == "inclinometer-dropout":
            self.incl_link.set_dropout(on)
        elif k == "serial-garbage":
            link = self.gyro_link if f.target == "gyro" else self.incl_link
            link.set_garbage(16 if on else 0, self.rng)
        elif k == "low-texture":
            if self.camera is not None:
                self.camera.set_low_texture(on)


def create_in_process(cfg: Config, bus: can.BusABC, **kw: Any) -> SimRig:
    """The `rover_hil.simulators:builtin` entry point: a SimRig with in-process serial lines
    (config sim.sensors.serial_line)."""
    return SimRig(cfg, bus, serial_mode=cfg.sim.sensors.serial_line, **kw)


@dataclass
class LinkedFarEnd:
    """A SimRig behind real OS parts, as a separate far end: serial ptys and the camera's
    Unix socket, linked into `link_dir` (gyro, inclinometer, camera.sock) where the bridge's
    hardware builder finds them (bus profile sim_link_dir). `firmware-sim` runs one."""

    rig: SimRig
    server: Any  # firmware_sim.camera.FrameServer, or None without a camera
    link_dir: Path

    def start(self) -> None:
        self.rig.start()

    def stop(self) -> None:
        self.rig.stop()
        if self.server is not None:
            self.server.close()

    def truth(self) -> dict:
        return self.rig.truth()


def create_linked(
    cfg: Config,
    bus: can.BusABC,
    link_dir: Path,
    *,
    faults: list[FaultSpec] = (),  # type: ignore[assignment]
    camera: bool = True,
) -> LinkedFarEnd:
    """The far end of a two-process run (not started): ptys paced at their baud rate, the
    frame server listening, links made. Raises OSError if link_dir cannot be used."""
    from firmware_sim.camera import FrameServer

    link_dir.mkdir(parents=True, exist_ok=True)
    server = None
    sinks = []
    if camera:
        server = FrameServer(link_dir / "camera.sock")
        server.start()
        sinks.append(server.publish)
    try:
        rig = SimRig(
            cfg,
            bus,
            slope_rad=math.radians(cfg.sim.plant.slope_deg),
            seed=cfg.sim.seed,
            faults=faults,
            serial_mode="pty",
            pace_serial=True,
            camera_sinks=sinks,
        )
    except BaseException:
        if server is not None:
            server.close()
        raise
    for name, link in (("gyro", rig.gyro_link), ("inclinometer", rig.incl_link)):
        target = link_dir / name
        if target.is_symlink() or target.exists():
            target.unlink()
        target.symlink_to(link.path)
    return LinkedFarEnd(rig, server, link_dir)
