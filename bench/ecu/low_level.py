"""Low-level control: a drive command (target speed, steering) to actuator targets, within limits.

This is the actuator ECU's control law (acceleration and braking limits on the speed target,
a rate limit on the steering target, clipping to the car's range). It is pure and has no
simulator in it; until the CAN loop exists the bench calls it in process, afterwards the
actuator-emulator process runs the same code.
"""

from __future__ import annotations

from dataclasses import dataclass

from selector.command import DriveCommand
from selector.config_checks import check_numbers

from bench.plant.signals import ActuatorInput


# The interval of each limit (selector/config_checks.py): a ConfigError (a ValueError) outside.
LIMIT_RANGES = {"max_speed": "(0, 10] m/s", "max_accel": "(0, 20] m/s^2", "max_decel": "(0, 20] m/s^2",
                "max_steer": "(0, 1.5] rad", "max_steer_rate": "(0, 100] rad/s"}


@dataclass(frozen=True)
class ActuatorLimits:
    """The ECU's limits. The defaults are the bench's ECU; a regime (bench/drive/regime.py) or the
    emulator's --max-accel / --max-decel / --max-steer-rate set others."""

    max_speed: float = 3.0  # m/s
    max_accel: float = 2.0  # m/s^2, rise of the wheel-speed target
    max_decel: float = 3.0  # m/s^2, fall of the wheel-speed target
    max_steer: float = 0.52  # rad
    max_steer_rate: float = 6.0  # rad/s, of the steering target

    def __post_init__(self) -> None:
        check_numbers(self, LIMIT_RANGES)


@dataclass(frozen=True)
class LowLevelState:
    wheel_speed: float = 0.0
    steering_angle: float = 0.0


def _toward(current: float, target: float, up: float, down: float) -> float:
    if target > current:
        return min(target, current + up)
    return max(target, current - down)


def low_level_step(cmd: DriveCommand, prev: LowLevelState, limits: ActuatorLimits,
                   dt: float) -> tuple[ActuatorInput, LowLevelState]:
    """One tick towards `cmd` from `prev`, never outside the limits: `prev` is clipped to the car's
    range first (the ECU starts its ramps from the measured speed and steering angle, which the DBC
    allows beyond the car's 3.0 m/s and 0.52 rad)."""
    speed = min(max(cmd.target_speed, 0.0), limits.max_speed)
    start = min(max(prev.wheel_speed, 0.0), limits.max_speed)
    wheel = _toward(start, speed, limits.max_accel * dt, limits.max_decel * dt)
    steer = min(max(cmd.steering_angle, -limits.max_steer), limits.max_steer)
    rate = limits.max_steer_rate * dt
    steer = _toward(min(max(prev.steering_angle, -limits.max_steer), limits.max_steer), steer, rate, rate)
    state = LowLevelState(wheel, steer)
    return ActuatorInput(wheel_speed=wheel, steering_angle=steer), state
