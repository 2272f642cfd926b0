"""A run keeps its work when something goes wrong (issue 12, "Losing work"): the capture process
killed mid-run, Ctrl-C, the ECU lost, a full disk under the capture, a read-only or full run folder.

In process where the logic allows it (drive() with the ECU logic in process, stand-ins for a
capture, a short write); with real processes where the fault is a process's or the disk's: the
bench run on the host-local bus, its capture killed by SIGKILL, SIGINT to its process group, the
capture under a file size limit (RLIMIT_FSIZE: works without root), tmpfs folders read-only or too
small (skipped with the reason where mounting is not permitted).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bench.bus.selection import host_local_channel, new_run_id, open_bus, resolve_bus_config
from bench.bus.capture import CaptureWatch, OnCaptureLoss, log_extent
from bench.drive.config import build_config
from bench.drive.loop import DriveConfig, DriveInterrupted, drive
from bench.nodes.ecu_link import EcuLost, InProcessEcu
from bench.drive.expert import ExpertDriver
from bench.drive.metrics import COLUMNS, EventKind, TimeSeriesWriter, read_time_series
from bench.output import HeldCtrlC, OutputError, WholeLineFile, check_writable
from bench.drive.plant_setup import bench_plant_config
from bench.plant.simulator import Plant
from bench.bus.can_log import LogFormatError, read_candump
from bench.nodes.route_link import RouteService
from can_dbc.codec import Codec
from selector.config_checks import ConfigError
from selector.route_requests import RouteState
from selector.route_planner import RoutePlanner
from track_tiles.layout import load_layout, route_pose_world
from track_tiles.opendrive_export import write_opendrive
from track_tiles.spec import DEFAULT_SPEC
from track_tiles.surface import RoadSurface

REPO = Path(__file__).resolve().parents[2]
CODEC = Codec()
CAN_ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG", "SELECTOR_BENCH_RUN_ID")
LOG_LINE = re.compile(r"^\(\d+\.\d{6}\) vcan0 (?:[0-9A-F]{3}|[0-9A-F]{8})#(?:R|(?:[0-9A-F]{2}){0,8}) R\n$")
PYBULLET_BANNER = "pybullet build time"  # PyBullet's C stdio line at import, not the bench's


# ----------------------------------------------------------------------------- helpers


def env() -> dict[str, str]:
    clean = {k: v for k, v in os.environ.items() if k not in CAN_ENV}
    clean["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    return clean


def sigint_as_in_a_terminal() -> None:
    """In the child before exec: SIGINT at its default, as a shell gives a foreground job. A suite
    started in the background (`nohup`, `&` without job control) has SIGINT ignored, and a child
    inherits that: Python then installs no KeyboardInterrupt at all."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def bench_run(*args: str) -> subprocess.Popen:
    """`python -m bench run ARGS` in a session of its own (so a SIGINT to its group is a terminal's Ctrl-C)."""
    return subprocess.Popen([sys.executable, "-m", "bench", "run", *args], cwd=REPO, env=env(),
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=sigint_as_in_a_terminal)


def finish(proc: subprocess.Popen, timeout: float = 120) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()


def our_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith(PYBULLET_BANNER)]


def wait_for_pids(proc: subprocess.Popen, timeout: float = 90) -> tuple[int | None, int]:
    """Read the run's stdout until it names its processes: (emulator pid or None, capture pid)."""
    deadline = time.monotonic() + timeout
    for line in proc.stdout:
        m = re.search(r"(?:emulator pid (\d+).*)?capture pid (\d+)", line)
        if m:
            return (int(m.group(1)) if m.group(1) else None), int(m.group(2))
        assert time.monotonic() < deadline, "the run did not start its processes"
    raise AssertionError(f"the run ended before it started its processes: {proc.stderr.read()}")


def ctrl_c_while_driving(proc: subprocess.Popen, series: Path, presses: int = 1) -> str:
    """Once the run's `series` has 50 rows, SIGINT to its process group `presses` times 5 ms apart
    (a terminal's Ctrl-C); the run's stderr once it ended (killed if it does not within 60 s)."""
    try:
        wait_rows(series, 50, timeout=120)
        for _ in range(presses):
            os.killpg(proc.pid, signal.SIGINT)
            time.sleep(0.005)
        return finish(proc, timeout=60)[1]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def wait_rows(path: Path, rows: int, timeout: float = 60) -> None:
    """Until the run's series.csv has `rows` rows: it is driving."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.is_file() and path.read_text().count("\n") > rows:
            return
        time.sleep(0.02)
    raise AssertionError(f"{path} did not reach {rows} rows")


@contextlib.contextmanager
def tmpfs(path: Path, options: str):
    """A tmpfs at `path` (skip with the reason where mounting is not permitted)."""
    path.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or proc.returncode}); "
                    "the in-process tests cover the same logic")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def assert_whole_lines(path: Path, pattern: re.Pattern | None = None) -> list[str]:
    text = path.read_bytes().decode("utf-8")
    assert text == "" or text.endswith("\n"), f"{path} ends in a torn line: {text[-60:]!r}"
    lines = text.splitlines(keepends=True)
    if pattern is not None:
        bad = [line for line in lines if not pattern.match(line)]
        assert not bad, bad[:3]
    return lines


def route_status_states(log: Path) -> list[RouteState]:
    return [RouteState(CODEC.decode(m).signals["RouteState"]) for m in read_candump(log)
            if m.arbitration_id == CODEC.frame_id("RouteStatus")]


def loop_route(tmp_path):
    layout = load_layout("loop")
    spec = layout.routes["default"]
    planner = RoutePlanner.from_file(write_opendrive(layout, tmp_path / "loop.xodr", date="2026-01-01"))
    off = DEFAULT_SPEC.lane_centre_offset
    route = planner.plan(route_pose_world(layout, spec.start, off), route_pose_world(layout, spec.goal, off)[:2])
    return layout, planner, route


def in_process_drive(tmp_path, actuation=None, pilot=None, **kw):
    layout, planner, route = loop_route(tmp_path)
    pilot = pilot or ExpertDriver(route)
    with Plant(layout, bench_plant_config()) as plant:
        return drive(plant, route, pilot, RoadSurface(layout), tmp_path / "series.csv",
                     actuation or InProcessEcu(CODEC), **kw)


class CaptureLostAt:
    """A capture watch whose process is found ended at run time `t_lost`."""

    def __init__(self, t_lost: float) -> None:
        self.t_lost = t_lost
        self.checks = 0

    def check(self, t: float) -> str | None:
        self.checks += 1
        if t >= self.t_lost and self.t_lost >= 0:
            self.t_lost = -1.0
            return "capture process was killed by SIGKILL"
        return None


# ----------------------------------------------------------------------------- 3: the capture lost


def test_lost_capture_is_an_event_and_the_drive_goes_on_by_default(tmp_path):
    watch = CaptureLostAt(1.0)
    result = in_process_drive(tmp_path, capture=watch)
    lost = [e for e in result.events if e.kind is EventKind.CAPTURE_LOST]
    assert len(lost) == 1 and lost[0].t == pytest.approx(1.0, abs=0.021) and "SIGKILL" in lost[0].detail
    assert result.summary.success and watch.checks > 100  # checked every pilot cycle


def test_lost_capture_with_stop_brakes_to_a_standstill_and_fails_the_run(tmp_path):
    result = in_process_drive(tmp_path, capture=CaptureLostAt(1.0),
                              config=DriveConfig(on_capture_loss=OnCaptureLoss.STOP))
    kinds = [e.kind for e in result.events]
    assert EventKind.CAPTURE_LOST in kinds and EventKind.RUN_STOPPED in kinds
    assert not result.summary.success and "capture" in result.summary.reason
    series = read_time_series(result.series_path)
    assert abs(series["speed"][-1]) <= 0.05
    assert series["t"][-1] < 4.0  # stopped soon after the loss, not at the goal
    after = series["t"] > 1.02
    assert after.any() and (series["target_speed"][after] == 0).all()


class _StubPopen:
    def __init__(self) -> None:
        self.returncode = None

    def poll(self):
        return self.returncode


class _StubCapture:
    """What CaptureWatch reads of a CaptureProcess: its popen, end(), log path, stderr, its clock."""

    def __init__(self, log_path: Path, lockstep: bool = False) -> None:
        self.popen = _StubPopen()
        self.log_path = log_path
        self.stderr_text = ""
        self.lockstep = lockstep

    def end(self):
        from bench.bus.capture import CaptureResult

        return CaptureResult(None, self.popen.returncode if self.popen.returncode is not None else 0,
                             {"log": self.log_path})


def test_capture_watch_says_up_to_which_run_time_the_log_holds(tmp_path):
    log = tmp_path / "can.log"
    capture = _StubCapture(log)
    watch = CaptureWatch(capture)
    with can.CanutilsLogWriter(log, channel="vcan0") as writer:
        for k in range(5):
            assert watch.check(k * 0.02) is None
            writer.on_message_received(can.Message(timestamp=time.time(), arbitration_id=0x110, data=bytes(8)))
            time.sleep(0.005)
    capture.popen.returncode = -signal.SIGKILL
    for k in range(5, 8):
        time.sleep(0.005)
        detail = watch.check(k * 0.02)
        if detail is not None:
            break
    assert detail == "capture process was killed by SIGKILL; can.log holds 5 frames, up to run time 0.08 s"
    block = watch.summary()
    assert block["complete"] is False and block["frames"] == 5 and block["until_t"] == pytest.approx(0.08)
    assert block["lost_at_t"] == pytest.approx(0.10) and block["returncode"] == -9
    assert log_extent(log).frames == 5 and not log_extent(log).torn


def test_capture_watch_reads_a_lockstep_log_in_bus_time(tmp_path):
    """A lockstep log's stamps are bus time (bench.bus.bus_time): its first line is the run's start,
    one plant cycle before t = 0, whatever the wall clock did."""
    log = tmp_path / "can.log"
    capture = _StubCapture(log, lockstep=True)
    watch = CaptureWatch(capture)
    with can.CanutilsLogWriter(log, channel="vcan0") as writer:
        for k in range(9):  # the first frame, then VehicleStates of cycles 0..7 at 10 ms of bus time
            writer.on_message_received(can.Message(timestamp=5000.0 + k * 0.01, arbitration_id=0x110, data=bytes(8)))
    capture.popen.returncode = -signal.SIGKILL
    assert watch.check(0.5) == "capture process was killed by SIGKILL; can.log holds 9 frames, up to run time 0.07 s"
    assert watch.summary()["until_t"] == pytest.approx(0.07) and watch.summary()["timestamps"] == "bus time"


@pytest.mark.slow
def test_killed_capture_mid_run_keeps_summary_events_and_report(tmp_path):
    """kill -9 of the capture during a network run: the run notices at once, drives on to its goal,
    and writes summary (capture incomplete, up to when), events and a report that says so."""
    out = tmp_path / "run"
    proc = bench_run("--strategy", "interpolation", "--out", str(out))
    try:
        _, capture_pid = wait_for_pids(proc)
        wait_rows(out / "interpolation" / "series.csv", 100)
        os.kill(capture_pid, signal.SIGKILL)
        stdout, stderr = finish(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in stderr, stderr
    assert proc.returncode == 0, stderr
    run = out / "interpolation"
    summary = json.loads((run / "summary.json").read_text())
    capture = summary["capture"]
    log_lines = assert_whole_lines(run / "can.log")
    assert capture["complete"] is False and capture["returncode"] == -signal.SIGKILL
    assert capture["frames"] == len(log_lines) > 0
    assert capture["until_t"] <= capture["lost_at_t"] < summary["duration"]
    events = json.loads((run / "events.json").read_text())
    lost = [e for e in events if e["kind"] == "capture_lost"]
    assert len(lost) == 1 and lost[0]["t"] == capture["lost_at_t"] and "SIGKILL" in lost[0]["detail"]
    assert summary["success"] is True  # the drive's result stands: on_capture_loss continue
    assert "capture  LOST at t=" in stdout and "INCOMPLETE" in stdout
    report = (out / "report.html").read_text()
    assert "INCOMPLETE" in report and f"up to t={capture['until_t']:.2f} s" in report


@pytest.mark.slow
def test_killed_capture_with_on_capture_loss_stop_brakes_and_ends_the_run(tmp_path):
    out = tmp_path / "run"
    proc = bench_run("--pilot", "expert", "--out", str(out), "--on-capture-loss", "stop")
    try:
        _, capture_pid = wait_for_pids(proc)
        wait_rows(out / "series.csv", 50)
        os.kill(capture_pid, signal.SIGKILL)
        stdout, stderr = finish(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in stderr and proc.returncode == 1, stderr  # the expert's drive failed: stopped
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is False and "capture" in summary["reason"]
    assert summary["capture"]["complete"] is False
    kinds = [e["kind"] for e in json.loads((out / "events.json").read_text())]
    assert kinds[-2:] == ["capture_lost", "run_stopped"]
    series = read_time_series(out / "series.csv")
    assert abs(series["speed"][-1]) <= 0.05 and summary["completion_pct"] < 90
    assert json.loads((out / "config.json").read_text())["run"]["on_capture_loss"] == "stop"


def test_on_capture_loss_is_a_validated_option(tmp_path):
    assert build_config(on_capture_loss="stop").on_capture_loss is OnCaptureLoss.STOP
    assert build_config().on_capture_loss is OnCaptureLoss.CONTINUE
    bad = tmp_path / "run.yaml"
    bad.write_text("on_capture_loss: halt\n")
    with pytest.raises(ConfigError, match=re.escape(f"{bad}:1: `on_capture_loss` must be one of continue, stop")):
        build_config(bad)
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--config", str(bad), "--out", str(tmp_path / "x")],
                          cwd=REPO, env=env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert our_lines(proc.stderr) == [f"error: {bad}:1: `on_capture_loss` must be one of continue, stop, got 'halt'"]


# ----------------------------------------------------------------------------- 4: Ctrl-C


class SentFrames(InProcessEcu):
    def __init__(self, codec) -> None:
        super().__init__(codec)
        self.sent: list[can.Message] = []

    def send_frames(self, frames) -> None:
        self.sent.extend(frames)
        super().send_frames(frames)


def test_ctrl_c_in_a_drive_ends_it_with_its_result_and_a_final_aborted_status(tmp_path):
    layout, planner, route = loop_route(tmp_path)
    link = SentFrames(CODEC)
    interrupted_at = 2.0

    class Pilot(ExpertDriver):
        def command(self, x, y, yaw, speed, progress):
            if plant.state().t >= interrupted_at:
                raise KeyboardInterrupt
            return super().command(x, y, yaw, speed, progress)

    with Plant(layout, bench_plant_config()) as plant:
        with pytest.raises(DriveInterrupted) as caught:
            drive(plant, route, Pilot(route), RoadSurface(layout), tmp_path / "series.csv", link,
                  route_service=RouteService(CODEC, planner, 1.5))
    result = caught.value.result
    assert isinstance(caught.value, KeyboardInterrupt)  # callers that only stop still stop
    assert [e.kind for e in result.events][-1] is EventKind.INTERRUPTED
    assert result.summary.reason == "interrupted" and not result.summary.success
    series = read_time_series(result.series_path)
    assert series["t"][-1] == pytest.approx(interrupted_at - 0.02, abs=0.011)
    final = [CODEC.decode(m).signals["RouteState"] for m in link.sent[-3:]]
    assert final == [int(RouteState.ABORTED)] * 3


@pytest.mark.slow
def test_ctrl_c_of_a_run_writes_summary_events_and_sends_aborted(tmp_path):
    """SIGINT to the whole process group (a terminal's Ctrl-C) while the expert drives over the bus."""
    out = tmp_path / "run"
    proc = bench_run("--pilot", "expert", "--out", str(out), "--time-limit", "600")
    pids = []
    try:
        pids = [p for p in wait_for_pids(proc) if p]
        wait_rows(out / "series.csv", 50)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = finish(proc, timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr
    lines = our_lines(stderr)
    assert len(lines) == 1 and lines[0].startswith("interrupted at t=") and "summary.json, events.json" in lines[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "interrupted" and summary["success"] is False
    assert summary["capture"]["complete"] is True  # the capture was stopped after the last frame
    events = json.loads((out / "events.json").read_text())
    assert [e["kind"] for e in events][-1] == "interrupted"
    assert (out / "speed.png").is_file() and (out / "path.png").is_file()
    assert_whole_lines(out / "can.log", LOG_LINE)
    states = route_status_states(out / "can.log")
    assert states[-3:] == [RouteState.ABORTED] * 3 and RouteState.ABORTED not in states[:-3]
    time.sleep(0.5)
    for pid in pids:  # the emulator and the capture ended with the run
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()


@pytest.mark.slow
def test_ctrl_c_during_the_second_strategy_reports_both(tmp_path):
    """The report is written over the strategies that ran: the finished one and the interrupted one."""
    out = tmp_path / "run"
    proc = bench_run("--strategy", "basic,interpolation", "--out", str(out))
    stderr = ctrl_c_while_driving(proc, out / "interpolation" / "series.csv")
    assert proc.returncode == 130, stderr
    lines = our_lines(stderr)
    assert len(lines) == 1 and lines[0].startswith("interrupted at t=") and "report.html" in lines[0], lines
    assert json.loads((out / "basic" / "summary.json").read_text())["success"] is True
    assert json.loads((out / "interpolation" / "summary.json").read_text())["reason"] == "interrupted"
    report = json.loads((out / "report.json").read_text())["runs"]
    assert set(report) == {"basic", "interpolation"} and report["interpolation"]["reason"] == "interrupted"
    assert "INTERRUPTED" in (out / "report.html").read_text()


def test_held_ctrl_c_counts_sigint_and_restores_the_handler():
    """Inside HeldCtrlC, SIGINT is counted and never raised; nested, the inner shares the outer's
    count; after the outermost, Python's own handler is back. Where SIGINT is ignored (a campaign's
    worker), it changes nothing."""
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with HeldCtrlC() as outer:
        signal.raise_signal(signal.SIGINT)
        with HeldCtrlC() as inner:
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGINT)
        assert inner.pressed == outer.pressed == 3
        assert signal.getsignal(signal.SIGINT) is not signal.default_int_handler  # still the outer's
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with HeldCtrlC() as ignored:
            signal.raise_signal(signal.SIGINT)
        assert ignored.pressed == 0 and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("when", ["drive", "after"])
def test_ctrl_c_again_while_the_results_are_written_loses_nothing(tmp_path, monkeypatch, when):
    """Ctrl-C in the drive (or first after it), then twice more while the results are written (a
    user pressing it repeatedly): the drive ends, summary.json, events.json and the figures are
    written whole, and the run is RunInterrupted with them. A second SIGINT there used to cut the
    results off (no summary.json) and the run said nothing had run."""
    import bench.drive.run as run_mod
    from bench.drive.run import RunInterrupted, drive_configured, prepare

    config = build_config(None, layout="loop", pilot="expert", ecu="inprocess", figures="all",
                          out=str(tmp_path / "run"))
    prepared = prepare(config)
    original_write, original_row = run_mod._write_results, TimeSeriesWriter.write

    def pressed_in_the_drive(self, row):
        if when == "drive" and row["t"] >= 1.0 and not getattr(self, "_pressed", False):
            self._pressed = True
            signal.raise_signal(signal.SIGINT)
        return original_row(self, row)

    def pressed_while_writing(*args, **kwargs):
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)
        return original_write(*args, **kwargs)

    monkeypatch.setattr(TimeSeriesWriter, "write", pressed_in_the_drive)
    monkeypatch.setattr(run_mod, "_write_results", pressed_while_writing)
    with pytest.raises(RunInterrupted) as caught:
        drive_configured(config, prepared, log=lambda *a, **k: None)
    out = tmp_path / "run"
    summary = json.loads((out / "summary.json").read_text())
    assert caught.value.run.result.summary.reason == summary["reason"]
    if when == "drive":
        assert summary["reason"] == "interrupted" and summary["duration"] == pytest.approx(1.0, abs=0.03)
    else:  # the drive had ended at its goal: its result stands, the run still stops
        assert summary["success"] is True
    assert json.loads((out / "events.json").read_text())
    assert (out / "speed.png").is_file() and (out / "path.png").is_file()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.slow
def test_ctrl_c_pressed_repeatedly_keeps_the_run_and_its_report(tmp_path):
    """Three SIGINTs to the process group a few milliseconds apart (a user pressing Ctrl-C
    repeatedly): summary, events and report are written, and the line says what ran."""
    out = tmp_path / "run"
    proc = bench_run("--strategy", "basic", "--out", str(out), "--figures", "none")
    stderr = ctrl_c_while_driving(proc, out / "basic" / "series.csv", presses=3)
    assert proc.returncode == 130, stderr
    lines = our_lines(stderr)
    assert len(lines) == 1 and lines[0].startswith("interrupted at t=") and "report.html" in lines[0], lines
    assert json.loads((out / "basic" / "summary.json").read_text())["reason"] == "interrupted"
    assert json.loads((out / "basic" / "events.json").read_text())[-1]["kind"] == "interrupted"
    assert json.loads((out / "report.json").read_text())["runs"]["basic"]["reason"] == "interrupted"
    assert_whole_lines(out / "basic" / "can.log", LOG_LINE)


# ----------------------------------------------------------------------------- 5: the ECU lost


class EcuLostAt(InProcessEcu):
    def __init__(self, codec, cycle: int) -> None:
        super().__init__(codec)
        self.lost_cycle = cycle

    def actuate(self, cycle, state, command):
        if cycle >= self.lost_cycle:
            raise EcuLost(f"no ActuatorCommand for cycle {cycle}")
        return super().actuate(cycle, state, command)


def test_ecu_lost_braking_is_recorded_until_the_car_stands(tmp_path):
    result = in_process_drive(tmp_path, actuation=EcuLostAt(CODEC, 400))
    lost = next(e for e in result.events if e.kind is EventKind.ECU_LOST)
    series = read_time_series(result.series_path)
    after = series["t"] > lost.t
    assert after.sum() >= 10  # the bench's own braking is in the series...
    assert abs(series["speed"][-1]) < 0.01  # ...until the car stands
    assert (series["target_speed"][after] == 0).all() and (series["steering_cmd"][after] == 0).all()
    assert series["speed"][after][0] > 0.5  # it was moving when the ECU went
    assert result.summary.reason == "actuator ECU lost"


# ----------------------------------------------------------------------------- 6: torn lines


def test_whole_line_file_cuts_a_short_write_back(tmp_path, monkeypatch):
    path = tmp_path / "can.log"
    real_write = os.write
    budget = {"bytes": 100}

    def disk(fd, data):  # takes what fits, then says the disk is full
        if budget["bytes"] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = real_write(fd, bytes(data[:budget["bytes"]]))
        budget["bytes"] -= n
        return n

    f = WholeLineFile(path)
    monkeypatch.setattr("bench.output.os.write", disk)
    writer = can.CanutilsLogWriter(f, channel="vcan0")
    with pytest.raises(OutputError, match=re.escape(f"cannot write to {path}: No space left on device")):
        for k in range(10):
            writer.on_message_received(can.Message(timestamp=1.0 + k, arbitration_id=0x123, data=bytes(8)))
    f.close()
    lines = assert_whole_lines(path, LOG_LINE)
    assert len(lines) == 2  # two 45-byte lines fitted in 100 bytes, the third was cut back
    assert [m.arbitration_id for m in read_candump(path)] == [0x123, 0x123]


def test_time_series_writer_keeps_whole_rows_and_names_the_file(tmp_path, monkeypatch):
    path = tmp_path / "series.csv"
    writer = TimeSeriesWriter(path)
    row = {c: 0.125 for c in COLUMNS}
    writer.write(row)
    real_write = os.write
    calls = []

    def disk(fd, data):  # 20 bytes of the row fit, then the disk is full
        calls.append(len(data))
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, bytes(data[:20]))

    monkeypatch.setattr("bench.output.os.write", disk)
    with pytest.raises(OutputError, match=re.escape(f"cannot write to {path}: No space left on device")):
        writer.write(row)
    writer.close()
    assert path.read_bytes().endswith(b"\r\n") and read_time_series(path)["t"].tolist() == [0.125]


def _capture_with_file_limit(limit: int):
    def limit_files() -> None:  # in the child: EFBIG past `limit` bytes instead of the default SIGXFSZ
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return limit_files


def test_capture_under_a_file_size_limit_leaves_whole_lines(tmp_path):
    """A real capture process whose can.log hits RLIMIT_FSIZE mid-line (like a full disk): the log
    keeps whole lines only, the capture stops and names the file."""
    group, port = host_local_channel(new_run_id())
    config = resolve_bus_config("udp_multicast", group, port=port)
    proc = subprocess.Popen([sys.executable, "-m", "bench.bus.capture", "--out", str(tmp_path), "--parent-pid", "0",
                             *config.to_cli_args()], cwd=REPO, env=env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_capture_with_file_limit(4001))  # not a multiple of a line's length
    try:
        assert proc.stdout.readline().startswith("READY "), proc.stderr.read()
        with open_bus(config, node="sender") as bus:
            for k in range(400):
                if proc.poll() is not None:
                    break
                bus.send(can.Message(arbitration_id=0x123, data=bytes([k % 256] * 8), is_extended_id=False))
                time.sleep(0.002)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    log = tmp_path / "can.log"
    lines = assert_whole_lines(log, LOG_LINE)
    assert proc.returncode == 1
    assert err.strip() == f"capture: cannot write to {log}: File too large"
    assert 4001 - 45 < log.stat().st_size <= 4001 and len(read_candump(log)) == len(lines)
    assert re.search(rf"CAPTURED {len(lines)} frames \(cannot write to ", out), out


def test_log_readers_reject_a_torn_last_line_with_file_and_line(tmp_path):
    log = tmp_path / "can.log"
    log.write_text("(1.000000) vcan0 110#0102030405060708 R\n(1.010000) vcan0 123#000000")  # 123#00000000 torn
    assert len(list(can.LogReader(log))) == 2  # python-can takes the torn line as a 3-byte frame
    with pytest.raises(LogFormatError, match=re.escape(f"{log}:2: the last line has no end of line")):
        read_candump(log)
    for cmd in (["-m", "bench", "replay", "check", str(log)], ["-m", "bench", "replay", "bus", str(log)]):
        proc = subprocess.run([sys.executable, *cmd], cwd=REPO, env=env(), capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        lines = our_lines(proc.stderr)
        assert len(lines) == 1 and f"{log}:2: the last line has no end of line" in lines[0], lines


# ----------------------------------------------------------------------------- 8: read-only or full folder


def test_check_writable_names_the_folder_and_the_cause(tmp_path):
    assert check_writable(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert list((tmp_path / "a" / "b").iterdir()) == []  # the probe is gone
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match=re.escape(f"cannot write to {tmp_path / 'file' / 'run'}: Not a directory")):
        check_writable(tmp_path / "file" / "run")


def test_write_opendrive_names_the_file_it_cannot_write(tmp_path, monkeypatch):
    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(Path, "write_bytes", full)
    with pytest.raises(OSError) as caught:
        write_opendrive(load_layout("loop"), tmp_path / "loop.xodr")
    assert caught.value.filename == str(tmp_path / "loop.xodr") and caught.value.errno == errno.ENOSPC


def test_cli_read_only_folder_one_line_exit_2_before_any_process(tmp_path):
    with tmpfs(tmp_path / "ro", "ro,size=1m") as ro:
        proc = bench_run("--pilot", "expert", "--out", str(ro / "run"))
        stdout, stderr = finish(proc)
    assert proc.returncode == 2 and "Traceback" not in stderr
    assert our_lines(stderr) == [f"error: cannot write to {ro / 'run'}: Read-only file system"]
    assert "pid" not in stdout  # no emulator, no capture started


def test_cli_full_folder_at_start_one_line_exit_2(tmp_path):
    with tmpfs(tmp_path / "full", "size=64k") as full:
        with open(full / "filler", "wb") as f:
            with contextlib.suppress(OSError):
                f.write(bytes(1 << 20))
        proc = bench_run("--pilot", "expert", "--out", str(full / "run"))
        stdout, stderr = finish(proc)
    assert proc.returncode == 2 and "Traceback" not in stderr
    assert our_lines(stderr) == [f"error: cannot write to {full / 'run'}: No space left on device"]
    assert "pid" not in stdout


def test_cli_folder_full_before_the_map_is_written_names_the_map(tmp_path):
    with tmpfs(tmp_path / "small", "size=64k") as small:  # the paper map is 124 kB
        proc = bench_run("--pilot", "expert", "--out", str(small / "run"))
        stdout, stderr = finish(proc)
        left = sorted(p.name for p in (small / "run").iterdir())
    assert proc.returncode == 2 and "Traceback" not in stderr
    assert our_lines(stderr) == [f"error: cannot write to {small / 'run' / 'paper.xodr'}: No space left on device"]
    assert left == [] and "pid" not in stdout  # no half map


@pytest.mark.slow
def test_cli_folder_fills_mid_run_clean_stop_exit_2(tmp_path):
    """The run folder fills while the bench drives (the map, route and picture take about 360 kB of
    480 kB; the CAN log and the time series the rest): one line naming the file, exit 2, every file
    whole or absent, what was written kept."""
    with tmpfs(tmp_path / "disk", "size=480k") as disk:
        run = disk / "run"
        proc = bench_run("--pilot", "expert", "--out", str(run))
        stdout, stderr = finish(proc)
        files = {p.name: p for p in run.iterdir()}
        assert "Traceback" not in stderr, stderr
        assert proc.returncode == 2, stderr
        lines = our_lines(stderr)
        assert len(lines) == 1, lines
        assert re.fullmatch(rf"error: cannot write to {re.escape(str(run))}/series\.csv: No space left "
                            rf"on device; the drive stopped at t=\d+\.\d\d s; not written: .*", lines[0]), lines[0]
        missing = lines[0].split("not written: ")[1].split("; ")[0].split(", ")
        assert "summary.json" in missing or json.loads(files["summary.json"].read_text())["reason"].startswith("stopped")
        assert all(name not in files for name in missing)  # what could not be written is named, and absent
        assert not [n for n in files if n.endswith(".tmp")] and all(p.stat().st_size > 0 for p in files.values())
        for name in ("config.json", "route.json", "paper.xodr", "route.png", "series.csv", "can.log"):
            assert name in files, name  # what was written is kept
        series = assert_whole_lines(files["series.csv"])
        assert len(series) > 100 and len(read_time_series(files["series.csv"])["t"]) == len(series) - 1
        assert_whole_lines(files["can.log"], LOG_LINE)
        read_candump(files["can.log"])


def test_the_emulators_reject_counts_are_its_final_ones(tmp_path):
    """EcuStatus reports one reject reason per 100 ms, so at a run's end its counts were up to a
    round old (211 of 250 corrupted frames); the emulator's own counts at its end are exact."""
    from bench.drive.run import drive_configured, prepare

    config = build_config(None, layout="loop", pilot="expert", ecu="emulator", time_limit=3.0, figures="none",
                          fault_corrupt_pct=100.0, out=str(tmp_path / "run"))
    driven = drive_configured(config, prepare(config), log=lambda *a, **k: None)
    summary = driven.folder.read_summary()
    corrupted = summary["faults_inserted"]["corrupted"]
    assert corrupted > 100 and summary["ecu_rejects"]["CRC_ERROR"] == corrupted


def test_a_run_whose_ecu_never_became_active_says_so(tmp_path):
    """Every DriveCommand sent twice: the ECU's E2E validity never passes, it stays in INIT, the car
    never moves; the run said only "timeout"."""
    from bench.drive.run import drive_configured, prepare

    config = build_config(None, layout="loop", pilot="expert", ecu="inprocess", time_limit=2.0, figures="none",
                          fault_duplicate_pct=100.0, out=str(tmp_path / "run"))
    driven = drive_configured(config, prepare(config), log=lambda *a, **k: None)
    assert driven.result.summary.reason == "timeout (the ECU never became active, INIT throughout)"
