"""Bad input to the nets/ command lines (`python -m nets.export_onnx`, `python -m nets.train`) and
a bad weights manifest: one line naming the flag or file, exit code 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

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

