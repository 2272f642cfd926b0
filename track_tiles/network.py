"""A layout's road network in world coordinates: roads, junctions, and how their ends link.

Every non-junction piece (straight, curve, 2x2 curve, start/stop) is one two-lane road whose
reference line is the piece's centre line from its first port to its second. Every junction
mat is one junction with a one-lane connecting road for each allowed manoeuvre (every ordered
pair of distinct arms: right, straight, left; no U-turns), its reference line the road centre
line from the entry arm to the exit arm and its lane on the right, as OpenDRIVE tools expect.

World frame: x east, y north, metres; the grid's south-west corner is the origin.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from .catalogue import Manoeuvre, Port, Side, centreline, manoeuvre
from .layout import Layout, PlacedTile
from .paths import Path
from .spec import DEFAULT_SPEC, TrackSpec

EdgeKey = tuple[int, int, Side]  # (row, col, side) of a mat edge, seen from inside that mat


@dataclass(frozen=True)
class End:
    """One end of a road: where it touches the outside of its piece."""

    road_id: int
    contact: str  # "start" or "end" of the road's reference line


@dataclass
class TileRoad:
    id: int
    tile: PlacedTile
    centreline: Path  # world, from start_edge to end_edge
    start_edge: EdgeKey
    end_edge: EdgeKey
    # What lies beyond each end: ("road", End) or ("junction", junction id).
    predecessor: tuple[str, object] | None = None
    successor: tuple[str, object] | None = None

    @property
    def name(self) -> str:
        return f"{self.tile.kind.name} r{self.tile.row + 1}c{self.tile.col + 1}"


@dataclass
class ConnectingRoad:
    id: int
    junction_id: int
    centreline: Path  # world, from the entry arm to the exit arm
    manoeuvre: Manoeuvre
    incoming: End  # the road end the connecting road starts at
    outgoing: End  # the road end it finishes at
    entry_edge: EdgeKey
    exit_edge: EdgeKey


@dataclass
class Junction:
    id: int
    tile: PlacedTile
    arms: list[EdgeKey]
    connecting_roads: list[ConnectingRoad] = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"{self.tile.kind.name} r{self.tile.row + 1}c{self.tile.col + 1}"


@dataclass
class RoadNetwork:
    layout: Layout
    spec: TrackSpec
    roads: list[TileRoad]
    junctions: list[Junction]

    @property
    def connecting_roads(self) -> list[ConnectingRoad]:
        return [c for j in self.junctions for c in j.connecting_roads]

    def road(self, road_id: int) -> TileRoad:
        return next(r for r in self.roads if r.id == road_id)

    def directed_lanes(self) -> list[DirectedLane]:
        """Every lane in its direction of travel: both lanes of each road, each connecting lane."""
        off = -self.spec.lane_centre_offset
        lanes: list[DirectedLane] = []
        for road in self.roads:
            lanes.append(DirectedLane(road.id, -1, None, road.centreline.offset(off), road.start_edge, road.end_edge))
            lanes.append(DirectedLane(road.id, 1, None, road.centreline.reversed().offset(off),
                                      road.end_edge, road.start_edge))
        for conn in self.connecting_roads:
            lanes.append(DirectedLane(conn.id, -1, conn.junction_id, conn.centreline.offset(off),
                                      conn.entry_edge, conn.exit_edge, conn.manoeuvre))
        return lanes

    def is_route_end_lane(self, lane: "DirectedLane") -> bool:
        """Where a route may start or end: a lane of a straight 1 x 1 mat, outside junctions."""
        return (lane.junction_id is None and lane.path.heading_change == 0.0
                and self.road(lane.road_id).tile.kind.footprint == (1, 1))

    def lanes_reachable(self, lanes: list["DirectedLane"], start: int) -> dict[int, int]:
        """Breadth-first over `lanes` (as `directed_lanes()` gives them) from lane index `start`:
        {lane index: number of lanes driven to reach it}."""
        by_entry: dict[EdgeKey, list[int]] = {}
        for i, lane in enumerate(lanes):
            by_entry.setdefault(lane.from_edge, []).append(i)
        depth = {start: 0}
        queue = deque([start])
        while queue:
            i = queue.popleft()
            r, c, side = lanes[i].to_edge
            dr, dc = side.cell_step
            for j in by_entry.get((r + dr, c + dc, side.opposite), []):
                if j not in depth:
                    depth[j] = depth[i] + 1
                    queue.append(j)
        return depth

    def unreachable_routes(self) -> list[str]:
        """The layout's routes whose goal no lane path reaches from their start (the track has
        separate parts): `track_tiles validate` says so, rather than the planner at run time."""
        lanes = self.directed_lanes()

        def ends(pose) -> list[int]:
            return [i for i, lane in enumerate(lanes) if self.is_route_end_lane(lane)
                    and (self.road(lane.road_id).tile.row, self.road(lane.road_id).tile.col) == pose.cell
                    and (pose.heading is None or lane.to_edge[2] is pose.heading)]

        bad = []
        for name, spec in self.layout.routes.items():
            starts, goals = ends(spec.start), set(ends(spec.goal))
            if starts and goals and not any(goals & set(self.lanes_reachable(lanes, s)) for s in starts):
                bad.append(name)
        return bad


@dataclass(frozen=True)
class DirectedLane:
    road_id: int
    lane_id: int  # OpenDRIVE lane id: -1 runs along the reference line, +1 against it
    junction_id: int | None
    path: Path  # lane centre line in the direction of travel
    from_edge: EdgeKey
    to_edge: EdgeKey
    manoeuvre: Manoeuvre | None = None


def _edge_key(tile: PlacedTile, port: Port) -> EdgeKey:
    r, c = tile.port_grid_cell(port)
    return (r, c, port.side)


def _neighbour_edge(key: EdgeKey) -> EdgeKey:
    r, c, side = key
    dr, dc = side.cell_step
    return (r + dr, c + dc, side.opposite)


def _world_centreline(tile: PlacedTile, a: Port, b: Port, spec: TrackSpec) -> Path:
    ox, oy = tile.origin
    return centreline(a, b, spec.tile_size).transformed(0.0, ox * spec.tile_size, oy * spec.tile_size)


def build_network(layout: Layout, spec: TrackSpec = DEFAULT_SPEC) -> RoadNetwork:
    """Roads, junctions and links of a validated layout (ids are stable for a given layout)."""
    roads: list[TileRoad] = []
    junctions: list[Junction] = []
    road_end_at: dict[EdgeKey, End] = {}  # mat edge -> the road end lying on it
    junction_at: dict[EdgeKey, int] = {}  # mat edge -> junction whose arm lies on it

    for tile in layout.tiles:
        ports = tile.ports()
        if tile.kind.is_junction:
            j = Junction(len(junctions) + 1, tile, [_edge_key(tile, p) for p in ports])
            junctions.append(j)
            for key in j.arms:
                junction_at[key] = j.id
        else:
            a, b = ports
            road = TileRoad(len(roads) + 1, tile, _world_centreline(tile, a, b, spec),
                            _edge_key(tile, a), _edge_key(tile, b))
            roads.append(road)
            road_end_at[road.start_edge] = End(road.id, "start")
            road_end_at[road.end_edge] = End(road.id, "end")

    def beyond(edge: EdgeKey) -> tuple[str, object]:
        other = _neighbour_edge(edge)
        if other in road_end_at:
            return ("road", road_end_at[other])
        return ("junction", junction_at[other])

    for road in roads:
        road.predecessor = beyond(road.start_edge)
        road.successor = beyond(road.end_edge)

    next_id = len(roads) + 1
    for j in junctions:
        ports = j.tile.ports()
        for a in ports:
            for b in ports:
                if a == b:
                    continue
                entry, exit_ = _edge_key(j.tile, a), _edge_key(j.tile, b)
                conn = ConnectingRoad(
                    next_id, j.id, _world_centreline(j.tile, a, b, spec), manoeuvre(a, b),
                    road_end_at[_neighbour_edge(entry)], road_end_at[_neighbour_edge(exit_)], entry, exit_)
                j.connecting_roads.append(conn)
                next_id += 1
    return RoadNetwork(layout, spec, roads, junctions)
