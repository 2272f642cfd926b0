"""One config spine (issue 13): the run's choices are enums, the strategies one list, one error
type, one place that builds a run's plant config."""

from __future__ import annotations

import json
import re

import pytest

import bench.drive.config as run_config
import selector.selector_config as selector_config
from bench.drive.config import REGIME_KNOBS, Clock, EcuKind, PilotKind, RunConfig, build_config
from bench.drive.run_folder import RunFolder
from can_dbc.codec import Codec
from selector.config_checks import ConfigError
from selector.selector_config import CoefficientMode, Strategy


def test_the_choices_of_a_run_are_enums_from_their_strings():
    default = RunConfig()
    assert default.strategy is Strategy.INTERPOLATION and default.pilot is PilotKind.NETS
    assert default.ecu is EcuKind.EMULATOR and default.clock is Clock.LOCKSTEP
    assert default.interpolation is CoefficientMode.TURN_DISTANCE
    given = RunConfig(strategy="basic", pilot="expert", ecu="inprocess", clock="lockstep")
    assert (given.strategy, given.pilot, given.ecu) == (Strategy.BASIC, PilotKind.EXPERT, EcuKind.INPROCESS)
    with pytest.raises(ConfigError, match=r"^`clock` must be one of lockstep, realtime, got 'sometimes'$"):
        RunConfig(clock="sometimes")


def test_config_json_records_the_enums_as_strings_and_reads_back(tmp_path):
    config = RunConfig(strategy="hybrid", ecu="external", clock="realtime", interface="socketcan", channel="can0",
                       bus_kwargs={"bitrate": 500000}, run_id="demo")
    path = RunFolder(tmp_path).write_config(config)
    run = json.loads(path.read_text())["run"]
    assert run["strategy"] == "hybrid" and run["ecu"] == "external" and run["clock"] == "realtime"
    assert run["pilot"] == "nets" and run["interpolation"] == "turn_distance" and run["on_capture_loss"] == "continue"
    assert all(type(v) in (str, int, float, bool, dict) for k, v in run.items() if k not in REGIME_KNOBS), run
    assert [run[k] for k in REGIME_KNOBS] == [None] * 4  # not set: the regime's values
    again = tmp_path / "again.json"
    again.write_text(json.dumps(run))
    assert build_config(again) == config  # the same keys and strings as a --config file


def test_floats_written_with_an_exponent_read_back(tmp_path):
    """Python's json writes 0.00001 as 1e-05, which YAML 1.1 reads as a string: a run's own
    config.json with such a float was refused (`fault_drop_pct` must be a float, got '1e-05')."""
    config = RunConfig(fault_drop_pct=0.00001, time_limit=100.0)
    path = RunFolder(tmp_path).write_config(config)
    assert "1e-05" in path.read_text()
    assert build_config(path, out=str(tmp_path / "again")).fault_drop_pct == 0.00001
    written = tmp_path / "run.yaml"
    written.write_text("time_limit: 1e2\nfault_drop_pct: 2.5E-1\nlayout: 1e2x\n")  # the last no number
    read = build_config(written)
    assert (read.time_limit, read.fault_drop_pct, read.layout) == (100.0, 0.25, "1e2x")


def test_a_config_file_with_a_bad_choice_names_its_file_line_and_key(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("layout: loop\nstrategy: fastest\n")
    with pytest.raises(ConfigError) as caught:
        build_config(path)
    assert str(caught.value) == (f"{path}:2: `strategy` must be one of basic, transition, interpolation, hybrid, "
                                 "interface, got 'fastest'")
    path.write_text("pilot: expert\nbus_interface: socketcan\n")
    with pytest.raises(ConfigError, match=rf"^{path}:2: `bus_interface` is now `interface`"):
        build_config(path)


@pytest.mark.parametrize("line, says", [
    ("camera_backend: Tiny", "camera_backend must be 'tiny' or 'homography', got 'Tiny'"),
    ('capture_formats: "log,,asc"', "capture_formats: unknown format(s) ''"),
    ('route_requests: "abc"', "route_requests: route request 1 'abc'"),
])
def test_run_configs_own_checks_name_the_file_and_line(tmp_path, line, says):
    """RunConfig's checks of a value (not of its type) said what but not where it came from."""
    path = tmp_path / "run.yaml"
    path.write_text(f"layout: loop\n{line}\n")
    with pytest.raises(ConfigError) as caught:
        build_config(path)
    assert str(caught.value).startswith(f"{path}:2: {says}")


def test_gui_without_a_display_is_one_line(tmp_path, monkeypatch):
    """PyBullet's GUI without a display prints "cannot connect to X server" and ends the process."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    path = tmp_path / "run.yaml"
    path.write_text("gui: true\n")
    with pytest.raises(ConfigError, match=rf"^{path}:1: gui: PyBullet's window needs a display"):
        build_config(path)
    monkeypatch.setenv("DISPLAY", ":0")
    assert build_config(path).gui is True


def test_a_wrong_type_says_what_it_must_be_in_words(tmp_path):
    path = tmp_path / "run.yaml"
    for line, says in (("seed: 1.5", "`seed` must be an integer, got 1.5"), ("time_limit: x", "`time_limit` must be "
                                                                              "a number, got 'x'"),
                       ("gui: 1", "`gui` must be true or false, got 1"), ("bus_kwargs: 5", "must be a mapping")):
        path.write_text(line + "\n")
        with pytest.raises(ConfigError, match=re.escape(says)):
            build_config(path)


def test_strategy_is_the_one_list_of_strategies():
    from bench.cli.main import _strategies
    from bench.evaluation.campaign import default_arms
    from bench.evaluation.report import ORDER

    assert not hasattr(run_config, "STRATEGIES")
    assert _strategies("all", RunConfig(), False) == list(Strategy)
    assert [a.strategy for a in default_arms()] == list(Strategy)
    assert ORDER == tuple(s.value for s in Strategy)


def test_one_config_error_type_under_one_name():
    assert "ConfigError" not in run_config.__all__ and "ConfigError" not in selector_config.__all__
    assert run_config.ConfigError is selector_config.ConfigError is ConfigError


def test_the_plant_of_a_run_is_built_in_one_place():
    from bench.drive.plant_setup import PLANT_HZ, bench_plant_config, plant_config_for
    from bench.plant.camera import CameraConfig

    assert PLANT_HZ == round(1 / Codec().cycle_time_s("VehicleState"))  # the DBC's plant cycle
    camera = CameraConfig(backend="homography")
    plant = plant_config_for(RunConfig(seed=7), camera)
    assert plant.control_hz == PLANT_HZ and plant.seed == 7 and plant.camera is camera and not plant.gui
    assert bench_plant_config().control_hz == PLANT_HZ


def test_drive_expert_is_gone():  # drive_configured drives the expert (tests/nodes/test_can_loop.py)
    import bench.drive.run as run

    assert not hasattr(run, "drive_expert")


def test_a_key_yaml_reads_as_a_number_is_named_with_its_line(tmp_path):
    # `1: 2` in a config file was "unknown key `1`" without the line it is on
    from selector.config_checks import ConfigError

    from bench.drive.config import build_config

    path = tmp_path / "run.yaml"
    path.write_text("ecu: inprocess\n1: 2\n")
    with pytest.raises(ConfigError, match=rf"^{path}:2: unknown key `1` "):
        build_config(path)
