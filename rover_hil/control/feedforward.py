"""Model-based feed-forward steering for a straight traverse (paper section 3.3, steps 1-6).

(1) required cornering force per wheel (eq 6); (2) each wheel's static normal load;
(3) that wheel's thrust-cornering diagram; (4) the slip angle whose curve passes through
FT = 0 at Fc = required; (5) steering angle = that slip angle; (6) w_d = vd cos(delta) / r.

Steering convention (rover_hil/physics/kinematics.py): delta > 0 turns the wheel counter-
clockwise, toward the left. Traversing along +x on a positive slope the left side is uphill,
so the wheels steer uphill with delta > 0 and, moving straight along x, see a slip angle
beta = -delta. A negative slope angle means the right side is uphill and gives delta < 0.

Numerics: for each wheel, a grid of slip angles (step 1 deg) times slip ratios in [0, 1]
gives, per slip angle, the slip ratio s0 where FT first turns >= 0 and the cornering force
G(beta) = Fc(s0, beta) there (linear interpolation along s). The first slip angle where G
reaches the required force is then refined on a 0.05 deg grid inside its 1 deg bracket.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from rover_hil.physics.loads import normal_loads, required_cornering_forces
from rover_hil.physics.terramechanics import balance_curve, first_crossing
from rover_hil.sections import WHEEL_NAMES, RoverConfig, SoilConfig

# Grid resolutions of the search (numerical method): coarse slip-angle step and the number of
# fine steps inside one coarse step.
_COARSE_STEP_DEG = 1.0
_FINE_STEPS = 20


@dataclass(frozen=True)
class FeedForwardPlan:
    """Per-wheel arrays (4,), wheel order 1 FL, 2 RL, 3 RR, 4 FR; nan where unreachable."""

    slope_rad: float
    speed_m_s: float
    normal_load_n: np.ndarray
    required_cornering_n: np.ndarray
    steering_rad: np.ndarray  # project convention: > 0 counter-clockwise (left)
    slip_ratio: np.ndarray  # equilibrium slip ratio (FT = 0 at the derived slip angle)
    wheel_rate_rad_s: np.ndarray  # vd cos(delta) / r
    max_cornering_n: np.ndarray  # best Fc with FT >= 0 within the steering limit
    max_cornering_at_rad: np.ndarray  # |slip angle| where that best Fc is reached
    messages: tuple[str, ...]

    @property
    def reachable(self) -> np.ndarray:
        return np.isfinite(self.steering_rad)


class _Coarse(NamedTuple):
    """Step (4)'s coarse search: everything a plan knows before the refinement."""

    loads: np.ndarray
    need: np.ndarray
    coarse: np.ndarray  # slip angles of the coarse grid [rad]
    carry: np.ndarray
    s0c: np.ndarray
    gc: np.ndarray
    max_fc: np.ndarray
    max_at: np.ndarray
    first: np.ndarray  # per wheel, the coarse interval where G crosses the need
    found: np.ndarray  # per wheel, whether it does within the steering limit


def _coarse_search(rover: RoverConfig, soil: SoilConfig, slope_rad: float) -> _Coarse:
    loads = normal_loads(rover, slope_rad)
    need = np.abs(required_cornering_forces(rover, slope_rad))
    limit = np.deg2rad(rover.limits.steering_max_deg)
    n_coarse = int(np.ceil(rover.limits.steering_max_deg / _COARSE_STEP_DEG))
    coarse = np.linspace(0.0, limit, n_coarse + 1)
    carry = np.maximum(loads, 0.0)
    s0c, gc = balance_curve(carry, coarse, soil, rover.wheel, rover.environment.gravity_m_s2)
    best = np.nan_to_num(gc, nan=-np.inf)
    ib = np.argmax(best, axis=1)
    max_fc = best[np.arange(4), ib]
    max_at = coarse[ib]
    i, found = first_crossing(coarse, gc, need)
    return _Coarse(loads, need, coarse, carry, s0c, gc, max_fc, max_at, i, found)


def _messages(
    rover: RoverConfig, soil: SoilConfig, c: _Coarse, wheels: np.ndarray
) -> tuple[str, ...]:
    """Why each of `wheels` has no straight-line plan (from the coarse search's figures)."""
    messages = []
    need, max_fc, max_at = c.need, c.max_fc, c.max_at
    for wh in wheels:
        name = f"wheel {wh + 1} ({WHEEL_NAMES[wh]})"
        tail = f"slope not traversable in a straight line with soil {soil.name}"
        if np.isfinite(max_fc[wh]):
            messages.append(
                f"{name}: needs Fc {need[wh]:.1f} N, model gives at most {max_fc[wh]:.1f} N "
                f"at {np.rad2deg(max_at[wh]):.0f} deg: {tail}"
            )
        else:
            messages.append(
                f"{name}: needs Fc {need[wh]:.1f} N, model gives no positive thrust at any "
                f"slip ratio up to {rover.limits.steering_max_deg:.0f} deg: {tail}"
            )
    return tuple(messages)


@functools.lru_cache(maxsize=64)
def _plan(rover: RoverConfig, soil: SoilConfig, slope_rad: float, speed_m_s: float):
    c = _coarse_search(rover, soil, slope_rad)
    loads, need, coarse, carry, s0c = c.loads, c.need, c.coarse, c.carry, c.s0c
    i, found = c.first, c.found
    steer = np.full(4, np.nan)
    slip = np.full(4, np.nan)
    at_zero = found & (i == 0)  # no cornering force needed (level ground)
    steer[at_zero] = 0.0
    slip[at_zero] = s0c[at_zero, 0]
    refine = found & (i > 0)
    if refine.any():
        # Fine grid inside each wheel's bracket [coarse[i-1], coarse[i]]; one call, 4 wheels.
        lo = coarse[np.maximum(i - 1, 0)]
        t = np.linspace(0.0, 1.0, _FINE_STEPS + 1)
        fine = lo[:, None] + (coarse[1] - coarse[0]) * t[None, :]  # (4, nf)
        s0f, gf = balance_curve(carry, fine, soil, rover.wheel, rover.environment.gravity_m_s2)
        j, fok = first_crossing(fine, gf, need)
        for wh in np.flatnonzero(refine):
            jj = int(j[wh]) if fok[wh] else _FINE_STEPS
            jm = max(jj - 1, 0)
            g0, g1 = gf[wh, jm], gf[wh, jj]
            a = 0.0 if jj == jm or not np.isfinite(g0) or g1 == g0 else (need[wh] - g0) / (g1 - g0)
            a = float(np.clip(a, 0.0, 1.0))
            steer[wh] = fine[wh, jm] + a * (fine[wh, jj] - fine[wh, jm])
            s_a, s_b = s0f[wh, jm], s0f[wh, jj]
            slip[wh] = s_b if not np.isfinite(s_a) else s_a + a * (s_b - s_a)

    sign = -1.0 if slope_rad < 0 else 1.0
    steer = sign * steer
    rate = speed_m_s * np.cos(steer) / rover.wheel.radius_m
    messages = _messages(rover, soil, c, np.flatnonzero(~np.isfinite(steer)))
    arrays = [loads, need, steer, slip, rate, c.max_fc, c.max_at]
    for a in arrays:
        a.setflags(write=False)
    return FeedForwardPlan(slope_rad, speed_m_s, *arrays, messages=messages)


@functools.lru_cache(maxsize=64)
def _holds(rover: RoverConfig, soil: SoilConfig, slope_rad: float):
    c = _coarse_search(rover, soil, slope_rad)
    c.found.setflags(write=False)
    return c.found, _messages(rover, soil, c, np.flatnonzero(~c.found))


def holds_straight_line(
    rover: RoverConfig, soil: SoilConfig, slope_rad: float
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Which wheels have a straight-line plan on this slope, and the plan's message for each
    that has none: `feedforward_plan(...).reachable` and `.messages` (at any speed) from the
    coarse search alone. The refinement that a plan adds only places each steering angle
    inside a coarse bracket already found (2/5 of a plan's time); a check before a drive
    (`rover-hil drive`'s preflight) needs no more. Cached like the plan."""
    key_soil = dataclasses.replace(soil, fit=None)  # the fit record is a dict: unhashable
    return _holds(rover, key_soil, float(slope_rad))


def feedforward_plan(
    rover: RoverConfig, soil: SoilConfig, slope_rad: float, speed_m_s: float
) -> FeedForwardPlan:
    """Steering, equilibrium slip ratio and wheel rate per wheel for a straight traverse.

    Pure and cached on its (hashable) inputs, so calling it at the control rate with an
    unchanged slope estimate costs a dictionary lookup; a new slope costs ~tens of ms.
    """
    key_soil = dataclasses.replace(soil, fit=None)  # the fit record is a dict: unhashable
    return _plan(rover, key_soil, float(slope_rad), float(speed_m_s))
