"""Closed loop with the expert driver on the PyBullet plant (no CAN yet): routes completed,
determinism, and a car thrown into a sharp turn at cruise speed leaves its lane."""

from __future__ import annotations

import random

import numpy as np
import pytest

from bench.drive.loop import drive
from bench.nodes.ecu_link import InProcessEcu
from can_dbc.codec import Codec
from bench.drive.expert import ExpertConfig, ExpertDriver
from bench.drive.metrics import EventKind, read_time_series
from bench.drive.plant_setup import bench_plant_config
from bench.plant.simulator import Plant
from selector.route import RoutingError
from selector.route_planner import RoutePlanner
from selector.route_tracker import RouteTracker
from track_tiles.generator import random_layout
from track_tiles.catalogue import Side
from track_tiles.layout import Layout, RoutePose, load_layout, route_pose_world, shipped_layouts
from track_tiles.network import build_network
from track_tiles.opendrive_export import write_opendrive
from track_tiles.spec import DEFAULT_SPEC
from track_tiles.surface import RoadSurface

OFFSET = DEFAULT_SPEC.lane_centre_offset


def _planner(layout: Layout, tmp_path) -> RoutePlanner:
    return RoutePlanner.from_file(write_opendrive(layout, tmp_path / f"{layout.name}.xodr", date="2026-01-01"))


def _default_route(layout: Layout, tmp_path):
    spec = layout.routes["default"]
    return _planner(layout, tmp_path).plan(route_pose_world(layout, spec.start, OFFSET),
                                           route_pose_world(layout, spec.goal, OFFSET)[:2])


def _drive(layout, route, tmp_path, expert=ExpertConfig(), name="series.csv", **kw):
    with Plant(layout, bench_plant_config()) as plant:
        return drive(plant, route, ExpertDriver(route, expert), RoadSurface(layout), tmp_path / name,
                     InProcessEcu(Codec()), **kw)


@pytest.mark.parametrize("name", shipped_layouts())
def test_expert_completes_every_shipped_default_route(name, tmp_path):
    layout = load_layout(name)
    route = _default_route(layout, tmp_path)
    result = _drive(layout, route, tmp_path)
    s = result.summary
    assert s.success, (s, result.events)
    assert s.lane_departures == 0
    assert s.max_lateral_offset < 0.05
    # At cruise 2 m/s with slow turns the route takes longer than at cruise, shorter than at turn speed.
    assert route.length / 2.0 < s.time_to_destination < route.length / 1.0 + 5.0


def test_drive_is_deterministic(tmp_path):
    layout = load_layout("loop")
    route = _default_route(layout, tmp_path)
    a = _drive(layout, route, tmp_path, name="a.csv")
    b = _drive(layout, route, tmp_path, name="b.csv")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert a.summary == b.summary


def test_sharp_turn_at_cruise_speed_leaves_the_lane(tmp_path):
    """The same expert, told to keep cruise speed through turns, cannot hold the sharp turn."""
    layout = load_layout("loop")
    route = _default_route(layout, tmp_path)
    reckless = ExpertConfig(cruise_speed=2.0, turn_speed=2.0, cross_speed=2.0, accel=2.0, decel=3.0)
    result = _drive(layout, route, tmp_path, expert=reckless)
    kinds = {e.kind for e in result.events}
    assert EventKind.LANE_DEPARTURE in kinds or EventKind.LEFT_ROAD in kinds, result.events
    assert not result.summary.success or result.summary.lane_departures > 0
    # And the careful expert on the same route stays in lane.
    careful = _drive(layout, route, tmp_path, name="careful.csv")
    assert careful.summary.success and careful.summary.lane_departures == 0


@pytest.mark.slow
def test_expert_on_random_routes_of_random_layouts(tmp_path):
    rng = random.Random(2026)
    results = []
    tried = 0
    while len(results) < 50:
        tried += 1
        layout = random_layout(rng.randint(0, 100_000))
        net = build_network(layout)
        lanes = [l for l in net.directed_lanes() if l.junction_id is None and l.path.heading_change == 0.0
                 and net.road(l.road_id).tile.kind.footprint == (1, 1)]
        a, b = rng.sample(lanes, 2)
        sx, sy, sh = (float(v[0]) for v in a.path.pose_at(a.path.length / 2))
        gx, gy, _ = (float(v[0]) for v in b.path.pose_at(b.path.length / 2))
        try:
            route = _planner(layout, tmp_path).plan((sx, sy, sh), (gx, gy))
        except RoutingError:
            continue  # unreachable pair (e.g. the other direction of a loop)
        results.append(_drive(layout, route, tmp_path, name=f"r{len(results)}.csv").summary)
    rate = np.mean([r.success for r in results])
    failures = [r for r in results if not r.success]
    assert rate >= 0.95, failures
    assert tried < 200


class _OwnRoutePilot:
    """The expert on its own route, whatever route the drive tracks (every other part the expert's)."""

    def __init__(self, route):
        self._expert, self._tracker = ExpertDriver(route, ExpertConfig()), RouteTracker(route)

    def command(self, x, y, yaw, speed, progress):
        return self._expert.command(x, y, yaw, speed, self._tracker.update(x, y, yaw))

    def __getattr__(self, name):
        return getattr(self._expert, name)


def test_a_car_that_takes_another_road_has_left_its_route(tmp_path):
    """The expert drives a route that turns right at the crossing the tracked route goes straight
    over: the run ends there, failed, "left its route" (before, the tracker found the car wherever
    the other road met the route again and the run failed for a reason it did not have)."""
    layout = load_layout("paper")
    route = _default_route(layout, tmp_path)
    start = route_pose_world(layout, layout.routes["default"].start, OFFSET)
    other = _planner(layout, tmp_path).plan(start, route_pose_world(layout, RoutePose((7, 6), Side.N), OFFSET)[:2])
    assert [i.kind.name for i in other.instructions][:3] == ["TURN_LEFT", "TURN_LEFT", "TURN_RIGHT"]
    assert [i.kind.name for i in route.instructions][:3] == ["TURN_LEFT", "TURN_LEFT", "CROSS"]
    crossing = route.instructions[2]
    with Plant(layout, bench_plant_config()) as plant:
        result = drive(plant, route, _OwnRoutePilot(other), RoadSurface(layout), tmp_path / "s.csv",
                       InProcessEcu(Codec()))
    off = [e for e in result.events if e.kind is EventKind.OFF_ROUTE]
    assert len(off) == 1 and off[0] is result.events[-1], result.events
    assert crossing.s_start <= off[0].s <= crossing.s_end + 0.5, (off[0], crossing)
    assert not result.summary.success and result.summary.reason == "left its route"
    assert EventKind.LEFT_ROAD not in {e.kind for e in result.events}  # on the tarmac all along
