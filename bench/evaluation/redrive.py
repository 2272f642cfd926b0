"""The re-drive (`python -m bench replay redrive RUN_DIR`): a run's logged ActuatorCommands on a rebuilt plant.

The run's `config.json` (layout, effective plant settings) and `route.json` (start pose) rebuild
the plant as the run had it; it is reset at the start pose and stepped once per logged
ActuatorCommand (in the order of CycleEcho) with its WheelSpeedTarget and SteeringServoTarget.
Each re-simulated state is encoded exactly as the bench encodes VehicleState
(`BenchNodes.vehicle_state`, counter included) and compared byte for byte with the logged
VehicleState of that cycle; the re-simulated trajectory is also compared with every row of
`series.csv` (written at full float precision), the last row being the final pose (on the time
limit the last pilot cycle's: the drive ends after that cycle's commands). In lockstep
everything is identical.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import math
import os
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import can

from can_dbc import messages as dbc
from can_dbc.codec import Codec, FrameRejected

from bench.bus.can_log import ReplayError, frame_text, load_log, same_frame
from bench.drive.loop import PILOT_HZ
from bench.drive.metrics import EventKind
from bench.drive.run_folder import CONFIG, SERIES, RunFolder, RunFolderError
from bench.ecu.regression import rounded, signal_differences
from bench.nodes.ecu_link import BenchNodes

SHOW = 10  # differences listed in the human-readable report

@dataclass
class StateDifference:
    """A logged VehicleState against the re-simulated one of the same cycle."""

    cycle: int
    log_index: int
    line: int | None
    logged: str
    redriven: str
    signals: dict[str, list[Any]]  # decoded signals that differ: name -> [logged, redriven]


@dataclass
class RedriveReport:
    run_dir: str
    layout: str
    start_pose: dict[str, float]  # x, y (m), yaw (rad) the plant was reset at
    start_pose_source: str
    plant: dict[str, Any]  # the main plant settings used (all of config.json's are)
    actuator_commands: int  # applied, one plant step each
    cycles: int  # plant cycles re-simulated (states 0..cycles)
    vehicle_states_compared: int
    vehicle_states_identical: int
    max_difference: dict[str, float]  # |logged - redriven| of the decoded VehicleState signals
    differences: list[StateDifference] = field(default_factory=list)
    series_rows_compared: int = 0
    series_rows_identical: int = 0
    series_max_difference: dict[str, float] = field(default_factory=dict)  # x, y, yaw, speed, steering
    final: dict[str, Any] = field(default_factory=dict)  # the last series row against the re-simulated state
    problems: list[str] = field(default_factory=list)  # what keeps it from being identical: gaps, conflicting
    # duplicates, series rows beyond the log
    skipped: list[str] = field(default_factory=list)  # VehicleState/ActuatorCommand frames the codec rejects
    # (e.g. corrupted by fault insertion): neither applied nor compared, as the bench and the ECU ignore them
    duplicates: int = 0  # byte-identical repeats of a cycle's frame (e.g. a duplicated frame): the first counts

    @property
    def identical(self) -> bool:
        return (not self.differences and not self.problems and self.vehicle_states_compared > 0
                and self.series_rows_identical == self.series_rows_compared
                and bool(self.final) and self.final.get("identical", False))

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["identical"] = self.identical
        return data

    def format(self, show: int = SHOW) -> str:
        p = self.plant
        pose = self.start_pose
        md = ", ".join(f"{k} {v:.6g}" for k, v in self.max_difference.items())
        smd = ", ".join(f"{k} {v:.3g}" for k, v in self.series_max_difference.items())
        lines = [f"redrive  {self.run_dir}: layout {self.layout}, plant {p['physics_hz']} Hz physics / "
                 f"{p['control_hz']} Hz control, seed {p['seed']}",
                 f"start    x {pose['x']:.4f} m, y {pose['y']:.4f} m, yaw {math.degrees(pose['yaw']):.2f}° "
                 f"({self.start_pose_source})",
                 f"applied  {self.actuator_commands} ActuatorCommands (cycles 0..{self.cycles - 1}), one plant step each",
                 f"compared {self.vehicle_states_compared} logged VehicleStates with the re-simulated ones: "
                 f"{self.vehicle_states_identical} identical; max |difference| {md}",
                 f"series   {self.series_rows_compared} rows of series.csv: {self.series_rows_identical} identical"
                 + (f"; max |difference| {smd}" if smd else "")]
        f = self.final
        if f:
            lines.append(f"final    cycle {f['cycle']} (t {f['t']:.2f} s): logged x {f['logged']['x']:.6f} "
                         f"y {f['logged']['y']:.6f} yaw {f['logged']['yaw']:.6f}; redriven x {f['redriven']['x']:.6f} "
                         f"y {f['redriven']['y']:.6f} yaw {f['redriven']['yaw']:.6f}; |difference| x "
                         f"{f['difference']['x']:.3g} m, y {f['difference']['y']:.3g} m, yaw {f['difference']['yaw']:.3g} rad")
        if self.skipped or self.duplicates:
            lines.append(f"ignored  {len(self.skipped)} rejected frames, {self.duplicates} repeated frames"
                         + (f" (first: {self.skipped[0]})" if self.skipped else ""))
        for problem in self.problems[:show]:
            lines.append(f"problem  {problem}")
        if self.identical:
            lines.append("result   IDENTICAL: the logged actuator commands reproduce the logged vehicle states "
                         "and the trajectory exactly")
            return "\n".join(lines)
        lines.append(f"result   DIFFERENT: {len(self.differences)} VehicleStates differ"
                     + (f", first at cycle {self.differences[0].cycle}" if self.differences else "")
                     + f"; {self.series_rows_compared - self.series_rows_identical} series rows differ"
                     + (f"; {len(self.problems)} problems" if self.problems else ""))
        for d in self.differences[:show]:
            at = f"line {d.line}" if d.line is not None else f"#{d.log_index}"
            sig = ", ".join(f"{k} {a} -> {b}" for k, a, b in ((k, *v) for k, v in d.signals.items()))
            lines.append(f"  cycle {d.cycle:>5} {at:>10}  log {d.logged}  redriven {d.redriven}  {sig}")
        if len(self.differences) > show:
            lines.append(f"  ... {len(self.differences) - show} more (--json lists all)")
        return "\n".join(lines)


def _unwrap(values8: Sequence[int]) -> list[int]:
    """8-bit cycle numbers in log order -> absolute cycles (steps of -128..127 from the previous)."""
    out: list[int] = []
    for v in values8:
        if not out:
            out.append(v)
        else:
            prev = out[-1]
            half = dbc.CYCLE_MODULUS // 2
            out.append(prev + ((v - prev + half) % dbc.CYCLE_MODULUS) - half)
    return out


def _from_dict(cls: type, data: Any, where: str) -> Any:
    """A (frozen, nested) dataclass from its `dataclasses.asdict` JSON; lists back to tuples."""
    if not isinstance(data, dict):
        raise ReplayError(f"{where}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = set(data) - names
    if unknown:
        raise ReplayError(f"{where}: unknown setting(s) {', '.join(sorted(unknown))} for {cls.__name__}")
    values = {}
    for name, value in data.items():
        hint = hints.get(name)
        if dataclasses.is_dataclass(hint):
            values[name] = _from_dict(hint, value, f"{where}.{name}")
        elif isinstance(value, list):
            values[name] = tuple(value)
        else:
            values[name] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"{where}: {exc}") from exc


def _read_trajectory(folder: RunFolder) -> list[dict[str, float]]:
    """series.csv's pose, speed and steering per row (floats at the precision the run wrote)."""
    series = folder.read_series(min_rows=0)  # no rows: a problem the report names
    keys = ("t", "x", "y", "yaw", "speed", "steering")
    for k in keys:
        if k not in series or series[k].dtype.kind != "f":
            raise ReplayError(f"{folder / SERIES}: no numeric column {k!r} (not a series.csv of `python -m bench run`)")
    return [dict(zip(keys, map(float, values))) for values in zip(*(series[k] for k in keys))]


@contextlib.contextmanager
def _c_stdout_to_stderr() -> Iterator[None]:
    """PyBullet prints its build time with C stdio on import; keep it off our stdout (--json)."""
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        libc = None
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        if libc is not None:
            libc.fflush(None)
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _series_end(folder: RunFolder, cycles: int, pilot_every: int) -> int:
    """The cycle of series.csv's last row for a log whose ActuatorCommands end at `cycles`: that
    cycle (the drive stopped at a pilot cycle: goal, road edge, ...), or on the time limit
    (events.json) the last pilot cycle before it, whose row was written before its last commands."""
    try:
        events = folder.read_events()
    except RunFolderError:
        events = []
    timed_out = any(isinstance(e, dict) and e.get("kind") == EventKind.TIMEOUT.value for e in events)
    return (cycles - 1) // pilot_every * pilot_every if timed_out else cycles


VS_SIGNALS = tuple(dbc.VehicleState.signal(f) for f in ("speed", "yaw_rate", "measured_steering_angle"))


def redrive(run_dir: str | Path, codec: Codec | None = None, log_name: str = "can.log") -> RedriveReport:
    """(c): re-drive a run's logged ActuatorCommands on a plant rebuilt from its config.

    Raises `ReplayError` when the run folder lacks what is needed or its log is malformed."""
    codec = codec or Codec()
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReplayError(f"{run_dir}: no such run folder")
    folder = RunFolder(run_dir)
    try:
        config, route_info = folder.read_config(), folder.read_route()
    except RunFolderError as exc:
        raise ReplayError(str(exc)) from None
    try:
        layout_ref = config["run"]["layout"]
        route_name = config["run"]["route"]
        plant_data = dict(config["plant"])
        start = route_info["start"]
        start_json = (float(start["x"]), float(start["y"]), math.radians(float(start["yaw_deg"])))
    except (KeyError, TypeError, ValueError) as exc:
        raise ReplayError(f"{run_dir}: config.json or route.json lacks {exc} (written by `python -m bench run`)") from exc
    log_path, messages, lines = load_log(run_dir / log_name)

    # The log: VehicleStates by cycle, the first ActuatorCommand per echoed cycle.
    problems: list[str] = []
    skipped: list[str] = []
    duplicates = 0
    vs_frames: list[tuple[int, int, can.Message]] = []  # (cycle8, log index, frame)
    ac_frames: list[tuple[int, int, float, float]] = []  # (cycle8, log index, wheel, steer)
    vs_id, ac_id = codec.frame_id(dbc.VehicleState.NAME), codec.frame_id(dbc.ActuatorCommand.NAME)
    for i, msg in enumerate(messages):
        if msg.is_error_frame or msg.is_extended_id or msg.arbitration_id not in (vs_id, ac_id):
            continue
        try:
            d = codec.decode(msg)
        except FrameRejected as exc:
            at = f"{log_path}:{lines[i]}" if lines[i] is not None else f"{log_path} frame #{i}"
            skipped.append(f"{at}: {exc}")
            continue
        frame = dbc.from_decoded(d)
        if isinstance(frame, dbc.VehicleState):
            vs_frames.append((frame.cycle, i, msg))
        else:
            ac_frames.append((frame.cycle_echo, i, frame.wheel_speed_target, frame.steering_servo_target))
    if not ac_frames:
        raise ReplayError(f"{log_path}: no valid ActuatorCommand in the log: nothing to re-drive")
    vs_by_cycle: dict[int, tuple[int, can.Message]] = {}
    for cycle, (_, i, msg) in zip(_unwrap([c for c, _, _ in vs_frames]), vs_frames):
        if cycle in vs_by_cycle:
            first_i, first = vs_by_cycle[cycle]
            if same_frame(first, msg):
                duplicates += 1
            else:
                problems.append(f"two different VehicleStates of cycle {cycle} (lines {lines[first_i]}, {lines[i]}): "
                                f"the first compared")
            continue
        vs_by_cycle[cycle] = (i, msg)
    acs: dict[int, tuple[float, float]] = {}
    ac_line: dict[int, int | None] = {}
    for cycle, (_, i, wheel, steer) in zip(_unwrap([c for c, *_ in ac_frames]), ac_frames):
        if cycle in acs:
            if acs[cycle] == (wheel, steer):
                duplicates += 1
            else:
                problems.append(f"two different ActuatorCommands echoing cycle {cycle} (lines {ac_line[cycle]}, "
                                f"{lines[i]}): the first applied (the bench takes the first echo of its cycle)")
            continue
        acs[cycle] = (wheel, steer)
        ac_line[cycle] = lines[i]
    first_cycle = min(acs)
    if first_cycle != 0 or (vs_frames and min(vs_by_cycle) != 0):
        raise ReplayError(f"{log_path}: the log does not start at plant cycle 0 (first ActuatorCommand echoes "
                          f"{first_cycle}): a re-drive starts from the run's start pose")

    try:
        rows = _read_trajectory(folder)
    except RunFolderError as exc:
        raise ReplayError(str(exc)) from None

    with _c_stdout_to_stderr():
        from track_tiles.layout import LayoutError, load_layout, route_pose_world
        from track_tiles.spec import DEFAULT_SPEC

        from bench.plant.simulator import Plant, PlantConfig
        from bench.plant.signals import ActuatorInput

        plant_data["gui"] = False  # a re-drive never opens a window (it does not change the physics)
        plant_cfg = _from_dict(PlantConfig, plant_data, f"{folder / CONFIG}: plant")
        try:
            layout = load_layout(layout_ref)
        except LayoutError as exc:
            raise ReplayError(f"{folder / CONFIG}: layout {layout_ref!r}: {exc}") from exc
        if route_info.get("layout") not in (None, layout.name):
            raise ReplayError(f"{run_dir}: route.json is of layout {route_info.get('layout')!r}, config.json's is "
                              f"{layout.name!r}")
        # route.json keeps the yaw in degrees; the layout gives the run's exact floats when it agrees.
        start_pose, source = start_json, "route.json"
        if route_name in layout.routes:
            exact = route_pose_world(layout, layout.routes[route_name].start, DEFAULT_SPEC.lane_centre_offset)
            if all(abs(a - b) <= 1e-9 for a, b in zip(exact, start_json)):
                start_pose, source = tuple(float(v) for v in exact), "route.json, exact floats from the layout"
            else:
                problems.append(f"route.json's start {start_json} is not the layout route's {exact}: used route.json's")

        nodes = BenchNodes(codec)
        cycles = max(acs) + 1
        states = {}
        report_diffs: list[StateDifference] = []
        max_diff = {s: 0.0 for s in VS_SIGNALS}
        compared = same = applied = 0
        with Plant(layout, plant_cfg) as plant:
            state = plant.reset(*start_pose)
            for cycle in range(cycles + 1):
                states[cycle] = state
                frame = nodes.vehicle_state(cycle, state)  # every cycle, so the E2E counter runs as the bench's
                if cycle in vs_by_cycle:
                    i, logged = vs_by_cycle[cycle]
                    compared += 1
                    ld, rd = codec.decode(logged).signals, codec.decode(frame).signals
                    for s in VS_SIGNALS:
                        max_diff[s] = max(max_diff[s], abs(float(ld[s]) - float(rd[s])))
                    if same_frame(logged, frame):
                        same += 1
                    else:
                        report_diffs.append(StateDifference(
                            cycle, i, lines[i], frame_text(logged), frame_text(frame),
                            signal_differences({k: rounded(v) for k, v in ld.items()},
                                                {k: rounded(v) for k, v in rd.items()})))
                if cycle == cycles:
                    break
                if cycle not in acs:
                    problems.append(f"no ActuatorCommand for cycle {cycle} in the log: re-drive stopped there")
                    cycles = cycle
                    break
                state = plant.step(ActuatorInput(*acs[cycle]))
                applied += 1

    # series.csv: one row per pilot cycle at full precision, the last one the run's final state.
    hz = plant_cfg.control_hz
    series_max = {k: 0.0 for k in ("x", "y", "yaw", "speed", "steering")}
    rows_compared = rows_same = 0
    for row in rows:
        cycle = round(row["t"] * hz)
        st = states.get(cycle)
        if st is None:
            problems.append(f"series.csv row at t {row['t']:g} s (cycle {cycle}) is beyond the re-driven cycles")
            continue
        rows_compared += 1
        diffs = {"x": row["x"] - st.x, "y": row["y"] - st.y, "yaw": row["yaw"] - st.yaw,
                 "speed": row["speed"] - st.speed, "steering": row["steering"] - st.steering_angle}
        for k, v in diffs.items():
            series_max[k] = max(series_max[k], abs(v))
        rows_same += all(v == 0 for v in diffs.values())
    final: dict[str, Any] = {}
    if rows:
        last = rows[-1]
        cycle = round(last["t"] * hz)
        st = states.get(cycle)
        if st is not None:
            diff = {"x": abs(last["x"] - st.x), "y": abs(last["y"] - st.y), "yaw": abs(last["yaw"] - st.yaw)}
            final = {"cycle": cycle, "t": last["t"], "logged": {k: last[k] for k in ("x", "y", "yaw")},
                     "redriven": {"x": st.x, "y": st.y, "yaw": st.yaw}, "difference": diff,
                     "identical": all(v == 0 for v in diff.values())}
            if cycle != _series_end(folder, cycles, hz // PILOT_HZ):
                problems.append(f"series.csv ends at cycle {cycle}, the log's ActuatorCommands at cycle {cycles}")
    else:
        problems.append("series.csv has no rows")

    return RedriveReport(
        run_dir=str(run_dir), layout=layout.name,
        start_pose={"x": start_pose[0], "y": start_pose[1], "yaw": start_pose[2]}, start_pose_source=source,
        plant={"physics_hz": plant_cfg.physics_hz, "control_hz": plant_cfg.control_hz, "seed": plant_cfg.seed,
               "randomisation": plant_cfg.randomisation.enabled},
        actuator_commands=applied, cycles=cycles, vehicle_states_compared=compared, vehicle_states_identical=same,
        max_difference=max_diff, differences=report_diffs, series_rows_compared=rows_compared,
        series_rows_identical=rows_same, series_max_difference=series_max, final=final, problems=problems,
        skipped=skipped, duplicates=duplicates)


