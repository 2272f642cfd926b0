"""Capture (bench.bus.capture) and replay mode (a) (bench.bus.replay), across processes.

SocketCAN variants skip with socketcan_available()'s reason where the kernel has none; the same
bodies run on the host-local udp_multicast bus (a fresh run id, so a group and port of their own,
per test). Timing checks are generous on purpose (a shared machine): the figures belong in a
benchmark. Every child process is killed in a finally.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import can.util
import pytest

from bench.bus.selection import (DEFAULT_SOCKETCAN_CHANNEL, RUN_ID_ENV, BusConfig, host_local_channel, new_run_id,
                                 open_bus, resolve_bus_config, socketcan_available)
from bench.bus.capture import CaptureError, start_capture
from bench.bus.can_log import CandumpWriter, LogFormatError, frame_text, read_candump, read_log
from bench.bus.replay import replay, select_frames

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "can_dbc" / "selector_bench.dbc"
CAN_ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG", RUN_ID_ENV)
LOG_LINE = re.compile(r"^\(\d+\.\d{6}\) vcan0 (?:[0-9A-F]{3}|[0-9A-F]{8})#(?:R[1-8]?|(?:[0-9A-F]{2}){0,8}) R$")


@pytest.fixture(scope="module", autouse=True)
def _no_user_can_config():
    """No CAN_* variables or ~/.canrc of the developer's leak into the tests (or their children)."""
    with pytest.MonkeyPatch.context() as mp:
        for name in CAN_ENV:
            mp.delenv(name, raising=False)
        mp.setattr(can.util, "CONFIG_FILES", [])
        mp.setattr(can, "rc", {})
        yield


def udp_config() -> BusConfig:
    group, port = host_local_channel(new_run_id())
    return resolve_bus_config("udp_multicast", group, port=port)


def config_for(kind: str) -> BusConfig:
    if kind == "socketcan":
        ok, reason = socketcan_available()
        if not ok:
            pytest.skip(reason)
        return resolve_bus_config("socketcan", DEFAULT_SOCKETCAN_CHANNEL)
    return udp_config()


BUS_KINDS = ["socketcan", "udp_multicast"]


def frames(n: int) -> list[can.Message]:
    """Standard IDs 0x600.., extended 0x18DA...., remote frames, 0 to 8 data bytes."""
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 0:
            out.append(can.Message(arbitration_id=0x600 + i % 0x100, data=bytes([i % 256] * (i % 9)),
                                   is_extended_id=False))
        elif kind == 1:
            out.append(can.Message(arbitration_id=0x18DA0000 | i, data=i.to_bytes(8, "big"), is_extended_id=True))
        elif kind == 2:
            out.append(can.Message(arbitration_id=0x6FF, data=b"", is_extended_id=False))
        elif kind == 3:
            # dlc 0: "ID#R" (with a DLC "ID#R5": test_the_capture_writes_a_remote_frame_with_its_dlc)
            out.append(can.Message(arbitration_id=0x6FE, is_remote_frame=True, dlc=0, is_extended_id=False))
        else:
            out.append(can.Message(arbitration_id=0x600 + i % 0x100, data=bytes(range(i % 200, i % 200 + 8)),
                                   is_extended_id=False))
    return out


def ours(msg: can.Message) -> bool:
    """The frames of these tests (vcan0 may carry other traffic on a developer's machine)."""
    if msg.is_extended_id:
        return msg.arbitration_id >> 16 == 0x18DA
    return 0x600 <= msg.arbitration_id <= 0x6FF


def key(msg: can.Message) -> tuple:
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data))


def send_paced(bus: can.BusABC, messages: list[can.Message]) -> None:
    for i, msg in enumerate(messages):
        bus.send(msg)
        if i % 25 == 24:
            time.sleep(0.001)  # a real bus's pace, roughly; a socket buffer is not infinite


def log_lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.strip()]


def wait_lines(path: Path, n: int, timeout: float = 5.0) -> int:
    end = time.monotonic() + timeout
    count = 0
    while time.monotonic() < end:
        count = len(log_lines(path)) if path.exists() else 0
        if count >= n:
            break
        time.sleep(0.02)
    return count


def child_env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1",
            "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}


def gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state in ("Z", "X")  # a zombie has exited; whoever is its parent reaps it


# ------------------------------------------------------------------------------------------
# Capture


@pytest.fixture(scope="module", params=BUS_KINDS)
def captured(request, tmp_path_factory):
    """One capture per bus kind: .log, .asc and .blf of 300 frames sent after start."""
    config = config_for(request.param)
    out = tmp_path_factory.mktemp(f"capture-{request.param}")
    sent = frames(300)
    t0 = time.time()
    proc = start_capture(config, out, ("log", "asc", "blf"))
    try:
        with open_bus(config, node="sender") as bus:
            send_paced(bus, sent)
        wait_lines(proc.log_path, len(sent))
        result = proc.stop()
    finally:
        proc.kill()
    return config, sent, result, (t0, time.time())


def test_capture_log_holds_exactly_what_was_sent(captured):
    config, sent, result, (t0, t1) = captured
    got = [m for m in can.LogReader(result.paths["log"]) if ours(m)]
    assert [key(m) for m in got] == [key(m) for m in sent]
    if config.interface == "udp_multicast":
        assert result.frames == len(sent) and len(log_lines(result.paths["log"])) == len(sent)
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps) and t0 - 1 <= stamps[0] and stamps[-1] <= t1 + 1
    assert all(m.channel == "vcan0" and m.is_rx for m in got)


def test_capture_log_line_format(captured):
    config, _, result, _ = captured
    lines = log_lines(result.paths["log"])
    if config.interface == "udp_multicast":
        bad = [line for line in lines if not LOG_LINE.match(line)]
        assert not bad, bad[:3]
    assert "(" in lines[0] and " vcan0 " in lines[0]


def test_capture_asc_and_blf_on_request(captured):
    _, sent, result, _ = captured
    assert result.paths["asc"].read_text().rstrip().endswith("End TriggerBlock")
    for fmt in ("asc", "blf"):
        got = [m for m in can.LogReader(result.paths[fmt]) if ours(m)]
        assert [key(m) for m in got] == [key(m) for m in sent], fmt


def test_capture_log_is_read_by_cantools(captured):
    from cantools.logreader import Parser

    _, sent, result, _ = captured
    with open(result.paths["log"]) as f:
        parsed = [frame for frame in Parser(f)]
    mine = [(f.frame_id, f.is_extended_frame, f.is_remote_frame, f.data) for f in parsed
            if ours(can.Message(arbitration_id=f.frame_id, is_extended_id=f.is_extended_frame))]
    assert mine == [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data)) for m in sent]
    assert {f.channel for f in parsed} == {"vcan0"}


def test_capture_log_is_read_by_log2asc(captured):
    if shutil.which("log2asc") is None:
        pytest.skip("can-utils' log2asc is not installed (apt install can-utils)")
    _, sent, result, _ = captured
    out = subprocess.run(["log2asc", "-I", str(result.paths["log"]), "vcan0"], capture_output=True, text=True,
                         timeout=20, check=True).stdout
    rows = [line for line in out.splitlines() if re.match(r"^\s*\d+\.\d+ 1 ", line)]
    assert len(rows) >= len(sent)
    assert sum(" Rx " in row for row in rows) == len(rows)


def test_cantools_decode_reads_a_capture_with_the_dbc(tmp_path):
    if not DBC.exists():
        pytest.skip("can_dbc/selector_bench.dbc is not there yet")
    import cantools

    try:
        db = cantools.database.load_file(str(DBC))
    except Exception as exc:  # the DBC is another engineer's work in progress
        pytest.skip(f"the DBC does not load yet: {exc}")
    message = db.messages[0]
    config = udp_config()
    with start_capture(config, tmp_path) as proc:
        with open_bus(config) as bus:
            bus.send(can.Message(arbitration_id=message.frame_id, data=bytes(message.length),
                                 is_extended_id=message.is_extended_frame))
        assert wait_lines(proc.log_path, 1) == 1
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC)], input=proc.log_path.read_text(),
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert message.name in out.stdout


@pytest.mark.parametrize("kind", BUS_KINDS)
def test_log_survives_kill_9_of_the_capture(kind, tmp_path):
    config = config_for(kind)
    sent = frames(200)
    proc = start_capture(config, tmp_path, ("log", "asc"))
    try:
        with open_bus(config) as bus:
            send_paced(bus, sent)
        # Flushed per frame: every frame is in the file while the capture still runs...
        assert wait_lines(proc.log_path, len(sent)) >= len(sent)
        proc.popen.send_signal(signal.SIGKILL)
        proc.popen.wait(timeout=5)
    finally:
        proc.kill()
    assert proc.popen.returncode == -signal.SIGKILL
    # ...and after the SIGKILL it still is, whole lines only (the .asc may be truncated).
    got = [m for m in can.LogReader(proc.log_path) if ours(m)]
    assert [key(m) for m in got] == [key(m) for m in sent]
    assert proc.log_path.read_text().endswith("\n")


def test_capture_cli_stops_cleanly_on_sigint(tmp_path):
    config = udp_config()
    cmd = [sys.executable, "-m", "bench.bus.capture", "--out", str(tmp_path), "--asc", "--blf", *config.to_cli_args()]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=child_env())
    try:
        ready = proc.stdout.readline()  # the child prints it at once, or dies (EOF)
        assert ready.startswith("READY "), proc.stderr.read()
        assert config.describe() in ready
        sent = frames(50)
        with open_bus(config) as bus:
            send_paced(bus, sent)
        wait_lines(tmp_path / "can.log", len(sent))
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == 0, err
    assert "CAPTURED 50 frames (stopped by SIGINT)" in out
    assert (tmp_path / "can.asc").read_text().rstrip().endswith("End TriggerBlock")
    assert [key(m) for m in can.LogReader(tmp_path / "can.blf")] == [key(m) for m in sent]


PARENT = r"""
import sys, time
from bench.bus.selection import resolve_bus_config
from bench.bus.capture import start_capture
proc = start_capture(resolve_bus_config(), sys.argv[1])
print("CAPTURE", proc.pid, flush=True)
time.sleep(60)
"""


def test_capture_exits_when_its_parent_dies(tmp_path):
    config = udp_config()
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(tmp_path)], stdin=subprocess.DEVNULL,
                              stdout=subprocess.PIPE, text=True, env={**child_env(), **config.to_env()})
    pid = None
    try:
        line = parent.stdout.readline()
        assert line.startswith("CAPTURE "), line
        pid = int(line.split()[1])
        assert not gone(pid)
        parent.kill()
        parent.wait(timeout=5)
        end = time.monotonic() + 5
        while not gone(pid) and time.monotonic() < end:
            time.sleep(0.05)
        assert gone(pid), "capture still running 5 s after its parent died"
    finally:
        if parent.poll() is None:
            parent.kill()
        parent.wait(timeout=5)
        if pid is not None and not gone(pid):
            os.kill(pid, signal.SIGKILL)


def test_start_capture_reports_a_bus_that_does_not_open(tmp_path):
    started = time.monotonic()
    with pytest.raises(CaptureError, match="before it was ready.*vcan-no-such"):
        start_capture(BusConfig("socketcan", "vcan-no-such"), tmp_path)
    assert time.monotonic() - started < 10


def test_a_capture_started_without_waiting_is_ready_when_asked_and_runs_below_the_bench(tmp_path):
    """`wait=False` returns at once (a lockstep run starts the emulator meanwhile); `wait_ready`
    then returns once it listens, and the capture runs CAPTURE_NICE steps below this process; a
    capture whose bus does not open raises at `wait_ready`, not before."""
    from bench.bus.capture import CAPTURE_NICE

    capture = start_capture(udp_config(), tmp_path / "a", wait=False)
    try:
        assert not capture.ready_line
        capture.wait_ready()
        assert capture.ready_line.startswith("READY")
        assert os.getpriority(os.PRIO_PROCESS, capture.pid) == os.getpriority(os.PRIO_PROCESS, 0) + CAPTURE_NICE
    finally:
        capture.end()
    broken = start_capture(BusConfig("socketcan", "vcan-no-such"), tmp_path / "b", wait=False)
    with pytest.raises(CaptureError, match="before it was ready.*vcan-no-such"):
        broken.wait_ready()
    assert not broken.running()


# ------------------------------------------------------------------------------------------
# Replay (a)


def write_log(path: Path, messages: list[can.Message]) -> None:
    with can.CanutilsLogWriter(path, channel="vcan0") as writer:
        for msg in messages:
            writer.on_message_received(msg)


def timed_frames() -> list[can.Message]:
    """40 frames 10 ms apart with a 200 ms pause in the middle: 0.58 s recorded."""
    out = []
    t = 1_700_000_000.0
    for i, msg in enumerate(frames(40)):
        t += 0.2 if i == 20 else (0.01 if i else 0.0)
        msg.timestamp = t
        out.append(msg)
    return out


@pytest.mark.parametrize("kind", BUS_KINDS)
def test_replay_onto_a_bus_keeps_order_data_and_timing(kind, tmp_path):
    config = config_for(kind)
    recorded = timed_frames()
    log = tmp_path / "drive.log"
    write_log(log, recorded)
    with open_bus(config, node="listener") as listener:
        proc = subprocess.Popen([sys.executable, "-m", "bench.bus.replay", str(log), "--no-progress",
                                 *config.to_cli_args()], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=child_env())
        try:
            got = []
            end = time.monotonic() + 15
            while len(got) < len(recorded) and time.monotonic() < end:
                msg = listener.recv(timeout=0.2)
                if msg is not None and ours(msg):
                    got.append(msg)
            out, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 0, err
    assert f"sent     {len(recorded)} frames" in out and config.describe() in out
    assert [key(m) for m in got] == [key(m) for m in recorded]
    want = [m.timestamp - recorded[0].timestamp for m in recorded]
    seen = [m.timestamp - got[0].timestamp for m in got]
    worst = max(abs(a - b) for a, b in zip(want, seen))
    assert worst < 0.15, f"a frame {worst * 1e3:.0f} ms off its recorded time"


def test_replay_speed_and_ignore_timestamps():
    config = udp_config()
    recorded = timed_frames()  # 0.58 s
    with open_bus(config, node="listener") as listener, open_bus(config, node="replay") as bus:
        fast = replay(recorded, bus, speed=4.0, progress=False)
        assert fast.sent == len(recorded) and abs(fast.recorded_seconds - 0.58) < 1e-4
        assert 0.05 < fast.seconds < 0.58  # about 0.145 s
        flat = replay(recorded, bus, ignore_timestamps=True, gap=0.001, progress=False)
        assert flat.sent == len(recorded) and flat.seconds < 0.5  # about 0.04 s, no 200 ms pause
        got = []
        end = time.monotonic() + 5
        while len(got) < 2 * len(recorded) and time.monotonic() < end:
            msg = listener.recv(timeout=0.2)
            if msg is not None:
                got.append(msg)
    assert [key(m) for m in got] == [key(m) for m in recorded] * 2
    assert all(m.is_rx for m in got)


def test_replay_names_file_and_line_of_a_malformed_log(tmp_path):
    log = tmp_path / "bad.log"
    log.write_text("(1.000000) vcan0 100#0102 R\n(1.010000) vcan0 101# R\n(1.020000) vcan0 1022#11 R\n")
    proc = subprocess.run([sys.executable, "-m", "bench.bus.replay", str(log), "--no-progress",
                           *udp_config().to_cli_args()], capture_output=True, text=True, timeout=30, env=child_env())
    assert proc.returncode == 2
    assert f"{log}:3: CAN ID '1022' must be 3 (standard) or 8 (extended) hex digits" in proc.stderr
    assert "sent" not in proc.stdout


@pytest.mark.parametrize("line, problem", [("(1.1) vcan0 800#00", "the ID does not fit in 11 bits"),
                                           ("(1.1) vcan0 FFF#R8", "the ID does not fit in 11 bits")])
def test_a_candump_line_with_a_frame_no_bus_carries_is_refused_with_its_line(tmp_path, line, problem):
    """The .log reader parsed these (a standard ID of 12 bits) without the frame check the other
    formats get; `replay bus` then sent the first line and died on the second, exit 1."""
    log = tmp_path / "bad800.log"
    log.write_text(f"(1.0) vcan0 123#00\n{line}\n")
    with pytest.raises(LogFormatError, match=re.escape(f"{log}:2: {problem}: ")):
        read_log(log)
    config = udp_config()
    with open_bus(config, node="listener") as listener:
        proc = subprocess.run([sys.executable, "-m", "bench.bus.replay", str(log), "--no-progress",
                               *config.to_cli_args()], capture_output=True, text=True, timeout=30, env=child_env())
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.strip() == f"replay: {log}:2: {problem}: {line!r}"
        assert listener.recv(timeout=0.3) is None  # nothing sent, not even the good first line


def test_read_candump_accepts_what_candump_writes_and_names_bad_lines(tmp_path):
    log = tmp_path / "kinds.log"
    log.write_text("(1700000000.000001) can0 123#DEADBEEF\n"       # candump -l, no direction
                   "(1700000000.000002) vcan0 12345678#R T\n"     # extended remote, transmitted
                   "\n"
                   "(1700000000.000003) vcan0 120##1AABB R\n"     # CAN FD with BRS
                   "(1700000000.000004) vcan0 130# R\n")
    msgs = read_candump(log)
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_fd, bytes(m.data)) for m in msgs] == [
        (0x123, False, False, False, b"\xde\xad\xbe\xef"), (0x12345678, True, True, False, b""),
        (0x120, False, False, True, b"\xaa\xbb"), (0x130, False, False, False, b"")]
    assert msgs[2].bitrate_switch and msgs[1].is_rx is False and msgs[0].channel == "can0"
    for line, problem in [("vcan0 100#11", "expected '(timestamp) channel ID#DATA'"),
                          ("(1.0) vcan0 100#123", "odd number of hex digits"),
                          ("(1.0) vcan0 100#000102030405060708", "longer than 8 bytes"),
                          ("(1.0) vcan0 100#ZZ", "not hex"),
                          ("(1.0) vcan0 100##1" + "00" * 9, "cannot have 9 data bytes"),
                          ("(x) vcan0 100#00", "not a candump log line")]:
        bad = tmp_path / "bad.log"
        bad.write_text("(0.5) vcan0 7FF#\n\n" + line + "\n")
        with pytest.raises(LogFormatError, match=re.escape(f"{bad}:3: ") + ".*" + re.escape(problem)):
            read_log(bad)
    with pytest.raises(LogFormatError, match="no such file"):
        read_log(tmp_path / "missing.log")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "can.log").write_text("(0.5) vcan0 7FF#\n")
    with pytest.raises(LogFormatError, match=rf"^{tmp_path / 'run'}: a folder, not a CAN log \(its log: .*can.log\)$"):
        read_log(tmp_path / "run")  # it said "no such file"


def test_the_capture_writes_a_remote_frame_with_its_dlc(tmp_path):
    """Replaying `123#R5` came out of the capture as `123#R` (python-can's writer drops the DLC)."""
    log = tmp_path / "r5.log"
    log.write_text("(1.000000) vcan0 123#R5\n(1.001000) vcan0 12345678#R8\n(1.002000) vcan0 124#R\n")
    sent = read_log(log)
    config = udp_config()
    proc = start_capture(config, tmp_path / "capture", ("log",))
    try:
        with open_bus(config, node="replay") as bus:
            replay(sent, bus, ignore_timestamps=True, progress=False)
        wait_lines(proc.log_path, len(sent))
        result = proc.stop()
    finally:
        proc.kill()
    frames_logged = [line.split()[2] for line in log_lines(result.paths["log"])]
    assert frames_logged == ["123#R5", "12345678#R8", "124#R"] == [frame_text(m) for m in sent]
    assert [key(m) for m in read_log(result.paths["log"])] == [key(m) for m in sent]


def test_candump_writer_is_python_cans_but_for_a_remote_frames_dlc():
    import io

    msgs = [can.Message(timestamp=2.0, arbitration_id=0x123, is_remote_frame=True, dlc=5, is_extended_id=False),
            can.Message(timestamp=1.0, arbitration_id=0x124, is_remote_frame=True, dlc=0, is_extended_id=False,
                        is_rx=False),  # earlier than the last: python-can keeps the last stamp, as before
            can.Message(timestamp=3.0, arbitration_id=0x125, data=b"\x01\x02", is_extended_id=False)]
    ours_, stock = io.StringIO(), io.StringIO()
    writer, theirs = CandumpWriter(ours_, channel="vcan0"), can.CanutilsLogWriter(stock, channel="vcan0")
    for m in msgs:
        writer.on_message_received(m)
        theirs.on_message_received(m)
    assert ours_.getvalue().splitlines() == ["(2.000000) vcan0 123#R5 R", "(2.000000) vcan0 124#R T",
                                             "(3.000000) vcan0 125#0102 R"]
    assert stock.getvalue().splitlines() == [line.replace("#R5", "#R") for line in ours_.getvalue().splitlines()]


def test_select_frames_by_id():
    msgs = timed_frames()
    assert {m.arbitration_id for m in select_frames(msgs, ids=[0x6FF])} == {0x6FF}
    assert 0x6FF not in {m.arbitration_id for m in select_frames(msgs, exclude_ids=[0x6FF])}
    assert len(select_frames(msgs)) == len(msgs)


def test_children_run_the_same_code_as_the_bench():
    """The emulator's and the capture's PYTHONPATH starts at the folder holding this `bench`
    package (before: the bench/ folder itself, since the move into rooms)."""
    import bench.bus.child as child

    first = child.child_environment()["PYTHONPATH"].split(os.pathsep)[0]
    assert (Path(first) / "bench" / "bus" / "child.py").samefile(child.__file__)
    assert child.child_environment()["PYTHONUNBUFFERED"] == "1"


def test_a_capture_sent_sigterm_again_and_again_still_ends_cleanly(tmp_path):
    """The bench signals the capture once it stops and a user may too: repeated SIGTERMs while it
    drains and closes its files must not kill it (exit 0, the log whole), as they did before."""
    config = udp_config()
    capture = start_capture(config, tmp_path, nice=0)
    with open_bus(config, node="test") as bus:
        for msg in frames(20):
            bus.send(msg)
    time.sleep(0.2)
    capture.terminate()
    while capture.running():
        try:
            capture.popen.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            break
        time.sleep(0.002)
    result = capture.end()
    assert result.returncode == 0 and result.frames == 20
    assert len(read_log(tmp_path / "can.log")) == 20


ASC_HEAD = ("date Fri Dec 18 01:00:00.000 pm 2026\nbase hex  timestamps absolute\ninternal events logged\n"
            "Begin Triggerblock Fri Dec 18 01:00:00.000 pm 2026\n")


@pytest.mark.parametrize("frame, problem", [
    ("100             Rx   d 9 01 02 03 04 05 06 07 08 09", "here DLC 12, 8 bytes"),  # python-can: DLC 9 -> 12
    ("1FFFFFFFFx      Rx   d 2 01 02", "ID 1FFFFFFFF): the ID does not fit in 29 bits"),
])
def test_a_log_of_another_format_with_a_frame_no_bus_carries_is_refused_naming_the_frame(tmp_path, frame, problem):
    """python-can's .asc reader took them (a classic frame announcing 12 bytes and carrying 8, a
    33-bit ID), and the replay sent them."""
    log = tmp_path / "bad.asc"
    log.write_text(ASC_HEAD + "   0.000000 1  7FF             Rx   d 1 00\n"
                   f"   0.010000 1  {frame}\nEnd TriggerBlock\n")
    with pytest.raises(LogFormatError, match=re.escape(f"{log}: frame 2 (t=0.010000 s, ") + ".*" + re.escape(problem)):
        read_log(log)


def test_frames_of_every_kind_a_bus_carries_pass_the_frame_check_and_round_trip_through_asc(tmp_path):
    from bench.bus.can_log import frame_problem

    good = [can.Message(arbitration_id=0x7FF, data=b"\x01" * 8, is_extended_id=False),
            can.Message(arbitration_id=0x1FFFFFFF, data=b"", is_extended_id=True),
            can.Message(arbitration_id=0x120, is_remote_frame=True, dlc=4, is_extended_id=False),
            can.Message(arbitration_id=0x130, data=b"\x02" * 12, is_fd=True, is_extended_id=False)]
    assert [frame_problem(m) for m in good] == [None] * 4
    bad = [can.Message(arbitration_id=0x800, is_extended_id=False, check=False),
           can.Message(arbitration_id=0x100, data=b"\x00" * 9, is_extended_id=False, check=False),
           can.Message(arbitration_id=0x100, data=b"\x00" * 9, is_fd=True, is_extended_id=False, check=False),
           can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=9, is_extended_id=False, check=False)]
    assert all(frame_problem(m) for m in bad)
    path = tmp_path / "good.asc"
    with can.ASCWriter(path) as writer:
        for i, m in enumerate(good):
            m.timestamp = 1.0 + i / 100
            writer.on_message_received(m)
    assert len(read_log(path)) == 4


def test_an_out_the_capture_cannot_write_is_one_line_and_exit_2(tmp_path, capsys):
    # it was exit 1 (a capture that failed while running) with the OSError's repr, before any bus opened
    from bench.bus.capture import main

    afile = tmp_path / "afile"
    afile.touch()
    assert main(["--out", str(afile), "--parent-pid", "0"]) == 2
    assert capsys.readouterr().err.splitlines() == [f"capture: --out: cannot write to {afile}: File exists"]
