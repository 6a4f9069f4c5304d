"""Paths: closest point, signed lateral error (left positive), tangent, curvature, parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rover_hil.control.paths import (
    ArcPath,
    PolylinePath,
    StraightPath,
    load_waypoints,
    make_path,
)


def test_straight_left_is_positive_and_progress_clamped() -> None:
    p = StraightPath(1.0)
    a = p.closest(0.4, 0.03)
    assert a.s_m == pytest.approx(0.4)
    assert a.lateral_error_m == pytest.approx(0.03)  # +y is left of a path along +x
    assert a.tangent_rad == 0.0 and a.curvature_1_m == 0.0 and not a.at_end
    assert p.closest(0.4, -0.05).lateral_error_m == pytest.approx(-0.05)
    before = p.closest(-0.2, 0.01)
    assert before.s_m == 0.0 and before.lateral_error_m == pytest.approx(0.01)
    after = p.closest(1.3, -0.02)
    assert after.s_m == 1.0 and after.at_end and after.lateral_error_m == pytest.approx(-0.02)


@given(
    st.floats(-math.pi, math.pi),
    st.floats(0.0, 2.0),
    st.floats(-0.5, 0.5),
)
def test_straight_reconstructs_point_from_closest_and_error(h: float, s: float, le: float) -> None:
    p = StraightPath(2.0, start=(0.3, -0.1), heading_rad=h)
    x = 0.3 + s * math.cos(h) - le * math.sin(h)
    y = -0.1 + s * math.sin(h) + le * math.cos(h)
    q = p.closest(x, y)
    assert q.s_m == pytest.approx(s, abs=1e-9)
    assert q.lateral_error_m == pytest.approx(le, abs=1e-9)
    assert q.x_m - q.lateral_error_m * math.sin(q.tangent_rad) == pytest.approx(x, abs=1e-9)


def test_left_arc_inside_is_left_and_tangent_turns() -> None:
    R = 2.0
    p = ArcPath(R, math.pi / 2 * R, left=True)  # centre (0, 2), quarter turn to (2, 2)
    on = p.closest(R * math.sin(0.5), R - R * math.cos(0.5))
    assert on.lateral_error_m == pytest.approx(0.0, abs=1e-12)
    assert on.s_m == pytest.approx(0.5 * R)
    assert on.tangent_rad == pytest.approx(0.5)
    assert on.curvature_1_m == pytest.approx(1 / R)
    inside = p.closest(0.5, 0.5)  # nearer the centre: left of a left turn
    assert inside.lateral_error_m == pytest.approx(R - math.hypot(0.5, 0.5 - R))
    assert inside.lateral_error_m > 0
    end = p.closest(2.5, 2.3)
    assert end.at_end and end.s_m == pytest.approx(p.length_m)
    assert end.tangent_rad == pytest.approx(math.pi / 2)


def test_right_arc_mirrors_left_arc() -> None:
    left, right = ArcPath(1.5, 1.0, left=True), ArcPath(1.5, 1.0, left=False)
    for x, y in [(0.3, 0.1), (0.7, 0.4), (0.2, -0.05)]:
        a, b = left.closest(x, y), right.closest(x, -y)
        assert b.lateral_error_m == pytest.approx(-a.lateral_error_m)
        assert b.tangent_rad == pytest.approx(-a.tangent_rad)
        assert b.curvature_1_m == pytest.approx(-a.curvature_1_m)
        assert b.s_m == pytest.approx(a.s_m)


def test_polyline_segments_corner_and_end() -> None:
    p = PolylinePath([(0, 0), (1, 0), (1, 1)])  # along +x, then left turn to +y
    assert p.length_m == pytest.approx(2.0)
    a = p.closest(0.5, 0.1)
    assert (a.s_m, a.lateral_error_m, a.tangent_rad) == pytest.approx((0.5, 0.1, 0.0))
    b = p.closest(1.2, 0.5)  # right of the second segment (heading +y)
    assert b.s_m == pytest.approx(1.5) and b.lateral_error_m == pytest.approx(-0.2)
    assert b.tangent_rad == pytest.approx(math.pi / 2)
    corner = p.closest(1.3, -0.4)  # outside the corner: the vertex is closest, right side
    assert corner.lateral_error_m == pytest.approx(-0.5)
    assert corner.s_m == pytest.approx(1.0)
    end = p.closest(0.9, 1.4)
    assert end.at_end and end.s_m == pytest.approx(2.0) and end.lateral_error_m > 0


def test_waypoint_csv_and_yaml_parse() -> None:
    csv = "# a test path\nx,y\n0, 0\n0.5,0.0  # first leg\n\n1.0,0.2\n"
    p = load_waypoints(csv, "csv")
    np.testing.assert_allclose(p.points, [[0, 0], [0.5, 0], [1.0, 0.2]])
    y1 = load_waypoints("waypoints:\n  - [0, 0]\n  - {x: 1.0, y: 0.5}\n", "yaml")
    y2 = load_waypoints("- [0, 0]\n- [1.0, 0.5]\n", "yaml")
    np.testing.assert_allclose(y1.points, y2.points)


@pytest.mark.parametrize(
    ("text", "fmt", "needle"),
    [
        ("0,0\n1,0\nabc,1\n", "csv", "line 3: x is not a number"),
        ("0,0\n1,0,5\n", "csv", "line 2: expected 2 columns"),
        ("0,0\n1,nan\n", "csv", "line 2: y must be finite"),
        ("0,0\n1,1\n1,1\n", "csv", "line 3: repeats the previous point"),
        ("0,0\n", "csv", "need at least 2 points"),
        ("- [0, 0]\n- [1, x]\n", "yaml", "waypoints[1]: y must be a finite number"),
        ("- [0, 0]\n- [1, 2, 3]\n", "yaml", "waypoints[1]: must be [x, y]"),
        ("points: []\n", "yaml", "points: unknown key"),
        ("- [0, 0\n", "yaml", "line 2: invalid YAML"),
        ("0,0\n1,0\n", "json", "format: must be csv or yaml"),
    ],
)
def test_waypoint_errors_name_the_line(text: str, fmt: str, needle: str) -> None:
    with pytest.raises(ValueError) as e:
        load_waypoints(text, fmt)
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_make_path_kinds_and_errors() -> None:
    assert isinstance(make_path("straight", 1.0), StraightPath)
    right = make_path("arc", 1.0, radius_m=-2.0)
    assert isinstance(right, ArcPath) and not right.left
    wp = make_path("waypoints", 0.0, waypoints=[(0, 0), (1, 1)])
    assert wp.length_m == pytest.approx(math.sqrt(2))
    for kwargs, needle in [
        ({"kind": "arc", "length_m": 1.0}, "radius"),
        ({"kind": "waypoints", "length_m": 1.0}, "waypoints"),
        ({"kind": "spiral", "length_m": 1.0}, "path kind"),
        ({"kind": "straight", "length_m": -1.0}, "length_m"),
        ({"kind": "arc", "length_m": 20.0, "radius_m": 1.0}, "full turn"),
    ]:
        with pytest.raises(ValueError, match=needle):
            make_path(**kwargs)


def test_point_at_lies_on_the_path_at_its_progress() -> None:
    from rover_hil.control.paths import ArcPath, PolylinePath, StraightPath

    for path in (
        StraightPath(1.0, heading_rad=0.3),
        ArcPath(0.8, 1.2, left=False),
        PolylinePath([(0, 0), (0.5, 0), (0.5, 0.5), (1.0, 0.7)]),
    ):
        for s in np.linspace(0.0, path.length_m, 23)[1:-1]:
            x, y = path.point_at(float(s))
            pp = path.closest(x, y)
            assert abs(pp.lateral_error_m) < 1e-9
            assert pp.s_m == pytest.approx(s, abs=1e-9)
        pts = path.sample(50)
        assert pts.shape == (51, 2)
