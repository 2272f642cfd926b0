"""Route tracker: where the car is on a planned route, every control cycle.

``RouteTracker(route).update(x, y, yaw)`` projects the pose onto the route centreline and
returns a :class:`RouteProgress`: route ``s``, lateral offset (left positive), heading error
(yaw - path heading, in (-pi, pi]), the current instruction (``s`` inside its
[s_start, s_end]), the next one (the first with ``s_start > s``) and the distance to it, the
progress fraction and an ``off_route`` flag.

Why a window: a route may pass near itself (a figure-eight crossing, a hairpin next to a
parallel lane); the nearest centreline point is then ambiguous. After the first update the
projection is searched only from ``window_behind`` before to ``window_ahead`` after the previous
``s`` (sliding forward if the foot sits at the window's end, for callers that update rarely).
A windowed foot whose travel heading is more than 90 degrees from the yaw (a later pass of the
route crossing the car's lane inside the window: a small loop back into a crossing) gives way to
the window's nearest foot running the car's way, when that one is within ``reacquire_distance``.
Only when that windowed foot is farther than ``reacquire_distance`` from the car (default: the
lane width there) does the tracker search the whole route, preferring points whose travel
heading is within 90 degrees of the yaw, and take the global foot if it is closer.

Cost: numpy on a few hundred samples per update (tens of microseconds); no allocation grows
with the route length except in the rare global search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .route import (DrivingInstruction, PolylineProjection, Route, RoutePiece,
                    project_onto_polyline, wrap_angle)

__all__ = ["RouteProgress", "RouteTracker"]

LAP_TIE = 0.01  # m: a foot point on the route's first metres this much farther still wins (laps)


@dataclass(frozen=True)
class RouteProgress:
    s: float
    lateral_offset: float
    heading_error: float
    distance_to_next: float  # math.inf when no instruction lies ahead
    next_instruction: DrivingInstruction | None
    current_instruction: DrivingInstruction | None
    progress: float          # s / route length, in [0, 1]
    off_route: bool
    piece: RoutePiece
    reacquired: bool         # this update needed the whole-route search


class RouteTracker:
    """Follows one route; keep one tracker per car and call ``update`` every cycle."""

    def __init__(self, route: Route, *, window_behind: float = 1.0, window_ahead: float = 3.0,
                 reacquire_distance: float | None = None, off_route_margin: float = 0.15,
                 off_route_tolerance: float | None = None) -> None:
        """``off_route`` is set when |lateral offset| exceeds ``off_route_tolerance`` or, if
        that is None, half the lane width at the foot point plus ``off_route_margin``."""
        self.route = route
        self.window_behind = window_behind
        self.window_ahead = window_ahead
        self.reacquire_distance = reacquire_distance
        self.off_route_margin = off_route_margin
        self.off_route_tolerance = off_route_tolerance
        self._starts = np.array([i.s_start for i in route.instructions])
        self._ends = np.array([i.s_end for i in route.instructions])
        self._s: float | None = None

    def reset(self) -> None:
        """Forget the previous position: the next update searches the whole route."""
        self._s = None

    def update(self, x: float, y: float, yaw: float) -> RouteProgress:
        reacquired = False
        if self._s is None:
            foot = self._global(x, y, yaw)
            reacquired = True
        else:
            foot = self._windowed(x, y, yaw, self._s)
            if foot.distance > self._reacquire_limit(foot):
                candidate = self._global(x, y, yaw)
                if candidate.distance < foot.distance:
                    foot, reacquired = candidate, True
        self._s = foot.s
        return self._progress(foot, yaw, reacquired)

    # -- projection ---------------------------------------------------------------------------

    def _windowed(self, x: float, y: float, yaw: float, s_prev: float) -> PolylineProjection:
        r = self.route
        n = len(r.s)
        for _ in range(64):  # slide at most 64 windows ahead in one update
            lo = max(int(r.s.searchsorted(s_prev - self.window_behind)) - 1, 0)
            hi = min(int(r.s.searchsorted(s_prev + self.window_ahead)) + 1, n)
            foot = project_onto_polyline(x, y, r.x, r.y, r.s, r.heading, lo, hi)
            if math.cos(yaw - foot.heading) <= 0.0:
                foot = self._facing(x, y, yaw, lo, hi, foot)
            at_window_end = foot.index >= hi - 2 and foot.fraction >= 1.0 and hi < n
            if not at_window_end:
                return foot
            s_prev = foot.s + self.window_behind
        return foot

    def _facing(self, x: float, y: float, yaw: float, lo: int, hi: int,
                foot: PolylineProjection) -> PolylineProjection:
        """For a windowed foot that runs against the car (a later pass of the route crossing the
        car's lane, e.g. a loop back into a crossing): the window's nearest foot running the car's
        way, if it is on the car's lane (within the reacquire limit); else `foot`."""
        r = self.route
        allowed = np.cos(r.heading[lo:hi] - yaw) > 0.0
        if not allowed.any():
            return foot
        facing = project_onto_polyline(x, y, r.x, r.y, r.s, r.heading, lo, hi, allowed=allowed)
        return facing if facing.distance <= self._reacquire_limit(facing) else foot

    def _global(self, x: float, y: float, yaw: float) -> PolylineProjection:
        r = self.route
        allowed = np.cos(r.heading - yaw) > 0.0
        mask = allowed if allowed.any() else None
        foot = project_onto_polyline(x, y, r.x, r.y, r.s, r.heading, allowed=mask)
        # A lap ends where it starts: of two stretches as near, the route's beginning, so a car
        # at the start of a lap does not count as arrived.
        hi = int(np.searchsorted(r.s, self.window_ahead)) + 1
        if foot.s > self.window_ahead and hi < len(r.s) and (mask is None or mask[:hi].any()):
            early = project_onto_polyline(x, y, r.x, r.y, r.s, r.heading, 0, hi,
                                          allowed=None if mask is None else mask[:hi])
            if early.distance <= foot.distance + LAP_TIE:
                return early
        return foot

    def _width_at(self, foot: PolylineProjection) -> float:
        w = self.route.lane_width
        k = min(foot.index + 1, len(w) - 1)
        return float(w[foot.index] + foot.fraction * (w[k] - w[foot.index]))

    def _reacquire_limit(self, foot: PolylineProjection) -> float:
        if self.reacquire_distance is not None:
            return self.reacquire_distance
        return max(self._width_at(foot), 1e-3)

    # -- result -------------------------------------------------------------------------------

    def _progress(self, foot: PolylineProjection, yaw: float, reacquired: bool) -> RouteProgress:
        r = self.route
        s = foot.s
        instructions = r.instructions
        i_next = int(self._starts.searchsorted(s, side="right"))
        next_instruction = instructions[i_next] if i_next < len(instructions) else None
        inside = np.nonzero((self._starts <= s) & (s <= self._ends))[0]
        current = instructions[int(inside[-1])] if len(inside) else None
        tolerance = (self.off_route_tolerance if self.off_route_tolerance is not None
                     else 0.5 * self._width_at(foot) + self.off_route_margin)
        length = r.length
        return RouteProgress(
            s=s,
            lateral_offset=foot.lateral,
            heading_error=float(wrap_angle(yaw - foot.heading)),
            distance_to_next=(next_instruction.s_start - s) if next_instruction else math.inf,
            next_instruction=next_instruction,
            current_instruction=current,
            progress=min(max(s / length, 0.0), 1.0) if length > 0 else 1.0,
            off_route=abs(foot.lateral) > tolerance,
            piece=r.pieces[int(r.piece_index[min(foot.index, len(r.piece_index) - 1)])],
            reacquired=reacquired,
        )
