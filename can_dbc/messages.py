"""The bus contract typed once: one frozen dataclass per message of `selector_bench.dbc`.

Fields are the message's payload signals (declared in DBC order), in physical units, named in snake_case
(`TargetSpeed` is `target_speed`: the DBC signal name is the field name in CamelCase), typed
`float` for scaled signals, `int` for counts and an enum where the DBC has a value table. The E2E
counter and CRC are not fields: the codec adds and checks them (`Codec.encode(name, signals,
counter)`, `Codec.decode`).

    frame = messages.DriveCommand(messages.Behavior.TURN_LEFT, target_speed=1.2, steering_angle=-0.1, blend=0.0)
    msg = frame.encode(codec, counter=3)                      # = codec.encode("DriveCommand", frame.to_signals(), 3)
    back = messages.DriveCommand.from_decoded(codec.decode(msg))
    any_frame = messages.from_decoded(codec.decode(msg))      # the class by the decoded message's name

Declared here and checked against the DBC when this module is imported (`check_against`): the
message set, each class's fields against the message's signals (names, integer or scaled),
and each enum against its value table, both ways. A DBC change that the classes do not follow
fails every entry point at once with a `DbcError` naming the file and line. README.md in this folder
says why declared-and-checked rather than generated.
"""

from __future__ import annotations

import dataclasses
import enum
import typing
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, TypeVar

import can

from .codec import DEFAULT_DBC_PATH, ClockMode, Codec, DbcError, Decoded, EcuState, FaultFlag, NodeUse, RejectReason

__all__ = [
    "ArmRequest", "Behavior", "ClockMode", "EcuState", "FaultFlag", "RejectReason", "RequestResult",
    "RouteRejectReason", "RouteState",
    "Frame", "DriveCommand", "VehicleState", "ActuatorCommand", "EcuStatus", "EcuControl", "RouteRequest",
    "RouteStatus", "MESSAGES", "CYCLE_MODULUS", "from_decoded", "node_use", "check_against",
]

CYCLE_MODULUS = 256  # VehicleState.Cycle and ActuatorCommand.CycleEcho: the plant cycle modulo this (0..255)


# ----------------------------------------------------------------------------- value tables without a codec enum


class Behavior(enum.IntEnum):
    """DriveCommand.Behavior's value table. The bench's own enum is `selector.behaviors.Behavior`
    (can_dbc imports nothing of selector); a test keeps the two equal, and as IntEnums their
    members compare equal (`Behavior.STOP == selector.behaviors.Behavior.STOP`)."""

    FOLLOW_LANE = 0
    TURN_LEFT = 1
    TURN_RIGHT = 2
    CROSS_CROSSING = 3
    TRANSITION = 4
    STOP = 5


class ArmRequest(enum.IntEnum):
    """EcuControl.ArmRequest's value table."""

    NO_REQUEST = 0
    ARM = 1


class RouteState(enum.IntEnum):
    """RouteStatus.RouteState's value table (as `selector.route_requests.RouteState`)."""

    IDLE = 0
    DRIVING = 1
    ARRIVED = 2
    ABORTED = 3


class RequestResult(enum.IntEnum):
    """RouteStatus.RequestResult's value table (as `selector.route_requests.RequestResult`)."""

    NONE = 0
    ACCEPTED = 1
    REJECTED = 2


class RouteRejectReason(enum.IntEnum):
    """RouteStatus.RouteRejectReason's value table (as `selector.route_requests.RouteRejectReason`)."""

    NONE = 0
    GOAL_OFF_ROAD = 1
    UNREACHABLE = 2
    VEHICLE_OFF_ROAD = 3
    GOAL_TOO_CLOSE = 4
    GOAL_IN_MANOEUVRE = 5


# ----------------------------------------------------------------------------- the frames

F = TypeVar("F", bound="Frame")


def _signal_name(field_name: str) -> str:
    return "".join(part.capitalize() for part in field_name.split("_"))


class Frame:
    """What every message class has; `NAME` is the DBC message, `SIGNALS` field -> DBC signal and
    `KINDS` field -> float, int or the enum (set for each subclass below)."""

    NAME: ClassVar[str]
    SIGNALS: ClassVar[dict[str, str]]
    KINDS: ClassVar[dict[str, type]]
    # Derived from the two above once per class (the lockstep loop builds and reads several frames
    # per cycle): the enum fields with their enum, the float fields with their signal, and every
    # field as (field, signal, kind).
    _ENUMS: ClassVar[tuple[tuple[str, type], ...]]
    _SCALED: ClassVar[tuple[tuple[str, str], ...]]
    _FIELDS: ClassVar[tuple[tuple[str, str, type], ...]]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.NAME = cls.__name__

    def __post_init__(self) -> None:
        for name, kind in self._ENUMS:  # enum fields accept any int of the table (a mirror enum too)
            value = getattr(self, name)
            if type(value) is not kind:
                object.__setattr__(self, name, kind(value))

    @classmethod
    def signal(cls, field: str) -> str:
        """The DBC signal of a field (for the codec's per-signal facts: limits, unit, raw values)."""
        try:
            return cls.SIGNALS[field]
        except KeyError:
            raise KeyError(f"{cls.NAME} has no field {field!r} (fields: {', '.join(cls.SIGNALS)})") from None

    @classmethod
    def limits(cls, codec: Codec, field: str) -> tuple[float, float]:
        """The DBC [min, max] of a field, physical units."""
        return codec.limits(cls.signal(field))

    def to_signals(self) -> dict[str, int | float]:
        """The codec's signal dict (`Codec.encode`): enums as plain ints."""
        signals = {}
        for f, sig, _ in self._FIELDS:
            v = getattr(self, f)
            signals[sig] = int(v) if isinstance(v, enum.Enum) else v
        return signals

    @classmethod
    def from_signals(cls: type[F], signals: Mapping[str, Any]) -> F:
        """From a signal dict as `Decoded.signals` holds it (extra signals are ignored)."""
        values = {}
        for f, sig, kind in cls._FIELDS:
            v = signals[sig]
            values[f] = float(v) if kind is float else kind(int(v))
        return cls(**values)

    @classmethod
    def from_decoded(cls: type[F], decoded: Decoded) -> F:
        if decoded.name != cls.NAME:
            raise ValueError(f"a {decoded.name} frame is no {cls.NAME}")
        return cls.from_signals(decoded.signals)

    def encode(self, codec: Codec, counter: int) -> can.Message:
        """The frame with E2E counter `counter` and its CRC (`Codec.encode`; `EncodeError` outside
        the DBC ranges)."""
        return codec.encode(self.NAME, self.to_signals(), counter)

    def clipped(self: F, codec: Codec) -> F:
        """Every scaled field clamped to its DBC range (`Codec.clip`; NaN stays NaN, so `encode`
        still refuses it): for senders whose source may exceed a range (a spin's yaw rate)."""
        changed = {}
        for f, sig in self._SCALED:
            value = getattr(self, f)
            clipped = codec.clip(sig, value)
            if clipped is not value:
                changed[f] = clipped
        return dataclasses.replace(self, **changed) if changed else self  # frozen: self is as good as a copy

    def to_raw(self, codec: Codec) -> dict[str, int]:
        """The raw integers of every signal (`Codec.to_raw`), for `Codec.encode_raw`."""
        return {sig: codec.to_raw(sig, v) for sig, v in self.to_signals().items()}


@dataclass(frozen=True)
class DriveCommand(Frame):
    """PILOT -> ACTUATOR_ECU every 20 ms: what the pilot asks of the car."""

    behavior: Behavior  # the behaviour in control
    target_speed: float  # m/s
    steering_angle: float  # rad, left positive
    blend: float  # 0 = the current behaviour only, 1 = the next one only


@dataclass(frozen=True)
class VehicleState(Frame):
    """PLANT -> ACTUATOR_ECU every 10 ms: what the car's sensors measure, with the plant cycle."""

    cycle: int  # plant cycle modulo CYCLE_MODULUS
    speed: float  # m/s
    yaw_rate: float  # rad/s
    measured_steering_angle: float  # rad


@dataclass(frozen=True)
class ActuatorCommand(Frame):
    """ACTUATOR_ECU -> PLANT every 10 ms: the targets that alone move the car."""

    ecu_mode: EcuState
    cycle_echo: int  # VehicleState.cycle of the state this answers
    wheel_speed_target: float  # m/s
    steering_servo_target: float  # rad


@dataclass(frozen=True)
class EcuStatus(Frame):
    """ACTUATOR_ECU -> PILOT every 100 ms: state, faults and one reject count (round-robin)."""

    ecu_state: EcuState
    fault_flags: FaultFlag
    reject_reason: RejectReason
    reject_count: int  # frames rejected for reject_reason since the ECU started


@dataclass(frozen=True)
class EcuControl(Frame):
    """PILOT -> ACTUATOR_ECU on event: re-arm requests and the clock mode."""

    arm_request: ArmRequest
    clock_mode: ClockMode


@dataclass(frozen=True)
class RouteRequest(Frame):
    """COMMAND_CENTRE -> PILOT on event: a new destination."""

    request_id: int  # 1..255
    goal_x: float  # m
    goal_y: float  # m


@dataclass(frozen=True)
class RouteStatus(Frame):
    """PILOT -> COMMAND_CENTRE every 100 ms and as an answer: the route's state."""

    route_state: RouteState
    answered_request_id: int
    request_result: RequestResult
    route_reject_reason: RouteRejectReason
    distance_to_goal: float  # m
    instructions_left: int


MESSAGES: dict[str, type[Frame]] = {
    cls.NAME: cls for cls in (DriveCommand, VehicleState, ActuatorCommand, EcuStatus, EcuControl, RouteRequest,
                              RouteStatus)}

for _cls in MESSAGES.values():
    _hints = typing.get_type_hints(_cls)
    _cls.SIGNALS = {f.name: _signal_name(f.name) for f in dataclasses.fields(_cls)}
    _cls.KINDS = {f.name: _hints[f.name] for f in dataclasses.fields(_cls)}
    _cls._ENUMS = tuple((f, k) for f, k in _cls.KINDS.items() if issubclass(k, enum.Enum))
    _cls._SCALED = tuple((f, _cls.SIGNALS[f]) for f, k in _cls.KINDS.items() if k is float)
    _cls._FIELDS = tuple((f, _cls.SIGNALS[f], _cls.KINDS[f]) for f in _cls.SIGNALS)
del _cls, _hints


def from_decoded(decoded: Decoded) -> Frame:
    """The typed frame of any decoded message."""
    return MESSAGES[decoded.name].from_signals(decoded.signals)


def node_use(*classes: type[Frame]) -> NodeUse:
    """What a node uses of a DBC, for `load_codec(receives=..., sends=...)`: every field's signal,
    with its enum where it has one."""
    return {cls.NAME: {sig: (kind if issubclass(kind, enum.Enum) else None)
                       for sig, kind in ((sig, cls.KINDS[f]) for f, sig in cls.SIGNALS.items())}
            for cls in classes}


# ----------------------------------------------------------------------------- the check against the DBC


def _table(kind: type[enum.Enum]) -> dict[int, str]:
    if issubclass(kind, enum.IntFlag):
        return {0: kind(0).name, **{int(m): m.name for m in kind if int(m)}}
    return {int(m): m.name for m in kind}


def check_against(codec: Codec) -> None:
    """Raise `DbcError` (file and line) unless the classes say what the DBC says: the same messages,
    each class's fields the message's payload signals, `int` or an enum for whole-number
    signals and `float` for scaled ones, an enum exactly where the DBC has a value table and equal to
    it, covering the signal's range (an IntFlag: every OR of its bits within the range)."""
    names = set(codec.message_names())
    if names != set(MESSAGES):
        raise DbcError(codec.path, f"the DBC's messages {sorted(names)} are not can_dbc.messages' "
                                   f"{sorted(MESSAGES)}: update can_dbc/messages.py with the DBC")
    for cls in MESSAGES.values():
        payload = codec.signal_names(cls.NAME)
        if set(cls.SIGNALS.values()) != set(payload):
            raise codec.dbc_error(f"message {cls.NAME}: signals {', '.join(payload)}, but can_dbc.messages."
                                  f"{cls.NAME} has {', '.join(cls.SIGNALS.values())}", cls.NAME)
        for f, sig in cls.SIGNALS.items():
            kind, where = cls.KINDS[f], f"{cls.NAME}.{sig}"

            def fail(text: str) -> DbcError:
                return codec.dbc_error(f"signal {where}: {text} (can_dbc.messages.{cls.NAME}.{f})", cls.NAME, sig)

            integer, table = codec.is_integer(sig), codec.choices(sig)
            if kind is float and integer:
                raise fail("a whole-number signal, declared float")
            if kind is not float and not integer:
                raise fail(f"a scaled signal, declared {kind.__name__}")
            is_enum = isinstance(kind, type) and issubclass(kind, enum.Enum)
            if bool(table) != is_enum:
                raise fail("has a value table, declared without an enum" if table else
                           f"has no value table, declared {kind.__name__}")
            if is_enum:
                if table != _table(kind):
                    raise fail(f"value table {table} is not {kind.__name__} {_table(kind)}")
                lo, hi = codec.raw_limits(sig)
                if issubclass(kind, enum.IntFlag):
                    if lo != 0 or hi > sum(int(m) for m in kind):
                        raise fail(f"range [{lo}|{hi}] is not ORs of {kind.__name__}'s bits")
                elif set(range(lo, hi + 1)) - set(table):
                    raise fail(f"range [{lo}|{hi}] holds values no {kind.__name__} names")
    for cls, f in ((VehicleState, "cycle"), (ActuatorCommand, "cycle_echo")):
        if codec.raw_limits(cls.signal(f)) != (0, CYCLE_MODULUS - 1):
            raise codec.dbc_error(f"signal {cls.NAME}.{cls.signal(f)}: range must be [0|{CYCLE_MODULUS - 1}] "
                                  f"(CYCLE_MODULUS)", cls.NAME, cls.signal(f))


check_against(Codec(DEFAULT_DBC_PATH))  # at import: a DBC the classes do not follow fails loudly, everywhere
