"""The field profile's plant-side error models (firmware_sim/field.py, plant tilt): each one's
statistics against its configured parameters, and determinism per seed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from firmware_sim import field
from firmware_sim.plant import PlantState, RoverPlant
from rover_hil.config import load
from rover_hil.lut_cache import load_or_build_table

CFG = load(overrides=["sim.profile=field"])
F = CFG.sim.field
assert F is not None


# ----------------------------------------------------------------------------- random fields
def _field_samples(length: float, points: np.ndarray, seeds: range) -> np.ndarray:
    """Values of one Gaussian field per seed (rows) at the given (x, y) points (columns)."""
    return np.array(
        [field.GaussianField(length, field.stream(s, 7))(points[:, 0], points[:, 1]) for s in seeds]
    )


def test_gaussian_field_has_unit_variance_and_its_stated_covariance() -> None:
    L = 0.2
    # Points at lags 0, L/2, L, 2L from the origin.
    lags = np.array([0.0, 0.5 * L, L, 2 * L])
    pts = np.column_stack([lags, np.zeros(4)])
    z = _field_samples(L, pts, range(3000))
    assert abs(z[:, 0].mean()) < 0.08  # standard error 1/sqrt(3000) = 0.018
    assert z[:, 0].var() == pytest.approx(1.0, rel=0.1)
    for k, lag in enumerate(lags[1:], start=1):
        r = np.corrcoef(z[:, 0], z[:, k])[0, 1]
        assert r == pytest.approx(math.exp(-(lag**2) / (2 * L**2)), abs=0.05), lag


def test_gaussian_field_one_realisation_is_gaussian_and_isotropic() -> None:
    """Within one realisation over an area many correlation lengths wide, the values are
    Gaussian with unit variance (the random-feature construction is not just right on
    average over seeds)."""
    g = field.GaussianField(0.05, field.stream(1, 7))
    x, y = np.meshgrid(np.linspace(0, 5, 200), np.linspace(0, 5, 200))
    z = g(x.ravel(), y.ravel())
    assert z.var() == pytest.approx(1.0, rel=0.15)
    kurt = np.mean((z - z.mean()) ** 4) / z.var() ** 2
    assert kurt == pytest.approx(3.0, abs=0.4)
    # isotropic: the gradient variance is the same along x and y, and 1 / L^2
    gx, gy = g.gradient(x.ravel(), y.ravel())
    assert gx.var() == pytest.approx(1 / 0.05**2, rel=0.2)
    assert gy.var() == pytest.approx(gx.var(), rel=0.2)


def test_gaussian_field_gradient_is_its_derivative_and_seeds_repeat() -> None:
    a = field.GaussianField(0.3, field.stream(5, 7))
    b = field.GaussianField(0.3, field.stream(5, 7))
    c = field.GaussianField(0.3, field.stream(6, 7))
    x, y, h = 0.37, -0.21, 1e-6
    gx, gy = a.gradient(x, y)
    assert gx == pytest.approx((a(x + h, y) - a(x - h, y)) / (2 * h), rel=1e-5)
    assert gy == pytest.approx((a(x, y + h) - a(x, y - h)) / (2 * h), rel=1e-5)
    assert a(x, y) == b(x, y) and a(x, y) != c(x, y)
    with pytest.raises(ValueError, match="correlation length"):
        field.GaussianField(0.0, field.stream(0, 7))


def test_gaussian_fields_together_are_each_fields_own_values_bit_for_bit() -> None:
    """contact() evaluates the packing and the terrain's two fields in one pass."""
    fields = [field.GaussianField(L, field.stream(s, 7)) for s, L in ((1, 0.3), (2, 0.05))]
    fields.append(field.GaussianField(2.0, field.stream(3, 9)))
    together = field.GaussianFields(fields)
    rng = np.random.default_rng(8)
    for n in (1, 4, 4, 9, 40):
        x, y = rng.uniform(-30, 30, n), rng.uniform(-30, 30, n)
        got = together(x, y)
        for i, f in enumerate(fields):
            assert np.ascontiguousarray(got[:, i]).tobytes() == f(x, y).tobytes()
    with pytest.raises(ValueError, match="as many features"):
        field.GaussianFields([fields[0], field.GaussianField(1.0, field.stream(0, 7), n=8)])


# ----------------------------------------------------------------------------- soil field
def test_soil_at_moves_each_parameter_by_its_configured_amount() -> None:
    m = F.soil_field
    base = CFG.sim_soil
    s = field.soil_at(base, m, 2.0)
    assert s.friction_angle_deg == pytest.approx(
        base.friction_angle_deg + 2 * m.friction_angle_deg_per_sigma
    )
    assert math.log(s.kx_m / base.kx_m) == pytest.approx(2 * m.kx_per_sigma)
    assert math.log(s.ky_m / base.ky_m) == pytest.approx(2 * m.ky_per_sigma)
    assert math.log(s.kphi / base.kphi) == pytest.approx(2 * m.kphi_per_sigma)
    assert math.log(s.density_kg_m3 / base.density_kg_m3) == pytest.approx(2 * m.density_per_sigma)
    assert field.soil_at(base, m, 0.0).kx_m == base.kx_m
    assert list(field.packing_levels(m)) == [-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0]


@pytest.fixture(scope="module")
def packed() -> field.PackedForceTable:
    wheel = CFG.rover.wheel
    return field.PackedForceTable.build(CFG.sim_soil, F.soil_field, wheel, 9.81)


def test_packed_table_is_each_levels_table_at_its_level_and_linear_between(packed) -> None:
    wheel = CFG.rover.wheel
    m = F.soil_field
    rng = np.random.default_rng(0)
    load_n = rng.uniform(5, 60, 50)
    s = rng.uniform(-1, 1, 50)
    beta = rng.uniform(-1.2, 1.2, 50)
    tables = {}
    for z in (-1.0, 0.0, 2.0):
        tables[z] = load_or_build_table(field.soil_at(CFG.sim_soil, m, z), wheel, 9.81)
        want = tables[z].evaluate(load_n, s, beta)
        got = packed.evaluate(load_n, s, beta, np.full(50, z))
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9)
    mid = packed.evaluate(load_n, s, beta, np.full(50, -0.25))
    lo, hi = tables[-1.0].evaluate(load_n, s, beta), tables[0.0].evaluate(load_n, s, beta)
    for g, a, b in zip(mid, lo, hi, strict=True):
        np.testing.assert_allclose(g, 0.25 * a + 0.75 * b, rtol=1e-9, atol=1e-9)
    # Beyond the levels the end table holds.
    far = packed.evaluate(load_n, s, beta, np.full(50, 9.0))
    end = packed.evaluate(load_n, s, beta, np.full(50, 3.0))
    np.testing.assert_array_equal(far[0], end[0])


def test_field_force_model_is_the_local_table_less_the_dig_in(packed) -> None:
    fm = field.FieldForceModel(packed)
    z = np.array([-1.0, 0.0, 0.5, 2.0])
    dig = np.array([1.0, 0.5, 0.0, 2.0])
    fm.set_wheels(z, dig)
    load_n, s, beta = np.full(12, 30.0), np.linspace(-0.5, 0.9, 12), np.linspace(-0.3, 0.3, 12)
    fx, fy, sink, torque = fm(load_n, s, beta)
    want = packed.evaluate(load_n, s, beta, np.tile(z, 3))
    np.testing.assert_allclose(fx, want[0] - np.tile(dig, 3))
    np.testing.assert_allclose(fy, want[1])
    np.testing.assert_allclose(torque, want[3])
    assert fm(load_n[:4], s[:4], beta[:4])[0] == pytest.approx(want[0][:4] - dig)


def test_dig_in_is_the_hegedus_wall_of_the_static_rut() -> None:
    soil = CFG.sim_soil
    wheel = CFG.rover.wheel
    h = np.array([0.0, 0.01])
    force, length = field.dig_in_wall(soil, wheel, h, 9.81)
    phi = math.radians(soil.friction_angle_deg)
    xc = math.radians(45) - phi / 2
    d1 = 1 / math.tan(xc) + math.tan(xc + phi)
    d2 = 1 / math.tan(xc) + (1 / math.tan(xc)) ** 2 / (1 / math.tan(phi))
    assert force[0] == 0.0 and length[0] == 0.0
    assert force[1] == pytest.approx(
        wheel.width_m * d1 * d2 * soil.density_kg_m3 * 9.81 * 0.01**2 / 2
    )
    r = wheel.radius_m
    assert length[1] == pytest.approx(r * math.sin(math.acos(1 - 0.01 / r)))


# ----------------------------------------------------------------------------- terrain
def test_terrain_height_has_the_configured_rms_and_the_plane_fits() -> None:
    t = field.Terrain(F.terrain, field.stream(3, field.TAG_TERRAIN))
    # 150 x 150 points over 20 m: 0.13 m apart, still ~6400 undulation lengths (0.25 m) of
    # sand (std within 0.3 % of 300 x 300's, at an eighth of the CPU).
    x, y = np.meshgrid(np.linspace(0, 20, 150), np.linspace(0, 20, 150))
    h = t.height(x.ravel(), y.ravel())
    want = math.hypot(F.terrain.undulation_rms_m, F.terrain.roughness_rms_m)
    assert h.std() == pytest.approx(want, rel=0.2)
    # The plane through four points of a plane is that plane.
    model = dataclasses.replace(F.terrain, roughness_rms_m=0.0, undulation_length_m=1e3)
    flat = field.Terrain(model, field.stream(3, field.TAG_TERRAIN))
    xw, yw = np.array([0.22, -0.22, -0.22, 0.22]), np.array([0.15, 0.15, -0.15, -0.15])
    h0, hx, hy, xc, yc = flat.plane(xw, yw)
    gx, gy = model.undulation_rms_m * flat._und.gradient(0.0, 0.0)
    assert (xc, yc) == (0.0, 0.0)
    assert h0 == pytest.approx(float(flat.height(0.0, 0.0)), abs=1e-9)
    assert hx == pytest.approx(gx, rel=1e-3) and hy == pytest.approx(gy, rel=1e-3)


def test_plant_feels_gravity_on_the_tilted_local_plane() -> None:
    """On level ground a bed rising along +x by 0.02 pulls a free body back along -x at
    g 0.02 / sqrt(1 + 0.02^2)."""
    zero = lambda w, s, b: (np.zeros_like(w), np.zeros_like(w), np.zeros_like(w), np.zeros_like(w))  # noqa: E731
    # Moving already: from rest the plant's low-speed globalisation limits the first steps.
    p = RoverPlant(CFG.rover, 0.0, zero, PlantState(vbx_m_s=0.5), params=CFG.sim.plant)
    p.set_surface_gradient(0.02, 0.0)
    for _ in range(100):
        p.step(0.01, np.zeros(4), np.zeros(4))
    v = p.body_velocity_world()
    assert v[0] - 0.5 == pytest.approx(-9.81 * 0.02 / math.sqrt(1 + 0.02**2) * 1.0, rel=1e-6)
    assert v[1] == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- drivetrain
def test_backlash_holds_until_the_play_is_taken_up_then_follows() -> None:
    w = math.radians(0.7)
    b = field.Backlash(w, np.zeros(1))
    assert b(np.array([0.0]))[0] == 0.0
    assert b(np.array([0.4 * w]))[0] == 0.0  # inside the play
    assert b(np.array([0.8 * w]))[0] == pytest.approx(0.3 * w)  # dragged at x - w/2
    back = b(np.array([0.0]))[0]  # reversing: held for the whole play, then dragged
    assert back == pytest.approx(0.3 * w)
    assert b(np.array([-0.5 * w]))[0] == pytest.approx(0.0)


def test_backlash_on_floats_is_ndarray_clip_bit_for_bit() -> None:
    """Backlash.follow writes ndarray.clip(out, x - w/2, x + w/2) out on floats: the same
    output on ties, signed zeros, NaN and infinities."""
    special = [0.0, -0.0, 1.0, -1.0, 0.25, -0.25, math.inf, -math.inf, math.nan, 1e-300]
    rng = np.random.default_rng(2)
    for half in (0.25, 0.0):
        x = np.array(special * len(special) + rng.normal(0, 1, 200).tolist())
        held = np.array([s for s in special for _ in special] + rng.normal(0, 1, 200).tolist())
        b = field.Backlash(2 * half, np.zeros(x.size))
        b.last = held.tolist()
        want = held.clip(x - half, x + half)
        assert np.array(b.follow(x.tolist())).tobytes() == want.tobytes()


def test_wheel_and_camera_errors_have_their_configured_spread_and_repeat_per_seed() -> None:
    offs = np.array([field.draw_wheel_errors(F.wheels, s)[0] for s in range(500)]).ravel()
    assert np.degrees(offs).std() == pytest.approx(F.wheels.steering_offset_sd_deg, rel=0.1)
    cams = [field.draw_camera_errors(CFG, s)[0] for s in range(500)]
    scale = np.array([c.scale for c in cams]) - 1
    yaw = np.degrees([c.mount_yaw_rad for c in cams])
    assert scale.std() == pytest.approx(F.camera.scale_error_sd, rel=0.1)
    assert yaw.std() == pytest.approx(F.camera.mount_yaw_sd_deg, rel=0.1)
    assert abs(scale.mean()) < 4 * F.camera.scale_error_sd / math.sqrt(500)
    c0 = cams[0]
    # The optics' FWHM is resolution_mm on the ground.
    fwhm_m = c0.psf_sigma_px * 2.3548 * CFG.sensors.camera.mm_per_px * 1e-3 * c0.scale
    assert fwhm_m == pytest.approx(F.camera.resolution_mm * 1e-3, rel=1e-3)
    assert field.draw_camera_errors(CFG, 0)[0] == c0 and cams[1] != c0
    assert np.array_equal(
        field.draw_wheel_errors(F.wheels, 3)[0], field.draw_wheel_errors(F.wheels, 3)[0]
    )


class _StubPlant:
    """What FieldRig.attitude/contact read from a plant."""

    def __init__(self, v: tuple[float, float], yaw: float) -> None:
        self.v = np.array(v)
        self.yaw = yaw

    def body_velocity_world(self) -> np.ndarray:
        return self.v

    def pose(self) -> tuple[float, float, float]:
        return 0.0, 0.0, self.yaw


def test_inclinometer_tilt_is_the_local_slope_plus_acceleration_over_g() -> None:
    rig = field.FieldRig(CFG, 0, slope_rad=math.radians(10))
    yaw = 0.3
    rig.plane = (0.0, 0.0, 0.0, 0.0, 0.0)
    still = _StubPlant((0.0, 0.0), yaw)
    roll, pitch = rig.attitude(still, 0.02)
    # On the nominal plane: the kinematics' roll/pitch (sin p = sin ts sin yaw, ...).
    assert math.sin(pitch) == pytest.approx(math.sin(math.radians(10)) * math.sin(yaw))
    assert math.sin(roll) == pytest.approx(math.sin(math.radians(10)) * math.cos(yaw))
    # Accelerating forward along the body x at 0.5 m/s^2 reads as nose-up pitch a / g.
    a = 0.5
    ahead = _StubPlant((a * 0.02 * math.cos(yaw), a * 0.02 * math.sin(yaw)), yaw)
    _, pitch_a = rig.attitude(ahead, 0.02)
    assert math.sin(pitch_a) - math.sin(pitch) == pytest.approx(a / 9.81, rel=1e-9)


class _RollingPlant(_StubPlant):
    """A plant stub rolling along x at 20 mm/s: what FieldRig.contact reads."""

    def __init__(self) -> None:
        super().__init__((0.02, 0.0), 0.0)
        self.x = 0.0
        self.gradient: tuple[float, float] | None = None

    def pose(self) -> tuple[float, float, float]:
        return self.x, 0.0, 0.0

    def normal_loads_n(self) -> np.ndarray:
        return np.array([26.0, 26.0, 39.0, 39.0])

    def wheel_velocities(self) -> tuple[np.ndarray, np.ndarray]:
        return np.full(4, 0.02), np.zeros(4)

    def set_surface_gradient(self, hx: float, hy: float) -> None:
        self.gradient = (hx, hy)


def test_field_rig_lugged_radius_offsets_play_and_fading_dig_in() -> None:
    rig = field.FieldRig(CFG, 2, slope_rad=math.radians(10))
    w = CFG.rover.wheel
    assert rig.wheel.radius_m == pytest.approx(
        w.radius_m + F.wheels.lug_engagement * w.lug_height_m
    )
    assert rig.rover.wheel.radius_m == rig.wheel.radius_m
    # Steering: the motor angle through the play plus this unit's offsets.
    motor = np.radians([5.0, -3.0, 0.0, 10.0])
    delta, rate = rig.drivetrain(motor, np.zeros(4), np.zeros(4))
    half = math.radians(F.wheels.steering_backlash_deg) / 2
    assert np.all(np.abs(delta - rig.steering_offset_rad - motor) <= half + 1e-15)
    assert np.all(rate == 0.0)
    # Wheels: standing while the motor takes up the play, then turning at its rate; a
    # reversal stands them again for the whole play.
    start = rig.drive_play.out.copy()
    turning = []
    for k in range(1, 80):
        _, rate = rig.drivetrain(motor, np.full(4, 0.3 * 0.005 * k), np.full(4, 0.3))
        turning.append(rate.copy())
    turning = np.array(turning)
    assert set(np.unique(turning)) <= {0.0, 0.3}
    first = np.argmax(turning > 0, axis=0)  # substep at which each gear engaged
    need = (start - (-half)) / (0.3 * 0.005)  # from where it sat to the far side of the play
    np.testing.assert_allclose(first + 1, np.ceil(need + 1e-9), atol=1)
    assert np.all(turning[-1] == 0.3)
    top = 0.3 * 0.005 * 79
    back = [
        rig.drivetrain(motor, np.full(4, top - 0.3 * 0.005 * k), np.full(4, -0.3))[1]
        for k in range(1, 40)
    ]
    still = int(np.sum(np.array(back)[:, 0] == 0.0))
    assert still == pytest.approx(2 * half / (0.3 * 0.005), abs=1)
    # Dig-in: the static rut's wall at the start, fading with the distance rolled.
    p = _RollingPlant()
    rig.contact(p, 0.02)
    dig0 = rig.force_model._dig3[:4].copy()
    assert np.all(dig0 > 0) and dig0[2] > dig0[0]  # the heavier downhill wheels sink deeper
    assert p.gradient is not None
    for _ in range(100):  # 100 x 0.4 mm
        p.x += 0.0004
        rig.contact(p, 0.02)
    fade = np.exp(-0.04 / (F.wheels.dig_in_contact_lengths * rig._dig_len))
    np.testing.assert_allclose(rig.force_model._dig3[:4], dig0 * fade, rtol=1e-9)
    again = field.FieldRig(CFG, 2, slope_rad=math.radians(10))
    assert np.array_equal(again.steering_offset_rad, rig.steering_offset_rad)
    assert again.packing(0.3, 0.1) == rig.packing(0.3, 0.1)
