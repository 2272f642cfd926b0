"""`python -m bench run --regime a,b`: one preset after the other into OUT/<preset>/<strategy>/, a
report per preset and the combined one. Until RunConfig has its `regime` field (the regime
module's), a stand-in config class with that one field more takes its place here."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

import pytest

import bench.cli.main as cli
from bench.drive.config import RunConfig, build_config
from selector.config_checks import ConfigError

HAS_REGIME = "regime" in {f.name for f in fields(RunConfig)}


@dataclass(frozen=True)
class RegimeRunConfig(RunConfig):
    regime: str = "robust"  # a preset name or YAML path (RunConfig.regime's meaning)


def _with_regime(file=None, **overrides) -> RunConfig:
    regime = overrides.pop("regime", None)
    base = build_config(file, **overrides)
    return RegimeRunConfig(**{f.name: getattr(base, f.name) for f in fields(base)}, regime=regime or "robust")


@pytest.fixture
def regime_field(monkeypatch):
    """RunConfig with its `regime` field: the real one once it has it, else the stand-in."""
    if not HAS_REGIME:
        monkeypatch.setattr(cli, "build_config", _with_regime)


def _args(*argv: str):
    return cli.build_parser().parse_args(["run", *argv])


def test_several_presets_go_to_their_own_folders(tmp_path, regime_field):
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
def test_bad_preset_lists(text, says, regime_field):
    with pytest.raises(ConfigError, match=says):
        cli.run_plan(_args("--regime", text))


@pytest.mark.slow
def test_run_writes_each_preset_and_the_combined_report(tmp_path, regime_field, capsys):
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
