"""One closed-loop drive of a route: pilot -> DriveCommand -> ECU -> ActuatorCommand -> plant.

Per plant cycle (10 ms, the VehicleState / ActuatorCommand cycle of the DBC):
  - every pilot cycle (20 ms, the DriveCommand cycle): route tracker -> pilot (expert today, the
    Behavior Selector later), one time-series row, event detection, end conditions;
  - the ECU gets the DriveCommand (when one is due) and the VehicleState, and answers with the
    ActuatorCommand the plant then applies (`bench.nodes.ecu_link`: in process, or over a CAN bus);
  - the plant steps.
End conditions: at the goal and stopped (success), a wheel on grass (failed), the car off its
route (another road, or off its lane for half a second: failed, `OffRouteWatch`), the ECU lost (the
bench brakes the car itself and records until it stands, failed), the time limit; the capture
lost with `on_capture_loss` stop (braked to a standstill through the ECU, failed); Ctrl-C
(`DriveInterrupted`) and a run folder that cannot take the time series (`DriveOutputError`):
both end the drive, send the final RouteStatus (ABORTED) and carry the result of what ran.

Route requests (`bench.nodes.route_link.RouteService`, optional): every pilot cycle the service takes
the RouteRequest frames that came in, answers them (RouteStatus) and may hand over a new route;
the drive then follows it from where the car is: a new tracker, the pilot's `replace_route`, the
goal of the new route. The time series' `s` starts again at 0 on the new route.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol

import can
import numpy as np

from selector.behaviors import Behavior
from selector.command import DriveCommand
from selector.config_checks import check_numbers
from selector.route import Route
from selector.route_tracker import RouteProgress, RouteTracker
from track_tiles.surface import RoadSurface

from can_dbc.codec import EcuState

from bench.bus.capture import OnCaptureLoss
from bench.nodes.ecu_link import Actuation, EcuLost
from bench.output import OutputError
from bench.nodes.route_link import RouteService
from .pilot import Pilot
from .metrics import (COLUMNS, Event, EventDetector, EventKind, OffRouteWatch, Summary, TimeSeriesWriter,
                      read_time_series, summarise, wheel_lateral_offsets)
from bench.plant.simulator import Plant
from bench.plant.signals import ActuatorInput, PlantState

PILOT_HZ = 50  # DriveCommand cycle (20 ms); the plant runs at its own control_hz (the 10 ms cycle)
FINAL_STATUS_REPEATS = 3  # RouteStatus ARRIVED / ABORTED frames at the end of a run


class CycleTimingWatch(Protocol):
    # a real-time loop's own timing (`bench.nodes.cycle_timing.CycleTiming`)
    def take_events(self, final: bool = False) -> list[tuple[str, float, str]]: ...

    def broken(self) -> str | None: ...


class CaptureWatch(Protocol):
    # once per pilot cycle: None while the capture runs, what happened the first time it is found ended
    def check(self, t: float) -> str | None: ...


@dataclass(frozen=True)
class DriveConfig:
    time_limit: float = 120.0  # s
    goal_tolerance: float = 0.15  # m: the rear axle's distance from the route's end point
    stopped_speed: float = 0.05  # m/s
    stop_on_leaving_road: bool = True
    stop_on_leaving_route: bool = True  # the car took another road or stayed off its lane (OffRouteWatch)
    failsafe_brake_s: float = 2.0  # after losing the ECU: how long the bench brakes the car itself
    rearm_after_safe_stop: bool = True  # the bench, as supervisor, re-arms an ECU that went to SAFE_STOP
    on_capture_loss: OnCaptureLoss = OnCaptureLoss.CONTINUE

    def __post_init__(self) -> None:
        check_numbers(self, {"time_limit": "(0, 86400] s", "goal_tolerance": "(0, 10] m",
                             "stopped_speed": "(0, 10] m/s", "failsafe_brake_s": "[0, 60] s"})


@dataclass(frozen=True)
class DriveResult:
    summary: Summary
    events: list[Event]
    series_path: Path
    cycles: int


class DriveInterrupted(KeyboardInterrupt):
    """Ctrl-C ended the drive; `result` is what it recorded (a KeyboardInterrupt still, for callers
    that only want to stop)."""

    def __init__(self, result: DriveResult) -> None:
        super().__init__("interrupted")
        self.result = result


class DriveOutputError(OutputError):
    """The run folder could not take the time series any more; the drive ended; `result` is what it
    recorded (the file holds whole rows up to the failure)."""

    def __init__(self, error: OutputError, result: DriveResult) -> None:
        super().__init__(error.path, error.cause)
        self.result = result


@dataclass
class _Recorder:
    """The per-pilot-cycle record of a drive: one time-series row, then event detection."""

    writer: TimeSeriesWriter
    detector: EventDetector
    plant: Plant
    surface: RoadSurface
    pilot: Pilot
    extra_columns: tuple[str, ...]

    def record(self, state: PlantState, cmd: DriveCommand, progress: RouteProgress, route: Route) -> list[Event]:
        self.writer.write({
            "t": state.t, "x": state.x, "y": state.y, "yaw": state.yaw, "speed": state.speed,
            "target_speed": cmd.target_speed, "steering": state.steering_angle,
            "steering_cmd": cmd.steering_angle, "behavior": cmd.behavior, "blend": cmd.blend,
            "s": progress.s, "lateral_offset": progress.lateral_offset,
            "heading_error": progress.heading_error, "distance_to_next": progress.distance_to_next,
            "progress": progress.progress,
            **(self.pilot.extra_row() if self.extra_columns else {}),
        })
        wheels = self.plant.wheel_positions()
        offsets = wheel_lateral_offsets(route, progress.s, wheels)
        return self.detector.update(state.t, progress.s, offsets, self.surface.on_road(wheels),
                                    self.plant.chassis_contacts())


def drive(plant: Plant, route: Route, pilot: Pilot, surface: RoadSurface, series_path: str | Path,
          actuation: Actuation, config: DriveConfig = DriveConfig(), start_speed: float = 0.0,
          frame_sink: Callable[[float, np.ndarray], None] | None = None,
          route_service: RouteService | None = None, capture: CaptureWatch | None = None,
          timing: CycleTimingWatch | None = None, interrupted: Callable[[], bool] | None = None) -> DriveResult:
    """Drive `route` from its start until the goal, the road's edge, a lost ECU or the time limit.

    `frame_sink(t, image)`, if given, receives every camera frame when one is due (the camera's
    rate); without it no frame is rendered. `capture`, if given, is checked every pilot cycle; its
    loss is an event, and with `config.on_capture_loss` STOP the car is braked to a standstill.
    `timing`, if given (real time), is asked every cycle for the bench's overruns (BENCH_OVERRUN
    events); a run whose timing broke the contract has that as its result. `interrupted`, if given,
    is asked every cycle whether Ctrl-C came (a held SIGINT, `bench.output.HeldCtrlC`): the drive
    then ends as on a KeyboardInterrupt.
    Raises `DriveInterrupted` (Ctrl-C) or `DriveOutputError` (series.csv cannot be written) after
    the drive's end, with its result.
    """
    if plant.config.control_hz % PILOT_HZ:
        raise ValueError(f"plant cycle rate {plant.config.control_hz} Hz is not a multiple of {PILOT_HZ} Hz")
    pilot_every = plant.config.control_hz // PILOT_HZ
    x0, y0, yaw0 = route.start_pose
    state = plant.reset(x0, y0, yaw0, speed=start_speed)
    tracker = RouteTracker(route)
    detector = EventDetector(plant.track)
    route_watch = OffRouteWatch()
    max_cycles = int(math.ceil(config.time_limit * plant.config.control_hz))
    progress: RouteProgress | None = None
    cycle = 0
    in_safe_stop = False
    ecu_modes: set[EcuState] = set()  # the modes the ECU reported (a run whose ECU never became active says so)
    braking_to_stop = False  # the capture was lost and on_capture_loss is STOP
    cmd = None
    last_cmd = DriveCommand(0.0, 0.0, Behavior.FOLLOW_LANE)
    ended: BaseException | None = None
    extra_columns = tuple(pilot.extra_columns)
    with TimeSeriesWriter(series_path, COLUMNS + extra_columns) as writer:
        recorder = _Recorder(writer, detector, plant, surface, pilot, extra_columns)
        try:
            for cycle in range(max_cycles):
                if interrupted is not None and interrupted():
                    raise KeyboardInterrupt
                cmd = None
                if cycle % pilot_every == 0:
                    progress = tracker.update(state.x, state.y, state.yaw)
                    if route_service is not None:
                        route, tracker, progress = _serve_routes(route_service, actuation, pilot, detector, state,
                                                                 route, tracker, progress, route_watch)
                    if capture is not None:
                        lost = capture.check(state.t)
                        if lost is not None:
                            detector.add(Event(state.t, EventKind.CAPTURE_LOST, progress.s, lost))
                            braking_to_stop = config.on_capture_loss is OnCaptureLoss.STOP
                    if frame_sink is not None and plant.camera_due():
                        frame_sink(state.t, plant.camera_image())
                    cmd = pilot.command(state.x, state.y, state.yaw, state.speed, progress)
                    if braking_to_stop:
                        cmd = dataclasses.replace(cmd, target_speed=0.0)  # the pilot keeps the lane
                    last_cmd = cmd
                    new = recorder.record(state, cmd, progress, route)
                    if config.stop_on_leaving_road and any(e.kind is EventKind.LEFT_ROAD for e in new):
                        break
                    off_route = route_watch.check(state.t, progress)
                    if off_route is not None and config.stop_on_leaving_route:
                        detector.add(Event(state.t, EventKind.OFF_ROUTE, progress.s, off_route))
                        break
                    stopped = abs(state.speed) <= config.stopped_speed
                    if route.length - progress.s <= config.goal_tolerance and stopped:
                        to_goal = math.hypot(state.x - float(route.x[-1]), state.y - float(route.y[-1]))
                        if to_goal <= config.goal_tolerance:
                            detector.add(Event(state.t, EventKind.DESTINATION, progress.s,
                                               f"{to_goal:.3f} m from the goal"))
                        else:
                            detector.add(Event(state.t, EventKind.MISSED_GOAL, progress.s,
                                               f"{to_goal:.2f} m from the goal"))
                        break
                    if braking_to_stop and stopped:
                        detector.add(Event(state.t, EventKind.RUN_STOPPED, progress.s,
                                           "the capture was lost (on_capture_loss: stop)"))
                        break
                elif frame_sink is not None and plant.camera_due():
                    frame_sink(state.t, plant.camera_image())
                try:
                    reply = actuation.actuate(cycle, state, cmd)
                except EcuLost as exc:
                    _timing_events(timing, detector, progress)
                    detector.add(Event(state.t, EventKind.ECU_LOST, progress.s if progress else 0.0, str(exc)))
                    state, progress = _failsafe_stop(plant, config, recorder, tracker, route, state, progress,
                                                     last_cmd.behavior, pilot_every)
                    break
                ecu_modes.add(reply.ecu_mode)
                safe_stop = reply.ecu_mode in (EcuState.SAFE_STOP, EcuState.FAULT)
                if safe_stop and not in_safe_stop:
                    detector.add(Event(state.t, EventKind.ECU_SAFE_STOP, progress.s if progress else 0.0,
                                       f"ECU reports {reply.ecu_mode.name}"))
                    if config.rearm_after_safe_stop:
                        actuation.arm()
                elif safe_stop and config.rearm_after_safe_stop and cycle % pilot_every == 0:
                    actuation.arm()  # keep asking while commands are valid again
                in_safe_stop = safe_stop
                _timing_events(timing, detector, progress)
                state = plant.step(reply.actuator)
            else:
                never = ("" if EcuState.ACTIVE in ecu_modes else
                         f"; the ECU never became active, {' / '.join(sorted(m.name for m in ecu_modes))} throughout")
                detector.add(Event(state.t, EventKind.TIMEOUT, progress.s if progress else 0.0,
                                   f"time limit {config.time_limit:g} s{never}"))
        except KeyboardInterrupt as exc:
            ended = exc
            detector.add(Event(state.t, EventKind.INTERRUPTED, progress.s if progress else 0.0, "Ctrl-C (SIGINT)"))
        except OutputError as exc:
            ended = exc
            detector.add(Event(state.t, EventKind.OUTPUT_FAILED, progress.s if progress else 0.0, str(exc)))
    if route_service is not None:
        arrived = any(e.kind is EventKind.DESTINATION for e in detector.events)
        try:
            # three times: the last word of the run, and the bus may drop a frame (UDP does)
            actuation.send_frames([route_service.final(arrived, route, progress) for _ in range(FINAL_STATUS_REPEATS)])
        except (can.CanError, OSError):  # the bus may be gone with the ECU; the run's result does not depend on it
            pass
    _timing_events(timing, detector, progress, final=True)
    summary = summarise(read_time_series(series_path), detector.events, route.length,
                        bench_overrun=timing.broken() if timing is not None else None)
    result = DriveResult(summary, detector.events, Path(series_path), cycle + 1)
    if isinstance(ended, KeyboardInterrupt):
        raise DriveInterrupted(result) from None
    if isinstance(ended, OutputError):
        raise DriveOutputError(ended, result) from None
    return result


def _timing_events(timing: CycleTimingWatch | None, detector: EventDetector, progress: RouteProgress | None,
                   final: bool = False) -> None:
    """The bench's own overruns since the last cycle, as BENCH_OVERRUN events at their run time."""
    if timing is not None:
        for _, t, detail in timing.take_events(final):
            detector.add(Event(t, EventKind.BENCH_OVERRUN, progress.s if progress else 0.0, detail))


def _serve_routes(service: RouteService, actuation: Actuation, pilot: Pilot, detector: EventDetector, state,
                  route: Route, tracker: RouteTracker, progress: RouteProgress, route_watch: OffRouteWatch):
    """One pilot cycle of route requests: answer them; on an accepted one, switch to its route (a new
    tracker, and the off-route watch starts afresh on it)."""
    answered = len(service.decisions)
    frames, accepted = service.cycle(state.t, actuation.received(), (state.x, state.y, state.yaw), state.speed,
                                     route, progress)
    for t, d in service.decisions[answered:]:
        kind = EventKind.ROUTE_ACCEPTED if d.accepted else EventKind.ROUTE_REJECTED
        detector.add(Event(t, kind, progress.s, f"request {d.request.request_id} to "
                                                f"({d.request.goal[0]:g}, {d.request.goal[1]:g}): "
                                                f"{d.reason.name + ', ' if not d.accepted else ''}{d.detail}"))
    actuation.send_frames(frames)
    if accepted is not None:
        route = accepted.route
        tracker = RouteTracker(route)
        route_watch.reset()
        progress = tracker.update(state.x, state.y, state.yaw)
        pilot.replace_route(route, state.speed)
    return route, tracker, progress


def _failsafe_stop(plant: Plant, config: DriveConfig, recorder: _Recorder, tracker: RouteTracker, route: Route,
                   state: PlantState, progress: RouteProgress | None, behavior: Behavior,
                   pilot_every: int) -> tuple[PlantState, RouteProgress | None]:
    """The plant side's own reaction to a lost ECU: brake to standstill with the wheels straight,
    recorded (a row every pilot cycle and the last one standing, with event detection) as the drive is."""
    stop = DriveCommand(0.0, 0.0, behavior)
    for n in range(1, int(config.failsafe_brake_s * plant.config.control_hz) + 1):
        state = plant.step(ActuatorInput(0.0, 0.0))
        standing = abs(state.speed) < 0.01
        if n % pilot_every == 0 or standing:
            progress = tracker.update(state.x, state.y, state.yaw)
            recorder.record(state, stop, progress, route)
        if standing:
            break
    return state, progress
