"""The bench's checks of the ECU's frames (`bench.nodes.ecu_link.EcuFrameChecks`), in process.

A frame under ActuatorCommand (0x120) or EcuStatus (0x130) that fails the DBC decode, the CRC or
the E2E counter check changes nothing on the bench side: not the car's targets, not the ECU state
or the reject counts the bench reports, not the status freshness; it is counted (`bench_rejects`).
The ECU here is its logic behind a loop-back "bus" in this process (what the emulator process does
with each frame); tests/nodes/test_can_loop.py has the same over the bus with an intruder node.
"""

from __future__ import annotations

import time

import can
import pytest

from bench.ecu.logic import ActuatorEcu, EcuConfig
from bench.nodes.ecu_link import CanEcu, InProcessEcu, RealTimeCanEcu
from bench.plant.signals import PlantState
from can_dbc import messages as dbc
from can_dbc.codec import Codec, EcuState, FaultFlag, RejectReason
from can_dbc.e2e import COUNTER_MODULUS
from selector.behaviors import Behavior
from selector.command import DriveCommand

CODEC = Codec()
GO = DriveCommand(1.0, 0.1, Behavior.FOLLOW_LANE)
WILD = (3.0, 0.5)  # what another node's frames ask for: would show at once


def _still(cycle: int) -> PlantState:
    return PlantState(cycle * 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class LoopbackBus:
    """An `ActuatorEcu` as a python-can bus would deliver it: each accepted VehicleState answered at
    once; `inject` queues another node's frame ahead of the ECU's next answer (or right after it)."""

    def __init__(self, ecu: ActuatorEcu | None = None):
        self.ecu = ecu or ActuatorEcu(CODEC, EcuConfig.from_dbc(CODEC))
        self.queue: list[can.Message] = []
        self.sent: list[can.Message] = []
        self._after_answer: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        self.sent.append(msg)
        if self.ecu.receive(msg) == dbc.VehicleState.NAME:
            self.queue.extend(self.ecu.tick())
            self.queue.extend(self._after_answer)
            self._after_answer = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.queue:
            return self.queue.pop(0)
        time.sleep(min(timeout or 0.0, 0.002))
        return None

    def inject(self, msg: can.Message, after_answer: bool = False) -> None:
        (self._after_answer if after_answer else self.queue).append(msg)

    def last_counter(self, frame: type[dbc.Frame]) -> int:
        """The E2E counter of the ECU's last frame of `frame`."""
        return (self.ecu._out_counters[frame.NAME].value - 1) % COUNTER_MODULUS

    def shutdown(self) -> None:
        pass


def _active_link() -> tuple[CanEcu, LoopbackBus, int]:
    bus = LoopbackBus()
    link = CanEcu(bus, CODEC, timeout_s=1.0)
    for cycle in range(40):
        reply = link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
    assert reply.ecu_mode is EcuState.ACTIVE and 0 < reply.actuator.wheel_speed < 1.0
    return link, bus, 40


def _rogue_command(cycle: int, counter: int) -> can.Message:
    """Another node's ActuatorCommand under 0x120: E2E-correct, echoing `cycle`, wild targets."""
    return dbc.ActuatorCommand(ecu_mode=EcuState.ACTIVE, cycle_echo=cycle % dbc.CYCLE_MODULUS,
                               wheel_speed_target=WILD[0], steering_servo_target=WILD[1]).encode(CODEC, counter)


def _drive_on(link: CanEcu, first: int, cycles: int = 20):
    return [link.actuate(c, _still(c), GO if c % 2 == 0 else None) for c in range(first, first + cycles)]


def test_a_repeated_counter_under_0x120_is_not_applied():
    link, bus, cycle = _active_link()
    bus.inject(_rogue_command(cycle, bus.last_counter(dbc.ActuatorCommand)))  # ahead of the ECU's answer
    reply = link.actuate(cycle, _still(cycle), GO)
    assert reply.actuator.wheel_speed != WILD[0] and reply.actuator.steering_angle != WILD[1]
    assert link.bench_rejects()["REPEATED"] == 1 and sum(link.bench_rejects().values()) == 1
    assert all(r.actuator.wheel_speed < 1.01 for r in _drive_on(link, cycle + 1))


def test_a_jumped_counter_under_0x120_is_not_applied_and_the_bench_asks_again():
    """The jump resynchronises the counter check on it (AUTOSAR), so the ECU's own answer is a jump
    too and rejected; the bench repeats its VehicleState and takes the answer to that."""
    link, bus, cycle = _active_link()
    states_before = sum(1 for m in bus.sent if m.arbitration_id == CODEC.frame_id("VehicleState"))
    bus.inject(_rogue_command(cycle, (bus.last_counter(dbc.ActuatorCommand) + 5) % COUNTER_MODULUS))
    reply = link.actuate(cycle, _still(cycle), GO)
    assert reply.actuator.wheel_speed != WILD[0] and reply.actuator.steering_angle != WILD[1]
    assert reply.ecu_mode is EcuState.ACTIVE
    assert link.bench_rejects()["WRONG_SEQUENCE"] == 2 and sum(link.bench_rejects().values()) == 2
    states = sum(1 for m in bus.sent if m.arbitration_id == CODEC.frame_id("VehicleState"))
    assert states - states_before == 2  # this cycle's and its repetition
    assert all(r.ecu_mode is EcuState.ACTIVE for r in _drive_on(link, cycle + 1))
    assert sum(link.bench_rejects().values()) == 2


def test_a_corrupted_reply_is_counted_and_asked_again():
    link, bus, cycle = _active_link()
    bad = _rogue_command(cycle, (bus.last_counter(dbc.ActuatorCommand) + 1) % COUNTER_MODULUS)
    bus.inject(can.Message(arbitration_id=bad.arbitration_id, is_extended_id=False,
                           data=bytes([bad.data[0] ^ 0xFF, *bad.data[1:]])))
    bus.inject(can.Message(arbitration_id=bad.arbitration_id, is_extended_id=False, data=bytes(bad.data[:5])))
    reply = link.actuate(cycle, _still(cycle), GO)
    assert reply.actuator.wheel_speed < 1.01
    assert link.bench_rejects()["CRC_ERROR"] == 1 and link.bench_rejects()["WRONG_DLC"] == 1


def test_real_time_uses_the_latest_checked_reply_only():
    """In real time the bench takes the latest ActuatorCommand of each cycle: never another node's."""
    bus = LoopbackBus()
    link = RealTimeCanEcu(bus, CODEC, cycle_s=0.01, timeout_s=1.0)
    for cycle in range(40):
        reply = link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
    assert reply.ecu_mode is EcuState.ACTIVE
    bus.inject(_rogue_command(40, (bus.last_counter(dbc.ActuatorCommand) + 1) % COUNTER_MODULUS),
               after_answer=True)  # the counter of the answer before it
    reply = link.actuate(40, _still(40), GO)
    assert reply.actuator.wheel_speed != WILD[0] and reply.actuator.steering_angle != WILD[1]
    assert link.bench_rejects()["REPEATED"] == 1


def test_another_nodes_ecu_status_changes_nothing_on_the_bench():
    link, bus, cycle = _active_link()
    mine = link.status
    assert mine is not None and mine.ecu_state is EcuState.ACTIVE
    counts = link.ecu_rejects()
    rogue = dbc.EcuStatus(ecu_state=EcuState.FAULT, fault_flags=FaultFlag.WATCHDOG,
                          reject_reason=RejectReason.CRC_ERROR, reject_count=999)
    for counter in (bus.last_counter(dbc.EcuStatus), (bus.last_counter(dbc.EcuStatus) + 7) % COUNTER_MODULUS):
        assert link.take_status(rogue.encode(CODEC, counter), cycle)  # repeated, then a jump
    assert link.status is mine and link.ecu_rejects() == counts
    assert link.bench_rejects()["REPEATED"] == 1 and link.bench_rejects()["WRONG_SEQUENCE"] == 1


def test_ecu_status_freshness_counts_checked_frames_only():
    """Another node's EcuStatus frames do not keep a silent ECU alive (the freshness is the ECU's)."""
    link = CanEcu(None, CODEC)
    status = dbc.EcuStatus(EcuState.ACTIVE, FaultFlag.NONE, RejectReason.UNKNOWN_ID, 0)
    assert link.take_status(status.encode(CODEC, 0), 10)
    assert link.take_status(status.encode(CODEC, 0), 30)  # repeated: not fresh
    assert link._status_cycle == 10
    assert link.take_status(status.encode(CODEC, 1), 35)
    assert link._status_cycle == 35


def test_a_clean_run_rejects_nothing_and_is_the_in_process_ecus_run():
    """The checks change nothing where nothing is wrong: the same frames as in process, no rejects."""
    bus = LoopbackBus()
    link = CanEcu(bus, CODEC, timeout_s=1.0)
    local = InProcessEcu(CODEC)
    for cycle in range(300):
        command = GO if cycle % 2 == 0 else None
        a, b = link.actuate(cycle, _still(cycle), command), local.actuate(cycle, _still(cycle), command)
        assert a == b
    assert not any(link.bench_rejects().values()) and not any(local.bench_rejects().values())
    assert local.status is not None and local.status == link.status
    assert [bytes(m.data) for m in bus.sent] == [bytes(m.data) for m in local.frames if m.arbitration_id < 0x120]


def test_a_long_running_ecu_is_answered_from_the_first_cycle():
    """The ECU's counters run on from an earlier pilot: the bench's fresh checks (Profile 11's, from
    counter 14) reject its first ActuatorCommand and EcuStatus as a jump and resynchronise on them;
    the hello repeat's answer is taken, every cycle is answered, nothing else is rejected."""
    ecu = ActuatorEcu(CODEC, EcuConfig.from_dbc(CODEC))
    earlier = CanEcu(LoopbackBus(ecu), CODEC, timeout_s=1.0)
    for cycle in range(37):
        earlier.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
    link = CanEcu(LoopbackBus(ecu), CODEC, timeout_s=1.0)
    assert len(_drive_on(link, 0, 30)) == 30  # answered every cycle (its clock jumped: SAFE_STOP)
    link.arm()  # as the drive loop does on SAFE_STOP
    assert _drive_on(link, 30, 10)[-1].ecu_mode is EcuState.ACTIVE
    assert link.bench_rejects() == {**{r.name: 0 for r in RejectReason}, "WRONG_SEQUENCE": 2}


class SlowFirstAnswerBus(LoopbackBus):
    """The ECU's first answer comes `delay_s` late (an emulator busy with its first frames)."""

    def __init__(self, delay_s: float):
        super().__init__()
        self.delay_s, self._due = delay_s, None

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._due is None and self.queue:
            self._due = time.monotonic() + self.delay_s
        if self._due is not None and time.monotonic() < self._due:
            time.sleep(min(timeout or 0.0, 0.002))
            return None
        return super().recv(timeout)


@pytest.mark.parametrize("own_ecu, vehicle_states", [(True, 1), (False, 3)])
def test_only_an_ecu_from_before_the_run_is_asked_again_for_a_late_first_answer(own_ecu, vehicle_states):
    """The run's own ECU took the first VehicleState (it was ready): one frame, one ECU tick, however
    late it answers, so a loaded machine cannot change the run; an ECU from before the run may
    have rejected it (a counter jump) and gets the hello repeats."""
    bus = SlowFirstAnswerBus(delay_s=2.5 * CanEcu.HELLO_REPEAT_S)
    link = CanEcu(bus, CODEC, timeout_s=1.0, ecu_starts_with_run=own_ecu)
    link.actuate(0, _still(0), GO)
    sent = [m for m in bus.sent if m.arbitration_id == CODEC.frame_id(dbc.VehicleState.NAME)]
    assert len(sent) == vehicle_states


@pytest.mark.parametrize("garbage", [
    can.Message(arbitration_id=0x120, is_extended_id=True, data=bytes(8)),  # another identifier space
    can.Message(arbitration_id=0x120, is_error_frame=True),
    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)),
])
def test_frames_not_under_the_ecus_identifiers_are_not_counted(garbage):
    link, bus, cycle = _active_link()
    bus.inject(garbage)
    link.actuate(cycle, _still(cycle), GO)
    assert not any(link.bench_rejects().values())


def test_ecu_rejects_are_this_runs_not_the_ecus_whole_life():
    """An external ECU counts rejects since it started: after two ecu-check sessions its EcuStatus
    reported their rejects (ID_CONFLICT among them) and the next run printed them as its own
    ("a second sender on the bus"). The run's counts start from its first report of each reason."""
    ecu = ActuatorEcu(CODEC, EcuConfig.from_dbc(CODEC))
    for _ in range(7):  # earlier sessions: frames of other nodes under the ECU's identifier, stray ids
        ecu.receive(can.Message(arbitration_id=0x130, is_extended_id=False, data=bytes(8)))
        ecu.receive(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
    assert ecu.rejects[RejectReason.ID_CONFLICT] == 7
    bus = LoopbackBus(ecu)
    link = CanEcu(bus, CODEC, timeout_s=1.0)
    rounds = 2 * len(RejectReason) * 10  # two rounds of EcuStatus (one reason each, every 10 cycles)
    for cycle in range(rounds):
        link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
    assert set(link.ecu_rejects()) == {r.name for r in RejectReason}  # every reason reported
    assert link.ecu_rejects() == {r.name: 0 for r in RejectReason}  # nothing of this run's
    for _ in range(3):  # now, in the run: three stray frames
        ecu.receive(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
    for cycle in range(rounds, 2 * rounds):
        link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
    assert link.ecu_rejects() == {r.name: 3 if r is RejectReason.UNKNOWN_ID else 0 for r in RejectReason}
    assert link.reject_counts[RejectReason.ID_CONFLICT] == 7  # what the ECU reports, kept as it is


def test_ecu_rejects_count_on_past_the_wrap_of_the_ecus_32_bit_counts():
    link = CanEcu(None, CODEC)
    for counter, count in enumerate((2 ** 32 - 2, 3)):  # the DBC's RejectCount wraps at 2^32
        assert link.take_status(dbc.EcuStatus(ecu_state=EcuState.ACTIVE, fault_flags=FaultFlag(0),
                                              reject_reason=RejectReason.CRC_ERROR,
                                              reject_count=count).encode(CODEC, counter), counter)
    assert link.ecu_rejects() == {"CRC_ERROR": 5}



def test_the_ecu_the_bench_started_counts_every_reject_as_the_runs():
    """The emulator started for the run counts from 0: a reject before its reason's first report
    (within the first round of EcuStatus) is the run's too, not a baseline to subtract."""
    ecu = ActuatorEcu(CODEC, EcuConfig.from_dbc(CODEC))
    for _ in range(2):
        ecu.receive(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
    link = CanEcu(LoopbackBus(ecu), CODEC, timeout_s=1.0, ecu_starts_with_run=True)
    for cycle in range(2 * len(RejectReason) * 10):
        link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
    assert link.ecu_rejects()["UNKNOWN_ID"] == 2
