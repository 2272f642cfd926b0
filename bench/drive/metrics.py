"""Driving metrics of a run: the time series, the events, and the summary every evaluation uses.

Time series: one row per control cycle, written as CSV. Why CSV rather than Parquet: no extra
dependency (pyarrow is large), readable by every tool and by people, and written line by line,
each row in one `os.write` (`bench.output.WholeLineFile`), so a crash or Ctrl-C loses at most the
row being written and a full disk leaves whole rows only.

Events (edge-triggered: one event when a condition starts, not one per cycle):
- LANE_DEPARTURE: a wheel's contact point (projected onto the lane centre on its own) beyond the
  outer edge of a line bounding the lane
  (right: the edge line; left: the centre line), offsets measured from the route's lane centre;
- LEFT_ROAD: a wheel's contact point on grass (the road surface as drawn on the ground texture);
- COLLISION: the chassis touches anything but through its wheels (e.g. it rolled over);
- TIMEOUT: the run's time limit passed before the destination;
- ECU_LOST: no ActuatorCommand came back for a cycle (the bench then brakes the car itself);
- ECU_SAFE_STOP: the ECU reports SAFE_STOP or FAULT (e.g. its watchdog tripped); the bench re-arms it;
- BENCH_OVERRUN: in real time, the bench itself was late: cycles later than the overrun threshold
  (one event per episode, at its first cycle), or a gap in the ECU's answers its own stall explains
  (`bench.nodes.cycle_timing`); a run whose timing broke the contract fails with reason "bench overrun";
- CAPTURE_LOST: the capture process ended during the drive: `can.log` holds the bus only up to then
  (the detail says up to when); the run goes on or stops as `on_capture_loss` says;
- RUN_STOPPED: the bench braked the car to a standstill and ended the run (after a lost capture,
  with `on_capture_loss` stop);
- INTERRUPTED: Ctrl-C (SIGINT) ended the drive;
- OUTPUT_FAILED: the run folder could not take the time series any more (disk full): the drive ended;
- OFF_ROUTE: the car left its route while still on the tarmac: its centre beyond the tracker's
  off-route tolerance (half the lane width + 0.15 m) for `OffRouteWatch.sustain_s`, or found by the
  tracker's whole-route search farther along (or back) the route than it could have driven (it took
  another road that meets the route elsewhere); the run ends there, failed ("left its route");
- DESTINATION: at the goal (the rear axle within `goal_tolerance` of the route's end point) and stopped;
- MISSED_GOAL: stopped at the end of the route but farther than `goal_tolerance` from its end
  point (an overshoot: the route tracker's s saturates at the route's length, so the distance to
  the end point is what tells).

Summary: success = destination reached and stopped without leaving the road and without a
collision; result = clean (a success without a lane departure), success (with lane departures) or
failed (`reason` says why); time to destination; route completion; RMS and max lateral offset;
lane departures; mean squared speed error between the commanded ("predicted", the paper's metric)
and the measured speed, over the run and after the launch.

Speed error and switches (what measures an interface mismatch rather than the ECU's rate limit):
- the launch ends at the first cycle at which the car has moved (its measured speed exceeded
  `MOVED_SPEED` at that cycle or before) and |commanded - measured| <= `LAUNCH_TOLERANCE`;
  `mse_after_launch` is the mean squared error from that cycle to the end (None if never reached);
- per behaviour switch (`switch_metrics`): the entry state (speed, heading error, lateral offset at
  the switch's cycle) against the next behaviour's entry interface, with the verdict; the peak and
  the integrated squared error (sum of error^2 x cycle time) over the window from the switch to the
  next switch, at most `SWITCH_WINDOW_S`; and while the next behaviour is in control (to the next
  switch or the end) the peak |lateral acceleration| (speed x yaw rate, the yaw rate by central
  differences of the series' yaw), as grip use: that peak / (grip x g), and the peak |lateral offset|.
"""

from __future__ import annotations

import csv
import enum
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from selector.behaviors import Behavior
from selector.interface import EntryInterface, VehicleState
from selector.route import Route, project_points_onto_polyline
from selector.route_tracker import RouteProgress
from track_tiles.spec import DEFAULT_SPEC, TrackSpec
from vehicle_urdf.car_spec import G, CarSpec

from bench.output import WholeLineFile, writing

COLUMNS = (
    "t", "x", "y", "yaw", "speed", "target_speed", "steering", "steering_cmd", "behavior", "blend",
    "s", "lateral_offset", "heading_error", "distance_to_next", "progress",
)


class EventKind(enum.Enum):
    LANE_DEPARTURE = "lane_departure"
    LEFT_ROAD = "left_road"
    COLLISION = "collision"
    TIMEOUT = "timeout"
    ECU_LOST = "ecu_lost"
    ECU_SAFE_STOP = "ecu_safe_stop"
    DESTINATION = "destination"
    MISSED_GOAL = "missed_goal"
    ROUTE_ACCEPTED = "route_accepted"  # a command centre's route request: the car drives to its goal now
    ROUTE_REJECTED = "route_rejected"  # ... refused with a reason; the car keeps its route
    CAPTURE_LOST = "capture_lost"
    RUN_STOPPED = "run_stopped"
    INTERRUPTED = "interrupted"
    OUTPUT_FAILED = "output_failed"
    BENCH_OVERRUN = "bench_overrun"  # real time: the bench, not the ECU, was late
    OFF_ROUTE = "off_route"  # the car left its route (another road, or off its lane for long): the run ends


@dataclass(frozen=True)
class Event:
    t: float
    kind: EventKind
    s: float
    detail: str = ""

    def to_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind.value, "s": self.s, "detail": self.detail}


class TimeSeriesWriter:
    """CSV writer of the run's rows; every row is in the file (whole, or not at all) as it is
    written. A row the folder cannot take raises `OutputError` naming the file."""

    def __init__(self, path: str | Path, columns: Sequence[str] = COLUMNS):
        self.path = Path(path)
        with writing(self.path.parent):
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = tuple(columns)
        self._file = WholeLineFile(self.path)
        self._writer = csv.writer(self._file)  # one write() per row
        self._writer.writerow(self.columns)

    @property
    def rows(self) -> int:
        return max(self._file.lines - 1, 0)

    def write(self, row: dict) -> None:
        self._writer.writerow([_cell(row[c]) for c in self.columns])

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> TimeSeriesWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _cell(v) -> str:
    if type(v) is float and v - v == 0.0:  # most cells: a finite plain float
        return repr(v)
    if isinstance(v, enum.Enum):
        return v.name
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    return str(v)


def read_time_series(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a time-series CSV; numeric columns as float arrays, others as str arrays."""
    with Path(path).open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path}: empty time series (no header)")
    header, body = rows[0], rows[1:]
    columns: dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        values = [r[i] for r in body if len(r) == len(header)]
        try:
            columns[name] = np.array([float(v) for v in values])
        except ValueError:
            columns[name] = np.array(values)
    return columns


# ----------------------------------------------------------------------------- events


def lane_bounds(spec: TrackSpec = DEFAULT_SPEC) -> tuple[float, float]:
    """(right, left) lateral offsets from the lane centre beyond which a wheel has left its lane."""
    half = spec.lane_width / 2
    return -(half + spec.edge_line_width), half + spec.centre_line_width / 2


WHEEL_REACH = 0.5  # m of route either side of the car's s that holds every wheel's foot on the lane centre


def wheel_lateral_offsets(route: Route, s: float, wheels_xy: np.ndarray) -> np.ndarray:
    """Signed lateral offsets of the wheels from the lane centre (left positive), each wheel
    projected onto the route's centreline near the car's `s`: under a car on a sharp bend the lane
    curves, and one normal at the car's reference point misplaces the front wheels by centimetres."""
    lo = max(int(route.s.searchsorted(s - WHEEL_REACH)) - 1, 0)
    hi = int(route.s.searchsorted(s + WHEEL_REACH)) + 1
    return np.array([foot.lateral for foot in project_points_onto_polyline(wheels_xy, route.x, route.y, route.s,
                                                                            route.heading, lo, hi)])


@dataclass
class EventDetector:
    """Turns per-cycle conditions into edge-triggered events."""

    spec: TrackSpec = DEFAULT_SPEC
    events: list[Event] = field(default_factory=list)
    _active: set[EventKind] = field(default_factory=set)

    def _edge(self, kind: EventKind, now: bool, t: float, s: float, detail: str | Callable[[], str]) -> None:
        """`detail` may be a function: formatted only when the event happens, not every cycle."""
        if now and kind not in self._active:
            self.events.append(Event(t, kind, s, detail() if callable(detail) else detail))
            self._active.add(kind)
        elif not now:
            self._active.discard(kind)

    def update(self, t: float, s: float, wheel_offsets: np.ndarray, wheels_on_road: np.ndarray,
               chassis_contacts: int) -> list[Event]:
        before = len(self.events)
        right, left = lane_bounds(self.spec)
        out = (wheel_offsets < right) | (wheel_offsets > left)
        self._edge(EventKind.LANE_DEPARTURE, bool(out.any()), t, s,
                   lambda: f"wheel offsets {np.array2string(np.asarray(wheel_offsets), precision=3)} m")
        self._edge(EventKind.LEFT_ROAD, not bool(np.all(wheels_on_road)), t, s,
                   lambda: f"{int(np.count_nonzero(~np.asarray(wheels_on_road)))} wheel(s) on grass")
        self._edge(EventKind.COLLISION, chassis_contacts > 0, t, s, lambda: f"{chassis_contacts} chassis contact(s)")
        return self.events[before:]

    def add(self, event: Event) -> None:
        self.events.append(event)


@dataclass
class OffRouteWatch:
    """Whether the car has left its route, from the tracker's progress every pilot cycle.

    Without it a car that takes another road is tracked wherever the road meets the route again
    (often its goal), and the selector is given instructions of a road the car is not on: the run
    then fails for a reason it did not have ("stopped past the goal"). The thresholds lie above
    what any successful run of the regime map showed (`bench/drive/README.md`).
    """

    sustain_s: float = 0.5  # s: off the tracker's tolerance this long
    jump_m: float = 0.3  # m: a whole-route search that moves the car this far along the route
    _since: float | None = None
    _last_s: float | None = None

    def reset(self) -> None:
        """A new route (a route request accepted): its progress starts afresh."""
        self._since = self._last_s = None

    def check(self, t: float, progress: RouteProgress) -> str | None:
        """The event's detail when the car has left its route at this cycle, else None."""
        left = None
        if progress.reacquired and self._last_s is not None and abs(progress.s - self._last_s) > self.jump_m:
            left = (f"found {progress.s - self._last_s:+.2f} m along the route from where it was "
                    f"(s {self._last_s:.2f} -> {progress.s:.2f} m): on another road")
        if progress.off_route:
            if self._since is None:
                self._since = t
            if left is None and t - self._since >= self.sustain_s - 1e-9:
                left = f"{abs(progress.lateral_offset):.2f} m off the route's lane centre for {t - self._since:.2f} s"
        else:
            self._since = None
        self._last_s = progress.s
        return left


# ----------------------------------------------------------------------------- summary

LAUNCH_TOLERANCE = 0.05  # m/s: the car has reached its commanded speed when this close to it
MOVED_SPEED = 0.05  # m/s: the car has moved once its measured speed exceeded this (the drive's "stopped")
SWITCH_WINDOW_S = 1.5  # s: a switch's error window ends at the next switch or this long after it
DEFAULT_GRIP = CarSpec().tyre_friction  # the URDF's tyre friction, when a run records no regime


class RunOutcome(enum.StrEnum):
    """What a user would call a run (summary.json's `result`; `success` keeps its meaning: clean or success)."""

    CLEAN = "clean"  # at the goal and stopped, never left the road or its route, no collision, no lane departure
    SUCCESS = "success"  # the same, but it left its lane (lane departures > 0)
    FAILED = "failed"  # not at the goal and stopped, or it left the road or its route or collided (`reason` says which)


def run_outcome(success: bool, lane_departures: int) -> RunOutcome:
    if not success:
        return RunOutcome.FAILED
    return RunOutcome.CLEAN if lane_departures == 0 else RunOutcome.SUCCESS


def _truthy(value: Any) -> bool:
    return value is True or str(value).strip().lower() in ("true", "1")


def outcome_of(row: Mapping[str, Any]) -> RunOutcome:
    """A run's outcome from its summary.json or a campaign row (results.csv holds strings): its
    `result` when it has one, else from `success` and `lane_departures`."""
    result = row.get("result")
    if result not in (None, ""):
        return RunOutcome(str(result))
    departures = row.get("lane_departures")
    return run_outcome(_truthy(row.get("success")), int(float(departures)) if departures not in (None, "") else 0)


def outcome_counts(rows: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """runs, success (clean or success), clean and failed counts of summaries or campaign rows."""
    outcomes = [outcome_of(r) for r in rows]
    clean = outcomes.count(RunOutcome.CLEAN)
    failed = outcomes.count(RunOutcome.FAILED)
    return {"runs": len(outcomes), "success": len(outcomes) - failed, "clean": clean, "failed": failed}


def launch_end_index(target_speed: np.ndarray, speed: np.ndarray, tolerance: float = LAUNCH_TOLERANCE,
                     moved: float = MOVED_SPEED) -> int | None:
    """The first row at which the car has moved (measured speed above `moved` at this row or an
    earlier one) and is within `tolerance` of its commanded speed; None if there is none."""
    v = np.asarray(speed, dtype=float)
    has_moved = np.logical_or.accumulate(v > moved) if v.size else np.zeros(0, dtype=bool)
    reached = np.flatnonzero(has_moved & (np.abs(np.asarray(target_speed, dtype=float) - v) <= tolerance))
    return int(reached[0]) if reached.size else None


@dataclass(frozen=True)
class Summary:
    success: bool
    reason: str
    time_to_destination: float | None
    duration: float
    route_length: float
    completion_pct: float
    rms_lateral_offset: float
    max_lateral_offset: float
    lane_departures: int
    left_road: bool
    collisions: int
    mean_squared_speed_error: float
    result: str  # RunOutcome's value: clean | success | failed
    clean: bool
    mse_after_launch: float | None  # (m/s)^2 from the launch's end on (None: never reached)
    launch_end_t: float | None  # s: when the car first reached its commanded speed
    launch_share: float | None  # of the run's summed squared speed error, the part before launch_end_t

    def to_dict(self) -> dict:
        return asdict(self)


CAR_FAILURES = (EventKind.LEFT_ROAD, EventKind.COLLISION, EventKind.OFF_ROUTE, EventKind.MISSED_GOAL)
FAILURE_WORDS = {EventKind.LEFT_ROAD: "left the road", EventKind.COLLISION: "collision",
                 EventKind.OFF_ROUTE: "left its route", EventKind.MISSED_GOAL: "stopped past the goal"}


def summarise(series: dict[str, np.ndarray], events: Iterable[Event], route_length: float,
              bench_overrun: str | None = None) -> Summary:
    """`bench_overrun`: why the bench's own timing broke its contract in this run (real time), if it
    did: then the run is failed with that reason, whatever the car did (not a valid sample)."""
    events = list(events)
    kinds = [e.kind for e in events]
    t = np.asarray(series["t"], dtype=float)
    lateral = np.asarray(series["lateral_offset"], dtype=float)
    error = np.asarray(series["target_speed"], dtype=float) - np.asarray(series["speed"], dtype=float)
    arrived = next((e for e in events if e.kind is EventKind.DESTINATION), None)
    left_road = EventKind.LEFT_ROAD in kinds
    collisions = kinds.count(EventKind.COLLISION)
    success = (arrived is not None and not left_road and collisions == 0 and bench_overrun is None
               and EventKind.OFF_ROUTE not in kinds)
    if success:
        reason = "destination reached and stopped"
    elif EventKind.INTERRUPTED in kinds:
        reason = "interrupted"
    elif EventKind.OUTPUT_FAILED in kinds:
        reason = "stopped: " + next(e.detail for e in events if e.kind is EventKind.OUTPUT_FAILED)
    elif bench_overrun is not None:
        reason = bench_overrun
    elif (lost := next((e for e in events if e.kind is EventKind.ECU_LOST), None)) is not None and not any(
            e.kind in CAR_FAILURES and e.t < lost.t for e in events):
        # the ECU was lost first: what the car did after it, in the bench's own failsafe stop (wheels
        # straight, mid-bend too), is not the run's cause
        after = sorted({FAILURE_WORDS[e.kind] for e in events if e.kind in CAR_FAILURES})
        reason = "actuator ECU lost" + (f" (then {', '.join(after)} in the bench's failsafe stop)" if after else "")
    elif left_road:
        reason = "left the road"
    elif collisions:
        reason = "collision"
    elif EventKind.OFF_ROUTE in kinds:
        reason = "left its route"
    elif EventKind.MISSED_GOAL in kinds:
        reason = "stopped past the goal (" + next(e.detail for e in events if e.kind is EventKind.MISSED_GOAL) + ")"
    elif EventKind.ECU_LOST in kinds:
        reason = "actuator ECU lost"
    elif EventKind.RUN_STOPPED in kinds:
        reason = "stopped: " + next(e.detail for e in events if e.kind is EventKind.RUN_STOPPED)
    elif EventKind.TIMEOUT in kinds:  # with what the ECU did, where it explains the car's standing still
        detail = next(e.detail for e in events if e.kind is EventKind.TIMEOUT)
        notes = [detail.split("; ", 1)[1]] if "; " in detail else []
        if stops := kinds.count(EventKind.ECU_SAFE_STOP):
            notes.append(f"the ECU went to SAFE_STOP {stops}x")
        reason = "timeout" + (f" ({'; '.join(notes)})" if notes else "")
    else:
        reason = "did not reach the destination"
    n = len(t)
    # After a command centre's new route, completion is of that route (progress restarts on it).
    rerouted = [e.t for e in events if e.kind is EventKind.ROUTE_ACCEPTED]
    on_last = t >= rerouted[-1] - 1e-9 if rerouted else np.ones(n, dtype=bool)
    progress = np.asarray(series["progress"], dtype=float)[on_last]
    departures = kinds.count(EventKind.LANE_DEPARTURE)
    outcome = run_outcome(success, departures)
    squared = error ** 2
    k = launch_end_index(series["target_speed"], series["speed"])
    total = float(squared.sum())
    return Summary(
        success=success,
        reason=reason,
        time_to_destination=arrived.t if arrived else None,
        duration=float(t[-1]) if n else 0.0,
        route_length=route_length,
        completion_pct=float(100.0 * np.clip(np.max(progress), 0, 1)) if progress.size else 0.0,
        rms_lateral_offset=float(np.sqrt(np.mean(lateral ** 2))) if n else 0.0,
        max_lateral_offset=float(np.max(np.abs(lateral))) if n else 0.0,
        lane_departures=departures,
        left_road=left_road,
        collisions=collisions,
        mean_squared_speed_error=float(np.mean(squared)) if n else 0.0,
        result=outcome.value,
        clean=outcome is RunOutcome.CLEAN,
        mse_after_launch=float(np.mean(squared[k:])) if k is not None else None,
        launch_end_t=float(t[k]) if k is not None else None,
        launch_share=(float(squared[:k].sum()) / total if total > 0 else 0.0) if k is not None else None,
    )


# ----------------------------------------------------------------------------- switches


def switch_indices(behavior: np.ndarray) -> np.ndarray:
    """Rows where the active behaviour differs from the row before."""
    b = np.asarray(behavior)
    return np.flatnonzero(b[1:] != b[:-1]) + 1


def lateral_acceleration(series: Mapping[str, np.ndarray]) -> np.ndarray:
    """speed x yaw rate per row (m/s^2, left positive); the yaw rate by central differences of the
    unwrapped yaw over t (one-sided at the ends; 0 with fewer than two rows)."""
    t = np.asarray(series["t"], dtype=float)
    v = np.asarray(series["speed"], dtype=float)
    if t.size < 2:
        return np.zeros_like(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.gradient(np.unwrap(np.asarray(series["yaw"], dtype=float)), t)
    return v * np.nan_to_num(rate, nan=0.0, posinf=0.0, neginf=0.0)


def grip_use(lateral_accel: np.ndarray, grip: float) -> float:
    """Peak |lateral acceleration| as a fraction of the tyres' limit grip x g (0 without rows)."""
    a = np.abs(np.asarray(lateral_accel, dtype=float))
    return float(a.max()) / (grip * G) if a.size else 0.0


@dataclass(frozen=True)
class SwitchMetrics:
    """One behaviour switch of a run, measured (see the module docstring for each quantity)."""

    t: float  # s, the switch's cycle
    s: float  # m along the route
    from_behavior: str
    to_behavior: str
    speed: float  # entry state at the switch: m/s
    heading_error: float  # rad
    lateral_offset: float  # m, left positive
    interface: dict | None  # the next behaviour's entry interface (None: not known; a None bound: unbounded)
    interface_ok: bool | None  # None: no interface and no switch log to judge by
    violations: tuple[str, ...]
    window_s: float  # the error window's length: to the next switch, at most SWITCH_WINDOW_S
    peak_sq_error: float | None  # (m/s)^2 over the window (None: the switch has no row in the series)
    integrated_sq_error: float | None  # (m/s)^2 s over the window
    in_control_s: float  # how long the next behaviour was in control
    peak_lateral_accel: float | None  # m/s^2, |.|, while it was in control
    grip_use: float | None  # peak_lateral_accel / (grip x g)
    peak_lateral_offset: float | None  # m, |.|, while it was in control
    log: dict = field(default_factory=dict)  # the selector's own record of it (reason, late_by, held_cycles, ...)

    @property
    def verdict(self) -> str:
        if self.interface_ok is None:
            return "unknown"
        return "ok" if self.interface_ok else "; ".join(self.violations)

    def to_dict(self) -> dict:
        """switches.json's entry: the measured figures, then the rest of the selector's record (its
        `t`, the time of the camera frame it was given, as `frame_t`)."""
        out = {"t": self.t, "s": self.s, "from": self.from_behavior, "to": self.to_behavior,
               "speed": self.speed, "heading_error": self.heading_error, "lateral_offset": self.lateral_offset,
               "interface": self.interface, "interface_ok": self.interface_ok,
               "violations": list(self.violations), "broken": list(_broken(self.violations)),
               "verdict": self.verdict, "window_s": self.window_s,
               "peak_sq_error": self.peak_sq_error, "integrated_sq_error": self.integrated_sq_error,
               "in_control_s": self.in_control_s, "peak_lateral_accel": self.peak_lateral_accel,
               "grip_use": self.grip_use, "peak_lateral_offset": self.peak_lateral_offset}
        if "t" in self.log:
            out["frame_t"] = self.log["t"]
        out.update({k: v for k, v in self.log.items() if k not in _MEASURED})
        return out


_MEASURED = {"t", "s", "from", "to", "speed", "heading_error", "lateral_offset", "interface_ok", "violations"}


def _behaviour(name: str) -> Behavior | None:
    return Behavior.__members__.get(str(name))


def _verdict(to: str, state: VehicleState, interfaces: Mapping[Behavior, EntryInterface] | None,
             log: Mapping | None) -> tuple[dict | None, bool | None, tuple[str, ...]]:
    """The next behaviour's interface, whether it held and what broke it (the interface's words):
    from `interfaces` when given, else the switch log's own verdict, else unknown."""
    behaviour = _behaviour(to)
    if interfaces is not None and behaviour in interfaces:
        iface = interfaces[behaviour]
        violations = iface.violations(state)
        return iface.to_dict(), not violations, violations
    if log is not None and "interface_ok" in log:
        return None, bool(log["interface_ok"]), tuple(str(v) for v in log.get("violations", ()))
    return None, None, ()


# The entry state's quantity each of EntryInterface.violations' words is about.
_VIOLATED = (("speed ", "speed"), ("|heading error|", "heading_error"), ("|lateral offset|", "lateral_offset"))


def _broken(violations: Sequence[str]) -> tuple[str, ...]:
    return tuple(key for prefix, key in _VIOLATED if any(v.startswith(prefix) for v in violations))


def switch_metrics(series: Mapping[str, np.ndarray], log: Sequence[Mapping] | None = None,
                   interfaces: Mapping[Behavior, EntryInterface] | None = None, grip: float = DEFAULT_GRIP,
                   window_s: float = SWITCH_WINDOW_S) -> list[SwitchMetrics]:
    """Every behaviour switch of `series`, measured. With the selector's switch `log` (switches.json
    as the pilot wrote it), one entry per log entry, paired in order with the series' behaviour
    changes of the same from/to (a logged switch without a row, as when a run ends on its cycle,
    keeps the log's entry state and has no error figures); without it, one per behaviour change."""
    t = np.asarray(series["t"], dtype=float)
    behavior = np.asarray(series["behavior"]).astype(str)
    rows = list(switch_indices(behavior))
    bounds = rows[1:] + [len(t)]
    squared = (np.asarray(series["target_speed"], dtype=float) - np.asarray(series["speed"], dtype=float)) ** 2
    lat_acc = lateral_acceleration(series)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if t.size >= 2 else 0.0)) if t.size else t

    def measured(i: int, end: int, entry: Mapping | None) -> SwitchMetrics:
        state = VehicleState(float(series["speed"][i]), float(series["heading_error"][i]),
                             float(series["lateral_offset"][i]))
        iface, ok, violations = _verdict(behavior[i], state, interfaces, entry)
        window = np.arange(i, end)
        window = window[t[window] < t[i] + window_s - 1e-9]
        control = slice(i, end)
        end_t = t[end] if end < len(t) else t[-1] + dt[-1]
        peak_acc = float(np.abs(lat_acc[control]).max())
        return SwitchMetrics(
            t=float(t[i]), s=float(series["s"][i]), from_behavior=behavior[i - 1], to_behavior=behavior[i],
            speed=state.speed, heading_error=state.heading_error, lateral_offset=state.lateral_offset,
            interface=iface, interface_ok=ok, violations=violations,
            window_s=float(min(end_t - t[i], window_s)), peak_sq_error=float(squared[window].max()),
            integrated_sq_error=float(np.sum(squared[window] * dt[window])), in_control_s=float(end_t - t[i]),
            peak_lateral_accel=peak_acc, grip_use=peak_acc / (grip * G),
            peak_lateral_offset=float(np.abs(np.asarray(series["lateral_offset"], dtype=float)[control]).max()),
            log=dict(entry or {}))

    if log is None:
        return [measured(i, end, None) for i, end in zip(rows, bounds)]
    out, k = [], 0
    for entry in log:
        match = next((j for j in range(k, len(rows))
                      if behavior[rows[j] - 1] == entry.get("from") and behavior[rows[j]] == entry.get("to")), None)
        if match is not None:
            out.append(measured(rows[match], bounds[match], entry))
            k = match + 1
            continue
        state = VehicleState(float(entry.get("speed", 0.0)), float(entry.get("heading_error", 0.0)),
                             float(entry.get("lateral_offset", 0.0)))
        iface, ok, violations = _verdict(str(entry.get("to")), state, interfaces, entry)
        out.append(SwitchMetrics(
            t=float(entry.get("t") or (t[-1] if t.size else 0.0)), s=float(entry.get("s", 0.0)),
            from_behavior=str(entry.get("from")), to_behavior=str(entry.get("to")), speed=state.speed,
            heading_error=state.heading_error, lateral_offset=state.lateral_offset, interface=iface,
            interface_ok=ok, violations=violations, window_s=0.0, peak_sq_error=None, integrated_sq_error=None,
            in_control_s=0.0, peak_lateral_accel=None, grip_use=None, peak_lateral_offset=None, log=dict(entry)))
    return out


def switch_summary(switches: Sequence[SwitchMetrics], series: Mapping[str, np.ndarray], grip: float) -> dict:
    """summary.json's figures of the switches: the largest peak squared error after one and the
    run's grip use (over every row), with the window and the grip they were measured with."""
    peaks = [m.peak_sq_error for m in switches if m.peak_sq_error is not None]
    return {"switch_window_s": SWITCH_WINDOW_S, "grip": grip,
            "peak_switch_sq_error": max(peaks) if peaks else None,
            "grip_use_max": grip_use(lateral_acceleration(series), grip)}
