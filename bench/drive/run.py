"""`python -m bench run`: one run of the bench.

A run builds the world and the plan (the layout's ground texture, its OpenDRIVE map, the route
the planner finds on that map), then drives the route on the PyBullet plant with a pilot: the
behaviour networks chosen by the Behavior Selector (`bench/selector_pilot.py`), or the expert
driver. Every command crosses the CAN bus to the actuator-emulator process (or, with
`ecu="inprocess"`, the same ECU logic in this process); the run writes its config, time series,
events, summary, figures and CAN log into its folder. However the drive ends (at its end, Ctrl-C,
a lost capture, a folder that fills), the children are stopped in order and the summary and events
of what ran are written (`RunInterrupted`, `RunOutputError` carry them to the command line).
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from selector.route import Route
from selector.opendrive_reader import parse_opendrive
from selector.route_planner import RoutePlanner
from track_tiles.layout import Layout, route_pose_world
from track_tiles.opendrive_export import write_opendrive
from track_tiles.render import ground_texture
from track_tiles.spec import DEFAULT_SPEC
from track_tiles.surface import RoadSurface
from can_dbc.codec import Codec

from bench.ecu.emulator import DONE_PREFIX as EMULATOR_DONE, READY_PREFIX as EMULATOR_READY, limit_cli_args
from bench.ecu.logic import EcuConfig
from bench.bus.selection import open_bus
from bench.bus.capture import CaptureWatch, start_capture
from bench.bus.child import ChildProcess
from selector.config_checks import ConfigError
from .config import Clock, EcuKind, Figures, PilotKind, RunConfig, run_bus_config
from bench.nodes.cycle_timing import not_applicable
from bench.nodes.ecu_link import CanEcu, InProcessEcu, RealTimeCanEcu
from bench.nodes.rt_shield import RealTimeShield
from bench.nodes.route_link import RouteService, ScriptedCommandCentre, parse_route_requests
from bench.nodes.faults import make_injector
from .loop import DriveConfig, DriveInterrupted, DriveOutputError, DriveResult, drive
from .expert import ExpertDriver, expert_config
from .figures import speed_figure
from .metrics import EventKind, read_time_series
from .pilot import Pilot, PilotResults
from .plant_setup import plant_config_for
from .run_figures import path_figure, route_figure, wanted
from .regime import RegimeCheck
from .run_folder import (EVENTS, PATH_PNG, ROUTE_PNG, ROUTE_REQUESTS, SERIES, SPEED_PNG, SUMMARY, SWITCHES, VIDEO,
                         RunFolder)
from bench.output import HeldCtrlC, OutputError, writing
from bench.plant.simulator import Plant, PlantConfig
from .video import RunVideo

@dataclass(frozen=True)
class PreparedRun:
    layout: Layout
    map_path: Path
    texture_path: Path
    route: Route
    route_json: Path
    route_png: Path | None  # None: not drawn (yet), as the run's `figures` asks
    plan_ms: float
    planner: RoutePlanner  # for the command centre's route requests during the drive


def prepare(config: RunConfig) -> PreparedRun:
    """World and plan of a run, written into `config.out`."""
    folder = RunFolder(config.out)
    layout, layout_route = config.layout_route()
    folder.create()
    map_path = folder.map_file(layout.name)
    staged = map_path.with_name(f".{map_path.name}.tmp")  # the map, until the route is planned on it
    try:
        with writing(map_path):
            write_opendrive(layout, staged)
        planner = RoutePlanner(parse_opendrive(staged.read_bytes(), str(map_path)),  # named as it will be
                               turn_max_radius=config.turn_max_radius)
        start = route_pose_world(layout, layout_route.start, DEFAULT_SPEC.lane_centre_offset)
        goal = route_pose_world(layout, layout_route.goal, DEFAULT_SPEC.lane_centre_offset)
        t0 = time.perf_counter()
        route = planner.plan(start, goal[:2])
        plan_ms = (time.perf_counter() - t0) * 1e3
        # only a run that can start clears an earlier run's files here (they would be read with its own)
        folder.clear(keep=staged)
        staged.replace(map_path)
    finally:
        staged.unlink(missing_ok=True)
    texture_path = ground_texture(layout, px_per_m=config.texture_px_per_m)
    route_json = folder.write_route({
        "layout": layout.name, "route": config.route, "map": map_path.name,
        "start": {"x": start[0], "y": start[1], "yaw_deg": math.degrees(start[2])},
        "goal": {"x": goal[0], "y": goal[1]},
        "length_m": route.length,
        "instructions": [i.to_dict() for i in route.instructions],
    })
    route_png = None
    if wanted(config.figures, None):  # else drawn after the drive if its outcome asks for it
        with writing(folder / ROUTE_PNG):
            route_png = route_figure(layout, route, folder / ROUTE_PNG)
    return PreparedRun(layout, map_path, texture_path, route, route_json, route_png, plan_ms, planner)


@dataclass(frozen=True)
class DrivenRun:
    result: DriveResult
    folder: RunFolder
    summary: dict  # what summary.json holds (also when the folder could not take it)
    bus: str
    capture: dict | None = None  # the summary's `capture` block (None: no bus, no capture)
    not_written: tuple[str, ...] = ()  # result files the run folder could not take


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a drive: the run's results of what ran are written (summary reason
    "interrupted"); `run` is it."""

    def __init__(self, run: DrivenRun) -> None:
        super().__init__("interrupted")
        self.run = run


class RunOutputError(OutputError):
    """The run folder could not take a file (disk full): the run stopped; what could be written
    is kept. `run` is the run (None if it did not drive), `not_written` the files missing."""

    def __init__(self, error: OutputError, run: DrivenRun | None, not_written: Sequence[str] = (),
                 stopped_at: float | None = None) -> None:
        super().__init__(error.path, error.cause)
        self.run = run
        self.not_written = tuple(not_written)
        self.stopped_at = stopped_at

    def __str__(self) -> str:
        text = super().__str__()
        if self.stopped_at is not None:
            text += f"; the drive stopped at t={self.stopped_at:.2f} s"
        if self.not_written:
            text += f"; not written: {', '.join(self.not_written)}"
        return text + ("; the rest of the run folder is kept" if self.run is not None else "")


def drive_configured(config: RunConfig, run: PreparedRun, log=print, progress: str | None = None) -> DrivenRun:
    """The run `config` asks for: the expert, or the networks with the Behavior Selector.
    `progress`: the label of a progress bar over the route (none if None)."""
    pilot: Pilot
    if config.pilot is PilotKind.EXPERT:
        regime = RegimeCheck(config.effective_regime())  # no weights to differ from
        expert_cfg = expert_config(regime.regime)
        pilot, effective, title = ExpertDriver(run.route, expert_cfg), {"expert": expert_cfg}, \
            f"{run.layout.name}: expert driver"
        plant_cfg = plant_config_for(config, grip=regime.regime.grip)
    else:
        from .selector_pilot import build_selector_pilot  # torch is imported only for network runs

        pilot, plant_cfg, effective = build_selector_pilot(config, run, log)
        regime = pilot.regime
        title = f"{run.layout.name}: {config.strategy.value} selector"
    if progress is None:
        return drive_pilot(config, run, pilot, plant_cfg, effective, title, log, regime)
    bar = ProgressPilot(pilot, progress)
    try:
        return drive_pilot(config, run, bar, plant_cfg, effective, title, log, regime)
    finally:
        bar.close()


class ProgressPilot:
    """A `Pilot` that also moves a progress bar along the route (tqdm; to stderr); every other part
    is the wrapped pilot's."""

    def __init__(self, pilot: Pilot, label: str):
        from tqdm import tqdm

        self._pilot = pilot
        self._label = label
        self.extra_columns = pilot.extra_columns
        self.uses_camera = pilot.uses_camera
        self._bar = tqdm(total=100, desc=f"{label:<14}", unit="%", leave=False, disable=None,  # none off a terminal
                         bar_format="{desc} {percentage:3.0f}% of the route |{bar}| {elapsed}")

    def command(self, x, y, yaw, speed, progress):
        done = int(progress.progress * 100)
        if done > self._bar.n:
            self._bar.update(done - self._bar.n)
        return self._pilot.command(x, y, yaw, speed, progress)

    def replace_route(self, route, speed: float) -> None:
        """A new destination: the bar starts again, on the new route."""
        self._bar.reset(total=100)
        self._bar.set_description(f"{self._label} (rerouted)")
        self._pilot.replace_route(route, speed)

    @property
    def stop_decel(self) -> float:
        return self._pilot.stop_decel

    def on_frame(self, t: float, image: np.ndarray) -> None:
        self._pilot.on_frame(t, image)

    def extra_row(self) -> dict:
        return self._pilot.extra_row()

    def status_text(self) -> str:
        return self._pilot.status_text()

    def results(self) -> PilotResults:
        return self._pilot.results()

    def close(self) -> None:
        self._bar.close()


def drive_pilot(config: RunConfig, run: PreparedRun, pilot: Pilot, plant_cfg: PlantConfig, effective: dict,
                title: str, log=print, regime: RegimeCheck | None = None) -> DrivenRun:
    """Drive the planned route with `pilot` on the plant; results into `config.out`.

    `regime` is the run's effective regime (default: the config's) and its mismatch with the
    weights: the ECU gets its limits (the emulator as flags, the in-process ECU as its config; an
    external ECU declares its own, which the regime stands for), config.json and summary.json
    record it.

    With `ecu="emulator"` (the default) the commands cross a CAN bus to the actuator-emulator
    process and back, and a capture process logs the bus; with `ecu="inprocess"` the same ECU
    logic and frames run in this process without a bus. A pilot that `uses_camera` gets the
    camera's frames (`on_frame`); its `extra_columns` / `extra_row()` add columns to the time
    series; its `results()` go into summary.json and switches.json.
    """
    folder = RunFolder(config.out)
    regime = regime or RegimeCheck(config.effective_regime())
    limits = regime.regime.actuator_limits()
    drive_cfg = DriveConfig(time_limit=config.time_limit, on_capture_loss=config.on_capture_loss)
    codec = Codec()
    script = parse_route_requests(config.route_requests)
    routes = RouteService(codec, run.planner, float(pilot.stop_decel),
                          ScriptedCommandCentre(codec, script) if script else None)
    faults = make_injector(config.faults(), codec)
    realtime = None
    shield = None
    emulators: list[ChildProcess] = []  # the emulator started for the run: its pid, its final counts once it ended
    watch: CaptureWatch | None = None
    result: DriveResult | None = None
    ended: DriveInterrupted | DriveOutputError | None = None
    bus_desc = "none (ECU logic in process)"
    with ExitStack() as held:  # from the drive on, Ctrl-C is held until the results are written
        ctrl_c: HeldCtrlC | None = None
        try:
            with ExitStack() as stack:
                if config.ecu is EcuKind.INPROCESS:
                    actuation = InProcessEcu(codec, EcuConfig.from_dbc(codec, limits=limits), faults=faults)
                else:
                    bus_config = run_bus_config(config)
                    bus_desc = bus_config.describe()
                    log(f"bus      {bus_desc}")
                    # In lockstep the emulator sends nothing before the bench's first VehicleState, so it
                    # and the capture start at once; a real-time emulator talks at once: the capture first.
                    together = config.clock is Clock.LOCKSTEP and config.ecu is EcuKind.EMULATOR
                    capture = start_capture(bus_config, folder.path, config.capture_formats.split(","),
                                            lockstep=config.clock is Clock.LOCKSTEP, wait=not together)
                    stack.callback(capture.end)  # last: it logs every frame to the end; a lost capture is a result
                    watch = CaptureWatch(capture)
                    if config.ecu is EcuKind.EXTERNAL:
                        log(f"ecu      external ECU on that bus (the bench starts no emulator), {config.clock}; "
                            f"capture pid {capture.pid} -> {capture.log_path.name}; its declared limits, the regime's "
                            f"{limits.max_accel:g} / {limits.max_decel:g} m/s^2 and {limits.max_steer_rate:g} rad/s, "
                            "are what the selector plans with")
                    else:
                        emulator = stack.enter_context(ChildProcess(
                            "actuator emulator", "bench.ecu.emulator",
                            [*bus_config.to_cli_args(), "--ignore-sigint", "--clock", config.clock.value,
                             *limit_cli_args(limits)], EMULATOR_READY, wait=not together))
                        capture.wait_ready()
                        emulator.wait_ready()
                        if together:  # and stop at once: the lockstep emulator sends nothing once the bench stops
                            stack.callback(capture.terminate)
                        log(f"emulator pid {emulator.pid} ({config.clock}), capture pid {capture.pid} -> "
                            f"{capture.log_path.name}")
                        emulators.append(emulator)
                    run_id = f"--run-id {bus_config.run_id} " if bus_config.host_local and bus_config.run_id else ""
                    log(f"routes   new destinations from a command centre: python -m bench command-centre "
                        f"{run_id}--goal X,Y")
                    bus = open_bus(bus_config, node="BENCH")
                    own_ecu = config.ecu is EcuKind.EMULATOR  # started for this run: its rejects are all the run's
                    if config.clock is Clock.REALTIME:
                        actuation = realtime = RealTimeCanEcu(bus, codec, codec.cycle_time_s("VehicleState"),
                                                              faults=faults, ecu_starts_with_run=own_ecu)
                    else:
                        actuation = CanEcu(bus, codec, faults=faults, ecu_starts_with_run=own_ecu)
                    stack.callback(actuation.close)
                folder.write_config(config, bus=bus_desc, plant=plant_cfg, drive=drive_cfg, faults=config.faults(),
                                    regime=regime.regime.to_dict(), **effective)
                with Plant(run.layout, plant_cfg) as plant:
                    sink = pilot.on_frame if pilot.uses_camera else None  # no camera user: no frame is rendered
                    if config.video:
                        video = RunVideo(folder / VIDEO, plant, plant_cfg.camera.rate_hz)
                        stack.callback(video.close)
                        sink = _with_video(sink, video, pilot)
                    if realtime is not None:  # after the setup: what is alive now is never collected mid-drive
                        shield = stack.enter_context(RealTimeShield(config.rt_priority,
                                                                    pids=[e.pid for e in emulators]))
                        log(f"realtime {shield.report.line()}")
                    ctrl_c = held.enter_context(HeldCtrlC())
                    try:
                        result = drive(plant, run.route, pilot, RoadSurface(run.layout), folder / SERIES, actuation,
                                       drive_cfg, frame_sink=sink, route_service=routes, capture=watch,
                                       timing=realtime.timing if realtime is not None else None,
                                       interrupted=lambda: ctrl_c.pressed > 0)
                    except (DriveInterrupted, DriveOutputError) as exc:  # the drive ended; its results are written below
                        result, ended = exc.result, exc
        finally:  # the children are stopped; whatever ended the drive, its results are written
            if result is not None:
                extra = {"layout": run.layout.name, "route": config.route, "pilot": config.pilot.value,
                         "ecu": config.ecu.value, "bus": bus_desc, "clock": config.clock.value,
                         "capture": watch.summary() if watch else None, **regime.summary()}
                if faults is not None:
                    extra["faults_inserted"] = faults.counts
                if realtime is not None:  # the bench's own timing in real time (bench.nodes.cycle_timing)
                    extra["timing"] = {**realtime.timing.summary(), "ecu_answers_missed_cycles": realtime.missed,
                                       "shield": shield.report.to_dict() if shield is not None else None}
                    log(f"timing   {timing_line(extra['timing'])}")
                else:
                    extra["timing"] = not_applicable("lockstep: the plant waits for the ECU, no deadline to miss")
                extra["ecu_safe_stops"] = sum(1 for e in result.events if e.kind is EventKind.ECU_SAFE_STOP)
                # the emulator's own final counts where it said them at its end (EcuStatus reports one
                # reason per 100 ms: its last round's rejects were not in yet), else what EcuStatus said
                final = _emulator_totals(emulators[0]) if emulators else None
                extra["ecu_rejects"] = final["rejected"] if final else actuation.ecu_rejects()
                extra["bench_rejects"] = actuation.bench_rejects()  # the ECU's frames that failed the bench's checks
                if any(extra["bench_rejects"].values()):
                    log(f"bench    {sum(extra['bench_rejects'].values())} frames under the ECU's identifiers failed the "
                        f"bench's checks, not applied: {', '.join(f'{k} {v}' for k, v in extra['bench_rejects'].items() if v)}")
                if routes.not_sent():
                    log(f"routes   {len(routes.not_sent())} scripted request(s) not sent: the run ended at "
                        f"t={result.summary.duration:.2f} s, before their time "
                        f"({', '.join(f't={t:g} s' for t, _ in routes.not_sent())})")
                if extra["ecu_rejects"].get("ID_CONFLICT"):
                    log(f"ecu      {extra['ecu_rejects']['ID_CONFLICT']} frames under the ECU's identifiers from another "
                        "node (ID_CONFLICT): a second sender on the bus")
                driven, failures = _write_results(folder, run, pilot, result, routes, extra, bus_desc, title,
                                                  config.figures)
        if isinstance(ended, DriveInterrupted):
            raise RunInterrupted(driven)
        if isinstance(ended, DriveOutputError):
            raise RunOutputError(ended, driven, driven.not_written, result.summary.duration)
        if failures:
            raise RunOutputError(failures[0], driven, driven.not_written)
        if ctrl_c is not None and ctrl_c.pressed:  # Ctrl-C after the drive: held until its results were written
            raise RunInterrupted(driven)
    return driven


def _emulator_totals(emulator: ChildProcess) -> dict | None:
    """The totals the emulator printed as it ended (EMULATOR DONE {...}), or None (killed, or none)."""
    for line in reversed(emulator.stdout):
        if line.startswith(EMULATOR_DONE):
            try:
                totals = json.loads(line[len(EMULATOR_DONE):])
            except ValueError:
                return None
            return totals if isinstance(totals, dict) and isinstance(totals.get("rejected"), dict) else None
    return None


def _write_results(folder: RunFolder, run: PreparedRun, pilot: Pilot, result: DriveResult, routes: RouteService,
                   extra: dict, bus_desc: str, title: str, policy: Figures) -> tuple[DrivenRun, list[OutputError]]:
    """summary.json and events.json first, then the rest (the figures as `policy` asks); a file the
    folder cannot take is noted (and named in the run's error), the others are still tried."""
    failures: list[OutputError] = []

    def attempt(path: Path, write):
        try:
            with writing(path):
                return write()
        except OutputError as exc:
            failures.append(exc)
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)  # no half file (a figure's writer may leave one)
            return None

    pilot_results = pilot.results()
    extra.update(pilot_results.summary)
    series = read_time_series(result.series_path)
    switches, switch_figures = folder.measure_switches(series, pilot_results.switches)  # entry state, error, grip
    extra.update(switch_figures)
    extra["route_requests"] = {"answered": len(routes.decisions),
                               "accepted": sum(1 for _, d in routes.decisions if d.accepted),
                               "not_sent": len(routes.not_sent())}  # the run ended before their time
    summary = {**result.summary.to_dict(), **extra}
    attempt(folder / SUMMARY, lambda: folder.write_summary(summary))
    attempt(folder / EVENTS, lambda: folder.write_events(result.events))
    if pilot_results.switches is not None:
        attempt(folder / SWITCHES, lambda: folder.write_switches([m.to_dict() for m in switches]))
    attempt(folder / ROUTE_REQUESTS, lambda: folder.write_route_requests(routes.to_dict()))
    if wanted(policy, bool(summary.get("clean"))):
        if run.route_png is None:
            attempt(folder / ROUTE_PNG, lambda: route_figure(run.layout, run.route, folder / ROUTE_PNG))
        attempt(folder / SPEED_PNG, lambda: speed_figure(series, folder / SPEED_PNG, title))
        decisions = [d.to_dict() for _, d in routes.decisions]
        attempt(folder / PATH_PNG, lambda: path_figure(run.layout, run.route, series, decisions, folder / PATH_PNG))
    driven = DrivenRun(result, folder, summary, bus_desc, extra["capture"], tuple(e.path.name for e in failures))
    return driven, failures


def timing_line(timing: dict) -> str:
    """One line of a real-time run's timing block: lateness, missed cycles, the longest stall, overruns."""
    lat = timing["lateness_ms"]
    if lat["p99"] is None:
        return "no cycles"
    text = (f"lateness p50 {lat['p50']:.2f} / p99 {lat['p99']:.2f} / max {lat['max']:.2f} ms, "
            f"{timing['late_cycles']} late and {timing['missed_cycles']} missed of {timing['cycles']} cycles, "
            f"longest stall {timing['longest_stall_ms']:.1f} ms, {timing['overruns']} overrun(s)")
    if timing.get("run_delay_ms"):
        text += f", unscheduled {timing['run_delay_ms']['total']:.1f} ms"
    return text + ("" if timing["contract_kept"] else "; the bench BROKE its timing contract")


def _with_video(sink, video: RunVideo, pilot: Pilot):
    def both(t: float, image: np.ndarray) -> None:
        if sink is not None:
            sink(t, image)
        video.add(t, image, pilot.status_text())
    return both


def format_route(route: Route) -> str:
    lines = [f"  {'#':>2}  {'instruction':<11} {'at s (m)':>9} {'to s (m)':>9} {'heading':>8}"]
    for n, ins in enumerate(route.instructions, start=1):
        lines.append(f"  {n:>2}  {ins.kind.name:<11} {ins.s_start:>9.2f} {ins.s_end:>9.2f} "
                     f"{math.degrees(ins.heading_change):>+7.0f}°")
    return "\n".join(lines)
