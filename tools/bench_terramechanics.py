"""Benchmark of the wheel model (issue 3): prints baseline, ours and their ratio, measured in
the same run on one core.

1. The full 4-wheel diagram: beta -28..28 deg in 4 deg steps x 51 slip ratios x 4 wheel loads
   (3060 operating points). Baseline: a plain scalar reference written here - per point,
   scipy.integrate.quad of the stress integrals and scipy.optimize.brentq for the sinkage.
   Ours: one vectorised rover_hil.physics.terramechanics.wheel_forces call.
2. The feed-forward plan (uncached) for the 10 deg slope.
3. The lookup table: evaluations per second in batches of 4 wheels, against
   scipy.interpolate.RegularGridInterpolator on the same grid.
"""

from __future__ import annotations

import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says

import numpy as np  # noqa: E402
from scipy.integrate import quad  # noqa: E402
from scipy.interpolate import RegularGridInterpolator  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from rover_hil import config  # noqa: E402
from rover_hil.control import feedforward  # noqa: E402
from rover_hil.physics.loads import normal_loads  # noqa: E402
from rover_hil.physics.lut import WheelForceTable  # noqa: E402
from rover_hil.physics.terramechanics import wheel_forces  # noqa: E402


def scalar_wheel(W, s, beta, soil, wheel, g):
    """Reference: the same equations, one point at a time, adaptive quadrature + brentq."""
    r, b = wheel.radius_m, wheel.width_m
    phi = math.radians(soil.friction_angle_deg)
    K = (soil.cohesion_pa * soil.kc + soil.density_kg_m3 * g * b * soil.kphi) * (r / b) ** soil.n
    tphi = math.tan(phi)

    def parts(tf):
        h = r * (1 - math.cos(tf))
        tr = -math.acos(1 - soil.sinkage_ratio_lambda * h / r)
        tm = (soil.a0 + soil.a1 * s) * tf

        def sigma(th):
            if th >= tm:
                a = math.cos(th) - math.cos(tf)
            else:
                a = math.cos(tf - (th - tr) / (tm - tr) * (tf - tm)) - math.cos(tf)
            return K * max(a, 0.0) ** soil.n

        def taux(th):
            jx = r * ((tf - th) - (1 - s) * (math.sin(tf) - math.sin(th)))
            return (soil.cohesion_pa + sigma(th) * tphi) * math.copysign(
                1 - math.exp(-abs(jx) / soil.kx_m), jx
            )

        return tr, tm, sigma, taux

    def fz(tf):
        tr, tm, sigma, taux = parts(tf)
        f = lambda th: taux(th) * math.sin(th) + sigma(th) * math.cos(th)  # noqa: E731
        return r * b * (quad(f, tr, tm)[0] + quad(f, tm, tf)[0])

    tf = brentq(lambda t: fz(t) - W, 1e-5, math.pi / 2, xtol=1e-12)
    tr, tm, sigma, taux = parts(tf)
    fx_i = lambda th: taux(th) * math.cos(th) - sigma(th) * math.sin(th)  # noqa: E731
    fx = r * b * (quad(fx_i, tr, tm)[0] + quad(fx_i, tm, tf)[0])
    xc = math.pi / 4 - phi / 2
    D1 = 1 / math.tan(xc) + math.tan(xc + phi)
    D2 = 1 / math.tan(xc) + math.tan(phi) / math.tan(xc) ** 2

    def fy_i(th):
        jy = r * (1 - s) * (tf - th) * math.tan(beta)
        ty = (soil.cohesion_pa + sigma(th) * tphi) * math.copysign(
            1 - math.exp(-abs(jy) / soil.ky_m), jy
        )
        hth = max(r * (math.cos(th) - math.cos(tf)), 0.0)
        rb = D1 * (soil.cohesion_pa * hth + D2 * soil.density_kg_m3 * g * hth**2 / 2)
        sgn = beta / math.sqrt(beta**2 + math.radians(0.5) ** 2)
        return r * b * ty + sgn * rb * (r - hth * math.cos(th))

    fy = quad(fy_i, tr, tm)[0] + quad(fy_i, tm, tf)[0]
    return fx * math.cos(beta) - fy * math.sin(beta), fx * math.sin(beta) + fy * math.cos(beta)


def best_of(fn, repeat):
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> int:
    cfg = config.load()
    rover, soil = cfg.rover, cfg.soil
    wheel, g = rover.wheel, rover.environment.gravity_m_s2
    loads = normal_loads(rover, math.radians(10))
    betas = np.deg2rad(np.arange(-28.0, 28.1, 4.0))
    slips = np.linspace(0.0, 1.0, 51)
    n_pts = 4 * len(betas) * len(slips)

    # --- 1. diagram
    def ours():
        return wheel_forces(
            loads[:, None, None], slips[None, None, :], betas[None, :, None], soil, wheel, g
        )

    t_ours = best_of(ours, 7)
    f = ours()
    # The baseline is slow: time a subsample of points and scale to the full diagram.
    rng = np.random.default_rng(0)
    idx = rng.choice(n_pts, size=60, replace=False)
    wi, bi, si = np.unravel_index(idx, (4, len(betas), len(slips)))
    t0 = time.perf_counter()
    worst = 0.0
    for a, bb, c in zip(wi, bi, si, strict=True):
        ft, fc = scalar_wheel(loads[a], slips[c], betas[bb], soil, wheel, g)
        worst = max(worst, abs(ft - f.thrust[a, bb, c]), abs(fc - f.cornering[a, bb, c]))
    t_base = (time.perf_counter() - t0) / len(idx) * n_pts
    print(f"diagram ({n_pts} points, 4 wheels x {len(betas)} slip angles x {len(slips)} slips)")
    print(f"  baseline scalar quad+brentq : {t_base * 1e3:10.1f} ms (from 60 sampled points)")
    print(f"  ours vectorised             : {t_ours * 1e3:10.1f} ms   (target <= 50 ms)")
    print(f"  ratio                       : {t_base / t_ours:10.0f} x  (target >= 100 x)")
    print(f"  max |difference| FT/Fc      : {worst:10.2e} N")

    # --- 2. feed-forward plan, uncached
    def plan():
        feedforward._plan.cache_clear()
        return feedforward.feedforward_plan(rover, soil, math.radians(10), 0.02)

    print(
        f"feed-forward plan (uncached)  : {best_of(plan, 5) * 1e3:10.1f} ms  (5 Hz budget 200 ms)"
    )

    # --- 3. LUT
    t0 = time.perf_counter()
    table = WheelForceTable.build(soil, wheel, g)
    t_build = time.perf_counter() - t0
    wgrid, sgrid, bgrid = table.grid()
    rgi = RegularGridInterpolator((np.sqrt(wgrid), sgrid, np.sqrt(bgrid)), table.values)
    w4 = np.array([26.0, 26.5, 39.0, 39.5])
    s4 = np.array([0.3, 0.31, 0.29, 0.3])
    b4 = np.array([-0.2, -0.21, -0.19, -0.2])
    n = 20000

    def lut_loop():
        for _ in range(n):
            table.evaluate(w4, s4, b4)

    def rgi_loop():
        for _ in range(n // 4):
            rgi(np.stack([np.sqrt(w4), s4, np.sqrt(np.abs(b4))], axis=-1))

    t_lut = best_of(lut_loop, 3)
    t_rgi = best_of(rgi_loop, 3) * 4
    print(f"LUT build {table.shape} grid   : {t_build * 1e3:10.1f} ms")
    print(f"  baseline RegularGridInterp. : {4 * n / t_rgi:10.0f} wheel evals/s (batches of 4)")
    print(f"  ours trilinear              : {4 * n / t_lut:10.0f} wheel evals/s (target >= 1e5)")
    print(f"  ratio                       : {t_rgi / t_lut:10.1f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
