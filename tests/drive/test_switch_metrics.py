"""Success a user would accept, the speed error after the launch and every switch measured, on a
hand-made series whose numbers are worked out by hand below."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.drive import figures
from bench.drive.metrics import (DEFAULT_GRIP, Event, EventKind, RunOutcome, launch_end_index, lateral_acceleration,
                                 outcome_counts, outcome_of, run_outcome, summarise, switch_metrics, switch_summary)
from bench.drive.run_folder import RunFolder, run_grip, run_interfaces
from selector.behaviors import Behavior
from selector.interface import EntryInterface
from vehicle_urdf.car_spec import G

G_GRIP = DEFAULT_GRIP * G  # the tyres' limit at the default grip, m/s^2
INTERFACES = {Behavior.TURN_RIGHT: EntryInterface(0.0, 0.8, 0.25, 0.06),
              Behavior.FOLLOW_LANE: EntryInterface(0.0, math.inf, 0.5, 0.15)}


def synthetic() -> dict[str, np.ndarray]:
    """31 rows, 0.1 s apart. Rows 0-4 the launch (row 0 standing at a command of 0: not "reached",
    the car has not moved; rows 1-4 0.4 m/s short, squared 0.16 each), row 5 reaches the command
    (the launch's end). Row 7: Follow Lane -> Turn Right at 1.0 m/s with 8 cm offset, against a
    Turn Right interface of <= 0.8 m/s, <= 6 cm (breaks both); squared errors 0.36, 0.16, 0.04, 0, 0
    over rows 7-11; the yaw turns at -1 rad/s over rows 7-12. Row 12: Turn Right -> Follow Lane at
    0.4 m/s (a clean exit), squared 0.04 at rows 12 and 20, and 1.0 at row 27 (t = 2.7 s, just
    outside the 1.5 s window that starts at 1.2 s)."""
    n = 31
    t = np.round(np.arange(n) * 0.1, 10)
    v = np.array([0.0, 0.0, 0.2, 0.4, 0.6, 1.0, 1.0, 1.0, 0.8, 0.6, 0.4, 0.4] + [0.4] + [0.6] * 18)
    vt = np.array([0.0, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0, 0.4, 0.4, 0.4, 0.4, 0.4] + [0.6] + [0.6] * 18)
    vt[20], vt[27] = 0.8, 1.6
    behavior = np.array(["FOLLOW_LANE"] * 7 + ["TURN_RIGHT"] * 5 + ["FOLLOW_LANE"] * 19, dtype="<U16")
    yaw = np.zeros(n)
    yaw[7:13] = -0.1 * np.arange(1, 7)
    yaw[13:] = -0.6
    heading = np.zeros(n)
    heading[7], heading[12] = 0.1, 0.05
    lateral = np.zeros(n)
    lateral[7:13] = [0.08, 0.09, 0.05, 0.02, 0.02, 0.01]
    lateral[25] = -0.03
    return {"t": t, "speed": v, "target_speed": vt, "behavior": behavior, "yaw": yaw, "heading_error": heading,
            "lateral_offset": lateral, "s": np.cumsum(v) * 0.1, "progress": np.linspace(0, 1, n)}


def test_outcome_clean_success_failed():
    assert run_outcome(True, 0) is RunOutcome.CLEAN
    assert run_outcome(True, 3) is RunOutcome.SUCCESS
    assert run_outcome(False, 0) is RunOutcome.FAILED
    # a campaign row from results.csv holds strings; a summary from before `result` has none
    rows = [{"result": "clean"}, {"success": "True", "lane_departures": "2"}, {"success": "False"},
            {"success": True, "lane_departures": 0}]
    assert [outcome_of(r) for r in rows] == [RunOutcome.CLEAN, RunOutcome.SUCCESS, RunOutcome.FAILED, RunOutcome.CLEAN]
    assert outcome_counts(rows) == {"runs": 4, "success": 3, "clean": 2, "failed": 1}


def test_summary_has_result_clean_and_the_error_after_the_launch():
    s = synthetic()
    arrived = Event(3.0, EventKind.DESTINATION, 5.0)
    clean = summarise(s, [arrived], 5.0)
    assert clean.success and clean.clean and clean.result == "clean"
    departed = summarise(s, [Event(0.8, EventKind.LANE_DEPARTURE, 1.0), arrived], 5.0)
    assert departed.success and not departed.clean and departed.result == "success"
    failed = summarise(s, [Event(0.8, EventKind.LEFT_ROAD, 1.0)], 5.0)
    assert not failed.success and failed.result == "failed" and failed.reason == "left the road"
    # squared errors: 4 x 0.16 in the launch, then 0.36 + 0.16 + 0.04 + 0.04 + 0.04 + 1.0 = 1.64
    assert clean.mean_squared_speed_error == pytest.approx(2.28 / 31)
    assert clean.launch_end_t == pytest.approx(0.5)
    assert clean.mse_after_launch == pytest.approx(1.64 / 26)  # rows 5..30
    assert clean.launch_share == pytest.approx(0.64 / 2.28)
    assert json.loads(json.dumps(clean.to_dict()))["result"] == "clean"


def test_the_launch_ends_only_once_the_car_has_moved():
    assert launch_end_index([0.0, 0.4, 0.6, 0.7], [0.0, 0.0, 0.3, 0.68]) == 3  # row 0: within 0.05, standing
    assert launch_end_index([0.4, 0.6], [0.0, 0.2]) is None  # never reached
    s = synthetic()
    s["target_speed"] = s["speed"] + 0.3  # never within 0.05 of the command
    assert summarise(s, [], 5.0).mse_after_launch is None and summarise(s, [], 5.0).launch_share is None


def test_lateral_acceleration_is_speed_times_yaw_rate():
    a = lateral_acceleration(synthetic())
    # central differences: row 6 (-0.1 - 0) / 0.2 = -0.5 rad/s, rows 7-11 -1 rad/s, row 12 -0.5, row 13 0
    assert a[6] == pytest.approx(1.0 * -0.5) and a[7] == pytest.approx(-1.0) and a[8] == pytest.approx(-0.8)
    assert a[12] == pytest.approx(0.4 * -0.5) and a[13] == pytest.approx(0.0) and a[0] == 0.0


def test_every_switch_measured_by_hand():
    entry, exit_ = switch_metrics(synthetic(), interfaces=INTERFACES)
    assert (entry.from_behavior, entry.to_behavior, entry.t) == ("FOLLOW_LANE", "TURN_RIGHT", pytest.approx(0.7))
    assert (entry.speed, entry.heading_error, entry.lateral_offset) == (1.0, 0.1, 0.08)
    assert entry.interface_ok is False and len(entry.violations) == 2
    assert entry.verdict == "speed 1.000 > 0.8 m/s; |lateral offset| 0.080 > 0.06 m"
    assert entry.interface == {"speed_min": 0.0, "speed_max": 0.8, "heading_error_max": 0.25,
                               "lateral_offset_max": 0.06}
    # window: rows 7-11, up to the next switch at 1.2 s (0.5 s < 1.5 s)
    assert entry.window_s == pytest.approx(0.5) and entry.in_control_s == pytest.approx(0.5)
    assert entry.peak_sq_error == pytest.approx(0.36)
    assert entry.integrated_sq_error == pytest.approx((0.36 + 0.16 + 0.04) * 0.1)
    assert entry.peak_lateral_accel == pytest.approx(1.0)  # row 7: 1.0 m/s x 1 rad/s
    assert entry.grip_use == pytest.approx(1.0 / G_GRIP)
    assert entry.peak_lateral_offset == pytest.approx(0.09)
    # the clean exit: the window is 1.5 s (rows 12-26), so row 27's 1.0 is outside it
    assert exit_.verdict == "ok" and exit_.interface_ok is True and exit_.interface["speed_max"] is None
    assert exit_.window_s == pytest.approx(1.5) and exit_.in_control_s == pytest.approx(1.9)  # to 3.0 + 0.1 s
    assert exit_.peak_sq_error == pytest.approx(0.04)
    assert exit_.integrated_sq_error == pytest.approx(0.08 * 0.1)
    assert exit_.grip_use == pytest.approx(0.2 / G_GRIP)  # row 12: 0.4 m/s x 0.5 rad/s
    assert exit_.peak_lateral_offset == pytest.approx(0.03)  # row 25, while Follow Lane is in control
    figures = switch_summary([entry, exit_], synthetic(), DEFAULT_GRIP)
    assert figures["peak_switch_sq_error"] == pytest.approx(0.36) and figures["grip"] == DEFAULT_GRIP
    assert figures["grip_use_max"] == pytest.approx(1.0 / G_GRIP) and figures["switch_window_s"] == 1.5


def test_the_switch_log_pairs_with_the_series_and_judges_without_interfaces():
    log = [{"from": "FOLLOW_LANE", "to": "TURN_RIGHT", "t": 0.65, "s": 0.5, "speed": 1.0, "heading_error": 0.1,
            "lateral_offset": 0.08, "interface_ok": False, "violations": ["speed 1.000 > 0.8 m/s"],
            "reason": "window", "held_cycles": 0},
           {"from": "TURN_RIGHT", "to": "FOLLOW_LANE", "t": 1.15, "s": 1.0, "speed": 0.4, "heading_error": 0.05,
            "lateral_offset": 0.01, "interface_ok": True, "violations": [], "reason": "window", "held_cycles": 0},
           {"from": "FOLLOW_LANE", "to": "STOP", "t": 3.1, "s": 2.0, "speed": 0.6, "heading_error": 0.0,
            "lateral_offset": 0.0, "interface_ok": True, "violations": [], "reason": "window", "held_cycles": 0}]
    entry, exit_, stop = switch_metrics(synthetic(), log)
    assert entry.verdict == "speed 1.000 > 0.8 m/s" and entry.interface is None  # the log's own verdict
    assert entry.t == pytest.approx(0.7) and entry.peak_sq_error == pytest.approx(0.36)
    d = entry.to_dict()
    assert d["frame_t"] == 0.65 and d["t"] == pytest.approx(0.7) and d["reason"] == "window"
    assert d["broken"] == ["speed"] and json.loads(json.dumps(d)) == d
    assert exit_.verdict == "ok" and exit_.peak_sq_error == pytest.approx(0.04)
    # logged on the run's last cycle, no row in the series: the log's entry state, no error figures
    assert stop.to_behavior == "STOP" and stop.peak_sq_error is None and stop.speed == 0.6
    unknown = switch_metrics(synthetic())[0]
    assert unknown.interface_ok is None and unknown.verdict == "unknown"


def test_the_run_folder_reads_interfaces_and_grip_from_config_json(tmp_path):
    config = {"regime": {"grip": 0.9},
              "selector": {"interfaces": {"TURN_RIGHT": {"speed_min": 0.0, "speed_max": 0.8, "heading_error_max": 0.25,
                                                         "lateral_offset_max": 0.06},
                                          "FOLLOW_LANE": {"speed_min": 0.0, "speed_max": None,
                                                          "heading_error_max": 0.5, "lateral_offset_max": 0.15}}}}
    assert run_grip(config) == 0.9 and run_grip({}) == DEFAULT_GRIP == 0.6
    assert run_interfaces(config)[Behavior.TURN_RIGHT] == INTERFACES[Behavior.TURN_RIGHT]
    assert run_interfaces({}) is None
    (tmp_path / "config.json").write_text(json.dumps(config))
    switches, figures = RunFolder(tmp_path).measure_switches(synthetic(), None)
    assert figures["grip"] == 0.9 and switches[0].grip_use == pytest.approx(1.0 / (0.9 * G))
    assert switches[0].interface_ok is False and switches[1].interface_ok is True


def test_the_closeups_are_where_the_paper_puts_them(tmp_path, monkeypatch):
    drawn, close = [], figures.plt.close
    monkeypatch.setattr(figures.plt, "close", drawn.append)  # keep the figures to look at them
    s = synthetic()
    assert figures.spike_closeup_figure(s, tmp_path / "spike.png", "run").is_file()
    # the largest error after the launch (it ends at 0.5 s) is row 27's 1.0 at 2.7 s, not the launch's
    assert "at 2.70 s" in drawn[-1].axes[0].get_title()
    assert figures.stretch_closeup_figure(s, tmp_path / "none.png", "run") is None  # no crossing in this run
    s["behavior"][14:18] = "CROSS_CROSSING"  # 1.4 to 1.7 s
    assert figures.stretch_closeup_figure(s, tmp_path / "stretch.png", "run").is_file()
    ax = drawn[-1].axes[0]
    assert "turn right at 0.70 s and cross crossing at 1.40 s" in ax.get_title()
    # one second either side of both stretches, as far as the run goes (it starts at 0)
    assert ax.get_xlim() == pytest.approx((0.0, 2.7))
    s["target_speed"] = s["speed"] + 0.3
    assert figures.spike_closeup_figure(s, tmp_path / "x.png", "run") is None  # never reached its command
    for fig in drawn:
        close(fig)
