"""The Behavior Selector's pure logic (selector/behavior_selector.py, stages.py, interface.py,
selector_config.py) against hand-computed cases from the paper's formulas. No simulator."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from selector.behavior_selector import (BehaviorSelector, NetOutput, SelectorRoute, SelectorState,
                                        command, network_for, plan)
from selector.behaviors import Behavior as B, behavior_windows
from selector.interface import (EntryInterface, VehicleState, default_interfaces,
                                interfaces_from_manifest, interfaces_from_networks_manifest)
from selector.route import DrivingInstruction, InstructionKind as K
from selector.config_checks import ConfigError
from selector.selector_config import SelectorConfig, Strategy, transition_distance
from selector.stages import build_stages, interpolation_coefficient

FL, TL, TR, CC, TRN, STOP = (B.FOLLOW_LANE, B.TURN_LEFT, B.TURN_RIGHT, B.CROSS_CROSSING,
                             B.TRANSITION, B.STOP)
OUT = {FL: NetOutput(2.0, 0.05), TL: NetOutput(0.6, 0.4), TR: NetOutput(0.6, -0.4),
       CC: NetOutput(1.5, 0.01)}


def ins(kind, s0, s1):
    return DrivingInstruction(kind, s0, s1, 0.0, None, "1")


# A left turn at 3.0 (to 4.0), a crossing at 7.0 (to 8.0), the goal at 10.0.
ROUTE = [ins(K.TURN_LEFT, 3.0, 4.0), ins(K.CROSS, 7.0, 8.0), ins(K.STOP, 10.0, 10.0)]
LENGTH = 10.0


def cfg(strategy="basic", **kw):
    kw.setdefault("turn_distance", 0.6)
    return SelectorConfig(strategy, **kw)


def at(config, s, speed=1.0, route=ROUTE, length=LENGTH, state=None, **vehicle):
    r = SelectorRoute.build(route, length, config)
    return plan(r, s, VehicleState(speed, **vehicle), config, state or SelectorState())


def drive(config, points, route=ROUTE, length=LENGTH):
    """Plan along (s, VehicleState) points with the state carried; the list of plans."""
    sel = BehaviorSelector.for_instructions(route, length, config)
    return [sel.plan(s, v, t=i * 0.02) for i, (s, v) in enumerate(points)]


def cmd(p):
    return command(p, {b: OUT[b] for b in p.networks})


# -- the paper's formulas ------------------------------------------------------------------------

def test_transition_distance_is_three_eighths_of_the_speed():
    assert transition_distance(12.0) == pytest.approx(4.5)  # the paper's example
    assert transition_distance(4.0) == pytest.approx(1.5)   # the paper's second example
    assert transition_distance(2.0) == pytest.approx(0.75)  # our cruise speed
    assert transition_distance(0.0) == 0.0
    assert transition_distance(-1.0) == 0.0
    assert transition_distance(2.0, factor=0.5) == pytest.approx(1.0)
    assert cfg().transition_distance(12.0) == pytest.approx(4.5)


def test_interpolation_coefficient_edges_and_midpoint():
    assert interpolation_coefficient(5.0, 5.0) == 0.0       # at the edge of the Turn Distance
    assert interpolation_coefficient(2.5, 5.0) == 0.5       # midway
    assert interpolation_coefficient(1.0, 5.0) == pytest.approx(0.8)
    assert interpolation_coefficient(0.0, 5.0) == 1.0       # at the behaviour
    assert interpolation_coefficient(7.0, 5.0) == 0.0       # "interpolation is not applied"
    assert interpolation_coefficient(-0.1, 5.0) == 1.0


# -- windows: Turn Distance and Stop ---------------------------------------------------------------

def test_selector_uses_the_shared_behaviour_windows():
    r = SelectorRoute.build(ROUTE, LENGTH, cfg())
    assert list(r.windows) == behavior_windows(ROUTE, LENGTH, 0.6, 0.5)


@pytest.mark.parametrize("s, expected", [
    (0.0, FL), (2.39, FL), (2.4, TL), (3.99, TL), (4.0, FL), (6.4, CC), (8.0, FL),
    (9.49, FL), (9.5, STOP), (10.0, STOP), (11.0, STOP)])
def test_basic_is_the_window_behaviour(s, expected):
    p = at(cfg("basic"), s)
    assert p.current is expected and p.blend == 0.0
    assert p.networks == {network_for(expected)}


def test_stop_at_the_destination_brakes_into_the_goal_with_follow_lane_steering():
    c = cfg("basic")
    p = at(c, 9.5)
    assert p.current is STOP and p.networks == {FL}
    assert cmd(p).target_speed == pytest.approx(1.0)   # min(Transition speed, sqrt(2 * 1.0 * 0.5))
    assert cmd(p).steering_angle == OUT[FL].steering
    assert cmd(at(c, 10.0 - 0.125)).target_speed == pytest.approx(0.5)  # sqrt(2 * 1.0 * 0.125)
    assert cmd(at(c, 10.0)).target_speed == 0.0
    assert cmd(at(c, 10.3)).target_speed == 0.0
    flat = cfg("basic", stop_decel=None)              # the literal "0 m/s" Stop
    assert cmd(at(flat, 9.5)).target_speed == 0.0
    assert cmd(at(cfg("basic", stop_decel=None, stop_speed=0.2), 9.7)).target_speed == pytest.approx(0.2)


def test_route_starting_inside_a_turn_window_and_past_the_end():
    route = [ins(K.TURN_LEFT, 0.2, 1.0), ins(K.STOP, 3.0, 3.0)]
    for strategy in Strategy:
        assert at(cfg(strategy.value), 0.0, route=route, length=3.0).current is TL


# -- strategy 2: transition ----------------------------------------------------------------------

def test_transition_zone_is_three_eighths_v_before_the_turn_distance():
    c = cfg("transition")
    # 2 m/s: Transition Distance 0.75 m before the turn window at 2.4: the zone is [1.65, 2.4).
    assert at(c, 1.64, speed=2.0).current is FL
    assert at(c, 1.64, speed=2.0).next is TRN
    p = at(c, 1.65, speed=2.0)
    assert p.current is TRN and p.next is TL and p.transition_distance == pytest.approx(0.75)
    assert p.networks == {FL}
    out = cmd(p)
    assert out.target_speed == 1.0 and out.steering_angle == OUT[FL].steering
    assert out.behavior is TRN and out.blend == 0.0
    assert at(c, 2.4, speed=1.0).current is TL


def test_transition_at_the_papers_scale():
    c = cfg("transition", turn_distance=5.0)
    route = [ins(K.TURN_RIGHT, 100.0, 110.0), ins(K.STOP, 200.0, 200.0)]
    # 12 m/s: 4.5 m before the 5 m Turn Distance: Transition over [90.5, 95).
    assert at(c, 90.4, speed=12.0, route=route, length=200.0).current is FL
    assert at(c, 90.5, speed=12.0, route=route, length=200.0).current is TRN
    assert at(c, 94.9, speed=12.0, route=route, length=200.0).current is TRN
    assert at(c, 95.0, speed=12.0, route=route, length=200.0).current is TR


def test_transition_only_before_turns_by_default():
    c = cfg("transition")
    for s in (5.8, 6.0, 6.39, 9.0, 9.4):  # before the crossing and before Stop, at 2 m/s
        assert at(c, s, speed=2.0).current is FL
    with_cross = cfg("transition", transition_before=["TURN_LEFT", "TURN_RIGHT", "CROSS_CROSSING"])
    assert at(with_cross, 6.0, speed=2.0).current is TRN


def test_no_transition_between_turns_and_a_short_gap_is_clipped():
    c = cfg("transition")
    # A crossing ending at 3.0 and a turn at 3.3: the turn window starts at 3.0, no Follow Lane between.
    route = [ins(K.CROSS, 2.0, 3.0), ins(K.TURN_RIGHT, 3.3, 4.0), ins(K.STOP, 8.0, 8.0)]
    assert [at(c, s, 2.0, route, 8.0).current for s in (2.9, 3.0)] == [CC, TR]
    # A 0.3 m Follow Lane gap (turn ends at 3.0, next window starts at 3.3): Transition takes all of it.
    route = [ins(K.TURN_LEFT, 2.0, 3.0), ins(K.TURN_RIGHT, 3.9, 4.5), ins(K.STOP, 8.0, 8.0)]
    assert at(c, 2.99, 2.0, route, 8.0).current is TL
    assert at(c, 3.0, 2.0, route, 8.0).current is TRN
    assert at(c, 3.3, 2.0, route, 8.0).current is TR


def test_transition_distance_is_latched_when_the_zone_is_entered():
    c = cfg("transition")
    # Enter at 1.65 at 2 m/s (0.75 m), then slow to 1 m/s: live, the zone would start at 2.025.
    plans = drive(c, [(1.6, VehicleState(2.0)), (1.65, VehicleState(2.0)),
                      (1.8, VehicleState(1.2)), (2.0, VehicleState(1.0)), (2.39, VehicleState(1.0))])
    assert [p.current for p in plans] == [FL, TRN, TRN, TRN, TRN]
    assert plans[3].transition_distance == pytest.approx(0.75)
    assert plans[-1].state.latch == (1, pytest.approx(0.75))
    assert at(c, 2.0, speed=1.0).current is FL  # without the latch it would flicker back
    # Before the zone the distance follows the speed.
    assert [p.transition_distance for p in drive(c, [(0.5, VehicleState(2.0)), (0.6, VehicleState(1.0))])] \
        == [pytest.approx(0.75), pytest.approx(0.375)]


def test_latch_is_per_turn():
    route = [ins(K.TURN_LEFT, 3.0, 4.0), ins(K.TURN_RIGHT, 8.0, 9.0), ins(K.STOP, 12.0, 12.0)]
    plans = drive(cfg("transition"), [(1.7, VehicleState(2.0)), (3.5, VehicleState(1.0)),
                                      (6.0, VehicleState(1.6)), (6.81, VehicleState(1.6))],
                  route=route, length=12.0)
    # The second turn's zone: 3/8 * 1.6 = 0.6 m before its window at 7.4, [6.8, 7.4).
    assert [p.current for p in plans] == [TRN, TL, FL, TRN]
    assert plans[-1].state.latch == (3, pytest.approx(0.6))


# -- strategy 3: interpolation -------------------------------------------------------------------

@pytest.mark.parametrize("s", [1.8, 1.9, 2.1, 2.3, 2.39])
def test_turn_distance_coefficient_is_one_minus_d_over_td(s):
    p = at(cfg("interpolation"), s)
    d = 2.4 - s  # the distance to the next behaviour: the turn's window starts 0.6 m before its instruction
    assert p.blend == pytest.approx(1 - d / 0.6)
    assert p.current is FL and p.next is TL
    assert cmd(p).target_speed == pytest.approx((1 - p.blend) * 2.0 + p.blend * 0.6)


def test_turn_distance_coefficient_edges_and_switch_at_the_window():
    c = cfg("interpolation")
    assert at(c, 1.79).blend == 0.0 and at(c, 1.79).networks == {FL}
    # Before the turn's window Follow Lane is in control and steers; the turn network runs for its
    # speed while c > 0 ("the next network must handle inputs outside its training data").
    p = at(c, 2.1)
    assert p.blend == pytest.approx(0.5) and p.networks == {FL, TL}
    outputs = {FL: NetOutput(2.0, 0.01), TL: NetOutput(0.6, 0.3)}
    assert command(p, outputs).target_speed == pytest.approx(1.3) and command(p, outputs).steering_angle == 0.01
    p = at(c, 2.4)  # the turn's window: the turn network alone, where basic switches too
    assert p.current is TL and p.blend == 0.0 and p.networks == {TL}
    assert cmd(p).target_speed == 0.6
    assert at(c, 4.0).current is FL and at(c, 4.0).blend == 0.0  # no blending into Follow Lane
    # The paper's scale: Turn Distance 5 m, the turn at 100 m, its window from 95 m.
    big = cfg("interpolation", turn_distance=5.0)
    route = [ins(K.TURN_LEFT, 100.0, 110.0), ins(K.STOP, 200.0, 200.0)]
    assert at(big, 89.0, route=route, length=200.0).blend == 0.0
    assert at(big, 91.0, route=route, length=200.0).blend == pytest.approx(0.2)
    assert at(big, 92.5, route=route, length=200.0).blend == pytest.approx(0.5)
    assert at(big, 95.0, route=route, length=200.0).current is TL


def test_interpolation_distance_coefficient():
    c = cfg("interpolation", coefficient="interpolation_distance", interpolation_distance=1.0)
    # The turn's window starts at 2.4; the ramp is the D = 1.0 m before it: [1.4, 2.4].
    for s in (1.4, 1.65, 1.9, 2.3):
        assert at(c, s).blend == pytest.approx(1 - (2.4 - s) / 1.0)
    assert at(c, 1.3).blend == 0.0
    assert at(c, 2.4).current is TL and at(c, 2.4).blend == 0.0
    assert cmd(at(c, 1.9)).target_speed == pytest.approx(0.5 * 2.0 + 0.5 * 0.6)


def test_interpolation_distance_ramp_is_clipped_at_the_previous_behaviour():
    c = cfg("interpolation", coefficient="interpolation_distance", interpolation_distance=3.0)
    # The crossing's window starts at 6.4; 3 m before would be 3.4, inside the turn: clipped to 4.0.
    assert at(c, 4.0).current is FL and at(c, 4.0).blend == 0.0
    assert at(c, 5.2).blend == pytest.approx(0.5)  # rescaled over [4.0, 6.4]
    assert at(c, 3.5).current is TL and at(c, 3.5).blend == 0.0


def test_destination_cap_by_hand():
    c = cfg("basic")
    assert at(c, 2.0).destination_cap == pytest.approx(math.sqrt(2 * 1.0 * 8.0))  # 8 m to the goal
    assert at(c, 10.0).destination_cap == 0.0
    out = {FL: NetOutput(2.0, 0.0), TL: NetOutput(0.6, 0.0)}
    assert command(at(c, 9.9), out).target_speed <= math.sqrt(2 * 1.0 * 0.1) + 1e-12


def test_interpolation_into_stop_reaches_zero_at_the_goal():
    c = cfg("interpolation")  # Stop's window: the last 0.5 m, [9.5, 10]; its ramp the TD before it
    p = at(c, 9.2)
    assert p.current is FL and p.next is STOP and p.blend == pytest.approx(0.5)
    assert p.networks == {FL}  # Stop is not a network
    stop = 1.0  # Stop's speed 0.8 m before the goal: braking at 1 m/s^2, never above Transition's
    blended = 0.5 * 2.0 + 0.5 * stop
    # ... and never above the speed that still brakes to the goal at stop_decel (every strategy)
    assert p.destination_cap == pytest.approx(math.sqrt(2 * 1.0 * 0.8))
    assert cmd(p).target_speed == pytest.approx(min(blended, p.destination_cap))
    inside = at(c, 9.75)  # in its window Stop is in control, braking into the goal
    assert inside.current is STOP and cmd(inside).target_speed == pytest.approx(math.sqrt(2 * 1.0 * 0.25))
    assert cmd(at(c, 10.0)).target_speed == 0.0 and at(c, 10.0).current is STOP
    d_mode = cfg("interpolation", coefficient="interpolation_distance", interpolation_distance=1.0)
    assert at(d_mode, 9.0).blend == pytest.approx(0.5)  # the ramp of length D before Stop's window


def test_blend_steering_on_and_off():
    off = at(cfg("interpolation"), 2.1)
    on = at(cfg("interpolation", blend_steering=True), 2.1)
    assert off.blend == pytest.approx(0.5)
    assert cmd(off).steering_angle == OUT[FL].steering  # the current behaviour steers
    assert cmd(on).steering_angle == pytest.approx(0.5 * OUT[FL].steering + 0.5 * OUT[TL].steering)
    assert cmd(on).target_speed == cmd(off).target_speed
    assert off.networks == on.networks == {FL, TL}


def test_close_instructions_blend_from_the_crossing_into_the_turn():
    route = [ins(K.CROSS, 2.0, 3.0), ins(K.TURN_RIGHT, 3.3, 4.0), ins(K.STOP, 8.0, 8.0)]
    # the turn's window starts at the crossing's end, 3.0; its ramp is the Turn Distance before it
    p = at(cfg("interpolation"), 2.7, route=route, length=8.0)
    assert p.current is CC and p.next is TR and p.blend == pytest.approx(0.5)  # ramp [2.4, 3.0]
    assert p.networks == {CC, TR}
    assert at(cfg("interpolation"), 3.0, route=route, length=8.0).current is TR


# -- strategy 4: hybrid --------------------------------------------------------------------------

def test_hybrid_distance_to_transition_is_distance_to_next_minus_transition_distance():
    c = cfg("hybrid")
    # 2 m/s: Transition Distance 0.75, the turn window at 2.4, so the Transition starts at 1.65;
    # the ramp into it is the Turn Distance before that: c_T = 1 - (d_next - 0.75) / 0.6.
    for s in (1.05, 1.2, 1.35, 1.5, 1.6):
        d_next = 2.4 - s
        p = at(c, s, speed=2.0)
        assert p.current is FL and p.next is TRN
        assert p.blend == pytest.approx(interpolation_coefficient(d_next - 0.75, 0.6))
        assert p.networks == {FL}
    assert at(c, 1.35, speed=2.0).blend == pytest.approx(0.5)
    assert cmd(at(c, 1.35, speed=2.0)).target_speed == pytest.approx(0.5 * 2.0 + 0.5 * 1.0)
    assert at(c, 1.0, speed=2.0).blend == 0.0


def test_hybrid_transition_then_turn():
    c = cfg("hybrid")
    state = at(c, 1.1, speed=2.0).state  # latched at 0.75 m
    p = at(c, 1.75, speed=1.0, state=state)
    assert p.current is TRN and p.blend == 0.0 and cmd(p).target_speed == 1.0
    p = at(c, 2.1, speed=1.0, state=state)  # "the interpolation proceeds as normal": TD ramp [1.8, 2.4]
    assert p.current is TRN and p.next is TL and p.blend == pytest.approx(0.5)
    assert p.networks == {FL, TL}
    out = cmd(p)
    assert out.target_speed == pytest.approx(0.5 * 1.0 + 0.5 * 0.6)
    assert out.steering_angle == OUT[FL].steering  # Transition steers with Follow Lane
    on = at(cfg("hybrid", blend_steering=True), 2.1, speed=1.0, state=state)
    assert cmd(on).steering_angle == pytest.approx(0.5 * OUT[FL].steering + 0.5 * OUT[TL].steering)
    assert at(c, 2.4, speed=1.0, state=state).current is TL  # the turn's window: where basic switches


def test_hybrid_at_the_papers_scale_and_with_interpolation_distance():
    c = cfg("hybrid", turn_distance=5.0)
    route = [ins(K.TURN_LEFT, 100.0, 110.0), ins(K.STOP, 200.0, 200.0)]
    # 12 m/s: window 95, Transition from 90.5, ramp into it from 85.5.
    assert at(c, 85.5, 12.0, route, 200.0).blend == 0.0
    assert at(c, 88.0, 12.0, route, 200.0).blend == pytest.approx(0.5)
    assert at(c, 90.5, 12.0, route, 200.0).current is TRN
    d = cfg("hybrid", coefficient="interpolation_distance", interpolation_distance=0.5)
    # D = 0.5: ramp into Transition [1.15, 1.65]; ramp into the turn [1.9, 2.4].
    assert at(d, 1.4, speed=2.0).blend == pytest.approx(0.5) and at(d, 1.4, speed=2.0).next is TRN
    state = at(d, 1.2, speed=2.0).state
    p = at(d, 2.15, speed=1.0, state=state)
    assert p.current is TRN and p.next is TL and p.blend == pytest.approx(0.5)


# -- continuity of the interpolated speed ---------------------------------------------------------

@st.composite
def routes(draw):
    """Non-overlapping turns and crossings on a 5 cm grid, at least 5 cm apart, then the goal."""
    n = draw(st.integers(1, 5))
    s, out = draw(st.integers(0, 40)) * 0.05, []
    for _ in range(n):
        s += draw(st.integers(1, 40)) * 0.05
        length = draw(st.integers(1, 20)) * 0.05
        out.append(ins(draw(st.sampled_from([K.TURN_LEFT, K.TURN_RIGHT, K.CROSS])), s, s + length))
        s += length
    goal = s + draw(st.integers(1, 40)) * 0.05
    return out + [ins(K.STOP, goal, goal)], goal


@settings(max_examples=150, deadline=None)
@given(routes(), st.sampled_from(["interpolation", "hybrid"]),
       st.sampled_from(["turn_distance", "interpolation_distance"]),
       st.integers(4, 20), st.integers(2, 30), st.floats(0.5, 3.0),
       st.lists(st.floats(0.2, 3.0), min_size=4, max_size=4), st.booleans())
def test_interpolated_speed_is_continuous_except_leaving_a_turn(
        route_goal, strategy, mode, td, dist, speed, net_speeds, blend_steering):
    route, goal = route_goal
    c = SelectorConfig(strategy, turn_distance=td * 0.05, coefficient=mode,
                       interpolation_distance=dist * 0.05, blend_steering=blend_steering)
    outputs = {b: NetOutput(v, 0.1 * i) for i, (b, v) in enumerate(zip((FL, TL, TR, CC), net_speeds))}
    r = SelectorRoute.build(route, goal, c)
    stages = build_stages(r.windows, c, lambda j: c.transition_distance(speed))
    vehicle = VehicleState(speed)

    def v_at(s):
        p = plan(r, s, vehicle, c)
        assert 0.0 <= p.blend < 1.0 and 1 <= len(p.networks) <= 2
        return command(p, outputs)

    # Leaving a turn or crossing is a step (into Follow Lane, or a Transition that took all of it).
    exits = {w.s_end for w in r.windows if w.behavior is not FL}
    points = {x for st_ in stages for x in (st_.s_start, st_.ramp_start, st_.anchor)}
    eps = 1e-9
    for x in points:
        if 2 * eps < x < goal and all(abs(x - e) > 2 * eps for e in exits):
            before, after = v_at(x - eps), v_at(x + eps)
            assert after.target_speed == pytest.approx(before.target_speed, abs=1e-4), x
            if blend_steering:
                assert after.steering_angle == pytest.approx(before.steering_angle, abs=1e-4), x


# -- strategy 5: interface-aware ----------------------------------------------------------------

def test_interface_caps_the_speed_to_brake_into_the_band():
    c = cfg("interface")
    p = at(c, 1.4, speed=2.0)  # 1.0 m before the turn window at 2.4
    # Turn band top 1.2 - 0.1 margin = 1.1; lag allowance 2.0 * 0.25 = 0.5 m; comfort 1.0 m/s^2.
    assert p.speed_limit == pytest.approx(math.sqrt(1.1 ** 2 + 2 * 1.0 * 0.5))
    assert cmd(p).target_speed == pytest.approx(math.sqrt(2.21))
    assert p.networks == {FL} and p.current is FL
    assert at(c, 0.0, speed=0.5).speed_limit > 2.0  # far away: Follow Lane's own speed stands
    assert at(c, 2.2, speed=2.0).speed_limit == pytest.approx(1.1)  # inside the lag allowance
    assert at(c, 3.5).speed_limit is None  # next is Follow Lane: no band to brake into


def test_interface_hands_over_on_time_when_inside():
    plans = drive(cfg("interface"), [(2.38, VehicleState(1.05)), (2.41, VehicleState(1.05))])
    sw = plans[1].switch
    assert plans[1].current is TL and sw is not None
    assert (sw.from_behavior, sw.to_behavior, sw.reason, sw.interface_ok) == (FL, TL, "on_time", True)
    assert sw.strategy is Strategy.INTERFACE and sw.t == pytest.approx(0.02)


def test_interface_holds_while_outside_then_hands_over():
    points = [(2.38, VehicleState(1.5)), (2.42, VehicleState(1.45)), (2.46, VehicleState(1.3)),
              (2.50, VehicleState(1.15, heading_error=0.1, lateral_offset=0.02))]
    plans = drive(cfg("interface"), points)
    assert [p.current for p in plans] == [FL, FL, FL, TL]
    assert [p.holding for p in plans] == [False, True, True, False]
    assert plans[1].speed_limit == pytest.approx(1.1) and cmd(plans[1]).target_speed == pytest.approx(1.1)
    assert plans[1].networks == {FL}
    sw = plans[3].switch
    assert sw.reason == "after_hold" and sw.interface_ok and sw.held_cycles == 2
    assert sw.late_by == pytest.approx(0.1)
    assert (sw.speed, sw.heading_error, sw.lateral_offset) == (1.15, 0.1, 0.02)


def test_interface_holds_on_heading_and_lateral_offset_too():
    c = cfg("interface")
    held = drive(c, [(2.3, VehicleState(1.0)), (2.45, VehicleState(1.0, heading_error=-0.4))])
    assert held[1].current is FL and held[1].holding
    held = drive(c, [(2.3, VehicleState(1.0)), (2.45, VehicleState(1.0, lateral_offset=0.1))])
    assert held[1].current is FL and held[1].holding


def test_interface_hands_over_anyway_at_the_max_hold_distance():
    points = [(2.38, VehicleState(1.5))] + [(2.40 + 0.04 * i, VehicleState(1.5)) for i in range(7)]
    plans = drive(cfg("interface"), points)  # max_hold_distance 0.2: the window start + 0.2 = 2.6
    currents = [p.current for p in plans]
    assert currents == [FL, FL, FL, FL, FL, FL, TL, TL]
    sw = plans[6].switch
    assert sw.reason == "hold_limit" and not sw.interface_ok
    assert any("speed 1.500 > 1.2" in v for v in sw.violations)
    assert sw.late_by == pytest.approx(0.2)


def test_interface_hold_cycles_limit_and_route_limit():
    c = cfg("interface", max_hold_cycles=2)
    plans = drive(c, [(2.38, VehicleState(1.5)), (2.40, VehicleState(1.5)), (2.41, VehicleState(1.5)),
                      (2.42, VehicleState(1.5))])
    assert [p.current for p in plans] == [FL, FL, FL, TL] and plans[3].switch.reason == "hold_limit"
    # A hold allowance longer than the approach: the instruction at 3.0 forces the handover.
    c = cfg("interface", max_hold_distance=2.0)
    plans = drive(c, [(2.38, VehicleState(1.5)), (2.9, VehicleState(1.5)), (3.0, VehicleState(1.5))])
    assert [p.current for p in plans] == [FL, FL, TL] and plans[2].switch.reason == "route"


def test_interface_holds_a_turn_that_has_not_finished():
    # Leaving the turn at 4.0 with a heading error beyond Follow Lane's 0.5 rad: the turn keeps control.
    plans = drive(cfg("interface"), [(3.9, VehicleState(1.0)), (4.05, VehicleState(1.0, heading_error=0.7)),
                                     (4.1, VehicleState(1.0, heading_error=0.3))])
    assert [p.current for p in plans] == [TL, TL, FL]
    assert plans[1].networks == {TL}


# -- switch log ---------------------------------------------------------------------------------

def test_switch_log_of_a_basic_run():
    points = [(i * 0.05, VehicleState(2.0 if i <= 48 else 1.0)) for i in range(0, 205)]
    plans = drive(cfg("basic"), points)
    log = plans[-1].state.switches
    assert [(r.from_behavior, r.to_behavior) for r in log] == [
        (FL, TL), (TL, FL), (FL, CC), (CC, FL), (FL, STOP)]
    assert [round(r.s, 6) for r in log] == [2.4, 4.0, 6.4, 8.0, 9.5]
    first = log[0]
    assert first.speed == 2.0 and not first.interface_ok and first.reason == "window"
    assert first.t == pytest.approx(48 * 0.02) and first.strategy is Strategy.BASIC
    assert sum(p.switch is not None for p in plans) == 5
    d = first.to_dict()
    assert d["from"] == "FOLLOW_LANE" and d["to"] == "TURN_LEFT" and d["strategy"] == "basic"
    assert set(d) >= {"s", "t", "speed", "heading_error", "lateral_offset", "interface_ok", "violations"}


def test_switch_log_with_transition_and_no_switch_on_the_first_cycle():
    points = [(i * 0.05, VehicleState(2.0)) for i in range(0, 100)]
    log = drive(cfg("transition"), points)[-1].state.switches
    assert [(r.from_behavior, r.to_behavior) for r in log][:3] == [(FL, TRN), (TRN, TL), (TL, FL)]
    assert drive(cfg("basic"), [(2.5, VehicleState(1.0))])[0].switch is None


def test_step_runs_exactly_the_required_networks():
    asked = []

    def run(nets):
        asked.append(nets)
        return {b: OUT[b] for b in nets}

    sel = BehaviorSelector.for_instructions(ROUTE, LENGTH, cfg("interpolation"))
    out, p = sel.step(2.1, VehicleState(1.5), run, t=1.0)
    assert asked == [frozenset({FL, TL})] and out.blend == p.blend == pytest.approx(0.5)
    assert out.behavior is FL
    sel.step(2.5, VehicleState(1.0), run, t=1.02)
    assert asked[-1] == {TL} and [r.to_behavior for r in sel.switches] == [TL]
    sel.reset()
    assert sel.switches == () and sel.state == SelectorState()


def test_command_checks_outputs_and_clamps_speed():
    p = at(cfg("interpolation"), 2.7)
    with pytest.raises(ValueError, match="TURN_LEFT"):
        command(p, {FL: OUT[FL]})
    neg = command(at(cfg("basic"), 1.0), {FL: NetOutput(-0.3, 0.0)})
    assert neg.target_speed == 0.0


def test_route_must_match_the_config():
    r = SelectorRoute.build(ROUTE, LENGTH, cfg(turn_distance=0.6))
    with pytest.raises(ValueError, match="turn/stop distance"):
        plan(r, 1.0, VehicleState(1.0), cfg(turn_distance=0.8))
    with pytest.raises(ValueError):
        plan(r, math.nan, VehicleState(1.0), cfg())
    with pytest.raises(ValueError):
        SelectorRoute.build(ROUTE, 0.0, cfg())


def test_vehicle_state_from_progress():
    class Progress:
        heading_error, lateral_offset = 0.1, -0.02
    v = VehicleState.from_progress(Progress(), 1.5)
    assert (v.speed, v.heading_error, v.lateral_offset) == (1.5, 0.1, -0.02)


# -- config -------------------------------------------------------------------------------------

@pytest.mark.parametrize("kw, match", [
    (dict(strategy="fast"), "strategy"),
    (dict(turn_distance=0.0), "turn_distance"),
    (dict(turn_distance=-1.0), "turn_distance"),
    (dict(turn_distance=math.nan), "turn_distance"),
    (dict(turn_distance=True), "turn_distance"),
    (dict(transition_speed=0.0), "transition_speed"),
    (dict(transition_factor=-0.1), "transition_factor"),
    (dict(stop_distance=-0.1), "stop_distance"),
    (dict(coefficient="linear"), "coefficient"),
    (dict(coefficient="interpolation_distance"), "interpolation_distance"),
    (dict(interpolation_distance=0.0), "interpolation_distance"),
    (dict(stop_decel=0.0), "stop_decel"),
    (dict(transition_before=["FOLLOW_LANE"]), "transition_before"),
    (dict(transition_before=["SPIN"]), "unknown behaviour"),
    (dict(transition_before="TURN_LEFT"), "list"),
    (dict(blend_steering="yes"), "blend_steering"),
    (dict(max_hold_cycles=-1), "max_hold_cycles"),
    (dict(max_hold_cycles=1.5), "max_hold_cycles"),
    (dict(comfort_decel=0.0), "comfort_decel"),
    (dict(interfaces={"TURN_LEFT": {"speed_max": 1}}), "EntryInterface"),
])
def test_config_validation(kw, match):
    args = {"strategy": "basic", "turn_distance": 0.6, **kw}
    with pytest.raises(ConfigError, match=match):
        SelectorConfig(**args)


def test_config_defaults_and_round_trip():
    c = cfg("hybrid")
    assert c.strategy is Strategy.HYBRID and c.transition_speed == 1.0
    assert c.transition_factor == pytest.approx(3 / 8) and not c.blend_steering
    assert c.transition_before == {TL, TR} and c.stop_speed == 0.0
    assert SelectorConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ConfigError, match="unknown"):
        SelectorConfig.from_dict({"strategy": "basic", "turn_distance": 0.6, "turn_dist": 1})
    with pytest.raises(ConfigError, match="turn_distance"):
        SelectorConfig.from_dict({"strategy": "basic"})
    custom = SelectorConfig("interface", 0.6, interfaces={TL: EntryInterface(0.0, 0.9)})
    assert custom.interfaces[TL].speed_max == 0.9 and custom.interfaces[TR] == default_interfaces()[TR]


# -- entry interfaces --------------------------------------------------------------------------

def test_entry_interface_bounds():
    i = EntryInterface(0.3, 1.2, 0.25, 0.06)
    assert i.holds(VehicleState(1.0, 0.2, -0.05))
    assert i.violations(VehicleState(0.2)) == ("speed 0.200 < 0.3 m/s",)
    assert len(i.violations(VehicleState(1.3, -0.3, 0.07))) == 3
    assert i.target_speed(0.1) == pytest.approx(1.1)
    assert EntryInterface(1.0, 1.1).target_speed(0.1) == pytest.approx(1.05)  # half the band at most
    assert math.isinf(EntryInterface().target_speed(0.1))
    with pytest.raises(ValueError, match="empty"):
        EntryInterface(1.5, 1.0)
    with pytest.raises(ValueError):
        EntryInterface(heading_error_max=-1.0)


def test_entry_interfaces_from_manifest():
    one = EntryInterface.from_manifest({"speed_band": [0.2, 1.1], "heading_error_max": 0.3})
    assert (one.speed_min, one.speed_max, one.heading_error_max) == (0.2, 1.1, 0.3)
    assert math.isinf(one.lateral_offset_max)
    assert EntryInterface.from_manifest({"speed_max": 1.0}, TL).lateral_offset_max == 0.06
    table = interfaces_from_manifest({"turn_left": {"speed_max": 0.9, "lateral_offset_max": None}})
    assert table[TL].speed_max == 0.9 and math.isinf(table[TL].lateral_offset_max)
    assert table[TR] == default_interfaces()[TR]
    with pytest.raises(ValueError, match="unknown entry interface key"):
        EntryInterface.from_manifest({"speed_maximum": 1.0})
    with pytest.raises(ValueError, match="unknown behaviour"):
        interfaces_from_manifest({"reverse": {}})
    assert EntryInterface().to_dict()["speed_max"] is None
    whole = interfaces_from_networks_manifest({"turn_distance": 0.6, "networks": {
        "turn_right": {"file": "turn_right.safetensors", "entry_interface": {"speed_band": [0.1, 1.0]}},
        "follow_lane": {"file": "follow_lane.safetensors"}}})
    assert (whole[TR].speed_min, whole[TR].speed_max) == (0.1, 1.0) and whole[FL] == default_interfaces()[FL]
    with pytest.raises(ValueError, match="networks"):
        interfaces_from_networks_manifest({"turn_distance": 0.6})
    # nets.train writes percentiles of the training data; they become bounds (by hand)
    q = lambda lo, hi: {"p5": lo, "p50": 0.0, "p95": hi}  # noqa: E731
    stats = {"entry": {"speed": q(0.7, 1.9), "heading_error": q(-0.15, 0.2), "lateral_offset": q(-0.05, 0.04)},
             "window": {"speed": q(0.9, 1.4)}}
    got = interfaces_from_networks_manifest({"networks": {"turn_right": {"entry_interface": stats},
                                                          "follow_lane": {"entry_interface": stats}}})
    assert (got[TR].speed_min, got[TR].speed_max) == (0.0, 1.4)
    assert (got[TR].heading_error_max, got[TR].lateral_offset_max) == (0.2, 0.05)
    assert math.isinf(got[FL].speed_max)
    c = SelectorConfig.from_dict({"strategy": "interface", "turn_distance": 0.6,
                                  "interfaces": {"TURN_RIGHT": {"speed_band": [0.0, 0.8]}}})
    assert c.interfaces[TR].speed_max == 0.8


# -- closed loop on a point-mass car (speed follows the command under the ECU's rate limits) ------

def run_kinematic(config, route=ROUTE, length=LENGTH, dt=0.02, accel=2.0, decel=3.0, steps=3000,
                  disturb=lambda s: (0.0, 0.0)):
    sel = BehaviorSelector.for_instructions(route, length, config)
    s, v, trace = 0.0, 0.0, []
    for i in range(steps):
        heading, lateral = disturb(s)
        out, p = sel.step(s, VehicleState(v, heading, lateral), lambda n: {b: OUT[b] for b in n}, t=i * dt)
        trace.append((s, v, out, p))
        target = out.target_speed
        v = min(v + accel * dt, target) if target > v else max(v - decel * dt, target)
        s = min(s + v * dt, length)
        if s >= length - 1e-3 and v < 0.05:
            break
    trace.append((s, v, None, sel.plan(s, VehicleState(v))))
    return sel, trace


@pytest.mark.parametrize("strategy", [s.value for s in Strategy])
def test_every_strategy_reaches_the_goal_and_stops(strategy):
    sel, trace = run_kinematic(cfg(strategy))
    s, v, out, p = trace[-1]
    assert s >= LENGTH - 0.15 and v < 0.05
    assert p.current is STOP
    assert all(len(p.networks) <= 2 for *_, p in trace)
    if strategy in ("basic", "transition", "interface"):
        assert all(len(p.networks) == 1 for *_, p in trace)


@pytest.mark.parametrize("strategy", [s.value for s in Strategy])
def test_stop_steers_from_its_window_after_a_turn_close_to_the_goal(strategy):
    """A turn that ends where the Stop window begins: past the turn, Stop (Follow Lane's
    steering) is in control in every strategy; the turn network never steers the straight after
    it (it did in the interpolating ones while Stop's anchor was the goal)."""
    route = [ins(K.TURN_LEFT, 3.0, 4.0), ins(K.STOP, 5.0, 5.0)]
    config = cfg(strategy, stop_distance=1.0)
    for s in (4.0, 4.2, 4.6, 4.95):
        p = at(config, s, route=route, length=5.0)
        assert p.current is STOP, (s, p.current)
        assert cmd(p).steering_angle == OUT[FL].steering
    inside = at(config, 3.5, route=route, length=5.0)  # in the turn: the turn network steers
    assert inside.current is TL and cmd(inside).steering_angle == OUT[TL].steering


def test_transition_never_flickers_back_to_follow_lane():
    for strategy in ("transition", "hybrid"):
        sel, _ = run_kinematic(cfg(strategy))
        pairs = [(r.from_behavior, r.to_behavior) for r in sel.switches]
        assert (TRN, FL) not in pairs and pairs.count((FL, TRN)) == 1, strategy


def test_interface_strategy_brakes_into_every_band_on_time():
    sel, trace = run_kinematic(cfg("interface"))
    into = [r for r in sel.switches if r.to_behavior is not FL]
    assert [r.to_behavior for r in into] == [TL, CC, STOP]
    assert all(r.interface_ok and r.reason == "on_time" for r in into), into
    assert not any(p.holding for *_, p in trace)
    for _, _, out, p in trace:
        if out is not None and p.speed_limit is not None:
            assert out.target_speed <= p.speed_limit + 1e-12
    # The paper's strategies hand over at Follow Lane's speed: outside the turn's band.
    basic, _ = run_kinematic(cfg("basic"))
    assert not basic.switches[0].interface_ok and basic.switches[0].to_behavior is TL


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 0.6), st.floats(0.0, 0.15), st.floats(2.0, 3.0), st.floats(0.0, 0.5),
       st.integers(0, 60))
def test_interface_never_hands_over_outside_unless_forced(heading, lateral, where, hold, cycles):
    """A heading/lateral disturbance around the turn window: every switch is inside the
    interface, or forced by the hold limits or the route, and never later than they allow."""
    config = cfg("interface", max_hold_distance=hold, max_hold_cycles=cycles)
    disturb = lambda s: (heading, lateral) if where - 0.4 <= s <= where + 0.3 else (0.0, 0.0)
    sel, trace = run_kinematic(config, disturb=disturb)
    for r in sel.switches:
        assert r.interface_ok or r.reason in ("hold_limit", "route"), r
        assert r.late_by <= hold + 2.0 * 0.02 + 1e-9, r  # one cycle's travel at most past the limit
    for *_, p in trace:
        assert len(p.networks) == 1
    assert trace[-1][0] >= LENGTH - 0.15


def test_interface_ignores_tracker_jitter_but_follows_a_real_reverse():
    plans = drive(cfg("interface"), [(2.3, VehicleState(1.0)), (2.41, VehicleState(1.0)),
                                     (2.399, VehicleState(1.0)), (2.42, VehicleState(1.0)),
                                     (2.2, VehicleState(0.2))])
    assert [p.current for p in plans] == [FL, TL, TL, TL, FL]
    assert [r.reason for r in plans[-1].state.switches] == ["on_time", "reverse"]
