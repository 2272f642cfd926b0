"""Driving metrics on hand-made series with known answers."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from bench.drive.metrics import (COLUMNS, Event, EventDetector, EventKind, OffRouteWatch, TimeSeriesWriter,
                                 lane_bounds, read_time_series, summarise, wheel_lateral_offsets)
from selector.behaviors import Behavior
from track_tiles.layout import load_layout
from track_tiles.spec import DEFAULT_SPEC
from track_tiles.surface import RoadSurface


def series(**cols):
    n = len(next(iter(cols.values())))
    base = {"t": np.arange(n) * 0.02, "progress": np.linspace(0, 1, n)}
    base.update({k: np.asarray(v, dtype=float) for k, v in cols.items()})
    return base


def test_summary_numbers():
    s = series(lateral_offset=[0.0, 0.03, -0.04, 0.0], target_speed=[1.0, 1.0, 2.0, 0.0], speed=[0.0, 1.0, 1.0, 0.0])
    events = [Event(0.06, EventKind.DESTINATION, 5.0)]
    out = summarise(s, events, route_length=5.0)
    assert out.success and out.time_to_destination == pytest.approx(0.06)
    assert out.rms_lateral_offset == pytest.approx(math.sqrt((0.03 ** 2 + 0.04 ** 2) / 4))
    assert out.max_lateral_offset == pytest.approx(0.04)
    assert out.mean_squared_speed_error == pytest.approx((1 + 0 + 1 + 0) / 4)
    assert out.completion_pct == pytest.approx(100.0)


def test_failure_reasons():
    s = series(lateral_offset=[0, 0], target_speed=[1, 1], speed=[1, 1], progress=[0.0, 0.4])
    assert summarise(s, [Event(0.02, EventKind.LEFT_ROAD, 1.0)], 5.0).reason == "left the road"
    assert summarise(s, [Event(0.02, EventKind.TIMEOUT, 1.0)], 5.0).reason == "timeout"
    # Reaching the goal does not make a run a success once it left the road.
    both = summarise(s, [Event(0.0, EventKind.LEFT_ROAD, 1.0), Event(0.02, EventKind.DESTINATION, 5.0)], 5.0)
    assert not both.success
    assert summarise(s, [], 5.0).completion_pct == pytest.approx(40.0)


def test_an_ecu_lost_first_is_the_reason_whatever_the_failsafe_stop_did_after():
    """The bench's own failsafe stop (wheels straight) after a lost ECU may leave the road in a
    bend: the run failed because the ECU was lost, not because the car left the road."""
    s = series(lateral_offset=[0, 0], target_speed=[1, 1], speed=[1, 1], progress=[0.0, 0.4])
    lost_first = [Event(0.01, EventKind.ECU_LOST, 1.0), Event(0.03, EventKind.LEFT_ROAD, 1.1)]
    assert summarise(s, lost_first, 5.0).reason == "actuator ECU lost (then left the road in the bench's failsafe stop)"
    assert summarise(s, lost_first[:1], 5.0).reason == "actuator ECU lost"
    road_first = [Event(0.01, EventKind.LEFT_ROAD, 1.0), Event(0.03, EventKind.ECU_LOST, 1.1)]
    assert summarise(s, road_first, 5.0).reason == "left the road"


def test_a_timeout_says_what_the_ecu_did():
    """A timeout of a car that never moved because its ECU never became active (every DriveCommand
    rejected) said only "timeout"; so did one with the ECU in SAFE_STOP again and again."""
    s = series(lateral_offset=[0, 0], target_speed=[1, 1], speed=[0, 0], progress=[0.0, 0.0])
    never = [Event(3.0, EventKind.TIMEOUT, 0.0, "time limit 3 s; the ECU never became active, INIT throughout")]
    assert summarise(s, never, 5.0).reason == "timeout (the ECU never became active, INIT throughout)"
    stops = [Event(1.0, EventKind.ECU_SAFE_STOP, 0.0), Event(2.0, EventKind.ECU_SAFE_STOP, 0.0),
             Event(3.0, EventKind.TIMEOUT, 0.0, "time limit 3 s")]
    assert summarise(s, stops, 5.0).reason == "timeout (the ECU went to SAFE_STOP 2x)"


def test_lane_bounds_come_from_the_lines():
    right, left = lane_bounds(DEFAULT_SPEC)
    assert right == pytest.approx(-(0.1 + 0.02)) and left == pytest.approx(0.1 + 0.0075)


@pytest.fixture(scope="module")
def loop_route(tmp_path_factory):
    """The loop layout's default route: straights and four sharp (0.4 m lane radius) bends."""
    from selector.route_planner import RoutePlanner
    from track_tiles.layout import route_pose_world
    from track_tiles.opendrive_export import write_opendrive
    layout = load_layout("loop")
    planner = RoutePlanner.from_file(write_opendrive(layout, tmp_path_factory.mktemp("loop") / "loop.xodr"))
    spec = layout.routes["default"]
    pose = lambda p: route_pose_world(layout, p, DEFAULT_SPEC.lane_centre_offset)  # noqa: E731
    return planner.plan(pose(spec.start), pose(spec.goal)[:2])


@pytest.mark.parametrize("ahead", [0.0, 0.165, -0.05])  # a rear, a front (the wheelbase ahead), a wheel behind
def test_wheel_offsets_are_measured_where_each_wheel_is_on_straights_and_bends(loop_route, ahead):
    """A wheel put d off the lane centre along the lane's normal *at its own place* has offset d,
    wherever the car's reference point is: on a bend too (one normal at the car's s would not)."""
    r = loop_route
    bend = np.abs(np.diff(r.heading)) > 1e-6
    assert bend.any() and (~bend).any()  # the route has both
    for k in range(40, len(r.s) - 40, 7):
        normal = np.array([-math.sin(r.heading[k]), math.cos(r.heading[k])])
        d = np.array([0.11, -0.12, 0.05, 0.0])
        wheels = np.array([r.x[k], r.y[k]]) + d[:, None] * normal
        car_s = float(r.s[k]) - ahead  # the car's reference point `ahead` m behind the wheels
        assert wheel_lateral_offsets(r, car_s, wheels) == pytest.approx(d, abs=2e-3), k


def test_event_details_are_formatted_only_when_an_event_happens(monkeypatch):
    """The detail text of an event is made when the event fires, not every cycle (the drive loop
    calls `update` every pilot cycle); the text itself is what it always was."""
    det = EventDetector()
    inside = np.array([0.0, 0.05, -0.05, 0.0])
    out = np.array([0.0, 0.13, 0.05, 0.0])
    on = np.ones(4, bool)
    formatted = []
    real = np.array2string
    monkeypatch.setattr(np, "array2string", lambda *a, **k: formatted.append(1) or real(*a, **k))
    for i in range(50):
        det.update(i * 0.02, 0.0, inside, on, 0)
    assert formatted == [] and det.events == []
    (event,) = det.update(1.0, 0.5, out, np.array([True, True, True, True]), 0)
    assert len(formatted) == 1
    assert event.detail == f"wheel offsets {real(out, precision=3)} m"
    (left, crash) = det.update(1.02, 0.6, inside, np.array([True, False, False, True]), 3)
    assert (left.detail, crash.detail) == ("2 wheel(s) on grass", "3 chassis contact(s)")


def test_events_are_edge_triggered():
    det = EventDetector()
    inside = np.array([0.0, 0.05, -0.05, 0.0])
    out = np.array([0.0, 0.13, 0.05, 0.0])
    on = np.ones(4, bool)
    assert det.update(0.0, 0.0, inside, on, 0) == []
    first = det.update(0.02, 0.1, out, on, 0)
    assert [e.kind for e in first] == [EventKind.LANE_DEPARTURE]
    assert det.update(0.04, 0.2, out, on, 0) == []  # still out: no new event
    det.update(0.06, 0.3, inside, on, 0)
    again = det.update(0.08, 0.4, out, np.array([True, False, True, True]), 2)
    assert sorted(e.kind.value for e in again) == ["collision", "lane_departure", "left_road"]


def test_time_series_round_trip_and_flush(tmp_path):
    path = tmp_path / "series.csv"
    writer = TimeSeriesWriter(path)
    row = {c: 0.5 for c in COLUMNS}
    row["behavior"] = Behavior.TURN_LEFT
    row["distance_to_next"] = math.inf
    writer.write(row)
    # Flushed already: a reader sees the row before the writer is closed (a crash loses nothing).
    data = read_time_series(path)
    assert data["t"].tolist() == [0.5] and data["behavior"].tolist() == ["TURN_LEFT"]
    assert math.isinf(data["distance_to_next"][0])
    writer.close()


def test_road_surface():
    layout = load_layout("loop")
    surface = RoadSurface(layout, px_per_m=100)
    # Bottom row straight at y = 0.5: lanes on the road, grass in the middle block and outside.
    assert surface.on_road(np.array([[1.5, 0.4], [1.5, 0.6], [1.5, 0.5 + 0.24]])).all()
    assert not surface.on_road(np.array([[2.5, 1.5], [1.5, 0.5 + 0.3], [-1.0, 0.5], [2.05, 1.05]])).any()


@pytest.mark.parametrize("name", ["loop", "paper"])
def test_road_surface_from_the_texture_cache_is_the_drawing(name):
    """The surface reads the layout's drawing from the texture cache (a PNG, lossless): the same
    road as drawing it afresh."""
    from track_tiles.render import render_layout

    layout = load_layout(name)
    image = render_layout(layout, 100, DEFAULT_SPEC).astype(np.int16)
    grass = np.array(DEFAULT_SPEC.grass_rgb, np.int16)
    half = np.abs(np.array(DEFAULT_SPEC.asphalt_rgb, np.int16) - grass).sum() / 2
    expected = np.abs(image - grass).sum(axis=2) > half
    assert np.array_equal(RoadSurface(layout).mask, expected)


def test_road_surface_few_points_path_is_the_array_path():
    """Up to 8 points (the wheels, every cycle) are looked up one by one: the same answer as the
    array path, at pixel edges, outside the layout and for NaN / inf points too."""
    layout = load_layout("paper")
    surface = RoadSurface(layout, px_per_m=100)
    rng = np.random.default_rng(7)
    w, h = layout.cols * DEFAULT_SPEC.tile_size, layout.rows * DEFAULT_SPEC.tile_size
    points = np.column_stack([rng.uniform(-0.5, w + 0.5, 4000), rng.uniform(-0.5, h + 0.5, 4000)])
    points[:400] = np.round(points[:400] * 100) / 100  # on pixel edges
    points[400:410] = [[np.nan, 1.0], [1.0, np.inf], [-np.inf, 0.0], [0.0, 0.0], [w, h], [1e300, 1.0],
                       [0.0, h], [w, 0.0], [-1e-12, 0.5], [0.5, -1e-12]]
    with np.errstate(invalid="ignore"):
        expected = surface._on_road_many(points)
    got = np.concatenate([surface.on_road(points[i:i + 4]) for i in range(0, len(points), 4)])
    assert expected.any() and not expected.all()
    assert (got == expected).all()


def _at(s: float, off: bool = False, reacquired: bool = False, lateral: float = 0.0):
    """The parts of a RouteProgress the off-route watch reads."""
    return SimpleNamespace(s=s, off_route=off, reacquired=reacquired, lateral_offset=lateral)


def test_off_route_after_half_a_second_off_the_lane_and_not_before():
    watch = OffRouteWatch(sustain_s=0.5)
    assert watch.check(0.0, _at(1.0)) is None
    assert [watch.check(t, _at(1.0 + t, off=True, lateral=0.3)) for t in (0.02, 0.3, 0.5)] == [None, None, None]
    assert watch.check(0.52, _at(1.5, off=True, lateral=0.31)) == "0.31 m off the route's lane centre for 0.50 s"
    back = OffRouteWatch(sustain_s=0.5)  # off for 0.48 s, back on, off again: the clock starts again
    for t in (0.0, 0.24, 0.48):
        assert back.check(t, _at(t, off=True)) is None
    assert back.check(0.5, _at(0.5)) is None
    assert back.check(0.52, _at(0.52, off=True)) is None and back.check(0.98, _at(0.98, off=True)) is None


def test_off_route_when_the_whole_route_search_moves_the_car_along_the_route():
    watch = OffRouteWatch(jump_m=0.3)
    assert watch.check(0.0, _at(0.0, reacquired=True)) is None  # the first fix is a whole-route search
    assert watch.check(0.02, _at(0.02)) is None
    assert watch.check(0.04, _at(0.30, reacquired=True)) is None  # 0.28 m: still where it could be
    assert watch.check(0.06, _at(3.9, reacquired=True)) == (
        "found +3.60 m along the route from where it was (s 0.30 -> 3.90 m): on another road")
    assert OffRouteWatch().check(0.0, _at(5.0)) is None
    moved = OffRouteWatch()
    moved.check(0.0, _at(5.0))
    assert moved.check(0.02, _at(1.0)) is None  # the windowed tracker's own step is no relocation
    moved.reset()  # a new route: its s starts again
    assert moved.check(0.04, _at(0.0, reacquired=True)) is None


def test_left_its_route_is_a_failure_reason():
    s = series(lateral_offset=[0, 0], target_speed=[1, 1], speed=[1, 1], progress=[0.0, 0.4])
    out = summarise(s, [Event(0.02, EventKind.OFF_ROUTE, 1.0, "on another road")], 5.0)
    assert not out.success and out.reason == "left its route"
    both = summarise(s, [Event(0.0, EventKind.OFF_ROUTE, 1.0), Event(0.02, EventKind.DESTINATION, 5.0)], 5.0)
    assert not both.success and both.reason == "left its route"
