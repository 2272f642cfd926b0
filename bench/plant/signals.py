"""The plant's two signals: actuator inputs in, measured plant state out.

Plain frozen dataclasses with no simulator behind them, so the actuator emulator, the CAN codec
and the metrics can import them without importing PyBullet. Units: metres, seconds, radians;
world frame x east, y north, yaw counter-clockwise from east; body frame x forward, y left.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import astuple, dataclass, fields


@dataclass(frozen=True)
class ActuatorInput:
    """What an ECU drives the car with: the ESC's speed target and the steering servo's target."""

    wheel_speed: float  # target rear-wheel rim speed, m/s (angular target = v / wheel radius); clipped to the ESC's range
    steering_angle: float  # target steering angle, rad, bicycle-model angle (servo target), clipped to +-max_steer

    def __post_init__(self) -> None:
        for name in _ACTUATOR_FIELDS:
            v = getattr(self, name)
            if type(v) is float and math.isfinite(v):
                continue  # the common case, two per plant cycle: a plain finite float, stored as it is
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise ValueError(f"ActuatorInput.{name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))  # numpy scalars in, plain floats stored


_ACTUATOR_FIELDS = tuple(f.name for f in fields(ActuatorInput))


@dataclass(frozen=True)
class PlantState:
    """What the car's own sensors would measure (plus the pose, which a real car would estimate):
    the simulated car's full state, which the bench encodes into the DBC's VehicleState frame.
    (The selector's `selector.interface.VehicleState` is the paper's vehicle state, what the
    Behavior Selector knows of the car.)

    The reference point of (x, y), speed and lateral_speed is the **rear-axle centre**: with no
    tyre slip its lateral speed is zero, so `lateral_speed` measures sliding directly.
    """

    t: float  # s since reset
    x: float  # m, rear-axle centre, world
    y: float  # m
    yaw: float  # rad, heading of the body x axis, (-pi, pi]
    speed: float  # m/s, longitudinal body-frame speed of the rear-axle centre
    lateral_speed: float  # m/s, body-frame lateral (left +) speed of the rear-axle centre
    yaw_rate: float  # rad/s, counter-clockwise +
    steering_angle: float  # rad, measured from the two steering hinges (bicycle-equivalent angle)
    wheel_speed: float  # m/s, measured mean rear rim speed (omega * wheel radius)

    def as_tuple(self) -> tuple[float, ...]:
        return astuple(self)

    @staticmethod
    def field_names() -> tuple[str, ...]:
        return tuple(f.name for f in fields(PlantState))
