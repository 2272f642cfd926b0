"""A run's own timing (issue 14 part 3): in real time summary.json holds the timing block and a
stall of the bench is a BENCH_OVERRUN event and the run's result, not `ecu_lost`; in lockstep the
timing is not applicable. No assertion on how fast anything is."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from bench.drive.config import RunConfig
from bench.drive.expert import ExpertDriver, expert_config
from bench.drive.metrics import Event, EventKind, summarise
from bench.drive.plant_setup import plant_config_for
from bench.drive.regime import RegimeCheck
from bench.drive.run import drive_pilot, prepare

STALL_S = 0.15  # longer than the ECU's VehicleState timeout and the bench's contract


def _series(n: int = 50, arrive: bool = True) -> dict:
    t = np.arange(n) * 0.02
    return {"t": t, "lateral_offset": np.zeros(n), "target_speed": np.ones(n), "speed": np.ones(n),
            "progress": np.linspace(0, 1 if arrive else 0.5, n)}


def test_a_broken_timing_contract_is_the_result_whatever_the_car_did():
    events = [Event(0.98, EventKind.DESTINATION, 10.0, "0.01 m from the goal")]
    kept = summarise(_series(), events, 10.0)
    assert kept.result == "clean" and kept.success
    why = "bench overrun: a cycle started 150 ms late, beyond the 50 ms the ECU tolerates"
    broken = summarise(_series(), events + [Event(0.5, EventKind.BENCH_OVERRUN, 5.0, "late")], 10.0, bench_overrun=why)
    assert broken.result == "failed" and not broken.success and broken.reason == why
    interrupted = summarise(_series(), [Event(0.5, EventKind.INTERRUPTED, 5.0)], 10.0, bench_overrun=why)
    assert interrupted.reason == "interrupted"  # Ctrl-C still says so first
    # an overrun episode that kept the contract does not change the result
    assert summarise(_series(), events + [Event(0.5, EventKind.BENCH_OVERRUN, 5.0, "late")], 10.0).result == "clean"


class _StallingPilot:
    """The expert, but the bench's thread sleeps `STALL_S` once at its pilot cycle `at_cycle` (20 ms
    each): the bench itself stalled."""

    def __init__(self, pilot, at_cycle: int):
        self._pilot, self._at, self._calls = pilot, at_cycle, 0

    def command(self, x, y, yaw, speed, progress):
        self._calls += 1
        if self._calls == self._at:
            time.sleep(STALL_S)
        return self._pilot.command(x, y, yaw, speed, progress)

    def __getattr__(self, name):
        return getattr(self._pilot, name)


def _drive(tmp_path, clock: str, stall_at: int | None = None, time_limit: float = 2.5) -> tuple[dict, list]:
    config = RunConfig(layout="paper", out=str(tmp_path / clock), pilot="expert", clock=clock,
                       ecu="emulator" if clock == "realtime" else "inprocess", time_limit=time_limit)
    run = prepare(config)
    regime = RegimeCheck(config.effective_regime())
    pilot = ExpertDriver(run.route, expert_config(regime.regime))
    if stall_at is not None:
        pilot = _StallingPilot(pilot, stall_at)
    lines: list[str] = []
    drive_pilot(config, run, pilot, plant_config_for(config, grip=regime.regime.grip), {}, "test", lines.append,
                regime)
    summary = json.loads((tmp_path / clock / "summary.json").read_text())
    events = json.loads((tmp_path / clock / "events.json").read_text())
    summary["_lines"] = lines
    return summary, events


@pytest.mark.slow
def test_a_realtime_run_reports_its_own_timing_and_a_stall_is_the_bench_overrun(tmp_path):
    summary, events = _drive(tmp_path, "realtime", stall_at=50)  # at 1 s
    timing = summary["timing"]
    assert timing["applicable"] and timing["cycles"] > 0
    for key in ("lateness_ms", "period_jitter_ms"):
        assert set(timing[key]) == {"p50", "p99", "max"}
    for key in ("late_cycles", "missed_cycles", "longest_stall_ms", "run_delay_ms", "overruns",
                "ecu_gaps_from_bench", "contract_kept", "shield", "ecu_answers_missed_cycles"):
        assert key in timing
    assert timing["shield"]["scheduling"] and timing["shield"]["gc"]
    assert any(line.startswith("realtime ") and "shielded" in line for line in summary["_lines"])
    assert any(line.startswith("timing   lateness") for line in summary["_lines"])
    # the bench slept 150 ms in its own thread: its overrun, in events and as the result
    overruns = [e for e in events if e["kind"] == "bench_overrun"]
    assert overruns and all(e["t"] > 0.9 for e in overruns)
    assert timing["longest_stall_ms"] >= STALL_S * 1e3 - 20 and not timing["contract_kept"]
    assert not any(e["kind"] == "ecu_lost" for e in events)
    assert summary["result"] == "failed" and summary["reason"].startswith("bench overrun")


def test_a_lockstep_run_has_no_timing_to_report(tmp_path):
    summary, events = _drive(tmp_path, "lockstep", time_limit=0.5)
    assert summary["timing"]["applicable"] is False and "lockstep" in summary["timing"]["why"]
    assert not any(e["kind"] == "bench_overrun" for e in events)
