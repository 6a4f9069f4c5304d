"""Terramechanics wheel model: physical properties (issue 3)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rover_hil import config
from rover_hil.physics.terramechanics import wheel_forces

CFG = config.load()
SOIL, WHEEL, G = CFG.soil, CFG.rover.wheel, CFG.rover.environment.gravity_m_s2
S = np.linspace(0.0, 1.0, 21)
B = np.deg2rad(np.arange(0.0, 29.0, 4.0))


def grid(load=29.8, soil=SOIL, **kw):
    return wheel_forces(load, S[None, :], B[:, None], soil, WHEEL, G, **kw)


def test_vertical_force_equals_load_at_solved_sinkage() -> None:
    loads = np.array([3.0, 15.0, 29.8, 60.0, 110.0])
    f = wheel_forces(loads[:, None], np.linspace(-1, 1, 9)[None, :], 0.3, SOIL, WHEEL, G)
    assert np.all(np.abs(f.fz / loads[:, None] - 1) < 1e-4)


def test_thrust_rises_with_slip_and_falls_with_slip_angle() -> None:
    f = grid()
    assert np.all(np.diff(f.thrust, axis=1) > 0)
    assert np.all(np.diff(f.thrust[:, :-1], axis=0) < 0)  # at s = 1 jy = 0: curves meet


def test_cornering_rises_with_slip_angle_and_falls_with_slip() -> None:
    f = grid()
    assert np.all(np.diff(f.cornering, axis=0) > 0)
    assert np.all(np.diff(f.cornering[1:, 10:], axis=1) < 0)  # the decrease at moderate-high s


def test_side_force_zero_at_zero_slip_angle_and_odd() -> None:
    s = np.linspace(-1, 1, 11)
    b = np.deg2rad([3.0, 10.0, 25.0, 60.0])[:, None]
    plus = wheel_forces(20.0, s, b, SOIL, WHEEL, G)
    minus = wheel_forces(20.0, s, -b, SOIL, WHEEL, G)
    zero = wheel_forces(20.0, s, 0.0, SOIL, WHEEL, G)
    np.testing.assert_array_equal(zero.fy, 0.0)
    np.testing.assert_allclose(minus.fy, -plus.fy, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(minus.cornering, -plus.cornering, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(minus.fx, plus.fx, rtol=1e-12)
    assert np.all(plus.fy > 0)


def test_quadrature_converges_as_points_double() -> None:
    ref = wheel_forces(30.0, np.array([-0.5, 0.1, 0.6]), 0.3, SOIL, WHEEL, G, n_points=256)
    errs = []
    for n in (4, 8, 16, 32):
        f = wheel_forces(30.0, np.array([-0.5, 0.1, 0.6]), 0.3, SOIL, WHEEL, G, n_points=n)
        errs.append(max(np.max(np.abs(f.fx - ref.fx)), np.max(np.abs(f.fy - ref.fy))))
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False))
    assert errs[-1] < 1e-4


def test_sinkage_grows_with_load() -> None:
    loads = np.linspace(2, 100, 30)
    f = wheel_forces(loads, 0.3, 0.1, SOIL, WHEEL, G)
    assert np.all(np.diff(f.sinkage_m) > 0)
    assert np.all(f.sinkage_m < WHEEL.radius_m)


def test_braking_gives_negative_drawbar_pull_and_torque() -> None:
    f = wheel_forces(30.0, np.array([-1.0, -0.5]), 0.0, SOIL, WHEEL, G)
    assert np.all(f.fx < 0) and np.all(f.torque_nm < 0)
    d = wheel_forces(30.0, 0.8, 0.0, SOIL, WHEEL, G)
    assert d.torque_nm > 0


def test_zero_and_excessive_load() -> None:
    f = wheel_forces(np.array([0.0, -5.0]), 0.3, 0.2, SOIL, WHEEL, G)
    for a in (f.fx, f.fy, f.fz, f.sinkage_m, f.torque_nm):
        np.testing.assert_array_equal(a, 0.0)
    big = wheel_forces(1e7, 0.3, 0.2, SOIL, WHEEL, G)  # cannot be carried: sunk to the axle
    assert big.sinkage_m == pytest.approx(WHEEL.radius_m) and big.fz < 1e7


def test_table1_has_negative_drawbar_pull_at_every_slip() -> None:
    t1 = config.load_soil("toyoura-table1")
    f = wheel_forces(29.8, np.linspace(-1, 1, 41), 0.0, t1, WHEEL, G)
    assert np.all(f.fx < 0)


def test_stiffer_shear_modulus_gives_more_thrust() -> None:
    soft = dataclasses.replace(SOIL, kx_m=SOIL.kx_m * 3)
    assert np.all(grid().thrust[:, 1:] > grid(soil=soft).thrust[:, 1:])


def test_slip_angle_dependent_moduli_used() -> None:
    dep = dataclasses.replace(SOIL, ky_per_rad=2.0)
    a = wheel_forces(30.0, 0.3, 0.4, SOIL, WHEEL, G)
    b = wheel_forces(30.0, 0.3, 0.4, dep, WHEEL, G)
    assert b.fy < a.fy  # a larger ky mobilises less lateral shear
    np.testing.assert_allclose(b.fx, a.fx)


def test_thrust_cornering_are_eqs_1_and_3() -> None:
    f = grid()
    cb, sb = np.cos(B)[:, None], np.sin(B)[:, None]
    np.testing.assert_allclose(f.thrust, f.fx * cb - f.fy * sb)
    np.testing.assert_allclose(f.cornering, f.fx * sb + f.fy * cb)
