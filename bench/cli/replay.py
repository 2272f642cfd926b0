"""`python -m bench replay MODE ...`: the three replays of a captured CAN log.

    python -m bench replay check LOG [--json]            # a fresh ECU against the log's ECU frames
    python -m bench replay redrive RUN_DIR [--json]      # the log's actuator commands on the plant
    python -m bench replay bus LOG [bus args ...]        # onto a bus with the recorded timing

Exit codes: 0 identical, 1 differences found, 2 bad input (a malformed log names file and line).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from can_dbc.codec import Codec, DbcError

from bench.bus.can_log import ReplayError
from bench.ecu.logic import EcuConfig
from bench.ecu.regression import SHOW, check_ecu

from bench.arguments import OneLineErrorParser, count

DESCRIPTION = """\
Replay a captured CAN log (candump .log as `bench run` writes it, or its .asc / .blf: `--capture-formats`).

modes:
  check LOG        (b) ECU regression check: every frame of LOG the actuator ECU did not send
                   (DriveCommand, VehicleState, EcuControl, and anything else on the bus) goes, in
                   log order, to a fresh ECU in lockstep, ticked after each accepted VehicleState
                   like the emulator; its ActuatorCommand and EcuStatus frames are compared with
                   the logged ones, frame by frame in order (identifier and data; timestamps
                   ignored). Lists each differing frame with its log line, the bytes and the
                   decoded signals that differ, and frames present on one side only.
  redrive RUN_DIR  (c) re-drive: rebuilds the plant from RUN_DIR/config.json, resets it at
                   route.json's start pose, applies RUN_DIR/can.log's ActuatorCommands in cycle
                   order, and compares each re-simulated VehicleState (encoded as the bench
                   encodes it) with the logged one, and the trajectory with series.csv (the last
                   row is the final pose).
  bus LOG [...]    (a) play LOG onto a CAN bus with its recorded timing: `python -m bench replay bus`
                   (`bus --help` for its options).

exit status: 0 identical, 1 differences found, 2 bad input (a malformed log names file:line)."""


def build_parser(prog: str = "python -m bench replay") -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog=prog, description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="mode", required=True, metavar="MODE")
    c = sub.add_parser("check", help="(b) ECU regression check of a log against a fresh ECU",
                       description="(b) Feed LOG's bus traffic to a fresh lockstep ECU and compare its ActuatorCommand "
                                   "and EcuStatus frames with the logged ones, frame by frame (a lockstep log: a "
                                   "real-time one is refused). Exit 0 identical, 1 different, 2 bad input.")
    c.add_argument("log", type=Path, help="candump .log (or .asc, .blf)")
    c.add_argument("--watchdog-cycles", type=int, default=None,
                   help="as the emulator's option, if the run used one (default: the DBC's)")
    r = sub.add_parser("redrive", help="(c) re-drive a run's actuator commands on the plant",
                       description="(c) Apply RUN_DIR/can.log's ActuatorCommands to a plant rebuilt from "
                                   "RUN_DIR/config.json and route.json and compare the vehicle states and the "
                                   "trajectory with the run's. Exit 0 identical, 1 different, 2 bad input.")
    r.add_argument("run_dir", type=Path, help="run folder of `python -m bench run` (config.json, route.json, "
                                              "series.csv, can.log)")
    r.add_argument("--log", default="can.log", help="the log's file name in RUN_DIR (default can.log)")
    for s in (c, r):
        s.add_argument("--json", action="store_true", help="print the report as JSON (machine-readable)")
        s.add_argument("--show", type=count, default=SHOW, help=f"differences listed (default {SHOW})")
    sub.add_parser("bus", add_help=False, help="(a) play a log onto a bus with its recorded timing "
                                               "(bench.bus.replay; `bus --help`)")
    return p


def main(argv: Sequence[str] | None = None, prog: str = "python -m bench replay") -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "bus":
        from bench.bus.replay import main as bus_main

        return bus_main(argv[1:])
    args = build_parser(prog).parse_args(argv)
    try:
        codec = Codec()
        if args.mode == "check":
            if args.watchdog_cycles is not None and not 1 <= args.watchdog_cycles <= 5:
                raise ReplayError(f"--watchdog-cycles must be 1..5, got {args.watchdog_cycles}")
            overrides = {} if args.watchdog_cycles is None else {"watchdog_cycles": args.watchdog_cycles}
            report = check_ecu(args.log, codec, EcuConfig.from_dbc(codec, **overrides))
        else:
            from bench.evaluation.redrive import redrive  # PyBullet: only for the re-drive

            report = redrive(args.run_dir, codec, args.log)
    except (ReplayError, DbcError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report.to_dict(), indent=2, allow_nan=False))
    else:
        print(report.format(args.show))
    return 0 if report.identical else 1


if __name__ == "__main__":
    sys.exit(main())
