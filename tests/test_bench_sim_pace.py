"""tools/bench_sim.py reads a run's pace per rover second from its telemetry: the figure
that tells which of the host's two speeds a benchmark run met."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from mcap.reader import make_reader

from rover_hil.cli import main

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("bench_sim", ROOT / "tools/bench_sim.py")
bench_sim = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_sim)


def test_the_pace_per_rover_second_adds_up_to_the_runs_wall_time(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["drive", "--no-camera", "--sim-profile", "ideal", "--duration", "2.5"]
    assert main([*args, "--out", str(out)]) == 0
    pace = bench_sim.wall_ms_per_rover_second(out / "telemetry.mcap")
    assert len(pace) == 2 and all(p > 0 for p in pace)  # whole seconds only: not the last 0.5
    with (out / "telemetry.mcap").open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    points = json.loads(meta["rover_hil.clock_end"]["sim_to_wall"])
    second_2 = next(w for t, w in points if t == 2.0)
    assert abs(sum(pace) - (second_2 - points[0][1]) / 1e6) < 1e-6
