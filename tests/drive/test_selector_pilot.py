"""The closed loop with the shipped networks: camera -> networks -> Behavior Selector -> CAN -> plant."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from bench.drive.config import RunConfig, Strategy
from bench.drive.metrics import read_time_series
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
    _, _, effective = build_selector_pilot(config, prepare(config), log=lines.append)
    assert any("warning" in line and str(trained) in line for line in lines), lines
    assert math.isclose(effective["selector"]["turn_distance"], trained * 2)
    assert effective["networks"]["turn_distance_warning"]


def test_cli_names_a_missing_weights_folder(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--out", str(tmp_path / "x"), "--strategy", "basic",
                           "--ecu", "inprocess", "--weights", str(tmp_path / "no-such-weights")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "no-such-weights" in proc.stderr and "manifest" in proc.stderr
