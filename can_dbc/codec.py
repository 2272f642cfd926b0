"""Encode and decode the bench's CAN frames through the DBC (cantools), with the E2E counter and CRC
(AUTOSAR E2E Profile 11, data ID mode BOTH: `can_dbc.e2e`; its header where the DBC puts
`<Message>_CRC` and `<Message>_Counter`).

The DBC (`selector_bench.dbc` beside this file) is the single source of truth: frame IDs, signal
layout, scaling, ranges, value tables, cycle times and E2E data IDs all come from it. No bit packing
is written by hand here: cantools packs and unpacks; this module only adds the checks.

    codec = Codec()
    msg = codec.encode("DriveCommand", {"Behavior": 1, "TargetSpeed": 1.2, "SteeringAngle": -0.1, "Blend": 0.0}, 3)
    d = codec.decode(msg)   # Decoded("DriveCommand", signals={...}, counter=3, crc_ok=True)
    frame = messages.DriveCommand.from_decoded(d)   # typed, as the bench builds and reads every frame

`encode` raises `EncodeError` (naming the message, signal and value) for unknown or missing signals,
non-finite values, non-integers in integer signals and values outside the DBC's [min, max].
`decode` never raises anything but `FrameRejected`, whose `reason` is a `RejectReason`: UNKNOWN_ID
(an identifier not in the DBC, or an extended one), WRONG_DLC (not the message's 8 bytes), CRC_ERROR
(the CRC over the message's data ID and payload does not match: corrupted, or built for another
message), OUT_OF_RANGE (a raw value outside the DBC [min, max], counter 15 included), DECODE_ERROR
(anything else: error, remote or CAN FD frames, whatever cantools cannot decode).

REPEATED and WRONG_SEQUENCE are never raised by the codec: they need the receiver's history, see
`can_dbc.e2e` (`reject_reason_for` maps an `E2EStatus` onto these reasons for counting). Nor is
ID_CONFLICT: only the receiver knows which identifiers are its own and what it sent. Decoded signal
dicts hold the payload signals only, physical values, enums as plain ints (`choice_name` names them).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import numbers
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional

import can
import cantools
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

from .codec_types import (ClockMode, DbcError, Decoded, EcuState, EncodeError, FaultFlag, FrameRejected,
                          RejectReason, reject_reason_for)
from .e2e import COUNTER_MODULUS, e2e_crc

__all__ = ["DEFAULT_DBC_PATH", "FRAME_LENGTH", "ClockMode", "Codec", "DbcError", "Decoded", "EcuState",
           "EncodeError", "FaultFlag", "FrameRejected", "NodeUse", "RejectReason", "load_codec",
           "reject_reason_for"]

DEFAULT_DBC_PATH = Path(__file__).with_name("selector_bench.dbc")
FRAME_LENGTH = 8

# What a node uses of a DBC: message -> {signal: the enum its values must map onto, or None}.
NodeUse = Mapping[str, Mapping[str, Optional[type[enum.IntEnum]]]]


@dataclass(frozen=True)
class _SignalSpec:
    signal: DbcSignal
    raw_min: int
    raw_max: int
    integer: bool  # scale 1, offset 0: values must be integers


@dataclass(frozen=True)
class _MessageSpec:
    message: DbcMessage
    crc_signal: str
    counter_signal: str
    crc_byte: int
    data_id: int
    payload: tuple[str, ...]  # signal names other than CRC and counter, in DBC order
    specs: dict[str, _SignalSpec]
    # The per-frame facts of every payload signal, looked up once (the lockstep loop encodes and
    # decodes several frames per 10 ms cycle): (name, lowest and highest value `encode` takes,
    # cantools' tolerance included, integer signal), and of every signal in DBC order (name, raw
    # min, raw max, raw -> physical; None for the E2E signals, which are not in `signals`).
    encode_checks: tuple[tuple[str, float, float, bool], ...] = ()
    decode_steps: tuple[tuple[str, int, int, Any], ...] = ()


def _bit_range(sig: DbcSignal) -> tuple[int, int]:
    """The raw integers a signal's bits can hold."""
    half = 1 << (sig.length - 1)
    return (-half, half - 1) if sig.is_signed else (0, (1 << sig.length) - 1)


def _attribute_value(db: cantools.database.can.Database, message: DbcMessage, attr: str) -> Any:
    """A message attribute's value: the message's own, else the definition's default (KeyError if
    the DBC does not define the attribute)."""
    own = message.dbc.attributes.get(attr) if message.dbc else None
    return own.value if own is not None else db.dbc.attribute_definitions[attr].default_value


class Codec:
    """The DBC loaded with cantools (strict) plus the bench's checks; see the module docstring."""

    def __init__(self, dbc_path: str | Path = DEFAULT_DBC_PATH) -> None:
        self.path = Path(dbc_path)
        try:
            self._text = self.path.read_text(encoding="utf-8", errors="replace")
        except OSError as e:
            raise DbcError(self.path, f"cannot read the DBC: {e.strerror or e}") from e
        try:
            self.db = cantools.database.load_string(self._text, database_format="dbc", strict=True)
        except Exception as e:  # cantools wraps textparser / its own errors; keep its text
            raise self._error(str(e), self._error_line(e)) from e
        self._by_name: dict[str, _MessageSpec] = {}
        self._by_id: dict[int, _MessageSpec] = {}
        self._signals: dict[str, DbcSignal] = {}
        self._signal_specs: dict[str, _SignalSpec] = {}
        try:
            self._build()
        except DbcError:
            raise
        except Exception as e:  # a DBC cantools took but nobody can use (an attribute of the wrong type, scale 0)
            raise self._error(f"cannot use the DBC: {type(e).__name__}: {e}") from e

    # ------------------------------------------------------------------ loading and checks

    def _line_of(self, pattern: str) -> int | None:
        m = re.search(pattern, self._text, flags=re.MULTILINE)
        return self._text.count("\n", 0, m.start()) + 1 if m else None

    def _error_line(self, error: BaseException) -> int | None:
        seen: BaseException | None = error
        while seen is not None:
            line = getattr(seen, "line", None)
            if isinstance(line, int):
                return line
            seen = seen.__cause__ or seen.__context__
        text = str(error)
        m = re.search(r"line (\d+)", text)
        if m:
            return int(m.group(1))
        m = re.search(r"in message (\w+)", text)
        if m:
            return self._line_of(rf"^BO_\s+\d+\s+{re.escape(m.group(1))}\s*:")
        m = re.search(r"\bVAL_\s+(\d+)\s+(\w+)", text)  # "unused VAL_ entries": the first one named
        if m:
            return self._line_of(rf"^VAL_\s+{m.group(1)}\s+{re.escape(m.group(2))}\b")
        return None

    def _error(self, message: str, line: int | None = None) -> DbcError:
        if self._text and not self._text.endswith("\n"):
            message += " (the file ends in the middle of a line: truncated?)"
        return DbcError(self.path, message, line)

    def _fail(self, message: str, msg: DbcMessage | None = None, signal: str | None = None) -> DbcError:
        line = None
        if msg is not None and signal is not None:
            line = self._line_of(rf"^\s*SG_\s+{re.escape(signal)}\b")
        elif msg is not None:
            line = self._line_of(rf"^BO_\s+{msg.frame_id}\s")
        return self._error(message, line)

    def dbc_error(self, text: str, message: str | None = None, signal: str | None = None,
                  attribute: str | None = None) -> DbcError:
        """A `DbcError` about this DBC at the line of `message`'s `attribute` (its BA_ line), of its
        `signal`, or of the message itself, where the file has one; for callers' own rules."""
        spec = self._by_name.get(message) if message is not None else None
        if spec is not None and attribute is not None:
            line = self._line_of(rf'^BA_\s+"{re.escape(attribute)}"\s+BO_\s+{spec.message.frame_id}\s')
            if line is not None:
                return self._error(text, line)
        return self._fail(text, spec.message if spec else None, signal if spec else None)

    def require(self, receives: NodeUse = {}, sends: NodeUse = {}) -> None:
        """Raise `DbcError` (file and line) unless the DBC has what a node uses: every message of
        `receives` with at least those signals, every message of `sends` with exactly those (as
        `encode` needs them all), and for a signal with an enum: received values all in the enum,
        sent ones (every member; for an IntFlag every combination) all in the signal's range."""
        for use, sending in ((receives, False), (sends, True)):
            for name, signals in use.items():
                spec = self._by_name.get(name)
                if spec is None:
                    raise self._error(f"no message {name} (the node {'sends' if sending else 'receives'} "
                                              f"it; messages: {', '.join(self._by_name) or 'none'})")
                missing = [s for s in signals if s not in spec.payload]
                extra = [s for s in spec.payload if s not in signals] if sending else []
                if missing or extra:
                    what = "; ".join(([f"no signal {', '.join(missing)}"] if missing else [])
                                     + ([f"signal {', '.join(extra)} the sender cannot fill"] if extra else []))
                    raise self._fail(f"message {name}: {what}", spec.message)
                for sig_name, kind in signals.items():
                    if kind is not None:
                        self._require_enum(spec, sig_name, kind, sending)

    def _require_enum(self, spec: _MessageSpec, sig_name: str, kind: type[enum.IntEnum], sending: bool) -> None:
        sig_spec = spec.specs[sig_name]
        where = f"signal {spec.message.name}.{sig_name}"
        if sending:
            values = ([sum(int(m) for m in kind)] if issubclass(kind, enum.IntFlag) else [int(m) for m in kind])
            outside = [v for v in values if not sig_spec.raw_min <= v <= sig_spec.raw_max]
            if outside:
                raise self._fail(f"{where}: range [{sig_spec.raw_min}|{sig_spec.raw_max}] cannot carry "
                                 f"{kind.__name__} {max(outside)}", spec.message, sig_name)
            return
        known = {int(m) for m in kind}
        unknown = [v for v in range(sig_spec.raw_min, sig_spec.raw_max + 1) if v not in known]
        if unknown:
            raise self._fail(f"{where}: range [{sig_spec.raw_min}|{sig_spec.raw_max}] allows {unknown[0]}, "
                             f"which is no {kind.__name__}", spec.message, sig_name)

    def _build(self) -> None:
        data_ids: dict[int, str] = {}
        for msg in self.db.messages:
            where = f"message {msg.name}"
            if msg.is_extended_frame or msg.frame_id > 0x7FF:
                raise self._fail(f"{where}: only standard 11-bit identifiers are allowed", msg)
            if msg.length != FRAME_LENGTH or msg.is_container or msg.is_multiplexed() or msg.is_fd:
                raise self._fail(f"{where}: must be a plain classic CAN frame of {FRAME_LENGTH} bytes", msg)
            try:
                data_id = int(_attribute_value(self.db, msg, "E2EDataID"))
            except KeyError:
                raise self._fail("attribute E2EDataID is not defined (BA_DEF_ BO_ \"E2EDataID\")") from None
            if not 0 < data_id <= 0xFFFF:
                raise self._fail(f"{where}: E2EDataID must be set to 1..65535, got {data_id}", msg)
            if data_id in data_ids:
                raise self._fail(f"{where}: E2EDataID 0x{data_id:04X} already used by {data_ids[data_id]}", msg)
            data_ids[data_id] = msg.name
            crc_name, counter_name = f"{msg.name}_CRC", f"{msg.name}_Counter"
            names = [s.name for s in msg.signals]
            for needed in (crc_name, counter_name):
                if needed not in names:
                    raise self._fail(f"{where}: E2E signal {needed} is missing", msg)
            crc = msg.get_signal_by_name(crc_name)
            if (crc.length != 8 or crc.start % 8 or crc.is_signed or crc.scale != 1 or crc.offset != 0):
                raise self._fail(f"{where}: {crc_name} must be an unsigned, unscaled, byte-aligned 8-bit signal",
                                 msg, crc_name)
            counter = msg.get_signal_by_name(counter_name)
            if (counter.length != 4 or counter.is_signed or counter.scale != 1 or counter.offset != 0
                    or counter.minimum != 0 or counter.maximum != COUNTER_MODULUS - 1 or counter.start != crc.start + 8):
                raise self._fail(f"{where}: {counter_name} must be an unsigned 4-bit signal with range [0|14] in the "
                                 f"low nibble of the byte after {crc_name} (start bit {crc.start + 8}: AUTOSAR E2E "
                                 "Profile 11's header)", msg, counter_name)
            specs: dict[str, _SignalSpec] = {}
            for sig in msg.signals:
                if sig.name in self._signals:
                    raise self._fail(f"signal name {sig.name} is used in two messages (must be unique)",
                                     msg, sig.name)
                self._signals[sig.name] = sig
                specs[sig.name] = self._signal_specs[sig.name] = self._signal_spec(msg, sig)
            spec = _MessageSpec(message=msg, crc_signal=crc_name, counter_signal=counter_name,
                                crc_byte=crc.start // 8, data_id=data_id,
                                payload=tuple(n for n in names if n not in (crc_name, counter_name)),
                                specs=specs)
            spec = dataclasses.replace(
                spec,
                encode_checks=tuple((n, specs[n].signal.minimum - abs(specs[n].signal.scale) * 1e-6,
                                     specs[n].signal.maximum + abs(specs[n].signal.scale) * 1e-6, specs[n].integer)
                                    for n in spec.payload),
                decode_steps=tuple((n, sig.raw_min, sig.raw_max,
                                    sig.signal.conversion.raw_to_scaled if n in spec.payload else None)
                                   for n, sig in specs.items()))
            self._by_name[msg.name] = spec
            self._by_id[msg.frame_id] = spec

    def _signal_spec(self, msg: DbcMessage, sig: DbcSignal) -> _SignalSpec:
        where = f"signal {msg.name}.{sig.name}"
        if sig.byte_order != "little_endian":
            raise self._fail(f"{where}: must be little-endian (Intel, @1)", msg, sig.name)
        if sig.is_float:
            raise self._fail(f"{where}: float signals are not used on this bus", msg, sig.name)
        if sig.minimum is None or sig.maximum is None or not sig.minimum <= sig.maximum:
            raise self._fail(f"{where}: needs a range [min|max] with min <= max", msg, sig.name)
        raws = []
        for bound in (sig.minimum, sig.maximum):
            exact = (bound - sig.offset) / sig.scale
            if abs(exact - round(exact)) > 1e-6:
                raise self._fail(f"{where}: range bound {bound} is not a whole number of steps of {sig.scale}",
                                 msg, sig.name)
            raws.append(int(round(exact)))
        raw_min, raw_max = min(raws), max(raws)
        lo, hi = _bit_range(sig)
        if raw_min < lo or raw_max > hi:
            raise self._fail(f"{where}: range [{sig.minimum}|{sig.maximum}] needs raw {raw_min}..{raw_max}, "
                             f"which {sig.length} {'signed' if sig.is_signed else 'unsigned'} bits cannot hold",
                             msg, sig.name)
        return _SignalSpec(sig, raw_min, raw_max, integer=(sig.scale == 1 and sig.offset == 0))

    # ------------------------------------------------------------------ DBC facts

    def _spec(self, name: str) -> _MessageSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no message {name!r} in {self.path.name} "
                           f"(messages: {', '.join(self._by_name)})") from None

    def message_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def frame_id(self, name: str) -> int:
        return self._spec(name).message.frame_id

    def name_of(self, frame_id: int) -> str | None:
        spec = self._by_id.get(frame_id)
        return spec.message.name if spec else None

    def attribute(self, name: str, attribute: str) -> Any:
        """A message attribute from the DBC (the message's value, else the attribute's default)."""
        return _attribute_value(self.db, self._spec(name).message, attribute)

    def cycle_time_s(self, name: str) -> float | None:
        """GenMsgCycleTime in seconds; None for event-driven messages (cycle time 0)."""
        ms = self.attribute(name, "GenMsgCycleTime")
        return ms / 1000.0 if ms else None

    def data_id(self, name: str) -> int:
        return self._spec(name).data_id

    def e2e_header_byte(self, name: str) -> int:  # Profile 11's Offset: the CRC byte, then the counter nibble
        return self._spec(name).crc_byte

    def max_delta_counter(self, name: str) -> int:
        return int(self.attribute(name, "E2EMaxDeltaCounter"))

    def watchdog_cycles(self, name: str = "DriveCommand") -> int:
        """WatchdogCycles: consecutive cycles of `name` without a valid frame before the receiver
        reacts (SAFE_STOP for DriveCommand); 0 = no watchdog defined in the DBC."""
        return int(self.attribute(name, "WatchdogCycles"))

    def signal_names(self, name: str) -> tuple[str, ...]:
        """The payload signals of a message (what `encode` takes), without CRC and counter."""
        return self._spec(name).payload

    def _signal(self, signal: str) -> DbcSignal:
        try:
            return self._signals[signal]
        except KeyError:
            raise KeyError(f"no signal {signal!r} in {self.path.name}") from None

    def limits(self, signal: str) -> tuple[float, float]:
        """The DBC [min, max] of a signal, physical units."""
        sig = self._signal(signal)
        return sig.minimum, sig.maximum

    def clip(self, signal: str, value: float) -> float:
        """`value` clamped to the signal's DBC [min, max] (for senders whose source may exceed the
        range, e.g. a measured yaw rate in a spin); NaN stays NaN, so `encode` still refuses it."""
        lo, hi = self.limits(signal)
        return value if value != value else min(max(value, lo), hi)

    def unit(self, signal: str) -> str:
        return self._signal(signal).unit or ""

    def scale(self, signal: str) -> float:  # the physical value of one raw step
        return self._signal(signal).scale

    def choices(self, signal: str) -> dict[int, str]:
        """A signal's value table as {value: name} (empty if it has none)."""
        sig = self._signal(signal)
        return {int(k): str(v) for k, v in (sig.choices or {}).items()}

    def choice_name(self, signal: str, value: int) -> str | None:
        """The value-table name of `value` (None if the table has no such entry)."""
        return self.choices(signal).get(int(value))

    def is_integer(self, signal: str) -> bool:  # whole numbers (scale 1, offset 0): counts, cycles, enums
        return self._signal_specs[self._signal(signal).name].integer

    # ------------------------------------------------------------------ raw values (testers of a receiver)
    # physical <-> raw by the DBC's scale and offset (cantools' rounding, no range check), the DBC
    # [min, max] as the raw integers a frame carries, and the frames no valid sender builds

    def raw_limits(self, signal: str) -> tuple[int, int]:
        spec = self._signal_specs[self._signal(signal).name]
        return spec.raw_min, spec.raw_max

    def to_raw(self, signal: str, value: float) -> int:
        return int(self._signal(signal).conversion.scaled_to_raw(value))

    def to_physical(self, signal: str, raw: int) -> int | float:
        return self._signal(signal).conversion.raw_to_scaled(raw, decode_choices=False)

    def encode_raw(self, name: str, raw: Mapping[str, int], counter: int, *, data_id: int | None = None) -> can.Message:
        """A frame no valid sender builds, for testing a receiver (`python -m bench ecu-check`): every
        payload signal as a raw integer (its bit width enforced, not the DBC range), counter 0..15, and
        the CRC right for `data_id` (default the message's own). Raises `EncodeError`."""
        spec = self._by_name.get(name) if isinstance(name, str) else None
        if spec is None:
            raise EncodeError(f"no message {name!r} in {self.path.name}")
        if set(raw) != set(spec.payload):
            raise EncodeError(f"{name}: raw values for exactly {', '.join(spec.payload)}, "
                              f"got {', '.join(map(str, raw)) or 'none'}")
        values = {spec.counter_signal: counter, **raw}
        for sig_name, value in values.items():
            lo, hi = _bit_range(spec.message.get_signal_by_name(sig_name))
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
                raise EncodeError(f"{name}.{sig_name}: raw {value!r} is not an integer {lo}..{hi}", sig_name, value)
        if data_id is not None and (isinstance(data_id, bool) or not isinstance(data_id, numbers.Integral)
                                    or not 0 <= data_id <= 0xFFFF):
            raise EncodeError(f"{name}: data ID must be 0..0xFFFF, got {data_id!r}")
        data = bytearray(spec.message.encode({**values, spec.crc_signal: 0}, scaling=False, strict=False))
        data[spec.crc_byte] = e2e_crc(spec.data_id if data_id is None else data_id, bytes(data), spec.crc_byte)
        return can.Message(arbitration_id=spec.message.frame_id, is_extended_id=False, dlc=FRAME_LENGTH,
                           data=bytes(data))

    # ------------------------------------------------------------------ encode

    def encode(self, name: str, signals: Mapping[str, Any], counter: int) -> can.Message:
        """One 8-byte standard frame of message `name`: `signals` checked against the DBC's ranges,
        packed by cantools with the E2E counter, then the CRC over the data ID and payload filled in."""
        spec = self._by_name.get(name) if type(name) is str else None
        if (spec is not None and type(signals) is dict and type(counter) is int and 0 <= counter < COUNTER_MODULUS
                and len(signals) == len(spec.payload)):
            # The common case, checked the same as below but without its error reporting: plain
            # floats and ints, every payload signal given, each in range (NaN and inf are not).
            data: dict[str, int | float] = {}
            for sig_name, lo, hi, integer in spec.encode_checks:
                value = signals.get(sig_name)
                kind = type(value)
                if kind is not float and kind is not int or not lo <= value <= hi:
                    break
                if integer:
                    if value != int(value):
                        break
                    data[sig_name] = int(value)
                else:
                    data[sig_name] = float(value)
            else:
                data[spec.counter_signal] = counter
                data[spec.crc_signal] = 0
                return self._pack(spec, data)
        return self._encode_checked(name, signals, counter)

    def _encode_checked(self, name: str, signals: Mapping[str, Any], counter: int) -> can.Message:
        """`encode` for any input: every check with the error that names what is wrong."""
        try:
            spec = self._by_name[name]
        except (KeyError, TypeError):
            raise EncodeError(f"no message {name!r} in {self.path.name}") from None
        if not isinstance(signals, Mapping):
            raise EncodeError(f"{name}: signals must be a mapping of signal name to value, "
                              f"got {type(signals).__name__}")
        given = set(signals)
        for e2e_signal in (spec.crc_signal, spec.counter_signal):
            if e2e_signal in given:
                raise EncodeError(f"{name}: {e2e_signal} is set by the codec, not by the caller", e2e_signal,
                                  signals[e2e_signal])
        unknown = sorted(map(str, given - set(spec.payload)))
        if unknown:
            raise EncodeError(f"{name}: unknown signal(s) {', '.join(unknown)} "
                              f"(signals: {', '.join(spec.payload)})", unknown[0], signals[unknown[0]])
        missing = [s for s in spec.payload if s not in given]
        if missing:
            raise EncodeError(f"{name}: missing signal(s) {', '.join(missing)}", missing[0])
        if (isinstance(counter, bool) or not isinstance(counter, numbers.Integral)
                or not 0 <= counter < COUNTER_MODULUS):
            raise EncodeError(f"{name}: E2E counter must be an integer 0..14, got {counter!r}",
                              spec.counter_signal, counter)
        data: dict[str, int | float] = {}
        for sig_name in spec.payload:
            data[sig_name] = self._checked_value(name, spec.specs[sig_name], signals[sig_name])
        data[spec.counter_signal] = int(counter)
        data[spec.crc_signal] = 0
        return self._pack(spec, data)

    @staticmethod
    def _pack(spec: _MessageSpec, data: dict[str, int | float]) -> can.Message:
        name, msg = spec.message.name, spec.message
        try:
            # Packed once, without cantools' own range checks: the checks above are the DBC's ranges
            # with cantools' tolerance, and every range fits its bits (checked when the DBC loads).
            payload = bytearray(msg.encode(data, strict=False))
        except cantools.database.EncodeError as e:  # the checks above should have caught it
            raise EncodeError(f"{name}: {e}") from e
        payload[spec.crc_byte] = e2e_crc(spec.data_id, payload, spec.crc_byte)  # a whole byte (checked at load)
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, dlc=FRAME_LENGTH,
                           data=payload)

    @staticmethod
    def _checked_value(name: str, spec: _SignalSpec, value: Any) -> int | float:
        sig = spec.signal
        label = f"{name}.{sig.name}"
        if not isinstance(value, numbers.Real):
            raise EncodeError(f"{label}: expected a number, got {value!r}", sig.name, value)
        if not math.isfinite(value):
            raise EncodeError(f"{label}: {value!r} is not finite", sig.name, value)
        if spec.integer:
            if value != int(value):
                raise EncodeError(f"{label}: {value!r} is not an integer", sig.name, value)
            value = int(value)
        else:
            value = float(value)
        tolerance = abs(sig.scale) * 1e-6  # cantools' own tolerance for range checks
        if not sig.minimum - tolerance <= value <= sig.maximum + tolerance:
            unit = f" {sig.unit}" if sig.unit else ""
            raise EncodeError(f"{label}: {value!r}{unit} outside the DBC range "
                              f"[{sig.minimum}, {sig.maximum}]{unit}", sig.name, value)
        return value

    # ------------------------------------------------------------------ decode

    def decode(self, msg: can.Message, *, check_crc: bool = True) -> Decoded:
        """Decode and check one received frame; raises only `FrameRejected`.

        With ``check_crc=False`` a CRC mismatch is reported as ``crc_ok=False`` instead of raising
        (for logs and diagnostics); everything else is checked the same."""
        frame_id = getattr(msg, "arbitration_id", None)
        try:
            return self._decode(msg, check_crc)
        except FrameRejected:
            raise
        except Exception as e:  # never let anything else out: the receiver must not crash
            raise FrameRejected(RejectReason.DECODE_ERROR, f"{type(e).__name__}: {e}",
                                frame_id if isinstance(frame_id, int) else None) from e

    def _decode(self, msg: can.Message, check_crc: bool) -> Decoded:
        frame_id = msg.arbitration_id
        if msg.is_error_frame:
            raise FrameRejected(RejectReason.DECODE_ERROR, "error frame", frame_id)
        if msg.is_extended_id:
            raise FrameRejected(RejectReason.UNKNOWN_ID, f"extended identifier 0x{frame_id:08X}", frame_id)
        spec = self._by_id.get(frame_id)
        if spec is None:
            raise FrameRejected(RejectReason.UNKNOWN_ID, f"identifier 0x{frame_id:03X} not in the DBC", frame_id)
        name = spec.message.name
        if msg.is_remote_frame:
            raise FrameRejected(RejectReason.DECODE_ERROR, f"{name}: remote frame, no data", frame_id)
        if msg.is_fd:
            raise FrameRejected(RejectReason.DECODE_ERROR, f"{name}: CAN FD frame, the DBC defines classic CAN",
                                frame_id)
        data = bytes(msg.data if msg.data is not None else b"")
        if msg.dlc != FRAME_LENGTH or len(data) != FRAME_LENGTH:
            raise FrameRejected(RejectReason.WRONG_DLC,
                                f"{name}: DLC {msg.dlc} with {len(data)} data bytes, expected {FRAME_LENGTH}",
                                frame_id)
        expected = e2e_crc(spec.data_id, data, spec.crc_byte)
        crc_ok = data[spec.crc_byte] == expected
        if check_crc and not crc_ok:
            raise FrameRejected(RejectReason.CRC_ERROR,
                                f"{name}: CRC 0x{data[spec.crc_byte]:02X}, expected 0x{expected:02X} "
                                f"for data ID 0x{spec.data_id:04X}", frame_id)
        try:
            raw = spec.message.decode(data, decode_choices=False, scaling=False)
        except Exception as e:
            raise FrameRejected(RejectReason.DECODE_ERROR, f"{name}: {e}", frame_id) from e
        signals = {}
        for sig_name, raw_min, raw_max, to_physical in spec.decode_steps:
            r = raw[sig_name]
            if not raw_min <= r <= raw_max:
                self._out_of_range(spec, sig_name, r, frame_id)
            if to_physical is not None:
                signals[sig_name] = to_physical(r, False)
        return Decoded(name=name, signals=signals, counter=int(raw[spec.counter_signal]), crc_ok=crc_ok)

    @staticmethod
    def _out_of_range(spec: _MessageSpec, sig_name: str, r: int, frame_id: int) -> None:
        sig = spec.specs[sig_name].signal
        value = sig.conversion.raw_to_scaled(r, decode_choices=False)
        unit = f" {sig.unit}" if sig.unit else ""
        raise FrameRejected(RejectReason.OUT_OF_RANGE,
                            f"{spec.message.name}.{sig_name}: {value:g}{unit} (raw {r}) outside the DBC range "
                            f"[{sig.minimum}, {sig.maximum}]{unit}", frame_id)


def load_codec(path: str | Path | None = None, *, receives: NodeUse = {}, sends: NodeUse = {}) -> Codec:
    """The DBC at `path` (None: the bench's own) for an entry point, checked for what its node uses
    (`Codec.require`). Raises only `DbcError`, whose text names the file and, where known, the line:
    a command line prints it as one line and exits 2 (`python -m can_dbc.generate_c`,
    `python -m bench.ecu.emulator --dbc`)."""
    codec = Codec(DEFAULT_DBC_PATH if path is None else path)
    codec.require(receives, sends)
    return codec
