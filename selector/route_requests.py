"""Route requests from the remote command centre: may the car take this new destination, and how.

In the paper the route planner gets its start and destination from a remote command centre. A
request here names a goal (x, y) on the map and an id; the car answers it from where it is:

    decision = decide(planner, RouteRequest(7, (3.5, 1.5)), pose=(x, y, yaw), speed=v,
                      decel=1.5)
    decision.result      # RequestResult.ACCEPTED, decision.route: the route to drive from now on
                         # or REJECTED with decision.reason, and the car keeps its route

Rules (the reason codes are the DBC's RouteStatus.RouteRejectReason):
  * the route starts at the car's current pose, projected onto the lane it drives on (the
    planner's start rule: heading within 90 degrees, within the lane's lateral tolerance; the
    lane of the route being driven where it is one of them, so a request inside a junction
    keeps the connecting lane the car is on); no such lane -> VEHICLE_OFF_ROAD;
  * the goal is projected onto the nearest lane (either direction); none -> GOAL_OFF_ROAD;
  * no lane path from the car's lane to the goal's -> UNREACHABLE;
  * the route is shorter than the car needs to stop from its speed (v^2 / (2 decel) plus a
    margin) -> GOAL_TOO_CLOSE: accepting it would mean overshooting the goal, so the car keeps
    its route and the command centre may ask for a goal further on;
  * the route ends inside a junction or a sharp bend (centreline curvature at the goal at least
    1 / turn_max_radius, the planner's turn rule) -> GOAL_IN_MANOEUVRE: the car would stop in
    the middle of a manoeuvre, where the Stop network was never trained (as a layout's routes
    end on straight mats).
Pure: a function of the planner (an immutable map query), the request and the vehicle state.
Which requests reach `decide` (E2E checks, repetitions of the request last answered) is the
receiver's business (`bench.nodes.route_link`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from .route import OffRoadError, Route, UnreachableError

__all__ = ["Anchor", "RequestResult", "RouteDecision", "RouteRejectReason", "RouteRequest", "RouteState",
           "decide", "manoeuvre_at_goal", "stopping_distance"]

#: Added to the braking distance before a route counts as long enough to stop on (m): the
#: speed loop's lag and the 20 ms command cycle.
STOP_MARGIN = 0.1


class RequestResult(enum.IntEnum):
    """Mirrors the DBC value table of RouteStatus.RequestResult."""

    NONE = 0
    ACCEPTED = 1
    REJECTED = 2


class RouteRejectReason(enum.IntEnum):
    """Mirrors the DBC value table of RouteStatus.RouteRejectReason."""

    NONE = 0
    GOAL_OFF_ROAD = 1
    UNREACHABLE = 2
    VEHICLE_OFF_ROAD = 3
    GOAL_TOO_CLOSE = 4
    GOAL_IN_MANOEUVRE = 5


class RouteState(enum.IntEnum):
    """Mirrors the DBC value table of RouteStatus.RouteState."""

    IDLE = 0
    DRIVING = 1
    ARRIVED = 2
    ABORTED = 3


@dataclass(frozen=True)
class RouteRequest:
    request_id: int  # 1..255 (0 is the run's own route)
    goal: tuple[float, float]  # world x, y (m)

    def __post_init__(self) -> None:
        if not 1 <= int(self.request_id) <= 255:
            raise ValueError(f"request id must be 1..255, got {self.request_id!r}")
        if not all(math.isfinite(float(v)) for v in self.goal):
            raise ValueError(f"goal must be finite, got {self.goal!r}")


@dataclass(frozen=True)
class RouteDecision:
    request: RouteRequest
    result: RequestResult
    reason: RouteRejectReason
    route: Route | None  # the new route when accepted
    detail: str  # one line for logs and events

    @property
    def accepted(self) -> bool:
        return self.result is RequestResult.ACCEPTED

    def to_dict(self) -> dict:
        out = {"request_id": self.request.request_id, "goal": list(self.request.goal),
               "result": self.result.name, "reason": self.reason.name, "detail": self.detail}
        if self.route is not None:
            out["route_length_m"] = self.route.length
            out["instructions"] = [i.to_dict() for i in self.route.instructions]
        return out


def stopping_distance(speed: float, decel: float, margin: float = STOP_MARGIN) -> float:
    """Distance to stop from `speed` braking at `decel` (m/s^2), plus `margin`."""
    if not decel > 0:
        raise ValueError(f"decel must be > 0, got {decel!r}")
    return max(speed, 0.0) ** 2 / (2.0 * decel) + margin


@dataclass(frozen=True)
class Anchor:
    """Where a new route starts when the car is in the middle of a manoeuvre: the manoeuvre's
    start on the route being driven, `behind` metres back along it, on lane `lane` (road, lane
    section, lane). Planning from there keeps the whole manoeuvre in the new route: a route
    planned from mid-bend would see less than the 45 degrees that make a turn instruction, and
    the selector would hand the rest of the turn to Follow Lane. `through`: the lanes after
    `lane` the car has already entered (inside the junction: the manoeuvre it is committed to)."""

    pose: tuple[float, float, float]
    behind: float
    lane: tuple[str, int, int] | None = None
    through: tuple[tuple[str, int, int], ...] = ()


#: The stretch before the goal over which its curvature is measured (m): the last few points.
GOAL_CURVATURE_SPAN = 0.05


def manoeuvre_at_goal(route: Route) -> str | None:
    """Where the route's goal lies if it is inside a junction or a sharp bend ("inside junction
    4", "in a bend of radius 0.45 m"), None on a straight or gentle lane."""
    last = route.pieces[-1]
    if last.junction_id is not None:
        return f"inside junction {last.junction_id}"
    first = int(np.searchsorted(route.s, route.s[-1] - GOAL_CURVATURE_SPAN))  # the last few samples
    s, heading = route.s[first:], np.unwrap(route.heading[first:])
    if len(s) < 2 or s[-1] - s[0] <= 0:
        return None
    curvature = abs(float(heading[-1] - heading[0])) / float(s[-1] - s[0])
    if curvature >= 1.0 / route.turn_max_radius:
        return f"in a bend of radius {1.0 / curvature:.2f} m"
    return None


def decide(planner, request: RouteRequest, pose: tuple[float, float, float], speed: float, *,
           decel: float, margin: float = STOP_MARGIN, on_lane: tuple[str, int, int] | None = None,
           anchor: Anchor | None = None) -> RouteDecision:
    """Accept `request` with the route from `pose` to its goal, or reject it with the reason.

    `planner` is a `selector.route_planner.RoutePlanner` (anything with its `plan`); `on_lane`
    the (road, lane section, lane) the car drives on, if known: the new route starts on it.
    With an `anchor` the route starts there instead (the car is `anchor.behind` m into it)."""

    def rejected(reason: RouteRejectReason, detail: str) -> RouteDecision:
        return RouteDecision(request, RequestResult.REJECTED, reason, None, detail)

    # min_length 0: a goal just ahead is the short route, which GOAL_TOO_CLOSE below refuses
    # by the car's speed (not the lap a run's own route takes to a goal at its start)
    try:
        if anchor is not None:
            route = planner.plan(anchor.pose, request.goal, prefer_lane=anchor.lane, through=anchor.through,
                                 min_length=0.0)
        else:
            route = planner.plan(pose, request.goal, prefer_lane=on_lane, min_length=0.0)
    except OffRoadError as exc:
        reason = RouteRejectReason.GOAL_OFF_ROAD if exc.which == "goal" else RouteRejectReason.VEHICLE_OFF_ROAD
        return rejected(reason, str(exc))
    except UnreachableError as exc:
        return rejected(RouteRejectReason.UNREACHABLE, str(exc))
    if (where := manoeuvre_at_goal(route)) is not None:
        return rejected(RouteRejectReason.GOAL_IN_MANOEUVRE, f"the goal lies {where}: a route ends on a lane "
                                                             "outside junctions and sharp bends")
    need = stopping_distance(speed, decel, margin)
    ahead = route.length - (anchor.behind if anchor is not None else 0.0)
    if ahead < need:
        return rejected(RouteRejectReason.GOAL_TOO_CLOSE,
                        f"the goal is {ahead:.2f} m ahead; stopping from {speed:.2f} m/s needs {need:.2f} m")
    return RouteDecision(request, RequestResult.ACCEPTED, RouteRejectReason.NONE, route,
                         f"{route.length:.2f} m, {len(route.instructions)} instructions")
