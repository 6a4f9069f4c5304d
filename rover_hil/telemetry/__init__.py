"""Telemetry of every run: the run directory (telemetry.mcap, can.log, config.yaml,
summary.json), written off the loops by RunRecorder and read back by read_run.

The names below are loaded when first used (PEP 562): a drive imports the package for its
topics and recorder and never reads a run back, and the reader brings the `mcap` package's
reader and its decompressors (docs/PERFORMANCE.md, round 4, start-up)."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rover_hil.telemetry.reader import RunData, RunDirError, TopicData, read_can_log, read_run
    from rover_hil.telemetry.recorder import RunRecorder

_LAZY = {
    "RunRecorder": "rover_hil.telemetry.recorder",
    "RunData": "rover_hil.telemetry.reader",
    "TopicData": "rover_hil.telemetry.reader",
    "RunDirError": "rover_hil.telemetry.reader",
    "read_run": "rover_hil.telemetry.reader",
    "read_can_log": "rover_hil.telemetry.reader",
}

__all__ = ["RunRecorder", "RunData", "TopicData", "RunDirError", "read_run", "read_can_log"]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later lookups do not come here
    return value
