"""The bridge's configuration sections: rover, soil, control, sensors, bus and drives.

Typed, frozen dataclasses with the rules of every key (rover_hil/validate.py checks them);
config/ holds the values. The core is given these (never the whole Config, which also holds
the simulator's sections of rover_hil/sim_sections.py): pure, no file reading. Sections are
declarations, one dataclass per YAML mapping: their field lines look alike by design (the
`duplicates` report lists them as same-shape pairs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from rover_hil.validate import num

WHEEL_NAMES = ("front-left", "rear-left", "rear-right", "front-right")


# --------------------------------------------------------------------------- rover
@dataclass(frozen=True)
class Geometry:
    lf_m: float = num(gt=0)
    lr_m: float = num(gt=0)
    dL_m: float = num(gt=0)
    dR_m: float = num(gt=0)
    H_m: float = num(ge=0)
    mass_kg: float = num(gt=0)
    yaw_inertia_kg_m2: float = num(gt=0)


@dataclass(frozen=True)
class Wheel:
    radius_m: float = num(gt=0)
    width_m: float = num(gt=0)
    lug_height_m: float = num(0.0, ge=0)


@dataclass(frozen=True)
class Limits:
    steering_max_deg: float = num(gt=0, le=90)
    steering_rate_max_deg_s: float = num(gt=0)
    wheel_rate_max_rad_s: float = num(gt=0)


@dataclass(frozen=True)
class Environment:
    gravity_m_s2: float = num(gt=0)


@dataclass(frozen=True)
class RoverConfig:
    geometry: Geometry
    wheel: Wheel
    limits: Limits
    environment: Environment

    @property
    def weight_n(self) -> float:
        return self.geometry.mass_kg * self.environment.gravity_m_s2


# --------------------------------------------------------------------------- soil
@dataclass(frozen=True)
class SoilConfig:
    name: str
    cohesion_pa: float = num(ge=0)
    friction_angle_deg: float = num(gt=0, lt=90)
    kc: float = num()
    kphi: float = num(gt=0)
    density_kg_m3: float = num(gt=0)
    n: float = num(gt=0)
    kx_m: float = num(gt=0)
    ky_m: float = num(gt=0)
    a0: float = num(ge=0, le=1)
    a1: float = num(ge=-1, le=1)
    sinkage_ratio_lambda: float = num(0.0, ge=0, le=1)
    # Optional slip-angle dependence of the shear moduli: k(beta) = k (1 + c |beta|/rad).
    kx_per_rad: float = num(0.0)
    ky_per_rad: float = num(0.0)
    # What a fitted soil was fitted to; free-form, kept for the record.
    fit: dict[str, Any] | None = None


# --------------------------------------------------------------------------- control
@dataclass(frozen=True)
class Gains:
    k1: float = num(ge=0)
    k2: float = num(ge=0)
    k3: float = num(ge=0)
    k4: float = num(ge=0)
    k5: float = num(ge=0)
    k6: float = num(ge=0)


@dataclass(frozen=True)
class Reference:
    speed_m_s: float = num(gt=0)
    slip_ratio: float = num(ge=0, lt=1)


@dataclass(frozen=True)
class Baseline:
    wheel_rate_rad_s: float = num()


@dataclass(frozen=True)
class Loops:
    sensor_hz: float = num(gt=0, le=1000)
    control_hz: float = num(gt=0, le=1000)


@dataclass(frozen=True)
class Model:
    soil: str


@dataclass(frozen=True)
class Safety:
    sensor_stale_samples: int = num(ge=1)
    vo_stale_frames: int = num(ge=1)
    gyro_max_dropout_s: float = num(ge=0)
    inclinometer_max_dropout_s: float = num(ge=0)
    vo_max_dropout_s: float = num(ge=0)
    max_consecutive_overruns: int = num(ge=1)
    max_lateral_error_m: float = num(gt=0)
    max_slip_ratio: float = num(gt=0, le=1)
    max_slip_time_s: float = num(gt=0)
    feedback_timeout_s: float = num(gt=0)
    lockstep_stall_limit_s: float = num(gt=0)
    stall_rate_error_rad_s: float = num(gt=0)
    stall_time_s: float = num(gt=0)


@dataclass(frozen=True)
class EstimatorConfig:
    """Tuning of rover_hil.estimation.estimator (a complementary filter)."""

    velocity_time_constant_s: float = num(gt=0)  # low-pass of the VO body velocity
    slope_time_constant_s: float = num(gt=0)  # low-pass of the inclinometer slope
    yaw_correction_gain: float = num(ge=0, le=1)  # share of the VO-gyro yaw gap applied
    bias_time_constant_s: float = num(gt=0)  # gyro bias learning from VO dyaw
    vo_timeout_s: float = num(gt=0)  # no good VO for longer: dead reckoning, vo_stale
    vo_min_confidence: float = num(ge=0, le=1)
    standstill_speed_m_s: float = num(gt=0)
    # Heading source: "fused" (gyro corrected by the VO yaw, the default) or "gyro" (the
    # paper: the gyro integrated alone, VO gives position only).
    heading: Literal["fused", "gyro"] = "fused"


@dataclass(frozen=True)
class FeedForwardTuning:
    replan_step_deg: float = num(gt=0)  # slope estimate quantised to this before planning


@dataclass(frozen=True)
class MergedTuning:
    correction_time_constant_s: float = num(gt=0)  # low-pass of the model's slip error
    heading_integral_gain: float = num(ge=0)  # [1/s^2] I action on theta_e, both pairs
    heading_integral_limit_rad_s: float = num(ge=0)  # |I contribution| at most [rad/s]


@dataclass(frozen=True)
class Telemetry:
    """Recording of every run (rover_hil/telemetry, docs/telemetry.md)."""

    queue_size: int = num(ge=100)
    flush_interval_s: float = num(gt=0, le=1.0)
    camera_every_n: int = num(ge=1)
    jpeg_quality: int = num(ge=1, le=100)
    fsync: bool = True
    # The live stream (--live, rover_hil/telemetry/live.py); defaults so that a run
    # directory's config.yaml from before them still loads (replay).
    live_queue_size: int = num(4000, ge=100)
    live_client_backlog: int = num(1024, ge=16)


@dataclass(frozen=True)
class RunWarnings:
    """When `drive` warns on the console (docs/safety.md, "Warnings"); defaults so that a
    run directory's config.yaml from before this section still loads (replay)."""

    clamp_share: float = num(0.1, ge=0, le=1)  # a limit clamping more steps than this share
    far_from_path_m: float = num(0.03, gt=0)  # a run ending further than this from the path
    overrun_share: float = num(0.01, ge=0, le=1)  # real time: share of missed deadlines
    speed_max_m_s: float = num(0.1, gt=0)  # --speed beyond what the models were made for


@dataclass(frozen=True)
class ControlConfig:
    gains: Gains
    reference: Reference
    baseline: Baseline
    loops: Loops
    model: Model
    estimator: EstimatorConfig
    feedforward: FeedForwardTuning
    merged: MergedTuning
    safety: Safety
    telemetry: Telemetry
    warnings: RunWarnings = field(default_factory=RunWarnings)


# --------------------------------------------------------------------------- sensors
@dataclass(frozen=True)
class SerialPort:
    port: str
    baud: int = num(gt=0)
    rate_hz: float = num(gt=0)


@dataclass(frozen=True)
class Camera:
    device: str
    width_px: int = num(ge=16, le=4096)
    height_px: int = num(ge=16, le=4096)
    fps: float = num(gt=0)
    mm_per_px: float = num(gt=0)


@dataclass(frozen=True)
class VOConfig:
    """Visual odometry parameters (config/sensors.yaml vo:). The defaults are the shipped
    values of that file, so that estimate_motion(params=None) behaves like the config."""

    grid_cols: int = num(10, ge=2)
    grid_rows: int = num(8, ge=2)
    grid_margin_frac: float = num(0.1, ge=0, lt=0.5)
    lk_window_px: int = num(21, ge=5)
    lk_levels: int = num(3, ge=0, le=8)
    lk_max_iters: int = num(30, ge=1)
    lk_epsilon_px: float = num(0.01, gt=0)
    min_eig: float = num(0.005, ge=0)
    ransac_threshold_px: float = num(0.5, gt=0)
    min_inliers: int = num(30, ge=3)
    min_inlier_ratio: float = num(0.5, ge=0, le=1)
    confidence_inliers: int = num(60, ge=1)
    max_scale_error: float = num(0.01, gt=0)
    max_shift_px: float = num(60.0, gt=0)
    max_speed_m_s: float = num(0.5, gt=0)
    max_yaw_rate_deg_s: float = num(90.0, gt=0)
    gyro_tolerance_deg: float = num(0.3, gt=0)
    # The gyro's yaw increment always gates a result (gyro_tolerance_deg); with gyro_seed it
    # also seeds the LK search and weights the confidence by the agreement.
    gyro_seed: bool = False


@dataclass(frozen=True)
class SensorsConfig:
    gyro: SerialPort
    inclinometer: SerialPort
    camera: Camera
    vo: VOConfig


# --------------------------------------------------------------------------- bus, drives
@dataclass(frozen=True)
class BusConfig:
    name: str
    interface: Literal[
        "virtual",
        "socketcan",
        "pcan",
        "kvaser",
        "ixxat",
        "vector",
        "slcan",
        "serial",
        "inprocess",
        "localbus",
    ]
    channel: str
    bitrate: int = num(gt=0, le=1_000_000)
    # The far end is a firmware-sim process: its serial ptys and camera socket are linked here.
    sim_link_dir: str | None = None
    # Replaces drives.yaml's heartbeat_timeout_ms on this bus (see config/bus/sim.yaml).
    heartbeat_timeout_ms: int | None = num(None, gt=0, le=65535)


@dataclass(frozen=True)
class BenchConfig:
    """`rover-hil bench` test signals and pass limits (config/drives.yaml bench:, docs/bench.md)."""

    enable_max_s: float = num(gt=0)  # enable operation shows in 0x6041 within this
    disable_max_s: float = num(gt=0)  # quick stop to rest, then disable voltage, within this
    standstill_rad_s: float = num(gt=0)  # at rest below this speed (wheel or steering)
    drive_step_rad_s: float = num(gt=0)  # velocity step 0 -> this, wheel side
    drive_step_hold_s: float = num(gt=0)
    drive_ramp_rad_s2: float = num(gt=0)  # then a ramp +step -> -step at this rate
    drive_ramp_hold_s: float = num(gt=0)  # hold at -step after the ramp
    steady_window_s: float = num(gt=0)  # steady-state error: mean over the end of a hold
    rise_time_max_s: float = num(gt=0)  # velocity step, 10 % -> 90 %
    steady_state_error_max_rad_s: float = num(gt=0)
    ramp_error_max_rad_s: float = num(gt=0)  # |target - actual| in the ramp's second half
    steer_step_deg: float = num(gt=0)  # position steps 0 -> +step -> -step -> 0
    steer_step_hold_s: float = num(gt=0)
    settle_band_deg: float = num(gt=0)
    settle_time_max_s: float = num(gt=0)
    overshoot_max_pct: float = num(ge=0)  # of the step size
    heartbeat_test_rate_rad_s: float = num(gt=0)  # drive motors run at this when it stops
    heartbeat_stop_margin_s: float = num(ge=0)  # beyond heartbeat timeout + quick-stop ramp


@dataclass(frozen=True)
class DrivesConfig:
    drive_node_ids: tuple[int, int, int, int]
    steer_node_ids: tuple[int, int, int, int]
    encoder_counts_per_rev: int = num(gt=0)
    drive_gear_ratio: float = num(gt=0)
    steer_gear_ratio: float = num(gt=0)
    heartbeat_producer_ms: int = num(gt=0, le=65535)
    master_heartbeat_ms: int = num(gt=0, le=65535)
    heartbeat_timeout_ms: int = num(gt=0, le=65535)
    boot_timeout_s: float = num(gt=0)
    sdo_timeout_s: float = num(gt=0)
    master_node_id: int = num(ge=1, le=127)
    abort_connection_option: int = num(ge=0, le=3)  # 0x6007
    quick_stop_option_code: Literal[2, 6]  # 0x605A (docs/protocol.md)
    drive_mode: Literal[3, 9]  # 0x6060: profile velocity or cyclic synchronous velocity
    steer_mode: Literal[8]  # 0x6060: cyclic synchronous position
    drive_profile_accel_rad_s2: float = num(gt=0)
    quick_stop_decel_rad_s2: float = num(gt=0)
    state_timeout_s: float = num(gt=0)
    bench: BenchConfig | None = None  # rover-hil bench; required by that command only


# --------------------------------------------------------------------------- the controller's view
@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller may know: the rover (geometry, wheel, limits), the soil model
    it believes, its gains, reference and tuning. Built by Config.controller(); the
    simulator's sections (sim, sim_soil, the simulated slope) are not reachable from it."""

    rover: RoverConfig
    soil: SoilConfig  # the soil the controller believes (control.model.soil or --soil)
    gains: Gains
    reference: Reference
    baseline: Baseline
    feedforward: FeedForwardTuning
    merged: MergedTuning
