"""Capture: a passive listener on the bus, like `candump -l`, in a process of its own.

    python -m bench.bus.capture --out DIR [--asc] [--blf] [-i INTERFACE -c CHANNEL --bus-kwargs port=N]

It never sends. It writes what crossed the bus, as the bus delivered it:
  - `DIR/can.log` always: candump's log format, python-can's `CanutilsLogWriter` (`can_log.CandumpWriter`:
    with a remote frame's DLC, `123#R5`), one line per frame,
        (1700000000.123456) vcan0 100#0102030405060708 R
    (seconds since the epoch: the receive time, or with `--clock lockstep` the bus's own time,
    `bench.bus.bus_time`; the channel, `ID#DATA` with a 3-digit standard or an
    8-digit extended ID, `R`/`T` for received/transmitted). Each line goes to the kernel in one
    `os.write` as the frame is taken (`bench.output.WholeLineFile`), so a SIGINT, SIGTERM or SIGKILL
    of the bench *or of the capture itself* loses nothing the capture has already taken off the
    bus, and a full disk (or a file size limit) leaves whole lines only: the capture then stops,
    says `capture: cannot write to DIR/can.log: ...` on stderr and exits 1. Readable by
    `can.LogReader`, `cantools decode` and can-utils (`log2asc -I can.log vcan0`, `canplayer -I can.log`);
  - `DIR/can.asc` (`--asc`) and `DIR/can.blf` (`--blf`) on request: closed properly on SIGINT and
    SIGTERM; a SIGKILL can leave them truncated (BLF buffers and compresses), never the `.log`.

Channel name in the log: on SocketCAN the interface's own name (`vcan0`, `can0`); on the
host-local udp_multicast bus `vcan0`, because that bus stands in for the bench's default
SocketCAN bus: can-utils want an interface-like name (log2asc selects frames by it, canplayer
sends to it), and with `vcan0` a log of this machine replays as it is (`canplayer -I can.log`) on
a host with SocketCAN. Another name with `--log-channel`.

The process prints `READY ...` on stdout once the bus is open: every frame sent after that line is
captured. On SIGINT/SIGTERM/SIGHUP it drains what is still queued, closes the files and prints
`CAPTURED <n> frames ...`. It also stops when its parent dies (the parent pid is polled every
0.25 s; `--parent-pid`, 0 to disable). `start_capture` runs it for the bench and waits for the
ready line; `CaptureWatch` is the bench's eye on it during a drive (a lost capture is an event,
and the summary's `capture` block says whether the log is complete and up to when it holds).
"""

from __future__ import annotations

import bisect
import enum
import os
import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import can

from .child import ChildError, ChildProcess
from bench.arguments import OneLineErrorParser

from can_dbc.codec import Codec

from .bus_time import LockstepStamps
from .can_log import CandumpWriter

LOCKSTEP_CYCLE_S = Codec().cycle_time_s("VehicleState")  # a lockstep log's stamps advance by this per plant cycle
from .selection import BusConfig, BusUnavailable, add_bus_arguments, config_from_args, open_bus, refuse_in_process_bus
from bench.output import OutputError, WholeLineFile

FORMATS = ("log", "asc", "blf")
CAPTURE_NICE = 10  # steps below the bench's priority (start_capture)
READY_PREFIX = "READY "
DONE_PREFIX = "CAPTURED "
HOST_LOCAL_LOG_CHANNEL = "vcan0"
PARENT_POLL_S = 0.25
POLL_S = 0.02  # s: the longest a stop signal waits for the loop to see it
DRAIN_QUIET_S = 0.05  # after a stop: keep reading until the bus has been quiet this long...
DRAIN_MAX_S = 1.0  # ...but no longer than this
_IFACE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,14}$")


class CaptureError(ChildError):
    pass


class OnCaptureLoss(enum.StrEnum):
    """What a run does when its capture process ends during the drive (`RunConfig.on_capture_loss`).
    CONTINUE (the default): drive on to the end; the results of the drive do not depend on the
    recorder, and a drive that reaches its goal is the run's measurement; the log is marked
    incomplete. STOP: brake the car to a standstill through the ECU and end the run (failed), for
    runs whose log is the point (an ECU regression check, a recorded drive to replay)."""

    CONTINUE = "continue"
    STOP = "stop"


def log_channel_name(config: BusConfig) -> str:
    """The channel written into the .log for this bus (see the module's docstring)."""
    if config.interface == "udp_multicast":
        return HOST_LOCAL_LOG_CHANNEL
    name = str(config.channel)
    if name.isdigit():
        return f"can{name}"
    return name if _IFACE_NAME.match(name) else "can0"


def capture_paths(out_dir: Path, name: str, formats: Iterable[str]) -> dict[str, Path]:
    wanted = {"log", *formats}
    unknown = wanted - set(FORMATS)
    if unknown:
        raise ValueError(f"unknown capture format(s) {sorted(unknown)}; known: {', '.join(FORMATS)}")
    return {fmt: Path(out_dir) / f"{name}.{fmt}" for fmt in FORMATS if fmt in wanted}


class _Stop:
    def __init__(self) -> None:
        self.signal: int | None = None

    def __call__(self, signum: int, _frame: object) -> None:
        self.signal = signum
        # Once stopping, a repeated SIGTERM / SIGHUP must not turn the clean end (drain, close the
        # files) into a death by signal: the bench and a user may both send one. SIGKILL still ends it.
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)


def _say(text: str) -> None:
    try:
        print(text, flush=True)
    except (OSError, ValueError):  # stdout gone (the parent closed its pipe)
        pass


def _alive(pid: int, is_parent: bool) -> bool:
    if is_parent:
        return os.getppid() == pid  # reparented: the parent is gone
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def run_capture(config: BusConfig, out_dir: Path, formats: Iterable[str] = ("log",), *, name: str = "can",
                log_channel: str | None = None, parent_pid: int | None = None,
                ignore_sigint: bool = False, lockstep: bool = False) -> int:
    """The capture loop (the body of `python -m bench.bus.capture`); returns the number of frames captured.
    `lockstep`: stamp the frames in bus time (`bench.bus.bus_time`), not by their receive time."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = capture_paths(out_dir, name, formats)
    channel = log_channel or log_channel_name(config)

    stop = _Stop()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGHUP, stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN if ignore_sigint else stop)

    watch_parent = parent_pid is not None and parent_pid == os.getppid()
    bus = open_bus(config, node="capture")
    try:
        # python-can's writer formats each frame and hands it over in one write(): WholeLineFile
        # puts it in the kernel's hands at once and never leaves a torn last line (disk full)
        log_writer = CandumpWriter(WholeLineFile(paths["log"]), channel=channel)
    except BaseException:
        bus.shutdown()
        raise
    others: list = []
    count = 0
    failure: OutputError | None = None
    try:
        if "asc" in paths:
            others.append(can.ASCWriter(paths["asc"], channel=1))
        if "blf" in paths:
            others.append(can.BLFWriter(paths["blf"], channel=1))
        shown = ", ".join(str(p) for p in paths.values())
        _say(f"{READY_PREFIX}pid={os.getpid()} bus={config.describe()} channel={channel} files={shown}")

        stamps = LockstepStamps(Codec()) if lockstep else None

        def take(msg: can.Message) -> None:
            nonlocal count
            msg.channel = channel
            if stamps is not None:
                msg.timestamp = stamps.stamp(msg)
            log_writer.on_message_received(msg)  # OutputError if the folder cannot take the line
            for writer in others:
                writer.on_message_received(msg)
            count += 1

        next_poll = time.monotonic() + PARENT_POLL_S
        why = "stopped"
        try:
            while stop.signal is None:
                msg = bus.recv(timeout=POLL_S)
                if msg is not None:
                    take(msg)
                now = time.monotonic()
                if parent_pid and now >= next_poll:
                    next_poll = now + PARENT_POLL_S
                    if not _alive(parent_pid, watch_parent):
                        why = f"process {parent_pid} is gone"
                        break
            if stop.signal is not None:
                why = f"stopped by {signal.Signals(stop.signal).name}"
            # Drain what is already queued on the socket: frames sent before the stop are kept.
            end = time.monotonic() + DRAIN_MAX_S
            while time.monotonic() < end:
                msg = bus.recv(timeout=DRAIN_QUIET_S)
                if msg is None:
                    break
                take(msg)
        except OutputError as exc:  # the log holds every frame before this one, whole lines only
            failure = exc
            why = str(exc)
    finally:
        for writer in [log_writer, *others]:
            try:
                writer.stop()
            except Exception as exc:  # keep closing the others
                print(f"capture: could not close {writer.__class__.__name__}: {exc}", file=sys.stderr)
        bus.shutdown()
    _say(f"{DONE_PREFIX}{count} frames ({why}): {', '.join(str(p) for p in paths.values())}")
    if failure is not None:
        raise failure
    return count


@dataclass
class CaptureResult:
    frames: int | None  # None if the process did not say (killed)
    returncode: int
    paths: dict[str, Path]


class CaptureProcess(ChildProcess):
    """Handle of a running `python -m bench.bus.capture`: a `ChildProcess` that knows its files and
    says how many frames it captured. `stop()` ends it cleanly (an error if it failed); `end()`
    likewise, but a failed or killed capture is a result. A context manager."""

    error = CaptureError

    def __init__(self, config: BusConfig, paths: dict[str, Path], args: list[str], ready_timeout: float,
                 lockstep: bool = False, wait: bool = True) -> None:
        self.config = config
        self.paths = paths
        self.lockstep = lockstep  # its log is in bus time
        self.result: CaptureResult | None = None
        super().__init__("capture process", "bench.bus.capture", args, READY_PREFIX, ready_timeout, wait=wait)

    @property
    def log_path(self) -> Path:
        return self.paths["log"]

    def _finish(self) -> CaptureResult:
        for reader in self._readers:
            reader.join(timeout=2)
        frames = None
        for line in self.stdout:
            if line.startswith(DONE_PREFIX):
                frames = int(line[len(DONE_PREFIX):].split()[0])
        self.result = CaptureResult(frames, self.popen.returncode, self.paths)
        return self.result

    def end(self, timeout: float = 5.0) -> CaptureResult:
        """SIGTERM, wait for the clean exit (SIGKILL after `timeout`): what it captured. A capture
        that failed or was killed is a result, not an error: the run that owned it still writes its
        own results (and says the log is incomplete)."""
        if self.result is not None:
            return self.result
        super().stop(timeout)
        return self._finish()

    def stop(self, timeout: float = 5.0) -> CaptureResult:  # type: ignore[override]
        """`end()`, and a CaptureError if the capture did not end cleanly."""
        result = self.end(timeout)
        if result.returncode != 0:
            raise CaptureError(f"capture process ended with {result.returncode}: {self.stderr_text[-2000:]}")
        return result

    def kill(self) -> None:
        """SIGKILL (the .log keeps every frame captured so far; .asc/.blf may be truncated)."""
        super().kill()
        self._finish()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.stop()
        else:  # do not hide the error with one from stopping
            try:
                self.stop()
            except Exception:
                self.kill()


@dataclass(frozen=True)
class LogExtent:
    frames: int  # whole lines
    last_timestamp: float | None  # of the last whole line (seconds since the epoch: receive or bus time)
    torn: bool  # the file ends without its newline
    first_timestamp: float | None = None  # of the first line


def log_extent(path: str | os.PathLike) -> LogExtent:
    """How much of the bus a candump `.log` holds: its whole lines and the time of the last one."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return LogExtent(0, None, False)
    end = data.rfind(b"\n")
    frames = data.count(b"\n", 0, end + 1) if end >= 0 else 0

    def stamp(line: bytes) -> float | None:
        try:
            return float(line[1:line.index(b")")])
        except ValueError:
            return None
    last = stamp(data[data.rfind(b"\n", 0, end) + 1:end]) if end >= 0 else None
    first = stamp(data[:data.find(b"\n")]) if end >= 0 else None
    return LogExtent(frames, last, end != len(data) - 1 and len(data) > 0, first)


def _ended_how(returncode: int | None, stderr: str) -> str:
    if returncode is None:
        return "is running"
    if returncode < 0:
        try:
            return f"was killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"was killed by signal {-returncode}"
    last = next((line for line in reversed(stderr.splitlines()) if line.strip()), "")
    return f"exited with {returncode}" + (f" ({last.strip()})" if last else "")


class CaptureWatch:
    """The bench's eye on its capture process during a drive. `check(t)` once per pilot cycle costs
    one `poll()` and notes the run time against the wall clock (to say up to which run time the log
    holds); the first time it finds the process ended it returns what happened, for the event.
    `summary()` after the capture was ended (`CaptureProcess.end()`) is the summary's `capture` block."""

    def __init__(self, capture: CaptureProcess) -> None:
        self.capture = capture
        self._wall: list[float] = []
        self._t: list[float] = []
        self.lost_at: float | None = None
        self.lost_detail = ""

    def check(self, t: float) -> str | None:
        if self.lost_at is not None:
            return None
        self._wall.append(time.time())
        self._t.append(t)
        if self.capture.popen.poll() is None:
            return None
        result = self.capture.end()
        extent = log_extent(self.capture.log_path)
        self.lost_at = t
        self.lost_detail = (f"capture process {_ended_how(result.returncode, self.capture.stderr_text)}; "
                            f"{self.capture.log_path.name} holds {extent.frames} frames"
                            f"{self._until_text(extent)}")
        return self.lost_detail

    def run_time_of(self, wall: float | None, extent: LogExtent | None = None) -> float | None:
        """The run time of the pilot cycle in which a frame stamped `wall` was on the bus (None if
        the log's clock is not this machine's wall clock, e.g. an interface's hardware clock). A
        lockstep log is in bus time: its first line is the run's start, one plant cycle before t = 0."""
        if wall is None:
            return None
        if self.capture.lockstep:
            if extent is None or extent.first_timestamp is None:
                return None
            return round(max(wall - extent.first_timestamp - LOCKSTEP_CYCLE_S, 0.0), 4)
        if not self._wall or not self._wall[0] - 60 <= wall <= self._wall[-1] + 60:
            return None
        i = bisect.bisect_right(self._wall, wall) - 1
        return self._t[max(i, 0)]

    def _until_text(self, extent: LogExtent) -> str:
        until = self.run_time_of(extent.last_timestamp, extent)
        return f", up to run time {until:.2f} s" if until is not None else ""

    def summary(self) -> dict:
        result = self.capture.end()
        extent = log_extent(self.capture.log_path)
        block = {"log": self.capture.log_path.name, "complete": self.lost_at is None and result.returncode == 0
                 and not extent.torn, "frames": extent.frames,
                 "until_t": self.run_time_of(extent.last_timestamp, extent),
                 "last_frame_timestamp": extent.last_timestamp, "timestamps": "bus time" if self.capture.lockstep else "receive time",
                 "returncode": result.returncode}
        if self.lost_at is not None:
            block.update(lost_at_t=self.lost_at, detail=self.lost_detail)
        elif result.returncode != 0:
            block.update(lost_at_t=None, detail=f"capture process {_ended_how(result.returncode, self.capture.stderr_text)} "
                                                f"at the end of the run")
        return block


def start_capture(config: BusConfig, out_dir: str | os.PathLike, formats: Iterable[str] = ("log",), *,
                  name: str = "can", log_channel: str | None = None, ready_timeout: float = 15.0,
                  lockstep: bool = False, nice: int = CAPTURE_NICE, wait: bool = True) -> CaptureProcess:
    """Start `python -m bench.bus.capture` on `config`; returns once it listens (no later frame is
    missed), or at once with `wait=False` (then `wait_ready()` before the first frame is sent).

    It runs `nice` steps below this process's priority: a passive listener is on nobody's critical
    path, and on a machine with fewer cores than the run's processes it must not take a core from
    the bench or the ECU in the middle of a lockstep cycle (its receive buffer holds what it has not
    written yet; it drains it before it ends). `bench/benchmarks/README.md` has what this measured.

    The child ignores SIGINT (a Ctrl-C in the terminal reaches the whole process group; the bench
    decides when capture ends, with `stop()`, so its last frames are still captured), stops on
    SIGTERM, and stops by itself if this process dies.
    """
    formats = tuple(formats)
    paths = capture_paths(Path(out_dir), name, formats)
    args = ["--out", str(out_dir), "--name", name, "--ignore-sigint", *config.to_cli_args()]
    args += [f"--{fmt}" for fmt in formats if fmt != "log"]
    if log_channel:
        args += ["--log-channel", log_channel]
    if lockstep:
        args += ["--clock", "lockstep"]
    if nice:
        args += ["--nice", str(nice)]
    return CaptureProcess(config, paths, args, ready_timeout, lockstep, wait)


def main(argv: list[str] | None = None) -> int:
    parser = OneLineErrorParser(
        prog="python -m bench.bus.capture",
        description="Passive CAN listener (like candump -l): writes DIR/NAME.log, and .asc/.blf on request.")
    parser.add_argument("--out", required=True, type=Path, help="folder for the log files (created)")
    parser.add_argument("--name", default="can", help="base name of the files (default: can)")
    parser.add_argument("--asc", action="store_true", help="also write NAME.asc (Vector ASCII)")
    parser.add_argument("--blf", action="store_true", help="also write NAME.blf (Vector binary)")
    parser.add_argument("--log-channel", default=None,
                        help="channel name written in the .log (default: the SocketCAN interface; "
                             f"{HOST_LOCAL_LOG_CHANNEL} on the host-local bus)")
    parser.add_argument("--parent-pid", type=int, default=None,
                        help="stop when this process ends (default: the parent at start; 0: never)")
    parser.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                        help="timestamps: realtime (default) the receive time; lockstep the bus's own time, from "
                             "the plant cycle of the VehicleState frames (a lockstep bench runs faster than real "
                             "time: its log then replays at the DBC's cycle times)")
    parser.add_argument("--ignore-sigint", action="store_true",
                        help="ignore SIGINT, stop on SIGTERM only (set by start_capture)")
    parser.add_argument("--nice", type=int, default=0, metavar="N",
                        help="lower this process's scheduling priority by N, 0..19 (default 0; the bench starts it "
                             f"with {CAPTURE_NICE}, off the critical path of its lockstep cycle)")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    if not 0 <= args.nice <= 19:
        parser.error(f"--nice must be 0..19, got {args.nice}")
    if args.nice:
        os.nice(args.nice)
    formats = ["log"] + [fmt for fmt in ("asc", "blf") if getattr(args, fmt)]
    parent = os.getppid() if args.parent_pid is None else args.parent_pid
    try:  # a folder it cannot make is bad input (exit 2); exit 1 is a capture that failed while it ran
        Path(args.out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"capture: --out: cannot write to {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        config = config_from_args(args)
        refuse_in_process_bus(config, "the capture records what other processes send")
        run_capture(config, args.out, formats, name=args.name, log_channel=args.log_channel,
                    parent_pid=parent or None, ignore_sigint=args.ignore_sigint, lockstep=args.clock == "lockstep")
    except BusUnavailable as exc:  # bad input: one line, exit 2, as every entry point
        print(f"capture: {exc}", file=sys.stderr)
        return 2
    except (can.CanError, OSError, ValueError, OutputError) as exc:
        print(f"capture: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
