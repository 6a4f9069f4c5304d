"""tools/vo_tradeoff.py: its candidate sets are parsed and validated as `rover-hil --set`
overrides of config/sensors.yaml's vo: section, with the defaults first; its accuracy is
measured against the motion the camera saw."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from rover_hil.config import load

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))  # vo_tradeoff imports bench_vo from there
import vo_tradeoff  # noqa: E402


def test_a_candidate_is_named_overrides_of_the_vo_section() -> None:
    assert vo_tradeoff.parse_candidate("small: grid_cols=8, sensors.vo.grid_rows=6") == (
        "small",
        ("sensors.vo.grid_cols=8", "sensors.vo.grid_rows=6"),
    )
    # unnamed: named after its overrides
    assert vo_tradeoff.parse_candidate("lk_levels=2") == (
        "lk_levels=2",
        ("sensors.vo.lk_levels=2",),
    )


@pytest.mark.parametrize(
    "spec", ["name:", "x:grid_cols", "x:grid_cols=", "x:=3", "a=b:grid_cols=8", "x:camera.fps=15"]
)
def test_a_malformed_candidate_is_refused(spec: str) -> None:
    with pytest.raises(ValueError):
        vo_tradeoff.parse_candidate(spec)


def test_candidates_start_with_the_defaults_and_go_through_the_config_loader() -> None:
    cands = vo_tradeoff.candidates(["a:grid_cols=8,grid_rows=6", "b:lk_max_iters=10"])
    assert [c.name for c in cands] == ["defaults", "a", "b"]
    assert cands[0].params == load().sensors.vo and cands[0].set_args() == []
    assert (cands[1].params.grid_cols, cands[1].params.grid_rows) == (8, 6)
    assert cands[2].params.lk_max_iters == 10
    assert cands[2].set_args() == ["--set", "sensors.vo.lk_max_iters=10"]
    assert [c.name for c in vo_tradeoff.pick(cands, ["b"])] == ["defaults", "b"]
    with pytest.raises(ValueError, match="unknown candidate"):
        vo_tradeoff.pick(cands, ["c"])
    # the VO-less ceiling: the defaults' VO parameters, with the dropout limit lifted
    no_vo = vo_tradeoff.pick(cands, ["no-vo"])[1]
    assert no_vo.params == cands[0].params
    assert no_vo.set_args() == ["--set", "control.safety.vo_max_dropout_s=1000000"]


@pytest.mark.parametrize(
    "specs",
    [
        ["x:grid_colz=8"],  # no such key: the loader says so
        ["x:grid_cols=1"],  # out of range for the loader
        ["x:grid_cols=10"],  # the defaults again: no comparison
        ["x:grid_cols=8", "x:grid_rows=6"],  # one name twice
    ],
)
def test_candidates_the_loader_or_the_comparison_cannot_take_are_refused(specs: list) -> None:
    with pytest.raises(ValueError):
        vo_tradeoff.candidates(specs)


def test_the_builtin_candidates_are_valid() -> None:
    cands = vo_tradeoff.candidates(vo_tradeoff.BUILTIN)
    assert len({c.params for c in cands}) == len(cands)


def test_reject_reasons_are_grouped_without_their_figures() -> None:
    kind = vo_tradeoff.reason_kind
    assert kind("low texture: 12 of 80 windows trackable") == "low texture"
    assert kind("too few inliers: 25 < 30") == "too few inliers"
    assert kind("inlier ratio 0.42 < 0.5") == kind("inlier ratio 0.31 < 0.5")


def test_the_field_cameras_truth_is_in_its_own_axes_and_pixels() -> None:
    """The defaults' VO of the field camera lands on the truth turned by the camera's mount
    yaw and divided by its true pixel size, far closer than on the body's truth."""
    frames = vo_tradeoff.render_frames("field", 6, seed=0)
    cands = vo_tradeoff.candidates([])
    ests = vo_tradeoff.estimate_all(frames, cands[0].params)
    acc = vo_tradeoff.accuracy(frames, ests, ests)
    px = frames.mm_per_px * 1e-3
    body = [
        math.hypot(e.dx_m / px - d[0] / px, e.dy_m / px - d[1] / px)
        for e, (_, _, d) in zip(ests, frames.pairs, strict=True)
        if e.ok
    ]
    assert acc["rejected"] < 6 and acc["dev_med"] == 0.0
    assert acc["t_med"] < 0.5 * sorted(body)[len(body) // 2]
