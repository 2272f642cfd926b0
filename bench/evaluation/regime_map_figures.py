"""Heat maps of the regime map: one figure per preset and quantity, one panel per strategy, the
kinematic boundary drawn over each panel.

The cells are drawn at their real braking limit and Turn Distance (edges half-way between grid
values), so the boundary a = (v_c^2 - v_t^2) / (2 D(TD)) is a curve in the panel's own units.
A cell without runs, or with a run that errored (not counted in its rate), is marked as such,
never shown as 0 %. matplotlib with the Agg backend.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patheffects  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from bench.evaluation.regime_map import DISTANCE_TEXT, braking_needed  # noqa: E402

# quantity -> (cell key, title, colour map, rate: 0..1 shown in %)
QUANTITIES = {
    "success": ("success_rate", "success rate (reached and stopped, never left the road or its route)", "RdYlGn", True),
    "clean": ("clean_rate", "clean rate (success and no lane departure)", "RdYlGn", True),
    "speed_error": ("mse_speed", "mean squared speed error (m/s)\u00b2", "magma_r", False),
    "speed_error_after_launch": ("mse_after_launch", "mean squared speed error after the launch (m/s)\u00b2",
                                 "magma_r", False),
}
NO_RUNS = "#d9d9d9"
# Lines readable over every colour of both maps: a light core in a dark outline.
OUTLINE = [patheffects.withStroke(linewidth=4.2, foreground="black")]
BOUNDARY = {"color": "#00e5ff", "lw": 2.2, "path_effects": OUTLINE}
TRAINED = {"color": "white", "ls": (0, (3, 2)), "lw": 1.0,
           "path_effects": [patheffects.withStroke(linewidth=2.4, foreground="black")]}


def _edges(values: list[float]) -> np.ndarray:
    """Cell edges half-way between grid values; the outer ones half a step out."""
    v = np.asarray(sorted(values), dtype=float)
    if len(v) == 1:
        return np.array([v[0] * 0.75, v[0] * 1.25])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate(([v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]))


def _cell_text(cell: dict, key: str, rate: bool) -> str:
    if cell["runs"] == 0:
        return f"{cell['errors']} error{'s' * (cell['errors'] != 1)}" if cell["errors"] else "no runs"
    count = key.split("_")[0]
    text = f"{cell[count]}/{cell['runs']}" if rate else ("n/a" if cell[key] is None else f"{cell[key]:.3f}")
    return text + (f"\n+{cell['errors']} err" if cell["errors"] else "")


def heat_maps(summary: dict, out: Path) -> list[Path]:
    """Every preset's figures (a quantity no cell has is left out); the paths written."""
    written = []
    for preset, per in summary["presets"].items():
        cells = [c for cs in per["strategies"].values() for c in cs]
        for quantity, (key, title, cmap, rate) in QUANTITIES.items():
            if not rate and all(c[key] is None for c in cells):
                continue
            path = out / f"regime_map_{_safe(per['name'])}_{quantity}.png"
            _figure(summary["grid"], per, key, title, cmap, rate, path)
            written.append(path)
    return written


def _figure(grid: dict, per: dict, key: str, title: str, cmap: str, rate: bool, path: Path) -> None:
    strategies = list(per["strategies"])
    ncols = min(3, len(strategies) + 1)
    nrows = math.ceil((len(strategies) + 1) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.9 * nrows), squeeze=False,
                             constrained_layout=True)
    braking, tds = sorted(grid["braking"]), sorted(grid["turn_distances"])
    xe, ye = _edges(tds), _edges(braking)
    values = [c[key] for cs in per["strategies"].values() for c in cs if c[key] is not None]
    vmax = 1.0 if rate else max(values, default=1.0) or 1.0
    norm = matplotlib.colors.Normalize(0.0, vmax)
    colours = matplotlib.colormaps[cmap]
    mesh = None
    for ax, strategy in zip(axes.flat, strategies):
        grid_v = np.full((len(braking), len(tds)), np.nan)
        by_xy = {(c["ecu_max_decel"], c["turn_distance"]): c for c in per["strategies"][strategy]}
        for i, b in enumerate(braking):
            for j, td in enumerate(tds):
                c = by_xy[(b, td)]
                if c["runs"] and c[key] is not None:
                    grid_v[i, j] = c[key]
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(grid_v), cmap=colours, norm=norm, edgecolors="white",
                             linewidth=1.0)
        for i, b in enumerate(braking):
            for j, td in enumerate(tds):
                c = by_xy[(b, td)]
                box = (xe[j], ye[i]), xe[j + 1] - xe[j], ye[i + 1] - ye[i]
                if not c["runs"] or c[key] is None:
                    ax.add_patch(Rectangle(*box, facecolor=NO_RUNS, edgecolor="white", hatch="xx", lw=1.0))
                elif c["errors"]:
                    ax.add_patch(Rectangle(*box, fill=False, edgecolor="black", hatch="//", lw=0.0, alpha=0.5))
                v = grid_v[i, j]
                fill = NO_RUNS if np.isnan(v) else colours(norm(v))
                ax.text(td, b, _cell_text(c, key, rate), ha="center", va="center", fontsize=8, zorder=4,
                        color="white" if _luminance(fill) < 0.45 else "black",
                        bbox={"boxstyle": "round,pad=0.15", "fc": fill, "ec": "none"})
        x = np.linspace(xe[0], xe[-1], 400)
        x = x[x > 0]  # the outer edge may reach 0 or below (TDs 0.3, 0.9): no boundary without a distance
        needed = np.array([braking_needed(strategy, v, per["cruise_speed"], per["turn_speed"]) for v in x])
        ax.plot(x, needed, zorder=3, **BOUNDARY)
        if needed.max() < ye[0] or needed.min() > ye[-1]:  # say where the curve is when it is off the panel
            below = needed.max() < ye[0]
            end = tds[0] if below else tds[-1]
            a = braking_needed(strategy, end, per["cruise_speed"], per["turn_speed"])
            ax.annotate(f"boundary {'below' if below else 'above'} the grid: a = {a:.2f} m/s\u00b2 at TD = {end:g} m",
                        (0.5, 0.02 if below else 0.98), xycoords="axes fraction", ha="center",
                        va="bottom" if below else "top", fontsize=8, zorder=5,
                        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "#00a5bf"})
        ax.axvline(per["train_turn_distance"], zorder=3, **TRAINED)
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_xticks(tds, [f"{v:g}" for v in tds])
        ax.set_yticks(braking, [f"{v:g}" for v in braking])
        ax.set_xlabel("selector's Turn Distance TD (m)")
        ax.set_ylabel("ECU braking limit a (m/s\u00b2)")
        ax.set_title(f"{strategy}   ({DISTANCE_TEXT[strategy]})", fontsize=10)
    legend_ax = axes.flat[len(strategies)]
    for ax in list(axes.flat)[len(strategies) + 1:]:
        ax.axis("off")
    legend_ax.axis("off")
    handles = [Line2D([], [], **BOUNDARY, label="kinematic boundary\n"
                      "v_c\u00b2 \u2212 v_t\u00b2 = 2 a D (above it: room to brake)"),
               Line2D([], [], **TRAINED, label=f"training Turn Distance ({per['train_turn_distance']:g} m)"),
               Patch(facecolor=NO_RUNS, hatch="xx", edgecolor="white", label="no runs (or all errored)"),
               Patch(fill=False, hatch="//", edgecolor="black", label="a run errored (not counted)")]
    legend_ax.legend(handles=handles, loc="upper left", fontsize=8.5, frameon=False)
    legend_ax.text(0.0, 0.38, _caption(per, key), transform=legend_ax.transAxes, fontsize=8, va="top",
                   wrap=True)
    if mesh is not None:
        bar = fig.colorbar(mesh, ax=axes[:, :].ravel().tolist(), shrink=0.6, pad=0.01)
        bar.set_label(title.split(" (")[0] if rate else "(m/s)\u00b2")
        if rate:
            bar.set_ticks([0, 0.25, 0.5, 0.75, 1.0], labels=["0 %", "25 %", "50 %", "75 %", "100 %"])
    fig.suptitle(f"Regime map, preset {per['name']}: {title}", fontsize=12)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _caption(per: dict, key: str) -> str:
    what = {"success_rate": "cells: successes / runs", "clean_rate": "cells: clean runs / runs"}.get(
        key, "cells: mean over the runs")
    return (f"v_c = {per['cruise_speed']:g} m/s (Follow Lane cruise), v_t = {per['turn_speed']:g} m/s\n"
            "(turn speed) of the preset; D = the distance before the\n"
            "turn's instruction over which the strategy slows the car:\n"
            "basic, interface TD; transition TD + 3 v_c/8;\n"
            "interpolation 2 TD (its ramp is the TD before the\n"
            "window); hybrid 2 TD + 3 v_c/8.\n"
            f"{what} (errored runs apart).")


def _luminance(rgba) -> float:
    r, g, b = matplotlib.colors.to_rgb(rgba)
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
