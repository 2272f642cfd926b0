"""`python -m bench command-centre`: send the car a new destination over the bus, as the paper's
remote command centre does, and report the pilot's answer.

    python -m bench command-centre --goal 3.5,0.25                # the bus python-can's config names
    python -m bench command-centre --run-id RUN --goal 3.5,0.25   # a run on the host-local bus

Steps: wait for the pilot's RouteStatus (the bench is driving), optionally let `--after` seconds
of the car's time pass (counted on the plant's VehicleState cycles, so it means the same in
lockstep and real time), send RouteRequest and repeat it every GenMsgCycleTimeFast (100 ms)
until a RouteStatus answers its id, then print the answer; with `--follow` keep printing the
route state until ARRIVED or ABORTED. The request id defaults to one more than the last one the
pilot answered.

Exit codes: 0 accepted (with --follow: and arrived), 1 rejected (or, with --follow, the run
ended elsewhere), 2 bad input, 3 no answer within --timeout.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

import can

from can_dbc import messages as dbc
from can_dbc.codec import Codec, FrameRejected
from selector.config_checks import ConfigError, finite_number
from selector.route_requests import RequestResult, RouteRequest, RouteState

from bench.bus.selection import add_bus_arguments, config_from_args, open_bus, refuse_in_process_bus
from bench.arguments import OneLineErrorParser
from .route_link import CommandCentreNode, RouteStatusFrame, goal_range_error


class NoAnswer(TimeoutError):
    pass


class CommandCentre:
    """The COMMAND_CENTRE node on a bus (a small blocking client)."""

    def __init__(self, bus: can.BusABC, codec: Codec, log=print) -> None:
        self.bus = bus
        self.codec = codec
        self.node = CommandCentreNode(codec)
        self.log = log
        self.last_status: RouteStatusFrame | None = None
        self._state_id = codec.frame_id(dbc.VehicleState.NAME)
        self._cycles = 0  # plant cycles seen (VehicleState.Cycle unwrapped)
        self._last_cycle8: int | None = None

    def _poll(self, timeout: float) -> RouteStatusFrame | None:
        msg = self.bus.recv(timeout=max(timeout, 0.0))
        if msg is None:
            return None
        if msg.arbitration_id == self._state_id and not msg.is_extended_id:
            try:
                cycle8 = dbc.VehicleState.from_decoded(self.codec.decode(msg)).cycle
            except FrameRejected:
                return None
            if self._last_cycle8 is not None:
                self._cycles += (cycle8 - self._last_cycle8) % dbc.CYCLE_MODULUS
            self._last_cycle8 = cycle8
            return None
        status = self.node.status(msg)
        if status is not None:
            self.last_status = status
        return status

    def wait_for_pilot(self, timeout: float) -> RouteStatusFrame:
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            status = self._poll(left)
            if status is not None:
                return status
        raise NoAnswer(f"no RouteStatus from the pilot within {timeout:g} s: is a run driving on this bus?")

    def wait_car_time(self, seconds: float, timeout: float) -> None:
        """Until `seconds` of plant time have passed since now (VehicleState cycles)."""
        cycle_s = self.codec.cycle_time_s(dbc.VehicleState.NAME)
        start, need = self._cycles, round(seconds / cycle_s)
        deadline = time.monotonic() + timeout
        while self._cycles - start < need:
            if time.monotonic() >= deadline:
                raise NoAnswer(f"the car's clock did not advance {seconds:g} s within {timeout:g} s")
            self._poll(deadline - time.monotonic())

    def request(self, req: RouteRequest, timeout: float) -> RouteStatusFrame:
        """Send `req`, repeated at the DBC's fast cycle, until the pilot answers it."""
        repeat_s = self.codec.attribute(dbc.RouteRequest.NAME, "GenMsgCycleTimeFast") / 1000.0
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.bus.send(self.node.request(req))
            resend = min(time.monotonic() + repeat_s, deadline)
            while (left := resend - time.monotonic()) > 0:
                status = self._poll(left)
                if status is not None and status.answered_id == req.request_id:
                    return status
        raise NoAnswer(f"no answer to request {req.request_id} within {timeout:g} s")

    def follow(self, timeout: float) -> RouteStatusFrame:
        """Print the route state as it changes, until ARRIVED or ABORTED."""
        deadline = time.monotonic() + timeout
        shown = None
        while time.monotonic() < deadline:
            status = self._poll(deadline - time.monotonic())
            if status is None:
                continue
            deadline = time.monotonic() + timeout  # the pilot is alive: wait on
            if shown is None or status.state is not shown.state or status.instructions_left != shown.instructions_left:
                self.log(f"car      {status.describe()}")
                shown = status
            if status.state in (RouteState.ARRIVED, RouteState.ABORTED):
                return status
        raise NoAnswer(f"no RouteStatus for {timeout:g} s before the run ended")


def _goal(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, e.g. 3.5,0.25; got {text!r}") from None
    return x, y


def build_parser(prog: str = "python -m bench command-centre") -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog=prog, description=__doc__.split("\n\n")[0].replace("`", ""),
                                epilog="Exit codes: 0 accepted (with --follow: and arrived), 1 rejected (or the run "
                                       "ended elsewhere), 2 bad input, 3 no answer within --timeout.")
    p.add_argument("--goal", type=_goal, required=True, metavar="X,Y",
                   help="destination in the map's world frame, metres (route.json and the layout picture show it)")
    p.add_argument("--id", type=int, dest="request_id",
                   help="request id 1..255 (default: one more than the last the pilot answered)")
    p.add_argument("--after", type=float, default=0.0, metavar="S",
                   help="send after S seconds of the car's time (plant cycles on the bus; default 0: at once)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="wall seconds to wait for the pilot at each step (default 10)")
    p.add_argument("--follow", action="store_true",
                   help="after the answer, print the route state until the car arrives or the run ends")
    add_bus_arguments(p)
    return p


def main(argv: Sequence[str] | None = None, prog: str = "python -m bench command-centre") -> int:
    args = build_parser(prog).parse_args(argv)
    if args.request_id is not None and not 1 <= args.request_id <= 255:
        print(f"error: --id must be 1..255, got {args.request_id}", file=sys.stderr)
        return 2
    try:
        finite_number("--after", args.after, "[0, 86400] s")
        finite_number("--timeout", args.timeout, "(0, 86400] s")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    codec = Codec()
    gx, gy = args.goal
    if (why := goal_range_error(codec, gx, gy)) is not None:
        print(f"error: --goal: {why}", file=sys.stderr)
        return 2
    config = config_from_args(args)
    refuse_in_process_bus(config, "the command centre talks to a bench in another process")
    print(f"bus      {config.describe()}")
    bus = open_bus(config, node="COMMAND_CENTRE")
    centre = CommandCentre(bus, codec)
    print(f"waiting  for the pilot's RouteStatus (up to {args.timeout:g} s)", flush=True)
    try:
        first = centre.wait_for_pilot(args.timeout)
        print(f"car      {first.describe()}")
        if args.after > 0:
            centre.wait_car_time(args.after, args.timeout + args.after * 10)
        if args.request_id is not None and args.request_id == centre.last_status.answered_id:
            print(f"error: the pilot has answered request {args.request_id} already; a new request takes a new id "
                  f"(leave out --id for the next one)", file=sys.stderr)
            return 2
        rid = args.request_id or (centre.last_status.answered_id % 255) + 1
        req = RouteRequest(rid, (gx, gy))
        print(f"request  {rid}: goal ({gx:g}, {gy:g})", flush=True)
        answer = centre.request(req, args.timeout)
        verdict = answer.result.name + (f" ({answer.reason.name})" if answer.result is RequestResult.REJECTED else "")
        print(f"answer   request {rid} {verdict}; {answer.distance_to_goal:.2f} m to the goal, "
              f"{answer.instructions_left} instruction(s)", flush=True)
        if answer.result is not RequestResult.ACCEPTED:
            return 1
        if args.follow:
            end = centre.follow(args.timeout)
            return 0 if end.state is RouteState.ARRIVED else 1
        return 0
    except NoAnswer as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
