"""Soil fitting: recovers known parameters; the CLI writes a loadable, documented soil."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from rover_hil import cli, config
from rover_hil.physics import soil_fit
from rover_hil.physics.terramechanics import wheel_forces

CFG = config.load()
WHEEL, G = CFG.rover.wheel, CFG.rover.environment.gravity_m_s2
TRUE = dataclasses.replace(CFG.soil, kx_m=0.018, ky_m=0.009)
NOISE_N = 0.05


def _samples(n: int = 60, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w, s, b = rng.uniform(15, 45, n), rng.uniform(-0.3, 0.9, n), rng.uniform(-0.5, 0.5, n)
    f = wheel_forces(w, s, b, TRUE, WHEEL, G)
    return np.stack(
        [w, s, b, f.fx + rng.normal(0, NOISE_N, n), f.fy + rng.normal(0, NOISE_N, n)], axis=1
    )


def test_fit_recovers_known_parameters_from_noisy_samples() -> None:
    data = _samples()
    start = dataclasses.replace(TRUE, kx_m=0.05, ky_m=0.03)
    res = soil_fit.fit_soil(
        start,
        WHEEL,
        G,
        ["kx_m", "ky_m"],
        lambda s: soil_fit.sample_residuals(s, WHEEL, G, data, NOISE_N),
        scale_by_chi2=False,
    )
    assert res.success
    for name, true in (("kx_m", 0.018), ("ky_m", 0.009)):
        k = res.names.index(name)
        assert abs(res.values[k] - true) < max(4 * res.sigmas[k], 1e-9)
        assert abs(res.values[k] / true - 1) < 0.05
    # Reduced chi-square near 1 when sigma is the true noise.
    assert 0.6 < res.chi2 / res.dof < 1.5


def test_steering_targets_of_a_known_soil_are_reproduced() -> None:
    loads, need = np.array([26.0, 39.0]), np.array([4.6, 6.9])
    beta, slip = soil_fit.steering_for(CFG.soil, WHEEL, G, loads, need)
    assert np.all(np.isfinite(beta))
    f = wheel_forces(loads, slip, -beta, CFG.soil, WHEEL, G)
    np.testing.assert_allclose(f.thrust, 0, atol=0.05)
    np.testing.assert_allclose(-f.cornering, need, atol=0.05)


def test_unknown_parameter_rejected() -> None:
    with pytest.raises(ValueError, match="cannot fit"):
        soil_fit.fit_soil(TRUE, WHEEL, G, ["mass"], lambda s: [])


def test_cli_fit_writes_soil_that_records_its_fit(tmp_path: Path, capsys) -> None:
    data = _samples(40, seed=1)
    csv = tmp_path / "samples.csv"
    rows = ["load_n,slip_ratio,slip_angle_deg,fx_n,fy_n"] + [
        f"{r[0]},{r[1]},{np.rad2deg(r[2])},{r[3]},{r[4]}" for r in data
    ]
    csv.write_text("\n".join(rows) + "\n")
    out = tmp_path / "fitted.yaml"
    rc = cli.main(
        [
            "soil",
            "fit",
            "--samples",
            str(csv),
            "--base",
            "toyoura",
            "--name",
            "synthetic",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "kx_m" in text and "+-" in text and "chi2" in text
    soil = config.load_soil(str(out))
    assert soil.name == "synthetic"
    assert soil.kx_m == pytest.approx(0.018, rel=0.05)
    assert soil.fit["fitted_to"]["rows"] == 40
    assert len(soil.fit["residuals"]) == 80
    assert yaml.safe_load(out.read_text())["fit"]["method"].startswith("scipy")


def test_cli_bad_inputs_exit_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("load_n,slip_ratio\n1,2\n")
    assert cli.main(["soil", "fit", "--samples", str(bad)]) == 2
    assert "missing column" in capsys.readouterr().err
    t = tmp_path / "t.yaml"
    t.write_text("steering:\n  - {what: x, load_n: 30}\n")
    assert cli.main(["soil", "fit", "--targets", str(t)]) == 2
    assert "steering[0].required_cornering_n: missing key" in capsys.readouterr().err
    assert cli.main(["soil", "fit", "--samples", str(bad), "--params", "mass"]) == 2


def test_shipped_toyoura_records_its_targets_and_residuals() -> None:
    soil = config.load_soil("toyoura")
    assert soil.fit["fitted_to"]["targets"].endswith("toyoura-paper.yaml")
    assert soil.fit["base_soil"] == "toyoura-table1"
    assert {r["what"] for r in soil.fit["residuals"]} >= {"Table 3 wheel 4", "Table 2 wheel 1"}
    t1 = config.load_soil("toyoura-table1")
    changed = {
        f.name
        for f in dataclasses.fields(soil)
        if f.name not in ("name", "fit") and getattr(soil, f.name) != getattr(t1, f.name)
    }
    assert changed <= set(soil.fit["parameters"])  # only what was fitted differs from Table 1
