"""How the telemetry payloads of rover_hil.telemetry.topics become bytes on a channel, and
how a reader turns the bytes back into dicts of the same fields.

Two encodings, chosen per topic by its schema name:

- Foxglove-native (`foxglove.*`: the poses, the transform, the path, the camera, the log):
  the Foxglove SDK's own message types (`foxglove.messages` of foxglove-sdk), encoded by the
  SDK's Rust core as protobuf, with the schema (a protobuf FileDescriptorSet) the SDK ships.
  No Foxglove schema is written out here: the SDK owns them.
- ours (`rover_hil.*`): JSON (orjson), with a JSON schema generated from the payload
  dataclass, every field's unit in its description; a topic nobody declared gets a schema
  inferred from its first payload.

Reading back (`Decoder`): JSON channels with orjson, protobuf channels with the `protobuf`
package from the descriptors stored in the file itself, both into dicts with the payload's
field names: a protobuf Timestamp or Duration becomes {sec, nsec} (Foxglove's JSON layout and
the SDK's Python one), every field is present (protobuf leaves out zeros: they come back as
zeros). The JSON-encoded Foxglove channels of the runs recorded before issue 20 decode to
the same dicts (their base64 image data into bytes).

Floats: the SDK's schemas hold every coordinate as a protobuf double, so a float comes back
as the same float, with one exception: protobuf does not write a zero, and -0.0 comes back
as +0.0 (tests/test_encoding.py).
"""

from __future__ import annotations

import base64
import dataclasses
import functools
import json
import math
import types
import typing
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import foxglove.messages as fm
import numpy as np
import orjson

from rover_hil.telemetry import topics

JSON, PROTOBUF = "json", "protobuf"


class ChannelSpec(NamedTuple):
    """What a channel is registered with."""

    message_encoding: str  # json or protobuf
    schema_name: str
    schema_encoding: str  # jsonschema or protobuf
    schema_data: bytes


# --------------------------------------------------------------------------- JSON (ours)
def _json_default(obj: Any) -> Any:
    # orjson's hook for what it cannot write itself, called only for those values: not a
    # second sanitizer (rover_hil/jsonable.py walks every value, too slow for a dozen
    # messages per 50 Hz cycle; orjson already writes NaN and inf as null).
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "__fspath__"):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# orjson: far cheaper than json.dumps on our payloads (docs/PERFORMANCE.md, change 6), and a
# drive logs a dozen per 50 Hz cycle. NaN and inf already come out as null; int keys become
# strings as with json.
_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def encode_json(payload: Any) -> bytes:
    """A payload as compact JSON (numpy arrays and scalars allowed; NaN becomes null)."""
    return orjson.dumps(payload, default=_json_default, option=_ORJSON_OPTS)


def _json_type(tp: Any, wheels: bool = False) -> dict[str, Any]:
    """The JSON schema of a payload field's Python type (floats may be null: NaN)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        parts = [_json_type(a) for a in args if a is not type(None)]
        names: list[str] = []
        for p in parts:
            t = p.get("type")
            names += t if isinstance(t, list) else [t] if t else []
        if len(parts) == 1 and "type" not in parts[0]:
            return parts[0]
        if len(parts) == 1 and parts[0].get("type") == "object":
            return {**parts[0], "type": ["object", "null"]}
        return {"type": sorted(set(names) | {"null"})}
    if origin in (list, tuple) or tp in (list, tuple):
        out: dict[str, Any] = {"type": "array", "items": _json_type(args[0]) if args else {}}
        if wheels:
            out.update(minItems=4, maxItems=4)
        return out
    if origin is dict or tp is dict:
        return {"type": "object"}
    if dataclasses.is_dataclass(tp):
        return payload_schema(tp)
    return {
        float: {"type": ["number", "null"]},
        int: {"type": "integer"},
        str: {"type": "string"},
        bool: {"type": "boolean"},
    }.get(tp, {})


def payload_schema(payload: type, title: str | None = None, description: str = "") -> dict:
    """The JSON schema of a payload dataclass of rover_hil.telemetry.topics: every field
    with its type and its description (unit included)."""
    hints = typing.get_type_hints(payload)
    props = {}
    required = []
    for f in dataclasses.fields(payload):
        props[f.name] = {
            **_json_type(hints[f.name], f.metadata.get("wheels", False)),
            "description": f.metadata.get("doc", ""),
        }
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    own_doc = (payload.__doc__ or "").strip()
    if own_doc.startswith(f"{payload.__name__}("):  # dataclass's generated signature
        own_doc = ""
    return {
        "title": title or f"rover_hil.{payload.__name__}",
        "description": description or own_doc,
        "type": "object",
        "properties": props,
        "required": required,
    }


def _infer(value: Any) -> dict[str, Any]:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float):
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if value is None:
        return {}  # any type: a null now says nothing about later values
    if isinstance(value, list):
        return {"type": "array", "items": _infer(value[0]) if value else {}}
    if isinstance(value, dict):
        return {"type": "object", "properties": {str(k): _infer(v) for k, v in value.items()}}
    return {}


def generated_schema(topic: str, payload: Any) -> dict[str, Any]:
    """A schema inferred from a topic's first (decoded JSON) payload, for topics nobody
    declared."""
    out = _infer(payload) if isinstance(payload, dict) else {"type": "object"}
    out["type"] = "object"
    out["title"] = "rover_hil.Generic" + topic.replace("/", "_")
    out["description"] = f"generated from the first message on {topic}"
    return out


def _dumps(schema: dict[str, Any]) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()


# Our declared schemas, by name (rover_hil.*).
OWN: dict[str, dict[str, Any]] = {
    t.schema: payload_schema(t.payload, t.schema, t.doc)
    for t in topics.TOPICS.values()
    if not t.schema.startswith("foxglove.")
}


# --------------------------------------------------------------------------- Foxglove (SDK)
@functools.cache
def native_class(schema_name: str | None) -> Any:
    """The SDK message class of a Foxglove schema name (foxglove.PoseInFrame -> its class),
    None for any other name."""
    if not schema_name or not schema_name.startswith("foxglove."):
        return None
    cls = getattr(fm, schema_name.split(".", 1)[1], None)
    return cls if hasattr(cls, "get_schema") else None


def channel_spec(topic: str, schema_name: str | None, first: bytes | None = None) -> ChannelSpec:
    """How `topic` is registered: the SDK's protobuf schema for a Foxglove type, ours for a
    declared topic, else one inferred from its first JSON payload `first`."""
    cls = native_class(schema_name)
    if cls is not None:
        sc = cls.get_schema()
        return ChannelSpec(PROTOBUF, sc.name, sc.encoding, bytes(sc.data))
    if schema_name in OWN:
        return ChannelSpec(JSON, schema_name, "jsonschema", _dumps(OWN[schema_name]))
    try:
        value = orjson.loads(first) if first is not None else {}
    except orjson.JSONDecodeError:
        value = {}
    schema = generated_schema(topic, value)
    if schema_name:
        schema["title"] = schema_name
    return ChannelSpec(JSON, schema["title"], "jsonschema", _dumps(schema))


def _ts(t_ns: int) -> Any:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return fm.Timestamp(sec=sec, nsec=nsec)


def _yaw(yaw: float) -> Any:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


# The hot paths (the bridge logs a pose, the truth and the transform every cycle) build the
# SDK's messages directly, without the payload dataclass in between (about a third of the cost:
# docs/PERFORMANCE.md, change 11; tools/bench_telemetry.py).
def pose(t_ns: int, x: float, y: float, yaw: float, frame_id: str = "slope") -> bytes:
    """foxglove.PoseInFrame of a planar pose [m, m, rad] (the same as topics.planar_pose)."""
    return fm.PoseInFrame(
        timestamp=_ts(t_ns),
        frame_id=frame_id,
        pose=fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=0.0), orientation=_yaw(yaw)),
    ).encode()


def transform(
    t_ns: int, x: float, y: float, yaw: float, parent: str = "slope", child: str = "base_link"
) -> bytes:
    """foxglove.FrameTransform: the child frame in the parent frame [m, m, rad]."""
    return fm.FrameTransform(
        timestamp=_ts(t_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=fm.Vector3(x=float(x), y=float(y), z=0.0),
        rotation=_yaw(float(yaw)),
    ).encode()


def image(t_ns: int, data: bytes, frame_id: str = "camera", fmt: str = "jpeg") -> bytes:
    """foxglove.CompressedImage of encoded image bytes."""
    return fm.CompressedImage(
        timestamp=_ts(t_ns), frame_id=frame_id, data=bytes(data), format=fmt
    ).encode()


@functools.cache
def _sdk_enum(desc: Any) -> dict[int, Any]:
    """The members, by value, of the SDK enum of a protobuf enum (foxglove.LinePrimitive.Type
    -> LinePrimitiveLineType: the one SDK class named after the enclosing message that is
    not a message itself)."""
    owner = desc.containing_type.name if desc.containing_type is not None else desc.name
    found = [
        getattr(fm, n)
        for n in dir(fm)
        if n.startswith(owner) and n != owner and not hasattr(getattr(fm, n), "get_schema")
    ]
    if len(found) != 1:
        raise TypeError(f"no unique SDK enum for {desc.full_name}")
    members = [getattr(found[0], n) for n in dir(found[0]) if n[0].isupper()]
    return {int(m.value): m for m in members}


def _get(obj: Any, key: str) -> Any:
    if isinstance(obj, dict):
        return obj.get(key)
    return getattr(obj, key, None)


_TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def _sdk_message(desc: Any, value: Any) -> Any:
    """An SDK message of protobuf type `desc` from a payload dataclass or dict of the same
    fields (a time as {sec, nsec}); fields left out or None take the SDK's default."""
    if desc.full_name in _TIME_TYPES:
        cls = fm.Timestamp if desc.full_name.endswith("Timestamp") else fm.Duration
        return cls(sec=int(_get(value, "sec") or 0), nsec=int(_get(value, "nsec") or 0))
    cls = getattr(fm, desc.name)
    kwargs: dict[str, Any] = {}
    for fd in desc.fields:
        v = _get(value, fd.name)
        if v is None:
            continue
        if fd.message_type is not None:
            sub = fd.message_type
            kwargs[fd.name] = (
                [_sdk_message(sub, x) for x in v] if fd.is_repeated else _sdk_message(sub, v)
            )
        elif fd.enum_type is not None:
            kwargs[fd.name] = _sdk_enum(fd.enum_type)[int(v)]
        elif fd.type == fd.TYPE_BYTES:
            kwargs[fd.name] = bytes(v)
        else:
            kwargs[fd.name] = list(v) if fd.is_repeated else v
    return cls(**kwargs)


@functools.cache
def _descriptor(schema_name: str) -> Any:
    cls = native_class(schema_name)
    if cls is None:
        raise KeyError(schema_name)
    sc = cls.get_schema()
    return message_descriptor(sc.name, bytes(sc.data))


def prepare_native(schema_names: Iterable[str | None]) -> None:
    """Build the protobuf descriptors of the Foxglove schemas among `schema_names` now. The
    first one imports protobuf and fills its pool (docs/PERFORMANCE.md, "Start-up and
    shut-down waits"): a recorder does it when it opens, not at the loops' first message."""
    for name in schema_names:
        if native_class(name) is not None:
            _descriptor(name)


def native(schema_name: str, payload: Any) -> bytes:
    """A Foxglove-native payload (the topics.py dataclass, or a dict of its fields) encoded
    by the SDK; TypeError or ValueError if it does not fit the SDK's type."""
    try:
        return _sdk_message(_descriptor(schema_name), payload).encode()
    except (OverflowError, KeyError) as e:
        raise ValueError(f"{schema_name}: {e}") from None


def path_scene(
    t_ns: int,
    points: Sequence[tuple[float, float]],
    frame_id: str = "slope",
    entity_id: str = "path",
    color: tuple[float, float, float, float] = (0.1, 0.4, 1.0, 1.0),
    thickness_m: float = 0.01,
) -> bytes:
    """foxglove.SceneUpdate holding one line strip (topics.path_line)."""
    return native(
        "foxglove.SceneUpdate",
        topics.path_line(t_ns, points, frame_id, entity_id, color, thickness_m),
    )


def log_line(line: topics.Log) -> bytes:
    return native("foxglove.Log", line)


# --------------------------------------------------------------------------- decoding
def message_descriptor(schema_name: str, schema_data: bytes) -> Any:
    """The protobuf descriptor of `schema_name` from a FileDescriptorSet (a protobuf
    channel's schema), in a pool of its own."""
    from google.protobuf import descriptor_pb2, descriptor_pool

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # dependencies first, whatever order the set lists them in
        added = []
        for f in pending:
            try:
                pool.Add(f)
                added.append(f)
            except (TypeError, KeyError, ValueError):
                continue
        if not added:
            raise ValueError(f"{schema_name}: the schema's files do not resolve")
        pending = [f for f in pending if f not in added]
    return pool.FindMessageTypeByName(schema_name)


class DecodeError(ValueError):
    """A message that its channel's schema cannot decode."""


def _time_dict(m: Any) -> dict[str, int]:
    return {"sec": m.seconds, "nsec": m.nanos}


_PlanItem = tuple[str, bool, Any]  # field name, repeated, converter of a value (or None)


@functools.cache
def _plan(desc: Any) -> tuple[_PlanItem, ...]:
    out = []
    for fd in desc.fields:
        conv: Callable[[Any], Any] | None = None
        if fd.message_type is not None:
            sub = fd.message_type
            conv = _time_dict if sub.full_name in _TIME_TYPES else functools.partial(_as_dict, sub)
        out.append((fd.name, fd.is_repeated, conv))
    return tuple(out)


def _as_dict(desc: Any, msg: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, repeated, conv in _plan(desc):
        v = getattr(msg, name)
        if conv is not None:
            out[name] = [conv(x) for x in v] if repeated else conv(v)
        else:
            out[name] = list(v) if repeated else v
    return out


class Decoder:
    """Decodes the messages of one channel into dicts of the payload's fields."""

    def __init__(
        self, message_encoding: str, schema_name: str, schema_encoding: str, schema_data: bytes
    ) -> None:
        self.message_encoding = message_encoding
        self.schema_name = schema_name
        self._b64_fields: tuple[str, ...] = ()
        if message_encoding == JSON:
            if schema_name == "foxglove.CompressedImage":  # before issue 20: base64 text
                self._b64_fields = ("data",)
            self._decode = self._json
        elif message_encoding == PROTOBUF and schema_encoding == PROTOBUF:
            from google.protobuf import message_factory

            try:
                self._desc = message_descriptor(schema_name, schema_data)
            except Exception as e:  # noqa: BLE001 - any malformed schema: one reason
                raise DecodeError(f"{schema_name}: unreadable protobuf schema ({e})") from None
            self._cls = message_factory.GetMessageClass(self._desc)
            self._decode = self._protobuf
        else:
            raise DecodeError(f"message encoding {message_encoding!r} is not one rover-hil reads")

    def __call__(self, data: bytes) -> dict[str, Any]:
        return self._decode(data)

    def _json(self, data: bytes) -> dict[str, Any]:
        try:
            msg = orjson.loads(data)
        except orjson.JSONDecodeError:
            try:  # json.dumps of older runs may have written NaN, which orjson refuses
                msg = json.loads(data)
            except (UnicodeDecodeError, ValueError):
                raise DecodeError("not valid JSON") from None
        for key in self._b64_fields:
            if isinstance(msg, dict) and isinstance(msg.get(key), str):
                msg[key] = base64.b64decode(msg[key])
        return msg

    def _protobuf(self, data: bytes) -> dict[str, Any]:
        from google.protobuf.message import DecodeError as PbDecodeError

        try:
            return _as_dict(self._desc, self._cls.FromString(data))
        except PbDecodeError as e:
            raise DecodeError(f"{self.schema_name}: {e}") from None


# --------------------------------------------------------------------------- SDK channels
class JpegFrame:
    """A camera frame, JPEG-encoded once, by whichever writer thread needs it first (the
    file writer or the live server): the loops only pay for the copy of the array."""

    def __init__(self, image: np.ndarray, quality: int) -> None:
        import threading

        self.image = image
        self.quality = quality
        self._data: bytes | None = None
        self._lock = threading.Lock()

    def data(self) -> bytes:
        with self._lock:
            if self._data is None:
                import cv2

                ok, jpg = cv2.imencode(".jpg", self.image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
                if not ok:
                    raise RuntimeError("JPEG encoding failed")
                self._data = jpg.tobytes()
                self.image = None  # type: ignore[assignment]  # the JPEG is all that is kept
            return self._data


class Channels:
    """The SDK channels of one foxglove.Context (a file's or the live server's), one per
    topic, created with the topic's ChannelSpec on its first message."""

    def __init__(self, context: Any) -> None:
        self.context = context
        self._by_topic: dict[str, Any] = {}
        # topic -> its channel's SDK log(bytes, log_time, sink_id): what Channel.log calls for
        # bytes after its Python type checks (a dozen messages per 50 Hz cycle, on the
        # writer thread that shares the GIL with the cycle)
        self._log_bytes: dict[str, Callable[[bytes, int, None], None]] = {}

    def log(self, topic: str, schema_name: str | None, t_ns: int, data: bytes) -> None:
        log_bytes = self._log_bytes.get(topic)
        if log_bytes is not None and type(data) is bytes:
            log_bytes(data, t_ns, None)
            return
        ch = self._by_topic.get(topic)
        if ch is None:
            ch = self._by_topic[topic] = self._open(topic, schema_name, data)
            self._log_bytes[topic] = ch.base.log
        ch.log(data, log_time=t_ns)

    def _open(self, topic: str, schema_name: str | None, data: bytes) -> Any:
        import foxglove

        spec = channel_spec(topic, schema_name, data)
        schema = foxglove.Schema(
            name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
        )
        return foxglove.Channel(
            topic, schema=schema, message_encoding=spec.message_encoding, context=self.context
        )
