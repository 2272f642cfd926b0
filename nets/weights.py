"""The shipped weights: one safetensors file per network plus `manifest.json`, loaded without
executing code.

    nets/weights/<regime>/manifest.json            what was trained from what, and how well (below)
    nets/weights/<regime>/follow_lane.safetensors  one network's tensors (float32, BehaviorNet names)
    nets/weights/<regime>/turn_left.safetensors    + metadata: format, behaviour, NetConfig, camera
    ...

One folder per operating regime the bench ships weights for (`robust`, `paper`; the regimes are
the bench's, bench/drive/regimes.yaml).

safetensors is a JSON header plus raw little-endian tensor bytes: reading one cannot run code
(unlike a pickled `.pt` file); header, metadata and tensors are read by the safetensors library.
Only `.safetensors` files are ever opened; a manifest naming anything else is refused.

Every problem is a `WeightsError` (a ValueError) that names the file and the mismatch: a
missing or unreadable file, bytes that differ from the manifest's sha256, wrong or missing
tensor names, wrong shapes or dtypes, non-finite values, a NetConfig, behaviour, camera
setting or input size that differs from the manifest or from what the caller expects, a
manifest without one of the networks.

The manifest (`format` "selector-bench-behavior-networks", `format_version` 1): `data` (root,
dataset hash, per-behaviour hashes), `turn_distance` and `stop_distance` of the data (the
selector's Turn Distance must equal it), `regime` (the operating regime the data was recorded in,
copied from its meta.json as a plain mapping; absent or null for weights from before regimes), `camera` (the dataset's camera settings, input size
included), `input`/`outputs` conventions, `training` (seed, threads, epochs, total time, torch
version), and `networks.<behavior>`: file, sha256, NetConfig, parameter count, frame and route
counts of the train/validation split, validation MSE of speed and steering (and the MSE of
predicting the training mean, for scale), epochs, training time, and the `entry_interface`
measured on the training data (`nets/train.py` says how).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any, Mapping

import torch

from selector.behaviors import Behavior
from selector.config_checks import ConfigError, finite_number

from .model import NETWORK_BEHAVIORS, NetConfig, expected_tensor_shapes, network_behavior

WEIGHTS_FORMAT = "selector-bench-behavior-net"
MANIFEST_FORMAT = "selector-bench-behavior-networks"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
SUFFIX = ".safetensors"
#: Camera settings that change what a network sees; each must match between the weights, the
#: manifest and the camera the networks are run with (the renderer backend and frame rate do not
#: change the picture: the two backends are pixel-identical on the ground).
# the ground texture's resolution too: the frames of another one are not those the networks learnt
# from (32 px/m instead of 256 doubled the lateral error without a word)
CAMERA_KEYS = ("width", "height", "vfov_deg", "mount_height", "mount_x", "pitch_deg",
               "input_width", "input_height", "texture_px_per_m")
METADATA_KEY = "selector_bench"  # the safetensors metadata entry (sorted JSON) this project writes


class WeightsError(ValueError):
    """A weights file or manifest that cannot be used as it is; the message names the file."""


def weights_file_name(behavior: Behavior | int | str) -> str:
    return NETWORK_BEHAVIORS[network_behavior(behavior)] + SUFFIX


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def camera_mismatches(expected: Mapping[str, Any], actual: Mapping[str, Any]) -> list[str]:
    """The CAMERA_KEYS on which two camera-settings dicts differ ('key: a != b'; a key missing
    from either side counts)."""
    out = []
    for key in CAMERA_KEYS:
        a, b = expected.get(key), actual.get(key)
        if a is None or b is None:
            if a is not b:
                out.append(f"{key}: {a!r} != {b!r}")
            continue
        try:
            same = math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-9)
        except (TypeError, ValueError):
            same = a == b
        if not same:
            out.append(f"{key}: {a!r} != {b!r}")
    return out


# ------------------------------------------------------------------------------- one file

def save_weights(path: str | Path, state_dict: Mapping[str, torch.Tensor], config: NetConfig,
                 behavior: Behavior | int | str, camera: Mapping[str, Any]) -> str:
    """Write one network's weights (float32) with its metadata; returns the file's sha256."""
    from safetensors.torch import save

    b = network_behavior(behavior)
    shapes = expected_tensor_shapes(config)
    tensors = {k: v.detach().to(torch.float32).contiguous().cpu() for k, v in state_dict.items() if k in shapes}
    missing = sorted(set(shapes) - set(tensors))
    if missing:
        raise WeightsError(f"{path}: state dict lacks {missing}")
    info = {"format": WEIGHTS_FORMAT, "format_version": FORMAT_VERSION, "behavior": NETWORK_BEHAVIORS[b],
            "behavior_value": int(b), "net_config": config.to_dict(), "camera": dict(camera),
            "input_width": config.input_width, "input_height": config.input_height}
    # One metadata entry holding sorted JSON: safetensors writes its metadata map in no fixed
    # order, and the same training should give the same bytes.
    data = save(tensors, metadata={METADATA_KEY: json.dumps(info, sort_keys=True, allow_nan=False)})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return sha256_bytes(data)


def _metadata(path: Path) -> dict[str, str]:
    """The file's safetensors metadata map (empty if it has none), read by the safetensors library."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(path, "pt") as f:
            return dict(f.metadata() or {})
    except SafetensorError as exc:
        raise WeightsError(f"{path}: corrupt weights file ({exc}; not safetensors, or truncated)") from None
    except OSError as exc:
        raise WeightsError(f"{path}: unreadable ({exc})") from None


def load_weights(path: str | Path, expected_config: NetConfig | None = None,
                 camera: Mapping[str, Any] | None = None, behavior: Behavior | int | str | None = None,
                 sha256: str | None = None) -> tuple[dict[str, torch.Tensor], NetConfig, dict[str, Any]]:
    """Read and check one network's weights file: (state dict, NetConfig, metadata).

    Checked: readable safetensors with this project's metadata; the sha256 (if given, e.g. from
    the manifest); the NetConfig (equal to `expected_config` if given); tensor names, shapes,
    dtype float32 and finiteness against the NetConfig; the behaviour (if given); the camera
    settings (CAMERA_KEYS equal to `camera`, if given) and the input size."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    path = Path(path)
    if path.suffix != SUFFIX:
        raise WeightsError(f"{path}: not a {SUFFIX} file; only safetensors weights are loaded (a pickled "
                           ".pt/.pth file could run code when loaded)")
    if not path.is_file():
        raise WeightsError(f"{path}: weights file missing")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise WeightsError(f"{path}: unreadable ({exc})") from None
    if sha256 is not None and sha256_bytes(data) != sha256:
        raise WeightsError(f"{path}: content differs from the sha256 in the manifest (corrupt, or changed "
                           "since training)")
    metadata = _metadata(path)  # a corrupt or truncated file stops here
    try:
        meta = json.loads(metadata[METADATA_KEY])
        if not isinstance(meta, dict):
            raise TypeError("not a JSON object")
    except (KeyError, TypeError, ValueError):
        meta = {}
    if meta.get("format") != WEIGHTS_FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise WeightsError(f"{path}: not a behaviour-network weights file (format {meta.get('format')!r} "
                           f"version {meta.get('format_version')!r}, expected {WEIGHTS_FORMAT!r} {FORMAT_VERSION})")
    try:
        config = NetConfig.from_dict(meta["net_config"])
        file_camera = dict(meta["camera"])
        file_behavior = network_behavior(meta["behavior"])
    except (KeyError, TypeError, ValueError) as exc:
        raise WeightsError(f"{path}: bad metadata ({type(exc).__name__}: {exc})") from None
    if behavior is not None and file_behavior != network_behavior(behavior):
        raise WeightsError(f"{path}: holds the {file_behavior.name} network, expected {network_behavior(behavior).name}")
    if expected_config is not None and config != expected_config:
        diff = [f"{k}: {getattr(config, k)!r} != expected {getattr(expected_config, k)!r}"
                for k in NetConfig.__dataclass_fields__ if getattr(config, k) != getattr(expected_config, k)]
        raise WeightsError(f"{path}: network configuration differs ({'; '.join(diff)})")
    if (meta.get("input_width"), meta.get("input_height")) != (config.input_width, config.input_height):
        raise WeightsError(f"{path}: input size {meta.get('input_width')}x{meta.get('input_height')} in the metadata "
                           f"differs from the network's {config.input_width}x{config.input_height}")
    cam_in = (file_camera.get("input_width"), file_camera.get("input_height"))
    if cam_in != (config.input_width, config.input_height):
        raise WeightsError(f"{path}: camera input size {cam_in[0]}x{cam_in[1]} differs from the network's "
                           f"input {config.input_width}x{config.input_height}")
    if camera is not None:
        bad = camera_mismatches(camera, file_camera)
        if bad:
            raise WeightsError(f"{path}: camera settings differ from the expected ({'; '.join(bad)}; "
                               "expected != file)")
    try:
        tensors = load(data)
    except SafetensorError as exc:
        raise WeightsError(f"{path}: corrupt weights file ({exc})") from None
    shapes = expected_tensor_shapes(config)
    missing, extra = sorted(set(shapes) - set(tensors)), sorted(set(tensors) - set(shapes))
    if missing or extra:
        raise WeightsError(f"{path}: wrong tensor names (missing {missing}, unexpected {extra})")
    for name, shape in shapes.items():
        t = tensors[name]
        if tuple(t.shape) != shape:
            raise WeightsError(f"{path}: tensor {name!r} has shape {tuple(t.shape)}, the network needs {shape}")
        if t.dtype != torch.float32:
            raise WeightsError(f"{path}: tensor {name!r} has dtype {t.dtype}, expected torch.float32")
        if not torch.isfinite(t).all():
            raise WeightsError(f"{path}: tensor {name!r} holds NaN or infinite values")
    return tensors, config, meta


# ------------------------------------------------------------------------------- manifest

def read_manifest(weights_dir: str | Path) -> dict[str, Any]:
    path = Path(weights_dir) / MANIFEST_NAME
    if not path.is_file():
        raise WeightsError(f"{path}: manifest missing (train with `make data train REGIME=<name>` for "
                           "nets/weights/<name>, or check the weights folder)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WeightsError(f"{path}: unreadable manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT \
            or manifest.get("format_version") != FORMAT_VERSION:
        raise WeightsError(f"{path}: not a behaviour-networks manifest (format "
                           f"{manifest.get('format') if isinstance(manifest, dict) else None!r}, expected "
                           f"{MANIFEST_FORMAT!r} version {FORMAT_VERSION})")
    for key in ("networks", "camera", "turn_distance"):
        if key not in manifest:
            raise WeightsError(f"{path}: manifest lacks {key!r}")
    for key in ("networks", "camera"):  # a null or a list here was an AttributeError in every user
        if not isinstance(manifest[key], dict):
            raise WeightsError(f"{path}: {key!r} must be an object, got {type(manifest[key]).__name__}")
    for name, entry in manifest["networks"].items():  # no sha256: the files would load unchecked
        if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
            raise WeightsError(f"{path}: network {name!r} has no sha256 of its file")
    try:  # here, so that the error names the manifest (the selector's own check cannot)
        finite_number("turn_distance", manifest["turn_distance"], "(0, 10] m", where=str(path))
        if manifest.get("stop_distance") is not None:  # of the data; the selector's is its config's
            finite_number("stop_distance", manifest["stop_distance"], "[0, 10] m", where=str(path))
    except ConfigError as exc:
        raise WeightsError(str(exc)) from None
    return manifest


def write_manifest(weights_dir: str | Path, manifest: Mapping[str, Any]) -> Path:
    path = Path(weights_dir) / MANIFEST_NAME
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


def load_network_weights(weights_dir: str | Path, behavior: Behavior | int | str,
                         manifest: Mapping[str, Any] | None = None, camera: Mapping[str, Any] | None = None,
                         ) -> tuple[dict[str, torch.Tensor], NetConfig, dict[str, Any]]:
    """One network by the manifest: its file, sha256, NetConfig and the manifest's camera (and
    the caller's `camera`, if given) all checked. Returns (state dict, NetConfig, manifest entry)."""
    weights_dir = Path(weights_dir)
    manifest = manifest if manifest is not None else read_manifest(weights_dir)
    mpath = weights_dir / MANIFEST_NAME
    b = network_behavior(behavior)
    name = NETWORK_BEHAVIORS[b]
    entry = manifest["networks"].get(name)
    if not isinstance(entry, dict):
        raise WeightsError(f"{mpath}: no network for {name} (has: {', '.join(sorted(manifest['networks'])) or 'none'})")
    file = str(entry.get("file", ""))
    if Path(file).name != file or not file:
        raise WeightsError(f"{mpath}: network {name}: bad file name {file!r} (a plain name in the weights folder)")
    if camera is not None:
        bad = camera_mismatches(camera, manifest["camera"])
        if bad:
            raise WeightsError(f"{mpath}: camera settings differ from the camera in use ({'; '.join(bad)}; "
                               "in use != trained)")
    try:
        expected = NetConfig.from_dict(entry["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise WeightsError(f"{mpath}: network {name}: bad config ({type(exc).__name__}: {exc})") from None
    path = weights_dir / file
    tensors, config, meta = load_weights(path, expected, manifest["camera"], b, entry.get("sha256"))
    return tensors, config, dict(entry)
