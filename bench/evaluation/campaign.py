"""The evaluation campaign: many seeded routes on several layouts, every strategy, in parallel.

    python -m bench eval [--layouts paper,city,random:10001,random:10002] [--routes 25] [--workers 2]

Beyond the paper's single route. Each layout gets `--routes` seeded random routes (start and goal
on straight mats, reachable, at least 6 mats apart along the lanes), written into a
layout file of the campaign folder (`layouts/<name>.yaml`), so every run of the campaign is an
ordinary `python -m bench run --layout layouts/<name>.yaml --route rN --strategy S` that anyone
can repeat alone; `LAYOUT@ROUTE` (e.g. `paper@default`) takes the layout's own named route
instead. Random layouts use generator seeds >= 10000: no training data came from them
(bench/drive/record.py's hold-out rule).

Runs go to worker processes (`--workers`, default the number of cores); each run starts its own
actuator-emulator and capture processes on its own bus (a fresh run id: its own udp_multicast
group and port, or vcan0 where the user chose it), so parallel runs never hear each other.
Results: `results.csv` (a row per run, written as runs finish: an interrupted campaign keeps what
it has, and gets the tables of those; `capture_complete` False marks a run whose CAN log is
incomplete), `table.md` and `table.json` (per arm and layout: success and clean rates with their
95 % Wilson intervals, mean squared speed error, time, lateral offset; clean = success without a
lane departure, the summary's `clean` where it has one). An *arm* is a strategy with settings:
the five strategies, plus ablations (`--ablations`): interpolation of speed and steering, and a
sweep of the selector's Turn Distance against the training value. `--regime-map` runs a grid of
braking limit x Turn Distance per regime preset instead (bench/evaluation/regime_map.py).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml

from selector.config_checks import ConfigError, finite_number
from selector.selector_config import Strategy
from track_tiles.generator import HOLDOUT_SEED_BASE, random_layout, route_pose_yaml  # seeds >= it: never trained on
from track_tiles.layout import Layout, LayoutError, load_layout
from track_tiles.network import build_network

from bench.arguments import OneLineErrorParser
from bench.drive.config import EcuKind, Figures, RunConfig, build_config
from bench.output import OutputError, check_writable
from .tables import format_table, summarise_results



@dataclass(frozen=True)
class Arm:
    """One configuration of the selector evaluated on every route: a strategy and its settings."""

    name: str
    strategy: Strategy
    settings: dict = field(default_factory=dict)  # RunConfig overrides (blend_steering, turn_distance, ...)


def default_arms(strategies: Sequence[Strategy] = tuple(Strategy)) -> list[Arm]:
    return [Arm(s.value, s) for s in map(Strategy, strategies)]


def ablation_arms(train_turn_distance: float, sweep: Sequence[float] = (0.5, 0.75, 1.5, 2.0)) -> list[Arm]:
    """Speed+steering interpolation, and the Turn Distance mismatch ("garbage in, garbage out"):
    the selector's Turn Distance at multiples of the training value, basic and interpolation."""
    arms = [Arm("interpolation+steering", Strategy.INTERPOLATION, {"blend_steering": True})]
    for k in sweep:
        d = round(train_turn_distance * k, 3)
        arms.append(Arm(f"basic@td={d:g}", Strategy.BASIC, {"turn_distance": d}))
        arms.append(Arm(f"interpolation@td={d:g}", Strategy.INTERPOLATION, {"turn_distance": d}))
    return arms


# ----------------------------------------------------------------------------- routes


def _base_layout(spec: str) -> Layout:
    if spec.startswith("random:"):
        seed = spec.split(":", 1)[1]
        if not seed.isdigit():
            raise ConfigError(f"--layouts: {spec}: SEED must be a whole number >= 0 (>= {HOLDOUT_SEED_BASE}: "
                              "held out from training)")
        return random_layout(int(seed))
    try:
        return load_layout(spec)
    except LayoutError as exc:
        raise ConfigError(f"--layouts: {' '.join(str(exc).split())}") from None


def check_layouts(text: str | None, default: Sequence[str]) -> list[str]:
    """The layout specs of `--layouts` (the default when not given), each loaded once: a name, file
    or seed that is not a layout, or two specs whose runs would share a folder (one layout name
    seeded twice, one named route twice), is one line before any run starts."""
    layouts = [s.strip() for s in (text if text is not None else ",".join(default)).split(",") if s.strip()]
    if not layouts:
        raise ConfigError("--layouts: give at least one layout (shipped name, file, random:SEED; LAYOUT@ROUTE)")
    seen: dict[tuple[str, str | None], str] = {}  # (layout name, route; None: seeded) -> its spec
    for spec in layouts:
        base, at, named = spec.partition("@")
        if not base:
            raise ConfigError(f"--layouts: {spec}: no layout before @ (LAYOUT@ROUTE, e.g. paper@default)")
        layout = _base_layout(base)
        # `paper@` ran seeded random routes instead of the named ones asked for
        for route in (_named_routes(layout, base, named) if at else [None]):
            # seeded routes go into layouts/<name>.yaml, every run into runs/<name>/<route>/
            if (layout.name, route) in seen:
                raise ConfigError(f"--layouts: {seen[layout.name, route]} and {spec} are both layout "
                                  f"'{layout.name}'{f' route {route}' if route else ''}: their runs would share "
                                  f"runs/{layout.name}/ and be counted twice; give each once")
            seen[layout.name, route] = spec
    return layouts


def _named_routes(layout, spec: str, named: str) -> list[str]:
    """The routes of `LAYOUT@ROUTE[+ROUTE]`, each one the layout has (else one line)."""
    names = [r for r in named.split("+") if r]
    missing = [r for r in names if r not in layout.routes]
    if missing or not names:
        raise ConfigError(f"--layouts: {spec}@{named}: no route {', '.join(missing) or '(none given after @)'} "
                          f"(its routes: {', '.join(layout.routes) or 'none'})")
    return names


def campaign_layout(spec: str, n_routes: int, seed: int, min_mats: int = 6) -> str:
    """YAML of the layout `spec` with `n_routes` seeded random routes r0..r{n-1} (no others)."""
    layout = _base_layout(spec)
    net = build_network(layout)
    lanes = net.directed_lanes()
    straight = [i for i, lane in enumerate(lanes) if net.is_route_end_lane(lane)]
    if not straight:
        raise ConfigError(f"layout {spec}: no straight mat for a route to start or end on")
    rng = random.Random(f"{spec}/{seed}")
    routes: list[str] = []
    for _ in range(200 * n_routes):
        if len(routes) == n_routes:
            break
        a = rng.choice(straight)
        depth = net.lanes_reachable(lanes, a)
        far = [i for i in straight if depth.get(i, -1) >= min_mats]
        if not far:
            continue
        b = rng.choice(far)
        routes.append(f"  r{len(routes)}:\n    start: {route_pose_yaml(net, lanes[a])}\n"
                      f"    goal: {route_pose_yaml(net, lanes[b])}\n")
    if len(routes) < n_routes:
        raise ConfigError(f"layout {spec}: found only {len(routes)} routes of >= {min_mats} mats")
    name = layout.name if not spec.startswith("random:") else f"random-{spec.split(':', 1)[1]}"
    tiles = yaml.safe_load(layout.grid_text)["tiles"]  # grid_text is the layout file's whole text
    if isinstance(tiles, list):  # the grid as a YAML list of rows, as the layout format allows
        tiles = "\n".join(str(row) for row in tiles)
    grid = "\n".join("  " + line for line in tiles.strip("\n").splitlines())
    return (f"name: {name}\ndescription: campaign copy of {spec} with {n_routes} random routes (seed {seed})\n"
            f"tiles: |\n{grid}\nroutes:\n" + "".join(routes))


# ----------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class Task:
    layout_file: str
    layout: str
    route: str
    arm: Arm
    out: str
    base: dict  # RunConfig values common to every run

    def settings(self) -> dict:
        """The run's RunConfig values."""
        return {**self.base, **self.arm.settings, "layout": self.layout_file, "route": self.route,
                "strategy": self.arm.strategy, "out": self.out}


# The regime knobs of a run (RunConfig fields), copied into its row so that a row says its cell.
KNOB_FIELDS = ("regime", "ecu_max_decel", "turn_distance")
RESULT_FIELDS = ("layout", "route", "arm", "strategy", *KNOB_FIELDS, "success", "clean", "result", "reason",
                 "time_to_destination", "mean_squared_speed_error", "mse_after_launch", "rms_lateral_offset",
                 "max_lateral_offset", "lane_departures", "interface_violations", "switches", "compute_ms_mean",
                 "capture_complete", "wall_s", "out", "error", "run_hash", "attempt", "node")


def is_clean(summary: dict) -> bool:
    """Success without a lane departure: the summary's `clean` where it has one, else derived."""
    if "clean" in summary:
        return bool(summary["clean"])
    return bool(summary.get("success")) and summary.get("lane_departures") == 0


def error_row(task: Task, error: str) -> dict[str, Any]:
    """The row of a run of `task` before it ran (`error` "") or that broke with `error`."""
    settings = task.settings()
    row: dict[str, Any] = {"layout": task.layout, "route": task.route, "arm": task.arm.name,
                           "strategy": str(task.arm.strategy), "out": task.out, "error": error,
                           **{k: settings[k] for k in KNOB_FIELDS if k in settings}}
    if error:
        row.update({"success": False, "clean": False, "reason": "error"})
    return row


def run_task(task: Task) -> dict[str, Any]:
    """One run in a worker process (imports here: the worker builds its own world)."""
    from bench.drive.run import drive_configured, prepare

    settings = task.settings()
    row = error_row(task, "")
    t0 = time.perf_counter()
    try:
        config = RunConfig(**settings)
        run = prepare(config)
        driven = drive_configured(config, run, log=lambda *a, **k: None)
        s = driven.summary  # what the run wrote into summary.json
        row.update({k: s[k] for k in RESULT_FIELDS if k in s and k not in ("layout", "route", *KNOB_FIELDS)})
        row["clean"] = is_clean(s)
        if not isinstance(row.get("result"), (str, type(None))):  # a structured verdict: one csv cell
            row["result"] = json.dumps(row["result"], sort_keys=True)
        row["compute_ms_mean"] = (s.get("compute_ms_per_cycle") or {}).get("mean")
        row["capture_complete"] = (s.get("capture") or {}).get("complete")  # False: can.log holds only part of the run
    except KeyboardInterrupt:  # Ctrl-C reaches the workers too: the run wrote what it had; the campaign stops
        row.update({"success": False, "clean": False, "reason": "interrupted", "error": "interrupted"})
    except Exception as exc:  # a broken run is a result too (and must not end the campaign)
        row.update({"success": False, "clean": False, "reason": "error", "error": f"{type(exc).__name__}: {exc}"})
    row["wall_s"] = round(time.perf_counter() - t0, 2)
    return row


def plan_tasks(out: Path, layouts: Sequence[str], routes: int, arms: Sequence[Arm], base: dict,
               seed: int = 0) -> list[Task]:
    """Every run of a campaign: per layout spec its routes (`routes` seeded ones written into
    `out/layouts/`, or `LAYOUT@ROUTE[+ROUTE]`: the layout's own named routes), times every arm."""
    (out / "layouts").mkdir(parents=True, exist_ok=True)
    tasks: list[Task] = []
    planned: dict[str, str] = {}  # run folder -> the --layouts spec that planned it
    for spec in layouts:
        spec, at, named = spec.partition("@")
        if at:
            layout = _base_layout(spec)
            names = _named_routes(layout, spec, named)
            name, path = layout.name, spec  # a shipped name or a layout file: what RunConfig.layout takes
        else:
            text = campaign_layout(spec, routes, seed)
            name = text.split("\n", 1)[0].split(":", 1)[1].strip()
            path = str(out / "layouts" / f"{name}.yaml")
            Path(path).write_text(text)
            names = [f"r{r}" for r in range(routes)]
        for route in names:
            for arm in arms:
                folder = str(out / "runs" / name / route / _safe(arm.name))
                if folder in planned:  # two runs in one folder: they overwrote each other, one row twice
                    other = planned[folder]
                    raise ConfigError(f"--layouts: {other} and {spec + at + named} are both the layout `{name}`: "
                                      f"their runs would share {Path(folder).parent.parent}; give it once"
                                      if other != spec + at + named else f"--layouts: {other} given twice")
                planned[folder] = spec + at + named
                tasks.append(Task(path, name, route, arm, folder, base))
    return tasks


def run_campaign(out: str | Path, layouts: Sequence[str], routes: int, arms: Sequence[Arm], base: dict,
                 workers: int, seed: int = 0, progress: bool = True, engine=None) -> tuple[list[dict], float]:
    """Plan the campaign, run what of it is not finished on `engine` (default the local worker
    processes), and keep table.md / table.json of the finished runs up to date (from the store)."""
    from bench.evaluation.store import hold_folder

    out = Path(out)
    with hold_folder(out):  # before plan_tasks rewrites layouts/: another campaign's runs read them
        return _run_campaign(out, layouts, routes, arms, base, workers, seed, progress, engine)


def _run_campaign(out: Path, layouts: Sequence[str], routes: int, arms: Sequence[Arm], base: dict,
                  workers: int, seed: int, progress: bool, engine) -> tuple[list[dict], float]:
    tasks = plan_tasks(out, layouts, routes, arms, base, seed)
    t0 = time.perf_counter()
    rows: list[dict] = []
    meta = {"workers": workers, "engine": getattr(engine, "name", "local"), "routes_per_layout": routes,
            "layouts": list(layouts), "arms": [asdict(a) for a in arms], "of": len(tasks)}

    def tables() -> None:
        write_tables(out, {**meta, "wall_s": time.perf_counter() - t0})

    counts = run_tasks(tasks, workers, progress, rows, out / "results.csv", desc="campaign", engine=engine,
                       on_flush=tables)
    meta.update(counts)
    tables()
    return rows, time.perf_counter() - t0


TABLE_COLUMNS = ("arm", "layout", "success", "clean", "result", "mean_squared_speed_error", "mse_after_launch",
                 "time_to_destination", "rms_lateral_offset", "error")


def write_tables(out: Path, meta: dict) -> list[dict]:
    """table.md and table.json of the campaign in `out`, from its results store (the planned
    runs' latest rows)."""
    from bench.evaluation.store import current_runs

    rows = current_runs(out, TABLE_COLUMNS)
    groups = summarise_results(rows)
    (out / "table.json").write_text(json.dumps({**meta, "runs": len(rows), "groups": groups},
                                               indent=2, allow_nan=False) + "\n")
    (out / "table.md").write_text(format_table(groups) + "\n")
    return groups


def run_tasks(tasks: list[Task], workers: int, progress: bool, rows: list[dict], results_csv: Path,
              desc: str = "runs", engine=None, on_flush=None) -> dict:
    """The runs of `tasks` (bench/evaluation/runner.py: resumable, on the local worker processes or
    another engine); `workers` 0: one after the other in this process, for tests and debugging."""
    from bench.evaluation.runner import run_tasks as run

    return run(tasks, workers, progress, rows, results_csv, desc, engine=engine, on_flush=on_flush)


def _number(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"{name} must be a comma-separated list of numbers, got {text.strip()!r}") from None


def numbers(text: str, name: str, allowed: str) -> list[float]:
    """`--flag 1,2.5,3` as finite numbers inside `allowed`, else a ConfigError naming the flag."""
    values = [finite_number(name, _number(k, name), allowed) for k in text.split(",") if k.strip()]
    if not values:
        raise ConfigError(f"{name} must be a comma-separated list of numbers, got {text!r}")
    return values


def check_flags(base: dict) -> None:
    """The command line's RunConfig values, checked once before any worker starts; the error
    names the flag."""
    unknown = [k for k in base if k not in RunConfig.__dataclass_fields__]
    if unknown:
        raise ConfigError(f"--{unknown[0].replace('_', '-')}: this bench's runs have no `{unknown[0]}` setting")
    build_config(None, **base)


def check_settings(settings: dict) -> None:
    """A run's RunConfig values, checked here once rather than failing in each worker."""
    try:
        RunConfig(**settings)
    except TypeError as exc:  # a key RunConfig has no field for
        raise ConfigError(f"this bench's RunConfig does not take these settings ({exc})") from None


def weights_folder(settings: dict) -> Path:
    """The weights runs with these settings load (`RunConfig.weights_folder`)."""
    return Path(RunConfig(**settings).weights_folder())


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.=" else "_" for c in name)


EPILOG = """\
Interrupted (Ctrl-C, a lost worker or node), the same command again runs only the runs that are
missing. Two campaigns side by side: python -m bench eval compare OLD NEW (per arm and layout
old -> new, and the runs whose result changed)."""


def build_parser(prog: str = "python -m bench eval") -> argparse.ArgumentParser:
    from bench.evaluation.regime_map import add_regime_map_arguments

    p = OneLineErrorParser(prog=prog, description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[2],
                           formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("--out", default=None, help="campaign folder (default build/eval; build/regime-map with "
                                               "--regime-map)")
    p.add_argument("--layouts", default=None,
                   help="comma-separated shipped layouts, layout files, or random:SEED (SEED >= 10000: held out "
                        "from training), each with --routes seeded routes; LAYOUT@ROUTE takes the layout's own "
                        f"route (default {','.join(CAMPAIGN_LAYOUTS)}; with --regime-map "
                        "paper@default,random:10007)")
    p.add_argument("--routes", type=int, default=None,
                   help="seeded random routes per layout (default 25; 8 with --regime-map)")
    p.add_argument("--strategies", default=",".join(Strategy), help="comma-separated strategies (default all)")
    p.add_argument("--regime", default=None, help="the runs' regime: a preset or a YAML file (default robust)")
    p.add_argument("--ablations", action="store_true",
                   help="add speed+steering interpolation and a Turn Distance mismatch sweep")
    p.add_argument("--td-sweep", default="0.5,0.75,1.5,2.0",
                   help="with --ablations: the selector's Turn Distance as multiples of the training value "
                        "(default 0.5,0.75,1.5,2.0)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 2,
                   help="parallel runs (default: cores; 0: one after the other in this process; at most 4 per "
                        "core)")
    p.add_argument("--seed", type=int, default=0, help="seed of the routes (default 0)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local (default): worker processes of this machine; ray: every run a task on an existing "
                        "Ray cluster (--address), its files sent home")
    p.add_argument("--address", default="auto",
                   help="with --engine ray: the cluster, auto (the one this machine belongs to), HOST:PORT of its "
                        "head, or ray://HOST:PORT (Ray Client); default auto")
    p.add_argument("--ecu", choices=(EcuKind.EMULATOR.value, EcuKind.INPROCESS.value), default=EcuKind.EMULATOR.value,
                   help="emulator (default): each run on its own bus with its own emulator and capture "
                        "processes; inprocess: the same ECU logic in the run's process, no bus")
    p.add_argument("--time-limit", type=float, default=90.0, help="simulated seconds per run (default 90)")
    p.add_argument("--weights", default="",
                   help="networks' weights folder (default: the regime's own, nets/weights/<regime>: "
                        "--regime's, nets/weights/robust without it; with --regime-map each preset's)")
    p.add_argument("--figures", choices=[f.value for f in Figures], default=Figures.NOT_CLEAN.value,
                   help="which runs draw route.png, speed.png, path.png: not-clean (default: the runs a user "
                        "opens; a quarter of a short run's time and most of its bytes), all, none; "
                        "`python -m bench figures RUN` draws them later")
    add_regime_map_arguments(p)
    return p


CAMPAIGN_LAYOUTS = ("paper", "city", f"random:{HOLDOUT_SEED_BASE + 1}", f"random:{HOLDOUT_SEED_BASE + 2}")


def base_settings(args: argparse.Namespace) -> dict:
    """The RunConfig values every run of the command line shares (only those it gave)."""
    base = {"ecu": args.ecu, "time_limit": args.time_limit, "weights": args.weights, "regime": args.regime,
            "figures": args.figures}
    return {k: v for k, v in base.items() if v is not None}


MAX_WORKERS = max(8, 4 * (os.cpu_count() or 2))  # parallel runs; each a PyBullet process (and two on a bus)
MAX_ROUTES = 10000  # seeded routes per layout


def check_campaign_args(args: argparse.Namespace) -> list[str]:
    """The strategies of the command line, after the checks every campaign and map share; a
    ConfigError naming the flag and what is wrong with it."""
    strategies = list(dict.fromkeys(s.strip() for s in args.strategies.split(",") if s.strip()))  # each once
    bad = [s for s in strategies if s not in set(Strategy)]
    if bad or not strategies:
        raise ConfigError(f"--strategies: {'unknown ' + ', '.join(bad) if bad else 'none given'} "
                          f"(known: {', '.join(Strategy)})")
    if args.routes is not None and not 1 <= args.routes <= MAX_ROUTES:
        raise ConfigError(f"--routes must be 1..{MAX_ROUTES}, got {args.routes}")
    if not 0 <= args.workers <= MAX_WORKERS:
        raise ConfigError(f"--workers must be 0..{MAX_WORKERS} (4 per core here; 0: in this process), "
                          f"got {args.workers}")
    if args.address != "auto" and args.engine != "ray":  # the runs would go to this machine's workers
        raise ConfigError(f"--address {args.address}: a Ray cluster's address, for --engine ray")
    if not args.regime_map:  # the map checks its own defaults (DEFAULT_LAYOUTS)
        from bench.evaluation.regime_map import map_only_flags

        if given := map_only_flags(args):  # --replot alone would start a whole campaign
            raise ConfigError(f"{', '.join(given)}: option{'s' if len(given) > 1 else ''} of --regime-map")
        args.layouts = ",".join(check_layouts(args.layouts, CAMPAIGN_LAYOUTS))
    return strategies


def main(argv: Sequence[str] | None = None, prog: str = "python -m bench eval") -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["compare"]:
        from bench.evaluation.compare import main as compare

        return compare(argv[1:], prog=f"{prog} compare")
    args = build_parser(prog).parse_args(argv)
    try:
        strategies = check_campaign_args(args)
    except ConfigError as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    if args.regime_map:
        from bench.evaluation.regime_map import main_from_args

        return main_from_args(args, strategies)
    args.routes = args.routes or 25
    args.out = args.out or "build/eval"
    base = base_settings(args)
    try:
        check_flags(base)
        sweep = numbers(args.td_sweep, "--td-sweep", "(0, 10]")
    except ConfigError as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    arms = default_arms(strategies)
    from nets.weights import WeightsError, read_manifest

    try:  # weights that are not there: one line, not an error in every run
        manifest = read_manifest(weights_folder(base))
        if args.ablations:  # the training Turn Distance is the sweep's centre
            arms += ablation_arms(float(manifest["turn_distance"]), sweep)
    except (WeightsError, ConfigError) as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    from bench.evaluation.store import hold_folder

    try:
        if args.ecu != EcuKind.INPROCESS.value:  # the bus every run opens: one line here, not an error per run
            from bench.bus.selection import probe_bus, refuse_in_process_bus
            from bench.drive.config import run_bus_config

            bus = run_bus_config(RunConfig(**base))  # as each run resolves it (a fresh run id each)
            refuse_in_process_bus(bus, "the campaign's runs talk to an emulator and a capture in other processes")
            probe_bus(bus)
        check_writable(args.out)  # before any worker starts
        with hold_folder(args.out):  # one campaign per folder, refused before the engine starts
            return _start(args, base, arms)
    except (OutputError, ConfigError) as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2


def _start(args: argparse.Namespace, base: dict, arms: list[Arm]) -> int:
    """The campaign of the checked command line, its engine started, its tables printed."""
    layouts = args.layouts.split(",")
    n = len(layouts) * args.routes * len(arms)
    from bench.evaluation.engines import EngineError, make_engine

    engine = make_engine(args.engine, args.workers, args.address)
    try:
        engine.start([weights_folder(base)])  # an unreachable cluster or a differing node: before any run
    except EngineError as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    where = f"{args.workers} workers" if args.engine == "local" else \
        f"Ray cluster {args.address} ({engine.workers} CPUs)"
    print(f"campaign {n} runs: {len(layouts)} layouts x {args.routes} routes x {len(arms)} arms, "
          f"{where}, ECU {args.ecu} -> {args.out}", flush=True)
    try:
        rows, wall = run_campaign(args.out, layouts, args.routes, arms, base, args.workers, args.seed, engine=engine)
    except (ConfigError, EngineError) as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"eval: interrupted; the runs that finished are in {args.out}/results.csv, table.md", file=sys.stderr)
        return 130
    groups = summarise_results(rows)
    print(format_table(groups))
    done = json.loads((Path(args.out) / "table.json").read_text())
    sent = f", {done['bytes'] / max(done['ran'], 1) / 1e3:.0f} kB sent home per run" if done["bytes"] else ""
    print(f"{done['resumed']} runs finished before (skipped), {done['ran']} run now ({done['retried']} retries){sent}")
    report_errors(rows, wall, engine.workers or args.workers,
                  f"{args.out}/results.csv, table.md, table.json, results/ (Parquet)")
    return 0


def report_errors(rows: list[dict], wall: float, workers: int, where: str) -> None:
    errors = [r for r in rows if r.get("error")]
    print(f"finished {len(rows)} runs in {wall / 60:.1f} min ({wall / max(len(rows), 1):.2f} s per run on "
          f"{max(workers, 1)} workers); {len(errors)} errors; results in {where}")
    for r in errors[:5]:
        print(f"  error {r['layout']}/{r['route']}/{r['arm']}: {r['error']}", file=sys.stderr)
