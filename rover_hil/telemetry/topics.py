"""Every telemetry topic and its payload, in one place: the writer (the bridge and the
session, through RunRecorder) builds these dataclasses, and every reader (report, replay,
tools, tests) names fields through them, so a field cannot be written under one name and
read under another.

The definitions say *what* a topic carries (field names, types, units); they say nothing
about the encoding. rover_hil.telemetry.encoding turns them into bytes (the Foxglove types
through the Foxglove SDK's own messages, protobuf; ours as JSON with a JSON schema generated
from the dataclass); a reader gets the decoded messages back as dicts of these fields and
`TopicData.array(key)` checks `key` against the topic's payload here
(rover_hil.telemetry.reader).

The Foxglove types (PoseInFrame, FrameTransform, SceneUpdate, CompressedImage, Log) are
written out with Foxglove's own field names, so that Foxglove and PlotJuggler show them in
their panels; tests/test_topics.py holds them equal, field by field, to the schemas the
foxglove-sdk package ships (a Foxglove timestamp is {sec, nsec} here, as in Foxglove's JSON
and the SDK's Python types).

The payloads are declarations, one frozen dataclass per message: their field lines look
alike by design (the `duplicates` report lists them as same-shape pairs, as it does
rover_hil/sections.py's config sections).

Units: SI and radians unless a field name says otherwise. Wheel lists are 4 long in the
order 1 front-left, 2 rear-left, 3 rear-right, 4 front-right; NaN is written as null.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np

WHEELS = "; wheels 1 FL, 2 RL, 3 RR, 4 FR"


def floats(a: Any) -> list[float]:
    """An array (or any sequence of numbers) as a payload's list of Python floats."""
    # tolist(): the same Python floats as float() of each element, at a quarter of the cost
    # (about a dozen of these per 50 Hz cycle).
    return np.asarray(a, dtype=float).ravel().tolist()


def doc(text: str, *, wheels: bool = False, default: Any = dataclasses.MISSING) -> Any:
    """A payload field with its description (unit included); `wheels`: a list of 4."""
    meta = {"doc": text + (WHEELS if wheels else ""), "wheels": wheels}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- Foxglove types
@dataclass(frozen=True, slots=True)
class Time:
    sec: int = doc("whole seconds since the epoch (log time rule: docs/telemetry.md)")
    nsec: int = doc("nanoseconds, 0..999999999")


@dataclass(frozen=True, slots=True)
class Duration:
    sec: int = doc("whole seconds")
    nsec: int = doc("nanoseconds, 0..999999999")


@dataclass(frozen=True, slots=True)
class Vector3:
    x: float = doc("x [m]")
    y: float = doc("y [m]")
    z: float = doc("z [m]")


Point3 = Vector3  # Foxglove names the position kind Point3; same fields


@dataclass(frozen=True, slots=True)
class Quaternion:
    x: float = doc("x")
    y: float = doc("y")
    z: float = doc("z")
    w: float = doc("w")


@dataclass(frozen=True, slots=True)
class Pose:
    position: Vector3 = doc("position [m]")
    orientation: Quaternion = doc("orientation")


@dataclass(frozen=True, slots=True)
class Color:
    r: float = doc("red 0..1")
    g: float = doc("green 0..1")
    b: float = doc("blue 0..1")
    a: float = doc("alpha 0..1")


@dataclass(frozen=True, slots=True)
class PoseInFrame:
    timestamp: Time = doc("time of the pose")
    frame_id: str = doc("frame of reference: slope (x level direction, y up the slope)")
    pose: Pose = doc("planar pose: position [m], yaw as a rotation about z")


@dataclass(frozen=True, slots=True)
class FrameTransform:
    timestamp: Time = doc("time of the transform")
    parent_frame_id: str = doc("parent frame: slope")
    child_frame_id: str = doc("child frame: base_link")
    translation: Vector3 = doc("child origin in the parent frame [m]")
    rotation: Quaternion = doc("child orientation in the parent frame")


@dataclass(frozen=True, slots=True)
class LinePrimitive:
    type: int = doc("0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST")
    pose: Pose = doc("origin of the line in the entity's frame")
    thickness: float = doc("line thickness [m]")
    scale_invariant: bool = doc("thickness in pixels instead of metres")
    points: list[Vector3] = doc("points along the line [m]")
    color: Color = doc("colour of the whole line")
    colors: list[Color] = doc("per-point colours (unused: empty)")
    indices: list[int] = doc("indices into points (unused: empty)")


@dataclass(frozen=True, slots=True)
class KeyValuePair:
    key: str = doc("key")
    value: str = doc("value")


@dataclass(frozen=True, slots=True)
class SceneEntity:
    """Only lines are drawn; the other primitive lists are always empty."""

    timestamp: Time = doc("time of the entity")
    frame_id: str = doc("frame of reference")
    id: str = doc("entity id")
    lifetime: Duration = doc("zero: shown until replaced")
    frame_locked: bool = doc("moves with its frame")
    metadata: list[KeyValuePair] = doc("free key-value pairs")
    arrows: list[dict] = doc("unused", default=())
    cubes: list[dict] = doc("unused", default=())
    spheres: list[dict] = doc("unused", default=())
    cylinders: list[dict] = doc("unused", default=())
    lines: list[LinePrimitive] = doc("the path as one line strip", default=())
    triangles: list[dict] = doc("unused", default=())
    texts: list[dict] = doc("unused", default=())
    models: list[dict] = doc("unused", default=())


@dataclass(frozen=True, slots=True)
class SceneEntityDeletion:
    timestamp: Time = doc("time of the deletion")
    type: int = doc("0 MATCHING_ID, 1 ALL")
    id: str = doc("entity id")


@dataclass(frozen=True, slots=True)
class SceneUpdate:
    deletions: list[SceneEntityDeletion] = doc("entities to delete (unused: empty)")
    entities: list[SceneEntity] = doc("entities to add or replace")


@dataclass(frozen=True, slots=True)
class CompressedImage:
    timestamp: Time = doc("time of the frame")
    frame_id: str = doc("frame of reference: camera")
    data: bytes = doc("JPEG bytes (base64 text in the JSON-encoded runs before issue 20)")
    format: str = doc("jpeg")


@dataclass(frozen=True, slots=True)
class Log:
    """A line for Foxglove's Log panel."""

    timestamp: Time = doc("time of the line")
    level: int = doc("1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL")
    message: str = doc("the line")
    name: str = doc("who says it: the event kind (supervisor/events) or fault")
    file: str = doc("unused: empty", default="")
    line: int = doc("unused: 0", default=0)


# --------------------------------------------------------------------------- our payloads
@dataclass(frozen=True, slots=True)
class Attitude:
    roll_deg: float = doc("roll from the inclinometers [deg]")
    pitch_deg: float = doc("pitch from the inclinometers [deg]")
    yaw_deg: float = doc("yaw in the slope frame [deg]")
    slope_deg: float = doc("slope angle the estimator derives from roll and pitch [deg]")


@dataclass(frozen=True, slots=True)
class WheelTargets:
    steering_rad: list[float] = doc("steering angle target [rad]", wheels=True)
    wheel_rate_rad_s: list[float] = doc("wheel angular rate target [rad/s]", wheels=True)


@dataclass(frozen=True, slots=True)
class WheelFeedback:
    steering_rad: list[float] = doc("measured steering angle [rad]", wheels=True)
    wheel_rate_rad_s: list[float] = doc("measured wheel angular rate [rad/s]", wheels=True)
    torque_nm: list[float] = doc("wheel torque [N m]", wheels=True)
    statusword: dict[str, int] = doc("CiA 402 statusword by node id")
    fresh: dict[str, bool] | None = doc(
        "by node id: answered this cycle's SYNC (false: its values are the last it sent)",
        default=None,
    )


@dataclass(frozen=True, slots=True)
class Slips:
    slip_ratio: list[float] = doc("estimated longitudinal slip ratio s_i [-] (eq 12)", wheels=True)
    slip_angle_rad: list[float] = doc("estimated slip angle beta_i [rad] (eq 13)", wheels=True)
    beta0_rad: float = doc("estimated vehicle slip angle beta0 [rad] (eq 14)")


@dataclass(frozen=True, slots=True)
class PathErrors:
    lateral_error_m: float = doc("estimate's signed distance to the path [m], + left")
    heading_error_rad: float = doc("estimate's heading minus the path tangent [rad]")
    s_m: float = doc("arc length along the path at the closest point [m]")


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """The simulator's truth beside the estimate (built-in simulator only)."""

    slip_ratio: list[float] = doc("true slip ratio s_i [-]", wheels=True)
    slip_angle_rad: list[float] = doc("true slip angle beta_i [rad]", wheels=True)
    lateral_error_m: float = doc("true signed distance to the path [m], + left")
    heading_error_rad: float = doc("true heading minus the path tangent [rad]")


@dataclass(frozen=True, slots=True)
class Clamp:
    wheel: int = doc("wheel 1..4")
    name: str = doc("wheel name")
    limit: str = doc("the limit (config/rover.yaml limits): steering_max_deg, ...")
    requested: float = doc("value before the clamp (deg, deg or rad/s as the limit)")
    applied: float = doc("value sent")


@dataclass(frozen=True, slots=True)
class ControllerStep:
    mode: str = doc("none, feedforward, feedback, merged")
    estimate_t_s: float = doc("estimator time of the estimate the command came from [s]")
    clamps: list[Clamp] = doc("every limit that clamped this step's command")
    internals: dict[str, Any] = doc("the controller's diagnostics (free-form, see control.md)")


@dataclass(frozen=True, slots=True)
class LoopTiming:
    loop: str = doc("sensor or control")
    lateness_ms: float = doc("wake-up minus the absolute deadline [ms] (0 on simulated time)")
    exec_ms: float = doc("time spent in the iteration, wall clock [ms]")
    overruns: int = doc("deadlines skipped so far in this loop")


@dataclass(frozen=True, slots=True)
class LoopSummary:
    loop: str = doc("sensor or control")
    period_ms: float = doc("loop period [ms]")
    cycles: int = doc("iterations run")
    lateness_ms: dict[str, float | None] = doc("p50, p99, max [ms]")
    exec_ms: dict[str, float | None] = doc("p50, p99, max [ms]")
    overruns: int = doc("deadlines skipped")


@dataclass(frozen=True, slots=True)
class SupervisorEvent:
    kind: str = doc("what happened (docs/safety.md): heartbeat_lost, vo_stale, state, ...")
    node_id: int | None = doc("CANopen node, if any")
    detail: str = doc("one line for the user")
    phase: str = doc("startup (bring-up, expected) or run", default="run")


@dataclass(frozen=True, slots=True)
class FaultInjected:
    kind: str = doc("fault kind (rover_hil/faults.py)")
    target: int | float | str | None = doc("node, wheel, percent or line, if any")
    start_s: float = doc("run time the fault starts [s]")
    duration_s: float | None = doc("how long it lasts [s]; null: to the end")
    text: str = doc("the --inject spec as given")


@dataclass(frozen=True, slots=True)
class GyroSample:
    yaw_rate_rad_s: float = doc("yaw rate the sensor cycle used [rad/s]")


@dataclass(frozen=True, slots=True)
class InclinometerSample:
    roll_rad: float = doc("roll [rad]")
    pitch_rad: float = doc("pitch [rad]")


@dataclass(frozen=True, slots=True)
class VOResult:
    frame_time_s: float = doc("camera time of the newer frame [s]")
    dx_m: float = doc("body-frame motion x between the two frames [m]")
    dy_m: float = doc("body-frame motion y [m]")
    dyaw_rad: float = doc("rotation [rad]")
    confidence: float = doc("0..1")
    ok: bool = doc("accepted")
    reason: str = doc("why rejected ('' when accepted)")


@dataclass(frozen=True, slots=True)
class VOIncrementIn:
    dx_m: float = doc("composed VO increment x [m]")
    dy_m: float = doc("composed VO increment y [m]")
    dyaw_rad: float = doc("composed rotation [rad]")
    confidence: float = doc("lowest confidence of the composed increments")
    ok: bool = doc("accepted")
    span_s: float | None = doc("camera time the increment spans [s]")


@dataclass(frozen=True, slots=True)
class EstimatorInput:
    """The estimator's exact SensorFrame of one sensor cycle: what `replay` runs again."""

    dt_s: float = doc("time since the previous cycle [s] (skipped cycles included)")
    steering_rad: list[float] = doc("measured steering [rad]", wheels=True)
    wheel_rate_rad_s: list[float] = doc("measured wheel rate [rad/s]", wheels=True)
    gyro_yaw_rate_rad_s: float | None = doc("gyro sample, null if none new")
    roll_rad: float | None = doc("inclinometer roll, null if none new")
    pitch_rad: float | None = doc("inclinometer pitch, null if none new")
    vo: VOIncrementIn | None = doc("composed VO increment of the cycle, null if none")
    feedback_fresh: list[bool] | None = doc(
        "per wheel: both its drives answered this cycle's SYNC; null: every wheel's did",
        default=None,
    )


@dataclass(frozen=True, slots=True)
class ClockTick:
    wall_time_ns: int = doc(
        "wall clock (epoch ns) when the sensor cycle started: maps run time to can.log time"
    )


# --------------------------------------------------------------------------- topics
P = TypeVar("P")


@dataclass(frozen=True)
class Topic(Generic[P]):
    name: str
    payload: type[P]
    schema: str  # the schema name (title) in the file: Foxglove dispatches on it
    doc: str
    sim_only: bool = False


def _t(name: str, payload: type, schema: str, text: str, *, sim_only: bool = False) -> Topic:
    return Topic(name, payload, schema, text, sim_only)


POSE = _t("/rover/pose", PoseInFrame, "foxglove.PoseInFrame", "the estimate's planar pose")
GROUND_TRUTH_POSE = _t(
    "/rover/ground_truth",
    PoseInFrame,
    "foxglove.PoseInFrame",
    "the simulator's true pose",
    sim_only=True,
)
MOCAP_POSE = _t(
    "/rover/mocap",
    PoseInFrame,
    "foxglove.PoseInFrame",
    "the true pose as the simulator's motion-capture model measured it, one per sample",
    sim_only=True,
)
TF = _t("/tf", FrameTransform, "foxglove.FrameTransform", "slope -> base_link, the estimate")
PATH = _t("/path", SceneUpdate, "foxglove.SceneUpdate", "the reference path as a line strip")
CAMERA = _t(
    "/camera/image",
    CompressedImage,
    "foxglove.CompressedImage",
    "1 in camera_every_n frames, JPEG",
)
ATTITUDE = _t("/rover/attitude", Attitude, "rover_hil.Attitude", "roll, pitch, yaw, slope")
WHEEL_TARGETS = _t(
    "/wheels/targets", WheelTargets, "rover_hil.WheelTargets", "commands sent to the drives"
)
WHEEL_FEEDBACK = _t(
    "/wheels/feedback", WheelFeedback, "rover_hil.WheelFeedback", "the drives' TPDOs"
)
SLIPS = _t("/slips", Slips, "rover_hil.Slips", "slips estimated from encoders and motion")
PATH_ERRORS = _t("/path/errors", PathErrors, "rover_hil.PathErrors", "the estimate's errors")
GROUND_TRUTH = _t(
    "/truth/slips",
    GroundTruth,
    "rover_hil.GroundTruth",
    "the simulator's true slips and path errors",
    sim_only=True,
)
CONTROLLER = _t(
    "/controller", ControllerStep, "rover_hil.ControllerStep", "one control step's internals"
)
LOOP_TIMING = _t(
    "/loops/timing",
    LoopTiming,
    "rover_hil.LoopTiming",
    "one message per cycle, written after the run",
)
LOOP_SUMMARY = _t(
    "/loops/summary", LoopSummary, "rover_hil.LoopSummary", "per loop, at the end of the run"
)
EVENTS = _t(
    "/supervisor/events",
    SupervisorEvent,
    "rover_hil.SupervisorEvent",
    "drive events and the supervisor's decisions",
)
FAULTS = _t("/faults", FaultInjected, "rover_hil.FaultInjected", "faults injected (at t = 0)")
GYRO = _t("/sensors/gyro", GyroSample, "rover_hil.GyroSample", "the gyro sample a cycle used")
INCLINOMETER = _t(
    "/sensors/inclinometer",
    InclinometerSample,
    "rover_hil.InclinometerSample",
    "the inclinometer sample a cycle used",
)
VO = _t("/vo", VOResult, "rover_hil.VOResult", "one visual odometry result per camera frame")
ESTIMATOR_INPUT = _t(
    "/estimator/input",
    EstimatorInput,
    "rover_hil.EstimatorInput",
    "the estimator's exact input of each sensor cycle",
)
CLOCK = _t(
    "/clock",
    ClockTick,
    "rover_hil.ClockTick",
    "wall clock at the start of every sensor cycle",
)
LOG = _t(
    "/log",
    Log,
    "foxglove.Log",
    "one line per /supervisor/events and /faults message, for Foxglove's Log panel",
)

TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        POSE,
        GROUND_TRUTH_POSE,
        MOCAP_POSE,
        TF,
        PATH,
        CAMERA,
        ATTITUDE,
        WHEEL_TARGETS,
        WHEEL_FEEDBACK,
        SLIPS,
        PATH_ERRORS,
        GROUND_TRUTH,
        CONTROLLER,
        LOOP_TIMING,
        LOOP_SUMMARY,
        EVENTS,
        FAULTS,
        GYRO,
        INCLINOMETER,
        VO,
        ESTIMATOR_INPUT,
        CLOCK,
        LOG,
    )
}


def topic(name_or_topic: str | Topic) -> Topic | None:
    """The declared Topic of a name (None for a topic nobody declared)."""
    if isinstance(name_or_topic, Topic):
        return name_or_topic
    return TOPICS.get(name_or_topic)


# --------------------------------------------------------------------------- field checks
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _unwrap(tp: Any) -> Any:
    """The dataclass inside X | None or list[X], else tp."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return _unwrap(inner[0]) if len(inner) == 1 else tp
    if origin in (list, tuple):
        args = typing.get_args(tp)
        return _unwrap(args[0]) if args else tp
    return tp


def field_type(payload: type, key: str) -> Any:
    """The type of dotted field `key` of `payload`; KeyError naming the first unknown part.
    Below a free-form dict field any key is accepted."""
    tp: Any = payload
    for i, part in enumerate(key.split(".")):
        inner = _unwrap(tp)
        if not dataclasses.is_dataclass(inner):
            if inner is dict or typing.get_origin(inner) is dict or inner is Any:
                return Any
            raise KeyError(f"{'.'.join(key.split('.')[:i])} has no fields")
        hints = _hints(inner)
        if part not in hints:
            raise KeyError(
                f"{part!r} is not a field of {inner.__name__} "
                f"(fields: {', '.join(hints)}; rover_hil/telemetry/topics.py)"
            )
        tp = hints[part]
    return tp


def check_keys(payload: type, keys: set[str]) -> str:
    """'' if a dict with these top-level keys is a valid `payload`, else why not."""
    fields = {f.name: f for f in dataclasses.fields(payload)}
    unknown = sorted(keys - set(fields))
    if unknown:
        return f"unknown field(s) {', '.join(unknown)} for {payload.__name__}"
    missing = [
        n
        for n, f in fields.items()
        if n not in keys
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        return f"missing field(s) {', '.join(missing)} of {payload.__name__}"
    return ""


# --------------------------------------------------------------------------- builders
def stamp(t_ns: int) -> Time:
    """A Foxglove time of an epoch time in ns."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec, nsec)


def yaw_quaternion(yaw: float) -> Quaternion:
    import math

    return Quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


IDENTITY = Pose(Vector3(0.0, 0.0, 0.0), Quaternion(0.0, 0.0, 0.0, 1.0))


def planar_pose(t_ns: int, x: float, y: float, yaw: float, frame_id: str = "slope") -> PoseInFrame:
    return PoseInFrame(
        stamp(t_ns), frame_id, Pose(Vector3(float(x), float(y), 0.0), yaw_quaternion(float(yaw)))
    )


def path_line(
    t_ns: int,
    points: Any,
    frame_id: str = "slope",
    entity_id: str = "path",
    color: tuple[float, float, float, float] = (0.1, 0.4, 1.0, 1.0),
    thickness_m: float = 0.01,
) -> SceneUpdate:
    line = LinePrimitive(
        type=0,
        pose=IDENTITY,
        thickness=thickness_m,
        scale_invariant=False,
        points=[Vector3(float(px), float(py), 0.0) for px, py in points],
        color=Color(*color),
        colors=[],
        indices=[],
    )
    entity = SceneEntity(
        timestamp=stamp(t_ns),
        frame_id=frame_id,
        id=entity_id,
        lifetime=Duration(0, 0),
        frame_locked=False,
        metadata=[],
        arrows=[],
        cubes=[],
        spheres=[],
        cylinders=[],
        lines=[line],
        triangles=[],
        texts=[],
        models=[],
    )
    return SceneUpdate(deletions=[], entities=[entity])


def path_points(msg: dict[str, Any]) -> list[tuple[float, float]] | None:
    """The (x, y) points of a decoded /path message, None if it holds no line."""
    for ent in msg.get("entities") or []:
        for line in ent.get("lines") or []:
            pts = line.get("points") or []
            if pts:
                return [(float(p["x"]), float(p["y"])) for p in pts]
    return None


LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
_CLEAN_ENDS = ("path_end", "duration")  # exit reasons of a run that ended as asked


def log_line(t_ns: int, name: str | Topic, payload: Any) -> Log | None:
    """The /log line of a /supervisor/events or /faults payload (dataclass or dict), None for
    any other topic: what Foxglove's Log panel shows of the run."""
    declared = topic(name)
    if declared is None or declared not in (EVENTS, FAULTS):
        return None

    def get(key: str, default: Any = None) -> Any:
        if isinstance(payload, dict):
            return payload.get(key, default)
        return getattr(payload, key, default)

    if declared is FAULTS:
        return Log(stamp(t_ns), LOG_LEVELS["warning"], f"fault injected: {get('text')}", "fault")
    kind, node, detail = str(get("kind", "")), get("node_id"), str(get("detail", ""))
    if kind == "exit":
        level = "info" if detail.split(":")[0] in _CLEAN_ENDS else "error"
    else:
        level = "info" if get("phase", "run") == "startup" else "warning"
    where = f"node {node}: " if node is not None else ""
    return Log(stamp(t_ns), LOG_LEVELS[level], f"{kind}: {where}{detail}", kind)
