"""The bench's command line (issue 13): bad input is one line and exit 2 on every entry point,
every tool a `python -m bench` subcommand, one spelling of the bus options (python-can's)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.bus.selection import BusConfig
from bench.cli.main import build_parser, main, run_configs
from bench.drive.config import EcuKind
from bench.drive.config import run_bus_config

REPO = Path(__file__).resolve().parents[2]
PYBULLET_BANNER = "pybullet build time"  # PyBullet's C stdio line at import, not ours


def _bad_input(module: str, *args: str) -> str:
    """The one line of a refused command line (exit 2, no traceback, no usage text)."""
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    lines = [l for l in proc.stderr.splitlines() if l.strip() and not l.startswith(PYBULLET_BANNER)]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("module, args, prog, says", [
    ("bench", [], "python -m bench", "the following arguments are required: COMMAND"),
    ("bench", ["nosuch"], "python -m bench", "invalid choice: 'nosuch'"),
    ("bench", ["run", "--clock", "sometimes"], "python -m bench run", "argument --clock: invalid choice"),
    ("bench", ["run", "-i", "nosuchbus"], "python -m bench run", "argument -i/--interface: invalid choice"),
    ("bench", ["report"], "python -m bench report", "the following arguments are required"),
    ("bench", ["eval", "--routes", "many"], "python -m bench eval", "argument --routes: invalid int value"),
    ("bench", ["replay", "check"], "python -m bench replay check", "the following arguments are required: log"),
    ("bench", ["replay", "bus"], "python -m bench replay bus", "the following arguments are required: log"),
    ("bench", ["command-centre"], "python -m bench command-centre", "required: --goal"),
    ("bench", ["emulator", "--clock", "x"], "python -m bench emulator", "argument --clock: invalid choice"),
    ("bench", ["record", "--workers", "x"], "python -m bench record", "argument --workers: invalid int value"),
    ("bench", ["closed-loop", "--trials", "x"], "python -m bench closed-loop", "argument --trials: invalid int"),
    ("bench", ["bus", "-i", "x"], "python -m bench bus", "argument -i/--interface: invalid choice"),
    ("bench", ["figures"], "python -m bench figures", "the following arguments are required: runs"),
    ("bench", ["eval", "--figures", "some"], "python -m bench eval", "argument --figures: invalid choice"),
    ("bench.ecu.emulator", ["--bogus"], "python -m bench emulator", "unrecognized arguments: --bogus"),
    ("bench.bus", ["--bogus"], "python -m bench bus", "unrecognized arguments: --bogus"),
    ("bench.bus.capture", [], "python -m bench.bus.capture", "the following arguments are required: --out"),
    ("bench.bus.replay", [], "python -m bench replay bus", "the following arguments are required: log"),
    ("bench.drive.record", ["--seed", "x"], "python -m bench record", "argument --seed: invalid int value"),
    ("bench.evaluation.closed_loop", ["--seed", "x"], "python -m bench closed-loop", "argument --seed"),
    ("bench.plant.simulator", ["--bogus"], "python -m bench.plant.simulator", "unrecognized arguments"),
    ("bench.benchmarks.route_query", ["--repeats", "x"], "python -m bench.benchmarks.route_query", "--repeats"),
    ("bench.benchmarks.e2e_profile", ["--frames", "0"], "python -m bench.benchmarks.e2e_profile", "at least 1"),
    ("bench.benchmarks.lockstep", ["--repeats", "0"], "python -m bench.benchmarks.lockstep", "--repeats must be"),
    ("bench.benchmarks.realtime_shield", ["--configs", "busy-shielded,calm"],
     "python -m bench.benchmarks.realtime_shield", "argument --configs: unknown configuration calm"),
    # these printed argparse's usage before the error (2-5 lines): the other packages' entry points
    ("bench", ["ecu-check", "--bogus"], "python -m bench ecu-check", "unrecognized arguments: --bogus"),
    ("bench", ["ecu-check", "--show", "-1"], "python -m bench ecu-check", "--show: must be a whole number >= 0"),
    ("bench", ["replay", "check", "x.log", "--show", "-2"], "python -m bench replay check", "whole number >= 0"),
    ("nets.train", ["--bogus"], "python -m nets.train", "unrecognized arguments: --bogus"),
    ("nets.export_onnx", ["--bogus"], "python -m nets.export_onnx", "unrecognized arguments: --bogus"),
    ("track_tiles", [], "python -m track_tiles", "the following arguments are required: COMMAND"),
    ("track_tiles", ["validate"], "python -m track_tiles validate", "the following arguments are required"),
    ("can_dbc.generate_c", ["--bogus"], "python -m can_dbc.generate_c", "unrecognized arguments: --bogus"),
    ("selector.route_planner", [], "python -m selector.route_planner", "the following arguments are required"),
])
def test_bad_input_is_one_line_and_exit_2_on_every_entry_point(module, args, prog, says):
    line = _bad_input(module, *args)
    assert line.startswith(f"{prog}: error: ") and says in line, line


def test_a_config_file_error_is_one_line_naming_its_file_and_line(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("ecu: inprocess\nstrategy: fastest\n")
    assert _bad_input("bench", "run", "--config", str(path)) == (
        f"error: {path}:2: `strategy` must be one of basic, transition, interpolation, hybrid, interface, got 'fastest'")
    path.write_text("pilot: expert\necu: inprocess\nbus_channel: can0\n")
    assert _bad_input("bench", "run", "--config", str(path)) == (
        f"error: {path}:3: `bus_channel` is now `channel` (python-can's option name)")


def test_run_takes_python_cans_bus_options_and_the_run_id():
    args = build_parser().parse_args(["run", "--pilot", "expert", "--ecu", "external", "-i", "socketcan", "-c", "can0",
                                      "-b", "500000", "--bus-kwargs", "fd=True", "--run-id", "demo"])
    base, configs = run_configs(args)
    assert (base.interface, base.channel, base.run_id) == ("socketcan", "can0", "demo")
    assert base.bus_kwargs == {"fd": True, "bitrate": 500000} and configs == [base] and base.ecu is EcuKind.EXTERNAL
    bus = run_bus_config(base)
    assert isinstance(bus, BusConfig) and (bus.interface, bus.channel) == ("socketcan", "can0")
    assert dict(bus.kwargs) == {"fd": True, "bitrate": 500000}
    with pytest.raises(SystemExit):  # the old spelling is gone (one spelling on every entry point)
        build_parser().parse_args(["run", "--bus-interface", "socketcan"])


def test_every_tool_is_a_subcommand(capsys):
    assert main(["bus", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["interface"]
    for name in ("emulator", "record", "closed-loop", "bus", "eval", "replay", "command-centre"):
        with pytest.raises(SystemExit) as caught:
            main([name, "--help"])
        assert caught.value.code == 0
        assert f"usage: python -m bench {name}" in capsys.readouterr().out, name
    with pytest.raises(SystemExit):
        main(["--help"])
    listed = capsys.readouterr().out
    assert all(name in listed for name in ("emulator", "record", "closed-loop", "bus"))


@pytest.mark.parametrize("module", ["bench.ecu.emulator", "bench.drive.record", "bench.evaluation.closed_loop",
                                    "bench.bus"])
def test_the_module_forms_still_work(module):
    proc = subprocess.run([sys.executable, "-m", module, "--help"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and "usage:" in proc.stdout, proc.stderr


def test_the_lockstep_benchmarks_tree_before_is_that_commits_files_with_todays_weights():
    """`before_tree` gives the files of the commit before part 4 (its own codec, no `trees.py`) with
    today's network weights; a commit git does not have is a TreeError saying so (the benchmark then
    skips its sections 2 and 3 with that line)."""
    import subprocess

    from bench.benchmarks.lockstep.trees import BEFORE_REV, REPO, TreeError, before_tree

    with pytest.raises(TreeError, match="no commit 0000000"):
        with before_tree("0000000"):
            pass
    if subprocess.run(["git", "-C", str(REPO), "cat-file", "-e", f"{BEFORE_REV}^{{commit}}"],
                      capture_output=True).returncode != 0:
        pytest.skip(f"this clone has no commit {BEFORE_REV} (shallow?); the missing-commit case above ran")
    with before_tree() as tree:
        assert (tree / "can_dbc" / "codec.py").exists() and not (tree / "bench/benchmarks/lockstep/trees.py").exists()
        ours = sorted(p.relative_to(REPO / "nets/weights") for p in (REPO / "nets/weights").rglob("*") if p.is_file())
        theirs = sorted(p.relative_to(tree / "nets/weights") for p in (tree / "nets/weights").rglob("*") if p.is_file())
        assert ours == theirs
        assert all((tree / "nets/weights" / f).read_bytes() == (REPO / "nets/weights" / f).read_bytes() for f in ours)


def test_a_layout_that_is_not_utf8_is_one_line_naming_it(tmp_path):
    path = tmp_path / "BIN.yaml"
    path.write_bytes(b"\x80" + bytes(range(256)))  # was a UnicodeDecodeError traceback
    assert _bad_input("bench", "run", "--layout", str(path), "--out", str(tmp_path / "run")) == (
        f"error: {path}:1: not UTF-8 text (byte 0x80 at offset 0); a layout is a YAML text file")


def test_the_wrote_line_names_the_files_the_run_wrote(tmp_path, capsys):
    # it was a fixed list: no map, no route.png, no route_requests.json, no can.asc asked for
    out = tmp_path / "run"
    main(["run", "--pilot", "expert", "--time-limit", "1", "--out", str(out), "--capture-formats", "log,asc"])
    wrote = [line for line in capsys.readouterr().out.splitlines() if line.startswith("wrote")]
    assert len(wrote) == 1
    listed = wrote[0].split(": ", 1)[1].split(", ")
    assert set(listed) == {p.name for p in out.iterdir()} and {"can.asc", "paper.xodr", "route.png"} <= set(listed)


@pytest.mark.parametrize("flags, says", [(["--strategy", "basic"], "--strategy"),
                                         (["--weights", "nets/weights/paper"], "--weights"),
                                         (["--strategy", "hybrid", "--weights", "w"], "--strategy, --weights")])
def test_selector_options_with_the_expert_pilot_are_refused(tmp_path, capsys, flags, says):
    # the expert drove and the strategy asked for was silently not used
    assert main(["run", "--pilot", "expert", "--out", str(tmp_path / "run"), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {says}: the expert pilot drives without the networks and the Behavior Selector "
                   "(use --pilot nets, or leave them out)"]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("regimes", ["robust", "robust,paper"])
def test_a_weights_folder_without_a_manifest_is_one_line_before_anything_runs(tmp_path, capsys, regimes):
    # it was refused only after the layout, map, texture and route were built and printed, and
    # the map written into --out
    assert main(["run", "--strategy", "basic", "--ecu", "inprocess", "--regime", regimes,
                 "--weights", str(tmp_path / "none"), "--out", str(tmp_path / "run")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == [f"error: {tmp_path / 'none' / 'manifest.json'}: manifest missing (train with "
                                         "`make data train REGIME=<name>` for nets/weights/<name>, or check the "
                                         "weights folder)"]
    assert not list((tmp_path / "run").rglob("*.xodr"))


def test_make_bench_run_with_the_expert_pilot_passes_strategy_all():
    # the Makefile always passes --strategy $(STRATEGY), default all: PILOT=expert must still run
    from bench.cli.main import run_plan

    args = build_parser().parse_args(["run", "--layout", "paper", "--out", "build/x", "--strategy", "all",
                                      "--pilot", "expert", "--regime", "robust,paper"])
    base, plan = run_plan(args)
    assert [(preset, [c.pilot.value for c in configs]) for preset, configs in plan] == [
        ("robust", ["expert"]), ("paper", ["expert"])]


class _Parsed(Exception):
    """Raised by the patched parse_args: the parser a benchmark's main built, before it runs."""


@pytest.mark.parametrize("module", ["campaign_engines", "can_loop.__main__", "e2e_profile", "expert_run",
                                    "lockstep.__main__", "nets_speed", "plant_speed", "realtime_shield",
                                    "route_query", "selector_cycle"])
def test_a_benchmarks_help_is_whole_sentences_and_every_option_says_what_it_is(module, monkeypatch):
    # the description was the docstring's first line, cut mid-sentence ("... on a Ray cluster of"),
    # and options such as --routes or --layout had no help and no default
    import argparse
    import importlib

    def parse_args(parser, *args, **kwargs):
        raise _Parsed(parser)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    with pytest.raises(_Parsed) as caught:
        importlib.import_module(f"bench.benchmarks.{module}").main([])
    parser = caught.value.args[0]
    assert parser.description.rstrip().endswith("."), parser.description
    assert [a.dest for a in parser._actions if not a.help] == []


@pytest.mark.skipif(__import__("shutil").which("make") is None, reason="no make on this machine")
def test_make_help_names_the_presets_bench_run_drives():
    # its header said REGIME=robust, while make bench-run drives robust and paper unless REGIME is given
    def header(*args: str) -> str:
        out = subprocess.run(["make", "-s", "help", *args], cwd=REPO, capture_output=True, text=True, timeout=60).stdout
        return " ".join(out.split("  make ")[0].split())

    assert "bench-run drives REGIMES=robust,paper" in header() and "STRATEGY=all" in header()
    assert "bench-run drives REGIMES=paper" in header("REGIME=paper")


@pytest.mark.parametrize("args, says", [
    (["--layout", "LAYOUT"], "LAYOUT:6: row 1, column 1: bad rotation '45' in 'C:45'"),
    (["--route", "nosuch"], "error: layout 'paper' has no route 'nosuch' (it has: default)"),
])
def test_a_bad_layout_or_route_is_one_line_without_pybullets_banner(tmp_path, args, says):
    # the layout was loaded after bench.drive.run imported PyBullet: its banner made the error two lines
    path = tmp_path / "rot.yaml"
    path.write_text((REPO / "track_tiles/layouts/loop.yaml").read_text().replace("C:0 ", "C:45", 1))
    args = [str(path) if a == "LAYOUT" else a for a in args]
    proc = subprocess.run([sys.executable, "-m", "bench", "run", *args, "--out", str(tmp_path / "run"),
                           "--ecu", "inprocess"], cwd=REPO, capture_output=True, text=True, timeout=120)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith(says.replace("LAYOUT", f"error: {path}")), proc.stderr


def test_a_strategy_given_twice_is_run_once():
    # `run --strategy basic,basic` drove basic twice into one folder, then the report was a traceback
    base, configs = run_configs(build_parser().parse_args(["run", "--strategy", "basic,interface,basic"]))
    assert [c.strategy.value for c in configs] == ["basic", "interface"]
