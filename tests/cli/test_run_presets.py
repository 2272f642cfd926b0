"""`python -m bench run --regime a,b`: one preset after the other into OUT/<preset>/<strategy>/, a
report per preset and the combined one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import bench.cli.main as cli
from selector.config_checks import ConfigError


def _args(*argv: str):
    return cli.build_parser().parse_args(["run", *argv])


def test_several_presets_go_to_their_own_folders(tmp_path):
    base, plan = cli.run_plan(_args("--regime", "robust, paper", "--strategy", "basic,hybrid", "--out", str(tmp_path)))
    assert Path(base.out) == tmp_path
    assert [p for p, _ in plan] == ["robust", "paper"]
    for preset, configs in plan:
        assert [c.regime for c in configs] == [preset, preset]
        assert [Path(c.out) for c in configs] == [tmp_path / preset / "basic", tmp_path / preset / "hybrid"]
    _, [(preset, configs)] = cli.run_plan(_args("--regime", "paper", "--strategy", "basic", "--out", str(tmp_path)))
    assert preset == "paper" and configs[0].regime == "paper" and Path(configs[0].out) == tmp_path / "basic"
    _, [(preset, configs)] = cli.run_plan(_args("--strategy", "basic", "--out", str(tmp_path)))
    assert preset is None and Path(configs[0].out) == tmp_path / "basic"  # no --regime: as before


@pytest.mark.parametrize("text, says", [
    (",", "--regime: give a preset name or YAML path"),
    ("paper,paper", "two presets would share a folder"),
    ("a/fast.yaml,b/fast.yml", "two presets would share a folder"),
])
def test_bad_preset_lists(text, says):
    with pytest.raises(ConfigError, match=says):
        cli.run_plan(_args("--regime", text))


@pytest.mark.slow
def test_run_writes_each_preset_and_the_combined_report(tmp_path, capsys):
    out = tmp_path / "paper-route"
    assert cli.main(["run", "--regime", "robust,paper", "--strategy", "basic", "--ecu", "inprocess",
                     "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    for preset in ("robust", "paper"):
        summary = json.loads((out / preset / "basic" / "summary.json").read_text())
        assert summary["result"] in ("clean", "success", "failed") and "mse_after_launch" in summary
        assert json.loads((out / preset / "basic" / "config.json").read_text())["run"]["regime"] == preset
        assert (out / preset / "report.html").is_file()
        assert f"{preset}/basic" in printed  # the result line names the preset
    combined = json.loads((out / "report.json").read_text())
    assert set(combined["presets"]) == {"robust", "paper"}
    assert combined["presets"]["paper"]["runs"]["basic"]["switches"]
    assert "robust/report.html" in (out / "report.html").read_text()  # links each preset's own report
    assert any(line.startswith("report   ") and line.rstrip().endswith("report.json, report_figures/")
               for line in printed.splitlines())
