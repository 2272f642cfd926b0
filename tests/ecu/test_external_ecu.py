"""An external ECU by configuration only: the bench starts no emulator and drives whatever ECU is
on the bus python-can's configuration names. Here the "real ECU" is our emulator, started apart."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.ecu.emulator import READY_PREFIX
from bench.bus.selection import new_run_id, resolve_bus_config
from bench.bus.child import ChildProcess

REPO = Path(__file__).resolve().parents[2]
CAN_ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", "CAN_BITRATE")


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_bench_drives_an_external_ecu_named_by_python_can_config(tmp_path, clock):
    bus = resolve_bus_config(run_id=new_run_id())  # vcan0 where it exists, else a fresh host-local bus
    env = {k: v for k, v in os.environ.items() if k not in CAN_ENV}
    env.update(bus.to_env())  # CAN_INTERFACE / CAN_CHANNEL / CAN_CONFIG: the ecosystem's convention
    out = tmp_path / "run"
    with ChildProcess("external ECU", "bench.ecu.emulator", [*bus.to_cli_args(), "--clock", clock],
                      READY_PREFIX) as ecu:
        proc = subprocess.run([sys.executable, "-m", "bench", "run", "--pilot", "expert", "--layout", "loop",
                               "--ecu", "external", "--clock", clock, "--out", str(out), "--time-limit", "40"],
                              cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
        assert ecu.pid is not None
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "external ECU" in proc.stdout and "emulator pid" not in proc.stdout  # the bench started none
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and summary["ecu"] == "external"
    assert (out / "can.log").stat().st_size > 0  # the capture still listens



@pytest.mark.slow
def test_a_long_running_external_ecu_serves_run_after_run(tmp_path):
    """A real ECU stays powered between runs: its E2E check holds the last run's counters. The
    second run's first frames are a counter jump to it; the bench repeats its first VehicleState
    until the ECU answers (it resynchronised on the first), so every run gets through."""
    bus = resolve_bus_config(run_id=new_run_id())
    env = {k: v for k, v in os.environ.items() if k not in CAN_ENV}
    env.update(bus.to_env())
    with ChildProcess("external ECU", "bench.ecu.emulator", [*bus.to_cli_args(), "--clock", "lockstep"],
                      READY_PREFIX):
        for n in range(2):
            out = tmp_path / f"run{n}"
            proc = subprocess.run([sys.executable, "-m", "bench", "run", "--pilot", "expert", "--layout", "loop",
                                   "--ecu", "external", "--out", str(out), "--time-limit", "40"],
                                  cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
            assert proc.returncode == 0, f"run {n}: " + proc.stdout[-2000:] + proc.stderr[-2000:]
            assert json.loads((out / "summary.json").read_text())["success"], n


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_the_emulator_sent_sigterm_again_and_again_still_ends_cleanly(clock):
    """A run signals its emulator once it stops (beside the capture, in lockstep) and a user may
    too: repeated SIGTERMs while it ends must not turn its clean exit into a death by signal."""
    import signal
    import time

    bus = resolve_bus_config(run_id=new_run_id())
    emulator = ChildProcess("actuator emulator", "bench.ecu.emulator", [*bus.to_cli_args(), "--clock", clock],
                            READY_PREFIX)
    emulator.terminate()
    while emulator.running():
        try:
            emulator.popen.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            break
        time.sleep(0.002)
    assert emulator.stop() == 0, emulator.stderr_text[-500:]


def test_emulator_refuses_a_negative_parent_pid(capsys):
    """--parent-pid -5 was taken: the emulator said READY and ended at once with exit 0."""
    from bench.ecu.emulator import main

    assert main(["--parent-pid", "-5", "--run-id", "unused"]) == 2
    assert capsys.readouterr().err.strip() == ("actuator_emulator: --parent-pid: a process ID >= 0 (0: never end "
                                               "with a parent), got -5")
