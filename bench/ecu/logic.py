"""The actuator ECU's logic, pure: frames in, frames out. The emulator process wraps it in a bus.

What a real actuator ECU on this bus must do, and what this one does:
- decode every frame through the DBC (`can_dbc.codec`); count every rejected frame by reason
  (unknown id, wrong DLC, CRC or data ID, repeated counter, counter jump, out-of-range value,
  undecodable); every check comes before any use of the frame, and a rejected frame changes
  nothing but what `REJECT_MAY_CHANGE` names (not the lockstep clock, not the measured state);
- E2E-check every frame it takes (AUTOSAR E2E Profile 11: CRC over the data ID and payload,
  counter, `can_dbc.e2e`) and use DriveCommand's data only while the validity state machine says
  VALID;
- count a frame under its own identifiers (ActuatorCommand, EcuStatus) that it did not send as
  ID_CONFLICT: another node uses them. Its own frames looped back by an interface are told apart
  by an exact match with one of its last ECHO_WINDOW frames sent (SocketCAN and the host-local bus
  do not loop them back; python-can has no interface-independent "sent by me" flag: SocketCAN
  marks every frame of the host as not received);
- each tick (the ActuatorCommand cycle, 10 ms): turn the latest valid DriveCommand into wheel
  speed and servo targets with the acceleration, braking and steering-rate limits
  (`bench.ecu.low_level`), starting from the measured speed and steering angle (clipped to the
  car's range) when it becomes active; send ActuatorCommand (echoing the VehicleState cycle),
  and every 100 ms EcuStatus;
- watchdog: no valid DriveCommand for `watchdog_cycles` DriveCommand cycles -> SAFE_STOP: brake
  to standstill, wheels straight, until DriveCommands are valid again AND the pilot re-arms it
  with EcuControl.ArmRequest;
- states: INIT (no valid command yet: hold still) -> ACTIVE -> SAFE_STOP; FAULT is for a VehicleState
  that stopped arriving in real-time mode (the ECU cannot control what it cannot measure);
  FAULT acts like SAFE_STOP and is re-armed the same way once VehicleState is back.

Time: in lockstep the ECU keeps its own clock from the VehicleState cycle numbers (cycle x 10 ms,
unwrapped from the 8-bit counter), so the watchdog counts plant cycles and the whole exchange is
deterministic, whether the ECU runs in this process or in the emulator process; in real time the
caller passes the wall clock as `now`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import can

from can_dbc import messages as dbc
from can_dbc.codec import Codec, DbcError, EcuState, FaultFlag, FrameRejected, NodeUse, RejectReason, reject_reason_for
from can_dbc.e2e import E2EChecker, E2EStatus, E2EValidity, RollingCounter
from selector.behaviors import Behavior
from selector.command import DriveCommand

from .low_level import ActuatorLimits, LowLevelState, low_level_step


# What a frame that fails a check may change, and why (everything else stays as it was):
# - `rejects`, `fault_flags`: the diagnostics that report it (EcuStatus); they steer nothing;
# - `_checkers[its message]`: Profile 11's counter check resynchronises on a counter jump
#   (WRONG_SEQUENCE), so the next in-sequence frame is OK again;
# - `_drive_validity`, `_drive_frame_seen` (DriveCommand only): every DriveCommand reception's
#   status is an input of the E2E validity state machine (an ERROR or WRONG_SEQUENCE makes the data
#   INVALID, a REPEATED counts as no new data, as a cycle without a frame would); these decide only
#   whether later frames are usable, never what the car is told now.
REJECT_MAY_CHANGE = ("rejects", "fault_flags", "_checkers", "_drive_validity", "_drive_frame_seen")
ECHO_WINDOW = 256  # own frames remembered to recognise their loop-back (2.3 s of output in real time)


def _frame_key(msg: can.Message) -> tuple:
    """What makes two frames the same frame on the bus."""
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_fd, msg.dlc, bytes(msg.data or b""))


@dataclass(frozen=True)
class EcuConfig:
    watchdog_cycles: int  # DriveCommand cycles without a valid frame before SAFE_STOP
    drive_cycle_s: float  # DriveCommand cycle (DBC)
    tick_s: float  # ActuatorCommand cycle (DBC)
    status_cycle_s: float  # EcuStatus cycle (DBC)
    vehicle_state_timeout_s: float = 0.05  # real time only
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)

    @classmethod
    def from_dbc(cls, codec: Codec, **overrides) -> EcuConfig:
        """The DBC's cycle times and watchdog (a `DbcError` naming the line if the DBC has none the
        ECU can run on), then `overrides` (a `ValueError` if out of range)."""
        def attribute(name: str, attr: str, value):
            if name not in codec.message_names():
                raise DbcError(codec.path, f"no message {name} (the ECU uses it)")
            try:
                return value(name)
            except KeyError:
                raise codec.dbc_error(f"message {name}: attribute {attr} is not defined", name) from None

        cycles = {}
        for key, name in (("drive_cycle_s", dbc.DriveCommand.NAME), ("tick_s", dbc.ActuatorCommand.NAME),
                          ("status_cycle_s", dbc.EcuStatus.NAME)):
            cycles[key] = attribute(name, "GenMsgCycleTime", codec.cycle_time_s)
            if not cycles[key]:
                raise codec.dbc_error(f"message {name}: the ECU needs a GenMsgCycleTime > 0", name,
                                      attribute="GenMsgCycleTime")
        watchdog = attribute(dbc.DriveCommand.NAME, "WatchdogCycles", codec.watchdog_cycles)
        if not 1 <= watchdog <= 5:
            raise codec.dbc_error(f"message DriveCommand: WatchdogCycles must be 1..5 for the ECU, got {watchdog}",
                                  dbc.DriveCommand.NAME, attribute="WatchdogCycles")
        values = dict(watchdog_cycles=watchdog, **cycles)
        values.update(overrides)
        return cls(**values)

    def __post_init__(self) -> None:
        if not 1 <= self.watchdog_cycles <= 5:
            raise ValueError(f"watchdog_cycles must be 1..5, got {self.watchdog_cycles}")


class ActuatorEcu:
    CONSUMED = (dbc.DriveCommand.NAME, dbc.VehicleState.NAME, dbc.EcuControl.NAME)
    # What it uses of the DBC (`can_dbc.load_codec` checks a DBC for it before the emulator starts).
    RECEIVES: NodeUse = dbc.node_use(dbc.DriveCommand, dbc.VehicleState, dbc.EcuControl)
    SENDS: NodeUse = dbc.node_use(dbc.ActuatorCommand, dbc.EcuStatus)

    def __init__(self, codec: Codec, config: EcuConfig, lockstep: bool = True):
        self.codec = codec
        self.config = config
        self.lockstep = lockstep
        self._cycles = 0  # unwrapped VehicleState cycle (lockstep clock)
        self._last_cycle8: int | None = None
        self.state = EcuState.INIT
        self.fault_flags = FaultFlag.NONE
        self.rejects: dict[RejectReason, int] = {r: 0 for r in RejectReason}
        self.accepted: dict[str, int] = {name: 0 for name in self.CONSUMED}
        self._checkers = {name: E2EChecker() for name in self.CONSUMED}
        self._drive_validity = E2EValidity()
        self._command: DriveCommand | None = None
        self._last_valid_drive: float | None = None
        self._drive_frame_seen = False  # a DriveCommand frame (valid or not) since the last drive cycle
        self._next_drive_cycle: float | None = None
        self._arm_requested = False
        self._speed = 0.0
        self._steering = 0.0
        self._last_vehicle_state: float | None = None
        self._vehicle_cycle = 0
        self._low = LowLevelState()
        self._out_counters = {dbc.ActuatorCommand.NAME: RollingCounter(), dbc.EcuStatus.NAME: RollingCounter()}
        self._next_status = 0.0
        self._status_reason = 0
        self._own_ids = {codec.frame_id(dbc.ActuatorCommand.NAME), codec.frame_id(dbc.EcuStatus.NAME)}
        self._sent: deque[tuple] = deque(maxlen=ECHO_WINDOW)  # `_frame_key`s of the last frames sent

    # ------------------------------------------------------------------ receiving

    def _reject(self, reason: RejectReason) -> None:
        self.rejects[reason] += 1
        if reason in (RejectReason.CRC_ERROR, RejectReason.REPEATED, RejectReason.WRONG_SEQUENCE):
            self.fault_flags |= FaultFlag.E2E_ERROR
        elif reason is RejectReason.OUT_OF_RANGE:
            self.fault_flags |= FaultFlag.RANGE_ERROR

    @property
    def lockstep_time(self) -> float:
        return self._cycles * self.config.tick_s

    def _now(self, now: float | None) -> float:
        if self.lockstep or now is None:
            return self.lockstep_time
        return now

    def receive(self, msg: can.Message, now: float | None = None) -> str | None:
        """Take one frame off the bus; the name of the message if it was accepted.

        Every check comes first (decode, E2E counter and CRC, validity); only a frame that passed
        them all may change the ECU's state (REJECT_MAY_CHANGE says what a rejected one may touch).
        In lockstep, the caller ticks the ECU after each accepted VehicleState."""
        if msg.arbitration_id in self._own_ids and not msg.is_error_frame and not msg.is_extended_id:
            try:
                self._sent.remove(_frame_key(msg))  # the oldest identical one: each is looped back once
            except ValueError:
                self._reject(RejectReason.ID_CONFLICT)  # another node sends under our identifiers
            return None
        try:
            decoded = self.codec.decode(msg)
        except FrameRejected as exc:
            self._reject(exc.reason)
            if (msg.arbitration_id == self.codec.frame_id(dbc.DriveCommand.NAME) and not msg.is_extended_id
                    and not msg.is_error_frame and not msg.is_remote_frame):
                # A broken DriveCommand (not a stray extended frame, nor an error frame, whose
                # identifier is an error class: 0x100 is "controller restarted", nor a remote frame,
                # a request for the data that carries none: it made the next valid DriveCommand unusable).
                self._drive_validity.update(E2EStatus.ERROR)
            return None
        name = decoded.name
        if name not in self.CONSUMED:
            return None  # a frame of the bus contract for another node: not ours, not an error
        status = self._checkers[name].check(decoded.counter, decoded.crc_ok)
        usable = True
        if name == dbc.DriveCommand.NAME:
            usable = self._drive_validity.update(status)  # E2E bookkeeping: every reception is an input
            self._drive_frame_seen = True
        reason = reject_reason_for(status)
        if reason is not None:
            self._reject(reason)
            return None
        if not usable:
            return None
        # The frame passed every check: from here on it may change the ECU's state.
        frame = dbc.from_decoded(decoded)
        if isinstance(frame, dbc.VehicleState) and self.lockstep:
            self._advance_clock(frame.cycle)  # first: this frame and the tick after it share its time
        now = self._now(now)
        if isinstance(frame, dbc.DriveCommand):
            self._command = DriveCommand(frame.target_speed, frame.steering_angle, Behavior(frame.behavior),
                                         frame.blend)
            self._last_valid_drive = now
        elif isinstance(frame, dbc.VehicleState):
            self._speed = frame.speed
            self._steering = frame.measured_steering_angle
            self._vehicle_cycle = frame.cycle
            self._last_vehicle_state = now
        elif isinstance(frame, dbc.EcuControl) and frame.arm_request is dbc.ArmRequest.ARM:
            self._arm_requested = True
        self.accepted[name] += 1
        return name

    def _advance_clock(self, cycle8: int) -> None:
        """The lockstep clock from an accepted VehicleState's 8-bit cycle, unwrapped."""
        if self._last_cycle8 is None:
            self._cycles = cycle8
        else:
            self._cycles += (cycle8 - self._last_cycle8) % dbc.CYCLE_MODULUS
        self._last_cycle8 = cycle8

    # ------------------------------------------------------------------ ticking

    def _drive_fresh(self, now: float) -> bool:
        limit = self.config.watchdog_cycles * self.config.drive_cycle_s + 1e-9
        return self._last_valid_drive is not None and now - self._last_valid_drive <= limit

    def _update_state(self, now: float, realtime: bool) -> None:
        fresh = self._drive_fresh(now)
        vs_lost = realtime and (self._last_vehicle_state is None
                                or now - self._last_vehicle_state > self.config.vehicle_state_timeout_s)
        if self.state is EcuState.INIT:
            if fresh and not vs_lost and self._last_vehicle_state is not None:
                self._activate()
        elif self.state is EcuState.ACTIVE:
            if vs_lost:
                self.state = EcuState.FAULT
                self.fault_flags |= FaultFlag.VEHICLE_STATE_TIMEOUT
            elif not fresh:
                self.state = EcuState.SAFE_STOP
                self.fault_flags |= FaultFlag.WATCHDOG
        elif self.state in (EcuState.SAFE_STOP, EcuState.FAULT):
            if self._arm_requested and fresh and not vs_lost:
                self.fault_flags = FaultFlag.NONE
                self._activate()
        self._arm_requested = False  # an arm request counts only for the tick it arrived before

    def _activate(self) -> None:
        self.state = EcuState.ACTIVE
        # Start the ramps from what the car does now, not from a stale target.
        self._low = LowLevelState(max(0.0, self._speed), self._steering)

    def _targets(self) -> tuple[float, float]:
        dt = self.config.tick_s
        if self.state is EcuState.ACTIVE and self._command is not None:
            actuator, self._low = low_level_step(self._command, self._low, self.config.limits, dt)
        else:
            # INIT, SAFE_STOP, FAULT: brake to standstill, wheels straight, within the limits.
            hold = DriveCommand(0.0, 0.0, Behavior.STOP)
            actuator, self._low = low_level_step(hold, self._low, self.config.limits, dt)
        return actuator.wheel_speed, actuator.steering_angle

    def _drive_cycle_bookkeeping(self, now: float) -> None:
        """Once per DriveCommand cycle: a cycle without any DriveCommand frame is NO_DATA for the
        E2E validity (too many in a row make the data invalid, as the watchdog also sees)."""
        if self._next_drive_cycle is None:
            self._next_drive_cycle = now + self.config.drive_cycle_s
            return
        if now + 1e-9 >= self._next_drive_cycle:
            if not self._drive_frame_seen:
                self._drive_validity.update(self._checkers[dbc.DriveCommand.NAME].check_no_data())
            self._drive_frame_seen = False
            self._next_drive_cycle += self.config.drive_cycle_s
            if self._next_drive_cycle <= now + 1e-9:
                # The clock jumped by more than a cycle (a plant restarted with a new cycle count, a
                # stalled machine in real time): take up the cycle from now, instead of catching up
                # one cycle per tick with a NO_DATA each time, which would keep the commands invalid.
                self._next_drive_cycle = now + self.config.drive_cycle_s

    def tick(self, now: float | None = None) -> list[can.Message]:
        """One ActuatorCommand cycle: the frames to send, EcuStatus (when due) before ActuatorCommand."""
        now = self._now(now)
        self._drive_cycle_bookkeeping(now)
        self._update_state(now, realtime=not self.lockstep)
        wheel, steer = self._targets()
        out: list[can.Message] = []
        if now + 1e-9 >= self._next_status:
            out.append(self._status_frame())
            self._next_status = now + self.config.status_cycle_s
        # Rounded to the DBC's steps first (as since the first ECU: the same frames, bit for bit).
        out.append(dbc.ActuatorCommand(ecu_mode=self.state, cycle_echo=self._vehicle_cycle,
                                       wheel_speed_target=round(wheel, 3), steering_servo_target=round(steer, 4))
                   .encode(self.codec, self._out_counters[dbc.ActuatorCommand.NAME].next()))
        self._sent.extend(_frame_key(m) for m in out)
        return out

    def _status_frame(self) -> can.Message:
        reason = RejectReason(self._status_reason)
        self._status_reason = (self._status_reason + 1) % len(RejectReason)
        return dbc.EcuStatus(ecu_state=self.state, fault_flags=self.fault_flags, reject_reason=reason,
                             reject_count=self.rejects[reason] % 2 ** 32,  # wraps, as the DBC says
                             ).encode(self.codec, self._out_counters[dbc.EcuStatus.NAME].next())

    @property
    def command(self) -> DriveCommand | None:
        return self._command
