"""What a worker must share with the campaign's driver: the bench's code, the weights, key packages.

A campaign on a cluster is only one campaign if every node runs the same bench: `fingerprint()`
is that, as the node sees it (the content hash of the project's source files, its git commit
where the checkout has one, the content hash of each weights folder the campaign uses, the
versions of the packages a run's results depend on), and `differences()` says in words what a
node has that the driver has not. The content hash decides; the commit is only shown.
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Iterable, Mapping

# The packages whose versions can change a run's numbers or its transport.
PACKAGES = ("torch", "pybullet", "numpy", "python-can", "cantools", "opencv-python-headless", "ray", "pyarrow")
# The project's packages and the file kinds of them a run reads (the weights are hashed apart).
SOURCE_PACKAGES = ("bench", "selector", "nets", "track_tiles", "can_dbc", "vehicle_urdf")
SOURCE_SUFFIXES = (".py", ".yaml", ".dbc", ".urdf", ".j2", ".c", ".h")


def project_root() -> Path:
    """The checkout (or installed tree) this bench's code lives in: where `nets/weights/` is."""
    import bench

    return Path(bench.__file__).resolve().parent.parent


def tree_hash(folder: str | os.PathLike, suffixes: tuple[str, ...] | None = None,
              skip: tuple[str, ...] = ()) -> str:
    """sha256 over the relative names and bytes of the files under `folder` (those ending in one of
    `suffixes`, if given; none under a folder named in `skip`), in sorted order."""
    folder = Path(folder)
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = path.relative_to(folder)
        if suffixes and path.suffix not in suffixes or set(rel.parts) & {"__pycache__", *skip}:
            continue
        h.update(str(rel).encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def code_hash() -> str:
    """The content hash of the bench's own source (the project's packages, without the weights)."""
    root = project_root()
    h = hashlib.sha256()
    for name in SOURCE_PACKAGES:
        if (root / name).is_dir():
            h.update(name.encode() + tree_hash(root / name, SOURCE_SUFFIXES, skip=("weights",)).encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def weights_hash(folder: str) -> str:
    """The content hash of a weights folder (every file in it); "missing" when there is none."""
    path = Path(folder)
    if not path.is_absolute() and not path.is_dir():
        path = project_root() / folder
    return tree_hash(path) if path.is_dir() else "missing"


@functools.lru_cache(maxsize=None)
def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(project_root()), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def package_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def fingerprint(weights_folders: Iterable[str | os.PathLike] = ()) -> dict:
    """This process's bench as the driver compares it: python, code, commit, weights, packages."""
    return {"python": platform.python_version(), "code": code_hash(), "commit": git_commit(),
            "weights": {w: weights_hash(w) for w in sorted({str(f) for f in weights_folders})},  # Path or text
            "packages": package_versions()}


def differences(driver: Mapping, node: Mapping) -> list[str]:
    """What `node` has that differs from `driver`, in words (empty: the same bench)."""
    out: list[str] = []
    short = (lambda v: str(v)[:12] if v else "none")
    if driver.get("python") != node.get("python"):
        out.append(f"python {node.get('python')} (driver {driver.get('python')})")
    if driver.get("code") != node.get("code"):
        out.append(f"bench code {short(node.get('code'))} at commit {short(node.get('commit'))} "
                   f"(driver {short(driver.get('code'))} at {short(driver.get('commit'))})")
    for folder, h in (driver.get("weights") or {}).items():
        theirs = (node.get("weights") or {}).get(folder)
        if theirs != h:
            out.append(f"weights {folder} {short(theirs)} (driver {short(h)})")
    for name, version in (driver.get("packages") or {}).items():
        theirs = (node.get("packages") or {}).get(name)
        if theirs != version:
            out.append(f"{name} {theirs} (driver {version})")
    return out


def digest(print_: Mapping) -> str:
    """A short, stable hash of a fingerprint without its commit (what a task carries to check)."""
    import json

    data = {k: v for k, v in print_.items() if k != "commit"}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]
