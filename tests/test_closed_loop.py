"""The per-network closed-loop check (`python -m nets.closed_loop`), one trial per network."""

from __future__ import annotations

import pytest

from nets.closed_loop import HOLDOUT_SEED_BASE, MIN_HANDOVER_S, NETWORKS, run_trials


@pytest.mark.slow
def test_one_trial_per_network_hands_over_inside_the_window(tmp_path):
    trials = run_trials("nets/weights", 1, tmp_path, seed=7, progress=False)
    assert [t.behavior for t in trials] == [b.name for b in NETWORKS]
    for t in trials:
        assert t.window[0] >= MIN_HANDOVER_S
        assert t.handover_speed is not None and t.handover_speed > 0.3  # handed over moving, not at rest
        assert int(t.layout.split("-")[1]) >= HOLDOUT_SEED_BASE  # a held-out layout
        assert t.reason == "ok" or not t.success


def test_only_the_networks_asked_for(tmp_path):
    from selector.behaviors import Behavior

    trials = run_trials("nets/weights", 1, tmp_path, seed=3, progress=False, behaviors=(Behavior.TURN_RIGHT,))
    assert [t.behavior for t in trials] == ["TURN_RIGHT"]


def test_cli_names_an_unknown_network(capsys):
    from nets.closed_loop import main

    with pytest.raises(SystemExit) as exc:
        main(["--behaviors", "turn_right,reverse"])
    assert exc.value.code == 2 and "unknown REVERSE" in capsys.readouterr().err
