"""Telemetry of every run: the run directory (telemetry.mcap, can.log, config.yaml,
summary.json), written off the loops by RunRecorder and read back by read_run."""

from rover_hil.telemetry.reader import RunData, RunDirError, TopicData, read_can_log, read_run
from rover_hil.telemetry.recorder import RunRecorder

__all__ = ["RunRecorder", "RunData", "TopicData", "RunDirError", "read_run", "read_can_log"]
