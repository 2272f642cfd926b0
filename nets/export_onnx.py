"""Export the behaviour networks to ONNX (and check them with ONNX Runtime).

    python -m nets.export_onnx [--weights nets/weights/robust] [--out build/onnx] [--stacked] [--check]

One `<behavior>.onnx` per network: inputs `image` (B, 3, 60, 80) float32 0..255 RGB and `speed`
(B, 1) m/s, output `controls` (B, 2): target_speed (m/s), steering (rad); the batch axis is
dynamic. `--stacked` adds `stacked.onnx`, all four networks in one graph (grouped convolutions,
`nets.stacked.GroupedStackedNets`), output (B, 4, 2) in the order follow_lane, turn_left,
turn_right, cross_crossing. `--check` runs ONNX Runtime on random frames (and on recorded ones
with `--data`) and prints the largest difference from torch.

Every file carries its metadata (`metadata_props`, read back by `read_metadata`): `format`
"selector-bench-behavior-net-onnx" and `format_version`; the `behavior` (a stacked file: the
`behaviors` along output axis 1); `inputs` and `outputs` (names, shapes, units, and the scales the
graph applies inside: pixel mean/std, speed and steering scales, so the values are in the units
given); the `camera` settings the network was trained with, the data's `turn_distance` and
`stop_distance` (the selector's Turn Distance must equal it), the `weights_sha256` of the
safetensors file (stacked: `weights_sha256_by_behavior`) and the `net_config`. Strings are stored
as they are, the rest (JSON_KEYS) as JSON.

Exported with torch's TorchScript-based exporter (`dynamo=False`, opset 17): it needs neither
onnxscript nor a trace of Python control flow, and these networks are plain layers.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from selector.behaviors import Behavior
from selector.config_checks import OneLineErrorParser

from .dataset import DatasetError, load_dataset, read_meta
from .inference import DEFAULT_WEIGHTS, BehaviorNetworks
from .model import NETWORK_BEHAVIORS, BehaviorNet, network_behavior
from .stacked import GroupedStackedNets
from .weights import WeightsError, read_manifest

OPSET = 17
INPUT_NAMES = ["image", "speed"]
OUTPUT_NAME = "controls"
ONNX_FORMAT = "selector-bench-behavior-net-onnx"
ONNX_FORMAT_VERSION = 1
#: metadata keys whose values are JSON (the others are plain strings)
JSON_KEYS = ("format_version", "behaviors", "inputs", "outputs", "camera", "turn_distance", "stop_distance",
             "weights_sha256_by_behavior", "net_config")


def onnx_metadata(networks: BehaviorNetworks, behaviors: Sequence[Behavior | int | str],
                  stacked: bool = False) -> dict[str, str]:
    """The metadata_props of an export of `behaviors` (one network, or several stacked) of
    networks loaded from a weights folder: what a consumer needs to feed it and read it."""
    bs = [network_behavior(b) for b in behaviors]
    manifest = networks.manifest
    missing = [k for k in ("camera", "turn_distance", "networks") if k not in manifest]
    if missing:
        raise ValueError(f"the networks have no manifest with {', '.join(missing)} (load them from a weights folder)")
    config = networks.configs[bs[0]]
    names = [NETWORK_BEHAVIORS[b] for b in bs]
    shas = {n: manifest["networks"].get(n, {}).get("sha256") for n in names}
    batch_out = ["batch", len(bs), 2] if stacked else ["batch", 2]
    meta: dict[str, Any] = {
        "format": ONNX_FORMAT,
        "format_version": ONNX_FORMAT_VERSION,
        "inputs": {
            "image": {"shape": ["batch", config.in_channels, config.input_height, config.input_width],
                      "dtype": "float32", "unit": "raw pixel value 0..255, RGB, row 0 at the top",
                      "pixel_mean": config.pixel_mean, "pixel_std": config.pixel_std,
                      "preprocessing": manifest["camera"].get("preprocessing", "")},
            "speed": {"shape": ["batch", 1], "dtype": "float32", "unit": "m/s (measured)",
                      "scale": config.speed_scale},
        },
        "outputs": {OUTPUT_NAME: {"shape": batch_out, "dtype": "float32", "columns": [
            {"name": "target_speed", "unit": "m/s", "scale": config.speed_scale},
            {"name": "steering", "unit": "rad (bicycle angle, + left)", "scale": config.steer_scale}]}},
        "camera": manifest["camera"],
        "turn_distance": manifest["turn_distance"],
        "stop_distance": manifest.get("stop_distance"),
        "net_config": config.to_dict(),
    }
    if stacked:
        meta["behaviors"] = [b.name for b in bs]
        meta["weights_sha256_by_behavior"] = shas
    else:
        meta["behavior"] = bs[0].name
        meta["weights_sha256"] = shas[names[0]]
    return {k: v if k not in JSON_KEYS else json.dumps(v, sort_keys=True, allow_nan=False)
            for k, v in meta.items()}


def read_metadata(model: str | Path | bytes) -> dict[str, Any]:
    """The metadata_props of an exported file, JSON values decoded."""
    import onnx

    proto = onnx.load_from_string(model) if isinstance(model, bytes) else onnx.load(str(model))
    return {p.key: json.loads(p.value) if p.key in JSON_KEYS else p.value for p in proto.metadata_props}


def with_metadata(onnx_bytes: bytes, metadata: Mapping[str, str]) -> bytes:
    """The model with `metadata` as its metadata_props (replacing any of the same key)."""
    import onnx

    proto = onnx.load_from_string(onnx_bytes)
    kept = [(p.key, p.value) for p in proto.metadata_props if p.key not in metadata]
    del proto.metadata_props[:]
    for key, value in [*kept, *metadata.items()]:
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, str(value)
    return proto.SerializeToString()


def export_module(module: torch.nn.Module, config, stacked: bool = False) -> bytes:
    """ONNX bytes of a BehaviorNet (or a GroupedStackedNets with `stacked`)."""
    module = module.eval()
    image = torch.full((1, config.in_channels, config.input_height, config.input_width), 128.0)
    speed = torch.ones(1, 1)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's deprecation notice for dynamo=False
        torch.onnx.export(module, (image, speed), buf, dynamo=False, opset_version=OPSET,
                          input_names=INPUT_NAMES, output_names=[OUTPUT_NAME],
                          dynamic_axes={"image": {0: "batch"}, "speed": {0: "batch"}, OUTPUT_NAME: {0: "batch"}})
    return buf.getvalue()


def export_network(net: BehaviorNet, path: str | Path, metadata: Mapping[str, str] | None = None) -> Path:
    """One network as ONNX (with `metadata` as its metadata_props, if given)."""
    data = export_module(net, net.config)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(with_metadata(data, metadata) if metadata else data)
    return path


def export_behavior(networks: BehaviorNetworks, behavior: Behavior | int | str, path: str | Path) -> Path:
    """One network of a weights folder as ONNX, with its metadata (`onnx_metadata`)."""
    return export_network(networks.module(behavior), path, onnx_metadata(networks, [behavior]))


def export_stacked(networks: BehaviorNetworks, path: str | Path, behaviors: Sequence | None = None) -> Path:
    """The networks as one graph; with their metadata where they come from a weights folder."""
    bs = networks._check(behaviors if behaviors is not None else networks.behaviors)
    config = networks.configs[bs[0]]
    if any(networks.configs[b] != config for b in bs):
        raise ValueError("a stacked export needs the same NetConfig for every network")
    model = GroupedStackedNets(config, [networks.state_dicts[b] for b in bs])
    data = export_module(model, config, stacked=True)
    if networks.manifest:
        data = with_metadata(data, onnx_metadata(networks, bs, stacked=True))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def ort_session(model: str | Path | bytes, threads: int = 1):
    """An ONNX Runtime CPU session (sequential, `threads` intra-op threads)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3
    data = model if isinstance(model, bytes) else Path(model).read_bytes()
    return ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])


def max_difference(session, module: torch.nn.Module, images: np.ndarray, speeds: np.ndarray) -> float:
    """Largest |ONNX Runtime - torch| over a batch: images (B, H, W, 3) uint8, speeds (B,)."""
    x = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))).float()
    s = torch.from_numpy(speeds.astype(np.float32)).reshape(-1, 1)
    with torch.inference_mode():
        ref = module.eval()(x, s).numpy()
    got = session.run(None, {"image": x.numpy(), "speed": s.numpy()})[0]
    return float(np.abs(got - ref).max())


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m nets.export_onnx", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None, help="weights folder (default: the shipped nets/weights/robust)")
    ap.add_argument("--out", default="build/onnx", help="output folder (default %(default)s)")
    ap.add_argument("--stacked", action="store_true", help="also export all four networks as one graph")
    ap.add_argument("--check", action="store_true", help="compare ONNX Runtime with torch")
    ap.add_argument("--data", help="dataset root: check on recorded frames too")
    args = ap.parse_args(argv)
    weights = args.weights or DEFAULT_WEIGHTS
    try:
        nets = BehaviorNetworks.load(weights, list(read_manifest(weights)["networks"]), num_threads=None)
    except WeightsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)  # a file as --out: one line here, not FileExistsError below
        if args.check and args.data:  # every behaviour's folder before the first export is written
            for b in nets.behaviors:
                read_meta(Path(args.data) / NETWORK_BEHAVIORS[b])
        _export(nets, out, args)
    except DatasetError as exc:
        print(f"error: --data: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # reading the recorded frames of --data, or writing into --out
        name = Path(exc.filename) if exc.filename else out
        data = args.data and Path(args.data).resolve() in (name.resolve(), *name.resolve().parents)
        what = f"--data: cannot read {name}" if data else f"--out: cannot write to {name}"
        print(f"error: {what}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


def _export(nets: BehaviorNetworks, out: Path, args: argparse.Namespace) -> None:
    """main's exports (and checks) of `nets` into `out`."""
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (16, 60, 80, 3), dtype=np.uint8)
    speeds = rng.uniform(0, 2.5, 16)
    for b in nets.behaviors:
        net = nets.module(b)
        path = export_behavior(nets, b, out / f"{NETWORK_BEHAVIORS[b]}.onnx")
        line = f"{path}  ({path.stat().st_size / 1024:.0f} KiB)"
        if args.check:
            sess = ort_session(path)
            line += f"  max |ort - torch| random frames {max_difference(sess, net, images, speeds):.2e}"
            if args.data:
                ds = load_dataset(Path(args.data) / NETWORK_BEHAVIORS[b])
                idx = np.linspace(0, len(ds) - 1, min(256, len(ds))).astype(int)
                line += f", recorded frames {max_difference(sess, net, ds.images[idx], ds.speed[idx]):.2e}"
        print(line)
    if args.stacked:
        path = export_stacked(nets, out / "stacked.onnx")
        line = f"{path}  ({path.stat().st_size / 1024:.0f} KiB, networks {', '.join(NETWORK_BEHAVIORS[b] for b in nets.behaviors)})"
        if args.check:
            sess = ort_session(path)
            x = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))).float()
            s = torch.from_numpy(speeds.astype(np.float32)).reshape(-1, 1)
            ref = nets.predict_batch(images, speeds, nets.behaviors)
            got = sess.run(None, {"image": x.numpy(), "speed": s.numpy()})[0]
            line += f"  max |ort - torch| {float(np.abs(got - ref).max()):.2e}"
        print(line)


if __name__ == "__main__":
    sys.exit(main())
