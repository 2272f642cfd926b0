"""The ECU conformance suite (`python -m bench ecu-check`): our emulator passes every requirement,
each deliberately broken emulator (`--defect`, bench/ecu/defects.py) fails exactly its own.

In process (the ECU logic behind `LoopbackEcu`, lockstep, a tenth of a second per check) and over
the host-local bus with the emulator process (`--spawn-emulator`), lockstep and real time.
"""

from __future__ import annotations

import json

import can
import e2e  # autosar-e2e, an independent AUTOSAR E2E Profile 11
import pytest

from bench.ecu import conformance as ecu_check
from bench.ecu.logic import ActuatorEcu, EcuConfig
from bench.ecu.conformance import REQUIREMENTS, LoopbackEcu, run_check
from bench.ecu.defects import DEFECTS, make_ecu
from can_dbc.codec import Codec, FrameRejected, RejectReason
from can_dbc.e2e import E2EStatus

CODEC = Codec()
EXPECTED_FAIL = {"no-watchdog": "R8", "no-crc-check": "R2", "no-rate-limit": "R9", "rejects-foreign": "R11",
                 "ignores-id-conflict": "R12"}


def _loopback(defect: str | None = None) -> LoopbackEcu:
    return LoopbackEcu(make_ecu(CODEC, EcuConfig.from_dbc(CODEC), lockstep=True, defect=defect))


def _failed(report) -> list[str]:
    return [r.id for r in report.results if not r.passed]


def test_every_defect_has_its_requirement():
    assert sorted(DEFECTS) == sorted(EXPECTED_FAIL)
    assert list(REQUIREMENTS) == [f"R{i}" for i in range(1, 13)]


def test_emulator_logic_passes_every_requirement():
    report = run_check(_loopback(), CODEC)
    assert report.passed, report.format()
    by_id = {r.id: r for r in report.results}
    # The evidence is frames with times, and the counts come from the ECU's own EcuStatus.
    for rid, reason in ecu_check.REASON_OF.items():
        r = by_id[rid]
        assert r.details["reason"] == reason.name
        assert r.details["count_increase"] == r.details["frames"] >= 1  # our ECU counts each exactly once
        assert any(e.tx and e.kind == "bad" for e in r.evidence)
        assert any(not e.tx and e.name == "EcuStatus" for e in r.evidence)
    assert by_id["R8"].details["safe_stop_after_ms"] == pytest.approx(100.0)
    assert by_id["R9"].details["accel"] == pytest.approx(2.0) and by_id["R9"].details["steer_rate"] == pytest.approx(6.0)
    text = report.format()
    for rid in REQUIREMENTS:
        assert f"\n{rid:<4} PASS" in text
    json.dumps(report.to_dict())  # JSON-ready


@pytest.mark.parametrize("defect", sorted(EXPECTED_FAIL))
def test_each_defect_fails_exactly_its_requirement(defect):
    report = run_check(_loopback(defect), CODEC)
    assert _failed(report) == [EXPECTED_FAIL[defect]], report.format()


class _ClockFromAnyVehicleStateEcu(ActuatorEcu):
    """Issue 12.1 back: the lockstep clock taken from a VehicleState before its E2E check."""

    def receive(self, msg: can.Message, now: float | None = None) -> str | None:
        if msg.arbitration_id == CODEC.frame_id("VehicleState") and not msg.is_extended_id:
            try:
                self._advance_clock(int(CODEC.decode(msg).signals["Cycle"]))
            except FrameRejected:
                pass
        return super().receive(msg, now)


class _ArmsWithoutFreshCommandsEcu(ActuatorEcu):
    """Leaves SAFE_STOP on a re-arm request alone, with no valid DriveCommand for seconds."""

    def _drive_fresh(self, now: float) -> bool:
        return self._arm_requested or super()._drive_fresh(now)


class _ArmsOnRejectedEcuControlEcu(ActuatorEcu):
    """Takes ArmRequest from an EcuControl that failed its checks (CRC, data ID, repeated counter)."""

    def receive(self, msg: can.Message, now: float | None = None) -> str | None:
        name = super().receive(msg, now)
        if name is None and msg.arbitration_id == CODEC.frame_id("EcuControl") and len(msg.data) == 8:
            self._arm_requested = bool(msg.data[1] & 0x10)
        return name


@pytest.mark.parametrize("ecu_class, requirement", [(_ClockFromAnyVehicleStateEcu, "R3"),
                                                    (_ArmsWithoutFreshCommandsEcu, "R8"),
                                                    (_ArmsOnRejectedEcuControlEcu, "R8")])
def test_a_rejected_vehicle_state_or_re_arm_that_changes_the_ecu_fails_its_requirement(ecu_class, requirement):
    """The suite sent bad DriveCommands only: each of these ECUs passed all twelve requirements."""
    report = run_check(LoopbackEcu(ecu_class(CODEC, EcuConfig.from_dbc(CODEC))), CODEC)
    assert _failed(report) == [requirement], report.format()


def test_an_ecu_that_ran_before_is_checked_the_same():
    """An ECU that another pilot left ACTIVE, with other counters and another plant cycle count:
    the check re-arms it and it passes (this found the drive-cycle catch-up bug in bench/ecu/logic.py)."""
    loop = LoopbackEcu(ActuatorEcu(CODEC, EcuConfig.from_dbc(CODEC)))
    assert run_check(loop, CODEC).passed
    report = run_check(loop, CODEC)
    assert report.passed, report.format()
    assert "re-arm request" in report.results[0].summary


class _E2EFirstEcu(ActuatorEcu):
    """An ECU whose AUTOSAR E2E library (E2E_P11Check, here autosar-e2e's check) runs before the DBC
    ranges: a DriveCommand that fails it, counter 15 included, is an E2E ERROR, counted CRC_ERROR."""

    def receive(self, msg: can.Message, now: float | None = None) -> str | None:
        if (msg.arbitration_id == CODEC.frame_id("DriveCommand") and not msg.is_extended_id and len(msg.data) == 8
                and not e2e.p11.e2e_p11_check(bytearray(msg.data), CODEC.data_id("DriveCommand"))):
            self._reject(RejectReason.CRC_ERROR)
            self._drive_validity.update(E2EStatus.ERROR)
            return None
        return super().receive(msg, now)


class _SilentOnCounter15Ecu(ActuatorEcu):
    """Drops a DriveCommand with counter 15 without counting it anywhere."""

    def receive(self, msg: can.Message, now: float | None = None) -> str | None:
        if msg.arbitration_id == CODEC.frame_id("DriveCommand") and len(msg.data) == 8 and msg.data[1] & 0x0F == 15:
            return None
        return super().receive(msg, now)


def test_an_ecu_counting_counter_15_as_an_e2e_error_passes():
    """Profile 11 calls counter 15 an ERROR, as a bad CRC: R6 takes it under CRC_ERROR (beyond R2's
    own frames) as well as under OUT_OF_RANGE; an ECU that counts it nowhere fails R6."""
    report = run_check(LoopbackEcu(_E2EFirstEcu(CODEC, EcuConfig.from_dbc(CODEC))), CODEC)
    assert report.passed, report.format()
    r6 = next(r for r in report.results if r.id == "R6")
    assert r6.details["counted_as_crc_error"] == 1 and r6.details["count_increase"] == r6.details["frames"] - 1
    assert "counter 15 counted as CRC_ERROR" in r6.summary
    report = run_check(LoopbackEcu(_SilentOnCounter15Ecu(CODEC, EcuConfig.from_dbc(CODEC))), CODEC)
    assert _failed(report) == ["R6"], report.format()


def test_the_report_names_the_e2e_profile(capsys):
    report = run_check(_loopback(), CODEC)
    expected = "AUTOSAR E2E Profile 11, data ID mode BOTH (variant 11A); CRC byte 0, counter in the low nibble of byte 1"
    assert report.to_dict()["e2e"] == expected
    assert report.format().splitlines()[2] == f"e2e        {expected}"


def _main_json(capsys, *argv: str) -> tuple[int, dict]:
    code = ecu_check.main(["--json", *argv])
    return code, json.loads(capsys.readouterr().out)


def test_spawned_emulator_passes_over_the_bus(capsys):
    code, report = _main_json(capsys, "--spawn-emulator")
    assert code == 0, json.dumps(report, indent=1)[:4000]
    assert report["passed"] and report["clock"] == "lockstep" and "host-local" in report["bus"]
    assert [r["id"] for r in report["requirements"] if r["passed"]] == list(REQUIREMENTS)
    r2 = next(r for r in report["requirements"] if r["id"] == "R2")
    assert r2["evidence"][0]["dir"] == "TX" and r2["evidence"][0]["frame"].startswith("100#")


@pytest.mark.parametrize("defect", sorted(EXPECTED_FAIL))
def test_spawned_defective_emulator_fails_exactly_its_requirement(capsys, defect):
    code, report = _main_json(capsys, "--spawn-emulator", "--emulator-defect", defect)
    assert code == 1
    assert f"DEFECT {defect}" in report["ecu"]
    assert [r["id"] for r in report["requirements"] if not r["passed"]] == [EXPECTED_FAIL[defect]]


def test_spawned_emulator_passes_in_real_time(capsys):
    """About 7 s of wall clock (the script's ~700 plant cycles of 10 ms), little CPU."""
    code, report = _main_json(capsys, "--spawn-emulator", "--clock", "realtime")
    failed = {r["id"]: r["summary"] for r in report["requirements"] if not r["passed"]}
    assert code == 0, failed
    assert report["clock"] == "realtime"


def test_no_ecu_on_the_bus_fails_and_says_so(capsys):
    code = ecu_check.main(["-i", "udp_multicast", "--reply-timeout", "0.05"])
    out = capsys.readouterr().out
    assert code == 1
    assert "ABORTED: no ActuatorCommand for 5 cycles in a row" in out
    assert "R1   FAIL" in out and "0/12 requirements passed" in out


def test_the_check_reaches_an_ecu_on_the_bus_its_python_can_options_name(capsys):
    """One spelling of the bus options (issue 13): python-can's -i/-c/--bus-kwargs and --run-id, as the
    emulator takes them; here an emulator started apart, as a real ECU would be."""
    import subprocess
    import sys

    from bench.bus.child import ChildProcess
    from bench.bus.selection import new_run_id, resolve_bus_config
    from bench.ecu.emulator import READY_PREFIX

    run_id = new_run_id()
    bus = resolve_bus_config(run_id=run_id)  # vcan0 where it exists, else this run id's host-local bus
    with ChildProcess("actuator emulator", "bench.ecu.emulator", [*bus.to_cli_args(), "--ignore-sigint"],
                      READY_PREFIX):
        code, report = _main_json(capsys, *bus.to_cli_args())
        assert code == 0 and report["passed"], json.dumps(report, indent=1)[:3000]
        assert str(bus.channel) in report["bus"]
        if bus.host_local and bus.interface == "udp_multicast":
            code, report = _main_json(capsys, "--run-id", run_id)  # the same bus, by its run id alone
            assert code == 0 and report["passed"] and f"run id {run_id!r}" in report["bus"]
    # the old spelling is gone, said in one line
    proc = subprocess.run([sys.executable, "-m", "bench", "ecu-check", "--bus-interface", "socketcan"],
                          capture_output=True, text=True, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert proc.returncode == 2 and len(lines) == 1 and "unrecognized arguments: --bus-interface" in lines[0]


def test_a_bus_that_cannot_be_opened_is_one_line_and_exit_2_from_the_command_line():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "bench", "ecu-check", "-i", "socketcan", "-c", "nonexistent9"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("ecu-check: ") and "nonexistent9" in proc.stderr


def test_bad_input_exits_2(capsys):
    assert ecu_check.main(["--emulator-defect", "no-watchdog"]) == 2
    assert ecu_check.main(["--reply-timeout", "0"]) == 2
    assert ecu_check.main(["--watchdog-cycles", "9"]) == 2
    assert ecu_check.main(["-i", "socketcan", "-c", "nonexistent9"]) == 2
    err = capsys.readouterr().err
    assert "--emulator-defect needs --spawn-emulator" in err and "nonexistent9" in err


def test_received_frames_are_timed_by_their_arrival_not_by_when_the_checker_read_them():
    """A loaded host delays the checker's reading, not the ECU's frames: where the interface gives
    a receive timestamp (SocketCAN, udp_multicast), that is the frame's time."""
    import time as _time

    import can

    from bench.ecu.conformance import Session
    from bench.ecu.logic import EcuConfig
    from can_dbc.codec import Codec

    codec = Codec()
    session = Session(None, codec, EcuConfig.from_dbc(codec))
    _time.sleep(0.3)
    arrived_earlier = can.Message(arbitration_id=0x120, data=bytes(8), timestamp=_time.time() - 0.2)
    assert session._arrival(arrived_earlier) == pytest.approx(session.now() - 0.2, abs=0.02)
    no_stamp = can.Message(arbitration_id=0x120, data=bytes(8), timestamp=0.0)
    assert session._arrival(no_stamp) == pytest.approx(session.now(), abs=0.02)
    implausible = can.Message(arbitration_id=0x120, data=bytes(8), timestamp=12345.0)  # another clock
    assert session._arrival(implausible) == pytest.approx(session.now(), abs=0.02)


def _r9(report: dict) -> dict:
    return next(r for r in report["requirements"] if r["id"] == "R9")


def test_declared_limits_are_what_r9_judges_and_what_a_spawned_emulator_applies(capsys):
    """--max-accel/--max-decel/--max-steer-rate: the limits the ECU declares (a real ECU's, as a
    run's regime gives them). Our emulator spawned with lower ones passes R9 judged against them
    (so it applies them), and one at its defaults fails R9 against the lower declaration (it brakes
    harder than declared)."""
    from bench.bus.child import ChildProcess
    from bench.bus.selection import new_run_id, resolve_bus_config
    from bench.ecu.emulator import READY_PREFIX

    low = ("--max-accel", "1.0", "--max-decel", "1.2", "--max-steer-rate", "3")
    code, report = _main_json(capsys, "--spawn-emulator", *low)
    assert code == 0 and report["passed"], json.dumps(_r9(report), indent=1)[:3000]
    measured = _r9(report)["details"]
    assert measured["limits"] | {"max_speed": 0, "max_steer": 0} == {
        "max_accel": 1.0, "max_decel": 1.2, "max_steer_rate": 3.0, "max_speed": 0, "max_steer": 0}
    assert (measured["accel"], measured["decel"], measured["steer_rate"]) == pytest.approx((1.0, 1.2, 3.0), abs=0.01)
    bus = resolve_bus_config(run_id=new_run_id())
    with ChildProcess("actuator emulator", "bench.ecu.emulator", [*bus.to_cli_args(), "--ignore-sigint"],
                      READY_PREFIX):
        code, report = _main_json(capsys, *bus.to_cli_args(), "--max-decel", "1.2")
    failed = [r["id"] for r in report["requirements"] if not r["passed"]]
    assert code == 1 and failed == ["R9"], json.dumps(_r9(report), indent=1)[:3000]


@pytest.mark.parametrize("tool, flag, value, says", [
    ("emulator", "--max-decel", "nan", "--max-decel must be a finite number in (0, 20] m/s^2, got nan"),
    ("emulator", "--max-accel", "0", "--max-accel must be a finite number in (0, 20] m/s^2, got 0.0"),
    ("emulator", "--max-steer-rate", "1e9", "--max-steer-rate must be a finite number in (0, 100] rad/s"),
    ("ecu-check", "--max-decel", "-1", "--max-decel must be a finite number in (0, 20] m/s^2, got -1.0"),
])
def test_a_bad_limit_is_one_line_and_exit_2(tool, flag, value, says):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "bench", tool, flag, value], capture_output=True, text=True,
                          timeout=60)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    assert says in lines[0], lines
