"""`python -m bench ecu-check`: the conformance suite's command line.

The bus options are python-can's own (`bench.bus.selection.add_bus_arguments`: -i/--interface,
-c/--channel, --bus-kwargs, ..., plus --run-id), as the emulator, capture, replay and command
centre spell them. Exit 0 every requirement passed, 1 some failed, 2 bad input or bus error (one
line on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import ExitStack
from typing import Sequence

import can

from can_dbc.codec import Codec, DbcError
from selector.config_checks import ConfigError, finite_number

from bench.arguments import OneLineErrorParser, count
from bench.bus.child import ChildError, ChildProcess
from bench.bus.selection import (BusConfig, add_bus_arguments, config_from_args, host_local_channel, new_run_id,
                                 open_bus, refuse_in_process_bus)

from ..defects import DEFECTS
from ..emulator import READY_PREFIX, add_limit_arguments, limit_cli_args, limits_from_args
from ..logic import EcuConfig
from .report import run_check
from .session import CheckError

BUS_OPTIONS = ("interface", "channel", "bus_kwargs", "bitrate", "data_bitrate", "timing", "run_id")


def build_parser(prog: str = "python -m bench ecu-check") -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog=prog, description=(
        "ECU conformance suite: plays the bench's PILOT and PLANT nodes against the ECU on the CAN bus, drives it "
        "through a scripted sequence (valid commands, bad CRC / data ID / repeated counter / counter jump / wrong "
        "DLC / out-of-range / unknown identifiers / its own identifiers from another node, watchdog silence and "
        "re-arm, steps beyond the limits) and reports requirement by requirement (R1..R12) pass or fail with the "
        "frames as evidence. The bus: python-can's options below, else its configuration (CAN_INTERFACE, "
        "~/can.conf), else socketcan vcan0 if present, else the host-local udp_multicast bus. "
        "Exit 0 all passed, 1 some failed, 2 bad input or bus error."))
    add_bus_arguments(p)
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="the ECU's clock: lockstep (default; it answers each VehicleState at once) or realtime "
                        "(it ticks every 10 ms on its own; the check keeps the plant cycle on the wall clock)")
    p.add_argument("--spawn-emulator", action="store_true",
                   help="start our own actuator emulator (same --clock) for the check, on a fresh host-local bus "
                        "(or on the bus the options above name, if given)")
    p.add_argument("--emulator-defect", choices=tuple(DEFECTS), default=None,
                   help="with --spawn-emulator, for this suite's self-tests: an emulator with one check disabled "
                        "(" + "; ".join(f"{k}: {v}" for k, v in DEFECTS.items()) + ")")
    p.add_argument("--reply-timeout", type=float, default=0.5,
                   help="lockstep: seconds to wait for the ActuatorCommand echoing a VehicleState (default 0.5, "
                        "as the bench's lockstep)")
    p.add_argument("--watchdog-cycles", type=int, default=None,
                   help="the ECU's watchdog if it is not the DBC's WatchdogCycles (as the emulator's option)")
    add_limit_arguments(p, "the ECU's declared limit R9 judges against (with --spawn-emulator also the emulator's)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--show", type=count, default=4, help="evidence frames shown per requirement (default 4)")
    return p


def _spawn_bus(args: argparse.Namespace) -> BusConfig:
    """The bus for a spawned emulator: the one the bus options name (a fresh run id unless given),
    else a fresh host-local bus."""
    if any(getattr(args, k, None) for k in BUS_OPTIONS):
        if args.run_id is None:
            args.run_id = new_run_id()
        return config_from_args(args)
    run_id = new_run_id()
    group, port = host_local_channel(run_id)
    return BusConfig("udp_multicast", group, {"port": port, "hop_limit": 1}, source="explicit",
                     note="fresh host-local bus for --spawn-emulator", run_id=run_id)


def main(argv: Sequence[str] | None = None, prog: str = "python -m bench ecu-check") -> int:
    args = build_parser(prog).parse_args(argv)
    try:
        if args.emulator_defect and not args.spawn_emulator:
            raise CheckError("--emulator-defect needs --spawn-emulator")
        try:
            finite_number("--reply-timeout", args.reply_timeout, "(0, 60] s")
        except ConfigError as exc:
            raise CheckError(str(exc)) from None
        codec = Codec()
        overrides = {} if args.watchdog_cycles is None else {"watchdog_cycles": args.watchdog_cycles}
        try:
            overrides["limits"] = limits_from_args(args)
            ecu_config = EcuConfig.from_dbc(codec, **overrides)
        except ValueError as exc:
            raise CheckError(str(exc)) from exc
        with ExitStack() as stack:
            if args.spawn_emulator:
                config = _spawn_bus(args)
                refuse_in_process_bus(config, "ecu-check tests an ECU in another process")
                extra = ["--clock", args.clock, *(["--watchdog-cycles", str(args.watchdog_cycles)]
                                                  if args.watchdog_cycles is not None else []),
                         *limit_cli_args(ecu_config.limits),
                         *(["--defect", args.emulator_defect] if args.emulator_defect else [])]
                emulator = stack.enter_context(ChildProcess("actuator emulator", "bench.ecu.emulator",
                                                            [*config.to_cli_args(), "--ignore-sigint", *extra],
                                                            READY_PREFIX))
                ecu_text = (f"our actuator emulator, spawned (pid {emulator.pid}, {args.clock}"
                            + (f", DEFECT {args.emulator_defect}" if args.emulator_defect else "") + ")")
            else:
                config = config_from_args(args)
                refuse_in_process_bus(config, "ecu-check tests an ECU in another process")
                ecu_text = f"the ECU on the bus ({args.clock})"
            bus = open_bus(config, node="ECU_CHECK")
            stack.callback(bus.shutdown)
            report = run_check(bus, codec, ecu_config, args.clock, args.reply_timeout, config.describe(), ecu_text)
    except (CheckError, ChildError, DbcError, can.CanError, OSError) as exc:
        print(f"ecu-check: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report.to_dict(), indent=2, allow_nan=False))
    else:
        print(report.format(args.show))
    return 0 if report.passed else 1
