"""The operating regime (issue 11): presets in regimes.yaml, a regime file, validation with the
file, line and key, the comparison a run makes with its weights' regime, and what a regime sets
for the expert and the speed label."""

from __future__ import annotations

import math
import textwrap
from dataclasses import replace

import pytest

from bench.drive.config import RunConfig, build_config
from bench.drive.expert import ExpertConfig, expert_config, followable_speed
from bench.drive.regime import (ENTRY_BEHAVIORS, NO_REGIME, PRESETS_FILE, Entry, Regime, SpeedLabel, load_regime,
                                preset_names, weights_mismatch)
from selector.config_checks import ConfigError

ROBUST = load_regime("robust")
PAPER = load_regime("paper")


def test_both_presets_load_with_the_numbers_of_the_issue():
    assert preset_names() == ("robust", "paper")
    for r in (ROBUST, PAPER):
        assert (r.turn_speed, r.cross_speed) == (1.0, 1.5)
        assert (r.ecu_max_accel, r.ecu_max_decel, r.ecu_max_steer_rate) == (2.0, 3.0, 6.0)
        assert (r.grip, r.turn_distance, r.speed_label, r.label_horizon_s) == (0.6, 0.6, SpeedLabel.FOLLOWABLE, 0.2)
        assert tuple(r.entry) == ENTRY_BEHAVIORS
        assert r.entry["follow_lane"] == Entry(r.entry["follow_lane"].speed, 10.0, 0.05, True)
    assert ROBUST.cruise_speed == 2.0 and PAPER.cruise_speed == 2.3
    assert ROBUST.entry["follow_lane"].speed == (0.0, 2.2) and PAPER.entry["follow_lane"].speed == (0.0, 2.5)
    for b in ("turn_left", "turn_right", "cross_crossing"):
        assert ROBUST.entry[b] == Entry((0.6, 2.0), 10.0, 0.05, True)
    assert PAPER.entry["turn_left"] == PAPER.entry["turn_right"] == Entry((0.95, 1.05), 0.0, 0.0, False)
    assert PAPER.entry["cross_crossing"] == Entry((1.45, 1.55), 0.0, 0.0, False)
    # the paper's cruise: below the grip limit sqrt(mu g R) of the tightest Follow Lane bend (1.0 m)
    assert PAPER.cruise_speed < math.sqrt(PAPER.grip * 9.81 * RunConfig().turn_max_radius)


def test_robust_is_the_bench_of_before_regimes():
    """The robust regime's expert, ECU and plant are the defaults the bench had."""
    from bench.ecu.low_level import ActuatorLimits
    from vehicle_urdf.car_spec import DEFAULT_CAR

    assert expert_config(ROBUST) == ExpertConfig()
    assert ROBUST.actuator_limits() == ActuatorLimits()
    assert ROBUST.grip == DEFAULT_CAR.tyre_friction


def _file(tmp_path, text: str, name: str = "mine.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _one_regime(**changes) -> str:
    """regimes.yaml's robust regime as a file of its own, named `mine`, with lines replaced."""
    text = PRESETS_FILE.read_text().split("\npaper:")[0]
    text = text[text.index("robust:"):].replace("robust:", "mine:", 1)
    for old, new in changes.items():
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def test_a_regime_file_holds_one_regime_and_loads_by_its_path(tmp_path):
    path = _file(tmp_path, _one_regime(**{"ecu_max_decel: 3.0": "ecu_max_decel: 1.2"}))
    mine = load_regime(str(path))
    assert mine.name == "mine" and mine.ecu_max_decel == 1.2
    assert replace(mine, name="robust", ecu_max_decel=3.0) == ROBUST
    two = _file(tmp_path, PRESETS_FILE.read_text(), "two.yaml")
    with pytest.raises(ConfigError, match=r"a regime file holds one regime, this one 2 \(robust, paper\)"):
        load_regime(str(two))
    with pytest.raises(ConfigError, match=r"unknown regime 'fast' \(presets: robust, paper"):
        load_regime("fast")
    with pytest.raises(ConfigError, match="cannot read"):
        load_regime(str(tmp_path / "missing.yaml"))


def test_a_regime_file_takes_floats_with_an_exponent(tmp_path):
    path = _file(tmp_path, _one_regime(**{"grip: 0.6": "grip: 6e-1"}))
    assert load_regime(str(path)).grip == 0.6


@pytest.mark.parametrize("name", ["../../../tmp", "a/b", ".x", "'two words'"])
def test_a_regime_name_that_is_no_plain_name_is_refused(tmp_path, name):
    """The name is the weights' folder (nets/weights/<name>): `../../../tmp` pointed outside it."""
    path = _file(tmp_path, _one_regime().replace("mine:", f"{name}:", 1))
    with pytest.raises(ConfigError, match=r":1: a regime's name is 1-64 letters"):
        load_regime(str(path))


def _line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.parametrize("old, new, says", [
    ("ecu_max_decel: 3.0", "ecu_max_decel: .nan",
     "mine.ecu_max_decel must be a finite number in (0, 20] m/s^2, got nan"),
    ("grip: 0.6", "grip: -0.1", "mine.grip must be a finite number in (0, 2], got -0.1"),
    ("cruise_speed: 2.0", "cruise_speed: fast", "mine.cruise_speed must be a finite number in (0, 3] m/s, got 'fast'"),
    ("label_horizon_s: 0.2", "label_horizon_z: 0.2", "unknown key `mine.label_horizon_z`"),
    ("speed_label: followable", "speed_label: guessed", "`mine.speed_label` must be one of followable, setpoint"),
    ("{speed: [0.6, 2.0], heading_deg: 10.0", "{speed: [2.0, 0.6], heading_deg: 10.0",
     "`mine.entry.turn_left.speed` [lo, hi]: lo 2 > hi 0.6"),
    ("heading_deg: 10.0, offset_m: 0.05, noise: true}\n    turn_right",
     "heading_deg: 100.0, offset_m: 0.05, noise: true}\n    turn_right",
     "mine.entry.turn_left.heading_deg must be a finite number in [0, 90] deg, got 100.0"),
    ("offset_m: 0.05, noise: true}\n    cross", "offset_m: 0.05, noise: yes please}\n    cross",
     "`mine.entry.turn_right.noise` must be true or false"),
    ("cross_crossing: {speed", "cross_crossings: {speed", "unknown key `mine.entry.cross_crossings`"),
    ("{speed: [0.0, 2.2], heading_deg", "{speed: [0.0, 2.2], spread: 1, heading_deg",
     "unknown key `mine.entry.follow_lane.spread`"),
    ("cross_speed: 1.5", "cross_speed: 2.5", "speeds must satisfy turn_speed <= cross_speed <= cruise_speed"),
])
def test_a_bad_regime_is_one_error_naming_the_file_line_and_key(tmp_path, old, new, says):
    text = _one_regime(**{old: new})
    path = _file(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        load_regime(str(path))
    message = str(caught.value)
    assert message.startswith(f"{path}:{_line_of(text, new.splitlines()[0])}: ") and says in message, message
    assert "\n" not in message


def test_a_regime_lacking_a_key_is_refused_by_name(tmp_path):
    text = _one_regime(**{"  grip: 0.6                # tyre friction coefficient of the plant\n": ""})
    with pytest.raises(ConfigError, match=r"mine.yaml:1: regime 'mine' lacks `mine.grip`"):
        load_regime(str(_file(tmp_path, text)))


def test_to_dict_reads_back_and_differences_say_run_against_weights():
    assert Regime.from_dict(PAPER.to_dict(), "x") == PAPER
    assert ROBUST.differences(ROBUST) == [] and ROBUST.differences(replace(ROBUST, name="other", description="")) == []
    lowered = ROBUST.with_overrides(ecu_max_decel=1.2, grip=0, turn_distance=None)
    assert lowered.differences(ROBUST) == ["ecu_max_decel: run 1.2 m/s^2, weights trained with 3 m/s^2"]
    lines = ROBUST.differences(PAPER)
    assert lines[0] == "cruise_speed: run 2 m/s, weights trained with 2.3 m/s"
    assert "entry.turn_right.speed: run [0.6, 2] m/s, weights trained with [0.95, 1.05] m/s" in lines
    assert "entry.cross_crossing.noise: run on, weights trained with off" in lines
    assert len(lines) == 1 + 1 + 3 * 4  # cruise, Follow Lane's speeds, the other three entries entirely
    with pytest.raises(ConfigError, match=r"^the manifest: a regime's name is text"):
        Regime.from_dict({"cruise_speed": 2.0}, "the manifest")
    bad = {**PAPER.to_dict(), "grip": math.inf}
    with pytest.raises(ConfigError, match=r"^m.json: regime: grip must be a finite number in \(0, 2\], got inf$"):
        weights_mismatch(ROBUST, {"regime": bad}, "m.json")


def test_weights_without_a_regime_are_said_so_and_their_turn_distance_still_checked():
    assert weights_mismatch(ROBUST, {"turn_distance": 0.6}) == [f"{NO_REGIME}: only their Turn Distance is checked"]
    short = ROBUST.with_overrides(turn_distance=0.3)
    assert weights_mismatch(short, {"turn_distance": 0.6})[1] == "turn_distance: run 0.3 m, weights trained with 0.6 m"
    assert weights_mismatch(short, {"regime": ROBUST.to_dict()}) == [
        "turn_distance: run 0.3 m, weights trained with 0.6 m"]
    assert weights_mismatch(ROBUST, {"regime": ROBUST.to_dict()}) == []


def test_the_followable_label_on_a_hand_computed_case():
    cfg = ExpertConfig()  # planned accel 1.0, braking 1.5 m/s^2; tau 0.2 s: at most +0.2 / -0.3 m/s from v
    assert followable_speed(2.0, 1.0, cfg, 0.2) == pytest.approx(1.2)  # launch: v + accel tau
    assert followable_speed(1.0, 2.0, cfg, 0.2) == pytest.approx(1.7)  # braking into a turn: v - decel tau
    assert followable_speed(1.1, 1.0, cfg, 0.2) == 1.1  # within reach: the target itself
    assert followable_speed(0.0, 0.1, cfg, 0.2) == 0.0  # to a stop near standstill
    soft = expert_config(ROBUST.with_overrides(ecu_max_decel=1.2))
    assert soft.decel == pytest.approx(0.6)  # the plan never brakes beyond half the ECU's limit
    assert followable_speed(1.0, 2.0, soft, 0.2) == pytest.approx(1.88)


def test_a_run_has_an_effective_regime_from_its_preset_and_knobs(tmp_path):
    base = RunConfig()
    assert base.regime == "robust" and base.weights == "" and base.weights_folder().endswith("nets/weights/robust")
    assert base.effective_regime(weights_turn_distance=0.6) == ROBUST
    run = build_config(None, regime="paper", ecu_max_decel=1.2, ecu_max_accel=1.5, grip=0.4, turn_distance=0.3)
    eff = run.effective_regime(weights_turn_distance=0.6)
    assert (eff.name, eff.cruise_speed, eff.ecu_max_decel, eff.ecu_max_accel, eff.grip, eff.turn_distance) == (
        "paper", 2.3, 1.2, 1.5, 0.4, 0.3)
    assert build_config(None, regime="paper").effective_regime(weights_turn_distance=0.9).turn_distance == 0.9
    assert build_config(None, regime="paper").weights_folder().endswith("nets/weights/paper")
    assert build_config(None, weights="w", regime="paper").weights_folder() == "w"
    with pytest.raises(ConfigError, match=r"^command line: --regime: unknown regime 'fast'"):
        build_config(None, regime="fast")
    with pytest.raises(ConfigError, match=r"^command line: --ecu-max-decel must be a finite number in \(0, 20\]"):
        build_config(None, ecu_max_decel=math.nan)
    config = _file(tmp_path, "regime: paper\ngrip: 9\n", "run.yaml")
    with pytest.raises(ConfigError, match=rf"^{config}:2: grip must be a finite number in \(0, 2\], got 9.0$"):
        build_config(config)
    bad = _file(tmp_path, _one_regime(**{"grip: 0.6": "grip: 0"}))
    with pytest.raises(ConfigError, match=rf"^{bad}:\d+: mine.grip must be"):
        build_config(None, regime=str(bad))


@pytest.mark.parametrize("args, says", [
    (["--regime", "fastest"], "error: command line: --regime: unknown regime 'fastest' (presets: robust, paper"),
    (["--ecu-max-decel", "nan"], "error: command line: --ecu-max-decel must be a finite number in (0, 20] m/s^2"),
    (["--grip", "-1"], "error: command line: --grip must be a finite number in (0, 2], got -1.0"),
])
def test_bad_regime_flags_of_a_run_are_one_line_and_exit_2(tmp_path, args, says):
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--out", str(tmp_path), *args],
                          cwd=Path(__file__).resolve().parents[2], capture_output=True, text=True, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("pybullet build")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    assert lines[0].startswith(says), lines
