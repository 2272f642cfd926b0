"""selector-bench is a real package: a wheel builds offline from the tree (pyproject.toml, setuptools),
holds every package and every file the code reads beside itself, installs and runs outside the
repository, and the venv's `selector-bench` command works."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("bench", "can_dbc", "nets", "selector", "track_tiles", "vehicle_urdf")
NOT_SHIPPED = {"README.md"}  # documentation stays in the repository
pytestmark = pytest.mark.slow


def _tree_files() -> list[str]:
    """Every file of the package folders (posix paths), caches and READMEs left out."""
    out = []
    for pkg in PACKAGES:
        for path in (REPO / pkg).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc" \
                    and path.name not in NOT_SHIPPED and not path.name.startswith("."):
                out.append(path.relative_to(REPO).as_posix())
    return sorted(out)


def _pip(*args: str, cwd: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args], cwd=cwd,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the tree (so the build writes nothing into the repository),
    offline: no index, no build isolation, the venv's setuptools."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    _pip("wheel", "--no-deps", "--no-build-isolation", "--no-index", "--no-cache-dir", "-w", str(root / "dist"),
         str(src), cwd=root)
    [built] = (root / "dist").glob("selector_bench-*.whl")
    return built


def test_wheel_holds_every_package_and_its_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [f for f in _tree_files() if f not in names]
    assert not missing, f"not in the wheel (add the package or its data to pyproject.toml): {missing}"
    for data in ("can_dbc/selector_bench.dbc", "can_dbc/c/e2e.c", "can_dbc/c/e2e.h", "track_tiles/layouts/paper.yaml",
                 "nets/weights/robust/manifest.json", "nets/weights/robust/turn_left.safetensors",
                 "bench/drive/regimes.yaml", "vehicle_urdf/car.urdf",
                 "bench/evaluation/templates/report.html.j2"):
        assert data in names
    assert not [n for n in names if n.startswith(("tests/", "build/", "docs/"))]
    [entry_points] = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "selector-bench = bench.cli.main:main" in text


INSTALLED_CHECK = """
import sys
from pathlib import Path
site = Path(sys.argv[1]).resolve()
import bench, track_tiles
assert Path(bench.__file__).resolve().is_relative_to(site), bench.__file__
from track_tiles.layout import load_layout
from track_tiles.render import DEFAULT_CACHE
from can_dbc.codec import Codec
from can_dbc.generate_c import HAND_WRITTEN
from nets.inference import BehaviorNetworks
from vehicle_urdf.car_spec import URDF_PATH
from bench.evaluation.report import TEMPLATE, _environment
load_layout("paper")
Codec().data_id("DriveCommand")
BehaviorNetworks.load()
assert URDF_PATH.is_file() and (HAND_WRITTEN / "e2e.c").is_file()
_environment().get_template(TEMPLATE)
assert not DEFAULT_CACHE.resolve().is_relative_to(site), DEFAULT_CACHE
print("installed package OK")
"""


def test_installed_package_runs_outside_the_repository(wheel, tmp_path):
    """Installed (not editable) into a folder of its own and run from elsewhere: shipped layouts, the
    DBC, the C helpers, the weights, the URDF and the report template are found beside the code, and
    the texture cache is not inside the installation."""
    site = tmp_path / "site"
    _pip("install", "--no-deps", "--no-index", "--no-cache-dir", "--target", str(site), str(wheel), cwd=tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "XDG_CACHE_HOME")}
    env.update(PYTHONPATH=str(site), HOME=str(tmp_path / "home"))
    proc = subprocess.run([sys.executable, "-c", INSTALLED_CHECK, str(site)], cwd=elsewhere, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "installed package OK" in proc.stdout, proc.stdout + proc.stderr
    script = site / "bin" / "selector-bench"
    proc = subprocess.run([str(script), "--help"], cwd=elsewhere, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and "ecu-check" in proc.stdout, proc.stdout + proc.stderr


def test_the_venvs_selector_bench_command_runs(tmp_path):
    """`make venv` installs the project editable: `selector-bench` beside the venv's python, with
    the subcommands of `python -m bench`."""
    script = Path(sys.executable).with_name("selector-bench")
    assert script.is_file(), f"{script} missing: the venv was not built by `make venv`"
    proc = subprocess.run([str(script), "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for command in ("run", "report", "eval", "replay", "ecu-check", "command-centre"):
        assert command in proc.stdout
    same = subprocess.run([sys.executable, "-m", "bench", "--help"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.stdout == same.stdout
