"""The CAN loop across processes on the host-local bus: lockstep determinism, watchdog, a killed
emulator, fault counts, over-the-bus fuzz, and Ctrl-C of a whole run.

SocketCAN variants of the bus tests are in tests/test_bus.py and tests/test_capture.py; they skip
where the kernel has no AF_CAN, and these tests cover the same loop on udp_multicast.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from bench.ecu.emulator import DONE_PREFIX, READY_PREFIX
from bench.bus.selection import new_run_id, open_bus, resolve_bus_config
from bench.bus.child import ChildProcess
from bench.drive.config import RunConfig
from bench.drive.loop import drive
from bench.nodes.ecu_link import CanEcu, EcuLost, InProcessEcu
from bench.drive.expert import ExpertConfig, ExpertDriver
from bench.nodes.faults import FaultConfig, make_injector
from bench.drive.metrics import EventKind, read_time_series
from bench.drive.plant_setup import bench_plant_config
from bench.plant.simulator import Plant
from bench.nodes.route_link import RouteService
from bench.drive.run import drive_configured, prepare
from bench.plant.signals import PlantState
from can_dbc.codec import Codec, EcuState, RejectReason
from can_dbc.e2e import e2e_crc
from selector.behaviors import Behavior
from selector.command import DriveCommand
from track_tiles.surface import RoadSurface

REPO = Path(__file__).resolve().parents[2]
CODEC = Codec()
GO = DriveCommand(1.0, 0.1, Behavior.FOLLOW_LANE)


def _still(cycle: int) -> PlantState:
    return PlantState(cycle * 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _emulator(bus_config, *extra):
    return ChildProcess("actuator emulator", "bench.ecu.emulator",
                        [*bus_config.to_cli_args(), "--ignore-sigint", *extra], READY_PREFIX)


def _log_without_timestamps(path: Path) -> list[str]:
    return [line.split(" ", 1)[1] for line in path.read_text().splitlines() if line.strip()]


def _per_process(frames: list[str]) -> dict[str, list[str]]:
    """The frames ("[vcan0 ]ID#DATA ...") of each sending process in their order: the bench's (the
    DBC's PILOT and PLANT nodes, one socket) and the ECU's. The host-local bus keeps each sender's
    order but not the interleaving of two senders (UDP multicast: `bench/bus/host_local.py`): under
    load a capture can log the ECU's answer after the bench's next VehicleState, so a log is
    compared sender by sender."""
    codec = Codec()
    bench_nodes = {"PILOT", "PLANT"}
    out: dict[str, list[str]] = {"bench": [], "ecu": []}
    for frame in frames:
        ident = int(frame.split()[-2 if frame.split()[-1] in ("R", "T") else -1].split("#")[0], 16)
        senders = set(codec.db.get_message_by_frame_id(ident).senders)
        out["bench" if senders <= bench_nodes else "ecu"].append(frame)
    return out


def test_lockstep_runs_give_identical_logs(tmp_path):
    logs = []
    for i in range(2):
        config = RunConfig(layout="loop", pilot="expert", out=str(tmp_path / f"run{i}"))
        run = prepare(config)
        driven = drive_configured(config, run, log=lambda line: None)
        assert driven.result.summary.success
        logs.append(_log_without_timestamps(tmp_path / f"run{i}" / "can.log"))
        rejects = driven.folder.read_summary()["ecu_rejects"]
        assert rejects and not any(rejects.values())  # and none of its own frames is an ID_CONFLICT
    assert len(logs[0]) > 1000
    assert _per_process(logs[0]) == _per_process(logs[1])
    # And the series agree too (the plant is deterministic; the ECU in lockstep is).
    a = (tmp_path / "run0" / "series.csv").read_text()
    b = (tmp_path / "run1" / "series.csv").read_text()
    assert a == b


def test_bus_and_in_process_ecu_send_the_same_frames(tmp_path):
    """The emulator process and the in-process ECU are one logic: same frames for the same drive."""
    config = RunConfig(layout="loop", pilot="expert", out=str(tmp_path / "bus"))
    run = prepare(config)
    drive_configured(config, run, log=lambda line: None)
    on_bus = [l.split()[2] for l in (tmp_path / "bus" / "can.log").read_text().splitlines()]
    codec = Codec()
    inproc = InProcessEcu(codec)
    with Plant(run.layout, bench_plant_config()) as plant:
        drive(plant, run.route, ExpertDriver(run.route), RoadSurface(run.layout), tmp_path / "s.csv", inproc,
              route_service=RouteService(codec, run.planner, ExpertConfig().decel))  # the pilot's RouteStatus too
    in_process = [f"{m.arbitration_id:03X}#{bytes(m.data).hex().upper()}" for m in inproc.frames]
    assert len(on_bus) == len(in_process) and _per_process(on_bus) == _per_process(in_process)


def test_watchdog_safe_stop_over_the_bus_when_the_pilot_goes_silent():
    bus_config = resolve_bus_config(run_id=new_run_id())
    with _emulator(bus_config, "--clock", "lockstep"):
        bus = open_bus(bus_config, node="BENCH")
        link = CanEcu(bus, CODEC, timeout_s=2.0)
        try:
            for cycle in range(40):
                reply = link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
            assert reply.ecu_mode is EcuState.ACTIVE and reply.actuator.wheel_speed > 0
            n = CODEC.watchdog_cycles()
            modes = []
            for cycle in range(40, 40 + 4 * n):
                modes.append(link.actuate(cycle, _still(cycle), None).ecu_mode)
            first = modes.index(EcuState.SAFE_STOP)
            # Last DriveCommand at cycle 38: SAFE_STOP within N DriveCommand cycles (2 plant cycles each).
            assert 40 + first - 38 <= 2 * n + 1
            later = [link.actuate(c, _still(c), None) for c in range(60, 160)]
            assert later[-1].actuator.wheel_speed == 0.0 and later[-1].actuator.steering_angle == 0.0
            # Commands again: stays stopped until re-armed, then drives.
            for c in range(160, 170):
                assert link.actuate(c, _still(c), GO if c % 2 == 0 else None).ecu_mode is EcuState.SAFE_STOP
            link.arm()
            assert link.actuate(170, _still(170), GO).ecu_mode is EcuState.ACTIVE
        finally:
            link.close()


def _reported_counts(link: CanEcu, first_cycle: int) -> dict[RejectReason, int]:
    """Ticks the ECU through every reason of EcuStatus twice; the counts it reported last."""
    counts = {}
    for cycle in range(first_cycle, first_cycle + 10 * 2 * len(RejectReason) + 10):
        link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
        if link.status is not None:
            counts[link.status.reject_reason] = link.status.reject_count
    return counts


def test_a_rejected_vehicle_state_does_not_move_the_emulators_clock():
    """Issue 12.1 over the bus: one REPEATED VehicleState whose Cycle is 100 ahead (E2E-correct
    otherwise) sent the emulator to SAFE_STOP; now it is counted and changes nothing."""
    bus_config = resolve_bus_config(run_id=new_run_id())
    with _emulator(bus_config, "--clock", "lockstep"):
        bus = open_bus(bus_config, node="BENCH")
        link = CanEcu(bus, CODEC, timeout_s=2.0)
        try:
            for cycle in range(40):
                reply = link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
            assert reply.ecu_mode is EcuState.ACTIVE
            repeated = (link.nodes._counters["VehicleState"].value - 1) % 15  # the counter of cycle 39's frame
            bus.send(CODEC.encode("VehicleState", {"Cycle": 39 + 100, "Speed": 0.0, "YawRate": 0.0,
                                                   "MeasuredSteeringAngle": 0.0}, repeated))
            modes = [link.actuate(c, _still(c), GO if c % 2 == 0 else None).ecu_mode for c in range(40, 60)]
            assert set(modes) == {EcuState.ACTIVE}
            counts = _reported_counts(link, 60)
        finally:
            link.close()
    assert counts[RejectReason.REPEATED] == 1


def test_another_sender_of_the_ecus_identifiers_is_counted_over_the_bus():
    """Issue 12.2 over the bus: frames under 0x120 / 0x130 from another node are ID_CONFLICTs in
    the emulator's EcuStatus; its own frames (about 200 of them by then) are not."""
    bus_config = resolve_bus_config(run_id=new_run_id())
    with _emulator(bus_config, "--clock", "lockstep") as emulator:
        bus = open_bus(bus_config, node="BENCH")
        intruder = open_bus(bus_config, node="INTRUDER")
        link = CanEcu(bus, CODEC, timeout_s=2.0)
        try:
            clean = _reported_counts(link, 0)
            rogue = [CODEC.encode("ActuatorCommand", {"EcuMode": 1, "CycleEcho": 7, "WheelSpeedTarget": 3.0,
                                                      "SteeringServoTarget": 0.5}, 0),
                     can.Message(arbitration_id=0x130, is_extended_id=False, data=bytes(8)),
                     can.Message(arbitration_id=0x120, is_extended_id=False, data=bytes(2))]
            for msg in rogue:
                intruder.send(msg)
            counts = _reported_counts(link, 10 * 2 * len(RejectReason) + 10)  # on from the cycles above
        finally:
            intruder.shutdown()
            link.close()
        emulator.stop()
        done = json.loads(next(l for l in emulator.stdout if l.startswith(DONE_PREFIX))[len(DONE_PREFIX):])
    assert clean[RejectReason.ID_CONFLICT] == 0
    assert counts[RejectReason.ID_CONFLICT] == len(rogue) == done["rejected"]["ID_CONFLICT"]
    assert sum(counts.values()) == len(rogue)  # counted under no other reason


def test_a_run_reports_id_conflicts_in_its_summary(tmp_path):
    """A second node sending under the ECU's identifiers during a run: the run says so and its
    summary.json has the ECU's count (read from EcuStatus)."""
    run_id = new_run_id()
    bus_config = resolve_bus_config(run_id=run_id)
    config = RunConfig(layout="loop", pilot="expert", out=str(tmp_path / "run"), run_id=run_id)
    run = prepare(config)
    intruder = open_bus(bus_config, node="INTRUDER")
    sent = []

    def reported_id_conflict(msg: can.Message) -> bool:
        return (msg.arbitration_id == 0x130
                and CODEC.decode(msg, check_crc=False).signals["RejectReason"] == RejectReason.ID_CONFLICT)

    # Once the ECU has reported its ID_CONFLICT count once (the run's baseline: ecu_rejects counts
    # from each reason's first report), 5 frames under its EcuStatus identifier (bad CRC: the
    # bench drops them)
    def intrude():
        while (msg := intruder.recv(timeout=30)) is not None and not reported_id_conflict(msg):
            pass
        for i in range(5):
            intruder.send(can.Message(arbitration_id=0x130, is_extended_id=False, data=bytes([i] * 8)))
            sent.append(i)

    thread = threading.Thread(target=intrude, daemon=True)
    thread.start()
    lines = []
    try:
        driven = drive_configured(config, run, log=lines.append)
    finally:
        thread.join(timeout=30)
        intruder.shutdown()
    assert len(sent) == 5 and driven.result.summary.success
    summary = driven.folder.read_summary()
    assert summary["ecu_rejects"]["ID_CONFLICT"] == 5
    assert any("5 frames under the ECU's identifiers from another node (ID_CONFLICT)" in l for l in lines)
    # and the bench's own checks rejected them (bad CRC), counted in its summary too
    assert summary["bench_rejects"] == {r.name: 5 if r is RejectReason.CRC_ERROR else 0 for r in RejectReason}
    assert any("5 frames under the ECU's identifiers failed the bench's checks, not applied: CRC_ERROR 5" in l
               for l in lines)


def test_another_senders_actuator_commands_are_not_applied_over_the_bus():
    """The bench's side of a second sender under 0x120 (issue 13): an intruder node's E2E-correct
    ActuatorCommands, each echoing the bench's next cycle with wild targets and on the bench's queue
    before the ECU's answer, one repeating the ECU's last counter and one jumping it. The car gets
    the ECU's targets only; the bench counts REPEATED 1 and WRONG_SEQUENCE 2 (the ECU's own answer
    after the jump is a jump to the resynchronised check), asks again and drives on; the ECU counts
    the intruder's frames as ID_CONFLICT."""
    bus_config = resolve_bus_config(run_id=new_run_id())
    wild = (3.0, 0.5)
    with _emulator(bus_config, "--clock", "lockstep") as emulator:
        bus = open_bus(bus_config, node="BENCH")
        intruder = open_bus(bus_config, node="INTRUDER")  # also hears the ECU's frames: their counters
        link = CanEcu(bus, CODEC, timeout_s=2.0)
        replies = []
        try:
            for cycle in range(60):
                if cycle in (40, 41):
                    heard = []
                    while (msg := intruder.recv(timeout=0.05)) is not None:
                        heard.append(msg)
                    last = [CODEC.decode(m).counter for m in heard if m.arbitration_id == 0x120][-1]
                    counter = (last + (0 if cycle == 40 else 5)) % 15
                    intruder.send(CODEC.encode("ActuatorCommand", {"EcuMode": 1, "CycleEcho": cycle,
                                                                   "WheelSpeedTarget": wild[0],
                                                                   "SteeringServoTarget": wild[1]}, counter))
                    time.sleep(0.1)  # in the bench's receive queue before its cycle starts
                replies.append(link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None))
        finally:
            intruder.shutdown()
            link.close()
        emulator.stop()
        done = json.loads(next(l for l in emulator.stdout if l.startswith(DONE_PREFIX))[len(DONE_PREFIX):])
    assert replies[39].ecu_mode is EcuState.ACTIVE
    assert all(r.actuator.wheel_speed <= GO.target_speed and r.actuator.steering_angle <= GO.steering_angle
               for r in replies)
    assert all(r.ecu_mode is EcuState.ACTIVE for r in replies[39:])
    assert {k: v for k, v in link.bench_rejects().items() if v} == {"REPEATED": 1, "WRONG_SEQUENCE": 2}
    assert done["rejected"]["ID_CONFLICT"] == 2


def test_the_emulator_runs_on_a_dbc_given_by_path(tmp_path):
    dbc = tmp_path / "copy.dbc"
    dbc.write_bytes(CODEC.path.read_bytes())
    bus_config = resolve_bus_config(run_id=new_run_id())
    with _emulator(bus_config, "--dbc", str(dbc)):
        link = CanEcu(open_bus(bus_config, node="BENCH"), CODEC, timeout_s=2.0)
        try:
            modes = [link.actuate(c, _still(c), GO if c % 2 == 0 else None).ecu_mode for c in range(10)]
        finally:
            link.close()
    assert modes[-1] is EcuState.ACTIVE


def test_car_stops_when_the_emulator_is_killed(tmp_path):
    config = RunConfig(layout="paper", out=str(tmp_path / "run"))
    run = prepare(config)
    bus_config = resolve_bus_config(run_id=new_run_id())
    emulator = _emulator(bus_config, "--clock", "lockstep")
    bus = open_bus(bus_config, node="BENCH")
    inner = CanEcu(bus, CODEC, timeout_s=0.3)

    class KillAt:
        def __init__(self, cycle):
            self.cycle = cycle

        def actuate(self, cycle, state, command):
            if cycle == self.cycle:
                os.kill(emulator.pid, signal.SIGKILL)
                emulator.popen.wait(timeout=5)
            return inner.actuate(cycle, state, command)

        def arm(self):
            inner.arm()

        def close(self):
            inner.close()

    try:
        with Plant(run.layout, bench_plant_config()) as plant:
            result = drive(plant, run.route, ExpertDriver(run.route), RoadSurface(run.layout),
                           tmp_path / "s.csv", KillAt(400))
            final_speed = plant.state().speed
    finally:
        inner.close()
        emulator.kill()
    kinds = [e.kind for e in result.events]
    assert EventKind.ECU_LOST in kinds and not result.summary.success
    assert result.summary.reason == "actuator ECU lost"
    assert abs(final_speed) < 0.05  # the bench braked the car itself...
    series = read_time_series(tmp_path / "s.csv")
    assert abs(series["speed"][-1]) < 0.05  # ...and its braking is in the time series, to the standstill


def test_inserted_faults_are_counted_by_the_ecu():
    faults = make_injector(FaultConfig(corrupt_pct=10, duplicate_pct=10, seed=3), CODEC)
    link = InProcessEcu(CODEC, faults=faults)
    for cycle in range(2000):
        link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
    rejects = link.ecu.rejects
    assert faults.counts["corrupted"] > 50 and faults.counts["duplicated"] > 50
    # A duplicate of a corrupted frame is a second CRC error, not a repeat.
    both = faults.counts["duplicated_corrupted"]
    assert rejects[RejectReason.CRC_ERROR] == faults.counts["corrupted"] + both
    assert rejects[RejectReason.REPEATED] == faults.counts["duplicated"] - both
    # A corrupted frame is a lost one to the counter check (max delta 1): the next good frame is a
    # WRONG_SEQUENCE, once per run of corrupted frames.
    assert 0 < rejects[RejectReason.WRONG_SEQUENCE] <= faults.counts["corrupted"]
    assert rejects[RejectReason.OUT_OF_RANGE] == 0 and rejects[RejectReason.UNKNOWN_ID] == 0


def test_fuzz_over_the_bus_counts_by_reason_in_ecu_status():
    """Random and mutated frames into the emulator process; its EcuStatus reports what it rejected."""
    rng = random.Random(11)
    bus_config = resolve_bus_config(run_id=new_run_id())
    sent = {RejectReason.UNKNOWN_ID: 0, RejectReason.WRONG_DLC: 0, RejectReason.CRC_ERROR: 0}
    known = {CODEC.frame_id(n) for n in CODEC.message_names()}
    with _emulator(bus_config, "--clock", "lockstep") as emulator:
        bus = open_bus(bus_config, node="FUZZER")
        link = CanEcu(bus, CODEC, timeout_s=2.0)
        try:
            for cycle in range(10):
                link.actuate(cycle, _still(cycle), GO if cycle % 2 == 0 else None)
            for i in range(6000):
                kind = rng.randrange(3)
                if kind == 0:
                    msg = can.Message(arbitration_id=rng.choice([x for x in range(0x800) if x not in known]),
                                      data=bytes(rng.randrange(256) for _ in range(8)), is_extended_id=False)
                    sent[RejectReason.UNKNOWN_ID] += 1
                elif kind == 1:
                    msg = can.Message(arbitration_id=CODEC.frame_id("DriveCommand"),
                                      data=bytes(rng.randrange(256) for _ in range(rng.randrange(8))),
                                      is_extended_id=False)
                    sent[RejectReason.WRONG_DLC] += 1
                else:
                    data = bytearray(rng.randrange(256) for _ in range(8))
                    data[0] = (e2e_crc(CODEC.data_id("DriveCommand"), bytes(data)) + 1) % 256
                    msg = can.Message(arbitration_id=CODEC.frame_id("DriveCommand"), data=data, is_extended_id=False)
                    sent[RejectReason.CRC_ERROR] += 1
                bus.send(msg)
                if i % 200 == 199:
                    time.sleep(0.01)  # paced: a UDP receive buffer is finite
            # Tick through every reason twice so each count is reported after the flood.
            counts = {}
            for cycle in range(10, 10 + 10 * 2 * len(RejectReason) + 10):
                link.actuate(cycle, _still(cycle), None)
                if link.status is not None:
                    counts[link.status.reject_reason] = link.status.reject_count
        finally:
            link.close()
        emulator.stop()
        done = next(l for l in emulator.stdout if l.startswith(DONE_PREFIX))
    for reason, n in sent.items():
        assert counts[reason] == n, (reason, counts[reason], n)
    totals = json.loads(done[len(DONE_PREFIX):])
    assert totals["rejected"]["CRC_ERROR"] == sent[RejectReason.CRC_ERROR]


@pytest.mark.slow
def test_ctrl_c_stops_every_process_and_keeps_the_log(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bench", "run", "--layout", "paper", "--out", str(out),
                             "--pilot", "expert", "--time-limit", "600"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as a terminal's foreground job
    pids = []
    try:
        deadline = time.monotonic() + 60
        for line in proc.stdout:
            m = re.search(r"emulator pid (\d+).*capture pid (\d+)", line)
            if m:
                pids = [int(m.group(1)), int(m.group(2))]
                break
            assert time.monotonic() < deadline
        assert pids, "the run did not start its processes"
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130
    time.sleep(0.5)
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
    lines = (out / "can.log").read_text().splitlines()
    assert len(lines) > 100
    assert all(re.fullmatch(r"\(\d+\.\d+\) \w+ [0-9A-F]{3}#[0-9A-F]*( [RT])?", l) for l in lines)
