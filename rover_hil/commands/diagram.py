"""`rover-hil diagram --slope DEG`: the feed-forward table of the paper's Tables 2/3 (normal
load, required cornering force, derived steering, equilibrium slip ratio per wheel), the
paper's values beside ours for its 5 and 10 deg cases, how far the soil's fit is from its
targets, and optionally Fig. 4/5-style plots. Exit 1 if a wheel cannot hold the line."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from rover_hil import config
from rover_hil.config import WHEEL_NAMES, RoverConfig, SoilConfig
from rover_hil.control.feedforward import FeedForwardPlan, feedforward_plan
from rover_hil.errors import UsageError
from rover_hil.physics.terramechanics import wheel_forces

# The paper's Tables 2 and 3 (slope deg -> loads N, required Fc N, steering deg), wheels 1-4.
PAPER_TABLES = {
    5.0: ((29.8, 29.8, 37.1, 35.9), (2.8, 2.4, 2.9, 3.4), (6.7, 7.0, 7.0, 6.7)),
    10.0: ((25.3, 26.1, 41.0, 39.4), (4.8, 4.1, 6.4, 7.5), (18.9, 19.5, 19.5, 18.9)),
}
PLOT_BETAS_DEG = np.arange(0.0, 28.1, 4.0)  # the paper's Fig. 4 curves


def register(sub) -> None:
    p = sub.add_parser("diagram", help="thrust-cornering diagram and feed-forward steering")
    p.add_argument("--slope", type=float, required=True, metavar="DEG", help="slope angle [deg]")
    p.add_argument("--soil", default=None, metavar="NAME|PATH", help="soil (default: control's)")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE.png", help="write plots")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def is_paper_rover(rover: RoverConfig) -> bool:
    g, w = rover.geometry, rover.wheel
    return (
        math.isclose(g.lf_m + g.lr_m, 0.44, abs_tol=1e-6)
        and math.isclose(g.dL_m + g.dR_m, 0.30, abs_tol=1e-6)
        and math.isclose(g.mass_kg, 13.5, abs_tol=1e-6)
        and math.isclose(w.radius_m, 0.055, abs_tol=1e-6)
        and math.isclose(w.width_m, 0.064, abs_tol=1e-6)
    )


def _opt(x: float, nd: int) -> float | None:
    return round(float(x), nd) if np.isfinite(x) else None


def run(args: argparse.Namespace) -> int:
    if not -45.0 <= args.slope <= 45.0:
        raise UsageError(f"--slope: must be within -45..45 deg (got {args.slope:g})")
    cfg = config.load(args.config, soil=args.soil, overrides=args.overrides)
    rover, soil = cfg.rover, cfg.soil
    plan = feedforward_plan(rover, soil, np.deg2rad(args.slope), cfg.control.reference.speed_m_s)
    paper = PAPER_TABLES.get(float(args.slope)) if is_paper_rover(rover) else None

    if args.json:
        wheels = [
            {
                "id": i + 1,
                "name": WHEEL_NAMES[i],
                "normal_load_n": round(float(plan.normal_load_n[i]), 3),
                "required_cornering_n": round(float(plan.required_cornering_n[i]), 3),
                "steering_deg": _opt(np.rad2deg(plan.steering_rad[i]), 3),
                "slip_ratio": _opt(plan.slip_ratio[i], 4),
            }
            for i in range(4)
        ]
        out = {"slope_deg": args.slope, "soil": soil.name, "wheels": wheels}
        if plan.messages:
            out["messages"] = list(plan.messages)
        print(json.dumps(out))
    else:
        _print_table(plan, soil, args.slope, paper)
    if args.plot is not None:
        plot(args.plot, rover, soil, plan, args.slope)
        if not args.json:
            print(f"wrote {args.plot}")
    return 1 if plan.messages else 0


def _print_table(plan: FeedForwardPlan, soil: SoilConfig, slope: float, paper) -> None:
    print(f"slope {slope:g} deg, soil {soil.name}")
    head = f"{'wheel':<16} {'load N':>7} {'Fc req N':>9} {'steer deg':>10} {'slip':>6}"
    if paper:
        head += f" | paper: {'load':>5} {'Fc':>5} {'steer':>6}"
    print(head)
    for i in range(4):
        st = np.rad2deg(plan.steering_rad[i])
        row = (
            f"{i + 1} {WHEEL_NAMES[i]:<14} {plan.normal_load_n[i]:7.1f} "
            f"{plan.required_cornering_n[i]:9.2f} "
            f"{(f'{st:10.1f}' if np.isfinite(st) else '         -')} "
            f"{(f'{plan.slip_ratio[i]:6.2f}' if np.isfinite(plan.slip_ratio[i]) else '     -')}"
        )
        if paper:
            row += f" |        {paper[0][i]:5.1f} {paper[1][i]:5.1f} {paper[2][i]:6.1f}"
        print(row)
    for m in plan.messages:
        print(m)
    fit = soil.fit or {}
    res = fit.get("residuals") if isinstance(fit, dict) else None
    if res:
        print(f"soil {soil.name} fitted to {fit.get('fitted_to', {})}: distance from each target")
        for r in res:
            print(
                f"  {r.get('what', '?'):<52} target {r.get('target')!s:>6} "
                f"model {r.get('model')!s:>8} ({r.get('residual_over_sigma')} sigma)"
            )


def plot(path: Path, rover: RoverConfig, soil: SoilConfig, plan: FeedForwardPlan, slope: float):
    """Fig. 4 (FT and Fc against slip ratio, front-left wheel's load) and, per wheel, the
    Fig. 5 diagram with the criteria lines FT = 0 and Fc = required and the three regions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = rover.environment.gravity_m_s2
    s = np.linspace(0.0, 1.0, 51)
    b = np.deg2rad(PLOT_BETAS_DEG)
    loads = np.maximum(plan.normal_load_n, 0.0)
    f = wheel_forces(loads[:, None, None], s[None, None, :], b[None, :, None], soil, rover.wheel, g)
    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(b)))
    for k, bd in enumerate(PLOT_BETAS_DEG):
        axes[0, 0].plot(s, f.thrust[0, k], color=colors[k], label=f"beta = {bd:.0f} deg")
        axes[1, 0].plot(s, f.cornering[0, k], color=colors[k])
    axes[0, 0].set(xlabel="slip ratio", ylabel="thrust force [N]")
    axes[0, 0].set_title(f"FT, wheel 1 load {loads[0]:.1f} N ({soil.name})")
    axes[1, 0].set(xlabel="slip ratio", ylabel="cornering force [N]", title="Fc, wheel 1")
    axes[0, 0].axhline(0, color="k", lw=0.8)
    axes[0, 0].legend(fontsize=7)
    for i, ax in enumerate([axes[0, 1], axes[0, 2], axes[1, 1], axes[1, 2]]):
        need = plan.required_cornering_n[i]
        ft, fc = f.thrust[i], f.cornering[i]
        xmin, xmax = min(ft.min(), -1.0) * 1.05, max(ft.max(), 1.0) * 1.1
        ymax = max(fc.max(), need) * 1.15 + 0.5
        ax.axvspan(xmin, 0, color="tab:blue", alpha=0.12, label="FT < 0: decelerate / stuck")
        ax.fill_between([0, xmax], need, ymax, color="pink", alpha=0.5, label="case 1: climb")
        ax.fill_between([0, xmax], 0, need, color="yellow", alpha=0.35, label="case 3: slide")
        ax.plot([0, xmax], [need, need], color="red", lw=2, label=f"case 2: Fc = {need:.2f} N")
        ax.axvline(0, color="k", lw=0.8)
        for k, bd in enumerate(PLOT_BETAS_DEG):
            ax.plot(ft[k], fc[k], color=colors[k], lw=1.2)
            ax.annotate(f"{bd:.0f}", (ft[k, -1], fc[k, -1]), fontsize=6, color=colors[k])
        st = plan.steering_rad[i]
        if np.isfinite(st):
            ax.plot([0], [need], "o", color="red", ms=6)
        ax.set(xlim=(xmin, xmax), ylim=(0, ymax), xlabel="thrust force [N]", ylabel="cornering [N]")
        steer = f"{np.rad2deg(st):.1f} deg" if np.isfinite(st) else "unreachable"
        ax.set_title(
            f"wheel {i + 1} {WHEEL_NAMES[i]}: load {loads[i]:.1f} N, steering {steer}", fontsize=9
        )
        if i == 0:
            ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Thrust-cornering diagrams, slope {slope:g} deg, soil {soil.name}")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=90)
    except OSError as e:
        raise UsageError(f"--plot {path}: cannot write ({e.strerror})") from None
    finally:
        plt.close(fig)
