"""Route requests from the command centre: the decision (pure), the pilot's receiver and status
frames, the selector's state on a new route, and whole runs that replan mid-way (in process,
scripted; and over the host-local bus with the command-centre tool in its own process)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from bench.bus.selection import new_run_id
from bench.drive.config import RunConfig
from bench.nodes.route_link import (CommandCentreNode, RouteService, ScriptedCommandCentre, anchor_for,
                                   parse_route_requests)
from bench.drive.run import drive_configured, prepare
from can_dbc.codec import Codec
from selector.behavior_selector import BehaviorSelector, SelectorState, rerouted
from selector.behaviors import Behavior
from selector.config_checks import ConfigError
from selector.interface import VehicleState
from selector.route import UnreachableError
from selector.route_planner import RoutePlanner
from selector.route_requests import (RequestResult, RouteRejectReason, RouteRequest, RouteState, decide,
                                     stopping_distance)
from selector.route_tracker import RouteTracker
from selector.selector_config import SelectorConfig
from track_tiles.layout import load_layout, parse_layout, route_pose_world
from track_tiles.opendrive_export import write_opendrive
from track_tiles.spec import DEFAULT_SPEC

CODEC = Codec()
REPO = Path(__file__).resolve().parents[2]
# On the paper track (world frame of its map): the car's start, heading west on the north road, and
# a goal on the east-bound lane of the middle road, reached through two junctions.
PAPER_GOAL = (7.5, 4.4)
OFF_ROAD = (3.0, 5.0)  # the grass inside the north-west block


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    layout = load_layout("paper")
    path = write_opendrive(layout, tmp_path_factory.mktemp("paper") / "paper.xodr", date="2026-01-01")
    planner = RoutePlanner.from_file(path)
    start = route_pose_world(layout, layout.routes["default"].start, DEFAULT_SPEC.lane_centre_offset)
    return layout, planner, start


@pytest.fixture(scope="module")
def two_rings(tmp_path_factory):
    """Two rings of sharp turns and straights that no road joins."""
    layout = parse_layout("name: two_rings\ndescription: two rings no road joins\ntiles: |\n"
                          "  C:0   S:0  C:270 .  C:0   S:0  C:270\n  S:90  .    S:90  .  S:90  .    S:90\n"
                          "  C:90  S:0  C:180 .  C:90  S:0  C:180\n")
    path = write_opendrive(layout, tmp_path_factory.mktemp("rings") / "rings.xodr", date="2026-01-01")
    return RoutePlanner.from_file(path)


def _lane_pose(planner: RoutePlanner, x_range: tuple[float, float]) -> tuple[float, float, float]:
    """The middle sample of a lane whose points all lie in x_range: a pose on that lane."""
    for node in planner.lane_graph.lanes.values():
        if x_range[0] <= node.x.min() and node.x.max() <= x_range[1]:
            i = len(node.x) // 2
            return float(node.x[i]), float(node.y[i]), float(node.heading[i])
    raise AssertionError(f"no lane within x {x_range}")


# ---------------------------------------------------------------- the decision (pure)

def test_accepts_a_reachable_goal_with_the_route_from_the_car(paper):
    _, planner, start = paper
    d = decide(planner, RouteRequest(4, PAPER_GOAL), start, speed=0.0, decel=1.5)
    assert d.accepted and d.result is RequestResult.ACCEPTED and d.reason is RouteRejectReason.NONE
    assert math.hypot(d.route.x[0] - start[0], d.route.y[0] - start[1]) < 0.05  # starts at the car
    assert math.hypot(d.route.x[-1] - PAPER_GOAL[0], d.route.y[-1] - PAPER_GOAL[1]) < 0.05  # ends at the goal
    assert d.route.instructions[-1].kind.name == "STOP"
    assert d.to_dict()["route_length_m"] == pytest.approx(d.route.length)


def test_rejects_a_goal_off_the_road(paper):
    _, planner, start = paper
    d = decide(planner, RouteRequest(1, OFF_ROAD), start, speed=1.0, decel=1.5)
    assert d.result is RequestResult.REJECTED and d.reason is RouteRejectReason.GOAL_OFF_ROAD and d.route is None
    assert "off every road" in d.detail


def test_rejects_when_the_car_is_on_no_lane(paper):
    _, planner, _ = paper
    d = decide(planner, RouteRequest(1, PAPER_GOAL), (*OFF_ROAD, 0.0), speed=0.0, decel=1.5)
    assert d.reason is RouteRejectReason.VEHICLE_OFF_ROAD


def test_rejects_an_unreachable_goal(two_rings):
    car = _lane_pose(two_rings, (0.0, 3.0))
    other_ring = _lane_pose(two_rings, (4.0, 7.0))[:2]
    d = decide(two_rings, RouteRequest(9, other_ring), car, speed=0.5, decel=1.5)
    assert d.reason is RouteRejectReason.UNREACHABLE, d.detail
    straight = [n for n in two_rings.lane_graph.lanes.values()  # a goal in a bend is GOAL_IN_MANOEUVRE
                if n.x.max() <= 3.0 and np.ptp(np.unwrap(np.arctan2(np.diff(n.y), np.diff(n.x)))) < 1e-6]
    across = max(((float(n.x[len(n.x) // 2]), float(n.y[len(n.y) // 2])) for n in straight),
                 key=lambda p: math.hypot(p[0] - car[0], p[1] - car[1]))
    same_ring = decide(two_rings, RouteRequest(9, across), car, speed=0.5, decel=1.5)
    assert same_ring.accepted, same_ring.detail  # the other side of its own ring


@pytest.mark.parametrize("goal, where", [((4.5, 2.5), "inside junction"),  # the middle of the 4-way crossing
                                         ((0.65, 7.65), "in a bend of radius 0.60 m"),  # the north-west curve mat
                                         ((8.9, 1.2), None)])  # the large curve: Follow Lane's, a goal is fine
def test_rejects_a_goal_inside_a_junction_or_a_sharp_bend(paper, goal, where):
    """The car stopped in the middle of the crossing (Stop handed a car in a manoeuvre it was never
    trained on); a layout's own routes must end on straight mats, and so must a requested one."""
    _, planner, start = paper
    d = decide(planner, RouteRequest(3, goal), start, speed=0.0, decel=1.5)
    if where is None:
        assert d.accepted, d.detail
    else:
        assert d.reason is RouteRejectReason.GOAL_IN_MANOEUVRE and where in d.detail, d.detail


def test_rejects_a_goal_closer_than_the_car_can_stop(paper):
    _, planner, (x, y, yaw) = paper
    ahead = (x + 0.6 * math.cos(yaw), y + 0.6 * math.sin(yaw))  # 0.6 m ahead on the same lane
    fast = decide(planner, RouteRequest(2, ahead), (x, y, yaw), speed=2.0, decel=1.5)
    assert fast.reason is RouteRejectReason.GOAL_TOO_CLOSE
    assert f"{stopping_distance(2.0, 1.5):.2f}" in fast.detail
    assert decide(planner, RouteRequest(2, ahead), (x, y, yaw), speed=0.5, decel=1.5).accepted


def test_request_values_are_checked():
    with pytest.raises(ValueError, match="1..255"):
        RouteRequest(0, (1.0, 1.0))
    with pytest.raises(ValueError, match="finite"):
        RouteRequest(1, (float("nan"), 1.0))
    with pytest.raises(ValueError, match="decel"):
        stopping_distance(1.0, 0.0)


# ---------------------------------------------------------------- the scripted requests

def test_parse_route_requests():
    script = parse_route_requests("5@1,2; 2.5@-3.5,0.25\n")  # ids in time order
    assert [(t, r.request_id, r.goal) for t, r in script] == [(2.5, 1, (-3.5, 0.25)), (5.0, 2, (1.0, 2.0))]
    assert parse_route_requests("") == ()
    for bad, what in (("5@1", "expected T@X,Y"), ("x@1,2", "expected T@X,Y"), ("-1@1,2", ">= 0"),
                      ("1e999@1,2", "finite"), ("1@40,1", "outside the DBC's range")):
        with pytest.raises(ValueError, match=what):
            parse_route_requests(bad)
    with pytest.raises(ConfigError, match="route_requests: route request 2 '3@1'"):
        RunConfig(route_requests="1@1,1; 3@1")


def test_scripted_command_centre_sends_each_request_when_due():
    centre = ScriptedCommandCentre(CODEC, parse_route_requests("1@1,1; 2@2,2"))
    assert centre.due(0.98) == []
    first = centre.due(1.0)
    assert [CODEC.decode(m).signals["RequestId"] for m in first] == [1]
    assert centre.due(1.5) == [] and len(centre.due(5.0)) == 1 and centre.due(9.0) == []


# ---------------------------------------------------------------- the pilot's side on the bus

def _service(paper):
    layout, planner, start = paper
    route = planner.plan(start, route_pose_world(layout, layout.routes["default"].goal,
                                                  DEFAULT_SPEC.lane_centre_offset)[:2])
    progress = RouteTracker(route).update(*start)
    return RouteService(CODEC, planner, decel=1.5), route, progress, start


def _statuses(frames):
    node = CommandCentreNode(CODEC)
    return [s for s in (node.status(m) for m in frames) if s is not None]


def test_service_answers_a_request_at_once_and_a_repetition_without_replanning(paper):
    service, route, progress, pose = _service(paper)
    centre = CommandCentreNode(CODEC)
    req = RouteRequest(7, PAPER_GOAL)
    out, accepted = service.cycle(0.0, [centre.request(req)], pose, 0.0, route, progress)
    assert accepted is not None and accepted.route is not None
    [answer] = _statuses(out)  # the answer is also this cycle's periodic status
    assert (answer.answered_id, answer.result, answer.state) == (7, RequestResult.ACCEPTED, RouteState.DRIVING)
    assert answer.distance_to_goal == pytest.approx(accepted.route.length, abs=0.01)
    assert answer.instructions_left == len(accepted.route.instructions)
    # the sender had not seen it yet and repeats (new counter): answered again, not replanned
    out, again = service.cycle(0.02, [centre.request(req)], pose, 0.0, accepted.route, progress)
    assert again is None and len(service.decisions) == 1
    assert [s.answered_id for s in _statuses(out)] == [7]


def test_service_plans_a_reused_id_with_a_new_goal(paper):
    """Same id, other goal: a new request (the repetition rule is the whole request)."""
    service, route, progress, pose = _service(paper)
    centre = CommandCentreNode(CODEC)
    service.cycle(0.0, [centre.request(RouteRequest(7, OFF_ROAD))], pose, 0.0, route, progress)
    _, accepted = service.cycle(0.02, [centre.request(RouteRequest(7, PAPER_GOAL))], pose, 0.0, route, progress)
    assert accepted is not None and [d.result for _, d in service.decisions] == [RequestResult.REJECTED,
                                                                              RequestResult.ACCEPTED]


def test_scripted_requests_do_not_share_the_live_senders_counter(paper):
    """A live tool's frame with counter 0, then the scripted centre's own frame with counter 0:
    both are requests (the scripted one is not a REPEATED frame of the tool's)."""
    layout, planner, start = paper
    _, route, progress, pose = _service(paper)
    service = RouteService(CODEC, planner, 1.5, ScriptedCommandCentre(CODEC, parse_route_requests("0@7.5,4.4")))
    live = CommandCentreNode(CODEC).request(RouteRequest(9, OFF_ROAD))
    out, accepted = service.cycle(0.0, [live], pose, 0.0, route, progress)
    assert [d.request.request_id for _, d in service.decisions] == [9, 1] and not service.dropped
    assert accepted is not None and accepted.request.request_id == 1
    assert out[0].arbitration_id == CODEC.frame_id("RouteRequest")  # the scripted frame goes on the bus too


def test_a_request_inside_a_junction_keeps_the_connecting_lane_the_car_is_on(paper):
    """Mid-junction every connecting lane overlaps the car's at first; the new route must not start
    on another one (a phantom turn instruction at s = 0)."""
    layout, planner, start = paper
    service, route, _, _ = _service(paper)
    for ins in route.instructions[:-1]:  # every junction traversal and bend of the paper route
        s = 0.5 * (ins.s_start + ins.s_end)
        i = int(np.searchsorted(route.s, s))
        pose = (float(route.x[i]), float(route.y[i]), float(route.heading[i]))
        progress = RouteTracker(route).update(*pose)
        goal = (float(route.x[-1]), float(route.y[-1]))  # the same goal: the new route is the rest of the old
        d = service.cycle(float(s), [CommandCentreNode(CODEC, counter_start=int(s * 7)).request(
            RouteRequest(int(s * 10) % 255 + 1, goal))], pose, 0.0, route, progress)[1]
        assert d is not None, ins
        # planned from the manoeuvre's start: the same lanes, the same instructions from there on
        assert d.route.length == pytest.approx(route.length - ins.s_start, abs=0.02), ins
        assert [(i.kind, round(i.s_end - i.s_start, 2)) for i in d.route.instructions] == \
            [(j.kind, round(j.s_end - j.s_start, 2)) for j in route.instructions if j.s_end > s], ins
        assert [p.road_id for p in d.route.pieces][:2] == [p.road_id for p in route.pieces
                                                            if p.route_s_end > ins.s_start + 1e-6][:2], ins
        car_on_new = RouteTracker(d.route).update(*pose)  # the drive's new tracker finds the car inside it
        assert car_on_new.s == pytest.approx(s - ins.s_start, abs=0.03), ins


def test_a_request_inside_a_junction_keeps_the_manoeuvre_the_car_is_driving(paper):
    """A goal whose shortest route from the junction's entry takes another exit: a car already
    inside the junction keeps the connecting lane it is on (the new route goes on from there), not
    the shortest manoeuvre from the entry (which would start with the car off its lane)."""
    layout, planner, start = paper
    service, route, _, _ = _service(paper)
    lanes, succ = planner.lane_graph.lanes, planner.lane_graph.graph.successors
    key = lambda p: (p.road_id, p.section_index, p.lane_id)  # noqa: E731
    tried = 0
    for n, piece in enumerate(route.pieces):
        if piece.junction_id is None or n == 0:
            continue
        entry = next(k for k in lanes if k == key(route.pieces[n - 1]))
        for other in (k for k in succ(entry) if k != key(piece)):  # another manoeuvre at this junction
            exit_lane = lanes[next(iter(succ(other)))]
            i = len(exit_lane.x) // 2
            goal = (float(exit_lane.x[i]), float(exit_lane.y[i]))
            s = 0.5 * (piece.route_s_start + piece.route_s_end)  # the car half-way through its manoeuvre
            j = int(np.searchsorted(route.s, s))
            pose = (float(route.x[j]), float(route.y[j]), float(route.heading[j]))
            from_entry = planner.plan(pose, goal, prefer_lane=key(route.pieces[n - 1]), min_length=0.0)
            d = decide(planner, RouteRequest(1, goal), pose, 0.0, decel=1.5,
                       anchor=anchor_for(route, RouteTracker(route).update(*pose)))
            if d.result is not RequestResult.ACCEPTED:
                continue
            tried += 1
            car_on_new = RouteTracker(d.route).update(*pose)
            assert key(d.route.piece_at(car_on_new.s)) == key(piece), (piece, other)
            assert abs(car_on_new.lateral_offset) < 0.01, (piece, other)
            if key(from_entry.pieces[1]) != key(piece):
                assert d.route.length > from_entry.length - 1e-6  # kept the manoeuvre though longer
    assert tried >= 3  # the paper route's junctions give at least three such goals


def test_the_planner_refuses_through_lanes_that_do_not_follow_the_start(paper):
    layout, planner, start = paper
    route = _service(paper)[1]
    far = route.pieces[-1]
    with pytest.raises(UnreachableError, match="do not follow"):  # a RoutingError: decide() answers UNREACHABLE
        planner.plan(start, (float(route.x[-1]), float(route.y[-1])),
                     through=[(far.road_id, far.section_index, far.lane_id)])


def test_service_drops_broken_and_repeated_frames_and_counts_them(paper):
    service, route, progress, pose = _service(paper)
    centre = CommandCentreNode(CODEC)
    good = centre.request(RouteRequest(3, OFF_ROAD))
    corrupt = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                          data=bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:]))
    short = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, data=bytes(good.data[:5]))
    out, accepted = service.cycle(0.0, [corrupt, short], pose, 1.0, route, progress)
    assert accepted is None and service.decisions == []
    assert dict(service.dropped) == {"CRC_ERROR": 1, "WRONG_DLC": 1}
    out, _ = service.cycle(0.02, [good, good], pose, 1.0, route, progress)  # the same frame twice
    assert service.dropped["REPEATED"] == 1
    [d] = [d for _, d in service.decisions]
    assert d.reason is RouteRejectReason.GOAL_OFF_ROAD
    [status] = _statuses(out)
    assert (status.answered_id, status.result, status.reason) == (3, RequestResult.REJECTED,
                                                                 RouteRejectReason.GOAL_OFF_ROAD)
    assert status.distance_to_goal == pytest.approx(route.length - progress.s, abs=0.01)  # the old route stays


def test_service_sends_status_every_cycle_time_and_a_final_state(paper):
    service, route, progress, pose = _service(paper)
    sent = [len(service.cycle(k * 0.02, [], pose, 0.0, route, progress)[0]) for k in range(50)]  # 1 s
    assert sum(sent) == 10 and sent[0] == 1 and sent[5] == 1  # every 100 ms (the DBC's GenMsgCycleTime)
    [arrived] = _statuses([service.final(True, route, progress)])
    [aborted] = _statuses([service.final(False, route, progress)])
    assert (arrived.state, aborted.state) == (RouteState.ARRIVED, RouteState.ABORTED)
    assert arrived.answered_id == 0 and arrived.result is RequestResult.NONE


# ---------------------------------------------------------------- the selector on a new route

def test_selector_keeps_the_behaviour_and_switch_log_on_a_new_route(paper):
    layout, planner, start = paper
    cfg = SelectorConfig("transition", 0.6)
    goal = route_pose_world(layout, layout.routes["default"].goal, DEFAULT_SPEC.lane_centre_offset)[:2]
    selector = BehaviorSelector.for_route(planner.plan(start, goal), cfg)
    for s in np.arange(0.0, 0.6, 0.02):  # into the Transition before the first turn window (at 0.9 m)
        selector.plan(float(s), VehicleState(speed=2.0))
    before = selector.state
    assert before.current is Behavior.TRANSITION and before.latch is not None and before.switches
    assert rerouted(before) == SelectorState(current=before.current, switches=before.switches)
    new = decide(planner, RouteRequest(1, PAPER_GOAL), start, 0.0, decel=1.5).route
    from selector.behavior_selector import SelectorRoute
    selector.replace_route(SelectorRoute.from_route(new, cfg))
    assert selector.state.latch is None and selector.switches == before.switches
    p = selector.plan(0.0, VehicleState(speed=2.0))  # the new route begins with Follow Lane
    assert p.current is Behavior.FOLLOW_LANE
    assert p.switch is not None and p.switch.from_behavior is Behavior.TRANSITION  # logged as a switch
    assert selector.switches[:-1] == before.switches


# ---------------------------------------------------------------- whole runs

def _expert_run(tmp_path, **kw):
    config = RunConfig(layout="paper", pilot="expert", out=str(tmp_path / "run"), **kw)
    run = prepare(config)
    return run, drive_configured(config, run, log=lambda line: None)


def test_run_replans_mid_way_and_stops_at_the_new_goal(tmp_path):
    run, driven = _expert_run(tmp_path, ecu="inprocess", route_requests=f"2@{OFF_ROAD[0]},{OFF_ROAD[1]}; "
                                                                       f"3@{PAPER_GOAL[0]},{PAPER_GOAL[1]}")
    kinds = [e.kind.value for e in driven.result.events]
    assert kinds == ["route_rejected", "route_accepted", "destination"], kinds
    assert driven.result.summary.success
    series = np.genfromtxt(driven.result.series_path, delimiter=",", names=True)
    assert math.hypot(series["x"][-1] - PAPER_GOAL[0], series["y"][-1] - PAPER_GOAL[1]) < 0.2
    replanned = series["t"] >= 3.0
    assert series["s"][replanned][0] < 0.1  # s starts again on the new route
    requests = json.loads((tmp_path / "run" / "route_requests.json").read_text())["requests"]
    assert [(r["request_id"], r["result"], r["reason"]) for r in requests] == \
        [(1, "REJECTED", "GOAL_OFF_ROAD"), (2, "ACCEPTED", "NONE")]
    summary = driven.folder.read_summary()
    assert summary["route_requests"] == {"answered": 2, "accepted": 1, "not_sent": 0}
    assert summary["completion_pct"] > 99  # of the new route


def test_a_scripted_request_after_the_run_ended_is_named_not_sent(tmp_path):
    """A request timed after the car arrives was dropped without a word; it is in
    route_requests.json's `not_sent`, the summary's count and a line of the run."""
    config = RunConfig(layout="paper", pilot="expert", ecu="inprocess", out=str(tmp_path / "run"), time_limit=60,
                       route_requests=f"50@{PAPER_GOAL[0]},{PAPER_GOAL[1]}")
    lines: list[str] = []
    driven = drive_configured(config, prepare(config), log=lines.append)
    assert driven.result.summary.success and driven.result.summary.duration < 50
    record = json.loads((tmp_path / "run" / "route_requests.json").read_text())
    assert record["requests"] == [] and record["not_sent"] == [{"t": 50.0, "request_id": 1,
                                                                 "goal": list(PAPER_GOAL)}]
    assert driven.folder.read_summary()["route_requests"]["not_sent"] == 1
    assert any(line.startswith("routes   1 scripted request(s) not sent") and "t=50 s" in line for line in lines)


def test_networks_and_selector_drive_a_new_route(tmp_path):
    """The README's example: the interpolation selector with the shipped networks takes the new
    destination and stops there."""
    config = RunConfig(layout="paper", strategy="interpolation", ecu="inprocess", out=str(tmp_path / "nets"),
                       route_requests=f"2@{OFF_ROAD[0]},{OFF_ROAD[1]}; 3@{PAPER_GOAL[0]},{PAPER_GOAL[1]}")
    driven = drive_configured(config, prepare(config), log=lambda line: None)
    assert driven.result.summary.success, driven.result.summary.reason
    series = np.genfromtxt(driven.result.series_path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert math.hypot(series["x"][-1] - PAPER_GOAL[0], series["y"][-1] - PAPER_GOAL[1]) < 0.2
    after = series["t"] >= 3.0
    assert "TURN_RIGHT" in set(series["behavior"][after])  # the new route's turn into the middle road
    from bench.evaluation.report import write_report

    html_text = write_report([tmp_path / "nets"], tmp_path / "report.html").read_text()
    section = html_text[html_text.index("Route requests from the command centre"):]
    assert "GOAL_OFF_ROAD" in section.split("</table>")[0] and "ACCEPTED" in section.split("</table>")[0]


def test_a_rejected_request_keeps_the_route(tmp_path):
    run, driven = _expert_run(tmp_path, ecu="inprocess", route_requests="1@20,20")
    assert driven.result.summary.success and driven.result.summary.completion_pct > 99
    [event] = [e for e in driven.result.events if e.kind.value == "route_rejected"]
    assert "GOAL_OFF_ROAD" in event.detail and event.t == pytest.approx(1.0, abs=0.02)
    series = np.genfromtxt(driven.result.series_path, delimiter=",", names=True)
    assert math.hypot(series["x"][-1] - run.route.x[-1], series["y"][-1] - run.route.y[-1]) < 0.2


def _centre(run_id: str, *args: str) -> tuple[subprocess.Popen, str]:
    """The tool started and listening (a lockstep run may be over before a late tool is up)."""
    p = subprocess.Popen([sys.executable, "-m", "bench", "command-centre", "--run-id", run_id, "--timeout", "30",
                          *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    head = ""
    while "waiting" not in head:
        line = p.stdout.readline()
        if not line:
            raise AssertionError(f"command-centre ended early: {head}")
        head += line
    return p, head


def test_command_centre_tool_reroutes_a_run_over_the_bus(tmp_path):
    """The tool in its own process, the run with the emulator process, all on one host-local bus.
    One request is rejected (exit 1), the next accepted and followed to the new goal (exit 0)."""
    run_id = new_run_id()
    rejected, _ = _centre(run_id, "--goal", f"{OFF_ROAD[0]},{OFF_ROAD[1]}", "--id", "5", "--after", "1")
    accepted, _ = _centre(run_id, "--goal", f"{PAPER_GOAL[0]},{PAPER_GOAL[1]}", "--id", "6", "--after", "2.5",
                          "--follow")
    try:
        run, driven = _expert_run(tmp_path, run_id=run_id)
        out_rejected, _ = rejected.communicate(timeout=90)
        out_accepted, _ = accepted.communicate(timeout=90)
    finally:
        for p in (rejected, accepted):
            p.kill()
    assert rejected.returncode == 1, out_rejected
    assert "request 5 REJECTED (GOAL_OFF_ROAD)" in out_rejected
    assert accepted.returncode == 0, out_accepted
    assert "request 6 ACCEPTED" in out_accepted and "ARRIVED" in out_accepted
    assert driven.result.summary.success
    series = np.genfromtxt(driven.result.series_path, delimiter=",", names=True)
    assert math.hypot(series["x"][-1] - PAPER_GOAL[0], series["y"][-1] - PAPER_GOAL[1]) < 0.2
    # everything crossed the bus: the capture holds the requests and the answers
    log = (tmp_path / "run" / "can.log").read_text()
    assert " 150#" in log and " 151#" in log


def test_command_centre_tool_reports_no_pilot():
    out = subprocess.run([sys.executable, "-m", "bench", "command-centre", "--run-id", new_run_id(), "--timeout",
                          "0.5", "--goal", "1,1"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 3 and "no RouteStatus from the pilot" in out.stderr
    bad = subprocess.run([sys.executable, "-m", "bench", "command-centre", "--goal", "99,1"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "outside the DBC's range" in bad.stderr


def test_progress_bar_starts_again_on_a_new_route():
    from bench.drive.pilot import PilotBase
    from bench.drive.run import ProgressPilot

    class Pilot(PilotBase):
        replaced = None

        def replace_route(self, route, speed):
            self.replaced = (route, speed)

    inner = Pilot()
    bar = ProgressPilot(inner, "expert")
    bar._bar.update(60)
    bar.replace_route("new route", 1.5)
    assert bar._bar.n == 0 and "(rerouted)" in bar._bar.desc and inner.replaced == ("new route", 1.5)
    bar.close()
