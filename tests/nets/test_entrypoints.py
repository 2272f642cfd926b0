"""Bad input to the nets/ command lines (`python -m nets.export_onnx`, `python -m nets.train`) and
a bad weights manifest: one line naming the flag or file, exit code 2, no traceback."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from nets.inference import DEFAULT_WEIGHTS
from nets.weights import MANIFEST_NAME, WeightsError, read_manifest

REPO = Path(__file__).resolve().parents[2]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=300)


def one_line(proc: subprocess.CompletedProcess) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("pybullet build")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    return lines[0]


def test_export_onnx_names_an_out_that_is_a_file(tmp_path):
    afile = tmp_path / "afile"
    afile.touch()
    assert one_line(run("nets.export_onnx", "--out", str(afile))) == (
        f"error: --out: cannot write to {afile}: File exists")


def test_export_onnx_names_a_missing_data_folder_before_exporting(tmp_path):
    line = one_line(run("nets.export_onnx", "--data", str(tmp_path / "none"), "--check", "--out", str(tmp_path / "o")))
    assert line == f"error: --data: {tmp_path / 'none' / 'follow_lane'}: no such dataset folder"
    assert not list((tmp_path / "o").glob("*.onnx"))


def test_train_names_a_negative_seed(tmp_path):
    assert one_line(run("nets.train", "--seed", "-1", "--data", str(tmp_path), "--out", str(tmp_path / "w"))) == (
        "error: --seed must be a non-negative integer, got -1")


@pytest.mark.parametrize("flag, value, named", [("--epochs", "0", "--epochs must be an integer in [1, 100000], got 0"),
                                                ("--threads", "0", "--threads must be an integer in [1, 1024], got 0")])
def test_train_names_the_flag_of_a_bad_setting_before_making_out(tmp_path, flag, value, named):
    # it said TrainConfig's field (max_epochs, threads), after creating --out
    assert one_line(run("nets.train", flag, value, "--data", str(tmp_path), "--out", str(tmp_path / "w"))) == (
        f"error: {named}")
    assert not (tmp_path / "w").exists()


@pytest.fixture
def nan_weights(tmp_path) -> Path:
    weights = tmp_path / "weights"
    shutil.copytree(DEFAULT_WEIGHTS, weights)
    manifest = json.loads((weights / MANIFEST_NAME).read_text())
    manifest["turn_distance"] = float("nan")
    (weights / MANIFEST_NAME).write_text(json.dumps(manifest))  # NaN: Python's json writes it
    return weights


def test_a_manifest_with_a_nan_turn_distance_is_a_weights_error_naming_it(nan_weights):
    path = nan_weights / MANIFEST_NAME
    with pytest.raises(WeightsError) as exc:
        read_manifest(nan_weights)
    assert str(exc.value) == f"{path}: turn_distance must be a finite number in (0, 10] m, got nan"
    # every command line that reads weights shows that line (here: the export)
    assert one_line(run("nets.export_onnx", "--weights", str(nan_weights), "--out", str(nan_weights / "o"))) == (
        f"error: {path}: turn_distance must be a finite number in (0, 10] m, got nan")


@pytest.mark.parametrize("value", [-0.5, float("inf"), "half"])
def test_a_manifest_with_a_stop_distance_out_of_range_is_a_weights_error_naming_it(tmp_path, value):
    # it was read into the exported ONNX manifest as it was
    weights = tmp_path / "weights"
    shutil.copytree(DEFAULT_WEIGHTS, weights)
    manifest = json.loads((weights / MANIFEST_NAME).read_text())
    manifest["stop_distance"] = value
    (weights / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(WeightsError, match=rf"^{weights / MANIFEST_NAME}: stop_distance must be a finite number in "
                                           r"\[0, 10\] m, got"):
        read_manifest(weights)
