"""Every number of every config is finite and in range (issue 12, item 7): NaN and infinities used
to pass `x <= 0` checks (a traceback for --time-limit nan, a silently lost TURN_LEFT for
--turn-max-radius nan, a bare NaN in config.json)."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.plant.camera import CameraConfig, Lighting
from bench.drive.config import RUN_RANGES, RunConfig, build_config
from bench.drive.loop import DriveConfig
from bench.drive.run_folder import RunFolder
from bench.drive.expert import ExpertConfig
from bench.nodes.faults import FaultConfig
from bench.plant.simulator import DomainRandomisation, PlantConfig
from bench.drive.regime import load_regime, read_regimes
from bench.ecu.low_level import ActuatorLimits
from bench.drive.record import NoiseConfig, RecordConfig
from nets.train import TrainConfig
from selector.config_checks import ConfigError, finite_number, interval
from selector.selector_config import SelectorConfig

REPO = Path(__file__).resolve().parents[2]

CONFIGS = [RunConfig(), FaultConfig(), SelectorConfig("basic", 0.6), ExpertConfig(), DriveConfig(),
           DomainRandomisation(), CameraConfig(), Lighting(), RecordConfig(), NoiseConfig(), TrainConfig(),
           load_regime("robust"), load_regime("robust").entry["turn_left"], ActuatorLimits(), PlantConfig(grip=0.6)]
FLOAT_FIELDS = [(c, f.name) for c in CONFIGS for f in dataclasses.fields(c) if "float" in str(f.type)]
BAD = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]), st.floats(min_value=1e6, allow_infinity=True),
                st.floats(max_value=-1e6, allow_infinity=True))


def _with(config, name: str, bad: float):
    """`config` with the number(s) of field `name` replaced by `bad`."""
    value = getattr(config, name)
    if isinstance(value, tuple):
        new = tuple(bad for _ in value)
    elif isinstance(value, dict):
        new = {k: tuple(bad for _ in v) for k, v in value.items()}
    else:
        new = bad
    return dataclasses.replace(config, **{name: new})


@pytest.mark.parametrize("config, name", FLOAT_FIELDS,
                         ids=[f"{type(c).__name__}.{n}" for c, n in FLOAT_FIELDS])
@settings(max_examples=12, deadline=None)
@given(bad=BAD)
def test_every_float_field_refuses_nan_infinities_and_huge_values(config, name, bad):
    with pytest.raises(ConfigError, match=rf"^{name}(\[.*\])? must be a finite number in [\[(]"):
        _with(config, name, bad)


def test_the_configs_have_float_fields_and_their_defaults_pass():
    assert len(FLOAT_FIELDS) > 60
    for c in CONFIGS:
        assert dataclasses.replace(c) == c


@settings(max_examples=50, deadline=None)
@given(st.sampled_from(sorted(RUN_RANGES)), st.data())
def test_a_run_takes_every_value_inside_its_ranges(name, data):
    rng = interval(RUN_RANGES[name])
    if name == "fault_delay_cycles":
        value = data.draw(st.integers(int(rng.lo), int(rng.hi)))
    else:
        value = data.draw(st.floats(rng.lo, rng.hi, exclude_min=rng.lo_open, exclude_max=rng.hi_open))
    assert getattr(RunConfig(**{name: value}), name) == value


def test_message_form():
    with pytest.raises(ConfigError) as exc:
        finite_number("time_limit", math.nan, "(0, 86400] s")
    assert str(exc.value) == "time_limit must be a finite number in (0, 86400] s, got nan"
    with pytest.raises(ConfigError, match=r"^cfg.yaml:3: x must be an integer in \[1, 5\], got 1.5$"):
        finite_number("x", 1.5, interval("[1, 5]", integer=True), "cfg.yaml:3")
    with pytest.raises(ConfigError, match="got 'fast'"):
        finite_number("x", "fast", "[0, 1]")
    assert finite_number("x", 1, "[0, 1]") == 1.0 and finite_number("x", 0.5, "(0, 1)") == 0.5
    for edge, ok in (("[0, 1]", True), ("(0, 1]", False)):
        assert (0.0 in interval(edge)) is ok


def test_the_turn_max_radius_that_lost_a_turn_is_refused_by_the_planner_too():
    from selector.route_planner import RoutePlanner

    with pytest.raises(ConfigError, match="turn_max_radius"):
        RoutePlanner.from_file(REPO / "tests/selector/fixtures/junction.xodr", turn_max_radius=math.nan)


def test_a_config_file_names_the_file_line_and_key(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("layout: loop\ntime_limit: .nan\n")
    with pytest.raises(ConfigError) as exc:
        build_config(path)
    assert str(exc.value) == f"{path}:2: time_limit must be a finite number in (0, 86400] s, got nan"
    path.write_text('{"layout": "loop",\n "fault_drop_pct": 1.0e+400}\n')  # JSON: YAML reads it as inf
    with pytest.raises(ConfigError, match=rf"^{path}:2: fault_drop_pct must be a finite number in \[0, 100\] %, got inf"):
        build_config(path)


def test_config_json_is_strict_json(tmp_path):
    config = RunConfig(out=str(tmp_path))
    path = RunFolder(tmp_path).write_config(config, drive=DriveConfig(), expert=ExpertConfig())
    json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"config.json has {c}"))
    with pytest.raises(ValueError, match="JSON compliant"):  # were one to get in, it fails loudly here
        RunFolder(tmp_path).write_config(config, extra={"x": math.nan})


def _one_line_error(args: list[str], module: str = "bench") -> str:
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("args, expected", [
    (["--time-limit", "nan"], "--time-limit must be a finite number in (0, 86400] s, got nan"),  # was ValueError
    (["--time-limit", "inf"], "--time-limit must be a finite number in (0, 86400] s, got inf"),  # was OverflowError
    (["--time-limit", "-5"], "--time-limit must be a finite number in (0, 86400] s, got -5.0"),
    (["--texture-px-per-m", "nan"], "--texture-px-per-m must be a finite number in [16, 1024] px/m, got nan"),
    (["--texture-px-per-m", "1e9"], "--texture-px-per-m must be a finite number in [16, 1024] px/m, got 1000000000.0"),
    (["--turn-max-radius", "nan"], "--turn-max-radius must be a finite number in (0, 100] m, got nan"),
    (["--fault-drop-pct", "150"], "--fault-drop-pct must be a finite number in [0, 100] %, got 150.0"),
    (["--interpolation-distance=-inf"], "--interpolation-distance must be a finite number in (0, 10] m, got -inf"),
    (["--turn-distance", "nan"], "--turn-distance must be a finite number in (0, 10] m, got nan"),
    (["--grip", "-1"], "--grip must be a finite number in (0, 2], got -1.0"),  # 0 is refused as well
    (["--rt-priority", "99"], "--rt-priority must be a finite number in [0, 98], got 99"),
])
def test_bench_run_refuses_bad_numbers_in_one_line(args, expected):
    line = _one_line_error(["run", "--pilot", "expert", "--ecu", "inprocess", *args])
    assert line == f"error: command line: {expected}"


def test_bench_run_refuses_a_config_file_with_nan(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("pilot: expert\nturn_max_radius: .nan\n")
    line = _one_line_error(["run", "--config", str(path)])
    assert line == f"error: {path}:2: turn_max_radius must be a finite number in (0, 100] m, got nan"


@pytest.mark.parametrize("args, expected", [
    (["--time-limit", "nan"], "eval: command line: --time-limit must be a finite number in (0, 86400] s, got nan"),
    (["--td-sweep", "0.5,inf"], "eval: --td-sweep must be a finite number in (0, 10], got inf"),
    (["--td-sweep", "0.5,half"], "eval: --td-sweep must be a comma-separated list of numbers, got 'half'"),
])
def test_bench_eval_refuses_bad_numbers_before_any_run(args, expected, tmp_path):
    assert _one_line_error(["eval", "--out", str(tmp_path / "eval"), *args]) == expected
    assert not (tmp_path / "eval").exists()


def test_route_planner_cli_refuses_a_nan_radius():
    line = _one_line_error(["tests/selector/fixtures/junction.xodr", "--start", "0,0,0", "--goal", "1,0",
                            "--turn-max-radius", "nan"], module="selector.route_planner")
    assert line == "error: turn_max_radius must be a finite number in (0, 100] m, got nan"


def test_train_cli_refuses_zero_epochs(tmp_path):
    line = _one_line_error(["--data", str(tmp_path), "--out", str(tmp_path / "w"), "--epochs", "0"], module="nets.train")
    assert line == "error: --epochs must be an integer in [1, 100000], got 0"


@pytest.mark.parametrize("module, args, expected", [
    ("track_tiles", ["texture", "loop", "--px-per-m", "nan"],
     "error: --px-per-m must be a finite number in [16, 1024] px/m, got nan"),
    ("bench", ["command-centre", "--goal", "1,1", "--timeout", "inf"],
     "error: --timeout must be a finite number in (0, 86400] s, got inf"),
    ("bench", ["command-centre", "--goal", "1,1", "--after", "nan"],
     "error: --after must be a finite number in [0, 86400] s, got nan"),
    ("bench", ["ecu-check", "--reply-timeout", "nan"],
     "ecu-check: --reply-timeout must be a finite number in (0, 60] s, got nan"),
    ("bench.bus.replay", ["no-such.log", "--speed", "nan"], "replay: --speed must be a finite number in (0, 1000], got nan"),
])
def test_the_other_command_lines_refuse_nan_and_inf_in_one_line(module, args, expected):
    assert _one_line_error(args, module=module) == expected


@pytest.mark.parametrize("content, says", [
    (b"\x00\xff\xfe binary \x80", r":1: not a text file \(byte 1 is not UTF-8\)"),
    (b"grip: 0.5\n\nturn_speed: [1\n", r":4: not valid YAML: expected ',' or '\]'"),
])
def test_a_config_or_regime_file_that_is_not_text_or_not_yaml_is_one_line(tmp_path, content, says):
    """Not a UnicodeDecodeError traceback, not an 8-line parser report: file:line and the problem."""
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    for load in (build_config, load_regime):
        with pytest.raises(ConfigError, match=f"^{path}{says}") as info:
            load(str(path))
        assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match=f"^{tmp_path}: is a folder, not a file$"):
        build_config(str(tmp_path))


@pytest.mark.parametrize("key", ["ecu_max_decel", "ecu_max_accel", "grip", "turn_distance"])
def test_a_regime_knob_given_as_zero_is_refused_not_taken_as_the_regimes_value(tmp_path, key):
    """0 is RunConfig's marker for "the regime's value": `--grip 0` ran with the regime's grip
    and wrote grip 0.8 into config.json without a word."""
    flag = "--" + key.replace("_", "-")
    with pytest.raises(ConfigError, match=rf"^command line: {flag} must be > 0 \(leave it out"):
        build_config(**{key: 0.0})
    path = tmp_path / "run.yaml"
    path.write_text(f"layout: loop\n{key}: 0\n")
    with pytest.raises(ConfigError, match=rf"^{path}:2: {key} must be > 0"):
        build_config(path)
    assert build_config(**{key: 0.5}).__getattribute__(key) == 0.5
    path.write_text(f"layout: loop\n{key}: null\n")  # null: the regime's, as config.json writes it
    assert getattr(build_config(path), key) == 0.0


@pytest.mark.parametrize("out", ["", "  "])
def test_an_empty_run_folder_is_refused(out):
    # '' wrote the run's files into the current folder
    with pytest.raises(ConfigError, match="^out: give a folder"):
        build_config(out=out)


def test_a_run_folders_config_json_is_that_runs_config_again_but_not_its_folder(tmp_path):
    """`run --config RUN/config.json --out NEW` reruns RUN (it was refused: unknown key `run`); a
    regime knob left to the regime is written as null and means that again; its out is not taken,
    and without --out the rerun is refused (the default folder may be RUN's own)."""
    config = build_config(layout="loop", pilot="expert", strategy="hybrid", time_limit=7.5, fault_drop_pct=2.0,
                          out=str(tmp_path / "first"))
    (tmp_path / "first").mkdir()
    path = RunFolder(tmp_path / "first").write_config(config, drive=DriveConfig(), expert=ExpertConfig())
    assert json.loads(path.read_text())["run"]["grip"] is None  # the regime's grip, as a file says it
    assert build_config(path, out=str(tmp_path / "second")) == dataclasses.replace(config, out=str(tmp_path / "second"))
    with pytest.raises(ConfigError, match=rf"^{path}: a run's config.json drives that run again: give --out"):
        build_config(path)
    old = path.read_text().replace('"grip": null', '"grip": 0.0')  # as runs before null wrote it
    path.write_text(old)
    assert build_config(path, out="x").grip == 0.0
    text = old.replace('"time_limit": 7.5', '"time_limit": -1')
    path.write_text(text)
    line = 1 + text[:text.index('"time_limit"')].count("\n")
    with pytest.raises(ConfigError, match=rf"^{path}:{line}: time_limit must be"):  # the line in its run section
        build_config(path, out="x")


def test_a_rerun_drives_the_runs_strategy_even_the_default_one(tmp_path):
    # a run's config.json with the default strategy (interpolation) drove all five
    from bench.cli.main import build_parser, run_configs

    config = build_config(layout="loop", strategy="interpolation", out=str(tmp_path / "first" / "interpolation"))
    path = RunFolder(tmp_path).write_config(config)
    args = build_parser().parse_args(["run", "--config", str(path), "--out", str(tmp_path / "again")])
    base, configs = run_configs(args)
    assert [(c.strategy.value, c.out) for c in configs] == [("interpolation", str(tmp_path / "again" / "interpolation"))]
    yaml_file = tmp_path / "run.yaml"
    yaml_file.write_text("layout: loop\nstrategy: interpolation\n")  # a config file that names it: that one too
    args = build_parser().parse_args(["run", "--config", str(yaml_file), "--out", str(tmp_path / "y")])
    assert [c.strategy.value for c in run_configs(args)[1]] == ["interpolation"]
    yaml_file.write_text("layout: loop\n")  # none named: all
    args = build_parser().parse_args(["run", "--config", str(yaml_file), "--out", str(tmp_path / "y")])
    assert len(run_configs(args)[1]) == 5


@pytest.mark.parametrize("text, line, first", [("layout: loop\ngrip: 0.5\nlayout: paper\n", 3, 1),
                                               ('{"grip": 0.5,\n "grip": 0.7}', 2, 1)])
def test_a_key_given_twice_is_refused(tmp_path, text, line, first):
    # YAML kept the last one without a word
    path = tmp_path / "run.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=rf"^{path}:{line}: `\w+` is given twice \(first on line {first}\)$"):
        build_config(path)


def test_a_regime_setting_given_twice_is_refused(tmp_path):
    path = tmp_path / "regimes.yaml"
    path.write_text("mine:\n  grip: 0.5\n  grip: 0.7\n")
    with pytest.raises(ConfigError, match=rf"^{path}:3: `grip` is given twice \(first on line 2\)$"):
        read_regimes(path)


@pytest.mark.parametrize("asked, says", [({"capture_formats": "log,blf"}, "capture_formats"),
                                         ({"interface": "udp_multicast"}, r"interface \(-i\)"),
                                         ({"channel": "vcan0", "bus_kwargs": {"port": 1}},
                                          r"channel \(-c\), bus_kwargs \(--bus-kwargs, -b, --fd\)")])
def test_a_bus_or_capture_asked_for_with_the_ecu_in_process_is_refused(asked, says):
    # the run had no bus: it drove without a word and wrote no can.blf
    with pytest.raises(ConfigError, match=rf"^ecu 'inprocess' has no bus and captures nothing: {says} would be"):
        RunConfig(ecu="inprocess", **asked)
    RunConfig(ecu="emulator", **asked)


def test_a_route_request_after_the_time_limit_is_refused():
    # it was never sent, and nothing said so
    with pytest.raises(ConfigError, match=r"^route_requests: a request at 50 s comes at or after the time limit "
                                          r"\(40 s\): it would never be sent$"):
        RunConfig(time_limit=40.0, route_requests="4@3.5,0.25; 50@3.5,0.25")
    RunConfig(time_limit=40.0, route_requests="4@3.5,0.25; 39.9@3.5,0.25")
