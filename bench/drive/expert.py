"""The expert driver: a privileged pilot that knows the map, the teacher for data recording.

It drives the planned route's lane centre line with pure pursuit and a speed profile per
behaviour window (selector/behaviors.py): cruise on Follow Lane, turn speed in turns, a moderate
speed through crossings, and a stop at the destination. The profile is planned once over the
whole route with acceleration and braking limits, so the car arrives at every window already at
that window's speed (the expert does what the paper's Transition behaviour approximates).

Pure pursuit from the rear axle: steer = atan(2 L sin(alpha) / Ld) towards the route point Ld
ahead, with Ld growing with speed; on a constant-curvature lane this is exact once on the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from selector.behaviors import Behavior, BehaviorWindow, behavior_windows, window_at
from selector.config_checks import ConfigError, check_numbers
from selector.command import DriveCommand
from selector.route import Route
from selector.route_tracker import RouteProgress

from .pilot import PilotBase
from .regime import Regime

EXPERT_RANGES = {
    "cruise_speed": "(0, 10] m/s", "turn_speed": "(0, 10] m/s", "cross_speed": "(0, 10] m/s",
    "accel": "(0, 20] m/s^2", "decel": "(0, 20] m/s^2", "turn_distance": "(0, 10] m", "stop_distance": "[0, 10] m",
    "lookahead_min": "(0, 5] m", "lookahead_gain": "[0, 5] s", "lookahead_max": "(0, 5] m",
    "wheelbase": "(0, 1] m", "max_steer": "(0, 1.5] rad", "profile_step": "(0, 0.5] m",
}


@dataclass(frozen=True)
class ExpertConfig:
    cruise_speed: float = 2.0  # m/s, Follow Lane (at least twice the turn speed, as in the paper)
    turn_speed: float = 1.0  # m/s, the paper's Transition speed
    cross_speed: float = 1.5  # m/s, straight through junctions
    accel: float = 1.0  # m/s^2, planned acceleration
    decel: float = 1.5  # m/s^2, planned braking
    turn_distance: float = 0.6  # m before a turn or crossing where its window starts
    stop_distance: float = 0.5  # m before the goal where the Stop window starts
    lookahead_min: float = 0.18  # m
    lookahead_gain: float = 0.15  # s: lookahead grows by this much per m/s
    lookahead_max: float = 0.5  # m
    wheelbase: float = 0.165  # m
    max_steer: float = 0.52  # rad
    profile_step: float = 0.01  # m

    def __post_init__(self) -> None:
        check_numbers(self, EXPERT_RANGES)
        if not self.turn_speed <= self.cross_speed <= self.cruise_speed:
            raise ConfigError("speeds must satisfy 0 < turn <= cross <= cruise")
        if self.lookahead_min > self.lookahead_max:
            raise ConfigError("lookahead_min must be <= lookahead_max")


def expert_config(regime: Regime, turn_distance: float | None = None) -> ExpertConfig:
    """The expert of `regime`: its speeds and Turn Distance (or `turn_distance`), and the default
    planned acceleration and braking, never beyond what the regime's ECU gives (Regime.planned_*)."""
    return ExpertConfig(cruise_speed=regime.cruise_speed, turn_speed=regime.turn_speed, cross_speed=regime.cross_speed,
                        accel=regime.planned_accel(ExpertConfig.accel), decel=regime.planned_decel(ExpertConfig.decel),
                        turn_distance=turn_distance or regime.turn_distance)


def followable_speed(target: float, speed: float, cfg: ExpertConfig, horizon_s: float) -> float:
    """`target` clipped to what the car can follow from its measured `speed` within `horizon_s`
    at the expert's planned acceleration and braking: the followable speed label."""
    return min(max(target, speed - cfg.decel * horizon_s), speed + cfg.accel * horizon_s)


def window_speed(window: BehaviorWindow, cfg: ExpertConfig) -> float:
    return {
        Behavior.FOLLOW_LANE: cfg.cruise_speed,
        Behavior.TURN_LEFT: cfg.turn_speed,
        Behavior.TURN_RIGHT: cfg.turn_speed,
        Behavior.CROSS_CROSSING: cfg.cross_speed,
        Behavior.TRANSITION: cfg.turn_speed,
        Behavior.STOP: 0.0,
    }[window.behavior]


def speed_profile(windows: list[BehaviorWindow], length: float, cfg: ExpertConfig,
                  start_speed: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(s, v): the fastest speed along the route within each window's limit, the acceleration
    and braking limits, starting at `start_speed` and reaching 0 at the end."""
    s = np.arange(0.0, length + cfg.profile_step, cfg.profile_step)
    s[-1] = length
    cap = np.full_like(s, cfg.cruise_speed)
    for w in windows:
        cap[(s >= w.s_start) & (s < w.s_end)] = window_speed(w, cfg)
    # The Stop window's 0 applies at the goal; before it the car brakes smoothly into the goal.
    stop = [w for w in windows if w.behavior is Behavior.STOP]
    if stop:
        cap[(s >= stop[0].s_start) & (s < length)] = cfg.turn_speed
    cap[-1] = 0.0
    v = cap.copy()
    ds = np.diff(s)
    v[0] = min(v[0], start_speed)
    for i in range(1, len(s)):  # forward: acceleration limit
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * cfg.accel * ds[i - 1]))
    for i in range(len(s) - 2, -1, -1):  # backward: braking limit
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * cfg.decel * ds[i]))
    return s, v


class ExpertDriver(PilotBase):
    """Drives one route; call `command` every control cycle with the tracker's progress. A `Pilot`
    (bench/drive/pilot.py) without camera, extra columns or results of its own."""

    def __init__(self, route: Route, config: ExpertConfig = ExpertConfig(), start_speed: float = 0.0):
        self.cfg = config
        self.replace_route(route, start_speed)

    @property
    def stop_decel(self) -> float:
        """The braking it plans to stop with (route requests: GOAL_TOO_CLOSE)."""
        return self.cfg.decel

    def replace_route(self, route: Route, speed: float) -> None:
        """Drive `route` from now on, the car at `speed` (a new destination mid-run)."""
        self.route = route
        self.windows = behavior_windows(route.instructions, route.length, self.cfg.turn_distance,
                                        self.cfg.stop_distance)
        self.profile_s, self.profile_v = speed_profile(self.windows, route.length, self.cfg, speed)

    def status_text(self) -> str:
        return "expert driver"

    def target_speed(self, s: float, speed: float) -> float:
        """The profile a little ahead of the car: it compensates the speed loop's lag, and
        gets a car at rest at s = 0 (where the profile is 0) moving."""
        preview = max(0.05, 0.25 * speed)
        return float(np.interp(s + preview, self.profile_s, self.profile_v))

    def steering(self, x: float, y: float, yaw: float, s: float, speed: float) -> float:
        cfg = self.cfg
        ld = min(cfg.lookahead_max, max(cfg.lookahead_min, cfg.lookahead_min + cfg.lookahead_gain * speed))
        r = self.route
        s_look = min(s + ld, r.length)
        tx = float(np.interp(s_look, r.s, r.x))
        ty = float(np.interp(s_look, r.s, r.y))
        if s + ld > r.length:  # past the goal: extend straight along the final heading
            extra = s + ld - r.length
            tx += extra * math.cos(float(r.heading[-1]))
            ty += extra * math.sin(float(r.heading[-1]))
        dx, dy = tx - x, ty - y
        dist = max(math.hypot(dx, dy), 1e-6)
        alpha = math.atan2(dy, dx) - yaw
        delta = math.atan2(2.0 * cfg.wheelbase * math.sin(alpha), dist)
        return max(-cfg.max_steer, min(cfg.max_steer, delta))

    def command(self, x: float, y: float, yaw: float, speed: float, progress: RouteProgress) -> DriveCommand:
        behavior = window_at(self.windows, progress.s).behavior
        target = 0.0 if progress.s >= self.route.length - 0.02 else self.target_speed(progress.s, speed)
        return DriveCommand(target, self.steering(x, y, yaw, progress.s, speed), behavior)
