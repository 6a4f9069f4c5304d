"""Benchmark of firmware_sim.plant.RoverPlant: microseconds per 5 ms substep.

Prints, all measured in this same run (the machine's speed and load cancel in the ratios):
  baseline  a trivial integrator of the same rigid body with zero wheel forces (numpy twist,
            gravity and Coriolis terms, semi-implicit Euler of the pose): the floor of any
            Python+numpy plant
  table     one evaluation of the wheel-force lookup table on 12 wheel states (what the plant
            asks per Newton iterate)
  plant/0   the plant with a zero force model on flat ground (its own work, no table)
  plant     the plant with the real table (soil toyoura), per scenario
  simrig    the plant as firmware_sim.simulator.SimRig drives it: one step() per 5 ms substep
            with wheel rates that change every substep (the motor model's), so every substep
            rebuilds its Jacobian (12 wheel states), plus the per-SYNC outputs the rig reads
            (state, slips, CG velocity, torques)
  field     the same with the field profile's plant side (firmware_sim.field.FieldRig, the
            default sim.profile of `rover-hil drive`): the packed soil tables, once per SYNC
            the contact (packing and terrain under the wheels, dig-in), every substep the
            drivetrain (backlash), and the inclinometers' attitude; per 20 ms SYNC
and the real-time factor step_s / (time per substep). Times are the thread's CPU time
(time.thread_time), so the figures hold on a loaded host.
Usage: .venv/bin/python tools/bench_plant.py
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from firmware_sim.plant import PlantState, RoverPlant  # noqa: E402
from rover_hil import (
    config,  # noqa: E402
    sections,
)
from rover_hil.lut_cache import load_or_build_table  # noqa: E402

SUBSTEPS = 10_000  # 50 s of rover time at 5 ms: one accelerated run
# The plant is pure CPU in one thread: its thread's CPU time is its cost, and unlike the wall
# clock it does not count the time a busy host (load 10+ on 2 cores) leaves it waiting.
_clock = time.thread_time
SYNC_S = 0.02


def baseline(rover: sections.RoverConfig, slope: float, n: int) -> float:
    m, iz = rover.geometry.mass_kg, rover.geometry.yaw_inertia_kg_m2
    w_sin = rover.weight_n * math.sin(slope)
    q = np.zeros(3)
    x = y = yaw = 0.0
    dt = 0.005
    t0 = _clock()
    for _ in range(n):
        f = np.zeros(3)  # zero wheel forces
        vbx, vby, w = q.tolist()
        g = np.array([-w_sin * math.sin(yaw), -w_sin * math.cos(yaw), 0.0])
        cor = np.array([m * w * vby, -m * w * vbx, 0.0])
        q = q + dt * (f + g + cor) / np.array([m, m, iz])
        vbx, vby, w = q.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        x += dt * (c * vbx - s * vby)
        y += dt * (s * vbx + c * vby)
        yaw += dt * w
    return (_clock() - t0) / n


def time_plant(plant: RoverPlant, n: int, delta: np.ndarray, rates: np.ndarray) -> tuple:
    steps = n // 4
    its = 0
    t0 = _clock()
    for _ in range(steps):
        plant.step(SYNC_S, delta, rates)
        its += plant.newton_iterations
    return (_clock() - t0) / (steps * 4), its / steps


def time_simrig(plant: RoverPlant, n: int, delta: np.ndarray, rates: np.ndarray) -> float:
    """us per substep of SimRig._on_sync's plant calls (module docstring)."""
    h = SYNC_S / 4
    # Rates as a velocity loop leaves them: a little different every substep.
    varied = [rates * (1.0 + 1e-3 * math.sin(k)) for k in range(40)]
    t0 = _clock()
    for k in range(n // 4):
        for j in range(4):
            plant.step(h, delta, varied[(4 * k + j) % 40])
            plant.wheel_load_torques()
        plant.state  # noqa: B018 - what the rig reads once per SYNC
        plant.wheel_slips()
        plant.body_velocity_world()
    return (_clock() - t0) / n


def time_field_sync(cfg: config.Config, slope: float, n_sync: int) -> tuple[float, float]:
    """(us per SYNC, Newton iterates per substep) of the field profile's plant side as
    SimRig._on_sync drives it (module docstring), best of 3."""
    from firmware_sim.field import FieldRig

    rig = FieldRig(cfg, 0, slope_rad=slope)
    plant = RoverPlant(rig.rover, slope, rig.force_model, params=cfg.sim.plant)
    h = SYNC_S / 4
    steer = np.zeros(4)
    varied = [np.full(4, 0.3) * (1.0 + 1e-3 * math.sin(k)) for k in range(40)]
    angle = np.zeros(4)  # the motors' wheel angles: the integral of their rates
    best, its = math.inf, 0
    for _ in range(3):
        its = 0
        t0 = _clock()
        for k in range(n_sync):
            rig.contact(plant, SYNC_S)
            for j in range(4):
                rate = varied[(4 * k + j) % 40]
                angle = angle + rate * h
                plant.step(h, *rig.drivetrain(steer, angle, rate))
                its += plant.newton_iterations
                plant.wheel_load_torques()
            plant.state  # noqa: B018 - what the rig reads once per SYNC
            plant.wheel_slips()
            plant.body_velocity_world()
            rig.attitude(plant, SYNC_S)
        best = min(best, (_clock() - t0) / n_sync)
    return best, its / (4 * n_sync)


def main() -> int:
    cfg = config.load()
    rover = cfg.rover
    slope = math.radians(10.0)
    table = load_or_build_table(
        config.load_soil(cfg.sim.plant.soil), rover.wheel, rover.environment.gravity_m_s2
    )

    def zero(load, s, beta):
        z = np.zeros_like(s)
        return z, z, z, z

    base = baseline(rover, slope, SUBSTEPS)
    w12, s12, b12 = np.full(12, 30.0), np.linspace(-1, 1, 12), np.linspace(-0.5, 0.5, 12)
    t0 = _clock()
    for _ in range(SUBSTEPS):
        table.evaluate(w12, s12, b12)
    t_table = (_clock() - t0) / SUBSTEPS
    d0, w3 = np.zeros(4), np.full(4, 0.3)
    t_zero, _ = time_plant(RoverPlant(rover, 0.0, zero), SUBSTEPS, d0, w3)

    print(f"baseline (zero-force integrator): {base * 1e6:8.1f} us/substep")
    print(f"table.evaluate on 12 states:      {t_table * 1e6:8.1f} us  ({t_table / base:5.1f}x)")
    print(f"plant, zero force model:          {t_zero * 1e6:8.1f} us  ({t_zero / base:5.1f}x)")
    scenarios = [
        ("10 deg, straight, 0.3 rad/s", PlantState(), d0, w3),
        ("10 deg, steered 10 deg", PlantState(), np.full(4, math.radians(10)), w3),
        ("10 deg, locked wheels (hold)", PlantState(), d0, np.zeros(4)),
    ]
    for name, st, d, w in scenarios:
        plant = RoverPlant(rover, slope, table.evaluate, state=st)
        t, its = time_plant(plant, SUBSTEPS, d, w)
        print(
            f"plant, table, {name:30s} {t * 1e6:8.1f} us  ({t / base:5.1f}x baseline)  "
            f"Newton iterates (last substep of a SYNC) {its:4.2f}  real time x{0.005 / t:6.0f}"
        )
    for name, d in (("straight", d0), ("steered 10 deg", np.full(4, math.radians(10)))):
        t = time_simrig(RoverPlant(rover, slope, table.evaluate), SUBSTEPS, d, w3)
        print(
            f"plant, table, {'as SimRig drives it, ' + name:30s} {t * 1e6:8.1f} us  "
            f"({t / base:5.1f}x baseline)  Jacobian every substep               "
            f"real time x{0.005 / t:6.0f}"
        )
    t, its = time_field_sync(cfg, slope, SUBSTEPS // 16)
    print(
        f"plant, field profile, {'as SimRig drives it':22s} {t * 1e6:8.1f} us per 20 ms SYNC "
        f"({t / 4 / base:5.1f}x baseline per substep)  iterates {its:4.2f}  "
        f"real time x{SYNC_S / t:6.0f}"
    )
    # Randomised commands changing every SYNC (a controller that never sits still).
    rng = np.random.default_rng(0)
    plant = RoverPlant(rover, slope, table.evaluate)
    n_sync = SUBSTEPS // 4
    cmds = [(rng.uniform(-0.5, 0.5, 4), rng.uniform(-3, 3, 4)) for _ in range(n_sync // 10 + 1)]
    its = 0
    t0 = _clock()
    for k in range(n_sync):
        d, w = cmds[k // 10]
        plant.step(SYNC_S, d, w)
        its += plant.newton_iterations
    t = (_clock() - t0) / SUBSTEPS
    print(
        f"plant, table, {'random commands every 0.2 s':30s} {t * 1e6:8.1f} us  "
        f"({t / base:5.1f}x baseline)  last-substep iterates {its / n_sync:4.2f}  "
        f"real time x{0.005 / t:6.0f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
