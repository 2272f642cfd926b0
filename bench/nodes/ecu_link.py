"""The bench's side of the bus: the pilot's and the plant's nodes, and how the bench reaches the ECU.

Every plant cycle (the VehicleState / ActuatorCommand cycle, 10 ms) the bench
  1. sends the pilot's DriveCommand when one is due (every DriveCommand cycle, 20 ms),
  2. sends the plant's VehicleState with the cycle number,
  3. waits for the ActuatorCommand echoing that cycle, and applies it to the plant.
That is lockstep: the plant never steps before the ECU has answered, so a run is deterministic
whatever the machine's load. Two implementations with the same frames:
- `InProcessEcu`: the ECU's logic (`bench.ecu.logic`) called directly, frames encoded and decoded
  through the DBC but no bus: for tests, and for replay's regression check;
- `CanEcu`: frames on a real python-can bus to whatever ECU listens there (the emulator process,
  or a real ECU).
Both raise `EcuLost` when no ActuatorCommand comes back, or no EcuStatus for three of its cycles;
the bench then stops the car. Both give the ECU's reject counts of this run by reason
(`ecu_rejects`, into the run's summary.json): in process the ECU's own (it starts with the run);
on a bus what its EcuStatus reports: from 0 for the emulator the bench started for the run, else
the increase since this run's first report of each reason (an external ECU counts since it
started, earlier sessions on the bus included; its rejects of a reason before that first report,
at most one round of EcuStatus, count as before the run).

The bench checks what it takes from the ECU as the ECU checks what it takes (`EcuFrameChecks`):
an ActuatorCommand or EcuStatus is used only if it decodes through the DBC with a good CRC and its
E2E counter is in sequence; anything else changes nothing on the bench side but its counter
check's state and the count of rejects by reason (`bench_rejects`, into summary.json), so a second
sender under 0x120 / 0x130, a repeated or a jumped counter never moves the car.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import can

from can_dbc import messages as dbc
from can_dbc.codec import Codec, EcuState, FrameRejected, RejectReason, reject_reason_for
from can_dbc.e2e import E2EChecker, RollingCounter
from selector.command import DriveCommand

from bench.ecu.logic import ActuatorEcu, EcuConfig
from .cycle_timing import CycleTiming, GapVerdict
from .faults import FaultInjector
from .rt_shield import collect_in_slack
from bench.plant.signals import ActuatorInput, PlantState


class EcuLost(RuntimeError):
    """No (valid) ActuatorCommand for a cycle within the timeout."""


@dataclass
class BenchNodes:
    """Encodes the frames the bench sends: PILOT's DriveCommand/EcuControl and PLANT's VehicleState."""

    codec: Codec
    _counters: dict[str, RollingCounter] = field(default_factory=lambda: {
        m.NAME: RollingCounter() for m in (dbc.DriveCommand, dbc.VehicleState, dbc.EcuControl)})

    def _send(self, frame: dbc.Frame) -> can.Message:
        """Clipped to the DBC's ranges (a measured value may exceed them, a spin; a command may not
        reach the ECU outside them), with this message's next counter."""
        return frame.clipped(self.codec).encode(self.codec, self._counters[frame.NAME].next())

    def drive_command(self, cmd: DriveCommand) -> can.Message:
        return self._send(dbc.DriveCommand(behavior=cmd.behavior, target_speed=cmd.target_speed,
                                           steering_angle=cmd.steering_angle, blend=cmd.blend))

    def vehicle_state(self, cycle: int, state: PlantState) -> can.Message:
        return self._send(dbc.VehicleState(cycle=cycle % dbc.CYCLE_MODULUS, speed=state.speed,
                                           yaw_rate=state.yaw_rate, measured_steering_angle=state.steering_angle))

    def ecu_control(self, arm: bool, clock_mode: int = 0) -> can.Message:
        return self._send(dbc.EcuControl(arm_request=int(arm), clock_mode=clock_mode))


@dataclass(frozen=True)
class ActuatorReply:
    actuator: ActuatorInput
    ecu_mode: EcuState


class Actuation(Protocol):
    def actuate(self, cycle: int, state: PlantState, command: DriveCommand | None) -> ActuatorReply: ...

    def send_frames(self, frames: list[can.Message]) -> None: ...  # the pilot's other frames (RouteStatus)

    def received(self) -> list[can.Message]: ...  # frames for the pilot that came in (RouteRequest), drained

    def arm(self) -> None: ...

    def ecu_rejects(self) -> dict[str, int]: ...  # the ECU's reject counts by reason name

    def bench_rejects(self) -> dict[str, int]: ...  # the ECU's frames the bench rejected, by reason name

    def close(self) -> None: ...


def outgoing(nodes: BenchNodes, faults: FaultInjector | None, cycle: int, state: PlantState,
             command: DriveCommand | None, arm: bool = False) -> list[can.Message]:
    """The bench's frames for one plant cycle, in order, after fault insertion (if any):
    EcuControl (if a re-arm is asked for), DriveCommand (when due), VehicleState."""
    frames = [] if faults is None else faults.released(cycle)
    fresh = ([nodes.ecu_control(arm=True)] if arm else []) + \
        ([nodes.drive_command(command)] if command is not None else []) + [nodes.vehicle_state(cycle, state)]
    for msg in fresh:
        frames.extend([msg] if faults is None else faults.apply(msg, cycle))
    return frames


class EcuFrameChecks:
    """The bench's receiver of the ECU's frames (ActuatorCommand, EcuStatus): every check before
    any use, as the ECU does (`bench.ecu.logic`). No I/O: frames in, typed frames or None out.

    A frame under one of these identifiers is decoded through the DBC (DLC, CRC and data ID,
    ranges) and its counter checked by an `E2EChecker` per message (max delta from the DBC);
    only OK and OK_SOME_LOST pass. A rejected frame changes nothing but `rejects` (by reason) and,
    for a counter jump, the checker, which resynchronises on it (AUTOSAR E2E Profile 11); every frame of
    the message must pass through `take`, also those nobody waits for, or the next is a jump."""

    MESSAGES = (dbc.ActuatorCommand, dbc.EcuStatus)

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.ids = {codec.frame_id(m.NAME): m.NAME for m in self.MESSAGES}
        self._checkers = {m.NAME: E2EChecker(codec.max_delta_counter(m.NAME)) for m in self.MESSAGES}
        self.rejects: dict[RejectReason, int] = {r: 0 for r in RejectReason}

    def wants(self, msg: can.Message) -> bool:
        return msg.arbitration_id in self.ids and not msg.is_extended_id and not msg.is_error_frame

    def take(self, msg: can.Message) -> dbc.ActuatorCommand | dbc.EcuStatus | None:
        """The frame in `msg` if it passed every check, else None (and the reject counted)."""
        try:
            decoded = self.codec.decode(msg)
            reason = reject_reason_for(self._checkers[decoded.name].check(decoded.counter, decoded.crc_ok))
        except FrameRejected as exc:
            reason = exc.reason
        if reason is not None:
            self.rejects[reason] += 1
            return None
        return dbc.from_decoded(decoded)

    def counts(self) -> dict[str, int]:
        return {r.name: n for r, n in self.rejects.items()}

    def rejected(self) -> int:
        return sum(self.rejects.values())


def _reply(frame: dbc.ActuatorCommand, cycle: int | None) -> ActuatorReply | None:
    """The reply for `cycle` (None: any cycle) in a checked ActuatorCommand, else None."""
    if cycle is not None and frame.cycle_echo != cycle % dbc.CYCLE_MODULUS:
        return None  # a late answer to an earlier cycle (a repeated VehicleState): valid, not this cycle's
    return ActuatorReply(ActuatorInput(frame.wheel_speed_target, frame.steering_servo_target), frame.ecu_mode)


class InProcessEcu:
    """The ECU logic in this process: the same frames, no bus (deterministic by construction)."""

    def __init__(self, codec: Codec, ecu_config: EcuConfig | None = None, faults: FaultInjector | None = None):
        self.codec = codec
        self.nodes = BenchNodes(codec)
        self.faults = faults
        self.ecu = ActuatorEcu(codec, ecu_config or EcuConfig.from_dbc(codec))
        self.tick_s = self.ecu.config.tick_s
        self.frames: list[can.Message] = []  # everything "on the bus", in order
        self.checks = EcuFrameChecks(codec)  # the bench's checks, as on a bus (nothing to reject here)
        self.status: dbc.EcuStatus | None = None  # the last EcuStatus taken
        self._arm = False

    def _deliver(self, msg: can.Message) -> str | None:
        self.frames.append(msg)
        return self.ecu.receive(msg)

    def arm(self) -> None:
        self._arm = True

    def send_frames(self, frames: list[can.Message]) -> None:
        for msg in frames:
            self._deliver(msg)

    def received(self) -> list[can.Message]:
        return []  # no bus: nobody else can send

    def ecu_rejects(self) -> dict[str, int]:
        return {r.name: n for r, n in self.ecu.rejects.items()}

    def bench_rejects(self) -> dict[str, int]:
        return self.checks.counts()

    def actuate(self, cycle: int, state: PlantState, command: DriveCommand | None) -> ActuatorReply:
        ticked = False
        frames = outgoing(self.nodes, self.faults, cycle, state, command, self._arm)
        self._arm = False
        for msg in frames:
            ticked |= self._deliver(msg) == dbc.VehicleState.NAME
        if not ticked:
            raise EcuLost(f"cycle {cycle}: the in-process ECU did not accept the VehicleState")
        reply = None
        for msg in self.ecu.tick():
            self.frames.append(msg)
            frame = self.checks.take(msg)
            if isinstance(frame, dbc.EcuStatus):
                self.status = frame
            elif frame is not None:
                reply = _reply(frame, cycle) or reply
        if reply is None:
            raise EcuLost(f"cycle {cycle}: the in-process ECU sent no ActuatorCommand")
        return reply

    def close(self) -> None:
        pass


class CanEcu:
    """An ECU on a python-can bus, in lockstep: send, then wait for the echo of this cycle."""

    HELLO_REPEAT_S = 0.05  # s between repeats of a cycle's VehicleState while it waits for an answer

    def __init__(self, bus: can.BusABC, codec: Codec, timeout_s: float = 0.5, faults: FaultInjector | None = None,
                 ecu_starts_with_run: bool = False):
        self.bus = bus
        self.codec = codec
        self.nodes = BenchNodes(codec)
        self.timeout_s = timeout_s
        self.faults = faults
        self.checks = EcuFrameChecks(codec)
        self.status: dbc.EcuStatus | None = None  # the last EcuStatus that passed the checks
        # The ECU's reject counts as its EcuStatus reported them (one reason per frame, round-robin),
        # from checked frames only: another node's frame under 0x130 must not rewrite them; and the
        # first report of each reason in this run, the baseline the run's own rejects count from.
        self.reject_counts: dict[RejectReason, int] = {}
        # an ECU the bench started for this run (the emulator) counts from 0: its every reject is the run's
        self.reject_baseline: dict[RejectReason, int] = {r: 0 for r in RejectReason} if ecu_starts_with_run else {}
        self._arm = False
        # EcuStatus must keep coming too: allow three of its cycles (in plant cycles) without one.
        self.status_timeout_cycles = 3 * round(codec.cycle_time_s(dbc.EcuStatus.NAME)
                                               / codec.cycle_time_s(dbc.VehicleState.NAME))
        self._status_cycle: int | None = None
        self._inbox_ids = {codec.frame_id(dbc.RouteRequest.NAME)}  # what the pilot node receives besides the ECU's
        self._reply_id = codec.frame_id(dbc.ActuatorCommand.NAME)
        self._inbox: list[can.Message] = []
        self._answered = False  # an ActuatorCommand has come back (see `actuate`)
        # The ECU started for this run listens before the drive starts (its ready line) with fresh
        # checks: it takes the first VehicleState, however late it answers; a hello repeat would
        # make it tick twice in cycle 0 and the run depend on the machine's load.
        self._hello = not ecu_starts_with_run

    def arm(self) -> None:
        self._arm = True  # sent with the next cycle's frames

    def send_frames(self, frames: list[can.Message]) -> None:
        for msg in frames:
            self.bus.send(msg)

    def received(self) -> list[can.Message]:
        out, self._inbox = self._inbox, []
        return out

    def _keep(self, msg: can.Message) -> bool:
        """Take the pilot's inbox frames off the bus (True if `msg` was one)."""
        if msg.arbitration_id in self._inbox_ids and not msg.is_extended_id:
            self._inbox.append(msg)
            return True
        return False

    def take(self, msg: can.Message, cycle: int, *, any_echo: bool = False) -> ActuatorReply | None:
        """One frame off the bus during plant cycle `cycle`: the reply if `msg` is an ActuatorCommand
        that passes the checks and echoes `cycle` (`any_echo`: whichever cycle it echoes); an
        EcuStatus that passes them is kept (`status`, the reject counts, its freshness); a frame of
        the ECU's that fails them is counted; the pilot's inbox frames are kept; the rest ignored.
        Every frame read off the bus goes through here, also those read past `actuate`."""
        if self._keep(msg) or not self.checks.wants(msg):
            return None
        frame = self.checks.take(msg)
        if isinstance(frame, dbc.EcuStatus):
            self.status = frame
            self._status_cycle = cycle
            self.reject_counts[frame.reject_reason] = frame.reject_count
            self.reject_baseline.setdefault(frame.reject_reason, frame.reject_count)
            return None
        return None if frame is None else _reply(frame, None if any_echo else cycle)

    def take_status(self, msg: can.Message, cycle: int) -> bool:
        """Take an EcuStatus frame through the checks (True if `msg` was one, used or rejected)."""
        if msg.arbitration_id != self.codec.frame_id(dbc.EcuStatus.NAME) or not self.checks.wants(msg):
            return False
        self.take(msg, cycle)
        return True

    def ecu_rejects(self) -> dict[str, int]:
        """This run's rejects by reason: what the ECU reported last minus its first report in this
        run (modulo 2^32: the DBC's counts wrap). A reason not reported yet is missing; each is
        refreshed once per round of EcuStatus, so the last round's rejects may not be in yet."""
        return {r.name: (self.reject_counts[r] - self.reject_baseline[r]) % 2 ** 32
                for r in RejectReason if r in self.reject_counts}

    def bench_rejects(self) -> dict[str, int]:
        """The ECU's frames (ActuatorCommand, EcuStatus) this bench rejected, by reason."""
        return self.checks.counts()

    def _check_status_fresh(self, cycle: int) -> None:
        last = self._status_cycle if self._status_cycle is not None else 0
        if cycle - last > self.status_timeout_cycles:
            raise EcuLost(f"cycle {cycle}: no valid EcuStatus for {cycle - last} cycles")

    def _send_cycle(self, cycle: int, state: PlantState, command: DriveCommand | None) -> None:
        frames = outgoing(self.nodes, self.faults, cycle, state, command, self._arm)
        self._arm = False
        for msg in frames:
            self.bus.send(msg)

    def actuate(self, cycle: int, state: PlantState, command: DriveCommand | None) -> ActuatorReply:
        self._send_cycle(cycle, state, command)
        now = time.monotonic()
        deadline = now + self.timeout_s
        # While no answer comes, repeat this cycle's VehicleState (a new counter, the same Cycle)
        # every HELLO_REPEAT_S; in lockstep nothing else would ever come:
        # - until an ECU that did not start with this run has answered once: one running since an earlier run
        #   resynchronises its E2E check on our first frame (a counter jump, rejected) and answers
        #   the next one; without this every run after the first against a long-running ECU lost
        #   it at cycle 0;
        # - after an ActuatorCommand failed the bench's checks in this cycle: once another node's
        #   out-of-sequence frame under 0x120 has resynchronised our counter check on it, the ECU's
        #   own answer is a jump to it and is rejected too; its answer to the repeat is in sequence
        #   again (at the cost of one more ECU tick, one more step of its ramps, in this cycle).
        resend_at = now + self.HELLO_REPEAT_S if self._hello and not self._answered else math.inf
        while True:
            now = time.monotonic()
            left = deadline - now
            if left <= 0:
                raise EcuLost(f"cycle {cycle}: no ActuatorCommand echoing it within {self.timeout_s * 1e3:.0f} ms")
            if now >= resend_at:
                self.bus.send(self.nodes.vehicle_state(cycle, state))
                resend_at = now + self.HELLO_REPEAT_S
            msg = self.bus.recv(timeout=min(left, max(resend_at - now, 0.0)))
            if msg is None:
                continue
            rejected = self.checks.rejected()
            reply = self.take(msg, cycle)
            if reply is not None:
                self._answered = True
                self._check_status_fresh(cycle)
                return reply
            if resend_at == math.inf and msg.arbitration_id == self._reply_id and self.checks.rejected() > rejected:
                resend_at = time.monotonic() + self.HELLO_REPEAT_S

    def close(self) -> None:
        self.bus.shutdown()


class RealTimeCanEcu(CanEcu):
    """An ECU on a bus in real time: the bench keeps the DBC's cycle on the wall clock and uses the
    latest ActuatorCommand; it never waits for one. For a real ECU (or the emulator's realtime mode).

    Every cycle's timing goes to `timing` (`CycleTiming`: lateness, run_delay, overruns); `missed`
    counts cycles without a new ActuatorCommand since the previous one. No ActuatorCommand for
    `timeout_s` (or no EcuStatus for three of its cycles) is `EcuLost` only if the bench kept its
    cycle meanwhile: a gap the bench's own stall explains is the bench's overrun (recorded in
    `timing`, the drive goes on with the last answer). Where the sleep before a deadline leaves
    slack, a due garbage collection runs there (only while `RealTimeShield` holds the collector).
    """

    def __init__(self, bus: can.BusABC, codec: Codec, cycle_s: float, timeout_s: float = 0.1,
                 start_grace_s: float = 1.0, faults: FaultInjector | None = None,
                 timing: CycleTiming | None = None, ecu_starts_with_run: bool = False):
        super().__init__(bus, codec, timeout_s, faults, ecu_starts_with_run)
        self.cycle_s = cycle_s
        self.start_grace_s = start_grace_s
        self.missed = 0
        # the bench's timing contract: what the ECU (the emulator) tolerates of the bench's VehicleState
        self.timing = timing or CycleTiming(cycle_s, contract_s=EcuConfig.vehicle_state_timeout_s)
        self._t0: float | None = None
        self._last_reply: ActuatorReply | None = None
        self._last_reply_at: float | None = None
        self._now = (0.0, 0.0)  # (run time, monotonic) of the current cycle's start

    def actuate(self, cycle: int, state: PlantState, command: DriveCommand | None) -> ActuatorReply:
        if self._t0 is None:
            self._t0 = time.monotonic() - cycle * self.cycle_s
        deadline = self._t0 + cycle * self.cycle_s
        while (left := deadline - time.monotonic()) > 0:
            spent = collect_in_slack(left - 0.001)  # slack first: a due collection, if it fits
            if spent:
                self.timing.gc_in_slack_s += spent
                continue
            time.sleep(left - 0.0005 if left > 0.001 else 0)  # sleep, then spin the last half millisecond
        start = time.monotonic()
        self.timing.cycle(state.t, deadline, start)
        self._now = (state.t, start)
        self._send_cycle(cycle, state, command)
        fresh = False
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            reply = self.take(msg, cycle, any_echo=True)
            if reply is not None:
                self._last_reply, self._last_reply_at, fresh = reply, start, True
        if not fresh:
            self.missed += 1
        last = self._last_reply_at if self._last_reply_at is not None else self._t0
        allowed = self.timeout_s if self._last_reply_at is not None else self.start_grace_s
        if self.timing.ecu_gap(state.t, last, start, allowed, "ActuatorCommand") is GapVerdict.ECU_LOST:
            raise EcuLost(f"cycle {cycle}: no ActuatorCommand for {(start - last) * 1e3:.0f} ms (real time)")
        if self._last_reply is None:
            return ActuatorReply(ActuatorInput(0.0, 0.0), EcuState.INIT)
        self._check_status_fresh(cycle)
        return self._last_reply

    def _check_status_fresh(self, cycle: int) -> None:
        """EcuStatus overdue: lost only if the bench kept its cycle meanwhile (see the class)."""
        try:
            super()._check_status_fresh(cycle)
        except EcuLost:
            t, now = self._now
            last = self._t0 + (self._status_cycle or 0) * self.cycle_s
            if self.timing.ecu_gap(t, last, now, self.status_timeout_cycles * self.cycle_s,
                                   "EcuStatus") is GapVerdict.ECU_LOST:
                raise

    def close(self) -> None:
        self.timing.close()  # its figures stay; only the schedstat file is closed
        super().close()
