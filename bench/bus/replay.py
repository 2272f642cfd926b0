"""Replay (a): play a CAN log onto a bus with its recorded timing, e.g. to drive a real ECU with a recorded drive.

    python -m bench replay bus LOG [-i INTERFACE -c CHANNEL --bus-kwargs port=N] [--speed 1.0]
                               [--ignore-timestamps] [--id 100 --id 110 | --exclude-id 120]

LOG is a candump `.log` (as `bench.bus.capture` writes it), or any format `can.LogReader` reads
(`.asc`, `.blf`, ...). Timing is python-can's `MessageSync`: each frame leaves at its recorded
offset from the first one, divided by `--speed`; `--ignore-timestamps` sends back to back with
`--gap` between frames; pauses longer than `--skip` seconds are shortened to it.
The bus is chosen like every bus of the bench (`bench.bus`); the frames go out on that bus
whatever channel the log names. `--id`/`--exclude-id` choose frames by (hex) arbitration ID, e.g.
only the pilot's and the plant's frames when a real ECU is to answer with its own. Error frames
are skipped (no interface sends them).

A `.log` is checked line by line before anything is sent; a malformed line, a frame no bus
carries (an ID beyond its bits), or a last line without its newline (torn by a full disk or a
killed writer), stops the replay with `LOG:LINE: ...`.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import can
from tqdm import tqdm

from selector.config_checks import ConfigError, finite_number

from bench.arguments import OneLineErrorParser

from .selection import BusConfig, add_bus_arguments, config_from_args, open_bus, refuse_in_process_bus


from .can_log import LogFormatError, read_log

def select_frames(messages: Iterable[can.Message], ids: Sequence[int] | None = None,
                  exclude_ids: Sequence[int] | None = None) -> list[can.Message]:
    keep = set(ids) if ids else None
    drop = set(exclude_ids or ())
    return [m for m in messages if not m.is_error_frame
            and (keep is None or m.arbitration_id in keep) and m.arbitration_id not in drop]


def _timed(messages: Sequence[can.Message], speed: float) -> Iterator[can.Message]:
    t0 = messages[0].timestamp if messages else 0.0
    for msg in messages:
        out = copy.copy(msg)
        out.timestamp = t0 + (msg.timestamp - t0) / speed
        out.channel = None  # the configured bus, whatever the log calls it (socketcan would send to msg.channel)
        out.is_rx = False
        yield out


class ReplayInterrupted(KeyboardInterrupt):
    def __init__(self, sent: int) -> None:
        super().__init__(f"interrupted after {sent} frames")
        self.sent = sent


@dataclass
class ReplayResult:
    sent: int
    seconds: float  # wall time from the first frame sent to the last
    recorded_seconds: float


def replay(messages: Sequence[can.Message], bus: can.BusABC, *, speed: float = 1.0,
           ignore_timestamps: bool = False, gap: float = 0.0001, skip: float = 60.0,
           progress: bool | None = None) -> ReplayResult:
    """Send `messages` on `bus` with their recorded timing (python-can's MessageSync).

    `progress`: True shows a tqdm bar, None shows it on a terminal only, False never.
    """
    if speed <= 0:
        raise ValueError("speed must be > 0")
    recorded = messages[-1].timestamp - messages[0].timestamp if messages else 0.0
    sync = can.MessageSync(_timed(messages, speed), timestamps=not ignore_timestamps, gap=gap, skip=skip)
    sent = 0
    t_first = None
    bar = tqdm(total=len(messages), unit="frame", disable=None if progress is None else not progress,
               file=sys.stderr, leave=False)
    try:
        for msg in sync:
            bus.send(msg)
            if t_first is None:
                t_first = time.perf_counter()
            sent += 1
            bar.update(1)
    except KeyboardInterrupt:
        raise ReplayInterrupted(sent) from None
    finally:
        bar.close()
    seconds = time.perf_counter() - t_first if t_first is not None else 0.0
    return ReplayResult(sent, seconds, recorded)


def _hex_id(text: str) -> int:
    try:
        value = int(text, 16)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a hex CAN ID") from None
    if not 0 <= value <= 0x1FFFFFFF:
        raise argparse.ArgumentTypeError(f"{text!r} is not a CAN ID")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = OneLineErrorParser(prog="python -m bench replay bus",
                                     description="Play a CAN log onto a bus with its recorded timing.")
    parser.add_argument("log", type=Path, help="candump .log (or .asc, .blf, ...)")
    parser.add_argument("--speed", type=float, default=1.0, help="time scale: 2 plays twice as fast (default 1)")
    parser.add_argument("--ignore-timestamps", action="store_true",
                        help="send back to back, --gap apart, instead of with the recorded timing")
    parser.add_argument("--gap", type=float, default=0.0001, help="seconds between frames with --ignore-timestamps (default %(default)s)")
    parser.add_argument("--skip", type=float, default=60.0, help="cut pauses of the log longer than this to this, seconds (default %(default)g)")
    parser.add_argument("--id", dest="ids", type=_hex_id, action="append", metavar="HEX",
                        help="replay only frames with this arbitration ID (repeatable)")
    parser.add_argument("--exclude-id", dest="exclude_ids", type=_hex_id, action="append", metavar="HEX",
                        help="do not replay frames with this arbitration ID (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    try:
        finite_number("--speed", args.speed, "(0, 1000]")
        finite_number("--gap", args.gap, "[0, 60] s")
        finite_number("--skip", args.skip, "(0, 86400] s")
    except ConfigError as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    try:
        messages = read_log(args.log)
    except LogFormatError as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    frames = select_frames(messages, args.ids, args.exclude_ids)
    config: BusConfig = config_from_args(args)
    refuse_in_process_bus(config, "replay bus plays the log to other processes")
    recorded = frames[-1].timestamp - frames[0].timestamp if frames else 0.0
    timing = (f"back to back, {args.gap * 1e3:g} ms apart" if args.ignore_timestamps
              else f"recorded timing, {recorded:.3f} s at speed {args.speed:g}x")
    print(f"replay   {len(frames)} of {len(messages)} frames from {args.log} ({timing})")
    print(f"bus      {config.describe()}", flush=True)
    try:
        bus = open_bus(config, node="replay")
    except can.CanError as exc:  # a bus that does not open is the setup's, as on every entry point: exit 2
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    result = None
    try:
        result = replay(frames, bus, speed=args.speed, ignore_timestamps=args.ignore_timestamps,
                        gap=args.gap, skip=args.skip, progress=False if args.no_progress else None)
    except ReplayInterrupted as exc:
        print(f"replay: interrupted, sent {exc.sent} frames", file=sys.stderr)
        return 130
    except can.CanError as exc:
        print(f"replay: sending failed: {exc}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
    print(f"sent     {result.sent} frames in {result.seconds:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
