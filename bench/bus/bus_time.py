"""Bus time: the timestamps of a lockstep log, from the plant cycle the bus itself carries.

In lockstep the bench runs as fast as the CPU allows, so the wall clock at which the capture
receives a frame says nothing of when the frame belongs on a real bus: a 13 s drive passes in
3 s. The bus carries its own clock, though: every VehicleState names its plant cycle (10 ms,
the DBC's cycle time). `LockstepStamps` stamps each frame with that time:

    stamp = anchor + (cycle - first cycle + 1) x cycle time + rank of the frame's identifier x STEP

- `anchor`: the wall time the capture received its first frame (the run's start), so a log still
  reads as a date; `first cycle` is the first VehicleState's cycle (0 from a fresh run), one cycle
  time after the anchor; frames before it (the pilot's first DriveCommand) are at the anchor;
- the cycle is the last VehicleState's, unwrapped from its 8 bits; only a frame that decodes with
  a good CRC moves it (a broken or foreign frame does not), and only forward by less than half
  the counter's range (a late repeat of an old cycle does not move it back);
- within a cycle, frames are ordered by a fixed rank of their identifier (STEP = 10 us each), the
  order in which a lockstep cycle sends them: the VehicleState, the ECU's answer (EcuStatus when
  due, ActuatorCommand), then what the bench sends at the start of the next cycle (RouteStatus,
  EcuControl, DriveCommand), so every message keeps exactly its cycle time from one cycle to the
  next (the pilot's DriveCommand is 20 ms after the previous one); a second frame of one
  identifier in a cycle (a repeat, a fault insertion's duplicate) gets 1 us more per repeat;
- a stamp is never before the previous frame's (log order is arrival order, and log writers
  clamp a stamp that goes back): a frame out of that order (another node's) is stamped 1 us after
  the frame before it;

Pure: frames in, timestamps out; the capture process uses it with `--clock lockstep`.
`bus_time_share` tells a log stamped so from one stamped in receive time (a real-time run's).
"""

from __future__ import annotations

import can

from can_dbc import messages as dbc
from can_dbc.codec import Codec, FrameRejected

BUS_TIME_TOLERANCE_S = 5e-6  # a .log keeps microseconds; an .asc's or a .blf's own rounding is finer
STEP_S = 10e-6  # between the identifiers' ranks within a cycle
REPEAT_S = 1e-6  # a second frame of one identifier within a cycle
HALF_RANGE = dbc.CYCLE_MODULUS // 2


class LockstepStamps:
    """Timestamps in bus time for the frames of a lockstep bus, in the order they arrive."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.cycle_s = codec.cycle_time_s(dbc.VehicleState.NAME)
        self._vs_id = codec.frame_id(dbc.VehicleState.NAME)
        # The order of a lockstep cycle: the plant's VehicleState, the ECU's answer (EcuStatus when
        # due, then ActuatorCommand), then what the bench sends at the start of the next cycle.
        order = [dbc.VehicleState, dbc.EcuStatus, dbc.ActuatorCommand, dbc.RouteStatus, dbc.EcuControl,
                 dbc.DriveCommand]
        self._rank = {codec.frame_id(m.NAME): i for i, m in enumerate(order)}
        self._other_rank = len(order)
        self.anchor: float | None = None  # wall time of the first frame
        self._first: int | None = None  # its unwrapped cycle
        self._cycle: int | None = None  # unwrapped cycle of the last VehicleState
        self._last8: int | None = None
        self._seen: dict[int, int] = {}  # identifier -> frames of it in this cycle
        self._last: float | None = None  # the previous stamp

    @property
    def cycles(self) -> int | None:
        """Plant cycles since the first VehicleState (None before it)."""
        return None if self._cycle is None else self._cycle - self._first

    def _advance(self, msg: can.Message) -> bool:
        """Move the clock to a good VehicleState's cycle; True if it is a new cycle."""
        if msg.arbitration_id != self._vs_id or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return False
        try:
            cycle8 = dbc.VehicleState.from_decoded(self.codec.decode(msg)).cycle
        except (FrameRejected, ValueError, TypeError):
            return False
        if self._last8 is None:
            self._first = self._cycle = cycle8
            self._last8 = cycle8
            return True
        step = (cycle8 - self._last8) % dbc.CYCLE_MODULUS
        if step == 0 or step >= HALF_RANGE:
            return False  # the same cycle again (a repeat), or an old one
        self._cycle += step
        self._last8 = cycle8
        return True

    def stamp(self, msg: can.Message) -> float:
        """The bus-time timestamp of the next frame."""
        if self.anchor is None:
            self.anchor = float(msg.timestamp)
        if self._advance(msg):
            self._seen = {}
        key = -1 if msg.is_extended_id or msg.is_error_frame else msg.arbitration_id
        repeat = self._seen.get(key, 0)
        self._seen[key] = repeat + 1
        offset = self._rank.get(key, self._other_rank) * STEP_S + repeat * REPEAT_S
        cycles = 0 if self._cycle is None else self._cycle - self._first + 1
        stamp = self.anchor + cycles * self.cycle_s + offset
        if self._last is not None and stamp < self._last + REPEAT_S / 2:
            stamp = self._last + REPEAT_S
        self._last = stamp
        return stamp

    def run_time(self, stamp: float) -> float | None:
        """The run time (plant cycles x cycle time from the first VehicleState) of a stamp."""
        if self.anchor is None:
            return None
        return stamp - self.anchor - self.cycle_s


def bus_time_share(messages: list[can.Message], codec: Codec) -> float:
    """The share of a log's frames (in log order) whose timestamps are bus time: `LockstepStamps`'
    stamps of the same frames, up to one constant shift (the log's first stamp is not the anchor,
    an .asc counts from its start), within BUS_TIME_TOLERANCE_S. A lockstep log: all or nearly all
    (a frame altered by hand moves a few); a real-time log (receive times, jitter of tens of us
    and more): next to none. 0.0 for no frames."""
    stamps = LockstepStamps(codec)
    offsets = sorted(float(m.timestamp) - stamps.stamp(m) for m in messages)
    if not offsets:
        return 0.0
    shift = offsets[len(offsets) // 2]
    return sum(abs(o - shift) <= BUS_TIME_TOLERANCE_S for o in offsets) / len(offsets)
