"""The per-network closed-loop check (`python -m bench.evaluation.closed_loop`), one trial per network."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench.evaluation.closed_loop import HOLDOUT_SEED_BASE, MIN_HANDOVER_S, NETWORKS, run_trials

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_one_trial_per_network_hands_over_inside_the_window(tmp_path):
    trials = run_trials("nets/weights/robust", 1, tmp_path, seed=7, progress=False)
    assert [t.behavior for t in trials] == [b.name for b in NETWORKS]
    for t in trials:
        assert t.window[0] >= MIN_HANDOVER_S
        assert t.handover_speed is not None and t.handover_speed > 0.3  # handed over moving, not at rest
        assert int(t.layout.split("-")[1]) >= HOLDOUT_SEED_BASE  # a held-out layout
        assert t.reason == "ok" or not t.success


def test_only_the_networks_asked_for(tmp_path):
    from selector.behaviors import Behavior

    trials = run_trials("nets/weights/robust", 1, tmp_path, seed=3, progress=False, behaviors=(Behavior.TURN_RIGHT,))
    assert [t.behavior for t in trials] == ["TURN_RIGHT"]


def test_cli_names_an_unknown_network(capsys):
    from bench.evaluation.closed_loop import main

    assert main(["--behaviors", "turn_right,reverse"]) == 2
    assert "unknown reverse (known: follow_lane" in capsys.readouterr().err


@pytest.mark.parametrize("args, names", [
    (["--trials", "0"], "--trials"),  # was a ZeroDivisionError after the (empty) trials
    (["--trials", "-3"], "--trials"),
    (["--weights", "no-such-folder"], "manifest missing"),
])
def test_cli_refuses_bad_input_in_one_line(args, names):
    proc = subprocess.run([sys.executable, "-m", "bench.evaluation.closed_loop", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert names in proc.stderr


def test_no_trials_is_refused_by_the_api_too(tmp_path):
    with pytest.raises(ValueError, match="trials"):
        run_trials("nets/weights/robust", 0, tmp_path, progress=False)


def test_every_option_has_help():
    from bench.evaluation.closed_loop import build_parser

    options = {a.option_strings[-1]: a.help for a in build_parser()._actions}
    assert {"--weights", "--trials", "--seed", "--behaviors", "--out"} <= set(options)
    assert all(options.values()), [flag for flag, text in options.items() if not text]


def test_cli_names_an_out_that_is_a_file(tmp_path):
    afile = tmp_path / "afile"
    afile.touch()
    proc = subprocess.run([sys.executable, "-m", "bench", "closed-loop", "--out", str(afile), "--trials", "1"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"python -m bench closed-loop: error: --out: cannot write to {afile}: File exists"], proc.stderr


def test_the_closed_loop_checks_the_networks_in_their_own_regime():
    """The paper weights were checked with the robust expert (cruise 2.0, not 2.3), without a word."""
    from bench.evaluation.closed_loop import trained_regime
    from nets.weights import read_manifest

    assert trained_regime(read_manifest("nets/weights/paper"), "nets/weights/paper").cruise_speed == 2.3
    assert trained_regime(read_manifest("nets/weights/robust"), "nets/weights/robust").name == "robust"
    assert trained_regime({"regime": None}, "old").name == "robust"  # weights from before regimes
