"""Wheel-force lookup table and its disk cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rover_hil import config, lut_cache
from rover_hil.physics.lut import WheelForceTable, outside_load_range
from rover_hil.physics.terramechanics import wheel_forces

CFG = config.load()
SOIL, WHEEL, G = CFG.soil, CFG.rover.wheel, CFG.rover.environment.gravity_m_s2


@pytest.fixture(scope="module")
def table() -> WheelForceTable:
    return WheelForceTable.build(SOIL, WHEEL, G)


def test_within_one_percent_of_direct_model(table: WheelForceTable) -> None:
    # Error measured against the force scale of the wheel (its load) for forces and torque/r,
    # and relative for sinkage. |beta| <= 60 deg: near s = 1 and beta = 90 deg the model
    # itself is singular (jy ~ (1 - s) tan beta), see docs/terramechanics.md.
    rng = np.random.default_rng(3)
    n = 3000
    w, s, b = rng.uniform(5, 100, n), rng.uniform(-1, 1, n), rng.uniform(-1.047, 1.047, n)
    ref = wheel_forces(w, s, b, SOIL, WHEEL, G)
    got = table.evaluate(w, s, b)
    assert np.max(np.abs(got.fx - ref.fx) / w) < 0.01
    assert np.max(np.abs(got.fy - ref.fy) / w) < 0.01
    assert np.max(np.abs(got.torque_nm - ref.torque_nm) / WHEEL.radius_m / w) < 0.01
    assert np.max(np.abs(got.sinkage_m / ref.sinkage_m - 1)) < 0.01


def test_odd_in_beta_and_zero_at_zero_load(table: WheelForceTable) -> None:
    s = np.linspace(-1, 1, 7)
    a, b = table.evaluate(30.0, s, 0.3), table.evaluate(30.0, s, -0.3)
    np.testing.assert_allclose(b.fy, -a.fy)
    np.testing.assert_allclose(b.fx, a.fx)
    np.testing.assert_array_equal(table.evaluate(30.0, s, 0.0).fy, 0.0)
    z = table.evaluate(np.array([0.0, -3.0]), 0.4, 0.2)
    for q in z:
        np.testing.assert_array_equal(q, 0.0)


def test_outside_load_range_is_continuous(table: WheelForceTable) -> None:
    lo, hi = table.load_lo, table.load_hi
    for edge in (lo, hi):
        a = table.evaluate(edge * (1 - 1e-9), 0.4, 0.2)
        b = table.evaluate(edge * (1 + 1e-9), 0.4, 0.2)
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-6)
    half = table.evaluate(lo / 2, 0.4, 0.2)
    full = table.evaluate(lo, 0.4, 0.2)
    assert half.fx == pytest.approx(full.fx / 2)
    at_hi = table.evaluate(hi, 0.4, 0.2)
    assert table.evaluate(2 * hi, 0.4, 0.2).sinkage_m == pytest.approx(at_hi.sinkage_m)
    assert table.evaluate(2 * hi, 0.4, 0.2).fx == pytest.approx(2 * at_hi.fx)


def test_outside_load_range_on_few_loads_is_the_general_path_bit_for_bit() -> None:
    """The plant's 12 states take a shortcut when every load is inside [lo, hi]; loads
    outside it, NaN or infinite, take the general path. Either way the rows equal, bit for
    bit, those of the same loads in a batch too long for the shortcut."""
    rng = np.random.default_rng(4)
    lo, hi = 2.0, 120.0
    cases = [rng.uniform(lo, hi, 12), np.full(12, lo), np.full(12, hi), rng.uniform(0, 200, 12)]
    cases += [np.where(np.arange(12) == 5, v, 30.0) for v in (np.nan, np.inf, -1.0, 0.0)]
    for load in cases:
        out = rng.normal(0, 50, (4, 12))
        beta = rng.normal(0, 0.3, 12)
        few, many = out.copy(), np.tile(out, 8)
        with np.errstate(invalid="ignore"):  # an infinite load: inf / inf in the sinkage
            outside_load_range(few, load, beta, lo, hi)
            outside_load_range(many, np.tile(load, 8), np.tile(beta, 8), lo, hi)
        assert few.tobytes() == np.ascontiguousarray(many[:, :12]).tobytes(), load


def test_broadcasting_shapes(table: WheelForceTable) -> None:
    out = table.evaluate(np.full((2, 1), 30.0), np.linspace(0, 1, 5), 0.1)
    assert out.fx.shape == (2, 5)
    assert table.evaluate(30.0, 0.2, 0.1).fx.shape == ()


def test_round_trip_arrays(table: WheelForceTable) -> None:
    t2 = WheelForceTable.from_arrays(table.to_arrays())
    np.testing.assert_array_equal(t2.values, table.values)


def test_cache_hit_key_and_corrupt_file(tmp_path: Path, table: WheelForceTable) -> None:
    t1 = lut_cache.load_or_build_table(SOIL, WHEEL, G, cache_dir=tmp_path)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    np.testing.assert_allclose(t1.values, table.values)
    t2 = lut_cache.load_or_build_table(SOIL, WHEEL, G, cache_dir=tmp_path)
    np.testing.assert_array_equal(t2.values, t1.values)
    files[0].write_bytes(b"not a zip file")  # corrupt: rebuilt, not fatal
    t3 = lut_cache.load_or_build_table(SOIL, WHEEL, G, cache_dir=tmp_path)
    np.testing.assert_array_equal(t3.values, t1.values)
    assert np.load(files[0])["values"].shape == t1.values.shape


def test_cache_key_changes_with_every_parameter() -> None:
    import dataclasses

    k0 = lut_cache.table_key(SOIL, WHEEL, G)
    assert lut_cache.table_key(dataclasses.replace(SOIL, ky_m=SOIL.ky_m * 1.01), WHEEL, G) != k0
    assert lut_cache.table_key(SOIL, dataclasses.replace(WHEEL, radius_m=0.06), G) != k0
    assert lut_cache.table_key(SOIL, WHEEL, 1.62) != k0
    assert lut_cache.table_key(dataclasses.replace(SOIL, fit=None), WHEEL, G) == k0
