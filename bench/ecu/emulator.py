"""The actuator-emulator process: an ECU stand-in on the bus (no simulator in it).

    python -m bench emulator [-i INTERFACE -c CHANNEL | --run-id ID] [--clock lockstep|realtime]
                             [--max-accel A] [--max-decel D] [--max-steer-rate R]

It runs the ECU logic of `bench/ecu/logic.py` on a python-can bus: everything it does arrives and
leaves as frames of `can_dbc/selector_bench.dbc`, so a real ECU can take its place.

- lockstep (default): every accepted VehicleState is one tick: the ECU answers at once with
  ActuatorCommand echoing the cycle (and EcuStatus every 100 ms of plant time);
- realtime: it ticks on the wall clock every ActuatorCommand cycle (10 ms), with the latest
  frames, and counts late ticks.

`--max-accel`, `--max-decel` (m/s^2) and `--max-steer-rate` (rad/s) are its limits (default the
bench's ECU's, `bench/ecu/low_level.py` `ActuatorLimits`); a run passes its regime's.

`--defect NAME` (the list in `bench/ecu/defects.py`) disables exactly one check: it exists
only for the conformance suite's self-tests (`bench/ecu/defects.py`, `python -m bench ecu-check`).

Prints `EMULATOR READY <bus>` once it listens and `EMULATOR DONE ...` with its counts when it
ends (SIGTERM, SIGINT unless --ignore-sigint, or its parent's death). Bad input (a `--dbc` the
ECU cannot run on, a bus that cannot be opened) is one line on stderr and exit 2.
"""

from __future__ import annotations

import json
import signal
import sys
import time

import argparse
from dataclasses import replace

import can

from can_dbc.codec import DbcError, load_codec
from selector.config_checks import ConfigError, finite_number

from bench.bus.selection import add_bus_arguments, config_from_args, open_bus, refuse_in_process_bus
from bench.bus.child import parent_alive
from bench.arguments import OneLineErrorParser
from .logic import ActuatorEcu, EcuConfig
from .defects import DEFECTS, make_ecu
from .low_level import LIMIT_RANGES, ActuatorLimits

READY_PREFIX = "EMULATOR READY"
DONE_PREFIX = "EMULATOR DONE"


# flag -> ActuatorLimits field, for the emulator and the conformance suite (`ecu-check`)
LIMIT_FLAGS = {"--max-accel": "max_accel", "--max-decel": "max_decel", "--max-steer-rate": "max_steer_rate"}


def add_limit_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """--max-accel, --max-decel, --max-steer-rate; `what` says whose limits they are."""
    default = ActuatorLimits()
    labels = {"max_accel": "acceleration", "max_decel": "braking", "max_steer_rate": "steering rate"}
    for flag, name in LIMIT_FLAGS.items():
        parser.add_argument(flag, type=float, default=None, metavar="X",
                            help=f"{what}: {labels[name]}, {LIMIT_RANGES[name]} (default {getattr(default, name):g})")


def limits_from_args(args: argparse.Namespace) -> ActuatorLimits:
    """The limits the flags give (the defaults where none): a ConfigError naming the flag."""
    values = {}
    for flag, name in LIMIT_FLAGS.items():
        value = getattr(args, name)
        if value is not None:
            values[name] = finite_number(flag, value, LIMIT_RANGES[name])
    return replace(ActuatorLimits(), **values)


def limit_cli_args(limits: ActuatorLimits) -> list[str]:
    """The flags that give an emulator these limits (exact: a float's repr reads back as itself)."""
    return [part for flag, name in LIMIT_FLAGS.items() for part in (flag, repr(float(getattr(limits, name))))]


LOCKSTEP_POLL_S = 0.02  # s: in lockstep the longest a stop signal waits for the loop to see it


def serve(bus, ecu: ActuatorEcu, realtime: bool, parent_pid: int | None, stop_flag: list[bool]) -> dict:
    tick_s = ecu.config.tick_s
    next_tick = time.monotonic() + tick_s
    next_poll = time.monotonic() + 0.25
    late = ticks = 0
    while not stop_flag[0]:
        now = time.monotonic()
        if parent_pid and now >= next_poll:
            next_poll = now + 0.25
            if not parent_alive(parent_pid):
                break
        timeout = max(0.0, next_tick - now) if realtime else LOCKSTEP_POLL_S
        msg = bus.recv(timeout=timeout)
        if msg is not None:
            name = ecu.receive(msg, time.monotonic() if realtime else None)
            if not realtime and name == "VehicleState":
                for out in ecu.tick():
                    bus.send(out)
                ticks += 1
        if realtime and time.monotonic() >= next_tick:
            now = time.monotonic()
            if now - next_tick > tick_s:
                late += 1
            for out in ecu.tick(now):
                bus.send(out)
            ticks += 1
            next_tick += tick_s
            if next_tick < now:  # far behind (e.g. the machine stalled): do not burst to catch up
                next_tick = now + tick_s
    return {"ticks": ticks, "late_ticks": late, "accepted": ecu.accepted,
            "rejected": {r.name: n for r, n in ecu.rejects.items()}, "state": ecu.state.name}


def main(argv: list[str] | None = None, prog: str = "python -m bench emulator") -> int:
    parser = OneLineErrorParser(prog=prog,
                                     description="Actuator-ECU emulator: decodes DriveCommand through the DBC, "
                                                 "checks E2E, ranges and freshness, applies acceleration and "
                                                 "steering-rate limits, sends ActuatorCommand and EcuStatus.")
    add_bus_arguments(parser)
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: answer each VehicleState at once (deterministic); realtime: tick every "
                             "10 ms of wall clock (default lockstep)")
    parser.add_argument("--watchdog-cycles", type=int, default=None,
                        help="DriveCommand cycles without a valid frame before SAFE_STOP (default: the DBC's, 5)")
    add_limit_arguments(parser, "the ECU's limit")
    parser.add_argument("--dbc", default=None, help="DBC file (default can_dbc/selector_bench.dbc)")
    parser.add_argument("--parent-pid", type=int, default=None, help="end when this process ends (0: never)")
    parser.add_argument("--ignore-sigint", action="store_true", help="ignore Ctrl-C (the bench stops us with SIGTERM)")
    parser.add_argument("--defect", choices=tuple(DEFECTS), default=None,
                        help="for the conformance suite's self-tests only (python -m bench ecu-check): disable exactly "
                             "one check: " + "; ".join(f"{k}: {v}" for k, v in DEFECTS.items()))
    args = parser.parse_args(argv)
    if args.parent_pid is not None and args.parent_pid < 0:  # -5 ended at once, with exit 0
        return _bad_input(f"--parent-pid: a process ID >= 0 (0: never end with a parent), got {args.parent_pid}")

    overrides = {} if args.watchdog_cycles is None else {"watchdog_cycles": args.watchdog_cycles}
    try:
        overrides["limits"] = limits_from_args(args)
        codec = load_codec(args.dbc, receives=ActuatorEcu.RECEIVES, sends=ActuatorEcu.SENDS)
        ecu_config = EcuConfig.from_dbc(codec, **overrides)
        config = config_from_args(args)  # a bus configuration python-can refuses: one line (BusUnavailable)
        refuse_in_process_bus(config, "the emulator answers a bench in another process")
    except (DbcError, ConfigError) as exc:
        return _bad_input(str(exc))
    except ValueError as exc:
        return _bad_input(f"--watchdog-cycles: {exc}")
    ecu = make_ecu(codec, ecu_config, lockstep=args.clock == "lockstep", defect=args.defect)
    stop_flag = [False]

    def on_signal(signum, frame):
        stop_flag[0] = True
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a repeat must not turn the clean end into a death

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, signal.SIG_IGN if args.ignore_sigint else on_signal)
    try:
        bus = open_bus(config, node="ACTUATOR_ECU")
    except (can.CanError, OSError) as exc:
        return _bad_input(str(exc))
    try:
        defect = f" DEFECT={args.defect}" if args.defect else ""
        lim = ecu_config.limits
        print(f"{READY_PREFIX} {config.describe()} clock={args.clock} limits={lim.max_accel:g}/{lim.max_decel:g} m/s^2,"
              f"{lim.max_steer_rate:g} rad/s{defect}", flush=True)
        totals = serve(bus, ecu, args.clock == "realtime", args.parent_pid, stop_flag)
    finally:
        bus.shutdown()
    print(f"{DONE_PREFIX} {json.dumps(totals, allow_nan=False)}", flush=True)
    return 0


def _bad_input(text: str) -> int:
    print(f"actuator_emulator: {text}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
