"""Feed-forward steering from the thrust-cornering diagram (section 3.3)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rover_hil import config
from rover_hil.control.feedforward import feedforward_plan
from rover_hil.physics.terramechanics import wheel_forces

CFG = config.load()
ROVER, SOIL = CFG.rover, CFG.soil
G = ROVER.environment.gravity_m_s2


@pytest.mark.parametrize("deg", [5.0, 10.0])
def test_derived_steering_is_a_force_balance(deg: float) -> None:
    p = feedforward_plan(ROVER, SOIL, np.deg2rad(deg), 0.02)
    assert p.messages == () and np.all(p.reachable)
    assert np.all(p.steering_rad > 0)  # left uphill: steer counter-clockwise
    # At beta = -delta and the equilibrium slip ratio: FT = 0 and |Fc| = required.
    f = wheel_forces(p.normal_load_n, p.slip_ratio, -p.steering_rad, SOIL, ROVER.wheel, G)
    np.testing.assert_allclose(f.thrust, 0.0, atol=0.02)
    np.testing.assert_allclose(-f.cornering, p.required_cornering_n, atol=0.03)
    np.testing.assert_allclose(
        p.wheel_rate_rad_s, 0.02 * np.cos(p.steering_rad) / ROVER.wheel.radius_m
    )


def test_steeper_slope_needs_more_steering_and_mirror_for_negative_slope() -> None:
    a = feedforward_plan(ROVER, SOIL, np.deg2rad(5), 0.02)
    b = feedforward_plan(ROVER, SOIL, np.deg2rad(10), 0.02)
    assert np.all(b.steering_rad > a.steering_rad)
    m = feedforward_plan(ROVER, SOIL, np.deg2rad(-5), 0.02)
    np.testing.assert_allclose(m.steering_rad, -a.steering_rad[[3, 2, 1, 0]], atol=1e-9)


def test_level_ground_needs_no_steering() -> None:
    p = feedforward_plan(ROVER, SOIL, 0.0, 0.02)
    np.testing.assert_array_equal(p.steering_rad, 0.0)
    assert np.all((p.slip_ratio > 0) & (p.slip_ratio < 1))


def test_unreachable_wheels_are_reported_in_the_issue_format() -> None:
    p = feedforward_plan(ROVER, SOIL, np.deg2rad(25), 0.02)
    assert not np.all(p.reachable)
    bad = np.flatnonzero(~p.reachable)
    assert np.all(np.isnan(p.slip_ratio[bad]))
    assert len(p.messages) == len(bad)
    m = p.messages[-1]
    assert m.startswith(f"wheel {bad[-1] + 1} (")
    assert "needs Fc" in m and "model gives at most" in m
    assert m.endswith(f"slope not traversable in a straight line with soil {SOIL.name}")


def test_steering_limit_is_respected() -> None:
    tight = dataclasses.replace(ROVER, limits=dataclasses.replace(ROVER.limits, steering_max_deg=5))
    p = feedforward_plan(tight, SOIL, np.deg2rad(10), 0.02)
    assert not np.any(p.reachable)
    assert all(" at 5 deg:" in m for m in p.messages)


def test_table1_soil_cannot_move() -> None:
    t1 = config.load_soil("toyoura-table1")
    p = feedforward_plan(ROVER, t1, np.deg2rad(5), 0.02)
    assert not np.any(p.reachable)
    assert all("no positive thrust" in m for m in p.messages)


def test_cached_result_is_the_same_object() -> None:
    a = feedforward_plan(ROVER, SOIL, np.deg2rad(7), 0.02)
    assert feedforward_plan(ROVER, SOIL, np.deg2rad(7), 0.02) is a
    with pytest.raises(ValueError):
        a.steering_rad[0] = 1.0  # read-only arrays: a cached plan cannot be corrupted


@pytest.mark.parametrize(
    "soil_name, deg, steer_max",
    [
        ("toyoura", 10.0, None),  # every wheel reachable (a drive's default)
        ("toyoura", -12.0, None),
        ("toyoura", 25.0, None),  # some wheels unreachable
        ("toyoura", 10.0, 5.0),  # none within a tight steering limit
        ("toyoura-dense", 18.0, None),
        ("toyoura-table1", 5.0, None),  # no positive thrust at all
        ("toyoura", 0.0, None),  # level: no steering needed
    ],
)
def test_the_coarse_check_gives_the_plans_verdict(
    soil_name: str, deg: float, steer_max: float | None
) -> None:
    """drive's preflight asks holds_straight_line instead of the whole plan: it must say what
    the plan says, wheel by wheel and word for word."""
    from rover_hil.control.feedforward import holds_straight_line

    rover = ROVER
    if steer_max is not None:
        rover = dataclasses.replace(
            ROVER, limits=dataclasses.replace(ROVER.limits, steering_max_deg=steer_max)
        )
    soil = config.load_soil(soil_name)
    plan = feedforward_plan(rover, soil, np.deg2rad(deg), 0.02)
    reachable, messages = holds_straight_line(rover, soil, np.deg2rad(deg))
    np.testing.assert_array_equal(reachable, plan.reachable)
    assert messages == plan.messages
