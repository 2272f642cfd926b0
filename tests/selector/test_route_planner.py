"""Lane graph, route planner, driving instructions, tracker and command line."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from selector.config_checks import ConfigError
from selector.lane_graph import LaneKey, build_lane_graph
from selector.opendrive import parse_opendrive, read_opendrive
from selector.route import InstructionKind, RoutingError
from selector.route_planner import OVERLAP_TOLERANCE, RoutePlanner, main
from selector.route_tracker import RouteTracker

FIXTURES = Path(__file__).parent / "fixtures"
LEFT, RIGHT, CROSS, STOP = (InstructionKind.TURN_LEFT, InstructionKind.TURN_RIGHT,
                            InstructionKind.CROSS, InstructionKind.STOP)
NORTH, EAST, WEST, SOUTH = math.pi / 2, 0.0, math.pi, -math.pi / 2


@pytest.fixture(scope="module")
def junction():
    return RoutePlanner.from_file(FIXTURES / "junction.xodr")


@pytest.fixture(scope="module")
def bends():
    return RoutePlanner.from_file(FIXTURES / "bends.xodr")


@pytest.fixture(scope="module")
def figure_eight():
    return RoutePlanner.from_file(FIXTURES / "figure_eight.xodr")


def edges(graph: nx.DiGraph) -> set[tuple[tuple, tuple]]:
    return {((u.road_id, u.lane_id), (v.road_id, v.lane_id)) for u, v in graph.edges}


def assert_route_is_continuous(route):
    for before, after in zip(route.pieces, route.pieces[1:]):
        assert math.dist(before.end_xy, after.start_xy) < 1e-3
        assert after.route_s_start == pytest.approx(before.route_s_end)
    assert np.all(np.diff(route.s) > 0)
    assert route.s[0] == 0.0 and route.length == pytest.approx(sum(p.length for p in route.pieces))
    steps = np.hypot(np.diff(route.x), np.diff(route.y))
    assert len(steps) == 0 or steps.max() < 0.05  # no jumps in the concatenated centreline


def kinds(route):
    return [i.kind for i in route.instructions]


# -- lane graph -------------------------------------------------------------------------------


def test_junction_lane_graph(junction):
    graph = junction.lane_graph.graph
    assert edges(graph) == {
        (("1", -1), ("10", -1)), (("1", -1), ("11", -1)), (("1", -1), ("12", -1)),
        (("10", -1), ("2", -1)), (("11", -1), ("3", -1)), (("12", -1), ("4", -1)),
        (("3", 1), ("13", 1)), (("13", 1), ("1", 1)),  # entered at the connecting road's end
    }
    assert all(abs(key.lane_id) == 1 for key in graph)  # sidewalks are not drivable
    assert junction.lane_graph.warnings == ()
    for u, v, length in graph.edges(data="length"):
        assert length == pytest.approx(junction.lane_graph.lanes[u].length)


def test_lanes_run_in_travel_direction(junction):
    lane = junction.lane_graph.lanes[LaneKey("13", 0, 1)]  # driven against s: east -> south
    assert (lane.x[0], lane.y[0]) == pytest.approx((10.0, 1.5), abs=1e-9)
    assert (lane.x[-1], lane.y[-1]) == pytest.approx((-1.5, -10.0), abs=1e-9)
    assert lane.heading[0] == pytest.approx(math.pi, abs=1e-9)
    assert lane.heading[-1] == pytest.approx(SOUTH, abs=1e-9)
    assert lane.s[0] == 0.0 and lane.length == pytest.approx(11.5 * math.pi / 2, abs=1e-5)
    assert lane.heading_change == pytest.approx(math.pi / 2, abs=1e-9)
    assert lane.s_ref[0] == pytest.approx(5 * math.pi) and lane.s_ref[-1] == 0.0


def test_contact_point_end_to_end_reverses_direction():
    graph = build_lane_graph(read_opendrive(FIXTURES / "end_to_end.xodr")).graph
    assert edges(graph) == {(("A", -1), ("B", 1)), (("B", -1), ("A", 1)),  # from lane links
                            (("C", -1), ("D", 1)), (("D", -1), ("C", 1))}  # id negated


def test_left_hand_traffic_flips_directions():
    text = (FIXTURES / "end_to_end.xodr").read_text().replace('junction="-1"',
                                                              'junction="-1" rule="LHT"')
    graph = build_lane_graph(parse_opendrive(text, "lht.xodr")).graph
    assert edges(graph) == {(("A", 1), ("B", -1)), (("B", 1), ("A", -1)),
                            (("C", 1), ("D", -1)), (("D", 1), ("C", -1))}


def test_lane_sections_links_and_same_id_fallback():
    lane_graph = build_lane_graph(read_opendrive(FIXTURES / "lanes.xodr"))
    got = {((u.section_index, u.lane_id), (v.section_index, v.lane_id))
           for u, v in lane_graph.graph.edges}
    assert got == {((0, -1), (1, -1)), ((0, -2), (1, -2)), ((1, 1), (0, 1)),
                   ((1, -1), (2, -2)), ((1, -2), (2, -1)),  # explicit links win over ids
                   ((2, 1), (1, 1))}                         # no links: same id
    assert len(lane_graph.warnings) == 2 and all("apart" in w for w in lane_graph.warnings)
    assert lane_graph.graph.number_of_nodes() == 9  # lanes -3 are sidewalks
    wide = build_lane_graph(read_opendrive(FIXTURES / "lanes.xodr"),
                            drivable_types={"driving", "sidewalk"})
    assert wide.graph.number_of_nodes() == 11


# -- routes through the junction -----------------------------------------------------------------


@pytest.mark.parametrize("goal, connecting, kind, turn_length", [
    ((1.5, 25.0), "10", CROSS, 20.0),
    ((25.0, -1.5), "11", RIGHT, 8.5 * math.pi / 2),
    ((-25.0, 1.5), "12", LEFT, 11.5 * math.pi / 2),
])
def test_routes_and_instructions_through_the_junction(junction, goal, connecting, kind, turn_length):
    route = junction.plan((1.5, -25.0, NORTH), goal)
    assert [(p.road_id, p.lane_id) for p in route.pieces] == [
        ("1", -1), (connecting, -1), (route.pieces[-1].road_id, -1)]
    assert route.length == pytest.approx(15.0 + turn_length + 15.0, abs=1e-4)
    assert_route_is_continuous(route)
    manoeuvre, stop = route.instructions
    assert (manoeuvre.kind, manoeuvre.junction_id, manoeuvre.road_id) == (kind, "100", connecting)
    assert manoeuvre.s_start == pytest.approx(15.0, abs=1e-6)
    assert manoeuvre.s_end == pytest.approx(15.0 + turn_length, abs=1e-4)
    expected_change = {CROSS: 0.0, RIGHT: -math.pi / 2, LEFT: math.pi / 2}[kind]
    assert manoeuvre.heading_change == pytest.approx(expected_change, abs=1e-6)
    assert (stop.kind, stop.s_start, stop.s_end) == (STOP, route.length, route.length)
    assert (route.x[-1], route.y[-1]) == pytest.approx(goal, abs=1e-6)


def test_junction_entered_at_connecting_road_end(junction):
    route = junction.plan((25.0, 1.5, WEST), (-1.5, -25.0))
    assert [(p.road_id, p.lane_id) for p in route.pieces] == [("3", 1), ("13", 1), ("1", 1)]
    assert kinds(route) == [LEFT, STOP]
    assert route.pieces[1].s_ref_start > route.pieces[1].s_ref_end  # against the reference line
    assert_route_is_continuous(route)


def test_start_on_the_junction_entry_takes_the_shortest_branch(junction):
    # (1.5, -10) lies on road 1's end and on the start of all three connecting lanes.
    route = junction.plan((1.5, -10.0, NORTH), (-25.0, 1.5))
    assert [p.road_id for p in route.pieces] == ["12", "4"]
    assert kinds(route) == [LEFT, STOP] and route.instructions[0].s_start == 0.0


def test_goal_ahead_on_the_same_lane(junction):
    route = junction.plan((1.6, -28.0, NORTH), (1.4, -12.0))
    assert len(route.pieces) == 1 and route.length == pytest.approx(16.0, abs=1e-6)
    assert kinds(route) == [STOP]


def test_goal_behind_on_the_same_lane_goes_round_the_loop(figure_eight):
    lanes = figure_eight.lane_graph.lanes
    lap = sum(lane.length for lane in lanes.values())
    l1 = lanes[LaneKey("1", 0, -1)]
    start, goal = 300, 100  # sample indices on road 1, 1 cm apart along the diagonal
    route = figure_eight.plan((l1.x[start], l1.y[start], l1.heading[start]), (l1.x[goal], l1.y[goal]))
    assert [p.road_id for p in route.pieces] == ["1", "2", "3", "4", "1"]
    assert route.length == pytest.approx(lap - (l1.s[start] - l1.s[goal]), abs=1e-6)
    assert_route_is_continuous(route)


def test_road_link_end_to_end_route():
    planner = RoutePlanner.from_file(FIXTURES / "end_to_end.xodr")
    route = planner.plan((2.0, -1.5, EAST), (17.0, -1.5))
    assert [(p.road_id, p.lane_id) for p in route.pieces] == [("A", -1), ("B", 1)]
    assert route.pieces[1].s_ref_start == pytest.approx(10.0)  # B is driven from its end
    assert route.pieces[1].s_ref_end == pytest.approx(3.0)
    assert route.length == pytest.approx(15.0) and kinds(route) == [STOP]


# -- bends outside junctions -------------------------------------------------------------------

# Lane -1 of bends.xodr (0.3 m lanes): 0.5 m of line after the start, a 90 deg left bend
# (reference radius 0.5, lane radius 0.65), 1 m line, a 90 deg right curve (lane radius 1.35),
# 1 m line, a 30 deg left bend (lane radius 0.65), 1 m line, then a 90 deg right bend of lane
# radius 0.35 split over roads 2 and 3, and 1 m of line.
LEFT_BEND = (0.5, 0.5 + 0.65 * math.pi / 2)
CURVE = (LEFT_BEND[1] + 1.0, LEFT_BEND[1] + 1.0 + 1.35 * math.pi / 2)
SPLIT_BEND_START = CURVE[1] + 1.0 + 0.65 * math.pi / 6 + 1.0
SPLIT_BEND = (SPLIT_BEND_START, SPLIT_BEND_START + 0.35 * math.pi / 2)


def bends_goal(planner):
    end = planner.lane_graph.lanes[LaneKey("3", 0, -1)]
    return float(end.x[-50]), float(end.y[-50])


def test_sharp_bends_are_turns_and_gentle_curves_are_follow_lane(bends):
    route = bends.plan((0.5, -0.15, EAST), bends_goal(bends))
    assert_route_is_continuous(route)
    assert kinds(route) == [LEFT, RIGHT, STOP]
    left, right, _ = route.instructions
    assert (left.s_start, left.s_end) == pytest.approx(LEFT_BEND, abs=1e-6)
    assert left.heading_change == pytest.approx(math.pi / 2, abs=1e-9)
    assert left.junction_id is None and left.road_id == "1"
    # One instruction for the bend split over roads 2 and 3.
    assert (right.s_start, right.s_end) == pytest.approx(SPLIT_BEND, abs=1e-6)
    assert right.heading_change == pytest.approx(-math.pi / 2, abs=1e-9)
    assert right.road_id == "2"


def test_turn_max_radius_decides_what_a_turn_is(bends):
    route = bends.plan((0.5, -0.15, EAST), bends_goal(bends), turn_max_radius=2.0)
    assert kinds(route) == [LEFT, RIGHT, RIGHT, STOP]  # the 1.35 m curve now counts
    assert (route.instructions[1].s_start, route.instructions[1].s_end) == pytest.approx(CURVE, abs=1e-6)
    # The 30 deg bend never does: too little heading change.
    route = bends.plan((0.5, -0.15, EAST), bends_goal(bends), turn_max_radius=100.0)
    assert [round(math.degrees(i.heading_change)) for i in route.instructions] == [90, -90, -90, 0]


def test_bends_mirror_on_the_opposite_lane(bends):
    lane = bends.lane_graph.lanes[LaneKey("3", 0, 1)]
    route = bends.plan((lane.x[10], lane.y[10], lane.heading[10]), (0.5, 0.15))
    assert kinds(route) == [LEFT, RIGHT, STOP]  # the split bend, now a left of radius 0.65


# -- routing errors ---------------------------------------------------------------------------


def test_start_off_every_road(junction):
    with pytest.raises(RoutingError, match=r"^start \(6, -25, 90 deg\) is off every road: nearest "
                                           r"lane is road 1 lane -1 at 4\.500 m$"):
        junction.plan((6.0, -25.0, NORTH), (1.5, 25.0))


def test_start_facing_against_the_lane(junction):
    with pytest.raises(RoutingError, match=r"road 1 lane -1 at 0\.000 m \(it runs the other way\)"):
        junction.plan((1.5, -25.0, SOUTH), (1.5, 25.0))


def test_goal_off_every_road(junction):
    with pytest.raises(RoutingError, match=r"^goal \(20, 20\) is off every road: nearest lane is "
                                           r"road \d+ lane -?1 at"):
        junction.plan((1.5, -25.0, NORTH), (20.0, 20.0))


@pytest.mark.parametrize("start, goal, name", [((1.5, -25.0, NORTH), (1e308, 1.0), "goal x"),
                                               ((-2e5, -25.0, NORTH), (1.5, 25.0), "start x"),
                                               ((1.5, float("inf"), NORTH), (1.5, 25.0), "start y")])
def test_coordinates_beyond_any_map_are_one_error_line(junction, start, goal, name):
    """Not a numpy overflow warning and a 300-digit distance: the coordinate named, with its range."""
    with pytest.raises(ConfigError, match=rf"^{name} must be a finite number in \[-100000, 100000\] m"):
        junction.plan(start, goal)


def test_unreachable_goal_names_both_lanes(junction):
    with pytest.raises(RoutingError, match=r"no route from road 2 lane -1 \(section 0\) to road 1 "
                                           r"lane -1 \(section 0\)"):
        junction.plan((1.5, 20.0, NORTH), (1.5, -25.0))


def test_lateral_tolerance_is_half_width_plus_margin(junction):
    junction.plan((1.5 + 1.5 + 0.14, -25.0, NORTH), (1.5, 25.0))
    with pytest.raises(RoutingError):
        junction.plan((1.5 + 1.5 + 0.16, -25.0, NORTH), (1.5, 25.0))


# -- a generated grid of 3 x 3 four-way junctions: 132 roads -------------------------------------


def grid_map(n: int = 3, spacing: float = 40.0, half: float = 10.0) -> str:
    """OpenDRIVE text of an n x n grid of four-way junctions, every turn connected."""
    roads, junctions = [], []
    directions = [0.0, math.pi / 2, math.pi, 3 * math.pi / 2]  # E, N, W, S

    def lanes(right_only=False, pred=None, succ=None):
        link = "" if pred is None else f'<link><predecessor id="{pred}"/><successor id="{succ}"/></link>'
        left = "" if right_only else ('<left><lane id="1" type="driving"><width sOffset="0" a="3" '
                                      'b="0" c="0" d="0"/></lane></left>')
        return (f'<lanes><laneSection s="0">{left}<center><lane id="0" type="none"/></center>'
                f'<right><lane id="-1" type="driving">{link}<width sOffset="0" a="3" b="0" c="0" '
                f'd="0"/></lane></right></laneSection></lanes>')

    def road(rid, x, y, hdg, length, kind, junction="-1", link=""):
        return (f'<road id="{rid}" length="{length!r}" junction="{junction}"><link>{link}</link>'
                f'<planView><geometry s="0" x="{x!r}" y="{y!r}" hdg="{hdg!r}" length="{length!r}">'
                f'{kind}</geometry></planView>{lanes(junction != "-1")}</road>')

    def arm(i, j, a):
        """(road id, starts at this junction?) of arm a of junction (i, j)."""
        if a == 0:
            return (f"h{i}_{j}", True) if i < n - 1 else (f"s{i}_{j}_0", True)
        if a == 2:
            return (f"h{i - 1}_{j}", False) if i > 0 else (f"s{i}_{j}_2", True)
        if a == 1:
            return (f"v{i}_{j}", True) if j < n - 1 else (f"s{i}_{j}_1", True)
        return (f"v{i}_{j - 1}", False) if j > 0 else (f"s{i}_{j}_3", True)

    length = spacing - 2 * half
    for i in range(n):
        for j in range(n):
            cx, cy, jid = i * spacing, j * spacing, f"J{i}{j}"
            if i < n - 1:
                roads.append(road(f"h{i}_{j}", cx + half, cy, 0.0, length, "<line/>", link=(
                    f'<predecessor elementType="junction" elementId="{jid}"/>'
                    f'<successor elementType="junction" elementId="J{i + 1}{j}"/>')))
            if j < n - 1:
                roads.append(road(f"v{i}_{j}", cx, cy + half, math.pi / 2, length, "<line/>", link=(
                    f'<predecessor elementType="junction" elementId="{jid}"/>'
                    f'<successor elementType="junction" elementId="J{i}{j + 1}"/>')))
            connections = []
            for a in range(4):
                rid, starts = arm(i, j, a)
                phi = directions[a]
                if rid.startswith("s"):
                    roads.append(road(rid, cx + half * math.cos(phi), cy + half * math.sin(phi), phi,
                                      20.0, "<line/>", link=f'<predecessor elementType="junction" '
                                                            f'elementId="{jid}"/>'))
                for b, kind, turn_length in ((a + 2) % 4, "<line/>", 2 * half), \
                        ((a + 3) % 4, f'<arc curvature="{1 / half!r}"/>', half * math.pi / 2), \
                        ((a + 1) % 4, f'<arc curvature="{-1 / half!r}"/>', half * math.pi / 2):
                    out, out_starts = arm(i, j, b)
                    cid = f"c{i}{j}_{a}{b}"
                    lane_in, lane_out = (1 if starts else -1), (-1 if out_starts else 1)
                    link = (f'<predecessor elementType="road" elementId="{rid}" contactPoint='
                            f'"{"start" if starts else "end"}"/><successor elementType="road" '
                            f'elementId="{out}" contactPoint="{"start" if out_starts else "end"}"/>')
                    text = road(cid, cx + half * math.cos(phi), cy + half * math.sin(phi),
                                phi + math.pi, turn_length, kind, junction=jid, link=link)
                    roads.append(text.replace("<link></link>", "").replace(
                        '<lane id="-1" type="driving">',
                        f'<lane id="-1" type="driving"><link><predecessor id="{lane_in}"/>'
                        f'<successor id="{lane_out}"/></link>'))
                    connections.append(f'<connection id="{cid}" incomingRoad="{rid}" connectingRoad='
                                       f'"{cid}" contactPoint="start"><laneLink from="{lane_in}" '
                                       f'to="-1"/></connection>')
            junctions.append(f'<junction id="{jid}">{"".join(connections)}</junction>')
    return ('<?xml version="1.0"?>\n<OpenDRIVE><header revMajor="1" revMinor="6"/>\n'
            + "\n".join(roads + junctions) + "\n</OpenDRIVE>\n")


@pytest.fixture(scope="module")
def grid():
    return RoutePlanner(parse_opendrive(grid_map(), "grid.xodr"))


def test_grid_map_is_connected_and_routes_cross_it(grid):
    assert len(grid.map.roads) == 132
    assert grid.lane_graph.warnings == ()
    # From the inbound lane of the south-west junction's western stub to the outbound lane of
    # the north-east junction's eastern stub: a Manhattan route through 5 junctions.
    route = grid.plan((-25.0, -1.5, EAST), (105.0, 78.5))
    assert_route_is_continuous(route)
    junction_steps = [i for i in route.instructions if i.junction_id]
    assert len(junction_steps) == 5 and len({i.junction_id for i in junction_steps}) == 5
    # East in, east out: the turns cancel (a left's outer lane, 18.1 m, beats straight, 20 m,
    # so the shortest route zigzags).
    assert sum(i.heading_change for i in junction_steps) == pytest.approx(0.0, abs=1e-9)
    for step in junction_steps:
        expected = {0: CROSS, 90: LEFT, -90: RIGHT}[round(math.degrees(step.heading_change))]
        assert step.kind == expected
    assert kinds(route)[-1] == STOP


@settings(max_examples=40, deadline=None, database=None)
@given(st.data())
def test_any_pair_of_lane_points_gives_a_consistent_route(grid, data):
    lanes = list(grid.lane_graph.lanes.values())
    a = data.draw(st.sampled_from(lanes))
    b = data.draw(st.sampled_from(lanes))
    i = data.draw(st.integers(0, len(a.x) - 1))
    j = data.draw(st.integers(0, len(b.x) - 1))
    try:
        route = grid.plan((a.x[i], a.y[i], a.heading[i]), (b.x[j], b.y[j]))
    except RoutingError as exc:
        assert "no route" in str(exc)  # stub lanes leaving the grid are dead ends
        return
    assert_route_is_continuous(route)
    # The route's ends lie beside the poses: offset across the path, never along it. (Not
    # always exactly on them: just past a fork a point is on every diverging lane, and the
    # shortest route picks one that may be a millimetre away.)
    for k, (px, py) in ((0, (a.x[i], a.y[i])), (-1, (b.x[j], b.y[j]))):
        dx, dy = px - route.x[k], py - route.y[k]
        assert abs(dx * math.cos(route.heading[k]) + dy * math.sin(route.heading[k])) < 1e-4
        assert math.hypot(dx, dy) <= OVERLAP_TOLERANCE + 1e-9
    starts = [ins.s_start for ins in route.instructions]
    assert starts == sorted(starts) and route.instructions[-1].kind == STOP
    for ins in route.instructions:
        if ins.kind == CROSS:
            assert abs(ins.heading_change) <= math.radians(45)
        elif ins.kind in (LEFT, RIGHT):
            assert (ins.heading_change > 0) == (ins.kind == LEFT)
            assert abs(ins.heading_change) >= math.radians(45)


# -- tracker --------------------------------------------------------------------------------


def test_tracker_follows_a_figure_eight_through_its_crossing(figure_eight):
    l1 = figure_eight.lane_graph.lanes[LaneKey("1", 0, -1)]
    route = figure_eight.plan((l1.x[10], l1.y[10], l1.heading[10]), (l1.x[5], l1.y[5]))
    tracker = RouteTracker(route)
    offset, yaw_error = 0.05, 0.1
    for k in range(0, len(route.s), 2):  # 2 cm per update: 1 m/s at 50 Hz
        nx_, ny_ = -math.sin(route.heading[k]), math.cos(route.heading[k])
        progress = tracker.update(route.x[k] + offset * nx_, route.y[k] + offset * ny_,
                                  route.heading[k] + yaw_error)
        assert progress.s == pytest.approx(route.s[k], abs=2e-3)
        assert progress.lateral_offset == pytest.approx(offset, abs=1e-3)
        assert progress.heading_error == pytest.approx(yaw_error, abs=1e-3)
        assert not progress.off_route
        assert progress.reacquired == (k == 0)


def crossing_passes(route):
    """Route s of the two passes over the figure eight's crossing, and the crossing point."""
    # Brute force: the pair (i, j), i in the first half and j in the second, closest together.
    xs, ys = route.x[::5], route.y[::5]
    d = np.hypot(xs[:, None] - xs[None, :], ys[:, None] - ys[None, :])
    ss = route.s[::5]
    d[np.abs(ss[:, None] - ss[None, :]) < 2.0] = np.inf
    i, j = np.unravel_index(np.argmin(d), d.shape)
    i, j = sorted((int(i) * 5, int(j) * 5))
    return route.s[i], route.s[j], (route.x[j], route.y[j])


def test_tracker_window_resolves_an_ambiguous_crossing(figure_eight):
    l1 = figure_eight.lane_graph.lanes[LaneKey("1", 0, -1)]
    route = figure_eight.plan((l1.x[10], l1.y[10], l1.heading[10]), (l1.x[5], l1.y[5]))
    s_first, s_second, (cx, cy) = crossing_passes(route)
    assert s_second - s_first > 10.0
    # Headings 45 and 135 deg cross here; a yaw of 90 deg is 45 deg from both, so only the
    # tracker's memory of where it was can tell the passes apart.
    for s_pass in (s_first, s_second):
        tracker = RouteTracker(route)
        k = int(np.searchsorted(route.s, s_pass - 0.5))
        tracker.update(route.x[k], route.y[k], route.heading[k])
        progress = tracker.update(cx, cy, NORTH)
        assert progress.s == pytest.approx(s_pass, abs=0.05) and not progress.reacquired


def test_tracker_just_before_and_past_an_instruction_start(junction):
    route = junction.plan((1.5, -25.0, NORTH), (-25.0, 1.5))  # left turn starting at s = 15
    turn, stop = route.instructions
    tracker = RouteTracker(route)
    before = tracker.update(1.5, -10.1, NORTH)
    assert before.current_instruction is None and before.next_instruction == turn
    assert before.distance_to_next == pytest.approx(0.1, abs=1e-6)
    past = tracker.update(1.5, -9.95, NORTH)  # 5 cm into the junction, a touch off the arc
    assert past.current_instruction == turn and past.next_instruction == stop
    assert past.distance_to_next == pytest.approx(route.length - past.s)
    assert past.s == pytest.approx(15.05, abs=1e-3)
    assert past.piece.road_id == "12"


def test_tracker_lateral_offset_heading_error_and_off_route(junction):
    route = junction.plan((1.5, -25.0, NORTH), (1.5, 25.0))
    tracker = RouteTracker(route)
    p = tracker.update(0.5, -20.0, NORTH + 3.0)  # 1 m left of the lane centre
    assert p.lateral_offset == pytest.approx(1.0) and not p.off_route
    assert p.heading_error == pytest.approx(3.0)
    p = tracker.update(3.2, -19.9, NORTH - 3.0)  # 1.7 m right: beyond 1.5 + 0.15
    assert p.lateral_offset == pytest.approx(-1.7) and p.off_route
    assert p.heading_error == pytest.approx(-3.0)
    assert p.s == pytest.approx(5.1) and p.progress == pytest.approx(5.1 / 50.0)
    p = tracker.update(1.5, -21.0, NORTH + math.pi)  # wraps into (-pi, pi]
    assert p.heading_error == pytest.approx(math.pi)


def test_tracker_reacquires_after_a_jump_and_reaches_the_end(junction):
    route = junction.plan((1.5, -25.0, NORTH), (1.5, 25.0))
    tracker = RouteTracker(route)
    tracker.update(1.5, -20.0, NORTH)
    p = tracker.update(1.5, 20.0, NORTH)  # 40 m ahead: the window slides along to it
    assert p.s == pytest.approx(45.0) and not p.reacquired
    p = tracker.update(1.5, -22.0, NORTH)  # 42 m back: only the whole-route search finds it
    assert p.reacquired and p.s == pytest.approx(3.0)
    p = tracker.update(1.5, 25.0, NORTH)
    assert p.progress == pytest.approx(1.0) and p.current_instruction.kind == STOP
    assert p.next_instruction is None and p.distance_to_next == math.inf


# -- command line -----------------------------------------------------------------------------


def test_cli_prints_route_and_instructions(capsys):
    code = main([str(FIXTURES / "junction.xodr"), "--start", "1.5,-25,90", "--goal=-25,1.5"])
    out = capsys.readouterr().out
    assert code == 0
    assert "route: 48.064 m" in out and "TURN_LEFT" in out and "junction 100" in out
    assert "+90.0°" in out and "STOP" in out


def test_cli_json(capsys):
    import json
    assert main([str(FIXTURES / "bends.xodr"), "--start", "0.5,-0.15,0", "--goal", "5.9,2.87",
                 "--turn-max-radius", "2", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [i["kind"] for i in data["instructions"]] == ["TURN_LEFT", "TURN_RIGHT", "TURN_RIGHT",
                                                         "STOP"]
    assert data["pieces"][0]["road_id"] == "1"


@pytest.mark.parametrize("argv, message", [
    (["junction.xodr", "--start", "6,-25,90", "--goal", "1.5,25"], "is off every road"),
    (["lanes.xodr", "--start", "1,-1,180", "--goal", "1,1"], "is off every road"),
])
def test_cli_errors_exit_2_with_one_line(capsys, argv, message):
    argv = [str(FIXTURES / argv[0])] + argv[1:]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert captured.err.startswith("error: ") and message in captured.err


def test_cli_bad_map_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.xodr"
    bad.write_text('<?xml version="1.0"?>\n<OpenDRIVE>\n<header revMajor="1"/>\n</OpenDRIVE>\n')
    assert main([str(bad), "--start", "0,0,0", "--goal", "1,1"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {bad}:3: <header>: missing required attribute 'revMinor'\n"


def test_cli_module_help():
    result = subprocess.run([sys.executable, "-m", "selector.route_planner", "--help"],
                            capture_output=True, text=True, check=True)
    assert "degrees" in result.stdout and "--turn-max-radius" in result.stdout
