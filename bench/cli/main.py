"""Command line of the bench: `python -m bench --help`; `main(argv)` is the one entry.

`run` and `report` are parsed here; the other commands are tools with command lines of their own
(`DELEGATED`), started as `python -m bench COMMAND ...` (their `python -m MODULE` forms work too).
Every parser is a `bench.arguments.OneLineErrorParser`: bad input is one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from dataclasses import replace
from pathlib import Path

import can

from selector.config_checks import ConfigError
from selector.opendrive import OpenDriveError
from selector.route import RoutingError
from selector.selector_config import CoefficientMode, Strategy
from nets.weights import WeightsError, read_manifest
from track_tiles.layout import LayoutError

from bench.bus.capture import OnCaptureLoss
from bench.bus.selection import add_bus_arguments, probe_bus, refuse_in_process_bus
from bench.drive.config import Clock, EcuKind, Figures, PilotKind, RunConfig, build_config, file_keys
from bench.output import HeldCtrlC, OutputError, check_writable, writing

from bench.arguments import OneLineErrorParser

# RunConfig fields set by flags of the same name (the bus options: python-can's, see _bus_flags)
RUN_FLAGS = ("layout", "route", "texture_px_per_m", "turn_max_radius", "time_limit", "seed", "gui", "ecu",
             "interface", "channel", "run_id", "capture_formats", "clock", "fault_drop_pct", "fault_corrupt_pct",
             "fault_duplicate_pct", "fault_delay_pct", "fault_delay_cycles", "fault_seed", "pilot", "weights",
             "regime", "ecu_max_decel", "ecu_max_accel", "grip", "turn_distance", "blend_steering", "interpolation",
             "interpolation_distance", "camera_backend", "video", "route_requests", "on_capture_loss", "rt_priority",
             "figures")

# Commands with their own command line: name -> (module with main(argv, prog), help in `python -m bench --help`)
DELEGATED = {
    "eval": ("bench.evaluation.campaign",
             "the evaluation campaign: many routes, several layouts, every strategy, in parallel (or --regime-map)"),
    "ecu-check": ("bench.ecu.conformance", "ECU conformance suite R1..R12 against any ECU on the bus"),
    "command-centre": ("bench.nodes.command_centre",
                       "send a running bench a new destination over the bus (RouteRequest) and print the answer"),
    "replay": ("bench.cli.replay",
               "replay a captured CAN log: check (ECU regression), redrive (plant), bus (onto a bus)"),
    "emulator": ("bench.ecu.emulator", "the actuator-ECU emulator alone, on any python-can bus"),
    "record": ("bench.drive.record", "record the behaviour networks' datasets with the expert driver"),
    "closed-loop": ("bench.evaluation.closed_loop",
                    "each network alone on its own manoeuvre, on layouts no training data came from"),
    "bus": ("bench.bus.selection", "which CAN bus a run would use here, and why"),
    "figures": ("bench.drive.run_figures", "draw a run folder's route.png, speed.png, path.png (runs that drew none)"),
}


def _shown(path: Path) -> str:
    """Paths relative to the working directory where possible: short, and no machine paths in logs."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _values(choice: type) -> tuple[str, ...]:
    """An enum's values, as argparse shows and checks the choices of a flag."""
    return tuple(m.value for m in choice)


def _strategies(text: str | None, file_config: RunConfig, in_file: bool) -> list[Strategy]:
    """The strategies of `--strategy all|a,b`; without it, the config file's (`in_file`: it gives
    one, the default's included), else all."""
    if text is None:
        return [file_config.strategy] if in_file else list(Strategy)
    names = [s.value for s in Strategy] if text == "all" else \
        list(dict.fromkeys(s.strip() for s in text.split(",") if s.strip()))  # each once: one folder each
    bad = [s for s in names if s not in {m.value for m in Strategy}]
    if bad or not names:
        raise ConfigError(f"--strategy: unknown {', '.join(bad) or '(empty)'} (known: all, {', '.join(Strategy)})")
    return [Strategy(s) for s in names]


def _bus_flags(args: argparse.Namespace) -> dict:
    """RunConfig's bus_kwargs from python-can's options (`--bus-kwargs`, `-b`, `--fd`, `--data-bitrate`);
    None when none was given (then the config file's, or the default, holds)."""
    if getattr(args, "timing", None) is not None:
        raise ConfigError("--timing: a run hands its bus to its child processes as text; give the bit timing "
                          "in python-can's configuration (CAN_CONFIG, ~/can.conf) instead")
    extra = dict(getattr(args, "bus_kwargs", None) or {})
    for key in ("bitrate", "fd", "data_bitrate"):
        if getattr(args, key, None) is not None:
            extra[key] = getattr(args, key)
    return {"bus_kwargs": extra or None}


def _result_line(summary, wall: float) -> str:
    verdict = {"clean": "CLEAN", "success": f"SUCCESS (lane departures: {summary.lane_departures})"}.get(
        summary.result, "FAILED")
    when = (f"in {summary.time_to_destination:.2f} s" if summary.time_to_destination is not None
            else f"after {summary.duration:.2f} s")
    after = "n/a" if summary.mse_after_launch is None else f"{summary.mse_after_launch:.4f}"
    return (f"{verdict}: {summary.reason} {when} (simulated; {wall:.1f} s wall, "
            f"{summary.duration / wall if wall else 0:.0f}x real time); lateral RMS "
            f"{summary.rms_lateral_offset * 100:.1f} cm, max {summary.max_lateral_offset * 100:.1f} cm; "
            f"mean squared speed error {summary.mean_squared_speed_error:.4f} (m/s)^2, after the launch {after}")


def _capture_line(capture: dict | None) -> str | None:
    """A line when the CAN log is not complete (the summary's `capture` block)."""
    if not capture or capture.get("complete"):
        return None
    lost = capture.get("lost_at_t")
    when = f"LOST at t={lost:.2f} s: " if lost is not None else ""
    return f"capture  {when}{capture.get('detail', '')}; {capture['log']} is INCOMPLETE"


def _interrupted_line(stopped: KeyboardInterrupt, label: str, out: Path, ran: bool, reports: list[Path],
                      no_report: str, expert: bool) -> str:
    """The one line of a Ctrl-C: when, and what was written."""
    from bench.drive.metrics import EventKind
    from bench.drive.run import RunInterrupted

    run = stopped.run if isinstance(stopped, RunInterrupted) else None  # in a drive: its results are written
    wrote = [f"{_shown(out)}: summary.json, events.json" + ("" if expert else " per strategy")] if ran else []
    wrote += [_shown(r) for r in reports]
    missing = [*(run.not_written if run is not None else ()), *([no_report] if no_report else [])]
    if run is not None:
        t = next((e.t for e in run.result.events if e.kind is EventKind.INTERRUPTED), run.result.summary.duration)
        when = f"at t={t:.2f} s"
    else:
        when = f"before the drive of {label}" if label else "after the last drive"
    return (f"interrupted {when}; " + (f"wrote {', '.join(wrote)}" if wrote else "nothing had run")
            + (f" (not written: {', '.join(missing)})" if missing else ""))


def _presets(text: str | None) -> list[str] | None:
    """The presets of `--regime a,b` (names or YAML paths); None without the flag."""
    if text is None:
        return None
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise ConfigError("--regime: give a preset name or YAML path, or several comma-separated")
    folders = [_preset_folder(n) for n in names]
    if len(set(folders)) != len(folders):
        raise ConfigError(f"--regime: two presets would share a folder ({', '.join(names)})")
    return names


def _preset_folder(preset: str) -> str:
    """OUT/<this>/ of a preset: its name, or a YAML file's stem."""
    path = Path(preset)
    return path.stem if path.suffix in (".yaml", ".yml") else preset


def run_configs(args: argparse.Namespace, regime: str | None = None,
                out: str | None = None) -> tuple[RunConfig, list[RunConfig]]:
    """The run's config from `python -m bench run`'s arguments (in preset `regime` into `out`, when
    given), and one config per drive: the expert's, or one per strategy in OUT/<strategy>."""
    flags = {k: getattr(args, k, None) for k in RUN_FLAGS} | _bus_flags(args)
    if regime is not None:
        flags["regime"] = regime  # RunConfig.regime: one preset per run
    base = build_config(args.config, **flags, out=out or args.out)
    if base.pilot is PilotKind.EXPERT:
        unused = [f for f, v in (("--strategy", args.strategy not in (None, "all")),  # all: make bench-run's
                                 ("--weights", getattr(args, "weights", None))) if v]
        if unused:  # the expert drives without networks and selector: the run would not be what was asked
            raise ConfigError(f"{', '.join(unused)}: the expert pilot drives without the networks and the Behavior "
                              "Selector (use --pilot nets, or leave them out)")
        return base, [base]
    folder = Path(base.out)
    return base, [build_config(args.config, **flags, strategy=s, out=str(folder / s.value))
                  for s in _strategies(args.strategy, base, "strategy" in file_keys(args.config))]


def run_plan(args: argparse.Namespace) -> tuple[RunConfig, list[tuple[str | None, list[RunConfig]]]]:
    """Every drive of `python -m bench run`, per preset: one preset (or none given) into OUT/, several
    (`--regime a,b`) one after the other into OUT/<preset>/."""
    presets = _presets(getattr(args, "regime", None))
    if presets is None or len(presets) == 1:
        base, configs = run_configs(args, presets[0] if presets else None)
        return base, [(presets[0] if presets else None, configs)]
    root = Path(build_config(args.config, out=args.out).out)
    plan = [(p, run_configs(args, p, str(root / _preset_folder(p)))[1]) for p in presets]
    return replace(plan[0][1][0], out=str(root)), plan


def _cmd_run(args: argparse.Namespace) -> int:
    base, plan = run_plan(args)
    out = Path(base.out)
    expert = base.pilot is PilotKind.EXPERT
    several = len(plan) > 1
    check_writable(out)  # a read-only or full folder: one line, exit 2, before any process starts
    for _, configs in plan:  # a bad layout or route: one line, before PyBullet prints its banner
        configs[0].layout_route()
    from bench.drive.metrics import EventKind
    from bench.drive.run import (RunInterrupted, RunOutputError, drive_configured, format_route, prepare,  # PyBullet
                                 run_bus_config)
    if base.ecu is not EcuKind.INPROCESS:
        bus = run_bus_config(base)
        refuse_in_process_bus(bus, f"--ecu {base.ecu.value} talks to an ECU and a capture in other processes")
        probe_bus(bus)  # a bus that does not open: one line, before anything is written
    if not expert:  # a weights folder without a valid manifest: one line, before the world is built
        for _, configs in plan:
            read_manifest(configs[0].weights_folder())

    first = prepare(plan[0][1][0])
    print(f"layout   {first.layout.name}: {first.layout.cols} x {first.layout.rows} mats ({first.layout.source})")
    print(f"map      {_shown(first.map_path)}")
    print(f"texture  {_shown(first.texture_path)}")
    print(f"route    {base.route}: {first.route.length:.2f} m, {len(first.route.instructions)} instructions, "
          f"planned in {first.plan_ms:.2f} ms")
    print(format_route(first.route))
    where = {EcuKind.EMULATOR: "over the CAN bus to the actuator-emulator process",
             EcuKind.EXTERNAL: "over the CAN bus to the external ECU", EcuKind.INPROCESS: "ECU in process"}[base.ecu]
    # From here Ctrl-C is held (bench.output.HeldCtrlC): a drive ends at its next cycle, and what ran is
    # written whole however often it comes; between the drives it stops the run.
    with HeldCtrlC() as ctrl_c:
        ran: dict[str | None, list[Path]] = {}  # per preset, run folders with results, however the runs ended
        stopped: KeyboardInterrupt | RunOutputError | None = None
        label = ""
        succeeded: list[bool] = []
        width = max([14] + [len(_label(p if several else None, c)) for p, configs in plan for c in configs])
        for preset, configs in plan:
            if preset is not None:
                print(f"preset   {preset}" + (f" -> {_shown(Path(configs[0].out).parent)}/" if several and not expert
                                              else ""), flush=True)
            regime = configs[0].effective_regime()
            print(f"regime   {regime.name}: Follow Lane {regime.cruise_speed:g} m/s, turns {regime.turn_speed:g}, "
                  f"crossings {regime.cross_speed:g}; ECU {regime.ecu_max_accel:g} / {regime.ecu_max_decel:g} m/s^2, "
                  f"{regime.ecu_max_steer_rate:g} rad/s; grip {regime.grip:g}", flush=True)
            if expert:
                print(f"driving  the route with the expert driver on the PyBullet plant, {base.clock.value}, {where} ...",
                      flush=True)
            else:
                print(f"driving  the route with the behaviour networks ({_shown(Path(configs[0].weights_folder()))}) "
                      f"chosen by the "
                      f"Behavior Selector, {len(configs)} strateg{'y' if len(configs) == 1 else 'ies'} "
                      f"({', '.join(c.strategy.value for c in configs)}), {base.clock.value}, {where}", flush=True)
            for config in configs:
                label = _label(preset if several else None, config)
                if ctrl_c.pressed:
                    stopped = KeyboardInterrupt()
                    break
                t0 = time.perf_counter()
                try:
                    run = first if config is plan[0][1][0] else prepare(config)
                    driven = drive_configured(config, run, log=lambda line: print(f"  {line}", flush=True),
                                              progress=label)
                except KeyboardInterrupt as exc:  # in a drive (RunInterrupted: its results are written) or before one
                    stopped = exc
                    if isinstance(exc, RunInterrupted):
                        ran.setdefault(preset, []).append(Path(config.out))
                    break
                except OutputError as exc:
                    stopped = exc if isinstance(exc, RunOutputError) else RunOutputError(exc, None)
                    if stopped.run is not None:
                        ran.setdefault(preset, []).append(Path(config.out))
                    break
                wall = time.perf_counter() - t0
                ran.setdefault(preset, []).append(Path(config.out))
                for e in driven.result.events:
                    if e.kind in (EventKind.ROUTE_ACCEPTED, EventKind.ROUTE_REJECTED):
                        print(f"  routes   t={e.t:.2f} s {e.kind.value.split('_')[1]}: {e.detail}", flush=True)
                if (line := _capture_line(driven.capture)) is not None:
                    print(f"  {line}", flush=True)
                print(f"{label:<{width}} {_result_line(driven.result.summary, wall)}", flush=True)
                succeeded.append(driven.result.summary.success)
            if stopped is not None:
                break
        reports, no_report = [], ""
        if not expert and ran:
            title = f"selector-bench: {first.layout.name} / {base.route}"
            reports, no_report = _write_run_reports(ran, out, several, title, stopped is not None)
        if ctrl_c.pressed and stopped is None:  # after the last drive: its results and the reports are complete
            stopped, label = KeyboardInterrupt(), ""
        if isinstance(stopped, KeyboardInterrupt):
            print(_interrupted_line(stopped, label, out, bool(ran), reports, no_report, expert), file=sys.stderr)
            return 130
        if stopped is not None:
            if no_report:
                stopped.not_written += (no_report,)
            print(f"error: {stopped}", file=sys.stderr)
            return 2
        files = _files_of(next(iter(ran.values()))[-1]) if ran else ""
        note = " (figures only of the runs not clean)" if base.figures is Figures.NOT_CLEAN else ""
        if expert:
            print(f"wrote    {_shown(out)}/{'<preset>/' if several else ''}: {files}{note}")
            return 0 if all(succeeded) else 1
        print(f"wrote    {_shown(out)}/{'<preset>/' if several else ''}<strategy>/: {files}{note}")
        for report in reports:
            print(f"report   {_shown(report)} (self-contained HTML), report.json, report_figures/")
        return 0


def _files_of(folder: Path) -> str:
    """The files a run wrote into `folder`, in the order the run writes them (run_folder.WRITTEN)."""
    from bench.drive.run_folder import WRITTEN

    names = [n for n in WRITTEN if (folder / n).is_file()]
    return ", ".join([*sorted(p.name for p in folder.glob("*.xodr")), *names])


def _label(preset: str | None, config: RunConfig) -> str:
    """A drive's name in the run's lines: its strategy (or expert), after its preset when there are several."""
    name = "expert" if config.pilot is PilotKind.EXPERT else config.strategy.value
    return f"{_preset_folder(preset)}/{name}" if preset is not None else name


def _write_run_reports(ran: dict[str | None, list[Path]], out: Path, several: bool, title: str,
                       stopped: bool) -> tuple[list[Path], str]:
    """The reports of what ran: per preset (OUT/report.html, or with several presets
    OUT/<preset>/report.html and the combined OUT/report.html); after a stop, a report the folder
    cannot take is named (the second value) rather than raised."""
    from bench.evaluation.report import ReportError, write_combined_report, write_report

    written: list[Path] = []
    try:
        for preset, folders in ran.items():
            path = folders[0].parent / "report.html"
            with writing(path):
                name = _preset_folder(preset) if preset else None
                written.append(write_report(folders, path, title=title + (f" ({name})" if name else ""), preset=name))
        if several:
            with writing(out / "report.html"):
                presets = {_preset_folder(p): f for p, f in ran.items()}
                written.append(write_combined_report(presets, out / "report.html",
                                                     title=f"{title}: the presets against the paper"))
    except (OutputError, ReportError) as exc:
        if not stopped:
            raise
        return written, f"report.html ({exc.cause if isinstance(exc, OutputError) else exc})"
    return written, ""


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog="python -m bench", description="selector-bench: behaviour-selector test bench.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = sub.add_parser("run", help="drive a route: networks + Behavior Selector (every strategy), or the expert",
                       description="Build LAYOUT's ground texture and OpenDRIVE map, plan ROUTE on the map with the "
                                   "route planner, and drive it on the PyBullet plant over the CAN bus: by default "
                                   "with the behaviour networks chosen by the Behavior Selector, once per strategy "
                                   "(OUT/<strategy>/: config, CAN log, time series, events, summary, figures) and a "
                                   "combined OUT/report.html; with --pilot expert, once with the expert driver into "
                                   "OUT. Exit code 0 when the runs completed (a strategy that fails its drive is a "
                                   "result in the report; with --pilot expert, 1 if the drive failed), 2 on bad "
                                   "input or a run folder that cannot be written (checked before any process "
                                   "starts; mid-run: a clean stop, what was written kept), 130 on Ctrl-C (the "
                                   "summary and events of what ran, and the report, are written).")
    s.add_argument("--config", help="YAML/JSON file with run settings (keys as the flags, with underscores), or a "
                                    "run folder's config.json to run it again (give --out: its own is not taken)")
    s.add_argument("--layout", help="shipped layout name or layout YAML file (default paper)")
    s.add_argument("--route", help="route of the layout (default 'default')")
    s.add_argument("--out", help="run folder (default build/paper)")
    s.add_argument("--pilot", choices=_values(PilotKind),
                   help="nets (default): camera -> behaviour networks -> Behavior Selector; expert: the map-aware "
                        "expert driver (the teacher of the networks)")
    s.add_argument("--strategy", help=f"all (default) or comma-separated of: {', '.join(Strategy)}")
    s.add_argument("--regime", metavar="NAME|FILE[,...]",
                   help="the operating regime: a preset of bench/drive/regimes.yaml (robust, the default; paper) or a "
                        "YAML file with one regime: the expert's and the selector's speeds, the ECU's limits, the "
                        "plant's grip; where it (with the knobs below) differs from the regime the weights were "
                        "trained in, the run warns. Several, comma-separated, run one after the other into "
                        "OUT/<preset>/<strategy>/ with a report per preset (OUT/<preset>/report.html) and the "
                        "combined one, OUT/report.html, beside the paper's figures")
    s.add_argument("--weights", help="networks' folder with manifest.json (default nets/weights/<regime>, shipped)")
    s.add_argument("--ecu-max-decel", type=float, metavar="M_S2",
                   help="the ECU's braking limit in m/s^2 (default: the regime's); the selector plans within it")
    s.add_argument("--ecu-max-accel", type=float, metavar="M_S2",
                   help="the ECU's acceleration limit in m/s^2 (default: the regime's)")
    s.add_argument("--grip", type=float, help="the plant's tyre friction coefficient (default: the regime's)")
    s.add_argument("--turn-distance", type=float,
                   help="selector's Turn Distance in m (default: the networks' manifest, i.e. the training data's; "
                        "another value is an experiment and is warned about)")
    s.add_argument("--blend-steering", action="store_true", default=None,
                   help="interpolate steering too, not only speed (the paper found it destabilising)")
    s.add_argument("--interpolation", choices=_values(CoefficientMode),
                   help="interpolation coefficient from the Turn Distance (default, the paper's) or an "
                        "Interpolation Distance")
    s.add_argument("--interpolation-distance", type=float, help="m, with --interpolation interpolation_distance")
    s.add_argument("--camera-backend", choices=("tiny", "homography"),
                   help="camera renderer (default homography: same ground image as TinyRenderer, 4.6x faster)")
    s.add_argument("--figures", choices=_values(Figures),
                   help="which runs draw route.png, speed.png, path.png: all (default), not-clean, none "
                        "(`python -m bench figures RUN` draws them later; the report draws its own)")
    s.add_argument("--video", action="store_true", default=None,
                   help="also write video.mp4 per run: chase view and car camera, behaviour and blend shown")
    s.add_argument("--route-requests", metavar="T@X,Y;...",
                   help="scripted command centre: at run time T (s) ask for a new destination (X, Y) over the bus "
                        "(RouteRequest; ids 1, 2, ...); the pilot replans from where the car is or rejects with a "
                        "reason (route_requests.json). Live requests: `python -m bench command-centre`")
    s.add_argument("--texture-px-per-m", type=float, help="ground texture resolution (default 256)")
    s.add_argument("--turn-max-radius", type=float,
                   help="bends of roads tighter than this radius (m) are turn instructions (default 1.0)")
    s.add_argument("--time-limit", type=float, help="simulated seconds before the run is given up (default 120)")
    s.add_argument("--seed", type=int, help="plant seed (default 0)")
    s.add_argument("--gui", action="store_true", default=None, help="open PyBullet's window (needs a display)")
    s.add_argument("--ecu", choices=_values(EcuKind),
                   help="emulator: the bench starts its actuator-emulator process on the CAN bus (default); "
                        "external: it starts none and drives the ECU already on the bus that python-can's "
                        "configuration names (a real ECU: see the README, 'Connecting a real ECU'); inprocess: "
                        "the same ECU logic and frames in this process, no bus")
    add_bus_arguments(s, run_id_help="host-local bus only: the run id its group and port come from (default: a "
                                      "fresh one per run, or with --ecu external $SELECTOR_BENCH_RUN_ID; give one "
                                      "to reach the run from another terminal, e.g. "
                                      "`python -m bench command-centre --run-id ID`)")
    s.add_argument("--capture-formats", help="CAN log formats, comma-separated: log (always), asc, blf")
    s.add_argument("--on-capture-loss", choices=_values(OnCaptureLoss),
                   help="the capture process ends during a drive: continue (default: the drive goes on, its "
                        "results stand, can.log is marked incomplete in summary.json and the report) or stop "
                        "(brake the car to a standstill and end the run, failed)")
    s.add_argument("--clock", choices=_values(Clock),
                   help="lockstep (default): the plant steps when the ECU has answered, deterministic; realtime: "
                        "the bench keeps the DBC's cycles on the wall clock (for a real ECU)")
    s.add_argument("--rt-priority", type=int, metavar="N",
                   help="realtime only: the loop (and the emulator) on SCHED_FIFO priority N, memory locked, the "
                        "garbage collector out of the cycle, where the system permits (default 20; 0: none of it)")
    f = s.add_argument_group("fault insertion on the pilot's DriveCommand frames (seeded, recorded in the results)")
    f.add_argument("--fault-drop-pct", type=float, help="%% of frames dropped")
    f.add_argument("--fault-corrupt-pct", type=float, help="%% of frames with one byte corrupted")
    f.add_argument("--fault-duplicate-pct", type=float, help="%% of frames sent twice")
    f.add_argument("--fault-delay-pct", type=float, help="%% of frames delayed by --fault-delay-cycles plant cycles")
    f.add_argument("--fault-delay-cycles", type=int, help="delay in plant cycles of 10 ms (default 2)")
    f.add_argument("--fault-seed", type=int, help="seed of the fault insertion (default 0)")
    s.set_defaults(func=_cmd_run)
    r = sub.add_parser("report", help="the HTML report of run folders, of one preset or several side by side",
                       description="Write a self-contained HTML report (and report.json, PNG figures beside it) of "
                                   "the given run folders of `python -m bench run` (one preset, one run per "
                                   "strategy), or with --preset (repeated) the combined report of several presets "
                                   "side by side with the paper's figures.")
    r.add_argument("runs", nargs="*", type=Path, help="run folders (one per strategy) of one preset")
    r.add_argument("--preset", action="append", metavar="NAME=DIR[,DIR...]",
                   help="a preset of the combined report: its name and its run folders, or one folder holding "
                        "them (OUT/<preset>/ of `run --regime a,b`); repeat for each preset")
    r.add_argument("-o", "--output", required=True, help="report.html to write (its figures go beside it, in "
                                                          "report_figures/)")
    r.set_defaults(func=_cmd_report)
    for name, (_, text) in DELEGATED.items():  # listed here, parsed by their own command lines (main)
        sub.add_parser(name, add_help=False, help=f"{text}; `python -m bench {name} --help`")
    return p


def _report_presets(specs: list[str]) -> dict[str, list[Path]]:
    """{name: run folders} of `--preset NAME=DIR[,DIR...]`; a DIR without summary.json stands for
    its sub-folders that have one."""
    presets: dict[str, list[Path]] = {}
    for spec in specs:
        name, sep, dirs = spec.partition("=")
        if not sep or not name.strip() or not dirs.strip():
            raise ConfigError(f"--preset {spec!r}: give NAME=DIR[,DIR...]")
        if name.strip() in presets:
            raise ConfigError(f"--preset {name.strip()!r}: given twice")
        folders = []
        for d in (Path(x.strip()) for x in dirs.split(",") if x.strip()):
            runs = [d] if (d / "summary.json").is_file() else sorted(p.parent for p in d.glob("*/summary.json"))
            if not runs:
                raise ConfigError(f"--preset {name.strip()}: {d}: neither a run folder nor a folder of run folders "
                                  "(no summary.json)")
            folders += runs
        presets[name.strip()] = folders
    return presets


def _cmd_report(args: argparse.Namespace) -> int:
    from bench.evaluation.report import ReportError, write_combined_report, write_report

    if bool(args.runs) == bool(args.preset):
        raise ConfigError("report: give run folders (one preset) or --preset NAME=DIR,... (several), not both")
    presets = _report_presets(args.preset) if args.preset else None
    if not args.output.strip() or Path(args.output).is_dir():
        raise ConfigError(f"-o/--output: give the report's file (e.g. OUT/report.html), not "
                          f"{'a folder' if args.output.strip() else 'an empty path'}: {args.output!r}")
    args.output = Path(args.output)
    check_writable(args.output.parent)  # before any figure is drawn beside it
    try:
        with writing(args.output):
            path = write_combined_report(presets, args.output) if presets else write_report(args.runs, args.output)
    except ReportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"report   {_shown(path)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:  # a tool with its own command line (options of its own)
        tool = importlib.import_module(DELEGATED[argv[0]][0])
        command = lambda: tool.main(argv[1:], prog=f"python -m bench {argv[0]}")  # noqa: E731
    else:
        args = build_parser().parse_args(argv)
        command = lambda: args.func(args)  # noqa: E731
    try:
        return command()
    except (ConfigError, LayoutError, OpenDriveError, RoutingError, WeightsError, OutputError,
            can.CanInitializationError) as exc:  # the last: a bus that does not open, in any tool
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
