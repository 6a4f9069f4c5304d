"""The rover plant (firmware_sim/plant.py): physics sanity on flat ground and slopes, low-speed
behaviour, the stuck-wheel fault, robustness. Every physics test runs with a simple analytic
wheel model written here AND with the real terramechanics lookup table (soil toyoura)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from firmware_sim.plant import PlantState, RoverPlant
from rover_hil import config
from rover_hil.lut_cache import load_or_build_table
from rover_hil.physics import kinematics, loads

CFG = config.load()
ROVER = CFG.rover
R_WHEEL = ROVER.wheel.radius_m
DEG = math.pi / 180


def analytic_model(load, s, beta):
    """A physically sensible stand-in for the terramechanics model: traction saturating in
    slip ratio, a rolling resistance, a side force saturating in |tan beta| and vanishing at
    full slip (as the Ishigami model's lateral shear does), torque from the traction."""
    mu, crr, a, b = 0.6, 0.15, 0.15, 0.2
    trac = np.sign(s) * mu * (1 - np.exp(-np.abs(s) / a))
    fx = load * (trac - crr)
    fy = load * mu * np.sign(beta) * (1 - np.exp(-np.abs(np.tan(beta)) / b)) * (1 - 0.7 * np.abs(s))
    return fx, fy, 0.01 * (load / 30) ** 0.6, R_WHEEL * load * trac


@pytest.fixture(scope="module")
def table_model():
    soil = config.load_soil("toyoura")
    return load_or_build_table(soil, ROVER.wheel, ROVER.environment.gravity_m_s2).evaluate


@pytest.fixture(params=["analytic", "table"])
def model(request, table_model):
    return analytic_model if request.param == "analytic" else table_model


def run(plant: RoverPlant, t_s: float, delta, rate, dt: float = 0.02) -> None:
    d, w = np.broadcast_to(delta, (4,)).astype(float), np.broadcast_to(rate, (4,)).astype(float)
    for _ in range(round(t_s / dt)):
        plant.step(dt, d, w)


def equilibrium_slip(model, load: float) -> float:
    """Slip ratio at which the model's drawbar pull is zero (straight, beta = 0)."""
    f = lambda s: float(model(np.array([load]), np.array([s]), np.array([0.0]))[0][0])  # noqa: E731
    return brentq(f, 1e-6, 1.0)


# --------------------------------------------------------------------------- model interface
def test_force_model_sees_the_papers_slips_with_the_mirror_for_reversing() -> None:
    seen = {}

    def recording(load, s, beta):
        if not seen:  # the first iterate: the velocities of the initial state
            seen["s"], seen["beta"] = s[:4].copy(), beta[:4].copy()
        return analytic_model(load, s, beta)

    rng = np.random.default_rng(3)
    plant = RoverPlant(
        ROVER, 0.0, recording, state=PlantState(vbx_m_s=0.01, vby_m_s=-0.004, yaw_rate_rad_s=0.05)
    )
    delta = rng.uniform(-0.5, 0.5, 4)
    rates = np.array([0.3, -0.2, 0.0, 0.1])
    plant._set_inputs(delta, R_WHEEL * rates)  # the velocities the first iterate evaluates
    vx, vy = plant.wheel_velocities()
    plant.step(0.005, delta, rates)
    eps = CFG.sim.plant.force_low_speed_m_s
    rw = R_WHEEL * rates
    np.testing.assert_allclose(seen["s"], kinematics.slip_ratio(rw, vx, eps), atol=1e-12)
    # A wheel whose dominant speed is backwards is evaluated turned by 180 deg: beta of (-v).
    sign = np.where(np.where(np.abs(rw) >= np.abs(vx), rw, vx) < 0, -1.0, 1.0)
    np.testing.assert_allclose(
        seen["beta"], kinematics.slip_angle(np.abs(vx), sign * vy, eps), atol=1e-12
    )


# --------------------------------------------------------------------------- loads
@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, 90.0, -135.0])
def test_loads_at_rest_are_the_static_moment_balance(yaw_deg: float, table_model) -> None:
    slope = 10 * DEG
    plant = RoverPlant(ROVER, slope, table_model, state=PlantState(yaw_rad=yaw_deg * DEG))
    expected = loads.normal_loads(ROVER, slope, yaw_deg * DEG)
    np.testing.assert_allclose(plant.normal_loads_n(), expected, rtol=1e-9)
    run(plant, 1.0, 0.0, 0.0)  # held by the locked wheels: the balance still holds
    np.testing.assert_allclose(plant.normal_loads_n(), expected, rtol=0.01)
    assert plant.normal_loads_n().sum() == pytest.approx(ROVER.weight_n * math.cos(slope))


def test_acceleration_loads_the_rear_axle(model) -> None:
    plant = RoverPlant(ROVER, 0.0, model)
    plant.step(0.005, np.zeros(4), np.full(4, 2.0))  # wheels spun up from rest: thrust
    n = plant.normal_loads_n()
    assert n[1] + n[2] > n[0] + n[3] + 1.0
    assert n.sum() == pytest.approx(ROVER.weight_n)


# --------------------------------------------------------------------------- straight driving
def test_flat_ground_straight_at_r_w_one_minus_s(model) -> None:
    w = 0.3
    plant = RoverPlant(ROVER, 0.0, model)
    run(plant, 6.0, 0.0, w)
    st = plant.state
    s_eq = equilibrium_slip(model, ROVER.weight_n / 4)
    assert 0.0 < s_eq < 1.0
    assert st.vbx_m_s == pytest.approx(R_WHEEL * w * (1 - s_eq), rel=0.01)
    assert abs(st.vby_m_s) < 1e-5 and abs(st.yaw_rad) < 1e-4 and abs(st.y_m) < 1e-4
    s, beta = plant.wheel_slips()
    np.testing.assert_allclose(s, s_eq, atol=0.01)
    # Consistency with the plant's own reported slips: v = r w (1 - s) for a driving wheel.
    np.testing.assert_allclose(st.vbx_m_s, R_WHEEL * w * (1 - s), rtol=1e-3)
    assert np.abs(beta).max() < 0.01
    assert st.x_m == pytest.approx(6.0 * st.vbx_m_s, rel=0.05)  # it got there and went on


def test_ten_degree_slope_straight_wheels_slide_downhill(model) -> None:
    plant = RoverPlant(ROVER, 10 * DEG, model)
    run(plant, 8.0, 0.0, 0.3)
    st = plant.state
    assert st.x_m > 0.03  # moves forward along the level line
    assert st.y_m < -0.003  # and slides down the slope
    assert st.vby_m_s < 0
    _, beta = plant.wheel_slips()
    assert (beta < 0).all()  # every wheel sees a downhill (negative) slip angle


def test_positive_steering_pushes_uphill(model) -> None:
    ys = {}
    for d in (0.0, 10 * DEG):
        plant = RoverPlant(ROVER, 10 * DEG, model)
        run(plant, 6.0, d, 0.3)
        ys[d] = plant.state.y_m
    assert ys[10 * DEG] > ys[0.0] + 0.005


# --------------------------------------------------------------------------- low speed
def test_at_rest_on_flat_ground_stays_exactly_at_rest(model) -> None:
    plant = RoverPlant(ROVER, 0.0, model)
    run(plant, 3.0, 0.0, 0.0)
    st = plant.state
    assert max(abs(v) for v in (st.x_m, st.y_m, st.yaw_rad, st.vbx_m_s, st.vby_m_s)) < 1e-12


@pytest.mark.parametrize("slope_deg,yaw_deg", [(5.0, 0.0), (5.0, 90.0), (10.0, 0.0), (10.0, 45.0)])
def test_locked_wheels_hold_on_a_slope_without_chatter(model, slope_deg, yaw_deg) -> None:
    """Within friction (side friction at yaw 0, braking at yaw 90, both at 45) the rover holds:
    the regularised forces let it creep at well under a millimetre per ten seconds."""
    plant = RoverPlant(ROVER, slope_deg * DEG, model, state=PlantState(yaw_rad=yaw_deg * DEG))
    speeds = []
    for _ in range(250):  # 5 s
        plant.step(0.02, np.zeros(4), np.zeros(4))
        speeds.append(plant.body_velocity_world())
    st = plant.state
    assert math.hypot(st.x_m, st.y_m) < 5e-4
    assert abs(st.yaw_rad - yaw_deg * DEG) < 1e-3
    v = np.array(speeds[50:])
    assert np.abs(v).max() < 1e-4
    # No chatter: the creep velocity settles; it does not flip sign sample to sample.
    assert np.abs(np.diff(v, axis=0)).max() < 1e-6


def test_a_moving_rover_with_locked_wheels_stops_and_kinetic_energy_only_falls(model) -> None:
    plant = RoverPlant(
        ROVER, 0.0, model, state=PlantState(vbx_m_s=0.05, vby_m_s=0.02, yaw_rate_rad_s=0.2)
    )
    g = ROVER.geometry
    energies = []
    for _ in range(200):
        plant.step(0.005, np.zeros(4), np.zeros(4))
        st = plant.state
        energies.append(
            0.5 * g.mass_kg * (st.vbx_m_s**2 + st.vby_m_s**2)
            + 0.5 * g.yaw_inertia_kg_m2 * st.yaw_rate_rad_s**2
        )
    assert np.diff(energies).max() <= 1e-12
    assert energies[-1] < 1e-10


# --------------------------------------------------------------------------- turning
@pytest.mark.parametrize("radius_m", [0.6, -0.8])
def test_tight_turn_at_low_speed_matches_kinematic_radius(model, radius_m: float) -> None:
    """Four-wheel steering about the point (0, R) of the body frame: wheel i steered
    perpendicular to the line to that centre, wheel rate proportional to its distance."""
    r = kinematics.wheel_offsets_body(ROVER.geometry)
    sgn = math.copysign(1.0, radius_m)
    delta = np.arctan2(sgn * r[:, 0], abs(radius_m) - sgn * r[:, 1])
    dist = np.hypot(r[:, 0], radius_m - r[:, 1])
    omega = 0.02 / abs(radius_m)  # 20 mm/s at the CG, the paper's speed
    rates = omega * dist / R_WHEEL
    plant = RoverPlant(ROVER, 0.0, model)
    run(plant, 3.0, delta, rates)  # settle
    pts = []
    for _ in range(100):
        plant.step(0.1, delta, rates)
        pts.append(plant.pose()[:2])
    st = plant.state
    speed = math.hypot(st.vbx_m_s, st.vby_m_s)
    assert st.yaw_rate_rad_s * radius_m > 0  # turns toward the centre's side
    assert speed / abs(st.yaw_rate_rad_s) == pytest.approx(abs(radius_m), rel=0.03)
    # The CG path is a circle of that radius (algebraic circle fit of the positions).
    p = np.array(pts)
    a = np.column_stack([2 * p, np.ones(len(p))])
    cx, cy, c0 = np.linalg.lstsq(a, (p**2).sum(1), rcond=None)[0]
    assert math.sqrt(c0 + cx**2 + cy**2) == pytest.approx(abs(radius_m), rel=0.03)
    assert abs(st.vby_m_s) < 0.1 * speed  # low speed: little sideslip at the CG


# --------------------------------------------------------------------------- faults, robustness
def test_stuck_wheel_is_locked_drags_and_yaws_the_rover(model) -> None:
    plant = RoverPlant(ROVER, 0.0, model)
    run(plant, 2.0, 0.0, 0.3)
    v_free = plant.state.vbx_m_s
    s_free = plant.wheel_slips()[0]
    plant.set_wheel_stuck(0, True)  # wheel 1, front-left
    run(plant, 3.0, 0.0, 0.3)
    s, _ = plant.wheel_slips()
    vx, _ = plant.wheel_velocities()
    # The locked rim drags (braking slip, -1 once its hub moves faster than the slip
    # definitions' 1 mm/s); the driven wheels slip more and the rover slows down.
    assert s[0] < 0 and (vx[0] < 1e-3 or s[0] == pytest.approx(-1.0))
    assert (s[1:] > s_free[1:] + 0.05).all()
    assert plant.state.vbx_m_s < 0.9 * v_free
    assert plant.state.yaw_rad > 0.005  # the drag on the left side turns the rover left
    assert plant.wheel_stuck.tolist() == [True, False, False, False]
    plant.set_wheel_stuck(0, False)
    assert not plant.wheel_stuck.any()
    with pytest.raises(ValueError, match="stuck wheel index"):
        plant.set_wheel_stuck(4, True)


def test_random_commands_on_a_slope_stay_finite_and_bounded(model) -> None:
    rng = np.random.default_rng(20090)
    plant = RoverPlant(ROVER, 10 * DEG, model)
    lim = ROVER.limits
    vmax = 0.0
    for _ in range(40):  # 4 s of commands changing every 0.1 s
        delta = rng.uniform(-1, 1, 4) * lim.steering_max_deg * DEG
        rates = rng.uniform(-1, 1, 4) * lim.wheel_rate_max_rad_s
        if rng.random() < 0.2:
            rates[:] = 0.0
        for _ in range(5):
            plant.step(0.02, delta, rates)
            st = plant.state
            vals = np.array([st.x_m, st.y_m, st.yaw_rad, st.vbx_m_s, st.vby_m_s, st.yaw_rate_rad_s])
            assert np.isfinite(vals).all()
            assert np.isfinite(plant.normal_loads_n()).all()
            assert np.isfinite(plant.wheel_load_torques()).all()
            vmax = max(vmax, math.hypot(st.vbx_m_s, st.vby_m_s))
            assert abs(st.yaw_rate_rad_s) < 5.0
    # Wheels push at most at their rim speed; gravity cannot run away with a 10 deg slope.
    assert vmax < 1.5 * R_WHEEL * lim.wheel_rate_max_rad_s


def test_deterministic_and_substep_split(table_model) -> None:
    def go(dt: float) -> PlantState:
        plant = RoverPlant(ROVER, 10 * DEG, table_model)
        run(plant, 2.0, np.array([0.1, 0.05, -0.05, 0.1]), np.array([0.3, 0.25, 0.3, 0.35]), dt)
        return plant.state

    assert go(0.02) == go(0.02)  # bit for bit
    a, b = go(0.02), go(0.005)
    assert a.x_m == pytest.approx(b.x_m, abs=1e-5) and a.y_m == pytest.approx(b.y_m, abs=1e-5)


def test_outputs_and_bad_input(table_model) -> None:
    plant = RoverPlant(ROVER, 10 * DEG, table_model, state=PlantState(yaw_rad=0.0))
    roll, pitch = plant.roll_pitch()
    assert roll == pytest.approx(10 * DEG) and pitch == pytest.approx(0.0)
    run(plant, 1.0, 0.0, 0.3)
    # Forces in the body frame balance gravity's pull down the slope (steady sliding).
    f = plant.wheel_forces_body().sum(0)
    assert f[1] == pytest.approx(ROVER.weight_n * math.sin(10 * DEG), rel=0.02)
    assert (plant.wheel_load_torques() > 0).all()  # driving wheels: soil resists rotation
    with pytest.raises(ValueError, match="steering_rad"):
        plant.step(0.02, np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="wheel_rate_rad_s"):
        plant.step(0.02, np.zeros(4), np.array([0, 0, np.nan, 0]))
    with pytest.raises(ValueError, match="dt"):
        plant.step(-1.0, np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="step_s"):
        RoverPlant(ROVER, 0.0, table_model, step_s=0.01)
