"""A lookup table of the wheel model for the simulator: (Fx, Fy, sinkage, torque) over
(load W, slip ratio s, slip angle beta), with a hand-written trilinear interpolation.

Grid: regular in sqrt(W) over [lo, hi] (sinkage grows like a power < 1 of W), regular in s over [-1, 1], and regular in u = sqrt(|beta|)
over [0, sqrt(pi/2)], which puts more nodes at small slip angles where the side force rises
fastest. Only |beta| is stored: Fx, sinkage and torque are even in beta, Fy is odd.

Outside the load range: W <= 0 gives zeros (a wheel off the ground); 0 < W < lo scales the
values at lo by W/lo, so every force goes continuously to zero at zero load; W > hi scales
the forces and torque at hi by W/hi (sand forces are near proportional to load) and holds
the sinkage at its value at hi. s is clipped to [-1, 1] and |beta| to pi/2.

Why not scipy's RegularGridInterpolator: for the simulator's batches of 4 wheels the call
overhead dominates; this evaluation is ~20 numpy operations (tools/bench_terramechanics.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from rover_hil.physics.terramechanics import DEFAULT_N_POINTS, wheel_forces
from rover_hil.sections import SoilConfig, Wheel

# Grid resolution (numerical method): tests/test_lut.py checks the interpolation error.
DEFAULT_N_LOAD = 24
DEFAULT_N_SLIP = 81
DEFAULT_N_BETA = 41
# Load range default [N]: covers the per-wheel loads of rovers of up to ~25 kg on Earth; pass
# load_range_n for others (the range only changes resolution, not the model).
DEFAULT_LOAD_RANGE_N = (2.0, 120.0)
_HALF_PI = np.pi / 2

# Corner offsets of a cell in (load, slip, u) index space, in the order of the weights below.
_CORNERS = np.array([(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)])


class TableForces(NamedTuple):
    fx: np.ndarray
    fy: np.ndarray
    sinkage_m: np.ndarray
    torque_nm: np.ndarray


@dataclass(frozen=True, eq=False)
class WheelForceTable:
    """values[iW, is, iu, q] with q = (fx, fy, sinkage, torque), fy at +|beta|."""

    load_lo: float
    load_hi: float
    values: np.ndarray

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.values, dtype=float)
        if v.ndim != 4 or v.shape[3] != 4 or min(v.shape[:3]) < 2:
            raise ValueError(f"table values must be (nW>=2, ns>=2, nb>=2, 4), got {v.shape}")
        if not (0 < self.load_lo < self.load_hi) or not np.isfinite(v).all():
            raise ValueError("table load range must satisfy 0 < lo < hi and values be finite")
        v.setflags(write=False)
        object.__setattr__(self, "values", v)
        nw, ns, nb, _ = v.shape
        object.__setattr__(self, "_flat", v.reshape(-1, 4))
        # Per axis (sqrt W, s, sqrt |beta|): clip bounds before the sqrt, origin, 1/step.
        sq_lo, sq_hi = np.sqrt(self.load_lo), np.sqrt(self.load_hi)
        col = (3, 1)
        object.__setattr__(self, "_clip_lo", np.array([self.load_lo, -1.0, 0.0]).reshape(col))
        hi = np.array([sq_hi, 1.0, np.sqrt(_HALF_PI)]).reshape(col)
        object.__setattr__(self, "_clip_hi", hi)
        object.__setattr__(self, "_origin", np.array([sq_lo, -1.0, 0.0]).reshape(col))
        steps = np.array([(sq_hi - sq_lo) / (nw - 1), 2.0 / (ns - 1), np.sqrt(_HALF_PI) / (nb - 1)])
        object.__setattr__(self, "_inv_step", (1.0 / steps).reshape(col))
        object.__setattr__(self, "_max_cell", np.array([nw - 2, ns - 2, nb - 2]).reshape(col))
        object.__setattr__(self, "_strides", np.array([ns * nb, nb, 1]))
        offs = (_CORNERS[:, 0] * ns + _CORNERS[:, 1]) * nb + _CORNERS[:, 2]
        object.__setattr__(self, "_offsets", offs)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.values.shape[:3]

    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The node coordinates: loads [N], slip ratios, slip angles |beta| [rad]."""
        nw, ns, nb = self.shape
        u = np.linspace(0.0, np.sqrt(_HALF_PI), nb)
        v = np.linspace(np.sqrt(self.load_lo), np.sqrt(self.load_hi), nw)
        return v**2, np.linspace(-1, 1, ns), u**2

    @classmethod
    def build(
        cls,
        soil: SoilConfig,
        wheel: Wheel,
        gravity_m_s2: float,
        load_range_n: tuple[float, float] = DEFAULT_LOAD_RANGE_N,
        n_load: int = DEFAULT_N_LOAD,
        n_slip: int = DEFAULT_N_SLIP,
        n_beta: int = DEFAULT_N_BETA,
        n_points: int = DEFAULT_N_POINTS,
    ) -> WheelForceTable:
        """Evaluate the direct model on the grid (one vectorised call)."""
        lo, hi = float(load_range_n[0]), float(load_range_n[1])
        if not (0 < lo < hi):
            raise ValueError(f"load_range_n must satisfy 0 < lo < hi (got {load_range_n})")
        w = np.linspace(np.sqrt(lo), np.sqrt(hi), n_load) ** 2
        s = np.linspace(-1.0, 1.0, n_slip)
        b = np.linspace(0.0, np.sqrt(_HALF_PI), n_beta) ** 2
        f = wheel_forces(
            w[:, None, None],
            s[None, :, None],
            b[None, None, :],
            soil,
            wheel,
            gravity_m_s2,
            n_points,
        )
        shape = (n_load, n_slip, n_beta)
        values = np.stack(
            [np.broadcast_to(a, shape) for a in (f.fx, f.fy, f.sinkage_m, f.torque_nm)], axis=-1
        )
        return cls(lo, hi, values)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"load_range_n": np.array([self.load_lo, self.load_hi]), "values": self.values}

    @classmethod
    def from_arrays(cls, arrays) -> WheelForceTable:
        lr = np.asarray(arrays["load_range_n"], dtype=float)
        return cls(float(lr[0]), float(lr[1]), np.asarray(arrays["values"], dtype=float))

    def evaluate(self, load_n, slip_ratio, slip_angle_rad) -> TableForces:
        """Trilinear interpolation; inputs broadcast, outputs have their broadcast shape.

        Written for small batches (the simulator's 4 wheels): every step works on one
        (3, N) coordinate array so the number of numpy calls stays small."""
        w = np.asarray(load_n, dtype=float)
        s = np.asarray(slip_ratio, dtype=float)
        b = np.asarray(slip_angle_rad, dtype=float)
        if w.shape == s.shape == b.shape:
            shape = w.shape
        else:
            shape = np.broadcast_shapes(w.shape, s.shape, b.shape)
            w, s, b = (np.broadcast_to(a, shape) for a in (w, s, b))
        c = np.empty((3, w.size))
        c[0] = w.reshape(-1)
        c[1] = s.reshape(-1)
        np.abs(b.reshape(-1), out=c[2])
        # Axis coordinates: sqrt(W), s, sqrt(|beta|); clipped to the table, then to index units.
        # firmware_sim/field.py's PackedForceTable repeats these index steps on a 4-D table
        # (packing first): the core cannot import the simulator, and a shared N-D helper
        # would add numpy calls to the controller's every evaluation (written for 4 wheels).
        np.maximum(c, self._clip_lo, out=c)
        c[0::2] = np.sqrt(c[0::2])
        np.minimum(c, self._clip_hi, out=c)
        c -= self._origin
        c *= self._inv_step
        idx = np.minimum(c.astype(np.intp), self._max_cell)
        frac = c - idx
        corner = self._flat[(self._strides @ idx)[:, None] + self._offsets]  # (N, 8, 4)
        wt = np.stack([1.0 - frac, frac])  # (2, 3, N)
        wgt = (wt[:, 0, None, None] * wt[None, :, 1, None] * wt[None, None, :, 2]).reshape(8, -1)
        out = np.einsum("cn,ncq->qn", wgt, corner)

        # Load outside the table (module docstring) and odd symmetry of fy.
        wf = w.reshape(-1)
        scale = np.maximum(wf, 0.0) / np.minimum(np.maximum(wf, self.load_lo), self.load_hi)
        out[:3] *= scale
        out[3] *= scale
        out[2] /= np.maximum(scale, 1.0)  # sinkage held above the range, scaled below it
        out[1] *= np.sign(b).reshape(-1)
        return TableForces(*(q.reshape(shape) for q in out))
