"""The evaluation campaign: its routes, its statistics, and a tiny campaign through worker processes."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path
import json

import pytest

from bench.evaluation.campaign import Arm, ablation_arms, campaign_layout, is_clean, plan_tasks, run_campaign
from bench.evaluation.tables import format_table, summarise_results, wilson
from selector.config_checks import ConfigError
from track_tiles.layout import parse_layout

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("spec", ["paper", "city", "random:10001"])
def test_campaign_layouts_are_valid_and_seeded(spec):
    text = campaign_layout(spec, 10, seed=3)
    layout = parse_layout(text, source=spec)
    assert sorted(layout.routes) == sorted(f"r{i}" for i in range(10))
    assert campaign_layout(spec, 10, seed=3) == text
    assert campaign_layout(spec, 10, seed=4) != text


def test_campaign_layouts_of_a_grid_as_a_yaml_list_and_of_no_straight_mat(tmp_path):
    """A layout whose `tiles` is a YAML list of rows (the format allows it) gets its campaign copy
    (it raised AttributeError); one with no straight mat is refused with one line (IndexError)."""
    listed = tmp_path / "listed.yaml"
    listed.write_text("name: listed\ntiles:\n  - C:0   S:0  S:0  S:0  S:0 S:0 C:270\n  - S:90  .    .    .    .   .   S:90\n"
                      "  - C:90  S:0  G:0  S:0  S:0 S:0 C:180\n")
    layout = parse_layout(campaign_layout(str(listed), 2, seed=1), source="copy")
    assert sorted(layout.routes) == ["r0", "r1"] and (layout.rows, layout.cols) == (3, 7)
    curves = tmp_path / "curves.yaml"
    curves.write_text("name: curves\ntiles: |\n  C:0 C:270\n  C:90 C:180\n")
    with pytest.raises(ConfigError, match="no straight mat for a route"):
        campaign_layout(str(curves), 2, seed=1)


def test_wilson_interval_known_values():
    lo, hi = wilson(20, 20)
    assert lo == pytest.approx(0.8389, abs=1e-4) and hi == 1.0
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)


def test_summaries_per_arm_and_layout():
    rows = [{"arm": "basic", "layout": "a", "success": "True", "clean": "True", "mean_squared_speed_error": 0.1,
             "time_to_destination": 10.0, "rms_lateral_offset": 0.01, "error": ""},
            {"arm": "basic", "layout": "a", "success": "False", "clean": "False", "mean_squared_speed_error": 0.3,
             "time_to_destination": None, "rms_lateral_offset": 0.03, "error": ""},
            {"arm": "basic", "layout": "b", "success": True, "clean": False, "result": "success",
             "mean_squared_speed_error": 0.2, "time_to_destination": 20.0, "rms_lateral_offset": 0.02, "error": ""}]
    groups = {(g["arm"], g["layout"]): g for g in summarise_results(rows)}
    a = groups[("basic", "a")]
    assert (a["runs"], a["success"], a["success_rate"], a["clean"], a["clean_rate"]) == (2, 1, 0.5, 1, 0.5)
    assert a["mse_speed"] == pytest.approx(0.2) and a["time_s"] == 10.0  # time over successful runs only
    overall = groups[("basic", "all")]
    assert (overall["runs"], overall["success"], overall["clean"]) == (3, 2, 1)
    assert overall["success_ci95"] == [0.208, 0.939] and overall["clean_ci95"] == [0.061, 0.792]  # Wilson 2/3, 1/3
    assert groups[("basic", "b")]["results"] == {"success": 1}
    assert "| basic | all | 3 | 67 % | 21-94 % | 33 % | 6-79 % |" in format_table(list(groups.values()))


def test_clean_is_the_summarys_or_success_without_lane_departure():
    assert is_clean({"success": True, "lane_departures": 0}) is True
    assert is_clean({"success": True, "lane_departures": 2}) is False
    assert is_clean({"success": False, "lane_departures": 0}) is False
    assert is_clean({"success": True, "lane_departures": 0, "clean": False}) is False  # the summary's word holds


def test_named_routes_of_a_layout_and_seeded_ones_in_one_plan(tmp_path):
    arms = [Arm("basic", "basic")]
    tasks = plan_tasks(tmp_path, ["paper@default", "loop"], 2, arms, {})
    assert [(t.layout, t.route) for t in tasks] == [("paper", "default"), ("loop", "r0"), ("loop", "r1")]
    assert tasks[0].layout_file == "paper" and (tmp_path / "layouts" / "loop.yaml").is_file()
    with pytest.raises(ConfigError, match="--layouts: paper@nowhere: no route nowhere"):
        plan_tasks(tmp_path, ["paper@nowhere"], 2, arms, {})
    from bench.evaluation.campaign import check_layouts
    with pytest.raises(ConfigError, match=r"--layouts: paper@: no route \(none given after @\)"):
        check_layouts("paper@", ["paper"])  # it ran seeded random routes instead
    assert check_layouts("paper@default,loop", ["paper"]) == ["paper@default", "loop"]


def test_two_layout_specs_whose_runs_would_share_a_folder_are_refused(tmp_path):
    # Two files of one layout name: the second's layouts/<name>.yaml replaced the first's before
    # any run, so the first's runs drove the second's grid; the same spec twice ran and counted each run twice.
    from bench.evaluation.campaign import check_layouts
    other = tmp_path / "loop.yaml"
    other.write_text("name: loop\ntiles: |\n  C:0   G:0  C:270\n  C:90  S:0  C:180\n")
    with pytest.raises(ConfigError, match=f"--layouts: loop and {other} are both layout 'loop': their runs would "
                                          "share runs/loop/ and be counted twice; give each once"):
        check_layouts(f"loop,{other}", ["paper"])
    with pytest.raises(ConfigError, match="paper@default and paper@default are both layout 'paper' route default"):
        check_layouts("paper@default,paper@default", ["paper"])
    assert check_layouts("paper@default,paper", ["paper"]) == ["paper@default", "paper"]


def test_ablation_arms_sweep_around_the_training_value():
    arms = {a.name: a for a in ablation_arms(0.6, sweep=(0.5, 2.0))}
    assert arms["interpolation+steering"].settings == {"blend_steering": True}
    assert arms["basic@td=0.3"].settings == {"turn_distance": 0.3}
    assert arms["interpolation@td=1.2"].strategy == "interpolation"


@pytest.mark.slow
def test_tiny_campaign_through_worker_processes(tmp_path):
    """Two routes of the loop, the expert as pilot (no networks needed), two workers, in-process ECU."""
    arms = [Arm("expert", "basic", {"pilot": "expert"})]
    rows, wall = run_campaign(tmp_path, ["loop"], 2, arms, {"ecu": "inprocess", "time_limit": 60.0}, workers=2,
                              progress=False)
    assert len(rows) == 2 and wall > 0
    assert all(r["error"] == "" for r in rows), rows
    assert all(r["success"] is True and r["clean"] in (True, False) for r in rows), rows
    with (tmp_path / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 2
    table = json.loads((tmp_path / "table.json").read_text())
    overall = [g for g in table["groups"] if g["layout"] == "all"][0]
    assert overall["success"] == 2 and overall["clean"] <= 2 and len(overall["clean_ci95"]) == 2
    assert (tmp_path / "runs" / "loop" / "r0" / "expert" / "series.csv").is_file()


@pytest.mark.parametrize("args, says", [
    (["--layouts", "random:abc"], "--layouts: random:abc: SEED must be a whole number >= 0"),
    (["--layouts", "nosuch"], "--layouts: nosuch: no such layout file, and no shipped layout of that name"),
    (["--layouts", ""], "--layouts: give at least one layout"),
    (["--layouts", "loop,loop"], "--layouts: loop and loop are both layout 'loop'"),  # ran, and counted, twice
    (["--layouts", "@default"], "--layouts: @default: no layout before @"),  # 'cannot read: Is a directory'
    (["--routes", "0"], "--routes must be 1..10000, got 0"),
    (["--workers", "-1"], "--workers must be 0.."),
    (["--workers", "1000000"], "--workers must be 0.."),
    (["--strategies", "foo"], "--strategies: unknown foo"),
    (["--strategies", ""], "--strategies: none given"),
    (["--weights", "/nonexistent-weights"], "/nonexistent-weights/manifest.json: manifest missing"),
    (["--replot"], "--replot: option of --regime-map"),  # it started a whole campaign
    (["--presets", "paper", "--turn-distances", "0.6"], "--presets, --turn-distances: options of --regime-map"),
    (["--address", "10.0.0.1:6379"], "--address 10.0.0.1:6379: a Ray cluster's address, for --engine ray"),
])
def test_each_bad_flag_is_one_line_naming_it_and_exit_2_before_any_run(tmp_path, args, says):
    """Not one line for all of them, not a traceback, not a campaign of errored runs (the weights)."""
    done = subprocess.run([sys.executable, "-m", "bench", "eval", "--out", str(tmp_path / "c"), "--ecu", "inprocess",
                           *args], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode == 2, done
    assert done.stderr.strip().splitlines() == [done.stderr.strip()] and says in done.stderr, done.stderr
    assert not (tmp_path / "c" / "runs").exists()


def test_the_weights_default_is_said_to_be_the_regimes():
    """`eval --help` said nets/weights/robust even with --regime paper."""
    from bench.evaluation.campaign import build_parser

    text = " ".join(build_parser().format_help().split())
    assert "(default: the regime's own, nets/weights/<regime>: --regime's, nets/weights/robust without it" in text


@pytest.mark.parametrize("env, says", [("CAN_INTERFACE", "virtual bus exists only inside one process"),
                                       ("CAN_CONFIG", "CAN_CONFIG is not JSON")])
def test_a_bus_no_run_can_use_is_one_line_before_the_campaign(tmp_path, monkeypatch, capsys, env, says):
    """Every run of the campaign would have failed on its own; the campaign says so once, first."""
    from bench.evaluation.campaign import main

    monkeypatch.setenv(env, "virtual" if env == "CAN_INTERFACE" else "{bad")
    assert main(["--routes", "1", "--strategies", "basic", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("eval: CAN bus:") and says in err[0]
    assert not (tmp_path / "c").exists()


def test_the_eval_help_names_the_regimes_default_and_what_inprocess_is():
    # --regime said "(default: RunConfig's)", --ecu described emulator only, and the description's
    # first line ran on unwrapped into the next paragraph
    from bench.evaluation.campaign import build_parser

    parser = build_parser()
    options = {a.option_strings[-1]: a.help for a in parser._actions if a.option_strings}
    assert "(default robust)" in options["--regime"]
    assert "inprocess: the same ECU logic in the run's process, no bus" in options["--ecu"]
    assert options["--address"].endswith("; default auto")
    assert max(len(line) for line in parser.description.splitlines()) <= 100


def test_a_groups_means_do_not_depend_on_the_order_its_runs_finished():
    # a campaign and the same one resumed showed 6.10 -> 6.11 s in `eval compare` with no run changed
    import itertools

    from bench.evaluation.tables import mean

    times = [7.7, 5.22, 7.76, 4.58, 5.38, 5.1, 8.52, 4.58]
    assert len({mean(list(p)) for p in itertools.islice(itertools.permutations(times), 0, 40000, 7)}) == 1


def test_evals_help_names_compare_and_resuming():
    # `eval --help` never said `eval compare` existed, nor that the same command resumes
    from bench.evaluation.campaign import build_parser

    text = build_parser().format_help()
    assert "python -m bench eval compare OLD NEW" in text and "runs only the runs that are" in text
    assert "RunConfig" not in text and "`min_mats`" not in text


def test_a_layout_or_strategy_given_twice_plans_no_two_runs_into_one_folder(tmp_path):
    # `--layouts loop,loop` or `--strategies basic,basic` ran two runs at once in one run folder
    from bench.evaluation.campaign import build_parser, check_campaign_args

    arms = [Arm("basic", "basic")]
    with pytest.raises(ConfigError, match="--layouts: loop given twice"):
        plan_tasks(tmp_path, ["loop", "loop"], 1, arms, {})
    loop_file = str(REPO / "track_tiles/layouts/loop.yaml")
    with pytest.raises(ConfigError, match=f"--layouts: loop and {loop_file} are both the layout `loop`"):
        plan_tasks(tmp_path, ["loop", loop_file], 1, arms, {})
    assert len(plan_tasks(tmp_path, ["loop@default", "loop"], 1, arms, {})) == 2  # other routes: other folders
    args = build_parser().parse_args(["--strategies", "basic,interface,basic", "--layouts", "loop"])
    assert check_campaign_args(args) == ["basic", "interface"]
