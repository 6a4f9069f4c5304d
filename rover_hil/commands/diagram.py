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
from rover_hil.commands import check_slope
from rover_hil.control.feedforward import FeedForwardPlan, feedforward_plan
from rover_hil.errors import UsageError
from rover_hil.physics.terramechanics import wheel_forces
from rover_hil.sections import WHEEL_NAMES, RoverConfig, SoilConfig
from rover_hil.sim_sections import SLOPE_LIMIT_DEG

# The paper's Tables 2 and 3 (slope deg -> loads N, required Fc N, steering deg), wheels 1-4.
PAPER_TABLES = {
    5.0: ((29.8, 29.8, 37.1, 35.9), (2.8, 2.4, 2.9, 3.4), (6.7, 7.0, 7.0, 6.7)),
    10.0: ((25.3, 26.1, 41.0, 39.4), (4.8, 4.1, 6.4, 7.5), (18.9, 19.5, 19.5, 18.9)),
}
PLOT_BETAS_DEG = np.arange(0.0, 28.1, 4.0)  # the paper's Fig. 4 curves


def register(sub) -> None:
    p = sub.add_parser(
        "diagram",
        help="thrust-cornering diagram and feed-forward steering",
        description="The paper's feed-forward procedure (section 3.3) for a straight traverse "
        "along the level line of a slope: each wheel's static normal load, the cornering force "
        "it must give (eq 6), and the steering angle and slip ratio at which its thrust-"
        "cornering diagram gives that force at zero thrust. The paper's Tables 2/3 are shown "
        "beside ours at 5 and 10 deg (for the paper's rover), with how far the soil's fit is "
        "from its targets.",
        epilog="Exit codes: 0 every wheel can hold the line; 1 one or more cannot (the "
        "slope is not traversable in a straight line with this soil, or the rover tips over); "
        "2 a usage or configuration error.",
    )
    p.add_argument(
        "--slope",
        type=float,
        required=True,
        metavar="DEG",
        help=f"slope angle [deg], {-SLOPE_LIMIT_DEG:g}..{SLOPE_LIMIT_DEG:g}",
    )
    p.add_argument(
        "--soil",
        default=None,
        metavar="NAME|PATH",
        help="soil: a name in config/soil/ or a YAML file (default: the controller's, config "
        "control.model.soil, toyoura)",
    )
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="FILE.png",
        help="also write the Fig. 4/5-style plots to FILE (png, pdf, svg, ...; default: none)",
    )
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
    check_slope(args.slope)
    if args.plot is not None:
        kinds = plot_formats()
        suffix = args.plot.suffix.lstrip(".").lower()
        if suffix not in kinds:
            raise UsageError(
                f"--plot {args.plot}: cannot write a .{suffix or '(no suffix)'} file "
                f"(one of {', '.join('.' + k for k in sorted(kinds))})"
            )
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
    lifted = [i + 1 for i in range(4) if plan.normal_load_n[i] <= 0]
    if lifted:
        print(
            f"wheels {', '.join(map(str, lifted))}: load below zero: the rover tips over on this "
            "slope (static model); no wheel force can hold it"
        )
    for m in plan.messages:
        print(m)
    fit = soil.fit or {}
    res = fit.get("residuals") if isinstance(fit, dict) else None
    if res:
        src = fit.get("fitted_to", {})
        src = src.get("targets", src) if isinstance(src, dict) else src
        print(f"soil {soil.name}: how far its fit (`rover-hil soil fit`, to {src}) is from each")
        print(
            "target, computed at the targets' own loads and forces (the paper's Tables 2/3), "
            "not at the loads above:\nits steering 'model' values differ from this table's "
            "for that reason alone"
        )
        for r in res:
            print(
                f"  {r.get('what', '?'):<52} target {r.get('target')!s:>6} "
                f"model {r.get('model')!s:>8} ({r.get('residual_over_sigma')} sigma)"
            )


def plot(path: Path, rover: RoverConfig, soil: SoilConfig, plan: FeedForwardPlan, slope: float):
    """Fig. 4 (FT and Fc against slip ratio, front-left wheel's load) and, per wheel, the
    Fig. 5 diagram with the criteria lines FT = 0 and Fc = required and the three regions.
    The slip angle of each curve is its colour (one colour bar), not a label at its end:
    near s = 1 the curves bunch up and labels there overlap."""
    from rover_hil.plotting import pyplot

    plt = pyplot()
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import BoundaryNorm
    from matplotlib.patches import Patch

    g = rover.environment.gravity_m_s2
    s = np.linspace(0.0, 1.0, 51)
    b = np.deg2rad(PLOT_BETAS_DEG)
    loads = np.maximum(plan.normal_load_n, 0.0)
    f = wheel_forces(loads[:, None, None], s[None, None, :], b[None, :, None], soil, rover.wheel, g)
    cmap = plt.get_cmap("viridis")
    step = PLOT_BETAS_DEG[1] - PLOT_BETAS_DEG[0]
    edges = np.append(PLOT_BETAS_DEG - step / 2, PLOT_BETAS_DEG[-1] + step / 2)
    norm = BoundaryNorm(edges, cmap.N)
    colors = [cmap(norm(bd)) for bd in PLOT_BETAS_DEG]
    with plt.rc_context({"font.size": 11, "axes.titlesize": 12, "axes.labelsize": 11}):
        fig, axes = plt.subplots(2, 3, figsize=(17, 10.5), layout="constrained")
        for k in range(len(PLOT_BETAS_DEG)):
            axes[0, 0].plot(s, f.thrust[0, k], color=colors[k], lw=1.6)
            axes[1, 0].plot(s, f.cornering[0, k], color=colors[k], lw=1.6)
        axes[0, 0].set(xlabel="slip ratio s [-]", ylabel="thrust force FT [N]")
        axes[0, 0].set_title(f"Fig. 4a: FT, wheel 1 at its load {loads[0]:.1f} N")
        axes[1, 0].set(xlabel="slip ratio s [-]", ylabel="cornering force Fc [N]")
        axes[1, 0].set_title("Fig. 4b: Fc, wheel 1")
        axes[0, 0].axhline(0, color="k", lw=0.8)
        for i, ax in enumerate([axes[0, 1], axes[0, 2], axes[1, 1], axes[1, 2]]):
            need = plan.required_cornering_n[i]
            ft, fc = f.thrust[i], f.cornering[i]
            xmin, xmax = min(ft.min(), -1.0) * 1.05, max(ft.max(), 1.0) * 1.1
            ymax = max(fc.max(), need) * 1.15 + 0.5
            ax.axvspan(xmin, 0, color="tab:blue", alpha=0.12)
            ax.fill_between([0, xmax], need, ymax, color="pink", alpha=0.5)
            ax.fill_between([0, xmax], 0, need, color="yellow", alpha=0.35)
            ax.plot([0, xmax], [need, need], color="red", lw=2)
            ax.axvline(0, color="k", lw=0.8)
            for k in range(len(PLOT_BETAS_DEG)):
                ax.plot(ft[k], fc[k], color=colors[k], lw=1.4)
            st = plan.steering_rad[i]
            if np.isfinite(st):
                ax.plot([0], [need], "o", color="red", ms=8)
                ax.annotate(
                    f"steer {np.rad2deg(st):.1f} deg",
                    (0, need),
                    xytext=(8, 8),
                    textcoords="offset points",
                    fontsize=11,
                    color="darkred",
                )
            ax.set(xlim=(xmin, xmax), ylim=(0, ymax), xlabel="thrust force FT [N]")
            ax.set_ylabel("cornering force Fc [N]")
            steer = f"{np.rad2deg(st):.1f} deg" if np.isfinite(st) else "unreachable"
            lifted = " (lifted off)" if plan.normal_load_n[i] <= 0 else ""
            ax.set_title(
                f"wheel {i + 1} {WHEEL_NAMES[i]}: steering {steer}\n"
                f"load {plan.normal_load_n[i]:.1f} N{lifted}, Fc needed {need:.2f} N"
            )
        bar = fig.colorbar(
            ScalarMappable(norm=norm, cmap=cmap), ax=axes, ticks=PLOT_BETAS_DEG, shrink=0.6
        )
        bar.set_label("slip angle beta of each curve [deg]")
        regions = [
            Patch(color="tab:blue", alpha=0.2, label="FT < 0: decelerates / stuck"),
            Patch(color="pink", alpha=0.6, label="case 1: Fc above the need: climbs"),
            Patch(color="red", label="case 2: Fc = the need: holds the line"),
            Patch(color="yellow", alpha=0.5, label="case 3: Fc below the need: slides"),
        ]
        fig.legend(handles=regions, loc="outside lower center", ncol=4, fontsize=11)
        fig.suptitle(
            f"Thrust-cornering diagrams (points along slip ratio), slope {slope:g} deg, "
            f"soil {soil.name}",
            fontsize=14,
        )
        try:
            fig.savefig(path, dpi=90)
        except OSError as e:
            raise UsageError(f"--plot {path}: cannot write ({e.strerror})") from None
        finally:
            plt.close(fig)


def plot_formats() -> dict[str, str]:
    """File types --plot can write (matplotlib's), by suffix."""
    from rover_hil import early_signals

    with early_signals.held():  # matplotlib's C extensions
        from matplotlib.backend_bases import FigureCanvasBase
    return FigureCanvasBase.get_supported_filetypes()
