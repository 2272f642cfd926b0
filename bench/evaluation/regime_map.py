"""The regime map: per regime preset and strategy, success, clean rate and speed error over a grid
of the ECU's braking limit x the selector's Turn Distance (issue 11, item 4).

    python -m bench eval --regime-map [--presets robust,paper] [--braking 1.0,1.5,2.0,3.0,4.5]
        [--turn-distances 0.3,0.45,0.6,0.9,1.2] [--routes 8] [--layouts paper@default,random:10007]

Both axes are run-time knobs (no retraining): a cell is a set of runs with the RunConfig fields
`regime` (the preset), `ecu_max_decel` (m/s^2) and `turn_distance` (m), one per route: the
paper's route and `--routes` seeded routes of a held-out layout by default. The campaign's planner
and workers run them (campaign.plan_tasks, run_tasks: one runner, results.csv a row per run).

Written to the folder: `regime_map.json` and `regime_map.csv` (per preset, strategy and cell:
runs, success and clean counts with 95 % Wilson intervals, mean squared speed error, the error
after the launch where the summaries have it), and heat maps `regime_map_<preset>_<quantity>.png`
(regime_map_figures.py). Over each heat map the kinematic boundary: a car at cruise speed v_c can
be slowed to the turn speed v_t before the turn when v_c^2 - v_t^2 <= 2 a D, with a the braking
limit and D the distance before the turn's instruction over which the strategy slows the car
(`distance_available`). `--replot` redraws the outputs of a folder from its results.csv.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

from selector.config_checks import ConfigError
from selector.selector_config import Strategy, transition_distance
from track_tiles.generator import HOLDOUT_SEED_BASE

from bench.evaluation.campaign import (Arm, base_settings, check_flags, check_layouts, check_settings, numbers, plan_tasks,
                                       report_errors, run_tasks)
from bench.evaluation.tables import mean, rates, truthy
from bench.drive.regime import RANGES as REGIME_RANGES, load_regime
from bench.evaluation.store import hold_folder
from bench.output import OutputError, check_writable

DEFAULT_PRESETS = ("robust", "paper")
DEFAULT_BRAKING = (1.0, 1.5, 2.0, 3.0, 4.5)  # m/s^2; today's ECU brakes at 3
DEFAULT_TURN_DISTANCES = (0.3, 0.45, 0.6, 0.9, 1.2)  # m; the networks were trained at 0.6
DEFAULT_LAYOUTS = ("paper@default", f"random:{HOLDOUT_SEED_BASE + 7}")
DEFAULT_ROUTES = 8
BRAKING_RANGE = REGIME_RANGES["ecu_max_decel"]  # a cell's braking is its ECU's: the regime's own range
TURN_DISTANCE_RANGE = REGIME_RANGES["turn_distance"]
RESULTS = "results.csv"
MAP_JSON = "regime_map.json"
MAP_CSV = "regime_map.csv"


# ----------------------------------------------------------------------------- the boundary


def distance_available(strategy: Strategy | str, turn_distance: float, cruise_speed: float) -> float:
    """m before the turn's instruction over which `strategy` slows the car from cruise speed:
    basic and interface from the turn window (TD); transition adds the Transition Distance
    (3 v_c / 8) before it; interpolation ramps over the TD before the window (2 TD); hybrid both."""
    td, tr = turn_distance, transition_distance(cruise_speed)
    return {Strategy.BASIC: td, Strategy.INTERFACE: td, Strategy.TRANSITION: td + tr,
            Strategy.INTERPOLATION: 2 * td, Strategy.HYBRID: 2 * td + tr}[Strategy(strategy)]


def braking_needed(strategy: Strategy | str, turn_distance: float, cruise_speed: float, turn_speed: float) -> float:
    """m/s^2 that brings the car from cruise to turn speed within the strategy's distance: the
    kinematic boundary v_c^2 - v_t^2 = 2 a D."""
    return (cruise_speed ** 2 - turn_speed ** 2) / (2 * distance_available(strategy, turn_distance, cruise_speed))


DISTANCE_TEXT = {Strategy.BASIC: "D = TD", Strategy.INTERFACE: "D = TD", Strategy.TRANSITION: "D = TD + 3 v_c/8",
                 Strategy.INTERPOLATION: "D = 2 TD", Strategy.HYBRID: "D = 2 TD + 3 v_c/8"}


# ----------------------------------------------------------------------------- regimes


@dataclass(frozen=True)
class RegimeFacts:
    """What the map needs of a preset: its speeds (the boundary) and its training Turn Distance."""

    preset: str  # as given: a preset name or a YAML path
    name: str
    cruise_speed: float  # m/s, Follow Lane
    turn_speed: float  # m/s, turns and Transition
    train_turn_distance: float  # m
    source: str  # where the values came from


def regime_facts(preset: str) -> RegimeFacts:
    """The preset's speeds and training Turn Distance (`bench.drive.regime`)."""
    r = load_regime(preset)
    return RegimeFacts(preset, r.name, float(r.cruise_speed), float(r.turn_speed), float(r.turn_distance),
                       "bench.drive.regime")


# ----------------------------------------------------------------------------- grid and summary


def grid_arms(presets: Sequence[str], braking: Sequence[float], turn_distances: Sequence[float],
              strategies: Sequence[str]) -> list[Arm]:
    """One arm per preset, strategy and cell."""
    return [Arm(f"{s}@{p},decel={b:g},td={td:g}", Strategy(s),
                {"regime": p, "ecu_max_decel": float(b), "turn_distance": float(td)})
            for p in presets for b in braking for td in turn_distances for s in strategies]


def _key(preset: Any, strategy: Any, decel: Any, td: Any) -> tuple[str, str, float, float]:
    return (str(preset), str(strategy), round(float(decel), 6), round(float(td), 6))


def summarise_map(rows: list[dict], grid: dict, facts: dict[str, RegimeFacts]) -> dict:
    """Per preset, strategy and cell: runs (errored runs apart: not counted in the rates), success
    and clean counts with Wilson intervals, speed errors, and the cell's side of the boundary."""
    by_cell: dict[tuple, list[dict]] = {}
    for r in rows:
        by_cell.setdefault(_key(r["regime"], r["strategy"], r["ecu_max_decel"], r["turn_distance"]), []).append(r)
    presets: dict[str, Any] = {}
    for p in grid["presets"]:
        f = facts[p]
        per_strategy: dict[str, list[dict]] = {}
        for s in grid["strategies"]:
            cells = []
            for b in grid["braking"]:
                for td in grid["turn_distances"]:
                    rs = by_cell.get(_key(p, s, b, td), [])
                    ok = [r for r in rs if not r.get("error")]
                    arrived = [r for r in ok if truthy(r.get("success"))]
                    needed = braking_needed(s, td, f.cruise_speed, f.turn_speed)
                    cells.append({"ecu_max_decel": b, "turn_distance": td, "planned": grid["routes_per_cell"],
                                  **rates(ok), "errors": len(rs) - len(ok),
                                  "mse_speed": mean([r.get("mean_squared_speed_error") for r in ok]),
                                  "mse_after_launch": mean([r.get("mse_after_launch") for r in ok]),
                                  "time_s": mean([r.get("time_to_destination") for r in arrived]),
                                  "distance_available": round(distance_available(s, td, f.cruise_speed), 6),
                                  "braking_needed": round(needed, 6), "kinematically_possible": b >= needed})
            per_strategy[s] = cells
        presets[p] = {**asdict(f), "strategies": per_strategy}
    return {"grid": grid, "boundary": "v_c^2 - v_t^2 = 2 a D; D per strategy: " + "; ".join(
        f"{s}: {DISTANCE_TEXT[Strategy(s)]}" for s in grid["strategies"]) + " (TD = the selector's Turn Distance, "
            "v_c cruise and v_t turn speed of the preset); a cell is kinematically possible when a >= the braking "
            "needed", "presets": presets}


CSV_FIELDS = ("preset", "strategy", "ecu_max_decel", "turn_distance", "planned", "runs", "errors", "success",
              "success_rate", "success_lo", "success_hi", "clean", "clean_rate", "clean_lo", "clean_hi", "mse_speed",
              "mse_after_launch", "time_s", "distance_available", "braking_needed", "kinematically_possible")


def write_map(out: Path, summary: dict, extra: dict | None = None) -> list[Path]:
    """regime_map.json, regime_map.csv and the heat maps; the paths written."""
    from bench.evaluation.regime_map_figures import heat_maps

    (out / MAP_JSON).write_text(json.dumps({**(extra or {}), **summary}, indent=2, allow_nan=False) + "\n")
    with (out / MAP_CSV).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        writer.writeheader()
        for p, per in summary["presets"].items():
            for s, cells in per["strategies"].items():
                for c in cells:
                    writer.writerow({"preset": p, "strategy": s, **{k: c[k] for k in CSV_FIELDS if k in c},
                                     "success_lo": c["success_ci95"][0], "success_hi": c["success_ci95"][1],
                                     "clean_lo": c["clean_ci95"][0], "clean_hi": c["clean_ci95"][1]})
    return [out / MAP_JSON, out / MAP_CSV, *heat_maps(summary, out)]


def run_map(out: str | Path, grid: dict, facts: dict[str, RegimeFacts], base: dict, workers: int, seed: int = 0,
            progress: bool = True) -> tuple[list[dict], float, list[Path]]:
    """Every cell's runs through the campaign's runner; the map's outputs (also of an interrupted map)."""
    with hold_folder(out):  # one writer of the folder, before plan_tasks rewrites its layouts
        return _run_map(Path(out), grid, facts, base, workers, seed, progress)


def _run_map(out: Path, grid: dict, facts: dict[str, RegimeFacts], base: dict, workers: int, seed: int,
             progress: bool) -> tuple[list[dict], float, list[Path]]:
    arms = grid_arms(grid["presets"], grid["braking"], grid["turn_distances"], grid["strategies"])
    tasks = plan_tasks(out, grid["layouts"], grid["routes"], arms, base, seed)
    grid = {**grid, "routes_per_cell": len(tasks) // len(arms)}
    rows: list[dict] = []
    t0 = time.perf_counter()
    try:
        run_tasks(tasks, workers, progress, rows, out / RESULTS, desc="regime map")
    finally:
        wall = time.perf_counter() - t0
        written = write_map(out, summarise_map(rows, grid, facts),
                            {"wall_s": round(wall, 1), "workers": workers, "runs": len(rows), "of": len(tasks)})
    return rows, wall, written


def replot(out: Path) -> list[Path]:
    """The map's outputs again from a folder's results.csv and the grid of its regime_map.json."""
    try:
        old = json.loads((out / MAP_JSON).read_text())
        with (out / RESULTS).open(newline="") as f:
            rows = list(csv.DictReader(f))
        facts = {p: RegimeFacts(**{k: v[k] for k in RegimeFacts.__dataclass_fields__})
                 for p, v in old["presets"].items()}
        grid = old["grid"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"--replot: {out} holds no regime map to redraw ({type(exc).__name__}: {exc})") from None
    keep = {k: old[k] for k in ("wall_s", "workers", "runs", "of") if k in old}
    return write_map(out, summarise_map(rows, grid, facts), keep)


# ----------------------------------------------------------------------------- command line


def add_regime_map_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("regime map (--regime-map)")
    g.add_argument("--regime-map", action="store_true",
                   help="run the regime map: braking limit x Turn Distance per preset and strategy, heat maps")
    g.add_argument("--presets", default=",".join(DEFAULT_PRESETS),
                   help=f"regime presets or YAML files (default {','.join(DEFAULT_PRESETS)})")
    g.add_argument("--braking", default=",".join(map(str, DEFAULT_BRAKING)),
                   help=f"the ECU's braking limits, m/s^2 (default {','.join(map(str, DEFAULT_BRAKING))})")
    g.add_argument("--turn-distances", default=",".join(map(str, DEFAULT_TURN_DISTANCES)),
                   help=f"the selector's Turn Distances, m (default {','.join(map(str, DEFAULT_TURN_DISTANCES))})")
    g.add_argument("--replot", action="store_true", help="redraw the map of --out from its results.csv, no runs")


MAP_ONLY = {"--presets": ("presets", ",".join(DEFAULT_PRESETS)),
            "--braking": ("braking", ",".join(map(str, DEFAULT_BRAKING))),
            "--turn-distances": ("turn_distances", ",".join(map(str, DEFAULT_TURN_DISTANCES))),
            "--replot": ("replot", False)}


def map_only_flags(args: argparse.Namespace) -> list[str]:
    """The options of the map given without --regime-map (their values are not the defaults)."""
    return [flag for flag, (name, default) in MAP_ONLY.items() if getattr(args, name) != default]


def main_from_args(args: argparse.Namespace, strategies: list[str]) -> int:
    """`python -m bench eval --regime-map ...` (campaign.main hands over after its own checks)."""
    out = Path(args.out or "build/regime-map")
    try:
        if args.ablations or args.regime is not None:
            raise ConfigError("--regime-map takes its regimes from --presets and has no --ablations")
        if args.replot:  # it rewrites the map's files: not while a map runs there (no folder: replot says so)
            with hold_folder(out) if out.is_dir() else contextlib.nullcontext():
                written = replot(out)
            print(f"regime map redrawn: {', '.join(str(p) for p in written)}")
            return 0
        presets = list(dict.fromkeys(s.strip() for s in args.presets.split(",") if s.strip()))  # each once
        braking = sorted(set(numbers(args.braking, "--braking", BRAKING_RANGE)))
        tds = sorted(set(numbers(args.turn_distances, "--turn-distances", TURN_DISTANCE_RANGE)))
        if not presets:
            raise ConfigError("--presets: give at least one regime preset")
        facts = {p: regime_facts(p) for p in presets}
        base = base_settings(args)
        check_flags(base)
        for arm in grid_arms(presets, braking, tds, strategies[:1]):
            check_settings({**base, **arm.settings, "strategy": arm.strategy})
        layouts = check_layouts(args.layouts, DEFAULT_LAYOUTS)
        check_writable(out)  # before any worker starts
        grid = {"presets": presets, "braking": braking, "turn_distances": tds, "strategies": strategies,
                "layouts": layouts, "routes": args.routes or DEFAULT_ROUTES}
        with hold_folder(out):  # one campaign or map per folder, refused before its header
            return _run(args, grid, facts, base, out)
    except (ConfigError, OutputError) as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace, grid: dict, facts: dict[str, RegimeFacts], base: dict, out: Path) -> int:
    """The map of the checked command line, its folder held."""
    presets, braking, tds, strategies, layouts = (grid[k] for k in ("presets", "braking", "turn_distances",
                                                                    "strategies", "layouts"))
    cells = len(presets) * len(braking) * len(tds) * len(strategies)
    print(f"regime map: {len(presets)} presets x {len(braking)} braking limits x {len(tds)} Turn Distances x "
          f"{len(strategies)} strategies = {cells} cells, each on the routes of {', '.join(layouts)} "
          f"({grid['routes']} seeded per layout without @ROUTE); {args.workers} workers, ECU {args.ecu} -> {out}",
          flush=True)
    try:
        rows, wall, written = run_map(out, grid, facts, base, args.workers, args.seed)
    except ConfigError as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"eval: interrupted; the runs that finished are in {out}/{RESULTS}, the map of them in {out}/{MAP_JSON}",
              file=sys.stderr)
        return 130
    report_errors(rows, wall, args.workers, f"{out}/{RESULTS}")
    print(f"regime map: {', '.join(str(p) for p in written)}")
    return 0
