"""The bench's own timing in real time (bench/nodes/cycle_timing.py): who was late, on hand-made
sequences; and RealTimeCanEcu judging a gap in the ECU's answers on a fake clock and bus."""

from __future__ import annotations

import dataclasses
import types

import pytest

from bench.ecu.logic import ActuatorEcu, EcuConfig
from bench.nodes import ecu_link
from bench.nodes.cycle_timing import (CycleTiming, GapVerdict, RunDelayProbe, classify_ecu_gap, overlap,
                                      overrun_episodes, stall_intervals, timing_summary)
from bench.nodes.ecu_link import EcuLost, RealTimeCanEcu
from bench.plant.signals import PlantState
from can_dbc import messages as dbc
from can_dbc.codec import Codec
from selector.behaviors import Behavior
from selector.command import DriveCommand

CYCLE = 0.01


# ----------------------------------------------------------------------------- pure functions


def test_stall_intervals_merge_a_backlog_into_one_stall():
    # cycles 0-1 on time, the bench stalls 45 ms before cycle 2, then catches up (1 ms per cycle)
    deadlines = [k * CYCLE for k in range(8)]
    starts = [0.0, 0.01, 0.065, 0.066, 0.067, 0.068, 0.069, 0.0705]
    assert stall_intervals(deadlines, starts) == [(0.02, 0.069)]  # cycle 7 is 0.5 ms late: on time
    assert stall_intervals(deadlines, deadlines) == []
    assert overlap([(0.02, 0.069)], 0.0, 0.05) == pytest.approx(0.03)
    assert overlap([(0.0, 0.01), (0.02, 0.03)], 0.005, 0.025) == pytest.approx(0.01)


def test_an_ecu_gap_after_a_stall_of_the_bench_is_the_bench_overrun():
    stalls = [(1.00, 1.11)]  # the bench did not run from 1.00 s to 1.11 s
    # the last answer at 0.995 s, the next cycle at 1.11 s sees none: 115 ms, of which 110 the bench's
    assert classify_ecu_gap(0.995, 1.11, stalls, 0.1) is GapVerdict.BENCH_OVERRUN
    # the ECU stays silent while the bench keeps its cycle again: after 100 ms more it is lost
    assert classify_ecu_gap(0.995, 1.20, stalls, 0.1) is GapVerdict.BENCH_OVERRUN
    assert classify_ecu_gap(0.995, 1.21, stalls, 0.1) is GapVerdict.ECU_LOST


def test_an_ecu_gap_without_a_stall_is_ecu_lost():
    assert classify_ecu_gap(0.995, 1.11, [], 0.1) is GapVerdict.ECU_LOST
    assert classify_ecu_gap(0.995, 1.11, [(2.0, 2.2)], 0.1) is GapVerdict.ECU_LOST  # a stall elsewhere
    assert classify_ecu_gap(0.995, 1.09, [], 0.1) is GapVerdict.WITHIN


def test_overrun_episodes_one_per_run_of_late_cycles():
    t = [k * CYCLE for k in range(10)]
    lateness = [0, 0.002, 0.03, 0.021, 0.012, 0.003, 0, 0.015, 0, 0]
    delays = [0, 0, 0.028, 0.001, 0.0, 0, 0, 0.014, 0, 0]
    episodes = overrun_episodes(t, lateness, delays, overrun_s=CYCLE)
    assert [(e.first_cycle, e.cycles) for e in episodes] == [(2, 3), (7, 1)]
    assert episodes[0].max_lateness_s == pytest.approx(0.03) and episodes[0].run_delay_s == pytest.approx(0.029)
    assert episodes[0].t == pytest.approx(0.02)
    assert "3 cycle(s) from cycle 2" in episodes[0].detail(0.05) and "tolerates" not in episodes[0].detail(0.05)
    assert "beyond the 20 ms the ECU tolerates" in episodes[0].detail(0.02)
    assert overrun_episodes(t, lateness, [None] * 10, CYCLE)[0].run_delay_s is None


def test_timing_summary_of_a_hand_made_series():
    lateness = [0.0] * 96 + [0.025, 0.016, 0.007, 0.0005]  # a 25 ms stall caught up in three cycles
    delays = [0.0] * 96 + [0.02, 0.001, 0.0, 0.0]
    periods = [CYCLE] * 96 + [0.035, 0.001, 0.001, 0.0035]
    s = timing_summary(lateness, delays, CYCLE, periods)
    assert s["applicable"] and s["cycles"] == 100
    assert s["late_cycles"] == 3 and s["missed_cycles"] == 2  # 25 and 16 ms: their slots went by
    assert s["lateness_ms"]["max"] == pytest.approx(25.0) and s["lateness_ms"]["p50"] == 0.0
    assert s["longest_stall_ms"] == pytest.approx(27.0)  # from cycle 96's deadline (0.96 s) to cycle 98's start (0.987 s)
    assert s["run_delay_ms"] == {"total": pytest.approx(21.0), "max_per_cycle": pytest.approx(20.0)}
    assert s["period_jitter_ms"]["max"] == pytest.approx(25.0)
    assert timing_summary(lateness, [None] * 100, CYCLE)["run_delay_ms"] is None  # no schedstat: none, not 0
    empty = timing_summary([], [], CYCLE)
    assert empty["cycles"] == 0 and empty["lateness_ms"]["p99"] is None and empty["longest_stall_ms"] == 0.0


def test_run_delay_probe_degrades_where_there_is_no_schedstat(tmp_path):
    probe = RunDelayProbe((str(tmp_path / "absent"),))
    assert probe.read() is None and probe.source.startswith("none")
    garbage = tmp_path / "schedstat"
    garbage.write_text("not numbers\n")
    assert RunDelayProbe((str(garbage),)).read() is None
    here = RunDelayProbe()
    assert here.read() is None or here.read() >= 0  # a Linux kernel with schedstats, or none: both fine


class _FakeProbe:
    source = "fake"

    def __init__(self):
        self.ns = 0

    def read(self):
        return self.ns

    def close(self):
        pass


def test_cycle_timing_events_and_the_broken_contract():
    probe = _FakeProbe()
    timing = CycleTiming(CYCLE, contract_s=0.05, probe=probe)
    late = {5: 0.06, 6: 0.051, 7: 0.042, 8: 0.033, 9: 0.024, 10: 0.015, 11: 0.006}
    for k in range(20):
        probe.ns += 58_000_000 if k == 5 else 0
        timing.cycle(k * CYCLE, k * CYCLE, k * CYCLE + late.get(k, 0.0))
    events = timing.take_events()
    assert [(kind, t) for kind, t, _ in events] == [("overrun", pytest.approx(0.05))]
    assert "6 cycle(s) from cycle 5" in events[0][2] and "unscheduled 58.0 ms" in events[0][2]
    assert timing.take_events() == []
    assert "started 60 ms late, beyond the 50 ms" in timing.broken()
    s = timing.summary()
    assert s["overruns"] == 1 and not s["contract_kept"] and s["missed_cycles"] == 6

    quiet = CycleTiming(CYCLE, probe=_FakeProbe())
    for k in range(10):
        quiet.cycle(k * CYCLE, k * CYCLE, k * CYCLE + 0.012 * (k == 9))  # late at the very end
    assert quiet.broken() is None and quiet.take_events() == []
    assert [kind for kind, _, _ in quiet.take_events(final=True)] == ["overrun"]  # closed at the drive's end


# ----------------------------------------------------------------------------- RealTimeCanEcu


class _Clock:
    def __init__(self):
        self.now = 100.0

    def monotonic(self):
        return self.now

    def sleep(self, dt):
        self.now += max(dt, 0.0) + 0.0002


class _EcuBus:
    """A bus whose ECU (our logic, in process) answers each VehicleState at once, unless silent."""

    def __init__(self, codec):
        self.ecu = ActuatorEcu(codec, EcuConfig.from_dbc(codec))
        self.queue = []
        self.silent = False

    def send(self, msg):
        if self.ecu.receive(msg) == dbc.VehicleState.NAME and not self.silent:
            self.queue.extend(self.ecu.tick())

    def recv(self, timeout=None):
        return self.queue.pop(0) if self.queue else None

    def shutdown(self):
        pass


STATE = PlantState(t=0.0, x=0.0, y=0.0, yaw=0.0, speed=0.0, lateral_speed=0.0, yaw_rate=0.0,
                   steering_angle=0.0, wheel_speed=0.0)


def _drive(monkeypatch, cycles, stall_before=None, silent=range(0)):
    """`cycles` real-time cycles against the fake ECU; the bench stalls 150 ms before cycle
    `stall_before` (the ECU answers each VehicleState: nothing while the bench stalls); the ECU
    answers nothing in the cycles of `silent`."""
    clock = _Clock()
    monkeypatch.setattr(ecu_link, "time", types.SimpleNamespace(monotonic=clock.monotonic, sleep=clock.sleep))
    codec = Codec()
    bus = _EcuBus(codec)
    ecu = RealTimeCanEcu(bus, codec, CYCLE, timeout_s=0.1, timing=CycleTiming(CYCLE, probe=_FakeProbe()))
    cmd = DriveCommand(0.5, 0.0, Behavior.FOLLOW_LANE)
    for k in range(cycles):
        if k == stall_before:
            clock.now += 0.15
        bus.silent = k in silent
        ecu.actuate(k, dataclasses.replace(STATE, t=k * CYCLE), cmd if k % 2 == 0 else None)
        clock.now += 0.001  # the cycle's work
    return ecu


def test_realtime_ecu_a_stall_of_the_bench_is_not_ecu_lost(monkeypatch):
    ecu = _drive(monkeypatch, 60, stall_before=30)
    kinds = [kind for kind, _, _ in ecu.timing.take_events(final=True)]
    assert "overrun" in kinds
    assert ecu.timing.broken().startswith("bench overrun")  # 150 ms late: beyond what the ECU tolerates


def test_realtime_ecu_a_stall_then_an_ecu_gap_is_the_bench_overrun(monkeypatch):
    # the ECU answers nothing for the stall and 5 cycles after it (a reset, as a real ECU may)
    ecu = _drive(monkeypatch, 60, stall_before=30, silent=range(30, 35))
    assert len(ecu.timing.bench_gaps) == 1
    details = [d for kind, _, d in ecu.timing.take_events(final=True) if kind == "ecu_gap"]
    assert len(details) == 1 and "the bench's overrun, not the ECU's" in details[0]
    assert "ECU's answers were missing" in ecu.timing.broken()


def test_realtime_ecu_an_ecu_gap_without_a_stall_is_ecu_lost(monkeypatch):
    with pytest.raises(EcuLost, match=r"cycle \d+: no ActuatorCommand for 1[01]\d ms"):
        _drive(monkeypatch, 80, silent=range(30, 80))
