"""Behaviour datasets: the on-disk format (round trip, every error case, hashing, splits)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from nets.dataset import (INPUT_H, INPUT_W, BehaviorDataset, DatasetError, DatasetWriter, dataset_hash,
                          load_dataset, load_datasets, npz_bytes, read_meta, route_split, to_net_input,
                          write_episode)
from selector.behaviors import Behavior

# ------------------------------------------------------------------------------------ format


def _episode(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = {"images": rng.integers(0, 256, (n, INPUT_H, INPUT_W, 3), dtype=np.uint8)}
    for k in ("speed", "target_speed", "steering", "lateral_offset", "heading_error", "distance_to_next", "s", "t"):
        a[k] = rng.normal(size=n).astype(np.float32)
    a["distance_to_next"][-1] = np.inf  # no instruction ahead
    return a


def _write(root: Path, behavior: str = "turn_left", sizes=(3, 5)) -> Path:
    w = DatasetWriter(root, behavior, {"turn_distance": 0.6, "camera": {"width": 160}})
    for i, n in enumerate(sizes):
        w.append(_episode(n, i), {"layout": "random:7", "route": f"r{i}", "seed": [i]})
    return root / behavior


def _rewrite(folder: Path, index: int, arrays: dict | None = None, data: bytes | None = None) -> Path:
    """Replace an episode file's content and fix its sha256 in meta.json (so the loader gets to it)."""
    meta = json.loads((folder / "meta.json").read_text())
    entry = meta["episodes"][index]
    data = data if data is not None else npz_bytes(arrays)
    path = folder / entry["file"]
    path.write_bytes(data)
    entry["sha256"] = hashlib.sha256(data).hexdigest()
    (folder / "meta.json").write_text(json.dumps(meta))
    return path


def test_round_trip(tmp_path):
    folder = _write(tmp_path)
    ds = load_dataset(folder)
    assert isinstance(ds, BehaviorDataset) and len(ds) == 8 and ds.behavior == "turn_left"
    a, b = _episode(3, 0), _episode(5, 1)
    for k in a:
        assert ds.__dict__[k].dtype == a[k].dtype
        np.testing.assert_array_equal(getattr(ds, k), np.concatenate([a[k], b[k]]))
    assert ds.episode.tolist() == [0] * 3 + [1] * 5
    assert ds.route_key.tolist() == ["random:7/r0"] * 3 + ["random:7/r1"] * 5
    assert ds.routes() == ["random:7/r0", "random:7/r1"]
    assert ds.turn_distance == 0.6 and ds.meta["camera"] == {"width": 160}
    meta = read_meta(folder)
    assert meta["format_version"] == 1 and meta["behavior_value"] == int(Behavior.TURN_LEFT)
    assert [e["file"] for e in meta["episodes"]] == ["ep_00000.npz", "ep_00001.npz"]
    assert meta["frames"] == 8 and meta["hash"] == dataset_hash(folder)
    assert dataset_hash(tmp_path) != dataset_hash(folder)  # the root's hash covers the behaviour folders
    # np.load reads an episode directly, and the bytes are reproducible
    with np.load(folder / "ep_00000.npz") as z:
        np.testing.assert_array_equal(z["images"], a["images"])
    assert (folder / "ep_00000.npz").read_bytes() == npz_bytes(a)
    # write_episode continues the folder; load_datasets finds it
    write_episode(tmp_path, Behavior.TURN_LEFT, _episode(2, 9), {"layout": "loop", "route": "x"})
    assert len(load_datasets(tmp_path)["turn_left"]) == 10


def test_writer_rejects_bad_arrays_naming_the_file(tmp_path):
    w = DatasetWriter(tmp_path, "follow_lane", {})
    bad = _episode(3)
    bad["speed"] = bad["speed"].astype(np.float64)
    with pytest.raises(DatasetError, match=r"ep_00000\.npz.*'speed' has dtype float64"):
        w.append(bad)
    with pytest.raises(ValueError, match="not a behaviour network"):
        DatasetWriter(tmp_path, "stop", {})


def test_hash_changes_with_content(tmp_path):
    h1 = dataset_hash(_write(tmp_path / "a"))
    h2 = dataset_hash(_write(tmp_path / "b"))
    assert h1 == h2
    folder = _write(tmp_path / "c", sizes=(3, 6))
    assert dataset_hash(folder) != h1


@pytest.mark.parametrize("case, pattern", [
    ("missing meta", r"meta\.json: missing"),
    ("bad json", r"meta\.json: unreadable"),
    ("version", r"meta\.json: unknown format_version 2"),
    ("folder mismatch", r"turn_right/meta\.json: behavior 'turn_left' does not match the folder name 'turn_right'"),
    ("missing file", r"ep_00001\.npz: episode file listed in .*meta\.json is missing"),
    ("changed file", r"ep_00001\.npz: content differs from the sha256"),
    ("missing array", r"ep_00001\.npz: array 'steering' is missing"),
    ("dtype", r"ep_00001\.npz: array 'images' has dtype float32, expected uint8"),
    ("shape", r"ep_00001\.npz: array 'images' has shape \(5, 64, 64, 3\), expected \(N, 60, 80, 3\)"),
    ("column", r"ep_00001\.npz: array 's' has shape \(5, 2\), expected \(N,\)"),
    ("length", r"ep_00001\.npz: array 'steering' has 4 rows, 'images' has 5 \(length mismatch\)"),
    ("frames", r"ep_00001\.npz: has 5 frames, .*meta\.json says 6"),
    ("corrupt", r"ep_00001\.npz: corrupt episode file"),
])
def test_load_errors_name_the_file(tmp_path, case, pattern):
    folder = _write(tmp_path)
    meta_path = folder / "meta.json"
    ep = _episode(5, 1)
    if case == "missing meta":
        meta_path.unlink()
    elif case == "bad json":
        meta_path.write_text("{not json")
    elif case == "version":
        meta = json.loads(meta_path.read_text())
        meta["format_version"] = 2
        meta_path.write_text(json.dumps(meta))
    elif case == "folder mismatch":
        folder = folder.rename(tmp_path / "turn_right")
    elif case == "missing file":
        (folder / "ep_00001.npz").unlink()
    elif case == "changed file":
        (folder / "ep_00001.npz").write_bytes(npz_bytes(_episode(5, 2)))
    elif case == "missing array":
        del ep["steering"]
        _rewrite(folder, 1, ep)
    elif case == "dtype":
        ep["images"] = ep["images"].astype(np.float32)
        _rewrite(folder, 1, ep)
    elif case == "shape":
        ep["images"] = np.zeros((5, 64, 64, 3), np.uint8)
        _rewrite(folder, 1, ep)
    elif case == "column":
        ep["s"] = np.zeros((5, 2), np.float32)
        _rewrite(folder, 1, ep)
    elif case == "length":
        ep["steering"] = ep["steering"][:4]
        _rewrite(folder, 1, ep)
    elif case == "frames":
        meta = json.loads(meta_path.read_text())
        meta["episodes"][1]["frames"] = 6
        meta_path.write_text(json.dumps(meta))
    elif case == "corrupt":
        data = npz_bytes(ep)
        _rewrite(folder, 1, data=data[: len(data) // 2])
    with pytest.raises(DatasetError, match=pattern):
        load_dataset(folder)


def test_crash_while_writing_keeps_finished_episodes(tmp_path, monkeypatch):
    w = DatasetWriter(tmp_path, "cross_crossing", {"turn_distance": 0.6})
    w.append(_episode(4, 0), {"layout": "a", "route": "b"})
    w.append(_episode(2, 1), {"layout": "a", "route": "c"})
    import nets.dataset as dataset_mod

    real = dataset_mod._atomic_write

    def crash_on_meta(path, data):
        if path.name == "meta.json":
            raise KeyboardInterrupt  # killed between the episode file and meta.json
        real(path, data)

    monkeypatch.setattr(dataset_mod, "_atomic_write", crash_on_meta)
    with pytest.raises(KeyboardInterrupt):
        w.append(_episode(3, 2), {"layout": "a", "route": "d"})
    monkeypatch.undo()
    ds = load_dataset(tmp_path / "cross_crossing")
    assert len(ds) == 6 and ds.meta["frames"] == 6 and len(ds.meta["episodes"]) == 2
    assert not list((tmp_path / "cross_crossing").glob(".*tmp"))  # no half-written meta left behind
    # resuming with the same settings continues the numbering; other settings are refused
    w2 = DatasetWriter(tmp_path, "cross_crossing", {"turn_distance": 0.6}, resume=True)
    assert w2.append(_episode(1, 3)).name == "ep_00002.npz"
    with pytest.raises(DatasetError, match=r"cross_crossing/meta\.json: recorded with other settings \(turn_distance\)"):
        DatasetWriter(tmp_path, "cross_crossing", {"turn_distance": 0.5}, resume=True)


def test_route_split_keeps_routes_whole():
    keys = np.array(["a/1"] * 10 + ["a/2"] * 10 + ["b/1"] * 10 + ["c/1"] * 10 + ["d/1"] * 10)
    val = route_split(keys, 0.2, seed=3)
    assert 0 < val.sum() < len(keys)
    for k in np.unique(keys):
        assert len(set(val[keys == k])) == 1  # a route is all training or all validation
    assert not route_split(np.array(["a/1"] * 5), 0.5).any()


def test_to_net_input_is_an_area_average():
    frame = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    small = to_net_input(frame)
    assert small.shape == (INPUT_H, INPUT_W, 3) and small.dtype == np.uint8
    mean = frame.reshape(60, 2, 80, 2, 3).astype(float).mean(axis=(1, 3))
    assert np.abs(small - mean).max() <= 0.5 + 1e-9
    with pytest.raises(ValueError):
        to_net_input(frame.astype(np.float32))


def test_a_new_recording_replaces_the_old_dataset_only_when_its_first_episode_comes(tmp_path):
    """Recording again into a dataset emptied the folder at once: a Ctrl-C in the first seconds
    lost the earlier dataset (about 4 minutes of `make data`) for nothing."""
    folder = _write(tmp_path)
    old = load_dataset(folder)
    writer = DatasetWriter(tmp_path, "turn_left", {"note": "new"})
    again = load_dataset(folder)  # stopped before its first episode: the old dataset, whole
    assert len(again) == len(old) == 8
    writer.append(_episode(4, seed=9))
    new = load_dataset(folder)
    assert len(new) == 4 and new.meta.get("note") == "new" and sorted(p.name for p in folder.glob("ep_*")) == \
        ["ep_00000.npz"]
