"""The actuator ECU's logic (bench/ecu/logic.py): states, watchdog, limits, rejection by reason, and a
fuzz of 100k random and mutated frames."""

from __future__ import annotations

import collections
import copy
import dataclasses
import random

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.ecu.logic import ECHO_WINDOW, REJECT_MAY_CHANGE, ActuatorEcu, EcuConfig
from bench.nodes.ecu_link import BenchNodes
from bench.plant.signals import PlantState
from can_dbc.codec import Codec, EcuState, FaultFlag, RejectReason
from can_dbc.e2e import e2e_crc
from selector.behaviors import Behavior
from selector.command import DriveCommand

CODEC = Codec()
_DB = cantools.database.load_file(str(CODEC.path))  # a second, non-strict view of the same DBC
TICK = CODEC.cycle_time_s("ActuatorCommand")


def still(t=0.0, speed=0.0):
    return PlantState(t, 0.0, 0.0, 0.0, speed, 0.0, 0.0, 0.0, speed)


class Rig:
    """An ECU with the bench's nodes in front of it, stepped cycle by cycle like the lockstep loop."""

    def __init__(self, **overrides):
        self.ecu = ActuatorEcu(CODEC, EcuConfig.from_dbc(CODEC, **overrides))
        self.nodes = BenchNodes(CODEC)
        self.cycle = 0
        self.actuator = []
        self.status = []

    def step(self, cmd: DriveCommand | None, speed: float = 0.0, extra: list[can.Message] = ()):
        now = self.cycle * TICK
        if cmd is not None:
            self.ecu.receive(self.nodes.drive_command(cmd))
        for msg in extra:
            self.ecu.receive(msg)
        assert self.ecu.receive(self.nodes.vehicle_state(self.cycle, still(now, speed))) == "VehicleState"
        for msg in self.ecu.tick():
            d = CODEC.decode(msg)
            (self.actuator if d.name == "ActuatorCommand" else self.status).append(d.signals)
        self.cycle += 1
        return self.actuator[-1]

    def run(self, cycles: int, cmd: DriveCommand | None, every: int = 2, **kw):
        out = None
        for _ in range(cycles):
            out = self.step(cmd if self.cycle % every == 0 else None, **kw)
        return out


GO = DriveCommand(1.0, 0.2, Behavior.FOLLOW_LANE)


def test_init_holds_still_then_activates_on_valid_commands():
    rig = Rig()
    first = rig.step(None)
    assert first["EcuMode"] == EcuState.INIT and first["WheelSpeedTarget"] == 0.0
    rig.run(6, GO)
    assert rig.ecu.state is EcuState.ACTIVE
    assert rig.actuator[-1]["WheelSpeedTarget"] > 0.0
    assert rig.actuator[-1]["CycleEcho"] == (rig.cycle - 1) % 256


def test_acceleration_and_steering_rate_limits():
    rig = Rig()
    rig.run(4, GO)
    out = [rig.step(GO if rig.cycle % 2 == 0 else None) for _ in range(10)]
    speeds = [o["WheelSpeedTarget"] for o in out]
    limits = rig.ecu.config.limits
    for a, b in zip(speeds, speeds[1:]):
        assert b - a <= limits.max_accel * TICK + 1e-3
    steer = [o["SteeringServoTarget"] for o in out]
    for a, b in zip(steer, steer[1:]):
        assert abs(b - a) <= limits.max_steer_rate * TICK + 1e-4
    assert steer[-1] == pytest.approx(0.2, abs=1e-4)


@pytest.mark.parametrize("speed, steer", [(4.0, 0.8), (4.0, -0.8), (3.5, 0.6), (-4.0, -0.55)])
def test_ramps_from_a_measured_state_beyond_the_cars_range_stay_within_the_limits(speed, steer):
    """The DBC lets VehicleState carry 4 m/s and 0.8 rad, beyond the car's 3.0 m/s and 0.52 rad:
    the ECU became ACTIVE with its ramps started there, sent 3.97 m/s, and for 0.8 rad raised
    EncodeError (0.74 rad is outside ActuatorCommand's +-0.6), which ended the emulator."""
    rig = Rig()
    limits = rig.ecu.config.limits
    measured = dataclasses.replace(still(), speed=speed, steering_angle=steer)
    out = []
    for cycle in range(40):  # INIT -> ACTIVE, then silence -> SAFE_STOP, then re-armed
        drive = cycle < 12 or cycle >= 30
        if drive and cycle % 2 == 0:
            rig.ecu.receive(rig.nodes.drive_command(GO))
        if cycle == 34:
            rig.ecu.receive(rig.nodes.ecu_control(arm=True))
        assert rig.ecu.receive(rig.nodes.vehicle_state(cycle, measured)) == "VehicleState"
        out += [CODEC.decode(m) for m in rig.ecu.tick()]
    commands = [d.signals for d in out if d.name == "ActuatorCommand"]
    assert {c["EcuMode"] for c in commands} == {EcuState.INIT, EcuState.ACTIVE, EcuState.SAFE_STOP}
    assert commands[-1]["EcuMode"] == EcuState.ACTIVE
    for c in commands:
        assert 0.0 <= c["WheelSpeedTarget"] <= limits.max_speed
        assert abs(c["SteeringServoTarget"]) <= limits.max_steer


def test_watchdog_safe_stop_within_n_cycles_and_rearm():
    rig = Rig()
    rig.run(60, GO)
    assert rig.ecu.state is EcuState.ACTIVE
    n = rig.ecu.config.watchdog_cycles
    last_drive = rig.cycle - 2 if (rig.cycle - 1) % 2 else rig.cycle - 1
    # The pilot goes silent: SAFE_STOP no later than N DriveCommand cycles after the last one.
    modes = [rig.step(None)["EcuMode"] for _ in range(2 * n + 2)]
    first_stop = modes.index(EcuState.SAFE_STOP)
    assert (rig.cycle - len(modes) + first_stop) - last_drive <= 2 * n + 1
    assert rig.ecu.fault_flags & FaultFlag.WATCHDOG
    # Brakes to standstill with the wheels straight.
    tail = rig.run(100, None)
    assert tail["WheelSpeedTarget"] == 0.0 and tail["SteeringServoTarget"] == 0.0
    # Valid commands again: still stopped until the pilot re-arms the ECU.
    rig.run(10, GO)
    assert rig.ecu.state is EcuState.SAFE_STOP and rig.actuator[-1]["WheelSpeedTarget"] == 0.0
    rig.step(GO, extra=[rig.nodes.ecu_control(arm=True)])
    assert rig.ecu.state is EcuState.ACTIVE and rig.ecu.fault_flags == FaultFlag.NONE


def test_status_every_100_ms_rotates_through_reasons():
    rig = Rig()
    rig.run(4, GO)
    bad = CODEC.encode("DriveCommand", {"TargetSpeed": 1.0, "SteeringAngle": 0.0, "Behavior": 0, "Blend": 0}, 3)
    bad.data[0] ^= 0xFF
    rig.step(None, extra=[bad])
    rig.run(200, GO)
    per_status = int(round(CODEC.cycle_time_s("EcuStatus") / TICK))
    assert len(rig.status) == pytest.approx(rig.cycle / per_status, abs=1)
    reasons = [s["RejectReason"] for s in rig.status]
    assert set(reasons) == set(int(r) for r in RejectReason)
    crc = [s["RejectCount"] for s in rig.status if s["RejectReason"] == RejectReason.CRC_ERROR]
    assert crc[-1] == 1


def _raw(name: str, values: dict, counter: int) -> can.Message:
    """A frame built around the codec (no range checks), with a correct CRC: to test the receiver."""
    msg_def = _DB.get_message_by_name(name)
    sig = {s.name: 0 for s in msg_def.signals}
    sig.update(values)
    sig[f"{name}_Counter"] = counter
    data = bytearray(msg_def.encode(sig, strict=False, scaling=True))
    data[0] = e2e_crc(CODEC.data_id(name), bytes(data))
    return can.Message(arbitration_id=msg_def.frame_id, data=data, is_extended_id=False)


def test_each_reject_reason_and_none_moves_the_car():
    rig = Rig()
    rig.run(10, GO)
    before = rig.ecu.command
    c = rig.nodes._counters["DriveCommand"].value
    fast = {"TargetSpeed": 3.9, "SteeringAngle": 0.5, "Behavior": 0, "Blend": 0}
    frames = {
        RejectReason.UNKNOWN_ID: can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False),
        RejectReason.WRONG_DLC: can.Message(arbitration_id=0x100, data=bytes(5), is_extended_id=False),
        RejectReason.OUT_OF_RANGE: _raw("DriveCommand", {"TargetSpeed": 5.5}, c),
    }
    crc_bad = CODEC.encode("DriveCommand", fast, c)
    crc_bad.data[0] ^= 0x5A
    frames[RejectReason.CRC_ERROR] = crc_bad
    for reason, msg in frames.items():
        rig.ecu.receive(msg)
        assert rig.ecu.rejects[reason] == 1, reason
        assert rig.ecu.command == before
    # Repeated counter and a counter jump, with the fast values: rejected, not applied.
    rig.ecu.receive(CODEC.encode("DriveCommand", fast, (c - 1) % 15))
    assert rig.ecu.rejects[RejectReason.REPEATED] == 1
    rig.ecu.receive(CODEC.encode("DriveCommand", fast, (c + 4) % 15))
    assert rig.ecu.rejects[RejectReason.WRONG_SEQUENCE] == 1
    assert rig.ecu.command == before
    out = rig.run(20, None)
    assert out["WheelSpeedTarget"] <= 1.0 + 1e-9


@pytest.mark.slow
def test_fuzz_100k_random_and_mutated_frames():
    rng = random.Random(7)
    rig = Rig()
    rig.run(10, GO)
    expected = {r: 0 for r in RejectReason}
    known_ids = [CODEC.frame_id(n) for n in CODEC.message_names()]
    # Frames carrying the ECU's own ids are ID_CONFLICTs (test_own_identifiers_...): not used here.
    consumed_ids = [CODEC.frame_id(n) for n in ActuatorEcu.CONSUMED]
    counter = rig.nodes._counters["DriveCommand"].value
    last_good = None
    sent = 0
    poison = {"TargetSpeed": 3.9, "SteeringAngle": -0.55, "Behavior": 5, "Blend": 1.0}
    while sent < 100_000:
        now = rig.cycle * TICK
        kind = rng.randrange(8)
        if kind == 0:  # a valid command, in sequence, with a speed valid frames use (<= 2 m/s)
            speed = round(rng.uniform(0, 2.0), 3)
            msg = CODEC.encode("DriveCommand", {"TargetSpeed": speed, "SteeringAngle": 0.0, "Behavior": 0,
                                                "Blend": 0}, counter)
            last_good = counter
            counter = (counter + 1) % 15
        elif kind == 1:
            msg = can.Message(arbitration_id=rng.choice([i for i in range(0x800) if i not in known_ids]),
                              data=bytes(rng.randrange(256) for _ in range(8)), is_extended_id=False)
            expected[RejectReason.UNKNOWN_ID] += 1
        elif kind == 2:
            n = rng.choice([0, 1, 2, 3, 4, 5, 6, 7])
            msg = can.Message(arbitration_id=rng.choice(consumed_ids), data=bytes(rng.randrange(256) for _ in range(n)),
                              is_extended_id=False)
            expected[RejectReason.WRONG_DLC] += 1
        elif kind == 3:  # a mutated valid frame: one byte changed (CRC-8 catches every such burst)
            msg = CODEC.encode("DriveCommand", poison, counter)
            i = rng.randrange(8)
            msg.data[i] ^= rng.randrange(1, 256)
            expected[RejectReason.CRC_ERROR] += 1
        elif kind == 4:  # random payload on a known id, CRC made wrong on purpose
            name = rng.choice(["DriveCommand", "VehicleState", "EcuControl"])
            data = bytearray(rng.randrange(256) for _ in range(8))
            good = e2e_crc(CODEC.data_id(name), bytes(data))
            data[0] = (good + rng.randrange(1, 256)) % 256
            msg = can.Message(arbitration_id=CODEC.frame_id(name), data=data, is_extended_id=False)
            expected[RejectReason.CRC_ERROR] += 1
        elif kind == 5 and last_good is not None:  # the last good frame again
            msg = CODEC.encode("DriveCommand", poison, last_good)
            expected[RejectReason.REPEATED] += 1
        elif kind == 6 and last_good is not None:  # a counter jump; the receiver resynchronises on it
            jump = (last_good + rng.randrange(2, 14)) % 15
            msg = CODEC.encode("DriveCommand", poison, jump)
            expected[RejectReason.WRONG_SEQUENCE] += 1
            last_good, counter = jump, (jump + 1) % 15
        elif kind == 7:  # in range for cantools, outside the DBC's limits
            msg = _raw("DriveCommand", {"TargetSpeed": rng.uniform(4.01, 60.0)}, counter)
            expected[RejectReason.OUT_OF_RANGE] += 1
        else:
            continue
        rig.ecu.receive(msg)
        sent += 1
        if rig.ecu.command is not None:
            assert rig.ecu.command.target_speed <= 2.0, "a poisoned frame was applied"
        if sent % 10 == 0:
            out = rig.step(None)
            assert out["WheelSpeedTarget"] <= 2.0
    for reason, count in expected.items():
        assert rig.ecu.rejects[reason] == count, (reason, rig.ecu.rejects[reason], count)
    assert sum(expected.values()) > 80_000


def test_reject_count_wraps_at_32_bits_as_the_dbc_says():
    rig = Rig()
    rig.ecu.rejects[RejectReason.CRC_ERROR] = 2 ** 32 + 5  # as after 4.3 billion bad frames
    rig.run(100, GO)
    crc = [s["RejectCount"] for s in rig.status if s["RejectReason"] == RejectReason.CRC_ERROR]
    assert crc and crc[-1] == 5


def test_route_frames_of_other_nodes_are_neither_used_nor_rejected():
    """RouteRequest / RouteStatus (command centre <-> pilot) share the bus: the ECU ignores them."""
    from bench.nodes.route_link import CommandCentreNode
    from selector.route_requests import RouteRequest

    rig = Rig()
    rig.run(10, GO)
    before = dict(rig.ecu.rejects)
    request = CommandCentreNode(CODEC).request(RouteRequest(3, (1.0, 2.0)))
    status = CODEC.encode("RouteStatus", {"RouteState": 1, "AnsweredRequestId": 3, "RequestResult": 1,
                                          "RouteRejectReason": 0, "DistanceToGoal": 4.0, "InstructionsLeft": 2}, 0)
    assert rig.ecu.receive(request) is None and rig.ecu.receive(status) is None
    out = rig.run(10, GO, extra=[request, status])
    assert dict(rig.ecu.rejects) == before and rig.ecu.fault_flags == FaultFlag.NONE
    assert rig.ecu.state is EcuState.ACTIVE and out["SteeringServoTarget"] == pytest.approx(0.2, abs=1e-3)


# ------------------------------------------------------------------ a rejected frame changes nothing

def _fingerprint(obj, seen=None):
    """Everything an object holds, as plain data (dataclasses, enums, deques, nested objects)."""
    if isinstance(obj, (int, float, str, bytes, type(None))):
        return obj
    if isinstance(obj, (list, tuple, collections.deque)):
        return [type(obj).__name__, *(_fingerprint(v) for v in obj)]
    if isinstance(obj, dict):
        return {_fingerprint(k): _fingerprint(v) for k, v in obj.items()}
    if hasattr(obj, "__dict__"):
        return {"type": type(obj).__name__, **{k: _fingerprint(v) for k, v in vars(obj).items()}}
    return repr(obj)


def _ecu_state(ecu: ActuatorEcu, allowed: tuple[str, ...] = ()) -> dict:
    """The ECU's whole state but for the codec and the attributes in `allowed`."""
    return {k: _fingerprint(v) for k, v in vars(ecu).items() if k != "codec" and k not in allowed}


def _active_rig() -> Rig:
    rig = Rig()
    rig.step(GO, extra=[rig.nodes.ecu_control(arm=False)])  # every consumed message has a counter to repeat
    rig.run(30, GO)
    assert rig.ecu.state is EcuState.ACTIVE
    return rig


def _last_counter(rig: Rig, name: str) -> int:
    return (rig.nodes._counters[name].value - 1) % 15


def test_a_repeated_vehicle_state_does_not_move_the_lockstep_clock():
    """Issue 12.1: a REPEATED VehicleState whose Cycle is 100 ahead sent the ECU to SAFE_STOP
    (the clock was taken from it before the E2E check)."""
    rig = _active_rig()
    before = _ecu_state(rig.ecu, ("rejects", "fault_flags", "_checkers"))
    clock = rig.ecu.lockstep_time
    forged = CODEC.encode("VehicleState", {"Cycle": (rig.cycle - 1 + 100) % 256, "Speed": 0.0, "YawRate": 0.0,
                                           "MeasuredSteeringAngle": 0.0}, _last_counter(rig, "VehicleState"))
    assert rig.ecu.receive(forged) is None
    assert rig.ecu.rejects[RejectReason.REPEATED] == 1
    assert rig.ecu.lockstep_time == clock
    assert _ecu_state(rig.ecu, ("rejects", "fault_flags", "_checkers")) == before
    modes = [rig.step(GO if rig.cycle % 2 == 0 else None)["EcuMode"] for _ in range(20)]
    assert set(modes) == {EcuState.ACTIVE}
    assert rig.ecu.fault_flags & FaultFlag.WATCHDOG == 0


def test_a_vehicle_state_with_a_counter_jump_does_not_move_the_lockstep_clock():
    rig = _active_rig()
    clock = rig.ecu.lockstep_time
    jump = (_last_counter(rig, "VehicleState") + 5) % 15
    jumped = CODEC.encode("VehicleState", {"Cycle": (rig.cycle + 150) % 256, "Speed": 2.0, "YawRate": 0.0,
                                           "MeasuredSteeringAngle": 0.5}, jump)
    assert rig.ecu.receive(jumped) is None
    assert rig.ecu.rejects[RejectReason.WRONG_SEQUENCE] == 1
    assert rig.ecu.lockstep_time == clock
    out = rig.ecu.tick()[-1]
    assert CODEC.decode(out).signals["CycleEcho"] == (rig.cycle - 1) % 256  # not the rejected frame's Cycle


def test_an_error_frame_is_not_a_broken_drive_command():
    """SocketCAN error frames carry the error class in the identifier (0x100 = controller
    restarted): not a DriveCommand, so not an ERROR for its E2E validity."""
    rig = _active_rig()
    before = _ecu_state(rig.ecu, ("rejects",))
    assert rig.ecu.receive(can.Message(arbitration_id=0x100, is_extended_id=False, is_error_frame=True,
                                         data=bytes(8))) is None
    assert rig.ecu.rejects[RejectReason.DECODE_ERROR] == 1
    assert _ecu_state(rig.ecu, ("rejects",)) == before


def test_a_remote_frame_under_drive_commands_id_is_not_a_broken_drive_command():
    """A remote frame asks for the data and carries none: rejected and counted, it changes nothing
    else (it counted as an ERROR for DriveCommand's validity, which made the next valid
    DriveCommand unusable and moved the car)."""
    rig = _active_rig()
    before = _ecu_state(rig.ecu, ("rejects",))
    assert rig.ecu.receive(can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True,
                                         dlc=8)) is None
    assert sum(rig.ecu.rejects.values()) == 1
    assert _ecu_state(rig.ecu, ("rejects",)) == before


# What a rejected frame may change (bench/ecu/logic.py, REJECT_MAY_CHANGE): the counts and fault flags it
# is reported by, and the E2E bookkeeping of its own message (checked per message below).
_DIAGNOSTICS = ("rejects", "fault_flags")
assert set(REJECT_MAY_CHANGE) == {*_DIAGNOSTICS, "_checkers", "_drive_validity", "_drive_frame_seen"}


def _valid_frames(rig: Rig) -> dict[str, can.Message]:
    """A frame of each message the ECU consumes, as its sender would send it next."""
    vs = rig.nodes._counters["VehicleState"].value
    return {
        "DriveCommand": CODEC.encode("DriveCommand", {"TargetSpeed": 3.5, "SteeringAngle": -0.5, "Behavior": 2,
                                                      "Blend": 0.5}, rig.nodes._counters["DriveCommand"].value),
        "VehicleState": CODEC.encode("VehicleState", {"Cycle": (rig.cycle + 90) % 256, "Speed": 3.0, "YawRate": 1.0,
                                                      "MeasuredSteeringAngle": -0.4}, vs),
        "EcuControl": CODEC.encode("EcuControl", {"ArmRequest": 1, "ClockMode": 0},
                                   rig.nodes._counters["EcuControl"].value),
    }


_MUTATIONS = st.sampled_from(["repeat", "jump", "back", "counter15", "bitflip", "truncate", "extend", "crc_other",
                              "extended_id", "remote", "fd", "error", "own_id", "unknown_id", "range"])


def _mutate(rig: Rig, name: str, how: str, data: st.DataObject) -> can.Message:
    fresh = _valid_frames(rig)[name]
    payload = bytearray(fresh.data)
    fid = fresh.arbitration_id
    last = _last_counter(rig, name)

    def with_counter(counter: int, data_id: int | None = None) -> bytearray:
        out = bytearray(payload)
        out[1] = (out[1] & 0xF0) | counter
        out[0] = e2e_crc(CODEC.data_id(name) if data_id is None else data_id, bytes(out))
        return out

    kw = {}
    if how == "repeat":
        payload = with_counter(last)
    elif how == "jump":
        payload = with_counter((last + data.draw(st.integers(2, 13), label="jump")) % 15)
    elif how == "back":
        payload = with_counter((last - data.draw(st.integers(1, 3), label="back")) % 15)
    elif how == "counter15":
        payload = with_counter(15)
    elif how == "bitflip":
        bit = data.draw(st.integers(0, 63), label="bit")
        payload[bit // 8] ^= 1 << (bit % 8)
    elif how == "truncate":
        payload = payload[:data.draw(st.integers(0, 7), label="dlc")]
    elif how == "extend":
        kw = {"is_fd": True}
        payload = payload + bytes(4)
    elif how == "crc_other":
        other = data.draw(st.sampled_from([n for n in CODEC.message_names() if n != name]), label="other")
        payload = with_counter(int(payload[1]) & 0x0F, CODEC.data_id(other))
    elif how == "extended_id":
        kw = {"is_extended_id": True}
    elif how == "remote":
        kw = {"is_remote_frame": True}
    elif how == "fd":
        kw = {"is_fd": True}
    elif how == "error":
        kw = {"is_error_frame": True}
    elif how == "own_id":
        fid = data.draw(st.sampled_from([CODEC.frame_id("ActuatorCommand"), CODEC.frame_id("EcuStatus")]), label="id")
    elif how == "unknown_id":
        fid = data.draw(st.sampled_from([0x101, 0x111, 0x7FF, 0x000]), label="id")
    elif how == "range" and name == "DriveCommand":
        payload[2:4] = (4500).to_bytes(2, "little")  # TargetSpeed 4.5 m/s, the DBC's max is 4
        payload = with_counter(rig.nodes._counters[name].value)
    elif how == "range":
        payload = with_counter(15)
    extended = kw.pop("is_extended_id", False)
    return can.Message(arbitration_id=fid, is_extended_id=extended, data=bytes(payload),
                       dlc=len(payload) if not kw.get("is_remote_frame") else 8, **kw)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(list(ActuatorEcu.CONSUMED)), how=_MUTATIONS, data=st.data())
def test_any_rejected_frame_leaves_the_ecu_as_it_was(name, how, data):
    """Property: whatever check a frame fails, the ECU's state is as before, but for its counts,
    fault flags and the E2E bookkeeping of its own message; the next ActuatorCommands are those of
    a twin ECU that never saw the frame."""
    rig = _active_rig()
    msg = _mutate(rig, name, how, data)
    twin = copy.deepcopy(rig.ecu, memo={id(CODEC): CODEC})
    before = _ecu_state(rig.ecu)
    rejects = dict(rig.ecu.rejects)
    assert rig.ecu.receive(msg) is None, f"{how} {name}: accepted"
    rose = {r: rig.ecu.rejects[r] - n for r, n in rejects.items() if rig.ecu.rejects[r] != n}
    assert list(rose.values()) == [1], f"{how} {name}: counted {rose}"
    after = _ecu_state(rig.ecu)
    own = (not msg.is_extended_id and not msg.is_error_frame and CODEC.name_of(msg.arbitration_id))
    for key in before:
        if key in _DIAGNOSTICS:
            continue
        if key == "_checkers":
            for other in ActuatorEcu.CONSUMED:
                if other != own:
                    assert after[key][other] == before[key][other], f"{how} {name}: {other}'s E2E check changed"
            continue
        if key in ("_drive_validity", "_drive_frame_seen") and own == "DriveCommand":
            continue  # E2E bookkeeping of DriveCommand: every reception is an input of its validity
        assert after[key] == before[key], f"{how} {name}: {key} changed"
    for _ in range(12):  # the watchdog would show a moved clock within these
        mine = [CODEC.decode(m).signals for m in rig.ecu.tick() if m.arbitration_id == 0x120]
        theirs = [CODEC.decode(m).signals for m in twin.tick() if m.arbitration_id == 0x120]
        assert mine == theirs, f"{how} {name}"


# ------------------------------------------------------------------ the ECU's own identifiers

def _own_frames(rig: Rig, cycles: int) -> list[can.Message]:
    """The frames the ECU sends in `cycles` lockstep cycles (what an interface may loop back)."""
    sent = []
    for _ in range(cycles):
        if rig.cycle % 2 == 0:
            rig.ecu.receive(rig.nodes.drive_command(GO))
        rig.ecu.receive(rig.nodes.vehicle_state(rig.cycle, still(rig.cycle * TICK)))
        sent += rig.ecu.tick()
        rig.cycle += 1
    return sent


def test_own_frames_looped_back_are_not_counted():
    """Some interfaces deliver a node's own frames back to it: the ECU knows them as its own."""
    rig = _active_rig()
    sent = _own_frames(rig, 40)
    assert {m.arbitration_id for m in sent} == {0x120, 0x130}
    before = dict(rig.ecu.rejects)
    for msg in sent:  # late, after many more of its own: still its own
        assert rig.ecu.receive(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                           data=bytes(msg.data))) is None
    assert dict(rig.ecu.rejects) == before and rig.ecu.state is EcuState.ACTIVE


def test_own_identifiers_from_another_node_are_counted_as_id_conflict():
    """Issue 12.2: frames under 0x120 / 0x130 that the ECU did not send were ignored, counted nowhere."""
    rig = _active_rig()
    sent = _own_frames(rig, 3)
    rogue_command = CODEC.encode("ActuatorCommand", {"EcuMode": 1, "CycleEcho": 5, "WheelSpeedTarget": 3.0,
                                                     "SteeringServoTarget": 0.5}, 4)
    rogue_status = can.Message(arbitration_id=0x130, is_extended_id=False, data=bytes(8))
    short = can.Message(arbitration_id=0x120, is_extended_id=False, data=bytes(3))
    before = _ecu_state(rig.ecu, ("rejects",))
    for msg in (rogue_command, rogue_status, short):
        assert rig.ecu.receive(msg) is None
    assert rig.ecu.rejects[RejectReason.ID_CONFLICT] == 3
    assert sum(rig.ecu.rejects.values()) == 3  # under no other reason
    assert _ecu_state(rig.ecu, ("rejects",)) == before  # not even a fault flag
    # A copy of a frame it sent is its own once (the loop-back); the second copy is another sender's.
    copy_of_own = can.Message(arbitration_id=sent[-1].arbitration_id, is_extended_id=False, data=bytes(sent[-1].data))
    rig.ecu.receive(copy_of_own)
    assert rig.ecu.rejects[RejectReason.ID_CONFLICT] == 3
    rig.ecu.receive(copy_of_own)
    assert rig.ecu.rejects[RejectReason.ID_CONFLICT] == 4


def test_id_conflicts_are_counted_on_a_bus_that_never_loops_back():
    """SocketCAN's default: the ECU never hears its own frames; its memory of them stays bounded and
    another node's frames are still conflicts after many cycles."""
    rig = _active_rig()
    _own_frames(rig, 3 * ECHO_WINDOW)
    assert len(rig.ecu._sent) == ECHO_WINDOW
    rig.ecu.receive(can.Message(arbitration_id=0x120, is_extended_id=False, data=bytes(8)))
    assert rig.ecu.rejects[RejectReason.ID_CONFLICT] == 1


def test_ecu_status_reports_id_conflicts():
    rig = _active_rig()
    rig.step(GO, extra=[can.Message(arbitration_id=0x130, is_extended_id=False, data=bytes(8))] * 2)
    rig.run(10 * len(RejectReason) + 10, GO)
    reported = [s["RejectCount"] for s in rig.status if s["RejectReason"] == RejectReason.ID_CONFLICT]
    assert reported and reported[-1] == 2


def test_the_bench_takes_the_reject_counts_from_ecu_status_in_sequence_only():
    """CanEcu.ecu_rejects (into summary.json): the increase of the counts the ECU's EcuStatus
    reported since their first report in this run; another node's EcuStatus (E2E-correct, out of
    sequence) does not rewrite them."""
    from bench.nodes.ecu_link import CanEcu

    link = CanEcu(None, CODEC)

    def status(reason, count, counter):
        return CODEC.encode("EcuStatus", {"EcuState": 1, "FaultFlags": 0, "RejectReason": int(reason),
                                          "RejectCount": count}, counter)

    for i, reason in enumerate(RejectReason):
        assert link.take_status(status(reason, 10 + i, i), 0)
    assert link.ecu_rejects() == {r.name: 0 for r in RejectReason}  # the first reports: the baseline
    link.take_status(status(RejectReason.ID_CONFLICT, 999, 3), 1)  # another sender, counter out of sequence
    assert link.ecu_rejects()["ID_CONFLICT"] == 0
    link.take_status(status(RejectReason.ID_CONFLICT, 18, 8), 2)  # the ECU's next: a jump after the intruder's
    link.take_status(status(RejectReason.UNKNOWN_ID, 13, 9), 3)  # and in sequence again
    assert link.ecu_rejects()["ID_CONFLICT"] == 0 and link.ecu_rejects()["UNKNOWN_ID"] == 3
