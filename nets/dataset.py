"""The behaviour datasets on disk: format, writer and loader (recorded by `bench.drive.record`).

One folder per behaviour network, episodes of consecutive camera frames with their labels:

    <root>/follow_lane/      meta.json  ep_00000.npz  ep_00001.npz ...
    <root>/turn_left/        ...
    <root>/turn_right/       ...
    <root>/cross_crossing/   ...

Each episode file is a zip of `.npy` arrays, as `np.savez_compressed` writes it (read it with
`np.load`), written with fixed zip timestamps so the same recording gives the same bytes. One row
per camera frame; the arrays of `ARRAYS` are required, those of `OPTIONAL_ARRAYS` are kept when
present:

    images          uint8   (N, 60, 80, 3)  RGB, the 160x120 frame through `to_net_input`
    speed           float32 (N,)  measured longitudinal speed at the frame, m/s
    target_speed    float32 (N,)  label: the expert's target speed for that state, m/s
    steering        float32 (N,)  label: the expert's clean (corrective) steering, rad, + left
    lateral_offset  float32 (N,)  from the route's lane centre, m, + left
    heading_error   float32 (N,)  yaw - lane heading, rad
    distance_to_next float32 (N,) route distance to the next instruction, m (inf: none ahead)
    s               float32 (N,)  route position, m
    t               float32 (N,)  time since the episode's start, s

`meta.json` holds the format version, the behaviour, the turn distance and window definitions
the data was cut with, the camera settings and the net input size, the expert's and the
recorder's settings, and the episode list (file, layout, route, seed, frames, start state,
noise, the file's sha256). `dataset_hash` is a content hash over the episode files in order.

Every problem with a dataset is a `DatasetError` (a ValueError) naming the file and the fault.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import cv2
import numpy as np

FORMAT_VERSION = 1
INPUT_W = 80  # the networks' input image, px (the 160x120 camera frame halved)
INPUT_H = 60
META_NAME = "meta.json"
EPISODE_PATTERN = "ep_{:05d}.npz"

#: Behaviour folder name -> selector.behaviors.Behavior value (the four networks).
BEHAVIOR_FOLDERS: dict[str, int] = {"follow_lane": 0, "turn_left": 1, "turn_right": 2, "cross_crossing": 3}

#: Required arrays: name -> (dtype, shape after the frame axis).
ARRAYS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "images": (np.dtype(np.uint8), (INPUT_H, INPUT_W, 3)),
    "speed": (np.dtype(np.float32), ()),
    "target_speed": (np.dtype(np.float32), ()),
    "steering": (np.dtype(np.float32), ()),
    "lateral_offset": (np.dtype(np.float32), ()),
    "heading_error": (np.dtype(np.float32), ()),
    "distance_to_next": (np.dtype(np.float32), ()),
    "s": (np.dtype(np.float32), ()),
    "t": (np.dtype(np.float32), ()),
}
#: Optional arrays (bench.drive.record writes them): the pose for recomputing labels, what was executed.
OPTIONAL_ARRAYS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "x": (np.dtype(np.float64), ()),  # rear-axle centre, world, m
    "y": (np.dtype(np.float64), ()),
    "yaw": (np.dtype(np.float64), ()),  # rad
    "steering_executed": (np.dtype(np.float32), ()),  # the command sent to the ECU (label + noise), rad
    "target_speed_executed": (np.dtype(np.float32), ()),  # m/s
}
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class DatasetError(ValueError):
    """A dataset that cannot be written or read as it is: the message names the file."""


def to_net_input(frame: np.ndarray) -> np.ndarray:
    """A camera frame (H, W, 3) uint8 RGB -> the networks' input (INPUT_H, INPUT_W, 3) uint8.

    Area averaging (cv2.INTER_AREA: exact 2x2 means for the 160x120 camera). Recording and the
    runtime pilot both call this, so training and driving see identical pixels."""
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"camera frame must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
    if frame.shape[:2] == (INPUT_H, INPUT_W):
        return np.ascontiguousarray(frame)
    return cv2.resize(frame, (INPUT_W, INPUT_H), interpolation=cv2.INTER_AREA)


def behavior_folder(behavior: Any) -> str:
    """Folder name of a behaviour given as folder name, enum name, Behavior or its int value."""
    if isinstance(behavior, str):
        name = behavior.lower()
        if name in BEHAVIOR_FOLDERS:
            return name
    else:
        value = int(behavior)
        for name, v in BEHAVIOR_FOLDERS.items():
            if v == value:
                return name
    raise ValueError(f"not a behaviour network: {behavior!r} (datasets: {', '.join(BEHAVIOR_FOLDERS)})")


# ---------------------------------------------------------------------------------- files

def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _combined_hash(entries: Iterable[tuple[str, str]]) -> str:
    h = hashlib.sha256()
    for name, digest in entries:
        h.update(f"{name}\0{digest}\n".encode())
    return h.hexdigest()


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """The episode file's bytes: a deflated zip of `.npy` members (np.load reads it), with fixed
    timestamps, so equal arrays give equal bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _meta_text(meta: Mapping[str, Any]) -> str:
    """meta.json's text: the settings indented, then one compact line per episode (readable, and
    cheap to rewrite after every episode)."""
    head = {k: v for k, v in meta.items() if k != "episodes"}
    text = json.dumps(head, indent=1, allow_nan=False)
    lines = ",\n".join("  " + json.dumps(e, allow_nan=False, separators=(", ", ": ")) for e in meta["episodes"])
    return text[:-2] + ',\n "episodes": [' + (f"\n{lines}\n ]" if lines else "]") + "\n}\n"


def check_arrays(arrays: Mapping[str, np.ndarray], where: str) -> int:
    """Validate one episode's arrays (names, dtypes, shapes, equal lengths); the frame count."""
    n = None
    for name, (dtype, tail) in {**ARRAYS, **OPTIONAL_ARRAYS}.items():
        if name not in arrays:
            if name in ARRAYS:
                raise DatasetError(f"{where}: array {name!r} is missing (has: {', '.join(sorted(arrays))})")
            continue
        a = arrays[name]
        if a.dtype != dtype:
            raise DatasetError(f"{where}: array {name!r} has dtype {a.dtype}, expected {dtype}")
        if a.ndim != 1 + len(tail) or tuple(a.shape[1:]) != tail:
            raise DatasetError(f"{where}: array {name!r} has shape {tuple(a.shape)}, expected (N, {', '.join(map(str, tail))})"
                               if tail else f"{where}: array {name!r} has shape {tuple(a.shape)}, expected (N,)")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise DatasetError(f"{where}: array {name!r} has {a.shape[0]} rows, 'images' has {n} (length mismatch)")
    return int(n or 0)


def _read_npz(path: Path, data: bytes) -> dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {name: z[name] for name in z.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise DatasetError(f"{path}: corrupt episode file ({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------------------------- writer

class DatasetWriter:
    """Appends episodes to one behaviour's folder; meta.json is rewritten atomically after each.

    `dataset_meta` is the dataset-level metadata (turn distance, windows, camera, expert,
    recording); the writer adds format_version, behavior, behavior_value, episodes, frames and
    the hash. An existing folder is continued if `resume` and its settings equal `dataset_meta`
    (else DatasetError), or, if not `resume`, emptied when the first episode is appended (a
    recording stopped before its first episode leaves the folder's earlier dataset as it was).
    """

    def __init__(self, root: str | Path, behavior: Any, dataset_meta: Mapping[str, Any] | None = None,
                 resume: bool = False):
        self.behavior = behavior_folder(behavior)
        self.path = Path(root) / self.behavior
        self.path.mkdir(parents=True, exist_ok=True)
        self.settings = json.loads(json.dumps(dict(dataset_meta or {}), allow_nan=False))  # plain JSON types
        self.episodes: list[dict[str, Any]] = []
        self._dirty = False
        self._replace = False  # the folder's earlier dataset is still to be removed (see append)
        meta_path = self.path / META_NAME
        if resume and meta_path.exists():
            old = read_meta(self.path)
            mine = {k: v for k, v in old.items() if k not in _WRITER_KEYS}
            if mine != self.settings:
                diff = sorted(k for k in set(mine) | set(self.settings) if mine.get(k) != self.settings.get(k))
                raise DatasetError(f"{meta_path}: recorded with other settings ({', '.join(diff)}); "
                                   "record into a new folder or without resuming")
            self.episodes = list(old["episodes"])
            self._write_meta()
        else:  # emptied when the first episode comes: a recording stopped before it keeps the old data
            self._replace = True
            if not meta_path.exists():
                self._write_meta()

    @property
    def frames(self) -> int:
        return sum(int(e["frames"]) for e in self.episodes)

    def append(self, arrays: Mapping[str, np.ndarray], episode_meta: Mapping[str, Any] | None = None,
               flush: bool = True) -> Path:
        """Write the next episode file, then meta.json (so a crash keeps every finished episode).

        With `flush=False` meta.json waits for the next `flush()` (a batch of episodes at once);
        until then the new files are not part of the dataset."""
        file = EPISODE_PATTERN.format(len(self.episodes))
        target = self.path / file
        n = check_arrays(arrays, str(target))
        if self._replace:
            for old_file in list(self.path.glob("ep_*.npz")) + [self.path / META_NAME]:
                old_file.unlink(missing_ok=True)
            self._replace = False
        if n == 0:
            raise DatasetError(f"{target}: an episode needs at least one frame")
        known = {k: arrays[k] for k in list(ARRAYS) + list(OPTIONAL_ARRAYS) if k in arrays}
        data = npz_bytes(known)
        _atomic_write(target, data)
        entry = json.loads(json.dumps(dict(episode_meta or {}), allow_nan=False))
        entry.update(file=file, frames=n, sha256=hashlib.sha256(data).hexdigest())
        self.episodes.append(entry)
        self._dirty = True
        if flush:
            self.flush()
        return target

    def flush(self) -> None:
        """Write meta.json if episodes were appended since the last write."""
        if self._dirty:
            self._write_meta()

    def _write_meta(self) -> None:
        meta = {
            "format_version": FORMAT_VERSION,
            "behavior": self.behavior,
            "behavior_value": BEHAVIOR_FOLDERS[self.behavior],
            **self.settings,
            "frames": self.frames,
            "hash": _combined_hash((e["file"], e["sha256"]) for e in self.episodes),
            "episodes": self.episodes,
        }
        _atomic_write(self.path / META_NAME, _meta_text(meta).encode())
        self._dirty = False


_WRITER_KEYS = {"format_version", "behavior", "behavior_value", "frames", "hash", "episodes"}


def write_episode(root: str | Path, behavior: Any, arrays: Mapping[str, np.ndarray],
                  episode_meta: Mapping[str, Any] | None = None,
                  dataset_meta: Mapping[str, Any] | None = None) -> Path:
    """Append one episode to `<root>/<behavior>/` (created if needed, continued if it exists)."""
    folder = Path(root) / behavior_folder(behavior)
    if (folder / META_NAME).exists() and dataset_meta is None:
        dataset_meta = {k: v for k, v in read_meta(folder).items() if k not in _WRITER_KEYS}
    return DatasetWriter(root, behavior, dataset_meta, resume=True).append(arrays, episode_meta)


# ---------------------------------------------------------------------------------- reader

def read_meta(path: str | Path) -> dict[str, Any]:
    """A behaviour folder's meta.json, checked: version, behaviour vs folder, episode list."""
    folder = Path(path)
    meta_path = folder / META_NAME
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such dataset folder")
    if not meta_path.is_file():
        raise DatasetError(f"{meta_path}: missing (not a dataset folder, or nothing recorded yet)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{meta_path}: unreadable ({exc})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{meta_path}: expected a JSON object")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(f"{meta_path}: unknown format_version {version!r} (this code reads {FORMAT_VERSION})")
    behavior = meta.get("behavior")
    if folder.name in BEHAVIOR_FOLDERS and behavior != folder.name:
        raise DatasetError(f"{meta_path}: behavior {behavior!r} does not match the folder name {folder.name!r}")
    if behavior not in BEHAVIOR_FOLDERS:
        raise DatasetError(f"{meta_path}: unknown behavior {behavior!r} (datasets: {', '.join(BEHAVIOR_FOLDERS)})")
    if meta.get("behavior_value") != BEHAVIOR_FOLDERS[behavior]:
        raise DatasetError(f"{meta_path}: behavior_value {meta.get('behavior_value')!r} does not match "
                           f"{behavior!r} ({BEHAVIOR_FOLDERS[behavior]})")
    episodes = meta.get("episodes")
    if not isinstance(episodes, list) or not all(isinstance(e, dict) and "file" in e and "frames" in e
                                                 for e in episodes):
        raise DatasetError(f"{meta_path}: 'episodes' must be a list of objects with 'file' and 'frames'")
    return meta


def dataset_hash(path: str | Path) -> str:
    """Content hash (sha256 hex) of a dataset, from the episode files' bytes in meta's order.

    `path` is a behaviour folder, or a root of behaviour folders (then the hash covers every
    behaviour folder present, in BEHAVIOR_FOLDERS order). Equals meta.json's `hash` while the
    files are as recorded."""
    folder = Path(path)
    if not (folder / META_NAME).exists() and folder.is_dir():
        subs = [folder / b for b in BEHAVIOR_FOLDERS if (folder / b / META_NAME).exists()]
        if subs:
            return _combined_hash((p.name, dataset_hash(p)) for p in subs)
    meta = read_meta(folder)
    entries = []
    for e in meta["episodes"]:
        f = folder / e["file"]
        if not f.is_file():
            raise DatasetError(f"{f}: episode file listed in {folder / META_NAME} is missing")
        entries.append((e["file"], _sha256_file(f)))
    return _combined_hash(entries)


@dataclass
class BehaviorDataset:
    """One behaviour's recorded frames, every episode concatenated in meta's order."""

    path: Path
    meta: dict[str, Any]
    images: np.ndarray  # (N, 60, 80, 3) uint8
    speed: np.ndarray  # (N,) float32, measured
    target_speed: np.ndarray  # (N,) float32, label
    steering: np.ndarray  # (N,) float32, label
    lateral_offset: np.ndarray
    heading_error: np.ndarray
    distance_to_next: np.ndarray
    s: np.ndarray
    t: np.ndarray
    episode: np.ndarray  # (N,) int32: index into meta["episodes"]
    route_key: np.ndarray  # (N,) str "layout/route", for validation splits by route
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # OPTIONAL_ARRAYS present in every episode

    @property
    def behavior(self) -> str:
        return self.meta["behavior"]

    @property
    def turn_distance(self) -> float:
        return float(self.meta["turn_distance"])

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def routes(self) -> list[str]:
        """Distinct route keys, in first-recorded order."""
        return list(dict.fromkeys(self.route_key.tolist()))


def route_key(episode_meta: Mapping[str, Any]) -> str:
    return f"{episode_meta.get('layout', '?')}/{episode_meta.get('route', '?')}"


def load_dataset(path: str | Path, verify: bool = True) -> BehaviorDataset:
    """Load `<root>/<behavior>/` whole. With `verify`, each file's sha256 is checked against
    meta.json (a file changed or swapped since recording is an error)."""
    folder = Path(path)
    meta = read_meta(folder)
    meta_path = folder / META_NAME
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ARRAYS}
    extras: dict[str, list[np.ndarray]] = {k: [] for k in OPTIONAL_ARRAYS}
    episode_idx, keys = [], []
    for i, e in enumerate(meta["episodes"]):
        f = folder / str(e["file"])
        if not f.is_file():
            raise DatasetError(f"{f}: episode file listed in {meta_path} is missing")
        data = f.read_bytes()
        if verify and "sha256" in e and hashlib.sha256(data).hexdigest() != e["sha256"]:
            raise DatasetError(f"{f}: content differs from the sha256 in {meta_path} (changed since recording)")
        arrays = _read_npz(f, data)
        n = check_arrays(arrays, str(f))
        if n != int(e["frames"]):
            raise DatasetError(f"{f}: has {n} frames, {meta_path} says {e['frames']}")
        for k in ARRAYS:
            parts[k].append(arrays[k])
        for k in OPTIONAL_ARRAYS:
            extras[k].append(arrays.get(k))
        episode_idx.append(np.full(n, i, np.int32))
        keys.append(np.full(n, route_key(e), dtype=object))

    def cat(name: str, chunks: list[np.ndarray]) -> np.ndarray:
        if chunks:
            return np.concatenate(chunks)
        dtype, tail = {**ARRAYS, **OPTIONAL_ARRAYS}[name]
        return np.zeros((0, *tail), dtype)

    return BehaviorDataset(
        path=folder, meta=meta,
        **{k: cat(k, v) for k, v in parts.items()},
        episode=np.concatenate(episode_idx) if episode_idx else np.zeros(0, np.int32),
        route_key=(np.concatenate(keys).astype(str) if keys else np.zeros(0, dtype=str)),
        extras={k: cat(k, v) for k, v in extras.items() if v and all(c is not None for c in v)},
    )


def load_datasets(root: str | Path, behaviors: Iterable[Any] | None = None,
                  verify: bool = True) -> dict[str, BehaviorDataset]:
    """Every behaviour folder under `root` (or the ones asked for), by folder name."""
    names = [behavior_folder(b) for b in behaviors] if behaviors is not None else \
        [b for b in BEHAVIOR_FOLDERS if (Path(root) / b).is_dir()]
    if not names:
        raise DatasetError(f"{root}: no behaviour folders ({', '.join(BEHAVIOR_FOLDERS)})")
    return {b: load_dataset(Path(root) / b, verify) for b in names}


def route_split(route_keys: np.ndarray, val_fraction: float = 0.2, seed: int = 0) -> np.ndarray:
    """A validation mask that splits by route, not by frame: whole routes (seeded choice) go to
    validation until it holds about `val_fraction` of the frames. At least one route stays on
    each side when there are two or more."""
    keys = np.asarray(route_keys)
    unique, counts = np.unique(keys, return_counts=True)
    if len(unique) < 2:
        return np.zeros(len(keys), bool)
    order = np.random.default_rng(seed).permutation(len(unique))
    chosen, total = [], 0
    for i in order:
        if total >= val_fraction * len(keys) or len(chosen) == len(unique) - 1:
            break
        chosen.append(unique[i])
        total += counts[i]
    return np.isin(keys, chosen)
