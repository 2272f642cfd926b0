"""Route requests on the bus: the command centre's frames and the pilot's side of them.

Two nodes of the DBC meet here (`can_dbc/selector_bench.dbc`, RouteRequest and RouteStatus):
  - COMMAND_CENTRE (`CommandCentreNode`): encodes RouteRequest, decodes RouteStatus. Used by the
    command-centre tool (`python -m bench command-centre`) and by a run's scripted requests
    (`RunConfig.route_requests`, `ScriptedCommandCentre`).
  - PILOT (`RouteService`): every pilot cycle of a run it takes the RouteRequest frames that came
    in (E2E-checked: a bad CRC or a repeated counter is dropped and counted), answers each new
    request with `selector.route_requests.decide` and a RouteStatus frame at once, answers a
    repetition of the request it last answered again without replanning, and sends RouteStatus
    every GenMsgCycleTime (100 ms) with the route's state, the distance to the goal and the
    instructions left. An accepted request hands the drive loop a new route.
Everything goes through the DBC (cantools); nothing here packs bits.
"""

from __future__ import annotations

import math
import re
from collections import Counter as Tally
from dataclasses import dataclass, field
from typing import Sequence

import can
import numpy as np

from can_dbc import messages as dbc
from can_dbc.codec import Codec, FrameRejected, reject_reason_for
from can_dbc.e2e import E2EChecker, RollingCounter
from selector.route import InstructionKind, Route
from selector.route_requests import (Anchor, RequestResult, RouteDecision, RouteRejectReason, RouteRequest, RouteState,
                                     decide)
from selector.route_tracker import RouteProgress


def _lane_at(route: Route, s: float) -> tuple[str, int, int]:
    """(road id, lane section index, lane id) of the route piece at `s`: a new route starts on it
    (inside a junction every connecting lane overlaps the car's at first)."""
    piece = route.piece_at(s)
    return piece.road_id, piece.section_index, piece.lane_id


def anchor_for(route: Route, progress: RouteProgress | None) -> Anchor | None:
    """The new route's start when the car is inside a manoeuvre of `route` (see `Anchor`), else None."""
    if progress is None:
        return None
    s = progress.s
    ins = next((i for i in route.instructions if i.s_start <= s < i.s_end and i.kind is not InstructionKind.STOP), None)
    if ins is None:
        return None
    i = min(int(np.searchsorted(route.s, ins.s_start)), len(route.s) - 1)
    pose = (float(route.x[i]), float(route.y[i]), float(route.heading[i]))
    first, now = route.piece_number_at(float(route.s[i])), route.piece_number_at(s)
    through = tuple((p.road_id, p.section_index, p.lane_id) for p in route.pieces[first + 1:now + 1])
    return Anchor(pose, s - float(route.s[i]), _lane_at(route, float(route.s[i])), through)


def _behind(start: tuple | None) -> float:
    """Where the car is on a new route planned from `start` = (on_lane, anchor)."""
    return start[1].behind if start is not None and start[1] is not None else 0.0


@dataclass(frozen=True)
class RouteStatusFrame:
    """A decoded RouteStatus."""

    state: RouteState
    answered_id: int
    result: RequestResult
    reason: RouteRejectReason
    distance_to_goal: float
    instructions_left: int

    @classmethod
    def of(cls, frame: dbc.RouteStatus) -> RouteStatusFrame:
        return cls(RouteState(frame.route_state), frame.answered_request_id, RequestResult(frame.request_result),
                   RouteRejectReason(frame.route_reject_reason), frame.distance_to_goal, frame.instructions_left)

    def describe(self) -> str:
        answer = "" if self.answered_id == 0 else (
            f"; request {self.answered_id} {self.result.name}"
            + (f" ({self.reason.name})" if self.result is RequestResult.REJECTED else ""))
        return (f"{self.state.name}, {self.distance_to_goal:.2f} m to the goal, "
                f"{self.instructions_left} instruction(s) left{answer}")


class CommandCentreNode:
    """The COMMAND_CENTRE node's frames: RouteRequest out, RouteStatus in."""

    def __init__(self, codec: Codec, counter_start: int = 0) -> None:
        self.codec = codec
        self._counter = RollingCounter(counter_start)
        self.status_id = codec.frame_id(dbc.RouteStatus.NAME)

    def request(self, req: RouteRequest) -> can.Message:
        return dbc.RouteRequest(request_id=int(req.request_id), goal_x=float(req.goal[0]), goal_y=float(req.goal[1])
                                ).encode(self.codec, self._counter.next())

    def status(self, msg: can.Message) -> RouteStatusFrame | None:
        """The RouteStatus in `msg` (None for any other frame or a broken one)."""
        if msg.arbitration_id != self.status_id or msg.is_extended_id:
            return None
        try:
            return RouteStatusFrame.of(dbc.RouteStatus.from_decoded(self.codec.decode(msg)))
        except FrameRejected:
            return None


def goal_range_error(codec: Codec, x: float, y: float) -> str | None:
    """Why (x, y) cannot be a RouteRequest goal (outside the DBC's GoalX/GoalY range), else None."""
    (x_lo, x_hi), (y_lo, y_hi) = dbc.RouteRequest.limits(codec, "goal_x"), dbc.RouteRequest.limits(codec, "goal_y")
    if x_lo <= x <= x_hi and y_lo <= y <= y_hi:
        return None
    return f"goal ({x:g}, {y:g}) outside the DBC's range [{x_lo:g}, {x_hi:g}] x [{y_lo:g}, {y_hi:g}] m"


_SCRIPT_ITEM = re.compile(r"^\s*(?P<t>[-+0-9.eE]+)\s*@\s*(?P<x>[-+0-9.eE]+)\s*,\s*(?P<y>[-+0-9.eE]+)\s*$")


def parse_route_requests(text: str, codec: Codec | None = None) -> tuple[tuple[float, RouteRequest], ...]:
    """`"T@X,Y; T@X,Y"` -> ((T, RouteRequest(1, (X, Y))), ...): requests at run time T (s), ids
    1, 2, ... in time order. Goals must lie in the DBC's GoalX/GoalY range (`codec`, default the
    bench's DBC). Raises ValueError naming the bad item."""
    items = [s for s in re.split(r"[;\n]", text) if s.strip()]
    if not items:
        return ()
    codec = codec or Codec()
    timed = []
    for n, item in enumerate(items, start=1):
        m = _SCRIPT_ITEM.match(item)
        if m is None:
            raise ValueError(f"route request {n} {item.strip()!r}: expected T@X,Y (run time in s, goal in m), "
                             f"e.g. 4.0@3.5,0.25")
        t, x, y = (float(m[k]) for k in ("t", "x", "y"))
        if not all(math.isfinite(v) for v in (t, x, y)) or t < 0:
            raise ValueError(f"route request {n} {item.strip()!r}: time must be >= 0 and all values finite")
        if (why := goal_range_error(codec, x, y)) is not None:
            raise ValueError(f"route request {n} {item.strip()!r}: {why}")
        if n > 255:
            raise ValueError("at most 255 route requests per run (RequestId is 1..255)")
        timed.append((t, (x, y)))
    timed.sort(key=lambda item: item[0])
    return tuple((t, RouteRequest(n, goal)) for n, (t, goal) in enumerate(timed, start=1))


class ScriptedCommandCentre:
    """The command centre of a run's `route_requests`: each request's frame when its time has come.

    Deterministic in lockstep: the frame is due at a plant time, not a wall-clock one."""

    def __init__(self, codec: Codec, script: Sequence[tuple[float, RouteRequest]]) -> None:
        self.node = CommandCentreNode(codec)
        self._pending = list(script)

    def due(self, t: float) -> list[can.Message]:
        out = []
        while self._pending and self._pending[0][0] <= t + 1e-9:
            out.append(self.node.request(self._pending.pop(0)[1]))
        return out

    def not_sent(self) -> list[tuple[float, RouteRequest]]:
        """The requests whose time had not come when the run ended (it arrived or stopped first)."""
        return list(self._pending)


@dataclass
class RouteService:
    """The pilot's route handling during a run; see the module docstring.

    `planner`: the run's `RoutePlanner`; `decel`: the braking the pilot plans to stop with
    (for GOAL_TOO_CLOSE)."""

    codec: Codec
    planner: object
    decel: float
    script: ScriptedCommandCentre | None = None  # the run's own command centre, if it has scripted requests
    decisions: list[tuple[float, RouteDecision]] = field(default_factory=list)
    dropped: Tally = field(default_factory=Tally)  # RouteRequest frames not used, by reason

    def __post_init__(self) -> None:
        self._request_id = self.codec.frame_id(dbc.RouteRequest.NAME)
        self._checker = E2EChecker(self.codec.max_delta_counter(dbc.RouteRequest.NAME))
        self._counter = RollingCounter()
        period = self.codec.cycle_time_s(dbc.RouteStatus.NAME)
        self._period = period if period else 0.1
        self._next_status_t = 0.0
        self._last: RouteDecision | None = None

    def wants(self, msg: can.Message) -> bool:
        """Whether `msg` is for this node (RouteRequest)."""
        return msg.arbitration_id == self._request_id and not msg.is_extended_id

    def _take(self, msg: can.Message, own: bool = False) -> RouteRequest | None:
        """The request in `msg`, or None (dropped and counted). `own`: a frame this process sent
        (the scripted command centre): decoded, but not put through the live sender's counter
        check, which a second sender's counter would disturb."""
        try:
            decoded = self.codec.decode(msg)
        except FrameRejected as exc:
            self.dropped[exc.reason.name] += 1
            return None
        reason = None if own else reject_reason_for(self._checker.check(decoded.counter, decoded.crc_ok))
        if reason is not None:
            self.dropped[reason.name] += 1
            return None
        frame = dbc.RouteRequest.from_decoded(decoded)
        return RouteRequest(frame.request_id, (frame.goal_x, frame.goal_y))

    def cycle(self, t: float, frames: Sequence[can.Message], pose: tuple[float, float, float], speed: float,
              route: Route, progress: RouteProgress) -> tuple[list[can.Message], RouteDecision | None]:
        """This pilot cycle's frames to send (the scripted command centre's RouteRequests, if due,
        then RouteStatus), and a new accepted decision (if any).

        Of several new requests in one cycle the last one wins (each is answered). Scripted
        requests go on the bus like any other and are taken here as they are sent (a bus does
        not hand a sender its own frames back)."""
        out: list[can.Message] = self.script.due(t) if self.script is not None else []
        arrived = [(m, False) for m in frames] + [(m, True) for m in out]
        accepted: RouteDecision | None = None
        answered = False
        s = progress.s if progress is not None else 0.0
        start: tuple | None = None  # (on_lane, anchor): where a new route starts, worked out on the first request
        for msg, own in arrived:
            if not self.wants(msg):
                continue
            req = self._take(msg, own)
            if req is None:
                continue
            if self._last is not None and req == self._last.request:
                pass  # a repetition (the sender has not seen our answer yet): answer again, same result
            else:
                if start is None:
                    start = (_lane_at(route, s) if progress is not None else None, anchor_for(route, progress))
                d = decide(self.planner, req, pose, speed, decel=self.decel, on_lane=start[0], anchor=start[1])
                self.decisions.append((t, d))
                self._last = d
                if d.accepted:
                    accepted = d
            # the status describes the route driven from now on (the car `anchor.behind` into a new one)
            shown, shown_s = (accepted.route, _behind(start)) if accepted else (route, s)
            out.append(self._status(RouteState.DRIVING, shown, shown_s))
            answered = True
        if accepted is not None:
            route, s = accepted.route, _behind(start)
        if t + 1e-9 >= self._next_status_t and not answered:  # an answer is also this period's status
            out.append(self._status(RouteState.DRIVING, route, s))
            answered = True
        if answered:
            self._next_status_t = t + self._period
        return out, accepted

    def final(self, arrived: bool, route: Route, progress: RouteProgress | None) -> can.Message:
        """The RouteStatus after the run: ARRIVED or ABORTED."""
        return self._status(RouteState.ARRIVED if arrived else RouteState.ABORTED, route,
                            progress.s if progress is not None else 0.0)

    def _status(self, state: RouteState, route: Route, s: float) -> can.Message:
        last = self._last
        return dbc.RouteStatus(
            route_state=state,
            answered_request_id=last.request.request_id if last else 0,
            request_result=last.result if last else RequestResult.NONE,
            route_reject_reason=last.reason if last else RouteRejectReason.NONE,
            distance_to_goal=max(route.length - s, 0.0),
            instructions_left=min(sum(1 for i in route.instructions if i.s_end >= s - 1e-9), 255),
        ).clipped(self.codec).encode(self.codec, self._counter.next())

    def not_sent(self) -> list[tuple[float, RouteRequest]]:
        """The scripted requests the run ended before sending (none without a script)."""
        return self.script.not_sent() if self.script is not None else []

    def to_dict(self) -> dict:
        return {"requests": [{"t": t, **d.to_dict()} for t, d in self.decisions],
                "not_sent": [{"t": t, "request_id": r.request_id, "goal": list(r.goal)} for t, r in self.not_sent()],
                "dropped_frames": dict(self.dropped)}
