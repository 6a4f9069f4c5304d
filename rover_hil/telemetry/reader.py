"""Read a run directory back: telemetry messages by topic, CAN frames, config and summary.

A finalised telemetry.mcap (footer present) is read with the `mcap` package's reader. A file
cut short by SIGKILL or power loss has no footer, and that reader cannot open it (it fails
on the missing summary), so `read_mcap` then walks the file record by record, keeps the
longest prefix of complete records, checks every chunk's CRC and decodes the chunks that
pass: everything up to the last flushed chunk comes back.
"""

from __future__ import annotations

import io
import json
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import yaml
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from rover_hil.errors import UsageError
from rover_hil.telemetry.recorder import CAN_NAME, CONFIG_NAME, MCAP_NAME, SUMMARY_NAME

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = 9  # opcode (1 byte) + record length (8 bytes)


class RunDirError(UsageError):
    """A run directory or one of its files is missing or unreadable (one-line message)."""


@dataclass
class TopicData:
    """All messages of one topic, in log-time order."""

    topic: str
    schema: str
    t_s: np.ndarray  # run time of each message [s]
    messages: list[dict[str, Any]]

    def __len__(self) -> int:
        return len(self.messages)

    def array(self, key: str) -> np.ndarray:
        """Field `key` (dotted for nesting: "pose.position.x") of every message as a float
        array, shape (N,) or (N, k) for list fields; missing or null values are NaN."""
        values = [_get(m, key) for m in self.messages]
        first = next((v for v in values if v is not None), None)
        if first is None:
            return np.full(len(values), np.nan)
        shape = np.shape(first)
        out = np.full((len(values), *shape), np.nan)
        for i, v in enumerate(values):
            if v is None:
                continue
            a = np.asarray(v, dtype=object)
            if a.shape == shape:
                out[i] = np.where(a == None, np.nan, a).astype(float)  # noqa: E711
        return out

    def strings(self, key: str) -> list[Any]:
        return [_get(m, key) for m in self.messages]


def _get(msg: dict[str, Any], key: str) -> Any:
    node: Any = msg
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


@dataclass
class RunData:
    run_dir: Path
    topics: dict[str, TopicData]
    complete: bool  # telemetry.mcap was finalised (footer present)
    config: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    can_log: Path | None = None
    notes: list[str] = field(default_factory=list)

    def topic(self, name: str) -> TopicData | None:
        t = self.topics.get(name)
        return t if t is not None and len(t) else None


# --------------------------------------------------------------------------- MCAP
def read_mcap(path: Path) -> tuple[list[tuple[str, str, int, bytes]], bool]:
    """(topic, schema name, log_time ns, data) of every readable message, in log-time order,
    and whether the file was complete. Raises RunDirError if it is not an MCAP file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RunDirError(f"{path}: cannot read ({e.strerror})") from None
    if not data.startswith(MAGIC):
        raise RunDirError(f"{path}: not an MCAP file (bad magic)")
    if data.endswith(MAGIC) and len(data) > 2 * len(MAGIC):
        try:
            out = [
                (ch.topic, sc.name if sc else "", m.log_time, m.data)
                for sc, ch, m in make_reader(io.BytesIO(data)).iter_messages(log_time_order=True)
            ]
            return out, True
        except (McapError, EOFError, struct.error, ValueError):
            pass  # damaged summary: fall back to the sequential walk
    out = list(_recover(data))
    out.sort(key=lambda r: r[2])
    return out, False


def _complete_prefix(data: bytes) -> int:
    """Length of the longest prefix made of whole records."""
    pos = len(MAGIC)
    while pos + _RECORD_HEAD <= len(data):
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + _RECORD_HEAD + length
        if opcode == 0 or end > len(data):
            break  # zeros (unwritten blocks after a crash) or a cut record
        pos = end
        if opcode == Opcode.FOOTER:
            break
    return pos


def _recover(data: bytes) -> Iterator[tuple[str, str, int, bytes]]:
    prefix = data[: _complete_prefix(data)]
    reader = StreamReader(io.BytesIO(prefix), validate_crcs=True)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        for record in reader.records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                ch = channels.get(record.channel_id)
                if ch is None:
                    continue
                sc = schemas.get(ch.schema_id)
                yield ch.topic, sc.name if sc else "", record.log_time, record.data
    except Exception:  # noqa: BLE001 - end of the readable prefix (EOF, bad CRC, garbage)
        return


# --------------------------------------------------------------------------- CAN
def read_can_log(path: Path) -> list[can.Message]:
    """Every complete frame of a candump log (a line cut by a crash is skipped)."""
    text = Path(path).read_text(encoding="ascii", errors="replace")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    return list(can.io.CanutilsLogReader(io.StringIO(text)))


# --------------------------------------------------------------------------- run directory
def read_run(run_dir: Path, topics: set[str] | None = None) -> RunData:
    """Read a run directory; RunDirError (one line) if it is not one or is unreadable."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir}: no such run directory")
    mcap_path = run_dir / MCAP_NAME
    if not mcap_path.is_file():
        raise RunDirError(f"{run_dir}: not a run directory (no {MCAP_NAME})")
    records, complete = read_mcap(mcap_path)
    grouped: dict[str, tuple[str, list[int], list[dict[str, Any]]]] = {}
    bad = 0
    for topic, schema, t_ns, raw in records:
        if topics is not None and topic not in topics:
            continue
        try:
            msg = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            bad += 1
            continue
        entry = grouped.setdefault(topic, (schema, [], []))
        entry[1].append(t_ns)
        entry[2].append(msg)
    data = RunData(
        run_dir=run_dir,
        topics={
            name: TopicData(name, sc, np.asarray(ts, dtype=float) * 1e-9, msgs)
            for name, (sc, ts, msgs) in grouped.items()
        },
        complete=complete,
    )
    if not complete:
        data.notes.append(f"{MCAP_NAME} was not finalised (crash?): read up to the last chunk")
    if bad:
        data.notes.append(f"{bad} messages were not valid JSON and were skipped")
    cfg = run_dir / CONFIG_NAME
    if cfg.is_file():
        try:
            data.config = yaml.safe_load(cfg.read_text())
        except (OSError, yaml.YAMLError) as e:
            data.notes.append(f"{CONFIG_NAME} unreadable: {str(e).splitlines()[0]}")
    summ = run_dir / SUMMARY_NAME
    if summ.is_file():
        try:
            data.summary = json.loads(summ.read_text())
        except (OSError, ValueError) as e:
            data.notes.append(f"{SUMMARY_NAME} unreadable: {e}")
    if (run_dir / CAN_NAME).is_file():
        data.can_log = run_dir / CAN_NAME
    return data


def finite_or_nan(x: Any) -> float:
    """float(x), or NaN for None / non-numbers (for tables)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v
