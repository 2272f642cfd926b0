"""The conformance suite's script: one sequence of plant cycles that puts the ECU through every
requirement, with marks and injections in the session for the judge (`bench.ecu.conformance`'s
docstring tells the sequence).

The bad frames are built like any other, through the typed classes and the codec: a valid frame
altered after encoding (a flipped bit, a cut DLC, another identifier), or `Codec.encode_raw` for
what no valid sender builds (raw values outside the DBC range, counter 15, another data ID).
"""

from __future__ import annotations

import math
from typing import Callable

import can

from can_dbc import messages as dbc
from can_dbc.codec import EcuState, FaultFlag, RejectReason
from can_dbc.e2e import COUNTER_MODULUS, next_counter

from .session import Aborted, Injection, Session

CRUISE = (0.6, 0.1)  # m/s, rad: the command held while bad frames arrive
BAD = (0.0, -0.5)  # what every bad frame asks for: would show at once in ActuatorCommand
STEPS = ((4.0, 0.6), (0.2, -0.6))  # beyond the car's range both ways: the limits and the clipping
IDLE_CYCLES = 15  # more than the watchdog: an ECU that a previous pilot left ACTIVE is in SAFE_STOP by then
WINDOW = 6  # plant cycles after a bad frame in which the car must not move
FOREIGN_CYCLES = 5  # plant cycles with the other nodes' frames (R11)
INVALID_COUNTER = COUNTER_MODULUS  # 15: reserved as invalid (the DBC's counter range is 0..14)

BadFrames = Callable[[], list[tuple[can.Message, str]]]


def ramp_cycles(s: Session, frm: tuple[float, float], to: tuple[float, float]) -> int:
    """Plant cycles the ECU's limits need from `frm` to `to` (speed, steering)."""
    lim = s.config.limits
    dv = to[0] - frm[0]
    t = max(dv / lim.max_accel if dv > 0 else -dv / lim.max_decel, abs(to[1] - frm[1]) / lim.max_steer_rate)
    return math.ceil(t / s.tick)


def bad_frames(s: Session) -> list[tuple[str, str, BadFrames]]:
    """(requirement, label, the frames to send) of every injection, in script order."""
    codec = s.codec
    name = dbc.DriveCommand.NAME
    bad = s.drive_frame(*BAD)
    want = f"{BAD[0]:.1f} m/s {BAD[1]:+.1f} rad"
    counter = s.counters[name]  # `.value`: the counter the next valid DriveCommand will carry
    max_delta = codec.max_delta_counter(name)

    def corrupted():
        msg = bad.encode(codec, counter.value)
        data = bytearray(msg.data)
        data[2] ^= 0x01  # after the CRC: TargetSpeed's low bit
        return [(s.altered(msg, data), f"DriveCommand {want} with bit 0 of byte 2 flipped after the CRC")]

    def wrong_data_id():
        other = codec.data_id(dbc.VehicleState.NAME)
        return [(codec.encode_raw(name, bad.to_raw(codec), counter.value, data_id=other),
                 f"DriveCommand {want}, CRC over VehicleState's data ID 0x{other:04X}")]

    def repeated():
        c = s.last_drive_counter if s.last_drive_counter is not None else 0
        return [(bad.encode(codec, c), f"DriveCommand {want} repeating the last counter {c}")]

    def repeated_state():
        """A VehicleState repeating the last one's counter, its Cycle 100 ahead: an ECU that takes its
        lockstep clock from it before the E2E check is in SAFE_STOP at its next tick (watchdog)."""
        c = (s.counters[dbc.VehicleState.NAME].value - 1) % COUNTER_MODULUS
        cycle = (s.n + 100) % dbc.CYCLE_MODULUS
        frame = dbc.VehicleState(cycle=cycle, speed=0.0, yaw_rate=0.0, measured_steering_angle=BAD[1])
        return [(frame.encode(codec, c), f"VehicleState cycle {cycle} repeating the last counter {c}")]

    def jump():
        last = s.last_drive_counter if s.last_drive_counter is not None else 0
        c = (last + max_delta + 3) % COUNTER_MODULUS
        counter.value = next_counter(c)  # the stream goes on from the jump (Profile 11 resynchronises)
        return [(bad.encode(codec, c), f"DriveCommand {want}, counter {last} -> {c} (delta {max_delta + 3} > {max_delta})")]

    def dlc(n):
        def make():
            msg = bad.encode(codec, counter.value)
            return [(s.altered(msg, bytes(msg.data)[:n]), f"DriveCommand {want} cut to DLC {n}")]
        return make

    def out_of_range(field, raw_value, text):
        def make():
            raw = {**bad.to_raw(codec), dbc.DriveCommand.signal(field): raw_value}
            return [(codec.encode_raw(name, raw, counter.value), f"DriveCommand {text}, CRC and counter valid")]
        return make

    def invalid_counter():
        return [(codec.encode_raw(name, bad.to_raw(codec), INVALID_COUNTER),
                 f"DriveCommand {want} with counter {INVALID_COUNTER} (DBC range 0..{INVALID_COUNTER - 1}), CRC valid")]

    def unknown(frame_id, extended, text):
        def make():
            return [(s.altered(bad.encode(codec, counter.value), frame_id=frame_id, extended=extended), text)]
        return make

    def impostor(message):
        """A frame of the ECU's own message, E2E-correct, as a second sender of its identifier would send it."""
        def make():
            if message is dbc.ActuatorCommand:  # echoing this very cycle, with the bad command: a plant would take it
                frame = dbc.ActuatorCommand(ecu_mode=EcuState.ACTIVE, cycle_echo=s.n % dbc.CYCLE_MODULUS,
                                            wheel_speed_target=BAD[0], steering_servo_target=BAD[1])
                text = f"ActuatorCommand {want} echoing this cycle"
            else:
                frame = dbc.EcuStatus(ecu_state=EcuState.ACTIVE, fault_flags=FaultFlag.NONE,
                                      reject_reason=RejectReason.ID_CONFLICT, reject_count=0)
                text = "EcuStatus ACTIVE, ID_CONFLICT=0"
            return [(frame.encode(codec, COUNTER_MODULUS - 1),
                     f"{text}, from another node under 0x{codec.frame_id(message.NAME):03X}")]
        return make

    def beyond(field, raw_value, side):
        """E.g. 'TargetSpeed 4.5 m/s (range max 4.0)'."""
        sig = dbc.DriveCommand.signal(field)
        limit = codec.raw_limits(sig)[1 if side == "max" else 0]
        return (f"{sig} {codec.to_physical(sig, raw_value):.1f} {codec.unit(sig)} (range {side} "
                f"{codec.to_physical(sig, limit):.1f})")

    speed, steer = dbc.DriveCommand.signal("target_speed"), dbc.DriveCommand.signal("steering_angle")
    speed_over = codec.raw_limits(speed)[1] + 500
    steer_under = codec.raw_limits(steer)[0] - 1000
    return [
        ("R2", "bad CRC", corrupted),
        ("R2", "wrong data ID", wrong_data_id),
        ("R3", "repeated counter", repeated),
        ("R3", "repeated VehicleState counter", repeated_state),
        ("R4", "counter jump", jump),
        ("R5", "DLC 7", dlc(7)),
        ("R5", "DLC 0", dlc(0)),
        ("R6", f"{speed} above range", out_of_range("target_speed", speed_over,
                                                     beyond("target_speed", speed_over, "max"))),
        ("R6", f"{steer} below range", out_of_range("steering_angle", steer_under,
                                                     beyond("steering_angle", steer_under, "min"))),
        ("R6", f"counter {INVALID_COUNTER}", invalid_counter),
        ("R7", "unknown standard ID", unknown(0x101, False, f"0x101 (not in the DBC) carrying a DriveCommand {want}")),
        ("R7", "unknown ID 0x7FF", unknown(0x7FF, False, "0x7FF (not in the DBC)")),
        ("R7", "extended ID 0x100", unknown(0x100, True, f"extended 0x00000100 carrying a valid DriveCommand {want}")),
        ("R12", "ActuatorCommand from another node", impostor(dbc.ActuatorCommand)),
        ("R12", "EcuStatus from another node", impostor(dbc.EcuStatus)),
    ]


def foreign_frames(s: Session) -> list[tuple[can.Message, str]]:
    """Valid frames of the bus contract that are not the ECU's: a command centre's RouteRequest
    and the pilot's RouteStatus (E2E-correct, as they would be on a real bus)."""
    request = dbc.RouteRequest(request_id=1 + s.n % 255, goal_x=1.0, goal_y=-2.0).encode(
        s.codec, s.count(dbc.RouteRequest))
    status = dbc.RouteStatus(route_state=dbc.RouteState.DRIVING, answered_request_id=1 + s.n % 255,
                             request_result=dbc.RequestResult.ACCEPTED, route_reject_reason=dbc.RouteRejectReason.NONE,
                             distance_to_goal=3.0, instructions_left=2).encode(s.codec, s.count(dbc.RouteStatus))
    return [(request, "RouteRequest (COMMAND_CENTRE -> PILOT)"), (status, "RouteStatus (PILOT -> COMMAND_CENTRE)")]


def rejected_arms(s: Session) -> list[tuple[can.Message, str]]:
    """EcuControl ArmRequest=ARM frames that fail a check: a bad CRC, another message's data ID, the
    last counter repeated. None of them may re-arm the ECU (R8)."""
    codec, name = s.codec, dbc.EcuControl.NAME
    clock_mode = dbc.ClockMode.LOCKSTEP if s.clock == "lockstep" else dbc.ClockMode.REALTIME
    arm = dbc.EcuControl(arm_request=dbc.ArmRequest.ARM, clock_mode=clock_mode)
    counter = s.counters[name].value
    corrupted = bytearray(arm.encode(codec, counter).data)
    corrupted[2] ^= 0x01  # an unused bit, after the CRC
    other = codec.data_id(dbc.DriveCommand.NAME)
    return [(s.altered(arm.encode(codec, counter), corrupted),
             "EcuControl ARM with bit 0 of byte 2 flipped after the CRC"),
            (codec.encode_raw(name, arm.to_raw(codec), counter, data_id=other),
             f"EcuControl ARM, CRC over DriveCommand's data ID 0x{other:04X}"),
            (arm.encode(codec, (counter - 1) % COUNTER_MODULUS),
             f"EcuControl ARM repeating the last counter {(counter - 1) % COUNTER_MODULUS}")]


def run_script(s: Session) -> None:
    """The scripted sequence; marks and injections go into the session for the judge."""
    status_cycles = round(s.codec.cycle_time_s(dbc.EcuStatus.NAME) / s.tick)
    all_reasons = (len(RejectReason) + 1) * status_cycles  # every reason reported at least once
    try:
        s.mark("idle")
        for _ in range(IDLE_CYCLES):
            s.cycle(None)
        s.mark("commands")
        arms = 0
        for i in range(300):
            arm = s.mode() in (EcuState.SAFE_STOP, EcuState.FAULT) and i % status_cycles == 5 and arms < 3
            if arm:
                arms += 1
                s.mark(f"start_arm{arms}")
            s.cycle(CRUISE, arm=arm)
            if s.at(CRUISE) and s.n - s.marks["commands"].cycle >= all_reasons:
                break
        s.hold_until(CRUISE, lambda: s.at(CRUISE), 5 * s.drive_every, steady=2 * s.drive_every)
        s.mark("injections")
        for req, label, make in bad_frames(s):
            for i in range(3 * status_cycles):  # one bad frame's failure is not every later one's
                if s.mode() not in (EcuState.SAFE_STOP, EcuState.FAULT):
                    break
                s.cycle(CRUISE, arm=i % status_cycles == 0)
            s.hold_until(CRUISE, lambda: s.at(CRUISE), 40, steady=2 * s.drive_every)
            s.align(CRUISE, odd=True)
            sent = s.cycle(CRUISE, extra=make())
            first_bad = next(r for r in sent if r.kind == "bad")
            s.injections.append(Injection(req, label, first_bad.cycle, first_bad.index))
            for _ in range(WINDOW):
                s.cycle(CRUISE)
        s.mark("injections_end")
        # R11: a full round of EcuStatus reasons before and after, so that every reason's count is
        # reported once between the bad frames above and these valid ones, and once after these
        for _ in range(all_reasons):
            s.cycle(CRUISE)
        s.mark("foreign")
        for _ in range(FOREIGN_CYCLES):
            s.cycle(CRUISE, extra=foreign_frames(s))
        s.mark("foreign_end")
        for _ in range(all_reasons):
            s.cycle(CRUISE)
        s.mark("foreign_quiet_end")
        s.hold_until(CRUISE, lambda: s.at(CRUISE), 40, steady=2 * s.drive_every)
        s.align(CRUISE, odd=False)
        s.cycle(CRUISE)  # the last DriveCommand before the silence
        s.mark("silence")
        wd = s.codec.watchdog_cycles(dbc.DriveCommand.NAME) * s.drive_every
        brake = ramp_cycles(s, s.target(CRUISE), (0.0, 0.0))
        s.hold_until(None, lambda: s.mode() is EcuState.SAFE_STOP and s.at((0.0, 0.0), active=False),
                     wd + 2 * brake + 20, steady=5)
        s.cycle(None, arm=True)  # a valid re-arm without valid commands: it must stay in SAFE_STOP
        s.cycle(None)
        s.mark("resume")
        bad_arms = rejected_arms(s)  # re-arm requests that fail a check: it must stay in SAFE_STOP
        for i in range(5 * s.drive_every):
            s.cycle(CRUISE, extra=bad_arms[i // 2:i // 2 + 1] if i % 2 else ())
        s.mark("arm")
        for i in range(3 * status_cycles):
            s.cycle(CRUISE, arm=i % status_cycles == 0)
            if s.mode() is EcuState.ACTIVE:
                break
        s.hold_until(CRUISE, lambda: s.act is not None and s.act.wheel_speed_target > 0.05, 20)
        s.mark("steps")
        for k, step in enumerate(STEPS):
            s.mark(f"step{k}")
            frm = (s.act.wheel_speed_target, s.act.steering_servo_target) if s.act else (0.0, 0.0)
            s.hold_until(step, lambda: s.at(step), 2 * ramp_cycles(s, frm, s.target(step)) + 20, steady=3)
        while s.n - s.marks["injections_end"].cycle < all_reasons:
            s.cycle(STEPS[-1])
        s.mark("end")
    except Aborted:
        s.mark("end")
