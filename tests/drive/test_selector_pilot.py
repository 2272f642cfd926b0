"""The closed loop with the shipped networks: camera -> networks -> Behavior Selector -> CAN -> plant."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from bench.drive.config import RunConfig, Strategy
from bench.drive.metrics import read_time_series
from bench.drive.regime import PRESETS_FILE as REGIMES, load_regime
from bench.drive.run import drive_configured, prepare
from bench.drive.selector_pilot import SelectorPilot, build_selector_pilot
from can_dbc.codec import Codec
from selector.route_tracker import RouteTracker

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "nets" / "weights" / "robust"


def _run(tmp_path, strategy: str, **kw):
    config = RunConfig(layout="paper", out=str(tmp_path / strategy), strategy=strategy, ecu="inprocess", **kw)
    run = prepare(config)
    return config, drive_configured(config, run, log=lambda line: None)


@pytest.mark.slow
@pytest.mark.parametrize("strategy", [s.value for s in Strategy])
def test_every_strategy_drives_the_paper_route_and_writes_its_results(tmp_path, strategy):
    config, driven = _run(tmp_path, strategy)
    out = Path(config.out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["strategy"] == strategy and summary["pilot"] == "nets"
    assert summary["completion_pct"] > 20, summary  # it drove (success is the evaluation's business)
    assert summary["compute_ms_per_cycle"]["mean"] > 0
    switches = json.loads((out / "switches.json").read_text())
    assert len(switches) == summary["switches"] >= 1
    assert all(s["strategy"] == strategy for s in switches)
    series = read_time_series(out / "series.csv")
    assert set(series["behavior"]) <= {"FOLLOW_LANE", "TURN_LEFT", "TURN_RIGHT", "CROSS_CROSSING", "TRANSITION",
                                       "STOP"}
    if strategy in ("interpolation", "hybrid"):
        assert series["blend"].max() > 0.5  # it blends
        two = [n for n in series["networks"] if "+" in str(n)]
        assert two, "interpolation never ran two networks at once"
    else:
        assert series["blend"].max() == 0.0
    if strategy in ("transition", "hybrid"):
        assert "TRANSITION" in set(series["behavior"]) or series["blend"].max() > 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["run"]["strategy"] == strategy and cfg["selector"]["strategy"] == strategy


@pytest.mark.slow
def test_drive_commands_on_the_bus_carry_behaviour_and_blend(tmp_path):
    config = RunConfig(layout="paper", out=str(tmp_path / "bus"), strategy="interpolation", time_limit=6.0)
    drive_configured(config, prepare(config), log=lambda line: None)
    codec = Codec()
    frames = [codec.decode(m) for m in can.LogReader(str(Path(config.out) / "can.log"))
              if m.arbitration_id == codec.frame_id("DriveCommand")]
    series = read_time_series(Path(config.out) / "series.csv")
    n = min(len(frames), len(series["t"]))
    assert n > 200
    names = {0: "FOLLOW_LANE", 1: "TURN_LEFT", 2: "TURN_RIGHT", 3: "CROSS_CROSSING", 4: "TRANSITION", 5: "STOP"}
    behaviours = [names[int(f.signals["Behavior"]) if not isinstance(f.signals["Behavior"], str)
                        else _value(codec, f.signals["Behavior"])] for f in frames[:n]]
    assert behaviours == list(series["behavior"][:n])
    blends = np.array([float(f.signals["Blend"]) for f in frames[:n]])
    assert np.abs(blends - series["blend"][:n]).max() <= 0.0025 + 1e-9  # the DBC's 0.005 resolution
    assert blends.max() > 0.3


def _value(codec: Codec, label) -> int:
    return int(getattr(label, "value", label))


def test_the_pilot_does_not_use_the_pose(tmp_path):
    config = RunConfig(layout="paper", out=str(tmp_path), strategy="interpolation")
    run = prepare(config)
    pilot_a, _, _ = build_selector_pilot(config, run, log=lambda line: None)
    pilot_b, _, _ = build_selector_pilot(config, run, log=lambda line: None)
    frame = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    x, y, yaw = run.route.start_pose
    progress = RouteTracker(run.route).update(x + math.cos(yaw), y + math.sin(yaw), yaw)  # 1 m in
    for pilot in (pilot_a, pilot_b):
        pilot.on_frame(0.0, frame)
    a = pilot_a.command(1.0, 2.0, 0.3, 1.5, progress)
    b = pilot_b.command(-50.0, 99.0, -2.0, 1.5, progress)
    assert a == b


def test_turn_distance_mismatch_is_warned_and_recorded(tmp_path):
    manifest = json.loads((WEIGHTS / "manifest.json").read_text())
    trained = float(manifest["turn_distance"])
    config = RunConfig(layout="paper", out=str(tmp_path), strategy="basic", turn_distance=trained * 2)
    lines = []
    pilot, _, effective = build_selector_pilot(config, prepare(config), log=lines.append)
    said = f"turn_distance: run {trained * 2:g} m, weights trained with {trained:g} m"
    assert f"regime   WARNING {said}" in lines, lines
    assert math.isclose(effective["selector"]["turn_distance"], trained * 2)
    assert said in effective["networks"]["regime_mismatch"] and said in pilot.regime.mismatch


def _weights_of_regime(tmp_path, regime: dict | None) -> Path:
    """The shipped networks with a manifest that says they were trained in `regime`."""
    folder = tmp_path / "weights"
    shutil.copytree(WEIGHTS, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["regime"] = regime
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def test_a_run_warns_where_its_regime_differs_from_the_weights(tmp_path):
    paper = load_regime("paper").to_dict()
    weights = _weights_of_regime(tmp_path, paper)
    config = RunConfig(layout="paper", out=str(tmp_path / "run"), strategy="basic", weights=str(weights))
    run = prepare(config)
    lines = []
    pilot, _, effective = build_selector_pilot(config, run, log=lines.append)
    expected = load_regime("robust").differences(load_regime("paper"))
    assert [line for line in lines if line.startswith("regime   WARNING ")] == [
        f"regime   WARNING {d}" for d in expected]
    assert list(pilot.regime.mismatch) == expected == effective["networks"]["regime_mismatch"]
    assert effective["networks"]["regime"] == "paper"
    lines.clear()
    matching = RunConfig(layout="paper", out=str(tmp_path / "run"), strategy="basic", weights=str(weights),
                         regime="paper")
    pilot, _, effective = build_selector_pilot(matching, run, log=lines.append)
    assert not [line for line in lines if "WARNING" in line] and pilot.regime.mismatch == ()
    assert effective["networks"]["regime_mismatch"] == []


def test_the_selector_plans_with_the_regime_and_within_its_ecu(tmp_path):
    config = RunConfig(layout="paper", out=str(tmp_path), strategy="interface")
    run = prepare(config)
    _, plant, effective = build_selector_pilot(config, run, log=lambda line: None)
    today = effective["selector"]
    assert (today["transition_speed"], today["stop_decel"], today["comfort_decel"]) == (1.0, 1.5, 1.0)
    assert today["stop_distance"] == pytest.approx(2.0 ** 2 / (2 * 1.5)) and plant.grip == 0.6
    soft = RunConfig(layout="paper", out=str(tmp_path), strategy="interface", ecu_max_decel=1.2, grip=0.45)
    pilot, plant, effective = build_selector_pilot(soft, run, log=lambda line: None)
    cfg = effective["selector"]
    assert cfg["stop_decel"] == pytest.approx(0.6) and cfg["comfort_decel"] == pytest.approx(0.6)
    assert cfg["stop_distance"] == pytest.approx(2.0 ** 2 / (2 * 0.6))  # the Stop window follows the ECU's braking
    assert pilot.stop_decel == pytest.approx(0.6) and plant.grip == 0.45
    # the shipped weights carry the regime they were trained in: the softer run is told so
    assert pilot.regime.mismatch == ("ecu_max_decel: run 1.2 m/s^2, weights trained with 3 m/s^2",
                                     "grip: run 0.45, weights trained with 0.6")
    regime_file = tmp_path / "slow_turns.yaml"
    regime_file.write_text(REGIMES.read_text().split("\npaper:")[0].replace("turn_speed: 1.0", "turn_speed: 0.8"))
    slow = RunConfig(layout="paper", out=str(tmp_path), strategy="transition", regime=str(regime_file))
    _, _, effective = build_selector_pilot(slow, run, log=lambda line: None)
    assert effective["selector"]["transition_speed"] == 0.8


@pytest.mark.slow
def test_the_mismatch_warning_from_the_command_line_and_in_the_run_folder(tmp_path):
    weights = _weights_of_regime(tmp_path, load_regime("paper").to_dict())
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--out", str(out), "--strategy", "basic",
                           "--ecu", "inprocess", "--weights", str(weights), "--time-limit", "1",
                           "--ecu-max-decel", "2.5"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    expected = load_regime("robust").with_overrides(ecu_max_decel=2.5).differences(load_regime("paper"))
    assert expected[0] == "cruise_speed: run 2 m/s, weights trained with 2.3 m/s"
    assert "ecu_max_decel: run 2.5 m/s^2, weights trained with 3 m/s^2" in expected
    warned = [line.strip() for line in proc.stdout.splitlines() if "WARNING" in line]
    assert warned == [f"regime   WARNING {d}" for d in expected], proc.stdout
    summary = json.loads((out / "basic" / "summary.json").read_text())
    assert summary["regime"] == "robust" and summary["regime_mismatch"] == expected
    config = json.loads((out / "basic" / "config.json").read_text())
    assert config["regime"] == load_regime("robust").with_overrides(ecu_max_decel=2.5).to_dict()
    assert config["run"]["regime"] == "robust" and config["run"]["ecu_max_decel"] == 2.5


def test_cli_names_a_missing_weights_folder(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--out", str(tmp_path / "x"), "--strategy", "basic",
                           "--ecu", "inprocess", "--weights", str(tmp_path / "no-such-weights")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "no-such-weights" in proc.stderr and "manifest" in proc.stderr


def test_braking_too_weak_for_the_stop_window_names_the_regime_knob(tmp_path):
    """An ECU braking limit within its range but too weak for the Stop window: the error names
    ecu_max_decel and the least that works (it named the selector's derived stop_distance), and
    that least drives."""
    from selector.config_checks import ConfigError

    with pytest.raises(ConfigError, match=r"ecu_max_decel 0\.01 m/s\^2 \(--ecu-max-decel or the regime file\).*"
                                          r"give at least 0\.4 m/s\^2"):
        _run(tmp_path, "basic", ecu_max_decel=0.01, time_limit=1.0)
    _, driven = _run(tmp_path, "basic", ecu_max_decel=0.4, time_limit=1.0)
    assert driven.result.summary.duration > 0


def test_a_ground_texture_other_than_the_weights_is_refused(tmp_path):
    """--texture-px-per-m 32 gave the networks frames of another texture than they were trained on
    (256 px/m): the lateral error doubled, without a word. It is a camera setting like the others."""
    from nets.weights import WeightsError

    with pytest.raises(WeightsError, match=r"texture_px_per_m: 32\.0 != 256\.0"):
        _run(tmp_path, "basic", texture_px_per_m=32.0, time_limit=1.0)
