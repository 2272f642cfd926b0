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
from pathlib import Path

from selector.config_checks import ConfigError
from selector.opendrive import OpenDriveError
from selector.route import RoutingError
from selector.selector_config import CoefficientMode, Strategy
from nets.weights import WeightsError
from track_tiles.layout import LayoutError

from bench.bus.capture import OnCaptureLoss
from bench.bus.selection import add_bus_arguments
from bench.drive.config import Clock, EcuKind, PilotKind, RunConfig, build_config
from bench.output import OutputError, check_writable, writing

from bench.arguments import OneLineErrorParser

# RunConfig fields set by flags of the same name (the bus options: python-can's, see _bus_flags)
RUN_FLAGS = ("layout", "route", "texture_px_per_m", "turn_max_radius", "time_limit", "seed", "gui", "ecu",
             "interface", "channel", "run_id", "capture_formats", "clock", "fault_drop_pct", "fault_corrupt_pct",
             "fault_duplicate_pct", "fault_delay_pct", "fault_delay_cycles", "fault_seed", "pilot", "weights",
             "turn_distance", "blend_steering", "interpolation", "interpolation_distance", "camera_backend", "video",
             "route_requests", "on_capture_loss")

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


def _strategies(text: str | None, file_config: RunConfig) -> list[Strategy]:
    """The strategies of `--strategy all|a,b`; without it, the config file's, else all."""
    if text is None:
        return [file_config.strategy] if file_config.strategy is not RunConfig.strategy else list(Strategy)
    names = [s.value for s in Strategy] if text == "all" else [s.strip() for s in text.split(",") if s.strip()]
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
    verdict = "SUCCESS" if summary.success else "FAILED"
    when = (f"in {summary.time_to_destination:.2f} s" if summary.time_to_destination is not None
            else f"after {summary.duration:.2f} s")
    return (f"{verdict}: {summary.reason} {when} (simulated; {wall:.1f} s wall, "
            f"{summary.duration / wall if wall else 0:.0f}x real time); lateral RMS "
            f"{summary.rms_lateral_offset * 100:.1f} cm, max {summary.max_lateral_offset * 100:.1f} cm; "
            f"mean squared speed error {summary.mean_squared_speed_error:.4f} (m/s)^2")


def _capture_line(capture: dict | None) -> str | None:
    """A line when the CAN log is not complete (the summary's `capture` block)."""
    if not capture or capture.get("complete"):
        return None
    lost = capture.get("lost_at_t")
    when = f"LOST at t={lost:.2f} s: " if lost is not None else ""
    return f"capture  {when}{capture.get('detail', '')}; {capture['log']} is INCOMPLETE"


def _interrupted_line(stopped: KeyboardInterrupt, label: str, out: Path, ran: bool, report: Path | None,
                      no_report: str, expert: bool) -> str:
    """The one line of a Ctrl-C: when, and what was written."""
    from bench.drive.metrics import EventKind
    from bench.drive.run import RunInterrupted

    run = stopped.run if isinstance(stopped, RunInterrupted) else None  # in a drive: its results are written
    wrote = [f"{_shown(out)}: summary.json, events.json" + ("" if expert else " per strategy")] if ran else []
    wrote += [_shown(report)] if report is not None else []
    missing = [*(run.not_written if run is not None else ()), *([no_report] if no_report else [])]
    if run is not None:
        t = next((e.t for e in run.result.events if e.kind is EventKind.INTERRUPTED), run.result.summary.duration)
        when = f"at t={t:.2f} s"
    else:
        when = f"before the drive of {label}"
    return (f"interrupted {when}; " + (f"wrote {', '.join(wrote)}" if wrote else "nothing had run")
            + (f" (not written: {', '.join(missing)})" if missing else ""))


def run_configs(args: argparse.Namespace) -> tuple[RunConfig, list[RunConfig]]:
    """The run's config from `python -m bench run`'s arguments, and one config per drive: the
    expert's, or one per strategy in OUT/<strategy>."""
    flags = {k: getattr(args, k, None) for k in RUN_FLAGS} | _bus_flags(args)
    base = build_config(args.config, **flags, out=args.out)
    if base.pilot is PilotKind.EXPERT:
        return base, [base]
    out = Path(base.out)
    return base, [build_config(args.config, **flags, strategy=s, out=str(out / s.value))
                  for s in _strategies(args.strategy, base)]


def _cmd_run(args: argparse.Namespace) -> int:
    base, configs = run_configs(args)
    out = Path(base.out)
    expert = base.pilot is PilotKind.EXPERT
    check_writable(out)  # a read-only or full folder: one line, exit 2, before any process starts
    from bench.drive.metrics import EventKind
    from bench.drive.run import RunInterrupted, RunOutputError, drive_configured, format_route, prepare  # PyBullet here

    first = prepare(configs[0])
    print(f"layout   {first.layout.name}: {first.layout.cols} x {first.layout.rows} mats ({first.layout.source})")
    print(f"map      {_shown(first.map_path)}")
    print(f"texture  {_shown(first.texture_path)}")
    print(f"route    {base.route}: {first.route.length:.2f} m, {len(first.route.instructions)} instructions, "
          f"planned in {first.plan_ms:.2f} ms")
    print(format_route(first.route))
    where = {EcuKind.EMULATOR: "over the CAN bus to the actuator-emulator process",
             EcuKind.EXTERNAL: "over the CAN bus to the external ECU", EcuKind.INPROCESS: "ECU in process"}[base.ecu]
    if expert:
        print(f"driving  the route with the expert driver on the PyBullet plant, {base.clock.value}, {where} ...",
              flush=True)
    else:
        print(f"driving  the route with the behaviour networks ({_shown(Path(base.weights))}) chosen by the Behavior "
              f"Selector, {len(configs)} strateg{'y' if len(configs) == 1 else 'ies'} "
              f"({', '.join(c.strategy.value for c in configs)}), {base.clock.value}, {where}", flush=True)
    results = []
    ran: list[Path] = []  # run folders with results, for the report, however the runs ended
    stopped: KeyboardInterrupt | RunOutputError | None = None
    for n, config in enumerate(configs):
        label = "expert" if expert else config.strategy.value
        t0 = time.perf_counter()
        try:
            run = first if n == 0 else prepare(config)
            driven = drive_configured(config, run, log=lambda line: print(f"  {line}", flush=True), progress=label)
        except KeyboardInterrupt as exc:  # in a drive (RunInterrupted: its results are written) or before one
            stopped = exc
            if isinstance(exc, RunInterrupted):
                ran.append(Path(config.out))
            break
        except OutputError as exc:
            stopped = exc if isinstance(exc, RunOutputError) else RunOutputError(exc, None)
            if stopped.run is not None:
                ran.append(Path(config.out))
            break
        wall = time.perf_counter() - t0
        results.append(driven)
        ran.append(Path(config.out))
        for e in driven.result.events:
            if e.kind in (EventKind.ROUTE_ACCEPTED, EventKind.ROUTE_REJECTED):
                print(f"  routes   t={e.t:.2f} s {e.kind.value.split('_')[1]}: {e.detail}", flush=True)
        if (line := _capture_line(driven.capture)) is not None:
            print(f"  {line}", flush=True)
        print(f"{label:<14} {_result_line(driven.result.summary, wall)}", flush=True)
    report, no_report = None, ""
    if not expert and ran:
        from bench.evaluation.report import ReportError, write_report

        try:
            with writing(out / "report.html"):
                report = write_report(ran, out / "report.html",
                                      title=f"selector-bench: {first.layout.name} / {base.route}")
        except (OutputError, ReportError) as exc:
            if stopped is None:
                raise
            no_report = f"report.html ({exc.cause if isinstance(exc, OutputError) else exc})"
    if isinstance(stopped, KeyboardInterrupt):
        print(_interrupted_line(stopped, label, out, bool(ran), report, no_report, expert),
              file=sys.stderr)
        return 130
    if stopped is not None:
        if no_report:
            stopped.not_written += (no_report,)
        print(f"error: {stopped}", file=sys.stderr)
        return 2
    logs = ", can.log" if base.ecu is not EcuKind.INPROCESS else ""
    files = f"config.json, route.json, series.csv, events.json, summary.json, speed.png, path.png{logs}"
    if expert:
        print(f"wrote    {_shown(out)}/: {files}")
        return 0 if results[0].result.summary.success else 1
    print(f"wrote    {_shown(out)}/<strategy>/: {files}, switches.json")
    print(f"report   {_shown(report)} (self-contained HTML), report.json, report_figures/")
    return 0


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
    s.add_argument("--config", help="YAML/JSON file with run settings (keys as the flags, with underscores)")
    s.add_argument("--layout", help="shipped layout name or layout YAML file (default paper)")
    s.add_argument("--route", help="route of the layout (default 'default')")
    s.add_argument("--out", help="run folder (default build/paper)")
    s.add_argument("--pilot", choices=_values(PilotKind),
                   help="nets (default): camera -> behaviour networks -> Behavior Selector; expert: the map-aware "
                        "expert driver (the teacher of the networks)")
    s.add_argument("--strategy", help=f"all (default) or comma-separated of: {', '.join(Strategy)}")
    s.add_argument("--weights", help="networks' folder with manifest.json (default nets/weights, shipped)")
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
    f = s.add_argument_group("fault insertion on the pilot's DriveCommand frames (seeded, recorded in the results)")
    f.add_argument("--fault-drop-pct", type=float, help="%% of frames dropped")
    f.add_argument("--fault-corrupt-pct", type=float, help="%% of frames with one byte corrupted")
    f.add_argument("--fault-duplicate-pct", type=float, help="%% of frames sent twice")
    f.add_argument("--fault-delay-pct", type=float, help="%% of frames delayed by --fault-delay-cycles plant cycles")
    f.add_argument("--fault-delay-cycles", type=int, help="delay in plant cycles of 10 ms (default 2)")
    f.add_argument("--fault-seed", type=int, help="seed of the fault insertion (default 0)")
    s.set_defaults(func=_cmd_run)
    r = sub.add_parser("report", help="the combined HTML report of run folders",
                       description="Write a self-contained HTML report (and report.json, PNG figures) of the given "
                                   "run folders of `python -m bench run`.")
    r.add_argument("runs", nargs="+", type=Path, help="run folders (one per strategy)")
    r.add_argument("-o", "--output", type=Path, required=True, help="report.html to write")
    r.set_defaults(func=_cmd_report)
    for name, (_, text) in DELEGATED.items():  # listed here, parsed by their own command lines (main)
        sub.add_parser(name, add_help=False, help=f"{text}; `python -m bench {name} --help`")
    return p


def _cmd_report(args: argparse.Namespace) -> int:
    from bench.evaluation.report import ReportError, write_report

    try:
        path = write_report(args.runs, args.output)
    except ReportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"report   {_shown(path)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:  # a tool with its own command line (options of its own)
        tool = importlib.import_module(DELEGATED[argv[0]][0])
        return tool.main(argv[1:], prog=f"python -m bench {argv[0]}")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, LayoutError, OpenDriveError, RoutingError, WeightsError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
