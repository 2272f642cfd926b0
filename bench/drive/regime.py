"""The operating regime: one typed, validated value for the conditions data and runs are made under.

The expert's speeds (Follow Lane cruise, turn and Transition, crossing), the ECU's acceleration,
braking and steering-rate limits, the tyres' grip, the Turn Distance, what a speed label is
(`SpeedLabel`) and the training data's entry interface per behaviour (start speed range, heading
and offset spread, noise on the executed command). The recorder makes a dataset in one regime and
writes it into meta.json; training copies it into the weights' manifest; a run has an effective
regime (its preset with the run's overrides) and says where it differs from its weights' one.

Presets live in `regimes.yaml` next to this module (not in code); `load_regime` takes a preset's
name or the path of a YAML file of the same form holding one regime. Every number must be finite
and inside its interval of `RANGES` / `ENTRY_RANGES`; unknown and missing keys are refused; each
error is one line naming the file, line and key.
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

import yaml

from selector.config_checks import (PLAIN_NAME, PLAIN_NAME_RULE, ConfigError, check_numbers, compose_config_yaml,
                                    finite_number, interval,
                                    load_config_yaml, read_config_text,
                                    refuse_duplicate_keys, yaml_error_line)

from bench.ecu.low_level import ActuatorLimits

__all__ = ["ENTRY_BEHAVIORS", "Entry", "PRESETS_FILE", "Regime", "RegimeCheck", "SpeedLabel", "load_regime",
           "preset_names", "read_regimes", "weights_mismatch"]

PRESETS_FILE = Path(__file__).with_name("regimes.yaml")
ENTRY_BEHAVIORS = ("follow_lane", "turn_left", "turn_right", "cross_crossing")  # nets.dataset's folders
# A plan (the expert's speed profile, the selector's braking) uses at most this share of the ECU's
# limit: the speed loop lags the command, and a plan that needs all of the ECU's braking has none
# left for that lag.
ECU_SHARE = 0.5
NO_REGIME = "the weights record no regime"

_SPEED = f"(0, {ActuatorLimits().max_speed:g}] m/s"  # the ECU's speed range
RANGES = {
    "cruise_speed": _SPEED, "turn_speed": _SPEED, "cross_speed": _SPEED,
    "ecu_max_accel": "(0, 20] m/s^2", "ecu_max_decel": "(0, 20] m/s^2", "ecu_max_steer_rate": "(0, 100] rad/s",
    "grip": "(0, 2]", "turn_distance": "(0, 10] m", "label_horizon_s": "(0, 2] s",
}
ENTRY_RANGES = {"speed": f"[0, {ActuatorLimits().max_speed:g}] m/s", "heading_deg": "[0, 90] deg",
                "offset_m": "[0, 0.5] m"}


class SpeedLabel(enum.StrEnum):
    """What a network's speed label (and the expert's executed speed command) is."""

    FOLLOWABLE = "followable"  # what the car can follow: clip(target, v - decel tau, v + accel tau)
    SETPOINT = "setpoint"  # the expert's target as it is (a step the ECU's rate limit cannot follow)


@dataclass(frozen=True)
class Entry:
    """The states a behaviour's training episodes start in, and whether their commands carry noise."""

    speed: tuple[float, float]  # m/s, start speed uniform in [lo, hi]
    heading_deg: float  # start heading error uniform in +- this
    offset_m: float  # lateral start offset uniform in +- this
    noise: bool  # perturbations of the executed steering and speed (the label stays clean)

    def __post_init__(self) -> None:
        if not isinstance(self.speed, (tuple, list)) or len(self.speed) != 2:
            raise ConfigError(f"speed must be [lo, hi] in m/s, got {self.speed!r}")
        object.__setattr__(self, "speed", tuple(self.speed))
        check_numbers(self, ENTRY_RANGES)
        if self.speed[0] > self.speed[1]:
            raise ConfigError(f"speed [lo, hi]: lo {self.speed[0]:g} > hi {self.speed[1]:g}")
        if not isinstance(self.noise, bool):
            raise ConfigError(f"noise must be true or false, got {self.noise!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"speed": list(self.speed), "heading_deg": self.heading_deg, "offset_m": self.offset_m,
                "noise": self.noise}


@dataclass(frozen=True)
class Regime:
    name: str
    description: str
    cruise_speed: float  # m/s, Follow Lane
    turn_speed: float  # m/s, turns and the Transition behaviour
    cross_speed: float  # m/s, through junctions
    ecu_max_accel: float  # m/s^2, the ECU's limits (bench.ecu.low_level.ActuatorLimits)
    ecu_max_decel: float  # m/s^2
    ecu_max_steer_rate: float  # rad/s
    grip: float  # tyre friction coefficient of the plant
    turn_distance: float  # m, where a turn's window (and its training data) begins: the selector's Turn Distance
    speed_label: SpeedLabel
    label_horizon_s: float  # s, tau of the followable label
    entry: Mapping[str, Entry] = field(hash=False)  # per behaviour (ENTRY_BEHAVIORS)

    def __post_init__(self) -> None:
        for name in ("name", "description"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"{name} must be text, got {getattr(self, name)!r}")
        try:
            object.__setattr__(self, "speed_label", SpeedLabel(self.speed_label))
        except ValueError:
            raise ConfigError(f"speed_label must be one of {', '.join(SpeedLabel)}, got {self.speed_label!r}") from None
        check_numbers(self, RANGES)
        for name in RANGES:
            object.__setattr__(self, name, float(getattr(self, name)))
        if not isinstance(self.entry, Mapping) or set(self.entry) != set(ENTRY_BEHAVIORS):
            raise ConfigError(f"entry must give each of {', '.join(ENTRY_BEHAVIORS)}, got "
                              f"{', '.join(self.entry) if isinstance(self.entry, Mapping) else repr(self.entry)}")
        entries = {b: e if isinstance(e, Entry) else Entry(**e) for b, e in self.entry.items()}
        object.__setattr__(self, "entry", {b: entries[b] for b in ENTRY_BEHAVIORS})  # a dict: pickled to workers
        if not self.turn_speed <= self.cross_speed <= self.cruise_speed:
            raise ConfigError(f"speeds must satisfy turn_speed <= cross_speed <= cruise_speed, got "
                              f"{self.turn_speed:g}, {self.cross_speed:g}, {self.cruise_speed:g}")

    # ---------------------------------------------------------------- what it implies
    def planned_accel(self, up_to: float) -> float:
        """The acceleration a plan may use: `up_to`, but never beyond ECU_SHARE of the ECU's limit."""
        return min(up_to, ECU_SHARE * self.ecu_max_accel)

    def planned_decel(self, up_to: float) -> float:
        """The braking a plan may use: `up_to`, but never beyond ECU_SHARE of the ECU's limit."""
        return min(up_to, ECU_SHARE * self.ecu_max_decel)

    def actuator_limits(self) -> ActuatorLimits:
        """The ECU's limits of this regime (its speed and steering ranges the ECU's own)."""
        return replace(ActuatorLimits(), max_accel=self.ecu_max_accel, max_decel=self.ecu_max_decel,
                       max_steer_rate=self.ecu_max_steer_rate)

    def with_overrides(self, **values: float) -> Regime:
        """This regime with the run's knobs that are set (a value of 0 or None keeps the regime's)."""
        return replace(self, **{k: float(v) for k, v in values.items() if v})

    # ---------------------------------------------------------------- as data
    def to_dict(self) -> dict[str, Any]:
        """Plain values (meta.json, the manifest, config.json); `from_dict` reads it back."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "entry":
                value = {b: e.to_dict() for b, e in value.items()}
            elif isinstance(value, enum.Enum):
                value = value.value
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: Any, source: str) -> Regime:
        """A regime from its `to_dict` form (a manifest's, a dataset's); errors name `source`."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: a regime is a mapping of its settings, got {data!r}")
        name = data.get("name")
        if not isinstance(name, str):
            raise ConfigError(f"{source}: a regime's name is text, got {name!r}")
        return _regime(name, dict(data), {}, source, prefix="", with_name=True)

    def differences(self, other: Regime) -> list[str]:
        """Where this (a run's) regime differs from `other` (the weights'): one line per setting,
        'key: run X, weights trained with Y'; name and description do not count."""
        mine, theirs = _flat(self.to_dict()), _flat(other.to_dict())
        out = []
        for key, value in mine.items():
            if key in ("name", "description") or _same(value, theirs.get(key)):
                continue
            unit = _unit(key)
            out.append(f"{key}: run {_shown(value)}{unit}, weights trained with {_shown(theirs.get(key))}{unit}")
        return out


@dataclass(frozen=True)
class RegimeCheck:
    """A run's effective regime and where it differs from its weights' (`weights_mismatch`)."""

    regime: Regime
    mismatch: tuple[str, ...] = ()

    def summary(self) -> dict[str, Any]:
        """summary.json's `regime` (the name) and `regime_mismatch` (one line per difference)."""
        return {"regime": self.regime.name, "regime_mismatch": list(self.mismatch)}


def weights_mismatch(run: Regime, manifest: Mapping[str, Any], source: str = "the weights' manifest") -> list[str]:
    """The run's regime against the regime its weights were trained with (`manifest["regime"]`;
    a malformed one is a ConfigError naming `source`). Weights without one (trained before regimes
    were recorded): that, and their Turn Distance."""
    recorded = manifest.get("regime")
    if recorded is not None:
        return run.differences(Regime.from_dict(recorded, f"{source}: regime"))
    out = [f"{NO_REGIME}: only their Turn Distance is checked"]
    trained = manifest.get("turn_distance")
    if trained is not None and not _same(run.turn_distance, trained):
        out.append(f"turn_distance: run {_shown(run.turn_distance)} m, weights trained with {_shown(trained)} m")
    return out


# -------------------------------------------------------------------------- reading files

def preset_names() -> tuple[str, ...]:
    return tuple(read_regimes(PRESETS_FILE))


def _is_path(text: str) -> bool:
    return text.endswith((".yaml", ".yml", ".json")) or "/" in text or "\\" in text


def load_regime(name_or_path: str | Path) -> Regime:
    """A preset of regimes.yaml by name, or the one regime of a YAML file given by its path."""
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or _is_path(text):
        regimes = read_regimes(text)
        if len(regimes) != 1:
            raise ConfigError(f"{text}: a regime file holds one regime, this one {len(regimes)} "
                              f"({', '.join(regimes)})")
        return next(iter(regimes.values()))
    presets = read_regimes(PRESETS_FILE)
    if text not in presets:
        raise ConfigError(f"unknown regime {text!r} (presets: {', '.join(presets)}; or the path of a YAML file "
                          "with one regime)")
    return presets[text]


def read_regimes(path: str | Path) -> dict[str, Regime]:
    """Every regime of a file of regimes.yaml's form: a mapping of names to regimes."""
    source = str(path)
    return dict(_parse_regimes(source, read_config_text(path)))


@functools.lru_cache(maxsize=64)
def _parse_regimes(source: str, text: str) -> tuple[tuple[str, Regime], ...]:
    """The regimes of one file's text (a pure function of it, cached: every RunConfig checks its
    regime, and a campaign builds thousands of them)."""
    try:
        data = load_config_yaml(text)
        root = compose_config_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(yaml_error_line(source, exc)) from None
    refuse_duplicate_keys(root, source)
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{source}: a regimes file is a mapping of regime names to their settings")
    lines = _key_lines(root)
    out = {}
    for name, settings in data.items():
        where = f"{source}:{lines.get(str(name), 1)}"
        if not isinstance(name, str) or not PLAIN_NAME.fullmatch(name):
            # it names the weights' folder (nets/weights/<name>) and a run's preset folder
            raise ConfigError(f"{where}: a regime's name is {PLAIN_NAME_RULE}, got {name!r}")
        if not isinstance(settings, dict):
            raise ConfigError(f"{where}: regime {name!r} is a mapping of its settings")
        out[name] = _regime(name, settings, lines, source, prefix=f"{name}.", with_name=False)
    return tuple(out.items())


def _key_lines(node: Any, prefix: str = "") -> dict[str, int]:
    """Line (1-based) of every key of a YAML mapping, nested keys as dotted paths."""
    out: dict[str, int] = {}
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode):
                path = f"{prefix}{key.value}"
                out[path] = key.start_mark.line + 1
                out.update(_key_lines(value, f"{path}."))
    return out


def _regime(name: str, data: dict, lines: Mapping[str, int], source: str, prefix: str, with_name: bool) -> Regime:
    """A `Regime` from a mapping, every key and value checked where the file and line are known."""
    def where(key: str) -> str:
        line = lines.get(f"{prefix}{key}") or lines.get(prefix.rstrip(".")) or (1 if lines else None)
        return f"{source}:{line}" if line else source

    known = [f.name for f in fields(Regime) if with_name or f.name != "name"]
    for key in data:
        if key not in known:
            raise ConfigError(f"{where(str(key))}: unknown key `{prefix}{key}` (known: {', '.join(known)})")
    missing = [k for k in known if k not in data and k != "name"]
    if missing:
        raise ConfigError(f"{where('')}: regime {name!r} lacks {', '.join(f'`{prefix}{k}`' for k in missing)}")
    for key, allowed in RANGES.items():
        finite_number(f"{prefix}{key}", data[key], allowed, where(key))
    if data["speed_label"] not in {m.value for m in SpeedLabel}:
        raise ConfigError(f"{where('speed_label')}: `{prefix}speed_label` must be one of {', '.join(SpeedLabel)}, "
                          f"got {data['speed_label']!r}")
    if not isinstance(data["description"], str):
        raise ConfigError(f"{where('description')}: `{prefix}description` must be text, got {data['description']!r}")
    entry = data["entry"]
    if not isinstance(entry, dict):
        raise ConfigError(f"{where('entry')}: `{prefix}entry` is a mapping of behaviours "
                          f"({', '.join(ENTRY_BEHAVIORS)}) to their entry interface")
    for behavior in entry:
        if behavior not in ENTRY_BEHAVIORS:
            raise ConfigError(f"{where(f'entry.{behavior}')}: unknown key `{prefix}entry.{behavior}` "
                              f"(known: {', '.join(ENTRY_BEHAVIORS)})")
    entries = {}
    for behavior in ENTRY_BEHAVIORS:
        key = f"entry.{behavior}"
        if behavior not in entry:
            raise ConfigError(f"{where('entry')}: `{prefix}entry` lacks `{behavior}`")
        entries[behavior] = _entry(entry[behavior], f"{prefix}{key}", lambda k, _key=key: where(f"{_key}.{k}" if k
                                                                                             else _key))
    values = {k: data[k] for k in known if k not in ("name", "entry")}
    try:
        return Regime(name=name, **values, entry=entries)
    except ConfigError as exc:  # what only the whole regime can check: the order of the speeds
        raise ConfigError(f"{where('cross_speed')}: regime {name!r}: {exc}") from None


def _entry(data: Any, path: str, where) -> Entry:
    if not isinstance(data, dict):
        raise ConfigError(f"{where('')}: `{path}` is a mapping: speed, heading_deg, offset_m, noise")
    known = ("speed", "heading_deg", "offset_m", "noise")
    for key in data:
        if key not in known:
            raise ConfigError(f"{where(str(key))}: unknown key `{path}.{key}` (known: {', '.join(known)})")
    missing = [k for k in known if k not in data]
    if missing:
        raise ConfigError(f"{where('')}: `{path}` lacks {', '.join(f'`{k}`' for k in missing)}")
    speed = data["speed"]
    if not isinstance(speed, list) or len(speed) != 2:
        raise ConfigError(f"{where('speed')}: `{path}.speed` must be [lo, hi] in m/s, got {speed!r}")
    for i, value in enumerate(speed):
        finite_number(f"{path}.speed[{i}]", value, ENTRY_RANGES["speed"], where("speed"))
    if speed[0] > speed[1]:
        raise ConfigError(f"{where('speed')}: `{path}.speed` [lo, hi]: lo {speed[0]:g} > hi {speed[1]:g}")
    for key in ("heading_deg", "offset_m"):
        finite_number(f"{path}.{key}", data[key], ENTRY_RANGES[key], where(key))
    if not isinstance(data["noise"], bool):
        raise ConfigError(f"{where('noise')}: `{path}.noise` must be true or false, got {data['noise']!r}")
    return Entry((float(speed[0]), float(speed[1])), float(data["heading_deg"]), float(data["offset_m"]),
                 data["noise"])


# -------------------------------------------------------------------------- comparing

def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b))
    if numbers:
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)
    return a == b


def _shown(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _unit(key: str) -> str:
    last = key.rsplit(".", 1)[-1]
    text = RANGES.get(last) or (ENTRY_RANGES.get(last) if key.startswith("entry.") else None)
    unit = interval(text).unit if text else ""
    return f" {unit}" if unit else ""
