"""`rover-hil report SWEEP_DIR`: box plots of a sweep's figures against each of its axes,
one box per mode in each group (e.g. the distance error per mode per slope), from
results.csv, and the aggregate table again."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from rover_hil.errors import UsageError
from rover_hil.sweep.results import FIGURE_SUFFIXES

UNITS = {"distance_error_m": ("m", 1.0), "orientation_error_deg": ("deg", 1.0)}


def is_sweep_dir(path: Path) -> bool:
    return (path / "results.csv").is_file() and (path / "grid.yaml").is_file()


def read_results(path: Path) -> list[dict[str, str]]:
    try:
        with open(path / "results.csv", newline="") as f:
            return list(csv.DictReader(f))
    except (OSError, csv.Error) as e:
        raise UsageError(f"{path / 'results.csv'}: cannot read ({e})") from None


def _float(v: str | None) -> float | None:
    try:
        x = abs(float(v))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _sort_key(v: str) -> tuple[int, Any]:
    try:
        return (0, float(v))
    except ValueError:
        return (1, v)


def make_plots(sweep_dir: Path, out: Path) -> list[str]:
    """One PNG per figure and axis (besides mode and seed); the written file names."""
    from rover_hil.plotting import pyplot

    plt = pyplot()

    rows = [r for r in read_results(sweep_dir) if r.get("status") == "ok"]
    if not rows:
        return []
    axes = [k.removeprefix("axis.") for k in rows[0] if k.startswith("axis.")]
    modes = sorted({r.get("axis.mode", "") for r in rows}, key=_sort_key)
    groupings = [a for a in axes if a not in ("mode", "seed")] or [""]
    figures = [f for f in FIGURE_SUFFIXES if f in rows[0]]
    written = []
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for fig_name in figures:
        unit = UNITS.get(fig_name.split(".")[0], ("", 1.0))[0]
        for axis in groupings:
            groups = sorted({r.get(f"axis.{axis}", "") for r in rows}, key=_sort_key)
            fig, ax = plt.subplots(figsize=(max(5, 1.6 * len(groups) * max(len(modes), 1)), 4.5))
            width = 0.8 / max(len(modes), 1)
            handles = []
            for j, mode in enumerate(modes):
                data, pos = [], []
                for i, g in enumerate(groups):
                    vals = [
                        v
                        for r in rows
                        if r.get("axis.mode", "") == mode and r.get(f"axis.{axis}", "") == g
                        for v in [_float(r.get(fig_name))]
                        if v is not None
                    ]
                    if vals:
                        data.append(vals)
                        pos.append(i + (j - (len(modes) - 1) / 2) * width)
                if not data:
                    continue
                bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True)
                for box in bp["boxes"]:
                    box.set_facecolor(colors[j % len(colors)])
                    box.set_alpha(0.6)
                handles.append((bp["boxes"][0], mode or "all"))
            ax.set_xticks(range(len(groups)))
            ax.set_xticklabels([f"{axis} {g}" if axis else "all runs" for g in groups])
            ax.set_ylabel(f"|{fig_name}| [{unit}]")
            ax.set_title(f"{fig_name} per mode" + (f" per {axis}" if axis else ""))
            if handles:
                ax.legend([h for h, _ in handles], [n for _, n in handles], fontsize=8)
            ax.grid(alpha=0.3, axis="y")
            name = f"box-{fig_name.replace('.', '-')}" + (f"-by-{axis}" if axis else "") + ".png"
            fig.tight_layout()
            fig.savefig(out / name, dpi=110)
            plt.close(fig)
            written.append(name)
    return written
