"""Normal loads on a slope and eq 6 required cornering forces."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rover_hil import config
from rover_hil.physics.loads import normal_loads, required_cornering_forces

ROVER = config.load().rover


@pytest.mark.parametrize("deg", [0.0, 5.0, 10.0, 20.0, -10.0])
@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.0])
def test_loads_sum_to_weight_cos_slope(deg: float, yaw: float) -> None:
    n = normal_loads(ROVER, np.deg2rad(deg), yaw)
    assert n.sum() == pytest.approx(ROVER.weight_n * np.cos(np.deg2rad(deg)), rel=1e-12)


def test_loads_shift_downhill_with_slope() -> None:
    prev = None
    for deg in (0.0, 5.0, 10.0, 15.0):
        n = normal_loads(ROVER, np.deg2rad(deg))
        right = n[2] + n[3]  # yaw 0: left uphill, right downhill
        if prev is not None:
            assert right > prev
        prev = right
    n = normal_loads(ROVER, np.deg2rad(10), yaw_rad=np.pi / 2)  # nose uphill: rear gains
    assert n[1] + n[2] > n[0] + n[3]


def test_loads_satisfy_moment_balance() -> None:
    ts, yaw = np.deg2rad(12), 0.4
    g, W = ROVER.geometry, ROVER.weight_n
    n = normal_loads(ROVER, ts, yaw)
    x = np.array([g.lf_m, -g.lr_m, -g.lr_m, g.lf_m])
    y = np.array([g.dL_m, g.dL_m, -g.dR_m, -g.dR_m])
    gx, gy = -W * np.sin(ts) * np.sin(yaw), -W * np.sin(ts) * np.cos(yaw)
    # Moments about the CG's ground projection: normals and weight (at height H) balance.
    # About the x axis: sum y_i N_i - H gy = 0; about the y axis: -sum x_i N_i + H gx = 0.
    assert np.sum(n * y) - g.H_m * gy == pytest.approx(0.0, abs=1e-9)
    assert np.sum(n * x) - g.H_m * gx == pytest.approx(0.0, abs=1e-9)


def test_eq6_against_hand_calculation() -> None:
    geom = dataclasses.replace(ROVER.geometry, lf_m=0.2, lr_m=0.25, dL_m=0.14, dR_m=0.16, H_m=0.1)
    rover = dataclasses.replace(ROVER, geometry=geom)
    ts = np.deg2rad(10)
    W = rover.weight_n
    dl = 0.14 * np.cos(ts) + 0.1 * np.sin(ts)
    dr = 0.16 * np.cos(ts) - 0.1 * np.sin(ts)
    ws = W * np.sin(ts)
    hand = [
        ws / ((1 + 0.2 / 0.25) * (1 + dl / dr)),
        ws / ((1 + 0.25 / 0.2) * (1 + dl / dr)),
        ws / ((1 + 0.25 / 0.2) * (1 + dr / dl)),
        ws / ((1 + 0.2 / 0.25) * (1 + dr / dl)),
    ]
    got = required_cornering_forces(rover, ts)
    np.testing.assert_allclose(got, hand, rtol=1e-12)
    assert got.sum() == pytest.approx(ws)  # eq 2


def test_paper_geometry_reproduces_tables_2_3_loads_roughly() -> None:
    # Geometry alone (H = 0.17 m) gives the paper's left/right split within ~1.5 N.
    n = normal_loads(ROVER, np.deg2rad(10))
    np.testing.assert_allclose(n, [25.3, 26.1, 41.0, 39.4], atol=2.0)


def test_negative_slope_mirrors() -> None:
    a = required_cornering_forces(ROVER, np.deg2rad(10))
    b = required_cornering_forces(ROVER, np.deg2rad(-10))
    # Right side uphill: left and right swap (FL<->FR, RL<->RR) and the force points to -y.
    np.testing.assert_allclose(b, -a[[3, 2, 1, 0]])
    n = normal_loads(ROVER, np.deg2rad(-10))
    np.testing.assert_allclose(n, normal_loads(ROVER, np.deg2rad(10))[[3, 2, 1, 0]])
