"""The route planner on exported tile maps, checked against the tile catalogue as an oracle.

The planner reads only the .xodr; the oracle is the tile network (track_tiles.network), which
knows every lane exactly and which manoeuvre each junction lane is. They share no code but the
file between them, so agreement here means the export and the reader are both right.
"""

from __future__ import annotations

import heapq
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from selector.lane_graph import LaneKey
from selector.route import InstructionKind, RoutingError
from selector.route_planner import RoutePlanner
from track_tiles.catalogue import Manoeuvre
from track_tiles.generator import random_layout
from track_tiles.layout import Layout, load_layout, route_pose_world, shipped_layouts
from track_tiles.network import DirectedLane, RoadNetwork, build_network
from track_tiles.opendrive_export import write_opendrive
from track_tiles.spec import DEFAULT_SPEC

LANE_OFFSET = DEFAULT_SPEC.lane_centre_offset
FIXTURES = Path(__file__).parent / "fixtures"
_planners: dict[str, tuple[Layout, RoadNetwork, RoutePlanner]] = {}


def world(layout: Layout, tmp_dir) -> tuple[Layout, RoadNetwork, RoutePlanner]:
    key = layout.content_hash
    if key not in _planners:
        path = write_opendrive(layout, tmp_dir / f"{layout.name}-{key}.xodr", date="2026-01-01")
        _planners[key] = (layout, build_network(layout), RoutePlanner.from_file(path))
    return _planners[key]


@pytest.fixture(scope="module")
def tmp_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("maps")


def _lane_key(lane: DirectedLane) -> LaneKey:
    return LaneKey(str(lane.road_id), 0, lane.lane_id)


@pytest.mark.parametrize("source", shipped_layouts() + ["random-4", "random-9"])
def test_map_lanes_match_the_tiles_to_a_millimetre(source, tmp_dir):
    layout = random_layout(int(source.split("-")[1])) if source.startswith("random") else load_layout(source)
    _, net, planner = world(layout, tmp_dir)
    lanes = planner.lane_graph.lanes
    tile_lanes = net.directed_lanes()
    assert len(lanes) == len(tile_lanes)
    worst = 0.0
    for tile_lane in tile_lanes:
        node = lanes[_lane_key(tile_lane)]
        assert node.length == pytest.approx(tile_lane.path.length, abs=1e-3)
        x, y, h = tile_lane.path.pose_at(np.clip(node.s, 0, tile_lane.path.length))
        worst = max(worst, float(np.max(np.hypot(node.x - x, node.y - y))))
        assert np.max(np.abs(np.angle(np.exp(1j * (node.heading - h))))) < 1e-3
    assert worst < 1e-3, f"largest distance between map and tile lane centres: {worst * 1e3:.3f} mm"


def test_paper_default_route_instructions(tmp_dir):
    layout, _, planner = world(load_layout("paper"), tmp_dir)
    spec = layout.routes["default"]
    route = planner.plan(route_pose_world(layout, spec.start, LANE_OFFSET),
                         route_pose_world(layout, spec.goal, LANE_OFFSET)[:2])
    kinds = [i.kind for i in route.instructions]
    assert kinds == [InstructionKind.TURN_LEFT, InstructionKind.TURN_LEFT, InstructionKind.CROSS,
                     InstructionKind.TURN_RIGHT, InstructionKind.STOP]
    first, t_junction, crossing, right, stop = route.instructions
    # Start at the centre of mat (1, 3) heading west: 0.5 m to its edge, one straight, then the curve.
    assert first.s_start == pytest.approx(1.5, abs=1e-3) and first.junction_id is None
    assert first.heading_change == pytest.approx(math.pi / 2, abs=1e-3)
    assert t_junction.junction_id is not None and crossing.junction_id is not None
    assert right.heading_change == pytest.approx(-math.pi / 2, abs=1e-3)
    assert stop.s_start == pytest.approx(route.length)
    # The 2x2 large curve after the right turn is Follow Lane (radius 1.5 m > turn_max_radius 1 m).
    assert route.length - right.s_end > 3.0


# ------------------------------------------------------------------ oracle on the tile network


def _straight_lanes(net: RoadNetwork) -> list[int]:
    lanes = net.directed_lanes()
    return [i for i, lane in enumerate(lanes) if lane.junction_id is None and lane.path.heading_change == 0.0
            and net.road(lane.road_id).tile.kind.footprint == (1, 1)]


def _successors(net: RoadNetwork, i: int) -> list[int]:
    lanes = net.directed_lanes()
    r, c, side = lanes[i].to_edge
    dr, dc = side.cell_step
    return [j for j, lane in enumerate(lanes) if lane.from_edge == (r + dr, c + dc, side.opposite)]


def _oracle(net: RoadNetwork, start: int, goal: int) -> tuple[float, list[int]] | None:
    """Shortest lane sequence from the middle of lane `start` to the middle of lane `goal`."""
    lanes = net.directed_lanes()
    successors = {i: _successors(net, i) for i in range(len(lanes))}

    half = {i: lanes[i].path.length / 2 for i in (start, goal)}
    queue = [(lanes[start].path.length - half[start], start, [start])]
    done: set[int] = set()
    while queue:
        cost, i, path = heapq.heappop(queue)
        if i in done:
            continue
        done.add(i)
        for j in successors[i]:
            if j == goal:
                return cost + half[goal], path + [j]
            heapq.heappush(queue, (cost + lanes[j].path.length, j, path + [j]))
    return None


def _expected_kinds(net: RoadNetwork, lane_path: list[int]) -> list[InstructionKind]:
    lanes = net.directed_lanes()
    kinds: list[InstructionKind] = []
    previous_bend = None
    for i in lane_path:
        lane = lanes[i]
        bend = None
        if lane.junction_id is not None:
            kinds.append({Manoeuvre.LEFT: InstructionKind.TURN_LEFT, Manoeuvre.RIGHT: InstructionKind.TURN_RIGHT,
                          Manoeuvre.STRAIGHT: InstructionKind.CROSS}[lane.manoeuvre])
        elif net.road(lane.road_id).tile.kind.name == "curve":
            bend = InstructionKind.TURN_LEFT if lane.path.heading_change > 0 else InstructionKind.TURN_RIGHT
            if bend != previous_bend:  # consecutive bends the same way are one turn
                kinds.append(bend)
        previous_bend = bend
    return kinds + [InstructionKind.STOP]


def _check_route_against_oracle(layout: Layout, tmp_dir, start_i: int, goal_i: int) -> bool:
    _, net, planner = world(layout, tmp_dir)
    lanes = net.directed_lanes()
    s_lane, g_lane = lanes[start_i], lanes[goal_i]
    sx, sy, sh = s_lane.path.pose_at(s_lane.path.length / 2)
    gx, gy, _ = g_lane.path.pose_at(g_lane.path.length / 2)
    expected = _oracle(net, start_i, goal_i)
    if expected is None:
        with pytest.raises(RoutingError):
            planner.plan((sx[0], sy[0], sh[0]), (gx[0], gy[0]))
        return False
    route = planner.plan((sx[0], sy[0], sh[0]), (gx[0], gy[0]))
    length, _ = expected
    # Shortest: as long as the oracle's route (there may be several of equal length).
    assert route.length == pytest.approx(length, abs=2e-3)
    pieces = route.pieces
    index = {(lane.road_id, lane.lane_id): i for i, lane in enumerate(lanes)}
    lane_path = [index[(int(p.road_id), p.lane_id)] for p in pieces]
    assert lane_path[0] == start_i and lane_path[-1] == goal_i
    for a, b in zip(lane_path, lane_path[1:]):
        assert b in _successors(net, a), "the route jumps between lanes that do not connect"
    for a, b in zip(pieces, pieces[1:]):
        assert math.dist(a.end_xy, b.start_xy) < 1e-3
    assert [i.kind for i in route.instructions] == _expected_kinds(net, lane_path)
    # Every junction instruction starts exactly where the route enters the junction.
    entries = {round(p.route_s_start, 6) for p in pieces if p.junction_id is not None}
    for ins in route.instructions:
        if ins.junction_id is not None:
            assert round(ins.s_start, 6) in entries
    return True


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), data=st.data())
def test_random_routes_on_random_layouts_match_the_oracle(seed, data, tmp_dir):
    layout = random_layout(seed)
    _, net, _ = world(layout, tmp_dir)
    straights = _straight_lanes(net)
    start_i = data.draw(st.sampled_from(straights))
    goal_i = data.draw(st.sampled_from([i for i in straights if i != start_i]))
    _check_route_against_oracle(layout, tmp_dir, start_i, goal_i)


def test_unreachable_goal_on_a_loop(tmp_dir):
    # No junction on the loop: driving east on the south side never reaches the west-bound lane.
    layout, _, planner = world(load_layout("loop"), tmp_dir)
    with pytest.raises(RoutingError, match="no route"):
        planner.plan((1.5, 0.4, 0.0), (2.5, 0.6))


def test_start_and_goal_off_every_road(tmp_dir):
    layout, _, planner = world(load_layout("paper"), tmp_dir)
    with pytest.raises(RoutingError, match="start .* off every road"):
        planner.plan((3.0, 3.0, 0.0), (6.5, 0.6))  # in the middle of a grass block
    with pytest.raises(RoutingError, match="goal .* off every road"):
        planner.plan((2.5, 7.6, math.pi), (3.0, 3.0))


# -- start and goal on the same mat (issue 12, item 11: was a silent 0.00 m route of one STOP) -----


def _ring_length(planner: RoutePlanner, key: LaneKey) -> float:
    """Length of the lane ring through `key`, walked along the lane graph (the loop has no fork)."""
    graph, lanes = planner.lane_graph.graph, planner.lane_graph.lanes
    total, k = 0.0, key
    while True:
        total += lanes[k].length
        (k,) = list(graph.successors(k))
        if k == key:
            return total


@pytest.mark.parametrize("ahead", [0.0, 0.05, -0.05, -0.4])
def test_a_goal_at_just_ahead_of_or_behind_the_start_is_the_lap(tmp_dir, ahead):
    layout, _, planner = world(load_layout("loop"), tmp_dir)
    start = route_pose_world(layout, layout.routes["default"].start, LANE_OFFSET)
    goal = (start[0] + ahead * math.cos(start[2]), start[1] + ahead * math.sin(start[2]))
    route = planner.plan(start, goal)
    first = route.pieces[0]
    lap = _ring_length(planner, LaneKey(first.road_id, first.section_index, first.lane_id))
    assert route.length == pytest.approx(lap + ahead, abs=1e-3)
    assert [i.kind for i in route.instructions] == [InstructionKind.TURN_LEFT] * 4 + [InstructionKind.STOP]


def test_a_goal_far_enough_ahead_on_the_same_lane_is_that_stretch(tmp_dir):
    layout, _, planner = world(load_layout("loop"), tmp_dir)
    x, y, yaw = route_pose_world(layout, layout.routes["default"].start, LANE_OFFSET)
    route = planner.plan((x, y, yaw), (x + 0.5, y))
    assert route.length == pytest.approx(0.5, abs=1e-6)
    assert [i.kind for i in route.instructions] == [InstructionKind.STOP]


def test_a_lap_starts_at_its_beginning_not_at_its_end(tmp_dir):
    # A lap ends where it starts: a car a few mm behind the start is not at the route's end.
    from selector.route_tracker import RouteTracker

    layout, _, planner = world(load_layout("loop"), tmp_dir)
    x, y, yaw = route_pose_world(layout, layout.routes["default"].start, LANE_OFFSET)
    route = planner.plan((x, y, yaw), (x, y))
    for dx in (-0.008, -0.003, 0.0, 0.005):
        progress = RouteTracker(route).update(x + dx, y, yaw)
        assert progress.s < 0.01 and progress.progress < 0.01


def test_a_goal_at_the_start_without_a_lap_is_refused_with_the_reason():
    planner = RoutePlanner.from_file(FIXTURES / "lanes.xodr")  # one straight road: no lap
    with pytest.raises(RoutingError, match=r"^no route from road 7 lane -1 \(section 0\) to the goal 0.00 m ahead "
                                           r"of the start on the same lane: a route needs at least 0.10 m to stop "
                                           r"on, and no lap of the lane graph leads back to it$"):
        planner.plan((5.0, -1.0, 0.0), (5.0, -1.0))
    with pytest.raises(RoutingError, match=r"the goal 1.00 m behind the start on the same lane: no lap"):
        planner.plan((5.0, -1.0, 0.0), (4.0, -1.0))
    assert planner.plan((5.0, -1.0, 0.0), (5.5, -1.0)).length == pytest.approx(0.5)


def test_cli_plans_the_lap_or_refuses_in_one_line(tmp_dir):
    layout, _, _ = world(load_layout("loop"), tmp_dir)
    loop_map = next(tmp_dir.glob(f"loop-{layout.content_hash}.xodr"))
    x, y, yaw = route_pose_world(layout, layout.routes["default"].start, LANE_OFFSET)
    cli = [sys.executable, "-m", "selector.route_planner"]
    lap = subprocess.run([*cli, str(loop_map), f"--start={x},{y},{math.degrees(yaw)}", f"--goal={x},{y}"],
                         capture_output=True, text=True, timeout=120)
    assert lap.returncode == 0, lap.stderr
    assert lap.stdout.startswith("route: 11.770 m") and lap.stdout.count("TURN_LEFT") == 4
    refused = subprocess.run([*cli, str(FIXTURES / "lanes.xodr"), "--start=5,-1,0", "--goal=5,-1"],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and refused.stdout == ""
    assert "Traceback" not in refused.stderr and refused.stderr.count("\n") == 1
    assert refused.stderr.startswith("error: no route from road 7 lane -1") and "no lap" in refused.stderr


# -- a route crossing its own crossing again within the tracker's window ---------------------------

KNOT = """\
name: knot
tiles: |
  C:0   S:0  C:270 .
  S:90  .    S:90  .
  C:90  S:0  X     C:270
  .     .    C:90  C:180
"""


@pytest.mark.parametrize("offset", [-0.005, 0.0, 0.005])
def test_tracker_keeps_the_first_pass_where_the_loop_back_crosses_it(offset, tmp_dir):
    # East through the crossing, three right bends back into it from the south, left to the west:
    # the second pass's left-turn arc crosses the first pass 2.9 m later along the route, inside
    # the tracker's window (3 m ahead). The tracker jumped onto the arc (s 0.93 -> 3.82), the
    # selector turned left mid-crossing and the run ended "left its route", every strategy.
    from selector.route_tracker import RouteTracker
    from track_tiles.layout import parse_layout

    _, _, planner = world(parse_layout(KNOT), tmp_dir)
    route = planner.plan((1.5, 1.4, 0.0), (1.5, 1.6))
    assert [i.kind.name for i in route.instructions] == ["CROSS", "TURN_RIGHT", "TURN_LEFT", "STOP"]
    tracker = RouteTracker(route)
    heading = np.unwrap(route.heading)
    for n, s in enumerate(np.arange(0.0, route.length, 0.007)):  # between the 1 cm samples too
        x, y, h = (float(np.interp(s, route.s, v)) for v in (route.x, route.y, heading))
        p = tracker.update(x - offset * math.sin(h), y + offset * math.cos(h), h)
        assert p.s == pytest.approx(s, abs=0.02)
        assert p.reacquired == (n == 0)
