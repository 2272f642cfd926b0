"""The Behavior Selector's configuration: one frozen, validated value per run.

The numbers and where they come from (section 3 of the paper):

- ``turn_distance``: "The key variable here is the Turn Distance, which should match the distance
  used during training. For instance, if training began 5 meters before a turn, the Turn
  Distance should also be set to 5 meters." It comes from the networks' manifest; a run may use
  another value (the Turn Distance mismatch ablation), and the bench's regime check
  (bench/drive/regime.py) warns about it with every other way the run differs from the training.
- ``transition_speed`` 1.0 m/s: "Transition behavior reduces the vehicle's speed to 1 meter per
  second (about 3.6 km/h) to meet the requirements for turn behaviors".
- ``transition_factor`` 3/8: "Transition Distance = 3 x speed of the vehicle / 8"; at 12 m/s
  4.5 m. The unit is seconds (distance per speed). At our 1:16 scale cruise is 2.0 m/s, so the
  paper's formula gives 0.75 m; the factor is exposed for experiments.
- ``coefficient``: the interpolation coefficient from the Turn Distance (the paper's choice) or
  from an Interpolation Distance ``interpolation_distance``.
- ``blend_steering`` False: "while speed interpolation marginally improved performance, steering
  interpolation introduced instability into the system".
- The remaining fields are ours: ``stop_distance`` (where the Stop window begins, as in
  ``selector.behaviors``), ``stop_decel`` (how Stop brakes into the destination), the interface
  strategy's ``interfaces``, ``comfort_decel``, ``interface_speed_margin``,
  ``interface_preview_time``, ``max_hold_distance`` and ``max_hold_cycles``.

Bad values raise :class:`ConfigError` (a ``ValueError``) naming the field; every number must be
finite and inside its interval of ``SELECTOR_RANGES`` (``config_checks.py``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, Iterable, Mapping

from .behaviors import Behavior
from .config_checks import ConfigError, check_numbers, interval
from .interface import EntryInterface, default_interfaces

__all__ = [
    "CoefficientMode",
    "SelectorConfig",
    "Strategy",
    "transition_distance",
]


class Strategy(enum.StrEnum):
    """The Behavior Selector's strategies, in the paper's order (and ours last): the one list of
    them (the run's `--strategy all`, the campaign's arms and the report's order come from it)."""

    BASIC = "basic"                  # 1: the window's behaviour, nothing else
    TRANSITION = "transition"        # 2: a Transition behaviour before turns
    INTERPOLATION = "interpolation"  # 3: current and next networks blended
    HYBRID = "hybrid"                # 4: 2 and 3 together
    INTERFACE = "interface"          # 5 (ours): hand over only inside the next entry interface


class CoefficientMode(enum.StrEnum):
    TURN_DISTANCE = "turn_distance"                    # the paper's choice
    INTERPOLATION_DISTANCE = "interpolation_distance"  # 1 - d / D inside D


TRANSITION_TARGETS = frozenset({Behavior.TURN_LEFT, Behavior.TURN_RIGHT,
                                Behavior.CROSS_CROSSING, Behavior.STOP})


def transition_distance(speed: float, factor: float = 3.0 / 8.0) -> float:
    """The paper's adaptive Transition Distance, factor x speed (3 v / 8; 4.5 m at 12 m/s)."""
    return factor * max(speed, 0.0)


def _enum(cls: type[enum.Enum], value: Any, name: str) -> Any:
    if isinstance(value, cls):
        return value
    try:
        return cls(value)
    except ValueError:
        allowed = ", ".join(m.value for m in cls)
        raise ConfigError(f"{name} must be one of {allowed}; got {value!r}") from None


def _behavior(value: Any, name: str) -> Behavior:
    if isinstance(value, Behavior):
        return value
    if isinstance(value, str) and value.upper() in Behavior.__members__:
        return Behavior[value.upper()]
    raise ConfigError(f"{name}: unknown behaviour {value!r}")


SELECTOR_RANGES = {
    "turn_distance": "(0, 10] m", "stop_distance": "[0, 10] m", "transition_speed": "(0, 10] m/s",
    "transition_factor": "(0, 10] s", "interpolation_distance": "(0, 10] m", "stop_speed": "[0, 10] m/s",
    "stop_decel": "(0, 20] m/s^2", "comfort_decel": "(0, 20] m/s^2", "interface_speed_margin": "[0, 10] m/s",
    "interface_preview_time": "[0, 10] s", "max_hold_distance": "[0, 10] m",
    "max_hold_cycles": interval("[0, 100000] cycles", integer=True),
}


@dataclass(frozen=True)
class SelectorConfig:
    strategy: Strategy
    turn_distance: float  # m, from the networks' manifest (the training data's), unless an experiment sets another
    stop_distance: float = 0.5  # m before the destination where the Stop window begins
    transition_speed: float = 1.0  # m/s, the Transition behaviour's fixed speed
    transition_factor: float = 3.0 / 8.0  # s: Transition Distance = factor x vehicle speed
    transition_before: frozenset[Behavior] = frozenset({Behavior.TURN_LEFT, Behavior.TURN_RIGHT})
    coefficient: CoefficientMode = CoefficientMode.TURN_DISTANCE
    interpolation_distance: float | None = None  # m, D; required for the interpolation_distance mode
    blend_steering: bool = False  # interpolate steering too (the paper: destabilising)
    stop_speed: float = 0.0  # m/s at (and after) the destination
    stop_decel: float | None = 1.0  # m/s^2 braking into the destination; None: stop_speed flat
    interfaces: Mapping[Behavior, EntryInterface] = field(default_factory=default_interfaces, hash=False)
    comfort_decel: float = 1.0  # m/s^2, interface strategy: braking into the next speed band
    interface_speed_margin: float = 0.1  # m/s below the band's top that the braking aims at
    interface_preview_time: float = 0.25  # s, the speed loop's lag the braking allows for
    max_hold_distance: float = 0.2  # m past a window start the current behaviour may be held
    max_hold_cycles: int = 50  # control cycles (1 s at 20 ms) it may be held

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "strategy", _enum(Strategy, self.strategy, "strategy"))
        set_(self, "coefficient", _enum(CoefficientMode, self.coefficient, "coefficient"))
        check_numbers(self, SELECTOR_RANGES)
        for name in SELECTOR_RANGES:
            if name != "max_hold_cycles" and getattr(self, name) is not None:
                set_(self, name, float(getattr(self, name)))
        if (self.coefficient is CoefficientMode.INTERPOLATION_DISTANCE
                and self.interpolation_distance is None):
            raise ConfigError("coefficient 'interpolation_distance' needs interpolation_distance (m)")
        set_(self, "max_hold_cycles", int(self.max_hold_cycles))
        if not isinstance(self.blend_steering, bool):
            raise ConfigError(f"blend_steering must be true or false; got {self.blend_steering!r}")
        if isinstance(self.transition_before, (str, bytes)) or not isinstance(
                self.transition_before, Iterable):
            raise ConfigError("transition_before must be a list of behaviours")
        before = frozenset(_behavior(b, "transition_before") for b in self.transition_before)
        if not before <= TRANSITION_TARGETS:
            bad = ", ".join(sorted(b.name for b in before - TRANSITION_TARGETS))
            raise ConfigError(f"transition_before: no Transition can precede {bad}")
        set_(self, "transition_before", before)
        table = dict(default_interfaces())
        for key, value in dict(self.interfaces).items():
            if not isinstance(value, EntryInterface):
                raise ConfigError(f"interfaces[{key!r}] must be an EntryInterface")
            table[_behavior(key, "interfaces")] = value
        set_(self, "interfaces", MappingProxyType(table))

    @property
    def interpolates(self) -> bool:
        return self.strategy in (Strategy.INTERPOLATION, Strategy.HYBRID)

    @property
    def has_transition(self) -> bool:
        return self.strategy in (Strategy.TRANSITION, Strategy.HYBRID)

    def transition_distance(self, speed: float) -> float:
        return transition_distance(speed, self.transition_factor)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SelectorConfig":
        """From a run config's ``selector:`` mapping (``interfaces`` as in the nets manifest)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown selector setting(s): {', '.join(unknown)}")
        for required in ("strategy", "turn_distance"):
            if required not in data:
                raise ConfigError(f"selector setting {required!r} is required")
        kwargs = dict(data)
        if "interfaces" in kwargs:
            from .interface import interfaces_from_manifest
            kwargs["interfaces"] = interfaces_from_manifest(kwargs["interfaces"])
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, enum.Enum) and not isinstance(value, Behavior):
                value = value.value
            elif f.name == "transition_before":
                value = sorted(b.name for b in value)
            elif f.name == "interfaces":
                value = {b.name: i.to_dict() for b, i in value.items()}
            out[f.name] = value
        return out

