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
