"""Behaviour networks: model shapes, a tiny training run, weights files and every way they can
be wrong, batched inference against the single networks, ONNX export, the shipped weights."""

from __future__ import annotations

import json
import pickle
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from nets.dataset import INPUT_H, INPUT_W, DatasetError, DatasetWriter, load_dataset
from nets.inference import DEFAULT_WEIGHTS, BehaviorNetworks
from nets.model import NETWORK_BEHAVIORS, BehaviorNet, ConvSpec, NetConfig, expected_tensor_shapes, network_behavior
from nets.stacked import GroupedStackedNets, StackedNets
from nets.train import TrainConfig, entry_interface, split_mask, train_all, train_network
from nets.weights import (MANIFEST_NAME, METADATA_KEY, WeightsError, load_weights, read_manifest,
                          save_weights, write_manifest)
from bench.plant.camera import camera_settings
from selector.behaviors import Behavior

CAMERA = {"width": 160, "height": 120, "rate_hz": 20.0, "backend": "homography", "vfov_deg": 48.8,
          "mount_height": 0.12, "mount_x": 0.16, "pitch_deg": 12.0, "texture_px_per_m": 256.0,
          "input_width": INPUT_W, "input_height": INPUT_H}
DATA_META = {"turn_distance": 0.6, "stop_distance": 0.3, "camera": CAMERA}
FAST = TrainConfig(max_epochs=3, patience=3, batch_size=32, threads=1)


def _frames(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Synthetic episode: a bright vertical bar whose column encodes the steering label, the
    target speed a function of the measured speed, so a network can learn both."""
    steer = rng.uniform(-0.4, 0.4, n).astype(np.float32)
    speed = rng.uniform(0.0, 2.0, n).astype(np.float32)
    img = (rng.integers(40, 70, (n, INPUT_H, INPUT_W, 3))).astype(np.uint8)
    for i, c in enumerate((40 + steer * 80).astype(int)):
        img[i, 14:, c - 2:c + 2] = 240
    return {"images": img, "speed": speed, "target_speed": (0.5 + 0.5 * speed).astype(np.float32),
            "steering": steer, "lateral_offset": rng.normal(0, 0.02, n).astype(np.float32),
            "heading_error": rng.normal(0, 0.05, n).astype(np.float32),
            "distance_to_next": np.linspace(0.6, 0.0, n).astype(np.float32),
            "s": np.linspace(0, 1, n).astype(np.float32), "t": (np.arange(n) / 20).astype(np.float32)}


def make_dataset(root: Path, behaviors=tuple(NETWORK_BEHAVIORS.values()), routes: int = 3, episodes: int = 2,
                 frames: int = 24, seed: int = 0, meta=DATA_META) -> Path:
    rng = np.random.default_rng(seed)
    for b in behaviors:
        w = DatasetWriter(root, b, meta)
        for r in range(routes):
            for e in range(episodes):
                w.append(_frames(rng, frames), {"layout": f"synthetic{r}", "route": "default", "seed": e})
    return root


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Four tiny networks trained on tiny synthetic data: (data root, weights folder)."""
    root = tmp_path_factory.mktemp("nets")
    data = make_dataset(root / "data")
    out = root / "weights"
    train_all(data, out, train_cfg=FAST, progress=False, log=None)
    return data, out


@pytest.fixture
def weights(trained, tmp_path):
    """A private copy of the trained weights folder, to break."""
    dst = tmp_path / "w"
    shutil.copytree(trained[1], dst)
    return dst


# ----------------------------------------------------------------------------- model

def test_model_shapes_and_config_round_trip():
    cfg = NetConfig()
    net = BehaviorNet(cfg)
    out = net(torch.rand(5, 3, 60, 80) * 255, torch.rand(5, 1))
    assert out.shape == (5, 2)
    assert 30_000 < net.parameter_count() < 150_000
    assert NetConfig.from_dict(json.loads(cfg.to_json())) == cfg
    assert {k: tuple(v.shape) for k, v in net.state_dict().items()} == expected_tensor_shapes(cfg)
    other = NetConfig(convs=(ConvSpec(8, 5, 2), ConvSpec(16, 3, 2)), dense=(32,), use_speed=False)
    assert BehaviorNet(other)(torch.zeros(2, 3, 60, 80), torch.zeros(2, 1)).shape == (2, 2)
    with pytest.raises(ValueError, match="too small"):
        NetConfig(convs=(ConvSpec(8, 40, 4), ConvSpec(8, 40, 4)))


def test_only_the_four_networks_are_behaviours():
    assert network_behavior("turn_left") is Behavior.TURN_LEFT
    assert network_behavior(3) is Behavior.CROSS_CROSSING
    for b in (Behavior.TRANSITION, Behavior.STOP):
        with pytest.raises(ValueError, match="not a network"):
            network_behavior(b)


# ----------------------------------------------------------------------------- training

def test_tiny_training_run_reduces_the_loss(tmp_path):
    data = make_dataset(tmp_path / "data", behaviors=("turn_right",), frames=40)
    ds = load_dataset(data / "turn_right")
    res = train_network(ds, NetConfig(), TrainConfig(max_epochs=20, patience=20, batch_size=8, threads=1),
                        progress=False)
    hist = res.info["history"]
    # The head starts at the labels' mean (loss ~2: one per output); training must go well below.
    assert hist[-1]["train_loss"] < 0.5 * hist[0]["train_loss"]
    assert min(h["val_loss"] for h in hist) < 0.75 * hist[0]["val_loss"]
    # Far better than predicting the training mean, on a route it never saw.
    assert res.info["val_mse"]["steering"] < 0.25 * res.info["val_mse_of_mean"]["steering"]
    # Validation by whole routes: no route has frames on both sides.
    assert res.info["split"] == "route" and res.info["routes"] == {"train": 2, "val": 1}
    val, how = split_mask(ds, 0.175, 0)
    assert how == "route" and not set(ds.route_key[val]) & set(ds.route_key[~val])
    assert set(ds.route_key[val]) == set(res.info["val_routes"])


def test_training_is_deterministic(tmp_path):
    data = make_dataset(tmp_path / "data", behaviors=("follow_lane",), frames=16)
    ds = load_dataset(data / "follow_lane")
    cfg = TrainConfig(max_epochs=2, patience=2, batch_size=32, threads=1)
    a = train_network(ds, NetConfig(), cfg, progress=False).net.state_dict()
    b = train_network(ds, NetConfig(), cfg, progress=False).net.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_manifest_has_the_fields(trained):
    data, out = trained
    m = read_manifest(out)
    assert m["turn_distance"] == 0.6 and m["camera"]["pitch_deg"] == 12.0
    assert m["data"]["hash"] and m["data"]["root"] == "data"  # never an absolute path
    assert m["training"]["torch"] == torch.__version__ and m["training"]["time_s"] > 0
    assert list(m["networks"]) == list(NETWORK_BEHAVIORS.values())
    for name, e in m["networks"].items():
        assert e["file"] == f"{name}.safetensors" and len(e["sha256"]) == 64
        assert set(e["val_mse"]) == {"target_speed", "steering"}
        assert e["frames"]["train"] > 0 and e["frames"]["val"] > 0
        assert e["epochs"] >= 1 and e["train_time_s"] > 0 and e["data_hash"]
        assert NetConfig.from_dict(e["config"]) == NetConfig()
        ei = e["entry_interface"]
        for key in ("speed", "heading_error", "lateral_offset"):
            assert ei["entry"][key]["p5"] <= ei["entry"][key]["p95"]
            assert ei["window"][key]["p5"] <= ei["window"][key]["p95"]
        assert ei["episodes"] == 6
    assert "/tmp" not in (out / MANIFEST_NAME).read_text()


def test_the_manifest_carries_the_datasets_regime_and_they_must_agree(tmp_path):
    """The regime the data was recorded in (meta.json `regime`, a plain mapping: nets/ copies it, it
    does not know the bench's regimes) goes into the manifest; datasets of different regimes are
    one error naming the folder and the keys that differ."""
    regime = {"name": "paper", "cruise_speed": 2.3, "grip": 0.6}
    data = make_dataset(tmp_path / "data", behaviors=("turn_left", "cross_crossing"), routes=2, episodes=1,
                        frames=8, meta={**DATA_META, "regime": regime})
    tiny = replace(FAST, max_epochs=1)
    manifest = train_all(data, tmp_path / "w", train_cfg=tiny, behaviors=("turn_left", "cross_crossing"),
                         progress=False, log=None)
    assert manifest["regime"] == regime == read_manifest(tmp_path / "w")["regime"]
    make_dataset(data, behaviors=("cross_crossing",), routes=2, episodes=1, frames=8,
                 meta={**DATA_META, "regime": {**regime, "cruise_speed": 2.0}})
    with pytest.raises(DatasetError, match=r"cross_crossing: recorded in regime 'paper', .*turn_left in 'paper' "
                                           r"\(differ in: cruise_speed\); the behaviours of one set of weights "
                                           r"share one regime"):
        train_all(data, tmp_path / "w2", train_cfg=tiny, behaviors=("turn_left", "cross_crossing"), progress=False,
                  log=None)
    make_dataset(data, behaviors=("cross_crossing",), routes=2, episodes=1, frames=8)  # before regimes: none
    with pytest.raises(DatasetError, match=r"recorded in regime none, .* in 'paper'"):
        train_all(data, tmp_path / "w3", train_cfg=tiny, behaviors=("turn_left", "cross_crossing"), progress=False,
                  log=None)
    with pytest.raises(DatasetError, match="turn distance or regime; retrain all of them"):
        train_all(data, tmp_path / "w", train_cfg=tiny, behaviors=("cross_crossing",), progress=False, log=None)
    before = train_all(data, tmp_path / "w4", train_cfg=tiny, behaviors=("cross_crossing",), progress=False, log=None)
    assert before["regime"] is None  # data of before regimes: none


def test_ctrl_c_in_training_leaves_the_weights_folder_as_it_was(tmp_path, monkeypatch, capsys):
    """Ctrl-C after the first network of a retraining: new weight files under the old manifest made
    every later use refuse the folder (`make train` writes into the shipped weights). The folder is
    as it was, no staging folder is left, and the command line says so in one line (exit 130)."""
    import nets.train as train_mod

    data = make_dataset(tmp_path / "data", behaviors=("turn_left", "cross_crossing"), routes=2, episodes=1,
                        frames=8)
    tiny = replace(FAST, max_epochs=1)
    out = tmp_path / "w"
    train_all(data, out, train_cfg=tiny, behaviors=("turn_left", "cross_crossing"), progress=False, log=None)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    calls = []
    original = train_mod.train_network

    def second_interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(train_mod, "train_network", second_interrupted)
    code = train_mod.main(["--data", str(data), "--out", str(out), "--epochs", "1", "--quiet", "--seed", "7",
                           "--behaviors", "turn_left", "cross_crossing"])
    assert code == 130 and capsys.readouterr().err.strip() == f"interrupted: no network written, {out} is as it was"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "w"]  # no staging folder left
    read_manifest(out)  # still a whole set of weights


def test_train_refuses_an_out_it_cannot_write_before_any_work(tmp_path, capsys):
    import nets.train as train_mod

    afile = tmp_path / "afile"
    afile.write_text("x")
    assert train_mod.main(["--data", str(tmp_path / "nodata"), "--out", str(afile), "--epochs", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --out {afile}: ") and len(err.splitlines()) == 1


def test_entry_interface_reads_the_first_frames(tmp_path):
    data = make_dataset(tmp_path / "data", behaviors=("turn_left",), routes=2, episodes=1, frames=10)
    ds = load_dataset(data / "turn_left")
    ei = entry_interface(ds)
    first = ds.speed[[0, 10]]
    assert ei["entry"]["speed"]["p50"] == pytest.approx(float(np.median(first)), abs=1e-4)


# ----------------------------------------------------------------------------- weights

def test_weights_round_trip(tmp_path):
    net = BehaviorNet()
    path = tmp_path / "turn_left.safetensors"
    save_weights(path, net.state_dict(), net.config, Behavior.TURN_LEFT, CAMERA)
    sd, cfg, meta = load_weights(path, NetConfig(), CAMERA, Behavior.TURN_LEFT)
    assert cfg == net.config and meta["behavior"] == "turn_left"
    assert all(torch.equal(sd[k], v) for k, v in net.state_dict().items())


def test_load_all_four_and_check_against_the_runtime(weights):
    nets = BehaviorNetworks.load(weights, camera=CAMERA, turn_distance=0.6, num_threads=None)
    assert nets.behaviors == list(NETWORK_BEHAVIORS)
    assert nets.entry_interface(Behavior.TURN_LEFT)["entry"]["speed"]["p50"] is not None
    with pytest.raises(WeightsError, match="turn distance"):
        BehaviorNetworks.load(weights, turn_distance=0.8, num_threads=None)


def _rewrite(path: Path, manifest_dir: Path, tensors: dict, meta: dict) -> None:
    """Write a safetensors file and put its sha256 into the manifest (so only the fault in the
    content is left to find)."""
    from safetensors.torch import save

    data = save(tensors, metadata=meta)
    path.write_bytes(data)
    m = read_manifest(manifest_dir)
    import hashlib

    m["networks"][path.stem]["sha256"] = hashlib.sha256(data).hexdigest()
    write_manifest(manifest_dir, m)


def _file_meta(path: Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        return dict(f.metadata())


def _with_info(meta: dict, **changes) -> dict:
    info = json.loads(meta[METADATA_KEY])
    info.update(changes)
    return {METADATA_KEY: json.dumps(info, sort_keys=True)}


def _load(weights):
    return BehaviorNetworks.load(weights, camera=CAMERA, num_threads=None)


def test_missing_weights_file(weights):
    (weights / "turn_right.safetensors").unlink()
    with pytest.raises(WeightsError, match=r"turn_right\.safetensors: weights file missing"):
        _load(weights)


def test_missing_manifest_and_missing_behaviour(weights):
    m = read_manifest(weights)
    del m["networks"]["cross_crossing"]
    write_manifest(weights, m)
    with pytest.raises(WeightsError, match=r"manifest\.json: no network for cross_crossing"):
        _load(weights)
    # A subset that the manifest has still loads.
    assert BehaviorNetworks.load(weights, [Behavior.FOLLOW_LANE], num_threads=None).behaviors == [Behavior.FOLLOW_LANE]
    (weights / MANIFEST_NAME).unlink()
    with pytest.raises(WeightsError, match=r"manifest\.json: manifest missing"):
        _load(weights)


@pytest.mark.parametrize("key, value, says", [("camera", None, "'camera' must be an object, got NoneType"),
                                               ("camera", [1, 2], "'camera' must be an object, got list"),
                                               ("networks", [], "'networks' must be an object, got list")])
def test_a_manifest_section_of_the_wrong_kind_is_one_line(weights, key, value, says):
    """A null camera was an AttributeError in every user of the weights (run, closed-loop, export)."""
    text = json.loads((weights / MANIFEST_NAME).read_text())
    text[key] = value
    (weights / MANIFEST_NAME).write_text(json.dumps(text))
    with pytest.raises(WeightsError, match=re.escape(says)):
        read_manifest(weights)


def test_a_network_without_its_sha256_is_refused(weights):
    """It loaded and drove with no integrity check of its file."""
    m = read_manifest(weights)
    del m["networks"]["turn_left"]["sha256"]
    write_manifest(weights, m)
    with pytest.raises(WeightsError, match="network 'turn_left' has no sha256 of its file"):
        read_manifest(weights)


def test_corrupt_bytes(weights):
    path = weights / "follow_lane.safetensors"
    data = bytearray(path.read_bytes())
    data[-100] ^= 0xFF  # a flipped bit in a tensor
    path.write_bytes(bytes(data))
    with pytest.raises(WeightsError, match=r"follow_lane\.safetensors: content differs from the sha256"):
        _load(weights)
    # Garbage with a matching sha256: the header does not parse.
    _rewrite_raw(weights, path, b"\x07" * 64)
    with pytest.raises(WeightsError, match=r"follow_lane\.safetensors: corrupt weights file"):
        _load(weights)
    # Truncated.
    _rewrite_raw(weights, path, bytes(data[:len(data) // 2]))
    with pytest.raises(WeightsError, match=r"follow_lane\.safetensors: corrupt weights file"):
        _load(weights)


def _corruptions(good: bytes) -> dict[str, bytes]:
    n = int.from_bytes(good[:8], "little")
    return {
        "empty": b"",
        "shorter than the length field": b"\x01\x02\x03",
        "header length beyond the file": (len(good) * 2).to_bytes(8, "little") + good[8:],
        "header not JSON": good[:8] + b"\xff" * n + good[8 + n:],
        "header a JSON list": (2).to_bytes(8, "little") + b"[]",
        "tensor bytes cut off": good[:8 + n + 10],
    }


@pytest.mark.parametrize("case", list(_corruptions(b"\x00" * 8)))
def test_a_corrupt_file_is_one_weights_error_naming_it(tmp_path, case):
    good = (DEFAULT_WEIGHTS / "follow_lane.safetensors").read_bytes()
    path = tmp_path / "follow_lane.safetensors"
    path.write_bytes(_corruptions(good)[case])
    with pytest.raises(WeightsError, match=r"follow_lane\.safetensors: corrupt weights file"):
        load_weights(path)


def _rewrite_raw(weights: Path, path: Path, data: bytes) -> None:
    import hashlib

    path.write_bytes(data)
    m = read_manifest(weights)
    m["networks"][path.stem]["sha256"] = hashlib.sha256(data).hexdigest()
    write_manifest(weights, m)


def test_wrong_shape(weights):
    path = weights / "turn_left.safetensors"
    sd, _, _ = load_weights(path)
    sd["dense.0.weight"] = torch.zeros(64, 100)
    _rewrite(path, weights, sd, _file_meta(path))
    with pytest.raises(WeightsError, match=r"turn_left\.safetensors: tensor 'dense.0.weight' has shape \(64, 100\)"):
        _load(weights)


def test_wrong_tensor_names(weights):
    path = weights / "turn_left.safetensors"
    sd, _, _ = load_weights(path)
    sd["fc.weight"] = sd.pop("head.weight")
    _rewrite(path, weights, sd, _file_meta(path))
    with pytest.raises(WeightsError, match=r"turn_left\.safetensors: wrong tensor names \(missing \['head.weight'\], "
                                           r"unexpected \['fc.weight'\]\)"):
        _load(weights)


def test_wrong_network_configuration(weights):
    path = weights / "turn_left.safetensors"
    other = NetConfig(dense=(32, 16))
    net = BehaviorNet(other)
    save_weights(path, net.state_dict(), other, Behavior.TURN_LEFT, CAMERA)
    _rewrite(path, weights, load_weights(path)[0], _file_meta(path))
    with pytest.raises(WeightsError, match=r"turn_left\.safetensors: network configuration differs \(dense: \(32, 16\)"):
        _load(weights)


def test_wrong_camera_settings_and_input_size(weights):
    # The camera in use differs from the one trained with.
    with pytest.raises(WeightsError, match=r"manifest\.json: camera settings differ .*pitch_deg: 20.0 != 12.0"):
        BehaviorNetworks.load(weights, camera={**CAMERA, "pitch_deg": 20.0}, num_threads=None)
    # A file recorded with another camera than its manifest says.
    path = weights / "cross_crossing.safetensors"
    sd, cfg, _ = load_weights(path)
    _rewrite(path, weights, sd, _with_info(_file_meta(path), camera={**CAMERA, "mount_height": 0.2}))
    with pytest.raises(WeightsError, match=r"cross_crossing\.safetensors: camera settings differ .*mount_height"):
        _load(weights)
    # The manifest's input size differs from the networks'.
    m = read_manifest(weights)
    m["camera"]["input_width"] = 160
    write_manifest(weights, m)
    with pytest.raises(WeightsError, match=r"follow_lane\.safetensors: camera settings differ .*input_width: 160 != 80"):
        BehaviorNetworks.load(weights, num_threads=None)


def test_loading_cannot_execute_code(weights, tmp_path):
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (Path.write_text, (marker, "code ran"))

    evil = pickle.dumps({"head.weight": Payload()})
    # A manifest pointing at a pickled .pt file is refused without opening it.
    (weights / "follow_lane.pt").write_bytes(evil)
    m = read_manifest(weights)
    m["networks"]["follow_lane"]["file"] = "follow_lane.pt"
    write_manifest(weights, m)
    with pytest.raises(WeightsError, match=r"follow_lane\.pt: not a \.safetensors file"):
        _load(weights)
    # Pickle bytes under the right name (and sha256) do not parse as safetensors.
    m["networks"]["follow_lane"]["file"] = "follow_lane.safetensors"
    write_manifest(weights, m)
    _rewrite_raw(weights, weights / "follow_lane.safetensors", evil)
    with pytest.raises(WeightsError, match=r"follow_lane\.safetensors: corrupt weights file"):
        _load(weights)
    # A path outside the weights folder is refused too.
    m = read_manifest(weights)
    m["networks"]["follow_lane"]["file"] = "../x.safetensors"
    write_manifest(weights, m)
    with pytest.raises(WeightsError, match="bad file name"):
        _load(weights)
    assert not marker.exists()


# ----------------------------------------------------------------------------- inference

def _random_nets(seed: int = 0) -> dict[Behavior, BehaviorNet]:
    torch.manual_seed(seed)
    nets = {b: BehaviorNet().eval() for b in NETWORK_BEHAVIORS}
    for n in nets.values():  # non-trivial outputs (random init gives near-zero heads)
        with torch.no_grad():
            n.head.weight.mul_(20)
    return nets


def test_batched_predict_equals_the_single_networks():
    mods = _random_nets()
    nets = BehaviorNetworks.from_modules(mods)
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (6, INPUT_H, INPUT_W, 3), dtype=np.uint8)
    speeds = rng.uniform(0, 2.5, 6).astype(np.float32)
    x = torch.from_numpy(frames.transpose(0, 3, 1, 2).copy()).float()
    with torch.inference_mode():
        ref = {b: m(x, torch.from_numpy(speeds).reshape(-1, 1)).numpy() for b, m in mods.items()}
    assert max(np.abs(r).max() for r in ref.values()) > 0.05
    subsets = [[Behavior.TURN_LEFT], [Behavior.FOLLOW_LANE, Behavior.TURN_RIGHT],
               [Behavior.CROSS_CROSSING, Behavior.FOLLOW_LANE], list(NETWORK_BEHAVIORS)]
    for bs in subsets:
        for i in range(len(frames)):
            out = nets.predict(frames[i], float(speeds[i]), bs)
            assert list(out) == bs
            for b in bs:
                np.testing.assert_allclose(out[b], ref[b][i], atol=1e-5, rtol=0)
        batch = nets.predict_batch(frames, speeds, bs)
        for j, b in enumerate(bs):
            np.testing.assert_allclose(batch[:, j], ref[b], atol=1e-5, rtol=0)
    # The grouped-convolution form (the ONNX one) agrees as well.
    g = GroupedStackedNets(NetConfig(), [mods[b].state_dict() for b in NETWORK_BEHAVIORS])
    with torch.inference_mode():
        out = g(x, torch.from_numpy(speeds).reshape(-1, 1)).numpy()
    for j, b in enumerate(NETWORK_BEHAVIORS):
        np.testing.assert_allclose(out[:, j], ref[b], atol=1e-5, rtol=0)
    # One stacked model per subset, cached.
    assert nets.stack([Behavior.FOLLOW_LANE, Behavior.TURN_LEFT]) is nets.stack([Behavior.FOLLOW_LANE, Behavior.TURN_LEFT])
    assert isinstance(nets.stack([Behavior.TURN_LEFT])[0][0], StackedNets)


def test_transition_and_stop_are_not_networks():
    nets = BehaviorNetworks.from_modules(_random_nets())
    frame = np.zeros((INPUT_H, INPUT_W, 3), np.uint8)
    for b in (Behavior.TRANSITION, Behavior.STOP):
        with pytest.raises(ValueError, match="not a network"):
            nets.predict(frame, 1.0, [Behavior.FOLLOW_LANE, b])
    with pytest.raises(ValueError, match="twice"):
        nets.predict(frame, 1.0, [Behavior.FOLLOW_LANE, Behavior.FOLLOW_LANE])
    with pytest.raises(ValueError, match="take 80x60"):
        nets.predict(np.zeros((120, 160, 3), np.uint8), 1.0, [Behavior.FOLLOW_LANE])


def test_onnx_export_equals_torch(trained, tmp_path):
    try:
        import onnxruntime  # noqa: F401
    except ImportError as exc:  # pragma: no cover - it is in requirements.txt
        print(f"onnxruntime cannot be imported: {exc}")
        pytest.skip(f"onnxruntime cannot be imported: {exc}")
    from nets.export_onnx import export_network, export_stacked, max_difference, ort_session

    data, out = trained
    nets = BehaviorNetworks.load(out, num_threads=None)
    for b in NETWORK_BEHAVIORS:
        ds = load_dataset(data / NETWORK_BEHAVIORS[b])
        net = nets.module(b)
        sess = ort_session(export_network(net, tmp_path / f"{NETWORK_BEHAVIORS[b]}.onnx"))
        assert max_difference(sess, net, ds.images, ds.speed) <= 1e-5
    ds = load_dataset(data / "follow_lane")
    sess = ort_session(export_stacked(nets, tmp_path / "stacked.onnx"))
    x = ds.images[:20].transpose(0, 3, 1, 2).astype(np.float32)
    got = sess.run(None, {"image": x, "speed": ds.speed[:20].reshape(-1, 1)})[0]
    np.testing.assert_allclose(got, nets.predict_batch(ds.images[:20], ds.speed[:20], nets.behaviors), atol=1e-5, rtol=0)


def test_onnx_exports_carry_their_metadata(trained, tmp_path):
    """Behaviour, input/output names and scales, camera, Turn Distance, weights sha256 and format
    version round-trip through onnx.load's metadata_props (one network, the stacked graph, the CLI)."""
    import hashlib

    import onnx

    from nets.export_onnx import ONNX_FORMAT, export_behavior, export_stacked, main

    _, out = trained
    nets = BehaviorNetworks.load(out, num_threads=None)
    manifest = read_manifest(out)
    config = nets.configs[Behavior.TURN_LEFT]
    proto = onnx.load(str(export_behavior(nets, Behavior.TURN_LEFT, tmp_path / "turn_left.onnx")))
    props = {p.key: p.value for p in proto.metadata_props}
    assert props["format"] == ONNX_FORMAT and json.loads(props["format_version"]) == 1
    assert props["behavior"] == "TURN_LEFT"
    assert props["weights_sha256"] == hashlib.sha256((out / "turn_left.safetensors").read_bytes()).hexdigest()
    assert json.loads(props["turn_distance"]) == manifest["turn_distance"] == 0.6
    assert json.loads(props["camera"]) == manifest["camera"]
    assert NetConfig.from_dict(json.loads(props["net_config"])) == config
    inputs, outputs = json.loads(props["inputs"]), json.loads(props["outputs"])
    assert list(inputs) == [i.name for i in proto.graph.input] == ["image", "speed"]
    assert list(outputs) == [o.name for o in proto.graph.output] == ["controls"]
    assert inputs["speed"]["scale"] == config.speed_scale and inputs["image"]["pixel_std"] == config.pixel_std
    assert [(c["name"], c["scale"]) for c in outputs["controls"]["columns"]] == [
        ("target_speed", config.speed_scale), ("steering", config.steer_scale)]
    stacked = {p.key: p.value for p in onnx.load(str(export_stacked(nets, tmp_path / "stacked.onnx"))).metadata_props}
    assert json.loads(stacked["behaviors"]) == ["FOLLOW_LANE", "TURN_LEFT", "TURN_RIGHT", "CROSS_CROSSING"]
    assert json.loads(stacked["weights_sha256_by_behavior"]) == {n: e["sha256"] for n, e in manifest["networks"].items()}
    assert json.loads(stacked["outputs"])["controls"]["shape"] == ["batch", 4, 2]
    # the command line (`make onnx`) writes the same metadata
    assert main(["--weights", str(out), "--out", str(tmp_path / "cli")]) == 0
    cli = {p.key: p.value for p in onnx.load(str(tmp_path / "cli" / "turn_left.onnx")).metadata_props}
    assert cli == props


# ----------------------------------------------------------------------------- shipped weights

def test_shipped_weights_load_and_match_the_bench():
    from bench.drive.expert import ExpertConfig

    manifest = read_manifest(DEFAULT_WEIGHTS)
    nets = BehaviorNetworks.load(DEFAULT_WEIGHTS, camera=camera_settings(),
                                 turn_distance=ExpertConfig().turn_distance, num_threads=None)
    assert nets.behaviors == list(NETWORK_BEHAVIORS)
    size = sum(p.stat().st_size for p in DEFAULT_WEIGHTS.iterdir())
    assert size < 5 * 2 ** 20
    for e in manifest["networks"].values():
        assert e["val_mse"]["steering"] < e["val_mse_of_mean"]["steering"]
    text = (DEFAULT_WEIGHTS / MANIFEST_NAME).read_text()
    # No absolute path of the machine that trained them: every path in the manifest is relative.
    assert str(Path.cwd().resolve()) not in text and str(Path.home()) not in text
    assert not re.search(r'"/[^"]*"', text), re.search(r'"/[^"]*"', text)
