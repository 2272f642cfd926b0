"""Shared value types of the route planner: a planned route and its driving instructions.

``RoutePlanner.plan`` (``selector.route_planner``) produces a :class:`Route`; ``RouteTracker``
(``selector.route_tracker``) follows one; the behavior selector reads its
:class:`DrivingInstruction` list. Nothing here knows about OpenDRIVE or the lane graph, so a
consumer of routes needs only this module.

Conventions (all of ``selector``): metres, radians, right-handed x/y map frame, yaw measured
counter-clockwise from +x; a positive heading change is a left (counter-clockwise) turn; route
``s`` runs from 0 at the start pose to ``Route.length`` at the goal.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "DrivingInstruction",
    "InstructionKind",
    "PolylineProjection",
    "Route",
    "RoutePiece",
    "RoutingError",
    "project_onto_polyline",
    "project_points_onto_polyline",
    "wrap_angle",
]


class RoutingError(Exception):
    """A route cannot be planned: a pose is off every road, or the goal is unreachable."""


class OffRoadError(RoutingError):
    """The start pose (``which == "start"``) or the goal (``"goal"``) is on no drivable lane."""

    def __init__(self, which: str, message: str) -> None:
        self.which = which
        super().__init__(message)


class UnreachableError(RoutingError):
    """Start and goal are on lanes, but no lane path leads from the one to the other."""


class InstructionKind(enum.Enum):
    """What the route asks the driver to do. Follow Lane is implicit: it is never listed."""

    TURN_LEFT = "turn_left"
    TURN_RIGHT = "turn_right"
    CROSS = "cross"
    STOP = "stop"


@dataclass(frozen=True)
class DrivingInstruction:
    """One manoeuvre on the route, located by route ``s`` (metres from the start pose).

    ``heading_change`` is the signed change of travel heading over the manoeuvre (rad, left
    positive). ``junction_id`` is set for manoeuvres through an OpenDRIVE junction, ``None`` for
    bends of ordinary roads and for STOP. ``road_id`` is the road where the manoeuvre starts
    (the connecting road for a junction traversal, the goal road for STOP).
    """

    kind: InstructionKind
    s_start: float
    s_end: float
    heading_change: float
    junction_id: str | None
    road_id: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind.name,
            "s_start": self.s_start,
            "s_end": self.s_end,
            "heading_change_deg": math.degrees(self.heading_change),
            "junction_id": self.junction_id,
            "road_id": self.road_id,
        }


@dataclass(frozen=True)
class RoutePiece:
    """The part of one lane (of one lane section) that the route drives.

    ``s_start``/``s_end`` are distances along the lane centreline in travel direction (0 at the
    lane's entry). ``s_ref_start``/``s_ref_end`` are the same points as OpenDRIVE reference-line
    ``s`` of the road (decreasing for lanes travelled against the reference line).
    ``route_s_start``/``route_s_end`` locate the piece on the route.
    """

    road_id: str
    section_index: int
    lane_id: int
    junction_id: str | None
    s_start: float
    s_end: float
    s_ref_start: float
    s_ref_end: float
    route_s_start: float
    route_s_end: float
    start_xy: tuple[float, float]
    end_xy: tuple[float, float]

    @property
    def length(self) -> float:
        return self.s_end - self.s_start

    def to_dict(self) -> dict[str, Any]:
        return {
            "road_id": self.road_id,
            "section_index": self.section_index,
            "lane_id": self.lane_id,
            "junction_id": self.junction_id,
            "s_start": self.s_start,
            "s_end": self.s_end,
            "s_ref_start": self.s_ref_start,
            "s_ref_end": self.s_ref_end,
            "route_s_start": self.route_s_start,
            "route_s_end": self.route_s_end,
            "start_xy": list(self.start_xy),
            "end_xy": list(self.end_xy),
        }


@dataclass(frozen=True, eq=False)
class Route:
    """A planned route: lane pieces, the driven centreline and the instructions along it.

    The centreline arrays (``x``, ``y``, ``heading``, ``s``, ``lane_width``, ``piece_index``)
    share one index; ``s`` is strictly increasing from 0 to ``length``. ``piece_index[i]`` is
    the index in ``pieces`` of the lane that sample ``i`` belongs to.
    """

    pieces: tuple[RoutePiece, ...]
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    s: np.ndarray
    lane_width: np.ndarray
    piece_index: np.ndarray
    instructions: tuple[DrivingInstruction, ...]
    start_pose: tuple[float, float, float]
    goal_xy: tuple[float, float]
    turn_max_radius: float = field(default=1.0)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def piece_at(self, s: float) -> RoutePiece:
        """The piece that contains route distance ``s`` (clamped to the route)."""
        return self.pieces[self.piece_number_at(s)]

    def piece_number_at(self, s: float) -> int:
        """The index in ``pieces`` of the piece that contains route distance ``s`` (clamped)."""
        i = int(np.searchsorted(self.s, min(max(s, 0.0), self.length), side="right")) - 1
        return int(self.piece_index[min(max(i, 0), len(self.s) - 1)])

    def to_dict(self) -> dict[str, Any]:
        return {
            "length": self.length,
            "start_pose": {"x": self.start_pose[0], "y": self.start_pose[1],
                           "yaw_deg": math.degrees(self.start_pose[2])},
            "goal": {"x": self.goal_xy[0], "y": self.goal_xy[1]},
            "turn_max_radius": self.turn_max_radius,
            "pieces": [p.to_dict() for p in self.pieces],
            "instructions": [i.to_dict() for i in self.instructions],
        }


_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float | np.ndarray) -> Any:
    """Wrap an angle (or array of angles) to (-pi, pi]."""
    if isinstance(angle, float):  # a scalar (several per pilot cycle): Python's % is numpy's mod, bit for bit
        return math.pi - ((math.pi - float(angle)) % _TWO_PI)
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


@dataclass(frozen=True)
class PolylineProjection:
    """The foot of a point on a sampled polyline.

    ``index`` is the first sample of the segment holding the foot and ``fraction`` its position
    on it (0..1); ``s`` the interpolated arc length; ``lateral`` the signed offset of the point
    (left of the travel direction positive); ``distance`` its absolute value.
    """

    index: int
    fraction: float
    s: float
    x: float
    y: float
    heading: float
    lateral: float
    distance: float


def project_onto_polyline(
    px: float,
    py: float,
    x: np.ndarray,
    y: np.ndarray,
    s: np.ndarray,
    heading: np.ndarray,
    lo: int = 0,
    hi: int | None = None,
    allowed: np.ndarray | None = None,
) -> PolylineProjection:
    """Project (px, py) onto the polyline samples ``lo..hi-1`` (inclusive of both segment ends).

    The nearest sample is found first, then the foot is refined on its two adjacent segments,
    so the result is exact for the polyline, not just sample-accurate. ``allowed`` optionally
    masks the samples (within ``lo..hi``) that may be the nearest one, e.g. by heading.
    """
    n = len(x)
    hi = n if hi is None else min(hi, n)
    lo = max(lo, 0)
    if hi - lo < 1:
        raise ValueError("empty polyline window")
    dx = x[lo:hi] - px
    dy = y[lo:hi] - py
    d2 = dx * dx + dy * dy
    if allowed is not None:
        d2 = np.where(allowed, d2, np.inf)
    return _refined(float(px), float(py), lo + int(d2.argmin()), x, y, s, heading, lo, hi)


def project_points_onto_polyline(points: np.ndarray, x: np.ndarray, y: np.ndarray, s: np.ndarray,
                                 heading: np.ndarray, lo: int = 0, hi: int | None = None) -> list[PolylineProjection]:
    """`project_onto_polyline` of each (px, py) row of `points` on one window, the nearest samples
    found in one array operation (the wheels of the car, every control cycle); the same results."""
    hi = len(x) if hi is None else min(hi, len(x))
    lo = max(lo, 0)
    if hi - lo < 1:
        raise ValueError("empty polyline window")
    points = np.asarray(points, dtype=float)
    dx = x[lo:hi] - points[:, :1]
    dy = y[lo:hi] - points[:, 1:2]
    nearest = (dx * dx + dy * dy).argmin(axis=1)
    return [_refined(float(px), float(py), lo + int(i), x, y, s, heading, lo, hi)
            for (px, py), i in zip(points.tolist(), nearest.tolist())]


def _refined(px: float, py: float, i: int, x: np.ndarray, y: np.ndarray, s: np.ndarray, heading: np.ndarray,
             lo: int, hi: int) -> PolylineProjection:
    """The exact foot of (px, py) on the two segments beside its nearest sample `i`."""
    n = len(x)
    # From here on scalars: Python floats (`item`), the same IEEE arithmetic as numpy's scalars, faster.
    best: tuple[float, int, float] | None = None  # (squared distance, segment start, fraction)
    for j in (i - 1, i):
        if j < lo or j + 1 >= hi:
            continue
        xj, yj = x.item(j), y.item(j)
        sx, sy = x.item(j + 1) - xj, y.item(j + 1) - yj
        seg2 = sx * sx + sy * sy
        t = 0.0 if seg2 <= 0.0 else min(max(((px - xj) * sx + (py - yj) * sy) / seg2, 0.0), 1.0)
        fx, fy = xj + t * sx - px, yj + t * sy - py
        cand = (fx * fx + fy * fy, j, t)
        if best is None or cand[0] < best[0]:
            best = cand
    if best is None:  # a one-sample window
        j, t = i, 0.0
    else:
        _, j, t = best
    k = min(j + 1, n - 1)
    xj, yj, sj, hj = x.item(j), y.item(j), s.item(j), heading.item(j)
    fx = xj + t * (x.item(k) - xj)
    fy = yj + t * (y.item(k) - yj)
    fs = sj + t * (s.item(k) - sj)
    fh = hj + t * wrap_angle(heading.item(k) - hj)
    # Sign from the path direction at the foot: left of the travel direction is positive.
    lateral = -math.sin(fh) * (px - fx) + math.cos(fh) * (py - fy)
    dist = math.hypot(px - fx, py - fy)
    if (k == n - 1 and t >= 1.0) or (j == 0 and t <= 0.0):
        # Beyond an end of the polyline (e.g. a car past the goal): the offset across the path
        # is the perpendicular part only; the distance along it is not a lateral offset.
        return PolylineProjection(j, float(t), fs, fx, fy, float(wrap_angle(fh)), lateral, dist)
    return PolylineProjection(j, float(t), fs, fx, fy, float(wrap_angle(fh)),
                              math.copysign(dist, lateral) if dist > 0 else 0.0, dist)
