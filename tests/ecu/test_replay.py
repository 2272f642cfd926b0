"""Replay modes (b) ECU regression check and (c) re-drive (bench/replay.py), on a real run's log.

One run folder per module: `python -m bench run --layout loop` over the bus to the emulator process
(a few seconds), killed in a finally if it hangs. Altered copies of its can.log are written into
tmp folders; the run folder itself is never changed.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import can
import pytest

from bench.ecu.regression import FrameDifference, check_ecu
from bench.bus.can_log import ReplayError
from bench.cli.replay import main
from bench.evaluation.redrive import redrive
from bench.bus.can_log import read_log
from can_dbc.codec import Codec, EcuState, RejectReason

REPO = Path(__file__).resolve().parents[2]
CODEC = Codec()
DC, VS, AC, ST = (CODEC.frame_id(n) for n in ("DriveCommand", "VehicleState", "ActuatorCommand", "EcuStatus"))
CAN_ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG", "SELECTOR_BENCH_RUN_ID")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "run"
    env = {k: v for k, v in os.environ.items() if k not in CAN_ENV}
    proc = subprocess.Popen([sys.executable, "-m", "bench", "run", "--layout", "loop", "--out", str(out),
                             "--pilot", "expert"],
                            cwd=REPO, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, f"bench run failed ({proc.returncode}):\n{stdout}\n{stderr}"
    assert (out / "can.log").is_file()
    return out


# ----------------------------------------------------------------------------- log editing


def log_lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def frame_of(line: str) -> can.Message:
    _, _, frame, *_ = line.split()
    ident, data = frame.split("#")
    return can.Message(arbitration_id=int(ident, 16), data=bytes.fromhex(data), is_extended_id=False)


def with_data(line: str, data: bytes) -> str:
    ts, channel, frame, *rest = line.split()
    ident = frame.split("#")[0]
    return " ".join([ts, channel, f"{ident}#{data.hex().upper()}", *rest])


def write_log(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def mid_frames(lines: list[str], frame_id: int) -> list[int]:
    """Indices (0-based, = log index: the capture writes no blank lines) of frame_id's lines in the middle third."""
    n = len(lines)
    return [i for i in range(n // 3, 2 * n // 3) if frame_of(lines[i]).arbitration_id == frame_id]


# ----------------------------------------------------------------------------- (b) check


def test_check_fresh_log_is_identical(run_dir):
    messages = read_log(run_dir / "can.log")
    report = check_ecu(run_dir / "can.log")
    n_vs = sum(m.arbitration_id == VS for m in messages)
    n_ecu = sum(m.arbitration_id in (AC, ST) for m in messages)
    assert report.identical, report.format()
    assert report.differences == [] and report.only_in_log == [] and report.only_from_ecu == []
    assert report.ticks == n_vs == report.fed["VehicleState"] > 300
    assert report.compared == n_ecu == sum(report.logged_ecu_frames.values()) == sum(report.produced_ecu_frames.values())
    assert report.logged_ecu_frames["EcuStatus"] > 0 and report.fed["DriveCommand"] > 0
    assert report.first_difference is None
    assert "IDENTICAL" in report.format()


def test_check_finds_an_altered_drive_command(run_dir, tmp_path):
    lines = log_lines(run_dir / "can.log")
    # A DriveCommand mid-run at cruise, re-encoded 0.5 m/s slower with its counter and a correct CRC:
    # the ECU accepts it, brakes for a tick or two, and every ActuatorCommand before it stays the same.
    k = next(i for i in mid_frames(lines, DC) if CODEC.decode(frame_of(lines[i])).signals["TargetSpeed"] >= 0.8)
    decoded = CODEC.decode(frame_of(lines[k]))
    signals = dict(decoded.signals, TargetSpeed=round(decoded.signals["TargetSpeed"] - 0.5, 3))
    altered = CODEC.encode("DriveCommand", signals, decoded.counter)
    assert CODEC.decode(altered).crc_ok
    lines[k] = with_data(lines[k], bytes(altered.data))
    report = check_ecu(write_log(tmp_path / "can.log", lines))

    first_ac = next(i for i in range(k + 1, len(lines)) if frame_of(lines[i]).arbitration_id == AC)
    assert not report.identical
    first = report.first_difference
    assert isinstance(first, FrameDifference), report.format()
    assert (first.log_index, first.line, first.name) == (first_ac, first_ac + 1, "ActuatorCommand")
    assert first.signals["WheelSpeedTarget"][1] < first.signals["WheelSpeedTarget"][0]  # braking harder
    assert first.answer_to > k and first.note == ""  # the logged frame itself is intact
    assert all(d.name == "ActuatorCommand" and d.log_index > k for d in report.differences)
    assert report.only_in_log == [] and report.only_from_ecu == []
    assert report.fed["DriveCommand"] == sum(frame_of(line).arbitration_id == DC for line in lines)


def test_check_finds_exactly_the_altered_actuator_command(run_dir, tmp_path):
    lines = log_lines(run_dir / "can.log")
    k = mid_frames(lines, AC)[7]
    data = bytearray(frame_of(lines[k]).data)
    data[3] ^= 0x01  # WheelSpeedTarget's low byte; the logged CRC no longer matches
    lines[k] = with_data(lines[k], bytes(data))
    report = check_ecu(write_log(tmp_path / "can.log", lines))

    assert len(report.differences) == 1, report.format()
    d = report.differences[0]
    assert (d.log_index, d.line, d.name, d.got_name) == (k, k + 1, "ActuatorCommand", "ActuatorCommand")
    assert d.expected.endswith(bytes(data).hex().upper()) and d.got.startswith("120#")
    assert set(d.signals) == {"WheelSpeedTarget", "crc_ok"} and d.signals["crc_ok"] == [False, True]
    assert "CRC" in d.note
    assert report.first_difference is d
    assert report.only_in_log == [] and report.only_from_ecu == []
    assert f"line {k + 1}" in report.format()


def test_check_names_a_missing_and_a_duplicated_ecu_frame(run_dir, tmp_path):
    lines = log_lines(run_dir / "can.log")
    k = mid_frames(lines, AC)[3]
    missing = check_ecu(write_log(tmp_path / "missing.log", lines[:k] + lines[k + 1:]))
    assert missing.differences == [] and missing.only_in_log == [], missing.format()
    assert [o.name for o in missing.only_from_ecu] == ["ActuatorCommand"]
    only = missing.only_from_ecu[0]
    assert only.frame == f"120#{bytes(frame_of(lines[k]).data).hex().upper()}"
    assert frame_of(lines[only.log_index]).arbitration_id == VS and only.log_index < k  # the state it answers

    doubled = check_ecu(write_log(tmp_path / "doubled.log", lines[:k + 1] + lines[k:]))
    assert doubled.differences == [] and doubled.only_from_ecu == [], doubled.format()
    assert [(o.name, o.log_index) for o in doubled.only_in_log] == [("ActuatorCommand", k + 1)]


def test_check_feeds_stray_frames_like_the_bus(run_dir, tmp_path):
    """The emulator hears every frame on the bus and counts what it rejects: a stray frame in the log
    (here one the emulator never saw) shows in the next EcuStatus that reports UNKNOWN_ID."""
    lines = log_lines(run_dir / "can.log")
    stray = lines[0].split()[0] + " vcan0 7FF#0011223344556677 R"
    path = write_log(tmp_path / "stray.log", [lines[0], stray] + lines[1:])
    report = check_ecu(path)
    assert report.fed["other"] == 1
    assert len(report.differences) >= 1 and all(d.name == "EcuStatus" for d in report.differences), report.format()
    first = report.differences[0]
    assert first.signals == {"RejectCount": [0, 1]}
    logged = CODEC.decode(read_log(path)[first.log_index]).signals
    assert logged["RejectReason"] == RejectReason.UNKNOWN_ID


def test_check_refuses_a_real_time_log_with_one_line(run_dir, tmp_path, capsys):
    """A fresh real-time log was "DIFFERENT: 1648 frames differ", exit 1, with no word of why: its
    ECU ticked on its own clock and its frames carry receive times. Its run's config.json says so;
    a log without one says so by its timestamps (here the lockstep log's, given receive-time jitter)."""
    import random

    rng = random.Random(7)
    lines = log_lines(run_dir / "can.log")
    received = []
    for line in lines:
        ts, rest = line.split(" ", 1)
        t = float(ts.strip("()")) + rng.uniform(20e-6, 400e-6)  # delivery latency: tens to hundreds of us
        received.append(f"({t:.6f}) {rest}")
    copy = write_log(tmp_path / "rt.log", received)
    with pytest.raises(ReplayError, match=r"rt.log: cannot compare: a real-time log \(its timestamps are receive "
                                          r"times: only \d+% of its frames are stamped in bus time\)"):
        check_ecu(copy)

    folder = tmp_path / "rt"  # the lockstep frames as they are, in a run folder whose config says realtime
    folder.mkdir()
    config = json.loads((run_dir / "config.json").read_text())
    config["run"]["clock"] = "realtime"
    (folder / "config.json").write_text(json.dumps(config))
    shutil.copy(run_dir / "can.log", folder / "can.log")
    assert main(["check", str(folder / "can.log")]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith(f"replay: {folder / 'can.log'}: cannot compare: a real-time log (its run's "
                          f"{folder / 'config.json'} says clock realtime)")

    config["run"]["clock"] = "lockstep"  # the same files but for the clock: compared, identical
    (folder / "config.json").write_text(json.dumps(config))
    assert check_ecu(folder / "can.log").identical


def test_check_rejects_bad_input(tmp_path):
    with pytest.raises(ReplayError, match="no such file"):
        check_ecu(tmp_path / "nothing.log")
    empty = write_log(tmp_path / "empty.log", [])
    with pytest.raises(ReplayError, match="no VehicleState"):
        check_ecu(empty)


# ----------------------------------------------------------------------------- command line


def test_cli_exit_codes_and_reports(run_dir, tmp_path, capsys):
    log = run_dir / "can.log"
    assert main(["check", str(log)]) == 0
    assert "IDENTICAL" in capsys.readouterr().out

    lines = log_lines(log)
    k = mid_frames(lines, AC)[0]
    data = bytearray(frame_of(lines[k]).data)
    data[5] ^= 0x10
    lines[k] = with_data(lines[k], bytes(data))
    altered = write_log(tmp_path / "altered.log", lines)
    assert main(["check", str(altered), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["identical"] is False and report["first_difference"]["line"] == k + 1
    assert len(report["differences"]) == 1 and report["differences"][0]["name"] == "ActuatorCommand"


@pytest.mark.parametrize("damage", ["garbled", "truncated"])
def test_cli_malformed_log_names_file_and_line(run_dir, tmp_path, capsys, damage):
    lines = log_lines(run_dir / "can.log")
    if damage == "garbled":
        n = len(lines) // 2
        lines[n] = "this is no candump line"
    else:
        n = len(lines) - 1
        lines[n] = lines[n][: lines[n].index("#") + 6]  # cut mid-frame, as a killed writer leaves it: "120#AA1BB"
    bad = write_log(tmp_path / "can.log", lines)
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:{n + 1}:" in err

    run_copy = tmp_path / "run"
    run_copy.mkdir()
    for name in ("config.json", "route.json", "series.csv"):
        shutil.copy(run_dir / name, run_copy / name)
    shutil.copy(bad, run_copy / "can.log")
    assert main(["redrive", str(run_copy)]) == 2
    assert f"{run_copy / 'can.log'}:{n + 1}:" in capsys.readouterr().err


def test_cli_help_bus_and_bad_run_dir(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    # it said .asc/.blf were for `bus` only; check and redrive read them too
    for words in ("check LOG", "redrive RUN_DIR", "bus LOG", "exit status", "0 identical", "1 differences",
                  "or its .asc / .blf"):
        assert words in text
    with pytest.raises(SystemExit) as exc:
        main(["bus", "--help"])
    assert exc.value.code == 0
    bus_help = " ".join(capsys.readouterr().out.split())
    assert "python -m bench replay bus" in bus_help
    # --gap and --skip gave no default (python-can's 0.0001 s and 60 s)
    assert "--ignore-timestamps (default 0.0001)" in bus_help and "this, seconds (default 60)" in bus_help
    garbled = write_log(tmp_path / "x.log", ["(1.0) vcan0 12#00"])
    assert main(["bus", str(garbled)]) == 2  # replay_bus's own check, before it opens a bus
    assert f"{garbled}:1:" in capsys.readouterr().err
    assert main(["redrive", str(tmp_path)]) == 2
    assert "config.json: no such file" in capsys.readouterr().err


# ----------------------------------------------------------------------------- (c) redrive


def test_redrive_reproduces_the_run_exactly(run_dir):
    messages = read_log(run_dir / "can.log")
    n_vs = sum(m.arbitration_id == VS for m in messages)
    n_ac = sum(m.arbitration_id == AC for m in messages)
    report = redrive(run_dir)
    assert report.identical, report.format()
    assert report.actuator_commands == report.cycles == n_ac
    assert report.vehicle_states_compared == report.vehicle_states_identical == n_vs
    assert report.max_difference == {"Speed": 0.0, "YawRate": 0.0, "MeasuredSteeringAngle": 0.0}
    assert report.series_rows_compared == report.series_rows_identical > 100
    assert set(report.series_max_difference.values()) == {0.0}
    last = (run_dir / "series.csv").read_text().splitlines()[-1].split(",")
    assert report.final["cycle"] == n_ac and report.final["identical"]
    assert report.final["logged"] == {"x": float(last[1]), "y": float(last[2]), "yaw": float(last[3])}
    assert report.final["redriven"] == report.final["logged"]
    assert report.problems == []
    assert "IDENTICAL" in report.format()


def test_redrive_of_a_run_ended_by_its_time_limit_is_identical_and_a_lost_last_row_is_not(tmp_path):
    """A drive on its time limit ends after the last cycle's commands: series.csv's last row is the
    last pilot cycle before it (the log's ActuatorCommands run one cycle on); without that row the
    re-drive still names the mismatch."""
    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k not in CAN_ENV}
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--layout", "loop", "--out", str(out),
                           "--pilot", "expert", "--time-limit", "1.5", "--figures", "none"],
                          cwd=REPO, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 1 and "timeout" in proc.stdout, proc.stdout + proc.stderr
    report = redrive(out)
    assert report.identical and report.problems == [], report.format()
    assert report.final["cycle"] == report.cycles - 2
    series = out / "series.csv"
    series.write_text("".join(series.read_text().splitlines(keepends=True)[:-1]))
    report = redrive(out)
    assert not report.identical and any("series.csv ends at cycle" in p for p in report.problems), report.format()


def test_redrive_finds_an_altered_actuator_command(run_dir, tmp_path):
    run_copy = tmp_path / "run"
    run_copy.mkdir()
    for name in ("config.json", "route.json", "series.csv"):
        shutil.copy(run_dir / name, run_copy / name)
    lines = log_lines(run_dir / "can.log")
    k = mid_frames(lines, AC)[0]
    decoded = CODEC.decode(frame_of(lines[k]))
    assert decoded.signals["WheelSpeedTarget"] > 0.5 and decoded.signals["EcuMode"] == EcuState.ACTIVE
    altered = CODEC.encode("ActuatorCommand", dict(decoded.signals, WheelSpeedTarget=0.0), decoded.counter)
    lines[k] = with_data(lines[k], bytes(altered.data))
    write_log(run_copy / "can.log", lines)
    # Its cycle: the number of ActuatorCommands before it (one per cycle from 0).
    cycle = sum(frame_of(line).arbitration_id == AC for line in lines[:k])
    assert int(decoded.signals["CycleEcho"]) == cycle % 256

    report = redrive(run_copy)
    assert not report.identical
    assert report.differences, report.format()
    assert report.differences[0].cycle == cycle + 1  # the state right after the altered step
    assert report.differences[0].signals["Speed"][1] < report.differences[0].signals["Speed"][0]
    assert report.series_rows_identical < report.series_rows_compared
    assert not report.final["identical"]
    # Everything before the altered step still matches, row by row.
    assert report.series_rows_identical == sum(1 for line in (run_copy / "series.csv").read_text().splitlines()[1:]
                                               if round(float(line.split(",")[0]) * 100) <= cycle)


def test_redrive_cli_json_in_a_child_process(run_dir):
    """`python -m bench replay redrive RUN --json`: exit 0 and nothing but JSON on stdout (PyBullet's
    import banner goes to stderr)."""
    env = {k: v for k, v in os.environ.items() if k not in CAN_ENV}
    proc = subprocess.Popen([sys.executable, "-m", "bench", "replay", "redrive", str(run_dir), "--json"], cwd=REPO,
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    report = json.loads(stdout)
    assert report["identical"] is True and report["final"]["identical"] is True


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_check_and_redrive_read_the_runs_asc_and_blf_logs(run_dir, tmp_path, suffix, capsys):
    # replay --help said .asc/.blf were for `bus` only: check and redrive take them as they take can.log
    copy = tmp_path / "run"
    copy.mkdir()
    for name in ("config.json", "route.json", "series.csv"):
        shutil.copy(run_dir / name, copy / name)
    with can.Logger(str(copy / f"can{suffix}")) as writer:
        for message in can.LogReader(str(run_dir / "can.log")):
            writer.on_message_received(message)
    assert main(["check", str(copy / f"can{suffix}")]) == 0
    assert main(["redrive", str(copy), "--log", f"can{suffix}"]) == 0
    assert capsys.readouterr().out.count("IDENTICAL") == 2
