"""RunRecorder: the run directory of one run (telemetry.mcap, can.log, config.yaml,
summary.json), and the live stream when one is asked for (rover_hil.telemetry.live).

The MCAP is written by the Foxglove SDK (foxglove-sdk: `foxglove.open_mcap`, one SDK channel
per topic, rover_hil.telemetry.encoding for what goes on each). The loops never call the SDK:
they only call `log*()` and the CAN listener, each of which encodes the message (protobuf by
the SDK's Rust core, or orjson) and appends it to one bounded queue, or `log_later()`, which
queues a tap whose messages the writer builds and encodes in its place. One writer thread drains
it into the SDK and can.log every `DRAIN_INTERVAL_S` (100 ms). The queue is a plain deque, not a
queue.Queue: a cycle of the drive makes about fifty items (a dozen messages, the CAN frames),
and a Queue's lock and wake-up of the writer per item cost more CPU than encoding them
(docs/PERFORMANCE.md, "Bridge CPU and telemetry"). Consequences, by design:

- A full queue (disk too slow) drops the message and counts it in `dropped`; the caller is
  never blocked.
- A failed write (disk full, I/O error) stops the writer and sets `error`; later messages
  are counted as dropped. No exception reaches the caller: the runtime's supervisor polls
  `error` and stops the run safely. (The SDK's log() does not raise on a failed write: it
  logs a warning per message. The recorder sees the error on the file object it hands the
  SDK, `_GuardedFile`.)
- Every `flush_interval_s` the writer has the SDK close the open MCAP chunk
  (`MCAPWriter.flush()`), flushes both files (and fsyncs, unless disabled), so after
  SIGKILL or power loss everything older than about one flush interval is readable
  (rover_hil.telemetry.reader recovers footerless files).
- `close()` finalises every file (MCAP summary and footer, can.log flushed). It only sets
  an Event and joins the writer thread, never takes a lock `log()` takes, so it is safe to
  call from a SIGINT/SIGTERM handler that interrupted a `log()` call.
- With a live server, every message is also offered to its own bounded queue and thread
  (rover_hil.telemetry.live): a stalled disk does not freeze the live view, a slow viewer
  does not slow the file, neither slows the loops.

Times (docs/telemetry.md, "Clocks"): callers give run time t_s (seconds since the run's
time zero); the file gets epoch nanoseconds, log_time = start_ns + round(t_s * 1e9), where
start_ns is the wall clock at time zero, recorded in the MCAP metadata `rover_hil.clock`.
A standalone recorder starts its clock when it is created; a drive creates it with
`deferred_clock=True` and calls `start_clock()` when its loops start (so that on the wall
clock log times are wall-clock times): what is logged before is held, unencoded, until then.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, BinaryIO

import can
import foxglove
import numpy as np
import yaml
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from rover_hil.sections import Telemetry
from rover_hil.telemetry import encoding, topics
from rover_hil.telemetry.canlog import CandumpFile, CanLogListener, _fsync
from rover_hil.telemetry.topics import Topic

log = logging.getLogger(__name__)
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml when PyYAML has it

MCAP_NAME = "telemetry.mcap"
CAN_NAME = "can.log"
CONFIG_NAME = "config.yaml"
SUMMARY_NAME = "summary.json"

Opener = Callable[[Path], BinaryIO]

CLOCK_METADATA = "rover_hil.clock"  # MCAP metadata record: the run's time origin
CLOCK_END_METADATA = "rover_hil.clock_end"  # written at close: where the run ended, in both
RECORDER_METADATA = "rover_hil.recorder"  # who wrote the file, in which encodings
CLOCK_RULE = "log_time_ns = start_ns + round(run_time_s * 1e9)"
CLOCKS = ("wall", "simulated")
# How often the writer takes what has been queued: files are flushed every flush_interval_s
# (0.5 s) anyway, so this only bounds how late a message reaches the SDK's open chunk. Five
# sensor periods: each drain is a wake of the writer (30-90 us of CPU on a small VM); at one
# per period, draining five times less often cut the writer's CPU in real time by 20-35 %.
# Five cycles' items take the GIL for about 0.5 ms, well inside a 20 ms period
# (docs/PERFORMANCE.md, round 5 telemetry).
DRAIN_INTERVAL_S = 0.1

encode = encoding.encode_json  # the JSON of our own channels (kept under its old name)


def _default_opener(path: Path) -> BinaryIO:
    return open(path, "wb")  # noqa: SIM115 - closed by the writer thread


def _version(package: str) -> str:
    try:
        return version(package)
    except PackageNotFoundError:
        return "unknown"


class _GuardedFile:
    """The MCAP file as the SDK sees it. The SDK swallows a sink's write errors (log() logs a
    warning and returns), so the first OSError is kept here for the writer to act on."""

    def __init__(self, raw: BinaryIO) -> None:
        self.raw = raw
        self.error: OSError | None = None

    def write(self, b: bytes) -> int:
        if self.error is not None:
            raise self.error
        try:
            return self.raw.write(b)
        except OSError as e:
            self.error = e
            raise

    def seek(self, offset: int, whence: int = 0) -> int:
        return self.raw.seek(offset, whence)

    def flush(self) -> None:
        self.raw.flush()


def _payload_problem(declared: Topic, payload: Any) -> str:
    """'' if `payload` is what the declared topic carries, else why not."""
    if isinstance(payload, declared.payload):
        return ""
    if isinstance(payload, dict):
        return topics.check_keys(declared.payload, {str(k) for k in payload})
    if dataclasses.is_dataclass(payload):
        return f"payload {type(payload).__name__}, expected {declared.payload.__name__}"
    return f"payload {type(payload).__name__}, expected {declared.payload.__name__} or a dict"


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class RunRecorder:
    """Records one run into `run_dir` off the real-time loops (see the module docstring).
    `run_dir=None`: no files, only the live stream (`live` required: bench --live)."""

    def __init__(
        self,
        run_dir: Path | None,
        *,
        queue_size: int = 20000,
        flush_interval_s: float = 0.5,
        camera_every_n: int = 6,
        jpeg_quality: int = 80,
        chunk_size_bytes: int = 256 * 1024,
        fsync: bool = True,
        can_channel: str = "can0",
        opener: Opener | None = None,
        deferred_clock: bool = False,
        live: Any | None = None,
    ) -> None:
        if queue_size < 1 or flush_interval_s <= 0 or camera_every_n < 1:
            raise ValueError("queue_size >= 1, flush_interval_s > 0, camera_every_n >= 1")
        if run_dir is None and live is None:
            raise ValueError("a recorder without a run directory needs a live server")
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.flush_interval_s = flush_interval_s
        self.camera_every_n = camera_every_n
        self.jpeg_quality = jpeg_quality
        self.live = live  # rover_hil.telemetry.live.LiveServer: owned from here on
        self._fsync = fsync
        # Appended by any thread, taken by the writer (deque's append and popleft are atomic).
        self._q: deque[tuple[Any, ...]] = deque()
        self._queue_size = queue_size
        self._count_lock = threading.Lock()  # only log() paths take it, never close()
        self._dropped = 0
        self._rejected = 0
        self._image_calls: dict[str, int] = {}
        self._stop = threading.Event()
        self._closed = False
        self.error: str | None = None
        self.messages_written = 0
        self.frames_written = 0
        self.created_ns = time.time_ns()
        self.origin_ns: int | None = None  # wall clock [epoch ns] at run time 0
        self._last_t: tuple[Any, int | None, int] = (None, None, 0)  # _t_ns: t_s, origin, t_ns
        self.clock_kind: str | None = None
        self._held: list[tuple[Callable[..., Any], tuple[Any, ...]]] = []
        self._held_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        # log_later(): the messages of a call the writer runs, handled in its queue's place
        self._expanding: list[tuple[Any, ...]] | None = None
        self._writer_id: int | None = None
        # before the loops start: their first message would pay for the first descriptor
        encoding.prepare_native(t.schema for t in topics.TOPICS.values())
        if self.run_dir is not None:
            self._open_files(opener or _default_opener, chunk_size_bytes, can_channel)
            self._thread = threading.Thread(target=self._run, name="telemetry-writer", daemon=True)
            self._thread.start()
            self._put_meta(
                RECORDER_METADATA,
                {
                    "rover_hil": _version("rover-hil"),
                    "foxglove_sdk": _version("foxglove-sdk"),
                    "encodings": "foxglove.* protobuf (the SDK's schemas); rover_hil.* json",
                },
            )
        if not deferred_clock:
            self.start_clock(self.created_ns, "wall")

    def _open_files(self, open_: Opener, chunk_size: int, can_channel: str) -> None:
        assert self.run_dir is not None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # Opening happens here, in the caller: a run must not start without its log files.
        self._mcap_file = open_(self.run_dir / MCAP_NAME)
        self._can_raw = open_(self.run_dir / CAN_NAME)
        self._guard = _GuardedFile(self._mcap_file)
        self._context = foxglove.Context()
        options = MCAPWriteOptions(
            compression=MCAPCompression.Zstd,
            chunk_size=chunk_size,
            # zstd in the writer thread only: extra compression threads would compete with
            # the loops for the (two) cores.
            compression_threads=0,
        )
        self._mcap = foxglove.open_mcap(self._guard, context=self._context, writer_options=options)
        self._channels = encoding.Channels(self._context)
        self._candump = CandumpFile(self._can_raw, channel=can_channel)

    @classmethod
    def from_config(cls, run_dir: Path | None, tel: Telemetry, **kw: Any) -> RunRecorder:
        """A recorder with the settings of config/control.yaml `telemetry:`."""
        return cls(
            run_dir,
            queue_size=tel.queue_size,
            flush_interval_s=tel.flush_interval_s,
            camera_every_n=tel.camera_every_n,
            jpeg_quality=tel.jpeg_quality,
            fsync=tel.fsync,
            **kw,
        )

    # ------------------------------------------------------------------ public, any thread
    @property
    def dropped(self) -> int:
        """Messages and frames not recorded: queue full, or the writer had stopped on error."""
        return self._dropped

    @property
    def rejected(self) -> int:
        """Messages refused as malformed (not JSON-serialisable, bad time): a caller bug."""
        return self._rejected

    def live_stats(self) -> dict[str, Any] | None:
        """The live server's figures (summary.json telemetry.live), None without one."""
        return self.live.stats() if self.live is not None else None

    def start_clock(self, origin_ns: int, kind: str) -> None:
        """Fix run time 0 at wall-clock time `origin_ns` [epoch ns] on a `kind` clock (wall:
        run time is wall time; simulated: run time is simulated time) and write the held
        messages. Once only; later calls are ignored."""
        if kind not in CLOCKS:
            raise ValueError(f"clock kind must be one of {CLOCKS} (got {kind!r})")
        with self._held_lock:
            if self.origin_ns is not None:
                return
            self.clock_kind = kind
            self.origin_ns = int(origin_ns)
            held, self._held = self._held, []
        start = datetime.fromtimestamp(self.origin_ns / 1e9, UTC)
        self._put_meta(
            CLOCK_METADATA,
            {
                "clock": kind,
                "start_ns": str(self.origin_ns),
                "start_utc": start.isoformat(timespec="microseconds").replace("+00:00", "Z"),
                "rule": CLOCK_RULE,
                "sim_to_wall": "topic /clock: wall_time_ns at the start of every sensor cycle",
            },
        )
        for fn, args in held:
            fn(*args)

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """An MCAP metadata record (values written as strings), e.g. at the end of a run."""
        self._put_meta(name, {str(k): str(v) for k, v in data.items()})

    def _hold(self, fn: Callable[..., Any], *args: Any) -> bool:
        """Before start_clock(): keep the call for later; True if it was kept."""
        if self.origin_ns is not None:
            return False
        with self._held_lock:
            if self.origin_ns is None:
                self._held.append((fn, args))
                return True
        return False

    def log(
        self,
        topic: str | Topic,
        t_s: float,
        payload: Any,
        *,
        schema: str | None = None,
    ) -> None:
        """Record `payload` on `topic` at run time `t_s` [s]; never blocks, never raises.

        A declared topic (rover_hil.telemetry.topics) takes its payload dataclass, or a
        dict with exactly its fields; anything else is rejected (counted, logged once). The
        schema is `schema`, else the topic's, else one generated from the first payload. A
        /supervisor/events or /faults message also goes to /log as a foxglove.Log line.
        """
        # (origin_ns first: the clock runs for all but the first messages of a run, and the
        # held call would cost an object per message.)
        if self.origin_ns is None and self._hold(
            functools.partial(self.log, schema=schema), topic, t_s, payload
        ):
            return
        declared = topics.topic(topic)
        name = declared.name if declared is not None else str(topic)
        if declared is not None:
            why = _payload_problem(declared, payload)
            if why:
                self._reject(f"{name}: {why}")
                return
        t_ns = self._t_ns(t_s, name)
        if t_ns is None:
            return
        schema_name = schema or (declared.schema if declared else None)
        try:
            if encoding.native_class(schema_name) is not None:
                data = encoding.native(schema_name, payload)  # type: ignore[arg-type]
            else:
                data = encoding.encode_json(payload)
        except (TypeError, ValueError) as e:
            self._reject(f"{name}: payload not encodable as {schema_name or 'JSON'} ({e})")
            return
        self._put(("msg", name, schema_name, t_ns, data))
        if declared is topics.EVENTS or declared is topics.FAULTS:
            line = topics.log_line(t_ns, declared, payload)
            if line is not None:
                data = encoding.log_line(line)
                self._put(("msg", topics.LOG.name, topics.LOG.schema, t_ns, data))

    def log_later(self, fn: Callable[..., Any], *args: Any) -> None:
        """`fn(*args)`, a tap that makes its payloads and logs them, run by the writer thread
        in this call's place in the queue: its messages are the same and come in the same
        order among the others as if it ran here, but their building and encoding leave the
        loop (the writer does five cycles of them at a time, on warm caches: docs/
        PERFORMANCE.md, "Round 6: the 50 Hz cycle's Python in real time"). `args` must not
        change after the call (frozen estimates, fresh lists). Run at once without a writer
        thread, with a live view (its messages go out as they are made), before
        start_clock() and when the queue is full (each message then counted as dropped)."""
        if (
            self._thread is None
            or self.live is not None
            or self.origin_ns is None
            or self.error is not None
            or self._closed
            or len(self._q) >= self._queue_size
        ):
            fn(*args)
            return
        self._q.append(("call", fn, args))

    def _native_topic(self, topic: str | Topic, schema_name: str) -> str | None:
        """The name of a topic logged with a Foxglove-native helper; None (rejected) if the
        topic is declared with another payload."""
        declared = topics.topic(topic)
        name = declared.name if declared is not None else str(topic)
        if declared is not None and declared.schema != schema_name:
            self._reject(f"{name}: carries {declared.schema}, not {schema_name}")
            return None
        return name

    def _log_native(
        self, topic: str, t_s: float, schema_name: str, encode: Callable[..., bytes], *args: Any
    ) -> None:
        """One message of a Foxglove-native helper: `encode(t_ns, *args)` on `topic`."""
        name = self._native_topic(topic, schema_name)
        t_ns = self._t_ns(t_s, str(topic)) if name is not None else None
        if t_ns is None:
            return
        try:
            data = encode(t_ns, *args)
        except (TypeError, ValueError, OverflowError) as e:
            self._reject(f"{name}: {e}")
            return
        self._put(("msg", name, schema_name, t_ns, data))

    def log_pose(
        self, topic: str, t_s: float, x: float, y: float, yaw: float, frame_id: str = "slope"
    ) -> None:
        """A planar pose [m, m, rad] as foxglove.PoseInFrame."""
        if self.origin_ns is None and self._hold(self.log_pose, topic, t_s, x, y, yaw, frame_id):
            return
        self._log_native(topic, t_s, "foxglove.PoseInFrame", encoding.pose, x, y, yaw, frame_id)

    def log_transform(
        self,
        topic: str,
        t_s: float,
        x: float,
        y: float,
        yaw: float,
        parent_frame_id: str = "slope",
        child_frame_id: str = "base_link",
    ) -> None:
        """The body frame in the slope frame [m, m, rad] as foxglove.FrameTransform."""
        if self.origin_ns is None and self._hold(
            self.log_transform, topic, t_s, x, y, yaw, parent_frame_id, child_frame_id
        ):
            return
        self._log_native(
            topic, t_s, "foxglove.FrameTransform", encoding.transform,
            x, y, yaw, parent_frame_id, child_frame_id,
        )  # fmt: skip

    def log_path(
        self,
        topic: str,
        t_s: float,
        points: np.ndarray,
        frame_id: str = "slope",
        entity_id: str = "path",
        color: tuple[float, float, float, float] = (0.1, 0.4, 1.0, 1.0),
        thickness_m: float = 0.01,
    ) -> None:
        """A polyline (N, 2) [m] as a foxglove.SceneUpdate holding one LinePrimitive."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if self._hold(self.log_path, topic, t_s, pts, frame_id, entity_id, color, thickness_m):
            return
        name = self._native_topic(topic, "foxglove.SceneUpdate")
        t_ns = self._t_ns(t_s, str(topic)) if name is not None else None
        if t_ns is not None:
            data = encoding.path_scene(t_ns, pts, frame_id, entity_id, color, thickness_m)
            self._put(("msg", name, "foxglove.SceneUpdate", t_ns, data))

    def log_image(self, topic: str, t_s: float, image: np.ndarray, frame_id: str = "camera"):
        """Every camera_every_n-th frame as a JPEG foxglove.CompressedImage (encoded by a
        writer thread; the caller only pays for a copy of the array)."""
        n = self._image_calls.get(topic, 0)
        self._image_calls[topic] = n + 1
        if n % self.camera_every_n:
            return
        # Held (before start_clock), the frame is copied now: the caller may reuse its buffer.
        if self.origin_ns is None and self._hold(
            self._log_image_now, topic, t_s, np.array(image), frame_id
        ):
            return
        self._log_image_now(topic, t_s, image, frame_id)

    def _log_image_now(self, topic: str, t_s: float, image: np.ndarray, frame_id: str) -> None:
        name = self._native_topic(topic, "foxglove.CompressedImage")
        t_ns = self._t_ns(t_s, topic) if name is not None else None
        if t_ns is None:
            return
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3):
            self._reject(f"{topic}: image must be uint8 HxW or HxWxC (got {img.dtype} {img.shape})")
            return
        frame = encoding.JpegFrame(img.copy(), self.jpeg_quality)
        self._put(("img", name, "foxglove.CompressedImage", t_ns, frame, frame_id))

    def can_listener(self) -> can.Listener:
        """A Listener for can.log; add it to the bus's one Notifier (canopen: network.notifier)."""
        if self.run_dir is None:
            raise RuntimeError("a live-only recorder keeps no can.log")
        return CanLogListener(self._put_frame)

    def write_config(self, resolved: dict[str, Any]) -> None:
        """config.yaml, the fully resolved configuration; raises OSError (call before the run)."""
        if self.run_dir is None:
            return
        # libyaml's emitter: the same text as yaml.safe_dump's, for a fraction of its CPU
        text = yaml.dump(resolved, Dumper=_DUMPER, sort_keys=False, default_flow_style=None)
        _atomic_write(self.run_dir / CONFIG_NAME, text.encode())

    def write_summary(self, summary: dict[str, Any]) -> None:
        """summary.json, atomically (tmp + rename); a failure sets `error`, never raises."""
        if self.run_dir is None:
            return
        try:
            # encode() has turned NaN into null; json only for its indented layout.
            data = json.dumps(json.loads(encode(summary)), indent=2).encode()
            _atomic_write(self.run_dir / SUMMARY_NAME, data)
        except (OSError, TypeError, ValueError) as e:
            self._fail(f"{SUMMARY_NAME}: {getattr(e, 'strerror', None) or e}")

    def close(self, timeout_s: float = 10.0) -> None:
        """Finalise every file and stop the live server; idempotent; safe from a signal
        handler (see module doc)."""
        if self.origin_ns is None:  # the run never started its clock: its creation time
            self.start_clock(self.created_ns, "wall")
        self._closed = True
        self._stop.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout_s)
            if th.is_alive():
                self._fail(f"writer did not finish within {timeout_s:g} s; files may lack a footer")
        if self.live is not None:
            self.live.close()

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ caller-side helpers
    def _t_ns(self, t_s: float, topic: str) -> int | None:
        """The log time [epoch ns] of run time t_s (after start_clock)."""
        # A cycle logs a dozen messages at the same run time: the last answer is kept, as one
        # tuple (the taps of other threads may log at once) with the origin it was made with.
        last = self._last_t
        if type(t_s) is float and t_s == last[0] and self.origin_ns == last[1]:
            return last[2]
        if not (isinstance(t_s, int | float | np.floating) and math.isfinite(t_s) and t_s >= 0):
            self._reject(f"{topic}: time must be finite and >= 0 s (got {t_s!r})")
            return None
        t_ns = (self.origin_ns or 0) + round(float(t_s) * 1e9)
        self._last_t = (t_s, self.origin_ns, t_ns)
        return t_ns

    def _put_meta(self, name: str, data: dict[str, str]) -> None:
        if self._thread is None:
            return  # live only: metadata belongs to the file
        # Past the bound if need be: metadata is rare and must not be dropped like a message.
        self._q.append(("meta", name, data))

    def _put(self, item: tuple[Any, ...]) -> None:
        out = self._expanding
        if out is not None and threading.get_ident() == self._writer_id:
            out.append(item)  # a log_later() call's message: handled in the call's place
            return
        if self.live is not None and not self._closed:
            self.live.offer(item)
        if self._thread is None:
            return
        if self.error is not None or self._closed or len(self._q) >= self._queue_size:
            with self._count_lock:
                self._dropped += 1
            return
        self._q.append(item)

    def _put_frame(self, msg: can.Message) -> None:
        if self.error is not None or self._closed or len(self._q) >= self._queue_size:
            with self._count_lock:
                self._dropped += 1
            return
        self._q.append(("can", msg))

    def _reject(self, why: str) -> None:
        with self._count_lock:
            self._rejected += 1
            first = self._rejected == 1
        if first:  # once: a caller bug repeats every cycle
            log.error("telemetry rejected a message: %s", why)

    def _fail(self, why: str) -> None:
        if self.error is None:
            self.error = why
            log.error("telemetry stopped: %s", why)

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_interval_s
        q = self._q
        self._writer_id = threading.get_ident()
        try:
            while True:
                stopping = self._stop.is_set()  # before the drain: what came before is written
                while q:
                    self._handle(q.popleft())
                if stopping:
                    break
                now = time.monotonic()
                if now >= next_flush:
                    self._flush()
                    next_flush = time.monotonic() + self.flush_interval_s
                self._stop.wait(max(0.0, min(DRAIN_INTERVAL_S, next_flush - now)))
            self._finish()
            with self._count_lock:  # a log() that raced close() past its check: not written
                self._dropped += len(q)
        except Exception as e:  # disk full, I/O error, or a bug: stop writing, say why
            # The SDK answers every write after a failed one with its own error: name the first.
            err: BaseException = self._guard.error or e
            why = getattr(err, "strerror", None) or str(err) or type(err).__name__
            self._fail(f"{self.run_dir}: write failed: {why}")
            self._abandon()

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "call":  # log_later(): its messages here, in order
            self._expanding = out = []
            try:
                item[1](*item[2])
            except Exception as e:  # a bug in a tap stops the telemetry (and so the run)
                name = getattr(item[1], "__qualname__", repr(item[1]))
                raise RuntimeError(f"telemetry tap {name} failed: {type(e).__name__}: {e}") from e
            finally:
                self._expanding = None
            for msg in out:
                self._handle(msg)
            return
        if kind == "can":
            self._candump.write(item[1])
            self.frames_written += 1
            return
        if kind == "meta":
            self._mcap.write_metadata(item[1], item[2])
        elif kind == "img":
            _, topic, schema_name, t_ns, frame, frame_id = item
            data = encoding.image(t_ns, frame.data(), frame_id)
            self._channels.log(topic, schema_name, t_ns, data)
            self.messages_written += 1
        else:
            _, topic, schema_name, t_ns, data = item
            self._channels.log(topic, schema_name, t_ns, data)
            self.messages_written += 1
        self._check_guard()

    def _flush(self) -> None:
        self._mcap.flush()  # closes the open chunk: it is on the file from here on
        self._check_guard()
        self._mcap_file.flush()
        self._candump.flush(self._fsync)
        if self._fsync:
            _fsync(self._mcap_file)

    def _check_guard(self) -> None:
        if self._guard.error is not None:
            raise self._guard.error

    def _finish(self) -> None:
        self._mcap.close()  # closes the last chunk, writes summary and footer
        self._check_guard()
        self._mcap_file.flush()
        self._candump.flush(self._fsync)
        if self._fsync:
            _fsync(self._mcap_file)
        self._mcap_file.close()
        self._candump.close()

    def _abandon(self) -> None:
        """After a write error: release the files without writing more (best effort)."""
        for close in (self._mcap.close, self._mcap_file.close, self._candump.close):
            try:
                close()
            except Exception:  # noqa: BLE001, S110 - the error is already recorded
                pass
        # Let blocked-on-nothing callers see a consistent state: discard what is queued.
        while self._q:
            try:
                self._q.popleft()
            except IndexError:
                break
            with self._count_lock:
                self._dropped += 1
