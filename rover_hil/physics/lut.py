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

import itertools
import math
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
# Up to this many loads outside_load_range tests them as Python floats (the plant's 4 or 12).
_FEW_LOADS = 64


class RegularGrid:
    """Multilinear interpolation of per-node value vectors on a regular grid of d axes,
    shared by this module's table and the field's packed tables (firmware_sim.field).

    An axis may be regular in the square root of its coordinate (`sqrt_axes`, a slice of
    the axes). Coordinates are clipped to the grid: below at `clip_lo` (before the square
    root), above at `clip_hi` (in axis units). Written for small batches (the simulator's
    4 or 12 wheel states): every step works on one (d, N) array so that the number of numpy
    calls stays small whatever d is."""

    def __init__(
        self,
        values: np.ndarray,
        clip_lo: list[float],
        clip_hi: list[float],
        origin: list[float],
        steps: list[float],
        sqrt_axes: slice,
    ) -> None:
        shape = values.shape[:-1]
        d = len(shape)
        self._flat = values.reshape(-1, values.shape[-1])
        col = (d, 1)
        self._clip_lo = np.array(clip_lo, dtype=float).reshape(col)
        self._clip_hi = np.array(clip_hi, dtype=float).reshape(col)
        self._origin = np.array(origin, dtype=float).reshape(col)
        self._inv_step = (1.0 / np.array(steps, dtype=float)).reshape(col)
        self._max_cell = np.array([n - 2 for n in shape]).reshape(col)
        self._strides = np.array([math.prod(shape[k + 1 :]) for k in range(d)])
        corners = np.array(list(itertools.product((0, 1), repeat=d)))
        self._offsets = corners @ self._strides  # in the order of the weights' corners
        # Rows of the (2 d, N) weight factors (1 - frac; frac) that make each corner's
        # weight: [axis k, corner] -> the row of its side on axis k
        self._factor_rows = corners.T * d + np.arange(d)[:, None]
        self._sqrt = sqrt_axes
        self._d = d
        self._by_n: dict[int, tuple[np.ndarray, ...]] = {}

    def _constants(self, n: int) -> tuple[np.ndarray, ...]:
        """The per-axis constants and 1.0 at the full (d, n) shape, for small batches: a
        ufunc on equal shapes skips the broadcasting iterator (~0.6 us a call on 12 states)."""
        k = self._by_n.get(n)
        if k is None:
            shape = (self._d, n)
            k = tuple(
                np.ascontiguousarray(np.broadcast_to(a, shape))
                for a in (self._clip_lo, self._clip_hi, self._origin, self._inv_step)
            ) + (np.full(shape, self._max_cell, dtype=float), np.ones(shape))
            if n <= _FEW_LOADS:
                self._by_n[n] = k
        return k

    def __call__(self, c: np.ndarray) -> np.ndarray:
        """Interpolated values, shape (q, N), at the N points c (d, N), which are overwritten."""
        lo, hi, origin, inv_step, max_cell, one = self._constants(c.shape[1])
        np.maximum(c, lo, out=c)
        root = c[self._sqrt]  # a view (a basic slice): rooted in place
        np.sqrt(root, out=root)
        np.minimum(c, hi, out=c)
        c -= origin
        c *= inv_step
        # The cell, as floats first: c >= 0 here, so trunc is what astype(intp) does, and
        # c - cell is then a float subtraction (an int operand would be cast in a buffer)
        cell = np.minimum(np.trunc(c), max_cell)
        idx = cell.astype(np.intp)
        # Weights (1 - frac, frac) per axis, their products over the axes in axis order:
        # each corner's d factors gathered in one take, then multiplied axis after axis.
        t = np.empty((2, *c.shape))
        frac = np.subtract(c, cell, out=t[1])
        np.subtract(one, frac, out=t[0])
        factors = t.reshape(2 * self._d, -1).take(self._factor_rows, axis=0)  # (d, 2^d, N)
        wgt = factors[0]
        for k in range(1, self._d):
            wgt = wgt * factors[k]  # a new array: factors[0] is a view of the gather
        # ndarray.dot for the integer strides product: the same integers, 0.3 us less than @
        corner = self._flat.take(self._strides.dot(idx)[:, None] + self._offsets, axis=0)
        return np.einsum("cn,ncq->qn", wgt, corner)


def outside_load_range(
    out: np.ndarray, load: np.ndarray, slip_angle: np.ndarray, lo: float, hi: float
) -> None:
    """The table conventions of the module docstring, in place on interpolated (fx, fy,
    sinkage, torque) rows: loads outside [lo, hi] and the odd symmetry of fy in beta."""
    if 0 < load.size <= _FEW_LOADS:
        # The plant's wheel states nearly always lie inside [lo, hi]: there the scale is
        # load / load = 1.0 exactly and x * 1.0, x / 1.0 are x, so only fy's sign is left.
        # The sum is NaN if any load is (a NaN takes the general path, as before).
        loads = load.ravel().tolist()
        total = sum(loads)
        if total == total and lo <= min(loads) and max(loads) <= hi:
            out[1] *= np.sign(slip_angle)
            return
    scale = np.maximum(load, 0.0) / np.minimum(np.maximum(load, lo), hi)
    out *= scale
    out[2] /= np.maximum(scale, 1.0)  # sinkage held above the range, scaled below it
    out[1] *= np.sign(slip_angle)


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
        # Axes sqrt(W), s, sqrt(|beta|); clipped to the table.
        sq_lo, sq_hi = np.sqrt(self.load_lo), np.sqrt(self.load_hi)
        grid = RegularGrid(
            v,
            clip_lo=[self.load_lo, -1.0, 0.0],
            clip_hi=[sq_hi, 1.0, np.sqrt(_HALF_PI)],
            origin=[sq_lo, -1.0, 0.0],
            steps=[(sq_hi - sq_lo) / (nw - 1), 2.0 / (ns - 1), np.sqrt(_HALF_PI) / (nb - 1)],
            sqrt_axes=slice(0, None, 2),
        )
        object.__setattr__(self, "_grid", grid)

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
        """Trilinear interpolation; inputs broadcast, outputs have their broadcast shape."""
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
        bf = b.reshape(-1)
        np.abs(bf, out=c[2])
        out = self._grid(c)
        outside_load_range(out, w.reshape(-1), bf, self.load_lo, self.load_hi)
        if len(shape) == 1:
            return TableForces(out[0], out[1], out[2], out[3])
        return TableForces(*(q.reshape(shape) for q in out))
