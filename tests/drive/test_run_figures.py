"""Which runs draw their figures, and `python -m bench figures` drawing them later the same."""

from __future__ import annotations

import hashlib

import pytest

from bench.drive.config import Figures, RunConfig
from bench.drive.run import drive_configured, prepare
from bench.drive.run_figures import main as figures_main
from bench.drive.run_figures import wanted
from bench.evaluation.campaign import Arm, Task
from bench.evaluation.runner import run_key
from selector.selector_config import Strategy

PNGS = ("route.png", "speed.png", "path.png")


@pytest.mark.parametrize("policy, clean, draws", [
    (Figures.ALL, None, True), (Figures.ALL, True, True), (Figures.ALL, False, True),
    (Figures.NOT_CLEAN, None, False), (Figures.NOT_CLEAN, True, False), (Figures.NOT_CLEAN, False, True),
    (Figures.NONE, None, False), (Figures.NONE, True, False), (Figures.NONE, False, False),
])
def test_which_runs_draw(policy, clean, draws):
    assert wanted(policy, clean) is draws


def _expert_run(tmp_path, name: str, figures: str):
    config = RunConfig(layout="loop", out=str(tmp_path / name), pilot="expert", ecu="inprocess", figures=figures)
    return drive_configured(config, prepare(config), log=lambda *a, **k: None)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_a_clean_run_draws_none_when_asked_and_the_figures_command_draws_what_a_run_draws(tmp_path, capsys):
    drawn = _expert_run(tmp_path, "all", "all")
    assert drawn.summary["result"] == "clean"
    skipped = _expert_run(tmp_path, "not-clean", "not-clean")
    assert skipped.summary["result"] == "clean"
    assert [p for p in PNGS if (tmp_path / "not-clean" / p).exists()] == []
    assert all((tmp_path / "all" / p).is_file() for p in PNGS)
    assert figures_main([str(tmp_path / "not-clean")]) == 0
    for p in PNGS:  # the same pictures, byte for byte
        assert _digest(tmp_path / "not-clean" / p) == _digest(tmp_path / "all" / p), p


def test_the_figures_command_names_a_folder_that_is_no_run(tmp_path, capsys):
    assert figures_main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: {tmp_path / 'config.json'}: no such file (not a run folder of `python -m bench run`?)")


def test_the_figures_setting_is_not_part_of_a_runs_identity():
    arm = Arm("basic", Strategy.BASIC)
    a = Task("paper", "paper", "default", arm, "out/a", {"ecu": "inprocess", "figures": "all"})
    b = Task("paper", "paper", "default", arm, "out/b", {"ecu": "inprocess", "figures": "none"})
    c = Task("paper", "paper", "default", arm, "out/c", {"ecu": "inprocess", "seed": 1})
    assert run_key(a)[0] == run_key(b)[0] != run_key(c)[0]



def test_a_runs_route_figure_marks_its_own_route_only(tmp_path):
    """route.png and path.png showed the start and goal arrows of every route of the layout; a
    run's figures are those of a layout with its route alone."""
    import dataclasses

    import cv2
    import numpy as np
    from bench.drive.run_figures import draw_route, path_figure, route_figure
    from selector.route_planner import RoutePlanner
    from track_tiles.layout import load_layout, route_pose_world
    from track_tiles.opendrive_export import write_opendrive
    from track_tiles.render import render_picture
    from track_tiles.spec import DEFAULT_SPEC

    paper = load_layout("paper")
    other = dataclasses.replace(paper.routes["default"], name="back", start=paper.routes["default"].goal,
                                goal=paper.routes["default"].start)
    layout = dataclasses.replace(paper, routes={"default": paper.routes["default"], "back": other})
    write_opendrive(layout, tmp_path / "paper.xodr")
    spec = layout.routes["default"]
    start = route_pose_world(layout, spec.start, DEFAULT_SPEC.lane_centre_offset)
    goal = route_pose_world(layout, spec.goal, DEFAULT_SPEC.lane_centre_offset)
    route = RoutePlanner.from_file(tmp_path / "paper.xodr").plan(start, goal[:2])
    alone = dataclasses.replace(paper, routes={"default": spec})
    expected = render_picture(alone, tmp_path / "alone.png", overlay=lambda c: draw_route(c, route))
    figure = route_figure(layout, route, tmp_path / "route.png")
    assert (cv2.imread(str(figure)) == cv2.imread(str(expected))).all()
    every = render_picture(layout, tmp_path / "every.png", overlay=lambda c: draw_route(c, route))
    assert not (cv2.imread(str(every)) == cv2.imread(str(expected))).all()  # the other route's arrows were there
    series = {"x": route.x, "y": route.y, "behavior": np.array(["FOLLOW_LANE"] * len(route.x))}
    path = path_figure(layout, route, series, [], tmp_path / "path.png")
    alone_path = path_figure(alone, route, series, [], tmp_path / "alone_path.png")
    assert (cv2.imread(str(path)) == cv2.imread(str(alone_path))).all()
