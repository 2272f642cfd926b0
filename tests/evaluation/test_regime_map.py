"""The regime map: the kinematic boundary by hand, its cells from rows, the command line's bad
input, and a 2 x 2 map on one route with two strategies, run in this process."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import warnings

import pytest

import bench.evaluation.campaign as campaign
from bench.evaluation.regime_map import (RegimeFacts, braking_needed, distance_available, grid_arms, regime_facts,
                                         summarise_map, write_map)

ROBUST = RegimeFacts("robust", "robust", 2.0, 1.0, 0.6, "test")


@pytest.mark.parametrize("strategy, td, distance, braking", [
    ("basic", 0.6, 0.6, 2.5),  # (2^2 - 1^2) / (2 x 0.6)
    ("interface", 0.6, 0.6, 2.5),
    ("transition", 0.6, 1.35, 3 / 2.7),  # 0.6 + 3 x 2.0 / 8
    ("interpolation", 0.6, 1.2, 1.25),  # 2 x 0.6
    ("hybrid", 0.6, 1.95, 3 / 3.9),  # 2 x 0.6 + 0.75
    ("basic", 0.3, 0.3, 5.0),
    ("interpolation", 1.2, 2.4, 0.625),
])
def test_boundary_of_the_robust_preset_by_hand(strategy, td, distance, braking):
    assert distance_available(strategy, td, 2.0) == pytest.approx(distance)
    assert braking_needed(strategy, td, 2.0, 1.0) == pytest.approx(braking)


def test_boundary_of_the_paper_preset_by_hand():
    # v_c = 2.3: v_c^2 - v_t^2 = 4.29; the Transition Distance 3 x 2.3 / 8 = 0.8625 m
    assert braking_needed("basic", 0.3, 2.3, 1.0) == pytest.approx(7.15)
    assert braking_needed("transition", 0.3, 2.3, 1.0) == pytest.approx(4.29 / 2.325)
    assert braking_needed("hybrid", 0.45, 2.3, 1.0) == pytest.approx(4.29 / (2 * 1.7625))


def test_presets_known_without_the_regime_module_or_from_it():
    for name, cruise in (("robust", 2.0), ("paper", 2.3)):
        facts = regime_facts(name)
        assert (facts.name, facts.cruise_speed, facts.turn_speed, facts.train_turn_distance) == (name, cruise, 1.0, 0.6)


def _row(strategy, decel, td, success=True, clean=True, error="", mse=0.1):
    return {"regime": "robust", "strategy": strategy, "ecu_max_decel": decel, "turn_distance": td,
            "success": success, "clean": clean, "error": error, "mean_squared_speed_error": mse,
            "time_to_destination": 10.0 if success else None}


def test_cells_count_runs_and_keep_errors_and_empty_cells_apart():
    grid = {"presets": ["robust"], "braking": [2.0, 3.0], "turn_distances": [0.3, 0.6], "strategies": ["basic"],
            "layouts": ["loop@default"], "routes": 1, "routes_per_cell": 3}
    rows = [_row("basic", 3.0, 0.6, mse=0.1), _row("basic", 3.0, 0.6, clean=False, mse=0.3),
            _row("basic", 3.0, 0.6, success=False, clean=False, error="RuntimeError: boom", mse=None),
            _row("basic", "2.0", "0.3", success="False", clean="False", mse="0.5")]  # as results.csv holds them
    cells = {(c["ecu_max_decel"], c["turn_distance"]): c
             for c in summarise_map(rows, grid, {"robust": ROBUST})["presets"]["robust"]["strategies"]["basic"]}
    ok = cells[(3.0, 0.6)]
    assert (ok["planned"], ok["runs"], ok["errors"], ok["success"], ok["clean"]) == (3, 2, 1, 2, 1)
    assert ok["success_rate"] == 1.0 and ok["clean_rate"] == 0.5 and ok["mse_speed"] == pytest.approx(0.2)
    assert ok["success_ci95"] == [0.342, 1.0]  # Wilson 2/2
    assert ok["braking_needed"] == pytest.approx(2.5) and ok["kinematically_possible"] is True
    failed = cells[(2.0, 0.3)]
    assert (failed["runs"], failed["success"], failed["success_rate"], failed["time_s"]) == (1, 0, 0.0, None)
    assert failed["kinematically_possible"] is False  # 2 < 5 m/s^2
    empty = cells[(2.0, 0.6)]
    assert (empty["runs"], empty["success_rate"], empty["clean_rate"], empty["mse_speed"]) == (0, None, None, None)


def test_figures_of_a_map_with_empty_and_errored_cells(tmp_path):
    grid = {"presets": ["robust"], "braking": [3.0], "turn_distances": [0.3, 0.6], "strategies": ["transition"],
            "layouts": ["loop@default"], "routes": 1, "routes_per_cell": 2}
    rows = [_row("transition", 3.0, 0.6), _row("transition", 3.0, 0.6, success=False, error="RuntimeError: boom")]
    written = write_map(tmp_path, summarise_map(rows, grid, {"robust": ROBUST}))
    assert [p.name for p in written] == ["regime_map.json", "regime_map.csv", "regime_map_robust_success.png",
                                         "regime_map_robust_clean.png", "regime_map_robust_speed_error.png"]
    assert all(p.stat().st_size > 0 for p in written)


def test_figures_of_turn_distances_whose_outer_edge_is_zero_warn_nothing(tmp_path):
    # Turn Distances 0.3 and 0.9: the cells' outer edge is at TD 0, where basic's boundary
    # (D = TD) divided by zero: a RuntimeWarning on the regime map's output, once per figure.
    grid = {"presets": ["robust"], "braking": [1.0, 3.0], "turn_distances": [0.3, 0.9], "strategies": ["basic"],
            "layouts": ["loop@default"], "routes": 1, "routes_per_cell": 1}
    rows = [_row("basic", b, td) for b in (1.0, 3.0) for td in (0.3, 0.9)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        written = write_map(tmp_path, summarise_map(rows, grid, {"robust": ROBUST}))
    assert all(p.stat().st_size > 0 for p in written)


def test_grid_arms_set_the_three_knobs():
    arms = grid_arms(["robust", "paper"], [1.5, 3.0], [0.6], ["basic", "hybrid"])
    assert len(arms) == 8 and len({a.name for a in arms}) == 8
    assert arms[0].settings == {"regime": "robust", "ecu_max_decel": 1.5, "turn_distance": 0.6}
    assert [str(a.strategy) for a in arms[:2]] == ["basic", "hybrid"]


@pytest.mark.parametrize("args, says", [
    (["--braking", "0"], "--braking must be a finite number in (0, 20] m/s^2"),
    (["--braking", "30"], "--braking must be a finite number in (0, 20] m/s^2"),  # the ECU's range: it failed later
    (["--turn-distances", "0.3,x"], "--turn-distances must be a comma-separated list of numbers"),
    (["--ablations"], "--regime-map takes its regimes from --presets and has no --ablations"),
    (["--replot"], "holds no regime map to redraw"),
    (["--strategies", "basic,fast"], "--strategies: unknown fast (known: basic,"),
    (["--layouts", "nosuch"], "--layouts: nosuch: no such layout file"),
    (["--workers", "100000"], "--workers must be 0.."),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, says):
    done = subprocess.run([sys.executable, "-m", "bench", "eval", "--regime-map", "--out", str(tmp_path / "map"),
                           *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done
    assert len(done.stderr.strip().splitlines()) == 1 and says in done.stderr and "Traceback" not in done.stderr


@pytest.mark.slow
def test_a_2x2_map_on_one_route_with_two_strategies(tmp_path):
    out = tmp_path / "map"
    code = campaign.main(["--regime-map", "--presets", "robust", "--braking", "3,2", "--turn-distances", "0.3,0.6",
                          "--layouts", "loop@default", "--strategies", "basic,interpolation", "--ecu", "inprocess",
                          "--workers", "0", "--time-limit", "60", "--out", str(out)])
    assert code == 0
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and all(r["error"] == "" for r in rows), rows
    assert {(r["strategy"], float(r["ecu_max_decel"]), float(r["turn_distance"])) for r in rows} == {
        (s, b, td) for s in ("basic", "interpolation") for b in (2.0, 3.0) for td in (0.3, 0.6)}
    result = json.loads((out / "regime_map.json").read_text())
    assert result["grid"]["braking"] == [2.0, 3.0] and result["runs"] == result["of"] == 8
    robust = result["presets"]["robust"]
    assert (robust["cruise_speed"], robust["turn_speed"], robust["train_turn_distance"]) == (2.0, 1.0, 0.6)
    for strategy, needed in (("basic", {0.3: 5.0, 0.6: 2.5}), ("interpolation", {0.3: 2.5, 0.6: 1.25})):
        cells = robust["strategies"][strategy]
        assert len(cells) == 4
        for c in cells:
            assert (c["planned"], c["runs"], c["errors"]) == (1, 1, 0)
            assert c["success"] in (0, 1) and c["clean"] <= c["success"] and c["mse_speed"] > 0
            assert c["braking_needed"] == pytest.approx(needed[c["turn_distance"]])
            assert c["kinematically_possible"] is (c["ecu_max_decel"] >= needed[c["turn_distance"]])
    with (out / "regime_map.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 8
    for quantity in ("success", "clean", "speed_error"):
        png = out / f"regime_map_robust_{quantity}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    redrawn = campaign.main(["--regime-map", "--replot", "--out", str(out)])
    assert redrawn == 0 and json.loads((out / "regime_map.json").read_text()) == result
