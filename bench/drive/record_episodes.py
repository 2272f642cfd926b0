"""The recorder's episodes: planned per behaviour window of a source (spawn point, start state,
noise pulses, all seeded), driven through the plant and the ECU logic in process with the
expert's clean command as the label, and every episode of one source (`record_source`, what a
worker process runs). Part of `bench/drive/record.py`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from bench.ecu.logic import EcuConfig
from bench.nodes.ecu_link import InProcessEcu
from bench.plant.camera import CameraConfig
from bench.plant.simulator import DomainRandomisation, Plant, PlantConfig
from can_dbc.codec import Codec
from nets.dataset import to_net_input
from selector.behaviors import Behavior, BehaviorWindow
from selector.command import DriveCommand
from selector.route import Route
from selector.route_tracker import RouteProgress, RouteTracker

from .expert import ExpertDriver, followable_speed
from .record_config import BEHAVIORS, CONTROL_HZ, PILOT_HZ, RecordConfig
from .record_sources import Source, _rng, build_source
from .plant_setup import bench_plant_config
from .regime import SpeedLabel

@dataclass(frozen=True)
class EpisodeSpec:
    behavior: str
    window: int  # index into the expert's windows of the route
    repeat: int
    seed: list[int]  # the episode generator's seed key
    spawn_s: float
    record_end_s: float
    start_speed: float
    start_offset: float
    start_heading: float  # rad
    steer_pulses: list[tuple[float, float, float]]  # (start s, duration s, amplitude rad)
    speed_pulses: list[tuple[float, float, float]]  # (start, duration, fraction)


def _pulses(rng: np.random.Generator, horizon: float, amplitude, duration, gap, signed: bool) -> list:
    out, t = [], float(rng.uniform(*gap))
    while t < horizon:
        d = float(rng.uniform(*duration))
        if signed:
            a = float(rng.uniform(*amplitude)) * (1.0 if rng.random() < 0.5 else -1.0)
        else:
            a = float(rng.uniform(-amplitude, amplitude))
        out.append((t, d, a))
        t += d + float(rng.uniform(*gap))
    return out


def pulse_value(pulses: Sequence[tuple[float, float, float]], t: float) -> float:
    """Sum of triangular pulses at time t (each rises from 0 to its amplitude and back over its duration)."""
    v = 0.0
    for t0, d, a in pulses:
        if t0 <= t <= t0 + d:
            v += a * (1.0 - abs(2.0 * (t - t0) / d - 1.0))
    return v


def plan_episodes(cfg: RecordConfig, source: Source, windows: list[BehaviorWindow],
                  behaviors: Iterable[str]) -> list[EpisodeSpec]:
    """The episodes of a source for the behaviours asked for, in window order."""
    wanted = set(behaviors)
    specs = []
    for wi, w in enumerate(windows):
        name = next((n for n, b in BEHAVIORS.items() if b == w.behavior), None)
        if name not in wanted:
            continue
        length = w.s_end - w.s_start
        if name == "follow_lane":
            if length < cfg.follow_lane_min_window:
                continue
            reps = max(1, int(math.ceil(length / cfg.follow_lane_spacing)))
        else:
            reps = cfg.repeats.get(name, 1)
        for rep in range(reps):
            key = [cfg.seed, source.index, 2 + wi, rep]
            rng = _rng(*key)
            if name == "follow_lane":
                end = w.s_end - cfg.follow_lane_margin
                lo = w.s_start + rep * (length / reps)
                hi = max(lo, min(end, w.s_start + (rep + 1) * (length / reps)) - 0.2)
                spawn = float(rng.uniform(lo, hi))
                record_end = min(end, spawn + cfg.follow_lane_episode)
            else:
                spawn = max(0.0, w.s_start - float(rng.uniform(*cfg.preroll)))
                record_end = w.s_end
            entry = cfg.entry(name)
            v0 = float(rng.uniform(*entry.speed))
            off = float(rng.uniform(-entry.offset_m, entry.offset_m))
            hdg = math.radians(float(rng.uniform(-entry.heading_deg, entry.heading_deg)))
            n = cfg.noise
            horizon = cfg.time_limit
            steer = (_pulses(rng, horizon, n.steer_amplitude, n.steer_duration, n.steer_gap, True)
                     if rng.random() < n.steer_probability else [])
            speed = (_pulses(rng, horizon, n.speed_amplitude, n.speed_duration, n.speed_gap, False)
                     if rng.random() < n.speed_probability else [])
            if not entry.noise:  # drawn all the same: the episode's other draws do not depend on it
                steer, speed = [], []
            specs.append(EpisodeSpec(name, wi, rep, key, spawn, record_end, v0, off, hdg, steer, speed))
    return specs


def expert_label(expert: ExpertDriver, behavior: Behavior, x: float, y: float, yaw: float, s: float,
                 speed: float, label: SpeedLabel = SpeedLabel.SETPOINT,
                 horizon_s: float = 0.2) -> tuple[float, float]:
    """(target_speed, steering): the expert's clean command for this state, as the label.

    Steering: pure pursuit on the lane centre. Target speed: the set-point, cruise on Follow Lane
    and the expert's planned profile in turn and crossing windows; a `followable` label clips it
    to what the car can follow from `speed` within `horizon_s` (`followable_speed`)."""
    steer = expert.steering(x, y, yaw, s, speed)
    target = expert.cfg.cruise_speed if behavior is Behavior.FOLLOW_LANE else expert.target_speed(s, speed)
    if label is SpeedLabel.FOLLOWABLE:
        target = followable_speed(target, speed, expert.cfg, horizon_s)
    return target, steer


def _spawn_pose(route: Route, s: float, offset: float, heading_error: float) -> tuple[float, float, float]:
    x = float(np.interp(s, route.s, route.x))
    y = float(np.interp(s, route.s, route.y))
    h = float(np.interp(s, route.s, np.unwrap(route.heading)))
    return x - offset * math.sin(h), y + offset * math.cos(h), h + heading_error


_FLOAT_KEYS = ("speed", "target_speed", "steering", "lateral_offset", "heading_error", "distance_to_next", "s", "t",
               "steering_executed", "target_speed_executed")


def run_episode(cfg: RecordConfig, source: Source, expert: ExpertDriver, plant: Plant, codec: Codec,
                spec: EpisodeSpec) -> tuple[dict[str, np.ndarray] | None, dict[str, Any]]:
    """Drive one episode; (arrays or None if no frame was recorded, episode meta)."""
    route = source.route
    window = expert.windows[spec.window]
    behavior = BEHAVIORS[spec.behavior]
    x0, y0, yaw0 = _spawn_pose(route, spec.spawn_s, spec.start_offset, spec.start_heading)
    state = plant.reset(x0, y0, yaw0, speed=spec.start_speed)
    ecu = InProcessEcu(codec, EcuConfig.from_dbc(codec, limits=cfg.ecu_limits()))
    tracker = RouteTracker(route)
    pilot_every = CONTROL_HZ // PILOT_HZ
    max_steer = expert.cfg.max_steer
    rows: dict[str, list] = {k: [] for k in ("images", "x", "y", "yaw", *_FLOAT_KEYS)}
    executed = (0.0, 0.0)
    end = "time limit"
    entry_speed = None
    max_lat = 0.0
    for cycle in range(int(cfg.time_limit * CONTROL_HZ)):
        pilot = cycle % pilot_every == 0
        frame_due = plant.camera_due()
        cmd = None
        if pilot or frame_due:
            progress: RouteProgress = tracker.update(state.x, state.y, state.yaw)
            if cycle == 0 and abs(progress.s - spec.spawn_s) > 0.3:
                end = "tracker did not find the spawn point"
                break
            if progress.s >= spec.record_end_s:
                end = "window end"
                break
            if abs(progress.lateral_offset) > cfg.max_lateral_offset:
                end = "lane departure"
                break
            label = expert_label(expert, behavior, state.x, state.y, state.yaw, progress.s, state.speed,
                                 cfg.regime.speed_label, cfg.regime.label_horizon_s)
            if pilot:
                before = progress.s < window.s_start
                target = spec.start_speed if before else label[0]
                target = max(0.0, target * (1.0 + pulse_value(spec.speed_pulses, state.t)))
                steer = min(max(label[1] + pulse_value(spec.steer_pulses, state.t), -max_steer), max_steer)
                executed = (target, steer)
                cmd = DriveCommand(target, steer, behavior)
            if frame_due and window.s_start <= progress.s < window.s_end:
                if entry_speed is None:
                    entry_speed = state.speed
                max_lat = max(max_lat, abs(progress.lateral_offset))
                rows["images"].append(to_net_input(plant.camera_image()))
                for k, v in (("x", state.x), ("y", state.y), ("yaw", state.yaw), ("speed", state.speed),
                             ("target_speed", label[0]), ("steering", label[1]),
                             ("lateral_offset", progress.lateral_offset), ("heading_error", progress.heading_error),
                             ("distance_to_next", progress.distance_to_next), ("s", progress.s), ("t", state.t),
                             ("steering_executed", executed[1]), ("target_speed_executed", executed[0])):
                    rows[k].append(v)
        if cycle > CONTROL_HZ and abs(state.speed) < 0.02:
            end = "stalled"
            break
        reply = ecu.actuate(cycle, state, cmd)
        state = plant.step(reply.actuator)
    n = len(rows["images"])
    er = plant.episode_randomisation
    meta = {
        "layout": source.layout_id, "route": source.route_id, "source": source.index,
        "seed": spec.seed, "window": {"index": spec.window, "behavior": window.behavior.name,
                                      "s_start": window.s_start, "s_end": window.s_end,
                                      "instruction": window.instruction.to_dict() if window.instruction else None},
        "repeat": spec.repeat, "spawn_s": spec.spawn_s, "record_end_s": spec.record_end_s,
        "start_speed": spec.start_speed, "start_offset": spec.start_offset,
        "start_heading_deg": math.degrees(spec.start_heading),
        "noise": {"steer_pulses": [list(p) for p in spec.steer_pulses if p[0] < state.t],  # those that began
                  "speed_pulses": [list(p) for p in spec.speed_pulses if p[0] < state.t]},
        "randomisation": ({"light": asdict(er.lighting), "camera_dz": er.camera_dz, "camera_dpitch": er.camera_dpitch,
                           "tint": list(er.tint)} if cfg.randomise else None),
        "entry_speed": entry_speed, "max_abs_lateral_offset": max_lat, "end": end,
    }
    if n == 0:
        return None, meta
    arrays = {"images": np.stack(rows["images"]).astype(np.uint8)}
    for k in _FLOAT_KEYS:
        arrays[k] = np.asarray(rows[k], np.float32)
    for k in ("x", "y", "yaw"):
        arrays[k] = np.asarray(rows[k], np.float64)
    return arrays, meta


@dataclass(frozen=True)
class SourceTask:
    index: int
    behaviors: tuple[str, ...]  # the behaviours this source records


@dataclass
class SourceResult:
    index: int
    episodes: list[tuple[str, dict[str, np.ndarray], dict[str, Any]]]  # (behaviour, arrays, meta)
    skipped: int  # episodes without a frame
    wall: float


def plant_config(cfg: RecordConfig, seed: int = 0) -> PlantConfig:
    return bench_plant_config(seed=seed, camera=CameraConfig(backend=cfg.backend),
                              randomisation=DomainRandomisation(enabled=cfg.randomise), grip=cfg.regime.grip)


def record_source(cfg: RecordConfig, task: SourceTask) -> SourceResult:
    """Every episode of one source for the behaviours of `task` (a pure function of its arguments)."""
    t0 = time.perf_counter()
    source = build_source(cfg, task.index)
    if source is None:
        return SourceResult(task.index, [], 0, time.perf_counter() - t0)
    expert = ExpertDriver(source.route, cfg.expert)
    specs = plan_episodes(cfg, source, expert.windows, task.behaviors)
    episodes, skipped = [], 0
    if specs:
        codec = Codec()
        with Plant(source.layout, plant_config(cfg, source.plant_seed)) as plant:
            for spec in specs:
                arrays, meta = run_episode(cfg, source, expert, plant, codec, spec)
                if arrays is None:
                    skipped += 1
                    continue
                meta["route_spec"] = source.route_meta()
                episodes.append((spec.behavior, arrays, meta))
    return SourceResult(task.index, episodes, skipped, time.perf_counter() - t0)
