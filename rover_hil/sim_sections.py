"""The simulator's configuration sections (config/sim.yaml): the plant, the simulated
sensors, camera and drives, the field profile and motion capture.

Loaded with the rest of config/ (one --set syntax, one resolved config.yaml per run) but kept
in their own module: the controller and the estimator are given rover_hil/sections.py types
only and never import this one (tests/test_architecture.py checks it). Declarations like
rover_hil/sections.py: field lines alike by design.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from rover_hil.validate import num

# The slopes the plant is validated on (docs/simulator.md); --slope refuses others alike.
SLOPE_LIMIT_DEG = 45.0


@dataclass(frozen=True)
class Plant:
    soil: str
    step_s: float = num(gt=0, le=0.005)
    slope_deg: float = num(ge=-SLOPE_LIMIT_DEG, le=SLOPE_LIMIT_DEG)
    # firmware_sim/plant.py low-speed regularisation of the wheel forces (docs/simulator.md).
    force_low_speed_m_s: float = num(1e-4, gt=0, le=0.01)
    # A wheel's relative velocity change per Newton iterate below which the step is accepted.
    newton_tolerance: float = num(0.02, gt=0, le=1)
    newton_max_iterations: int = num(8, ge=1, le=50)


@dataclass(frozen=True)
class GyroModel:
    # Vibrating-structure yaw gyro: measured = true + bias + white noise, bias random-walks.
    bias_deg_s: float = num()
    bias_drift_deg_s_per_sqrt_s: float = num(ge=0)
    noise_density_deg_s_per_sqrt_hz: float = num(ge=0)
    range_deg_s: float = num(gt=0)


@dataclass(frozen=True)
class InclinometerModel:
    noise_deg: float = num(ge=0)
    # The wire field +DD.DDD cannot carry finer than 0.001 deg (docs/protocol.md).
    resolution_deg: float = num(ge=0.001)


@dataclass(frozen=True)
class SimSensors:
    gyro: GyroModel
    inclinometer: InclinometerModel
    # Paced serial bytes (real-time runs) leave in bursts at most this far apart [s].
    serial_pace_quantum_s: float = num(0.001, ge=0, le=1.0)
    # The built-in simulator's lines: "inprocess" (inprocess://, a chunk per write) or
    # "loop" (pyserial's loop://, a queue put and get per byte; kept to compare against).
    serial_line: Literal["inprocess", "loop"] = "inprocess"


@dataclass(frozen=True)
class SimCamera:
    """The simulated camera and its sand (config/sim.yaml camera:)."""

    texture_seed: int = num(ge=0)
    tile_px: int = num(ge=64, le=4096)
    fine_sigma_px: float = num(gt=0)
    fine_weight: float = num(ge=0)
    medium_sigma_px: float = num(gt=0)
    medium_weight: float = num(ge=0)
    coarse_sigma_px: float = num(gt=0)
    coarse_weight: float = num(ge=0)
    mean_dn: float = num(ge=0, le=255)
    contrast_dn: float = num(gt=0)
    noise_dn: float = num(ge=0)
    exposure_s: float = num(ge=0)
    low_texture_contrast: float = num(ge=0, le=1)
    low_texture_blur_px: float = num(ge=0)
    socket_path: str


@dataclass(frozen=True)
class SimMotors:
    """Physical abilities of the emulated drives (firmware_sim/drives.py), wheel/steering side."""

    drive_accel_max_rad_s2: float = num(gt=0)
    drive_torque_max_nm: float = num(gt=0)
    drive_inertia_kg_m2: float = num(gt=0)
    drive_velocity_tau_s: float = num(gt=0)
    steer_position_tau_s: float = num(gt=0)
    steer_rate_max_deg_s: float | None = num(
        None, gt=0
    )  # None: rover.limits.steering_rate_max_deg_s
    # The emulated firmwares' heartbeat watchdog is a Python thread, not a hardware timer:
    # it checks every watchdog_period_s, and a check later than watchdog_stall_credit_s is
    # its own stall (host pause, GIL), credited instead of blamed on the master.
    watchdog_period_s: float = num(0.005, gt=0)
    watchdog_stall_credit_s: float = num(0.02, gt=0)


# ---- the field profile (config/sim.yaml field:, docs/simulator.md "Profiles") ----
@dataclass(frozen=True)
class SoilFieldModel:
    """Spatial random field of the sand's packing around the nominal soil."""

    correlation_length_m: float = num(gt=0)
    friction_angle_deg_per_sigma: float = num()
    kphi_per_sigma: float = num()  # log change of kphi per sigma of packing
    density_per_sigma: float = num()  # log change of the bulk density per sigma
    kx_per_sigma: float = num()  # log change of kx per sigma
    ky_per_sigma: float = num()
    table_levels_sigma: float = num(gt=0, le=5)  # tables built at -L..+L sigma
    table_step_sigma: float = num(gt=0)  # ... every this many sigma


@dataclass(frozen=True)
class TerrainModel:
    """Surface height of the sand bed about the nominal slope plane."""

    undulation_rms_m: float = num(ge=0)
    undulation_length_m: float = num(gt=0)
    roughness_rms_m: float = num(ge=0)
    roughness_length_m: float = num(gt=0)


@dataclass(frozen=True)
class FieldWheels:
    lug_engagement: float = num(ge=0, le=1)  # r_eff = r + this x lug height
    steering_offset_sd_deg: float = num(ge=0)
    steering_backlash_deg: float = num(ge=0)
    drive_backlash_deg: float = num(ge=0)
    dig_in_contact_lengths: float = num(ge=0)  # 0: no start-up dig-in


@dataclass(frozen=True)
class FieldCamera:
    scale_error_sd: float = num(ge=0, lt=0.2)  # relative, true/configured mm per px - 1
    mount_yaw_sd_deg: float = num(ge=0)
    resolution_mm: float = num(ge=0)  # FWHM of the optics' point spread on the ground
    numerical_aperture: float = num(ge=0, lt=1)  # defocus blur circle = 2 NA |dh|
    vignetting: float = num(ge=0, lt=1)  # relative gain lost at the image corners
    gain_flicker_sd: float = num(ge=0, lt=0.5)  # per-frame illumination gain
    contrast_sd: float = num(ge=0, lt=1)  # relative texture contrast over the ground
    contrast_length_m: float = num(gt=0)


@dataclass(frozen=True)
class FieldGyro:
    part: str
    turn_on_bias_sd_deg_s: float = num(ge=0)
    bias_instability_deg_s: float = num(ge=0)
    bias_correlation_time_s: float = num(gt=0)
    noise_density_deg_s_per_sqrt_hz: float = num(ge=0)
    scale_factor_sd: float = num(ge=0, lt=0.5)
    range_deg_s: float = num(gt=0)


@dataclass(frozen=True)
class FieldInclinometer:
    part: str
    noise_deg: float = num(ge=0)
    resolution_deg: float = num(ge=0.001)
    time_constant_s: float = num(ge=0)
    offset_sd_deg: float = num(ge=0)


@dataclass(frozen=True)
class FieldProfile:
    soil: str  # the sand's nominal soil (config/soil/NAME.yaml) in this profile
    soil_field: SoilFieldModel
    terrain: TerrainModel
    wheels: FieldWheels
    camera: FieldCamera
    gyro: FieldGyro
    inclinometer: FieldInclinometer


@dataclass(frozen=True)
class MocapConfig:
    """The paper's ground truth: a stereo motion-capture camera watching two reflectors."""

    accuracy_m: float = num(ge=0)  # horizontal rms error of one reflector
    rate_hz: float = num(gt=0)
    reflector_baseline_m: float = num(gt=0)  # front and rear reflector, on the centre line


@dataclass(frozen=True)
class SimConfig:
    plant: Plant
    sensors: SimSensors
    camera: SimCamera
    seed: int = num(ge=0)
    motors: SimMotors
    # "ideal": the reference simulator (the controller's own model, near-perfect sensors);
    # "field": the field profile below on top of it (docs/simulator.md, "Profiles").
    profile: Literal["ideal", "field"] = "ideal"
    field: FieldProfile | None = None
    mocap: MocapConfig | None = None

    @property
    def nominal_soil(self) -> str:
        """The simulated sand's soil name when none is given: the profile's."""
        if self.profile == "field" and self.field is not None:
            return self.field.soil
        return self.plant.soil
