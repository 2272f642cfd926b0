"""The ECU regression check (`python -m bench replay check LOG`): a fresh ECU against a captured log.

Every frame in the log that the actuator ECU did not send itself (the DBC's senders say which
messages are the ECU's: ActuatorCommand and EcuStatus; everything else is what it heard on the
bus: DriveCommand, VehicleState, EcuControl, and any stray or broken frame) is fed in log order to
a fresh `ActuatorEcu` in lockstep, ticked after each accepted VehicleState exactly as the emulator
process does (`bench.ecu.emulator.serve`). What it sends is compared with the logged
ActuatorCommand and EcuStatus frames, frame by frame in order (identifier and data bytes;
timestamps ignored). Lockstep is deterministic, so a fresh log gives zero differences; a frame
altered in the log shows as differences starting at the first affected ECU frame.

Only a lockstep log can be compared: in real time the ECU ticked on its own clock, not once per
VehicleState, and the log's frames are stamped in receive time. Such a log is refused
(`ReplayError`, one line): the run's config.json beside the log says its clock, else the log's
timestamps do (bus time or not: `bench.bus.bus_time.bus_time_share`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import can

from can_dbc.codec import Codec, FrameRejected

from bench.bus.bus_time import bus_time_share
from bench.bus.can_log import ReplayError, frame_text, load_log, same_frame

from .logic import ActuatorEcu, EcuConfig

ECU_NODE = "ACTUATOR_ECU"  # the DBC node whose frames are compared (the emulator or a real ECU)
SHOW = 10  # differences listed in the human-readable report
RESYNC = 4  # frames skipped at most on one side to re-pair the streams after a missing frame
# A lockstep log has all its frames in bus time but the few altered by hand; in real time the
# ECU's frames follow its own timer (never bus time) and the bench's its wall-clock cycles.
LOCKSTEP_SHARE = 0.9



def rounded(v: Any) -> Any:
    return round(v, 6) if isinstance(v, float) else v


def _decoded(codec: Codec, msg: can.Message) -> tuple[str | None, dict[str, Any], str]:
    """(name, signals incl. counter and crc_ok, problem) of a frame, CRC not enforced."""
    try:
        d = codec.decode(msg, check_crc=False)
    except FrameRejected as exc:
        name = codec.name_of(msg.arbitration_id) if _known_id(codec, msg) else None
        return name, {}, str(exc)
    signals = {k: rounded(v) for k, v in d.signals.items()}
    signals["counter"] = d.counter
    signals["crc_ok"] = d.crc_ok
    return d.name, signals, "" if d.crc_ok else "CRC does not match"


def _known_id(codec: Codec, msg: can.Message) -> bool:
    return not msg.is_extended_id and codec.name_of(msg.arbitration_id) is not None


def signal_differences(a: dict[str, Any], b: dict[str, Any]) -> dict[str, list[Any]]:
    return {k: [a.get(k), b.get(k)] for k in dict.fromkeys([*a, *b]) if a.get(k) != b.get(k)}


def _ecu_frame_ids(codec: Codec) -> dict[int, str]:
    """Identifier -> message name of every message the ECU node sends, from the DBC's senders."""
    nodes = {n.name for n in codec.db.nodes}
    if ECU_NODE not in nodes:
        raise ReplayError(f"{codec.path}: the DBC has no node {ECU_NODE} (nodes: {', '.join(sorted(nodes))})")
    out = {m.frame_id: m.name for m in codec.db.messages if ECU_NODE in m.senders}
    if not out:
        raise ReplayError(f"{codec.path}: no message of the DBC is sent by {ECU_NODE}")
    return out


def not_lockstep(path: Path, messages: Sequence[can.Message], codec: Codec) -> str | None:
    """Why the log at `path` was not captured in lockstep (None: it was): its run's config.json
    (beside it) says `clock`, else its timestamps say whether they are bus time."""
    config = path.parent / "config.json"
    try:
        clock = json.loads(config.read_text(encoding="utf-8"))["run"]["clock"]
    except (OSError, ValueError, KeyError, TypeError):  # no run folder, or not a run's config: the log decides
        clock = None
    if clock in ("lockstep", "realtime"):
        return None if clock == "lockstep" else f"its run's {config} says clock realtime"
    share = bus_time_share(list(messages), codec)
    if share >= LOCKSTEP_SHARE:
        return None
    return f"its timestamps are receive times: only {share:.0%} of its frames are stamped in bus time"


# ----------------------------------------------------------------------------- (b) ECU regression check


@dataclass
class FrameDifference:
    """One ECU frame that differs: the logged one (expected) against the fresh ECU's (got)."""

    position: int  # n-th ECU frame of the log (0-based), paired with the fresh ECU's ecu_position-th
    ecu_position: int
    log_index: int  # index of the logged frame among all frames of the log (0-based)
    line: int | None  # its line in a candump .log
    name: str | None  # message of the logged frame
    expected: str  # logged frame, candump style
    got: str  # the fresh ECU's frame
    got_name: str | None
    signals: dict[str, list[Any]]  # decoded signals that differ: name -> [expected, got]
    note: str = ""  # e.g. the logged frame's CRC is wrong
    answer_to: int | None = None  # log index of the VehicleState the fresh ECU answered with it
    answer_to_line: int | None = None


@dataclass
class OneSidedFrame:
    side: str  # "log": in the log, not sent by the fresh ECU; "ecu": sent by it, not in the log
    position: int  # n-th ECU frame of its side (0-based)
    name: str | None
    frame: str
    log_index: int  # "log": the frame's index in the log; "ecu": that of the VehicleState it answered
    line: int | None


@dataclass
class EcuCheckReport:
    log: str
    frames_in_log: int
    fed: dict[str, int]  # frames fed to the fresh ECU, by message ("other" for ids not in the DBC)
    accepted: dict[str, int]  # of those, accepted by the ECU, by message
    ticks: int
    logged_ecu_frames: dict[str, int]  # ECU frames in the log, by message
    produced_ecu_frames: dict[str, int]  # frames the fresh ECU sent, by message
    compared: int  # frame pairs compared
    differences: list[FrameDifference] = field(default_factory=list)
    only_in_log: list[OneSidedFrame] = field(default_factory=list)
    only_from_ecu: list[OneSidedFrame] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return not (self.differences or self.only_in_log or self.only_from_ecu)

    @property
    def first_difference(self) -> FrameDifference | OneSidedFrame | None:
        """The first affected ECU frame, in log order (a frame only the fresh ECU sent counts as
        right after the VehicleState it answered)."""
        found = [*self.differences[:1], *self.only_in_log[:1], *self.only_from_ecu[:1]]
        return min(found, key=lambda d: d.log_index + (0.5 if isinstance(d, OneSidedFrame) and d.side == "ecu"
                                                          else 0.0)) if found else None

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        first = self.first_difference
        data["identical"] = self.identical
        data["first_difference"] = dataclasses.asdict(first) if first is not None else None
        return data

    def format(self, show: int = SHOW) -> str:
        fed = ", ".join(f"{k} {v}" for k, v in self.fed.items())
        logged = ", ".join(f"{k} {v}" for k, v in self.logged_ecu_frames.items()) or "none"
        lines = [f"check    {self.log}: {self.frames_in_log} frames",
                 f"fed      {sum(self.fed.values())} frames to a fresh ECU in lockstep ({fed}); {self.ticks} ticks",
                 f"compared {self.compared} ECU frames in order (logged: {logged})"]
        if self.identical:
            lines.append("result   IDENTICAL: every ECU frame in the log is what a fresh ECU sends")
            return "\n".join(lines)
        first = self.first_difference
        where = f"line {first.line}" if first.line is not None else f"frame #{first.log_index}"
        if isinstance(first, OneSidedFrame) and first.side == "ecu":
            where = f"missing from the log after {where} (the VehicleState it answers)"
        else:
            where = f"at {where}"
        lines.append(f"result   DIFFERENT: {len(self.differences)} frames differ, {len(self.only_in_log)} only in the "
                     f"log, {len(self.only_from_ecu)} only from the ECU; first affected: {first.name} {where}")
        for d in self.differences[:show]:
            at = f"line {d.line}" if d.line is not None else f"#{d.log_index}"
            sig = ", ".join(f"{k} {a} -> {b}" for k, a, b in ((k, *v) for k, v in d.signals.items()))
            what = d.name if d.name == d.got_name else f"{d.name} -> {d.got_name}"
            lines.append(f"  {at:>10}  {what:<15}  log {d.expected}  ecu {d.got}  {sig}"
                         + (f"  ({d.note})" if d.note else ""))
        if len(self.differences) > show:
            lines.append(f"  ... {len(self.differences) - show} more differences (--json lists all)")
        for label, items in (("only in log", self.only_in_log), ("only from ECU", self.only_from_ecu)):
            for o in items[:show]:
                at = f"line {o.line}" if o.line is not None else f"#{o.log_index}"
                ref = "" if o.side == "log" else " (answering the VehicleState at "
                lines.append(f"  {label}: {o.name} {o.frame}" + (f" at {at}" if o.side == "log" else f"{ref}{at})"))
            if len(items) > show:
                lines.append(f"  ... {len(items) - show} more {label}")
        return "\n".join(lines)


def _align(logged: Sequence[can.Message], produced: Sequence[can.Message],
           lookahead: int = RESYNC) -> Iterator[tuple[str, int | None, int | None]]:
    """Pair the two ECU frame streams in order: ("same" | "differ", i, j), ("log", i, None) for a
    frame only in the log, ("ecu", None, j) for one only the fresh ECU sent.

    Frame by frame, except where a frame is missing on one side (a capture that lost one, a
    duplicated frame): if skipping up to `lookahead` frames on one side makes the next two pairs
    identical, the skipped frames are one-sided and the pairing resumes after them. Two
    consecutive frames of one message never coincide (their E2E counters differ), so an identical
    pair after a skip is no accident."""
    i = j = 0

    def same(a: int, b: int) -> bool:
        return a < len(logged) and b < len(produced) and same_frame(logged[a], produced[b])

    while i < len(logged) and j < len(produced):
        if same(i, j):
            yield "same", i, j
            i, j = i + 1, j + 1
            continue
        for skip in range(1, lookahead + 1):
            if same(i + skip, j) and same(i + skip + 1, j + 1):
                for k in range(i, i + skip):
                    yield "log", k, None
                i += skip
                break
            if same(i, j + skip) and same(i + 1, j + skip + 1):
                for k in range(j, j + skip):
                    yield "ecu", None, k
                j += skip
                break
        else:
            yield "differ", i, j
            i, j = i + 1, j + 1
    for k in range(i, len(logged)):
        yield "log", k, None
    for k in range(j, len(produced)):
        yield "ecu", None, k


def check_ecu(log_path: str | Path, codec: Codec | None = None, ecu_config: EcuConfig | None = None) -> EcuCheckReport:
    """(b): feed the log's bus traffic to a fresh lockstep ECU and compare its frames with the logged ones.

    Raises `ReplayError` for a log that cannot be read (file:line) or holds nothing to compare."""
    codec = codec or Codec()
    path, messages, lines = load_log(log_path)
    ecu_ids = _ecu_frame_ids(codec)
    ecu = ActuatorEcu(codec, ecu_config or EcuConfig.from_dbc(codec), lockstep=True)

    expected: list[tuple[int, can.Message]] = []  # (log index, frame)
    produced: list[tuple[int, can.Message]] = []  # (log index of the VehicleState answered, frame)
    # What the ECU consumes, by the DBC: messages not its own with a signal it receives (listed even at 0).
    fed: dict[str, int] = {m.name: 0 for m in codec.db.messages
                           if ECU_NODE not in m.senders and any(ECU_NODE in s.receivers for s in m.signals)}
    ticks = 0
    for i, msg in enumerate(messages):
        if not msg.is_error_frame and msg.arbitration_id in ecu_ids:
            expected.append((i, msg))
            continue
        # Everything else on the bus reaches the ECU, as in the emulator (which counts what it rejects).
        name = codec.name_of(msg.arbitration_id) if _known_id(codec, msg) and not msg.is_error_frame else "other"
        fed[name] = fed.get(name, 0) + 1
        if ecu.receive(msg) == "VehicleState":  # lockstep: one tick per accepted VehicleState
            for out in ecu.tick():
                produced.append((i, out))
            ticks += 1
    if not fed.get("VehicleState"):
        raise ReplayError(f"{path}: no VehicleState frame in the log: nothing for an ECU to answer")
    if not expected:
        raise ReplayError(f"{path}: no frame of {ECU_NODE} ({', '.join(ecu_ids.values())}) in the log")
    if (why := not_lockstep(path, messages, codec)) is not None:
        raise ReplayError(f"{path}: cannot compare: a real-time log ({why}); its ECU ticked on its own clock, "
                          f"not once per VehicleState, so a lockstep ECU cannot repeat it frame by frame: check "
                          f"a lockstep run's log (`bench run`, --clock lockstep, the default)")

    def by_name(frames: Sequence[tuple[int, can.Message]]) -> dict[str, int]:
        counts: dict[str, int] = {}
        for _, m in frames:
            counts[ecu_ids.get(m.arbitration_id, "?")] = counts.get(ecu_ids.get(m.arbitration_id, "?"), 0) + 1
        return counts

    report = EcuCheckReport(log=str(path), frames_in_log=len(messages), fed=fed,
                            accepted={k: v for k, v in ecu.accepted.items()}, ticks=ticks,
                            logged_ecu_frames=by_name(expected), produced_ecu_frames=by_name(produced), compared=0)
    for kind, i, j in _align([m for _, m in expected], [m for _, m in produced]):
        if kind == "log":
            li, want = expected[i]
            report.only_in_log.append(OneSidedFrame("log", i, ecu_ids.get(want.arbitration_id), frame_text(want),
                                                    li, lines[li]))
            continue
        if kind == "ecu":
            vi, got = produced[j]
            report.only_from_ecu.append(OneSidedFrame("ecu", j, ecu_ids.get(got.arbitration_id), frame_text(got),
                                                      vi, lines[vi]))
            continue
        report.compared += 1
        if kind == "same":
            continue
        (li, want), (vi, got) = expected[i], produced[j]
        want_name, want_sig, problem = _decoded(codec, want)
        got_name, got_sig, _ = _decoded(codec, got)
        report.differences.append(FrameDifference(
            position=i, ecu_position=j, log_index=li, line=lines[li], name=want_name, expected=frame_text(want),
            got=frame_text(got), got_name=got_name, signals=signal_differences(want_sig, got_sig),
            note=f"logged frame: {problem}" if problem else "", answer_to=vi, answer_to_line=lines[vi]))
    return report


