"""Bus time (bench.bus.bus_time): a lockstep log is stamped with the plant cycle the bus carries,
so its messages keep the DBC's cycle times and a timed replay takes the simulated duration."""

from __future__ import annotations

import collections
import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from bench.bus.bus_time import REPEAT_S, STEP_S, LockstepStamps, bus_time_share
from bench.bus.can_log import read_log
from bench.bus.replay import replay
from can_dbc import messages as dbc
from can_dbc.codec import Codec

CODEC = Codec()
REPO = Path(__file__).resolve().parents[2]


def at(msg: can.Message, wall: float) -> can.Message:
    msg.timestamp = wall
    return msg


def vehicle_state(cycle: int, counter: int) -> can.Message:
    return dbc.VehicleState(cycle=cycle % 256, speed=0.5, yaw_rate=0.0,
                            measured_steering_angle=0.0).encode(CODEC, counter=counter % 15)


def drive_command(counter: int) -> can.Message:
    return dbc.DriveCommand(dbc.Behavior.FOLLOW_LANE, target_speed=1.0, steering_angle=0.0,
                            blend=0.0).encode(CODEC, counter=counter % 15)


def actuator_command(cycle: int, counter: int) -> can.Message:
    return dbc.ActuatorCommand(dbc.EcuState.ACTIVE, cycle_echo=cycle % 256, wheel_speed_target=1.0,
                               steering_servo_target=0.0).encode(CODEC, counter=counter % 15)


def lockstep_cycles(n: int, wall_step: float = 0.0023):
    """The frames of n lockstep cycles as a bench sends them, received `wall_step` apart in wall time."""
    t = 1000.0
    for cycle in range(n):
        if cycle % 2 == 0:
            yield at(drive_command(cycle // 2), t)
        yield at(vehicle_state(cycle, cycle), t + 1e-4)
        yield at(actuator_command(cycle, cycle), t + 2e-4)
        t += wall_step


def test_each_message_keeps_its_dbc_cycle_time_whatever_the_wall_clock():
    stamps = LockstepStamps(CODEC)
    times = collections.defaultdict(list)
    for msg in lockstep_cycles(600):
        times[msg.arbitration_id].append(stamps.stamp(msg))
    for name, period in (("DriveCommand", 0.02), ("VehicleState", 0.01), ("ActuatorCommand", 0.01)):
        ts = times[CODEC.frame_id(name)]
        assert all(b - a == pytest.approx(period, abs=1e-9) for a, b in zip(ts, ts[1:])), name
    assert CODEC.cycle_time_s("DriveCommand") == 0.02 and CODEC.cycle_time_s("VehicleState") == 0.01
    # 600 cycles of 10 ms: 6 s of bus time, whatever the 1.4 s of wall time they took
    vs = times[CODEC.frame_id("VehicleState")]
    assert vs[-1] - vs[0] == pytest.approx(5.99)


def test_bus_time_share_tells_a_lockstep_log_from_one_in_receive_time():
    received = list(lockstep_cycles(300))  # wall-clock receive times, 2.3 ms a cycle
    assert bus_time_share(received, CODEC) < 0.05
    stamps = LockstepStamps(CODEC)
    logged = [at(m, round(stamps.stamp(m) + 12.5, 6)) for m in lockstep_cycles(300)]  # shifted, as a .log
    assert bus_time_share(logged, CODEC) == 1.0
    logged[100].timestamp += 1e-3  # one frame off bus time (moved by hand): the rest still is
    assert bus_time_share(logged, CODEC) == pytest.approx(1 - 1 / len(logged))
    assert bus_time_share([], CODEC) == 0.0


def test_the_anchor_is_the_first_frame_and_the_first_cycle_one_cycle_later():
    stamps = LockstepStamps(CODEC)
    first = stamps.stamp(at(drive_command(0), 500.0))
    assert first == pytest.approx(500.0 + 5 * STEP_S)  # DriveCommand's rank in a cycle
    assert stamps.stamp(at(vehicle_state(0, 0), 500.0004)) == pytest.approx(500.01)
    assert stamps.run_time(500.01) == pytest.approx(0.0)
    assert stamps.stamp(at(vehicle_state(1, 1), 500.0009)) == pytest.approx(500.02)
    assert stamps.cycles == 1


def test_the_cycle_unwraps_past_255_and_a_repeat_or_an_old_cycle_does_not_move_it():
    stamps = LockstepStamps(CODEC)
    for cycle in range(300):
        stamps.stamp(at(vehicle_state(cycle, cycle), 0.0))
    assert stamps.cycles == 299
    before = stamps.stamp(at(actuator_command(299, 1), 0.0))
    assert stamps.stamp(at(vehicle_state(299, 7), 0.0)) == pytest.approx(before + REPEAT_S)  # a repeat
    assert stamps.stamp(at(vehicle_state(250, 8), 0.0)) > before  # an old cycle: not back
    assert stamps.cycles == 299


def test_a_frame_that_fails_its_checks_does_not_move_the_clock():
    stamps = LockstepStamps(CODEC)
    stamps.stamp(at(vehicle_state(0, 0), 0.0))
    bad = vehicle_state(5, 1)
    bad.data[0] ^= 0x01  # the CRC no longer holds
    stamps.stamp(at(bad, 0.0))
    assert stamps.cycles == 0
    stamps.stamp(at(can.Message(arbitration_id=0x110, data=b"\x00" * 7, is_extended_id=False), 0.0))  # wrong DLC
    assert stamps.cycles == 0


def test_stamps_never_go_back_in_arrival_order():
    stamps = LockstepStamps(CODEC)
    seq = [stamps.stamp(at(m, 0.0)) for m in (
        vehicle_state(0, 0), drive_command(0),  # DriveCommand ranks after the ActuatorCommand ...
        actuator_command(0, 0),  # ... which arrives later here: stamped after it, not before
        can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))]
    assert seq == sorted(seq) and len(set(seq)) == len(seq)


@pytest.mark.slow
def test_a_lockstep_run_logs_bus_time_in_every_format_and_replays_in_the_simulated_duration(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--pilot", "expert", "--out", str(out),
                           "--time-limit", "1.5", "--capture-formats", "log,asc,blf"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert (out / "can.log").is_file(), proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["capture"]["timestamps"] == "bus time"
    for name in ("can.log", "can.asc", "can.blf"):
        frames = read_log(out / name)
        by_id = collections.defaultdict(list)
        for m in frames:
            by_id[m.arbitration_id].append(m.timestamp)
        for message, period in (("DriveCommand", 0.02), ("VehicleState", 0.01), ("ActuatorCommand", 0.01),
                                ("EcuStatus", 0.1)):
            ts = by_id[CODEC.frame_id(message)]
            assert len(ts) > 5, (name, message)
            assert all(abs((b - a) - period) < 2e-6 for a, b in zip(ts, ts[1:])), (name, message)
    frames = read_log(out / "can.log")
    simulated = frames[-1].timestamp - frames[0].timestamp
    assert simulated == pytest.approx(summary["duration"], abs=0.05)
    assert summary["capture"]["until_t"] == pytest.approx(summary["duration"], abs=0.05)
    with can.Bus(interface="virtual", channel="bus-time-test") as bus:
        result = replay(frames, bus, progress=False)
    # with the recorded timing the replay cannot be faster than the log says (MessageSync waits)
    assert result.sent == len(frames) and result.recorded_seconds == pytest.approx(simulated)
    assert result.seconds >= 0.97 * simulated
