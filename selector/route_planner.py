"""Route planner: shortest lane route on an OpenDRIVE map and the driving instructions on it.

``RoutePlanner(road_map)`` (or ``RoutePlanner.from_file(path)``) samples every drivable lane
once and builds the lane graph (``selector.lane_graph``) and a grid index of lane points;
``plan(start=(x, y, yaw), goal=(x, y))`` then answers a query in about a millisecond.

Where a route begins and ends
    * Start: the pose is projected onto every drivable lane nearby; a lane qualifies when its
      travel heading at the foot point is within 90 degrees of ``yaw`` and the point is within
      the lateral tolerance (half that lane's width there + ``lateral_margin``, default
      0.15 m). Where lanes overlap (junction entries, lane-section and road joints) all
      qualifying lanes within 1 cm (``OVERLAP_TOLERANCE``) of the nearest, among those the
      point lies alongside rather than beyond an end of, are tried: the shortest route wins.
    * Goal: the same, in either travel direction, without the heading test. The route ends
      at the goal's foot point, mid-lane.
    * The route is the shortest by centreline length (Dijkstra on the lane graph); the start
      lane is driven from the foot point, so "goal ahead on the same lane" is the trivial
      route and "goal behind on the same lane" goes round a loop if there is one.
    * A route is at least ``min_length`` long (default ``MIN_ROUTE_LENGTH``, 0.1 m: what a car
      at rest needs to stop on, the margin of ``route_requests.GOAL_TOO_CLOSE``). A goal at the
      start, or less than that ahead of it on its lane (start and goal on the same mat), is
      reached by the lap that comes back to it; with no lap it is an ``UnreachableError`` that
      says so, never an empty route.

Instructions (``Route.instructions``, ordered by ``s_start``; Follow Lane is implicit)
    1. Junction: each traversal of a junction (the route's consecutive pieces on connecting
       roads of one junction) gives one instruction, s_start at the junction entry and s_end
       at its exit. Heading change = travel heading at the connecting lanes' exit minus at
       their entry (unwrapped): > +45 deg -> TURN_LEFT, < -45 deg -> TURN_RIGHT, else CROSS.
    2. Bend: outside junctions, a maximal stretch of the route where the centreline curvature
       keeps one sign with ``|curvature| >= 1 / turn_max_radius`` (default 1.0 m: a 0.5 m
       radius bend is a turn, a 1.5 m radius curve is Follow Lane) and whose total heading
       change is at least 45 deg gives TURN_LEFT (positive) or TURN_RIGHT (negative), s_start
       and s_end its extent. The stretch is measured on the concatenated route, so a bend
       split over consecutive roads is one turn; stretches of one sign separated by less than
       ``MERGE_GAP`` (5 cm) are merged.
    3. STOP at the goal: s_start = s_end = route length.

The lane centreline is the path: ``Route.x/y/heading/s`` is the concatenation of the lane
pieces, ``s`` measured along the lanes from 0 at the start foot point.

Command line: ``python -m selector.route_planner MAP.xodr --start x,y,yaw_deg --goal x,y``
(``--help`` for the rest). Exit code 2 with a one-line message on a bad map or no route.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import sys
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from .config_checks import ConfigError, OneLineErrorParser, finite_number
from .lane_graph import DEFAULT_DRIVABLE_TYPES, LaneGraph, LaneKey, LaneNode, build_lane_graph
from .opendrive import OpenDriveError, OpenDriveMap, read_opendrive
from .route import (DrivingInstruction, InstructionKind, OffRoadError, Route, RoutePiece, RoutingError,
                    UnreachableError, project_onto_polyline, wrap_angle)
from .route_requests import STOP_MARGIN

COORDINATE_RANGE = "[-100000, 100000] m"  # any map's coordinates; beyond, squared distances overflow

__all__ = ["LanePosition", "RoutePlanner", "derive_instructions", "main"]

#: A manoeuvre turns when its heading change exceeds this (rad).
TURN_ANGLE = math.radians(45.0)
TURN_MAX_RADIUS_RANGE = "(0, 100] m"  # the same as a run's (bench/config.py)
MIN_ROUTE_LENGTH = STOP_MARGIN  # m: the shortest route a car at rest can stop at the end of
#: Same-sign bend stretches closer than this along the route are one bend (m).
MERGE_GAP = 0.05
#: Lanes whose distance to a pose is within this of the nearest are equally plausible (m):
#: lanes that share a joint (a junction entry, a lane-section boundary, a sloppy map's
#: millimetre gaps) and the first centimetres of a fork, where every branch is still open.
OVERLAP_TOLERANCE = 0.01
# Numerical slack on the 45 degree and curvature thresholds, so that a map drawn exactly at a
# threshold (a 90 degree arc of exactly the turn radius) is not decided by rounding.
_ANGLE_SLACK = math.radians(0.05)
_CURVATURE_SLACK = 1e-3


@dataclass(frozen=True)
class LanePosition:
    """A point projected onto a lane: ``s`` along the lane in travel direction."""

    key: LaneKey
    s: float
    x: float
    y: float
    heading: float     # lane travel heading at the foot point
    lateral: float     # signed offset of the query point, left positive
    distance: float    # distance to the foot point
    width: float       # lane width at the foot point
    overshoot: float   # how far the point lies beyond the lane's entry or exit (0 alongside)


class _LanePointIndex:
    """Uniform grid over every lane sample, for 'which lanes pass near (x, y)' queries."""

    def __init__(self, lanes: Sequence[LaneNode], cell: float) -> None:
        self.lanes = lanes
        self.cell = cell
        self.x = np.concatenate([lane.x for lane in lanes])
        self.y = np.concatenate([lane.y for lane in lanes])
        self.lane_index = np.concatenate([np.full(len(lane.x), i, dtype=np.int32)
                                          for i, lane in enumerate(lanes)])
        self.offset = np.concatenate([[0], np.cumsum([len(lane.x) for lane in lanes])])
        self.origin = (float(self.x.min()), float(self.y.min()))
        ix, iy = self._cells(self.x, self.y)
        self._stride = int(iy.max()) + 3
        keys = ix * self._stride + iy
        self.order = np.argsort(keys, kind="stable")
        self.keys = keys[self.order]

    def _cells(self, x, y):
        return (np.floor((np.asarray(x) - self.origin[0]) / self.cell).astype(np.int64) + 1,
                np.floor((np.asarray(y) - self.origin[1]) / self.cell).astype(np.int64) + 1)

    def near(self, px: float, py: float) -> np.ndarray:
        """Indices of all samples within one cell of (px, py) (a superset of radius ``cell``)."""
        cx, cy = self._cells(px, py)
        chunks = []
        for dx in (-1, 0, 1):
            if cx + dx < 0:
                continue
            for dy in (-1, 0, 1):
                if not 0 <= cy + dy < self._stride:
                    continue
                key = (cx + dx) * self._stride + cy + dy
                lo, hi = np.searchsorted(self.keys, [key, key + 1])
                if hi > lo:
                    chunks.append(self.order[lo:hi])
        return np.concatenate(chunks) if chunks else np.empty(0, dtype=np.int64)

    def project(self, px: float, py: float, candidates: np.ndarray) -> list[LanePosition]:
        """The foot of (px, py) on every lane that has a sample among ``candidates``."""
        if len(candidates) == 0:
            return []
        d2 = (self.x[candidates] - px) ** 2 + (self.y[candidates] - py) ** 2
        lane_of = self.lane_index[candidates]
        order = np.lexsort((d2, lane_of))  # by lane, then by distance
        first = np.concatenate(([True], lane_of[order][1:] != lane_of[order][:-1]))
        positions = []
        for g in candidates[order[first]]:
            lane = self.lanes[self.lane_index[g]]
            i = int(g - self.offset[self.lane_index[g]])
            foot = project_onto_polyline(px, py, lane.x, lane.y, lane.s, lane.heading,
                                         lo=i - 1, hi=i + 2)
            k = min(foot.index + 1, len(lane.width) - 1)
            width = float(lane.width[foot.index] + foot.fraction * (lane.width[k] - lane.width[foot.index]))
            # Alongside the lane the foot is perpendicular; past an end it is clamped there and
            # the offset has a component along the lane: that is how far beyond the end.
            along = abs(math.cos(foot.heading) * (px - foot.x) + math.sin(foot.heading) * (py - foot.y))
            positions.append(LanePosition(lane.key, foot.s, foot.x, foot.y, foot.heading,
                                          foot.lateral, foot.distance, width,
                                          along if along > 1e-6 else 0.0))
        return sorted(positions, key=lambda p: p.distance)


class RoutePlanner:
    """Plans lane routes on one OpenDRIVE map; all sampling is done once, here."""

    def __init__(self, road_map: OpenDriveMap, *,
                 drivable_types: Iterable[str] = DEFAULT_DRIVABLE_TYPES,
                 sample_step: float = 0.01, turn_max_radius: float = 1.0,
                 lateral_margin: float = 0.15) -> None:
        self.map = road_map
        self.turn_max_radius = finite_number("turn_max_radius", turn_max_radius, TURN_MAX_RADIUS_RANGE)
        self.lateral_margin = finite_number("lateral_margin", lateral_margin, "[0, 10] m")
        finite_number("sample_step", sample_step, "(0, 0.5] m")
        self.lane_graph: LaneGraph = build_lane_graph(road_map, drivable_types=drivable_types,
                                                      sample_step=sample_step)
        self._lanes = list(self.lane_graph.lanes.values())
        if not self._lanes:
            raise OpenDriveError(f"{road_map.source}: the map has no drivable lane (types: "
                                 f"{', '.join(sorted(drivable_types))})")
        max_width = max(float(lane.width.max()) for lane in self._lanes)
        # A cell as large as the largest lateral tolerance: the 3x3 block around a point then
        # holds every lane sample that could accept it.
        self._index = _LanePointIndex(self._lanes, max(0.5 * max_width + lateral_margin, 0.05))
        self._succ = {key: list(self.lane_graph.graph.successors(key))
                      for key in self.lane_graph.lanes}

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], **kwargs) -> RoutePlanner:
        return cls(read_opendrive(path), **kwargs)

    # -- locating poses ----------------------------------------------------------------------

    def locate(self, x: float, y: float) -> list[LanePosition]:
        """Foot points of (x, y) on every lane passing within the largest lateral tolerance,
        nearest first."""
        return self._index.project(x, y, self._index.near(x, y))

    def _nearest_anywhere(self, x: float, y: float) -> LanePosition:
        idx = self._index
        g = int(np.argmin((idx.x - x) ** 2 + (idx.y - y) ** 2))
        return idx.project(x, y, np.array([g]))[0]

    def _accepts(self, p: LanePosition) -> bool:
        return p.distance <= 0.5 * p.width + self.lateral_margin

    def _start_candidates(self, x: float, y: float, yaw: float) -> list[LanePosition]:
        ok = [p for p in self.locate(x, y)
              if self._accepts(p) and math.cos(yaw - p.heading) > 0.0]
        if not ok:
            near = self._nearest_anywhere(x, y)
            direction = ("" if math.cos(yaw - near.heading) > 0.0 or not self._accepts(near)
                         else " (it runs the other way)")
            raise OffRoadError(
                "start", f"start ({x:g}, {y:g}, {math.degrees(yaw):g} deg) is off every road: nearest "
                f"lane is road {near.key.road_id} lane {near.key.lane_id} at "
                f"{near.distance:.3f} m{direction}")
        return _plausible(ok)

    def _goal_candidates(self, x: float, y: float) -> list[LanePosition]:
        ok = [p for p in self.locate(x, y) if self._accepts(p)]
        if not ok:
            near = self._nearest_anywhere(x, y)
            raise OffRoadError(
                "goal", f"goal ({x:g}, {y:g}) is off every road: nearest lane is road "
                f"{near.key.road_id} lane {near.key.lane_id} at {near.distance:.3f} m")
        return _plausible(ok)

    # -- planning ----------------------------------------------------------------------------

    def plan(self, start: tuple[float, float, float], goal: tuple[float, float], *,
             turn_max_radius: float | None = None,
             prefer_lane: tuple[str, int, int] | None = None,
             through: Sequence[tuple[str, int, int]] = (),
             min_length: float = MIN_ROUTE_LENGTH) -> Route:
        """Shortest route from ``start`` = (x, y, yaw_rad) to ``goal`` = (x, y), at least
        ``min_length`` long (a goal closer than that ahead is reached by a lap, if there is one).

        ``prefer_lane`` = (road id, lane section index, lane id): the lane the car is known to be
        on (a replan mid-route); where it is among the start's plausible lanes, the route starts
        on it (inside a junction every connecting lane overlaps the car's at first).
        ``through``: the lanes the route must take next, in order, after the start's lane (a replan
        from a manoeuvre's start while the car is already inside its junction keeps the manoeuvre
        the car is driving, not the shortest one from the junction's entry).

        Raises :class:`OffRoadError` (a :class:`RoutingError`) when a pose is off every road,
        :class:`UnreachableError` when the goal's lane cannot be reached.
        """
        sx, sy = (finite_number(f"start {n}", v, COORDINATE_RANGE) for n, v in zip("xy", start[:2]))
        syaw = finite_number("start yaw", start[2])
        gx, gy = (finite_number(f"goal {n}", v, COORDINATE_RANGE) for n, v in zip("xy", goal))
        if turn_max_radius is not None:
            finite_number("turn_max_radius", turn_max_radius, TURN_MAX_RADIUS_RANGE)
        finite_number("min_length", min_length, "[0, 1000] m")
        starts = self._start_candidates(sx, sy, syaw)
        if prefer_lane is not None:
            preferred = [p for p in starts if (p.key.road_id, p.key.section_index, p.key.lane_id) == tuple(prefer_lane)]
            starts = preferred or starts
        fixed = [LaneKey(str(r), int(i), int(lane)) for r, i, lane in through]
        if fixed:
            starts = [p for p in starts if self._chained([p.key, *fixed])]
            if not starts:
                raise UnreachableError(f"lanes {', '.join(map(str, fixed))} do not follow the start's lane")
        goals = self._goal_candidates(gx, gy)
        best: tuple[float, list[LaneKey], LanePosition, LanePosition] | None = None
        for origin in starts:
            for cost, path, target in self._routes_from(origin, goals, min_length, fixed):
                if cost >= min_length - 1e-9 and (best is None or cost < best[0] - 1e-9):
                    best = (cost, path, origin, target)
        if best is None:
            same_lane = [(g.s - o.s, o) for o in starts for g in goals if g.key == o.key]
            if same_lane:
                gap, o = min(same_lane, key=lambda c: abs(c[0]))
                where = (f"the goal {gap:.2f} m ahead of the start on the same lane: a route needs at least "
                         f"{min_length:.2f} m to stop on, and" if gap >= -1e-9 else
                         f"the goal {-gap:.2f} m behind the start on the same lane:")
                raise UnreachableError(
                    f"no route from road {o.key.road_id} lane {o.key.lane_id} (section {o.key.section_index}) "
                    f"to {where} no lap of the lane graph leads back to it")
            raise UnreachableError(
                f"no route from road {starts[0].key.road_id} lane {starts[0].key.lane_id} "
                f"(section {starts[0].key.section_index}) to road {goals[0].key.road_id} lane "
                f"{goals[0].key.lane_id} (section {goals[0].key.section_index}): the goal lane "
                f"is not reachable in the lane graph")
        _, path, origin, target = best
        radius = self.turn_max_radius if turn_max_radius is None else turn_max_radius
        return self._assemble(path, origin, target, (sx, sy, syaw), (gx, gy), radius)

    def _chained(self, keys: Sequence[LaneKey]) -> bool:
        """Whether each lane of `keys` leads into the next."""
        return all(b in self._succ.get(a, ()) for a, b in zip(keys, keys[1:]))

    def _routes_from(self, origin: LanePosition, goals: Sequence[LanePosition], min_length: float,
                     through: Sequence[LaneKey] = ()):
        """(cost, lane path, goal) for every reachable goal candidate, the route taking the lanes
        `through` first; a goal ahead on the start's lane by less than `min_length` is reached by
        the lap back to it, if any."""
        lanes = self.lane_graph.lanes
        head = [origin.key, *through]
        along = lanes[origin.key].length - origin.s  # cost to the start of head[k] (k >= 1)
        for k, key in enumerate(through, start=1):
            for target in goals:
                if target.key == key:
                    yield along + target.s, head[:k + 1], target
            along += lanes[key].length
        sources = {key: along for key in self._succ[head[-1]]}
        dist, pred = _dijkstra(self._succ, lanes, sources, {g.key for g in goals})
        for target in goals:
            if not through and target.key == origin.key and target.s - origin.s >= max(min_length, 0.0) - 1e-9:
                yield target.s - origin.s, [origin.key], target
            elif target.key in dist:
                chain = [target.key]
                while pred[chain[-1]] is not None:
                    chain.append(pred[chain[-1]])  # type: ignore[arg-type]
                yield dist[target.key] + target.s, head + chain[::-1], target

    def _assemble(self, path: list[LaneKey], origin: LanePosition, target: LanePosition,
                  start_pose: tuple[float, float, float], goal_xy: tuple[float, float],
                  turn_max_radius: float) -> Route:
        lanes = self.lane_graph.lanes
        pieces: list[RoutePiece] = []
        nodes: list[LaneNode] = []
        arrays: list[tuple[np.ndarray, ...]] = []
        route_s = 0.0
        for i, key in enumerate(path):
            node = lanes[key]
            s0 = origin.s if i == 0 else 0.0
            s1 = target.s if i == len(path) - 1 else node.length
            if s1 - s0 <= 1e-9 and (arrays or i < len(path) - 1):
                continue  # e.g. a start exactly at a lane's end: nothing of it is driven
            x, y, heading, width, s_ref, s_local = _slice(node, s0, s1)
            s_route = route_s + (s_local - s0)
            first = len(arrays) > 0  # later pieces repeat the previous end point: drop it
            arrays.append((x[first:], y[first:], heading[first:], s_route[first:],
                           width[first:], np.full(len(x) - first, len(pieces))))
            pieces.append(RoutePiece(key.road_id, key.section_index, key.lane_id,
                                     node.junction_id, float(s0), float(s1), float(s_ref[0]),
                                     float(s_ref[-1]), route_s, route_s + float(s1 - s0),
                                     (float(x[0]), float(y[0])), (float(x[-1]), float(y[-1]))))
            nodes.append(node)
            route_s += float(s1 - s0)
        x, y, heading, s, width, piece_index = (np.concatenate(c) for c in zip(*arrays))
        keep = np.concatenate(([True], np.diff(s) > 1e-9))
        x, y, heading, s, width, piece_index = (a[keep] for a in (x, y, heading, s, width,
                                                                  piece_index))
        instructions = derive_instructions(s, heading, piece_index, pieces, nodes,
                                           turn_max_radius)
        return Route(tuple(pieces), x, y, heading, s, width, piece_index.astype(np.int32),
                     tuple(instructions), start_pose, goal_xy, turn_max_radius)


def _plausible(accepted: list[LanePosition]) -> list[LanePosition]:
    """The lanes a pose may equally be on: those it lies alongside (not beyond an end; a point
    exactly on a joint is alongside both lanes) within OVERLAP_TOLERANCE of the nearest."""
    alongside = [p for p in accepted if p.overshoot <= 1e-3] or accepted
    nearest = min(p.distance for p in alongside)
    return [p for p in alongside if p.distance <= nearest + OVERLAP_TOLERANCE]


def _dijkstra(succ: dict[LaneKey, list[LaneKey]], lanes, sources: dict[LaneKey, float],
              targets: set[LaneKey]) -> tuple[dict[LaneKey, float], dict[LaneKey, LaneKey | None]]:
    """Shortest distances from several sources (with initial costs) over lane lengths.

    Driving through a lane costs its length; a source's initial cost is what is left of the
    start lane. Stops once every target is settled.
    """
    dist: dict[LaneKey, float] = {}
    pred: dict[LaneKey, LaneKey | None] = {}
    # Entries carry a push counter so that ties never compare the (key, parent) payloads.
    heap = [(cost, n, key, None) for n, (key, cost) in enumerate(sources.items())]
    heapq.heapify(heap)
    pushed = len(heap)
    left = set(targets)
    while heap and left:
        d, _, key, parent = heapq.heappop(heap)
        if key in dist:
            continue
        dist[key], pred[key] = d, parent
        left.discard(key)
        through = d + lanes[key].length
        for nxt in succ[key]:
            if nxt not in dist:
                heapq.heappush(heap, (through, pushed, nxt, key))
                pushed += 1
    return dist, pred


def _slice(node: LaneNode, s0: float, s1: float) -> tuple[np.ndarray, ...]:
    """Lane samples between s0 and s1 (travel direction), with exact interpolated ends."""
    if s0 <= 0.0 and s1 >= node.length:  # the whole lane: no interpolation needed
        return node.x, node.y, node.heading, node.width, node.s_ref, node.s
    inner = np.nonzero((node.s > s0) & (node.s < s1))[0]
    s = np.concatenate(([s0], node.s[inner], [s1]))

    def at(values: np.ndarray) -> np.ndarray:
        return np.interp(s, node.s, values)

    # Heading is interpolated unwrapped so a sample pair straddling +-pi stays correct.
    heading = wrap_angle(np.interp(s, node.s, np.unwrap(node.heading)))
    return at(node.x), at(node.y), heading, at(node.width), at(node.s_ref), s


def derive_instructions(s: np.ndarray, heading: np.ndarray, piece_index: np.ndarray,
                        pieces: Sequence[RoutePiece], nodes: Sequence[LaneNode],
                        turn_max_radius: float = 1.0) -> list[DrivingInstruction]:
    """The instructions of a route (rules in the module docstring).

    ``s``/``heading``/``piece_index`` are the route centreline samples, ``pieces`` the route's
    lane pieces and ``nodes`` their lanes (for the full heading change of a connecting lane).
    """
    instructions: list[DrivingInstruction] = []
    # 1. Junction traversals: runs of consecutive pieces in the same junction.
    i = 0
    while i < len(pieces):
        junction = pieces[i].junction_id
        j = i
        while j + 1 < len(pieces) and junction is not None and pieces[j + 1].junction_id == junction:
            j += 1
        if junction is not None:
            change = sum(nodes[k].heading_change for k in range(i, j + 1))
            instructions.append(DrivingInstruction(_turn_kind(change, InstructionKind.CROSS),
                                                   pieces[i].route_s_start, pieces[j].route_s_end,
                                                   change, junction, pieces[i].road_id))
        i = j + 1
    # 2. Bends outside junctions, from the curvature of each centreline segment.
    if len(s) >= 2 and turn_max_radius > 0:
        dtheta = wrap_angle(np.diff(heading))
        curvature = dtheta / np.diff(s)
        # A segment belongs to the piece of its end sample: each piece after the first starts
        # with the segment that leaves the previous piece's last sample.
        segment_piece = piece_index[1:]
        in_junction = np.array([p.junction_id is not None for p in pieces], dtype=bool)
        seg_in_junction = in_junction[segment_piece]
        threshold = (1.0 - _CURVATURE_SLACK) / turn_max_radius
        sign = np.where(curvature >= threshold, 1, np.where(curvature <= -threshold, -1, 0))
        sign[seg_in_junction] = 0
        for lo, hi, direction in _merged_runs(sign, s, seg_in_junction):
            change = float(np.sum(dtheta[lo:hi]))
            kind = _turn_kind(change, None)
            if kind is not None and np.sign(change) == direction:
                piece = pieces[int(segment_piece[lo])]
                instructions.append(DrivingInstruction(kind, float(s[lo]), float(s[hi]), change,
                                                       None, piece.road_id))
    # 3. Stop at the goal.
    end = float(s[-1])
    instructions.append(DrivingInstruction(InstructionKind.STOP, end, end, 0.0, None,
                                           pieces[-1].road_id))
    instructions.sort(key=lambda ins: (ins.s_start, ins.kind == InstructionKind.STOP))
    return instructions


def _turn_kind(change: float, otherwise: InstructionKind | None) -> InstructionKind | None:
    if change >= TURN_ANGLE - _ANGLE_SLACK:
        return InstructionKind.TURN_LEFT
    if change <= -(TURN_ANGLE - _ANGLE_SLACK):
        return InstructionKind.TURN_RIGHT
    return otherwise


def _merged_runs(sign: np.ndarray, s: np.ndarray,
                 blocked: np.ndarray) -> list[tuple[int, int, int]]:
    """Maximal runs of equal non-zero ``sign`` over segments, as (first segment, one past the
    last, sign); runs of one sign separated by fewer than MERGE_GAP metres of unsigned,
    unblocked segments are joined."""
    runs: list[list[int]] = []
    change = np.flatnonzero(np.diff(sign)) + 1
    bounds = np.concatenate(([0], change, [len(sign)]))
    for i, j in zip(bounds[:-1], bounds[1:]):
        direction = int(sign[i])
        if direction == 0:
            continue
        if runs and runs[-1][2] == direction and s[i] - s[runs[-1][1]] < MERGE_GAP \
                and not blocked[runs[-1][1]:i].any() and not sign[runs[-1][1]:i].any():
            runs[-1][1] = int(j)
        else:
            runs.append([int(i), int(j), direction])
    return [(lo, hi, d) for lo, hi, d in runs]


# --------------------------------------------------------------------------------------------
# Command line


def _floats(text: str, count: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what} must be {count} comma-separated numbers, got "
                                         f"{text!r}")
    return values


def _format_route(route: Route) -> str:
    lines = [f"route: {route.length:.3f} m, {len(route.pieces)} lane pieces, "
             f"{len(route.instructions)} instructions", "", "pieces:",
             f"  {'#':>3}  {'road':<8} {'sec':>3} {'lane':>4}  {'junction':<8} "
             f"{'lane s (m)':>17}  {'route s (m)':>17}"]
    for n, p in enumerate(route.pieces):
        lines.append(f"  {n:>3}  {p.road_id:<8} {p.section_index:>3} {p.lane_id:>4}  "
                     f"{p.junction_id or '-':<8} {p.s_start:>8.3f}-{p.s_end:<8.3f} "
                     f"{p.route_s_start:>8.3f}-{p.route_s_end:<8.3f}")
    lines += ["", "instructions:",
              f"  {'kind':<10} {'s (m)':>17}  {'distance (m)':>12}  {'heading':>9}  where"]
    for ins in route.instructions:
        where = (f"junction {ins.junction_id} (road {ins.road_id})" if ins.junction_id
                 else f"road {ins.road_id}")
        lines.append(f"  {ins.kind.name:<10} {ins.s_start:>8.3f}-{ins.s_end:<8.3f}  "
                     f"{ins.s_start:>12.3f}  {math.degrees(ins.heading_change):>+8.1f}°  {where}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineErrorParser(
        prog="python -m selector.route_planner",
        description="Plan the shortest lane route on an OpenDRIVE map and print its driving "
                    "instructions (TURN_LEFT, TURN_RIGHT, CROSS, STOP; Follow Lane is implicit).",
        epilog="Units and conventions: metres and degrees; x/y in the map's inertial frame; yaw "
               "counter-clockwise from +x. Positive heading change = left turn. Route s and "
               "'distance' are metres along the lane centreline from the start. Negative "
               "numbers need '=': --start=-1.5,2,90. Exit code 2 on a bad map or no route.")
    parser.add_argument("map", help="OpenDRIVE file (.xodr), revision 1.4 to 1.8")
    parser.add_argument("--start", required=True, metavar="X,Y,YAW_DEG",
                        type=lambda t: _floats(t, 3, "--start"),
                        help="start pose: position (m) and heading (deg)")
    parser.add_argument("--goal", required=True, metavar="X,Y",
                        type=lambda t: _floats(t, 2, "--goal"), help="goal position (m)")
    parser.add_argument("--turn-max-radius", type=float, default=1.0, metavar="R",
                        help="bends of ordinary roads tighter than this radius (m) and turning "
                             "at least 45 deg are turn instructions (default 1.0)")
    parser.add_argument("--lateral-margin", type=float, default=0.15, metavar="M",
                        help="a pose is on a lane within half its width plus this (m; "
                             "default 0.15)")
    parser.add_argument("--json", action="store_true", help="print the route as JSON")
    args = parser.parse_args(argv)
    try:
        planner = RoutePlanner.from_file(args.map, turn_max_radius=args.turn_max_radius,
                                         lateral_margin=args.lateral_margin)
        x, y, yaw_deg = args.start
        route = planner.plan((x, y, math.radians(yaw_deg)), args.goal)
    except (OpenDriveError, RoutingError, ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(route.to_dict(), indent=2, allow_nan=False) if args.json else _format_route(route))
    return 0


if __name__ == "__main__":
    sys.exit(main())
