"""tools/compare_modes.py: the per-mode means of the paper's four figures and the winner."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("compare_modes", ROOT / "tools/compare_modes.py")
assert spec is not None and spec.loader is not None
compare_modes = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_modes)


def summary(d_rms: float, d_final: float, o_rms: float, o_final: float) -> dict:
    return {
        "distance_error_m": {"rms": d_rms, "final": d_final},
        "orientation_error_deg": {"rms": o_rms, "final": o_final},
    }


def test_means_are_of_absolute_values_and_the_best_is_the_smallest() -> None:
    results = {
        "feedback": [summary(0.001, -0.002, 0.2, -0.3), summary(0.003, 0.002, 0.3, 0.1)],
        "merged": [summary(0.0005, 0.001, 0.3, -0.1), summary(0.0005, -0.001, 0.3, 0.1)],
    }
    text, means = compare_modes.table(results)
    assert means["feedback"]["distance rms [mm]"] == pytest.approx(2.0)
    assert means["feedback"]["distance final [mm]"] == pytest.approx(2.0)  # |-2| and |2|
    assert means["merged"]["distance rms [mm]"] == pytest.approx(0.5)
    assert means["feedback"]["orientation final [deg]"] == pytest.approx(0.2)
    lines = {line.split("  ")[0]: line for line in text.splitlines()}
    assert lines["distance rms [mm]"].endswith("best: merged")
    assert lines["orientation rms [deg]"].endswith("best: feedback")  # 0.25 against 0.3
