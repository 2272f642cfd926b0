"""Train the behaviour networks from the recorded datasets; write weights and the manifest.

    python -m nets.train --data build/data/robust --out nets/weights/robust [--behaviors turn_left ...]
                         [--epochs N] [--seed S]

Per behaviour (`nets/dataset.py` folders): a validation split by route (whole `layout/route`
keys, seeded, about 17.5 % of the frames; by episode if the data has a single route), AdamW with
a cosine learning-rate decay, early stopping on the validation loss (the best epoch's weights are
kept), fixed seeds, `torch.use_deterministic_algorithms(True)` and 2 threads, so the same data,
seed and machine give the same weights.

Loss: the MSE of target speed and of steering, each divided by the variance of its label in the
training frames (floored at 0.1 m/s and 0.02 rad: a behaviour whose speed label hardly varies
must not weigh speed errors a hundredfold), summed. Reported errors (manifest, README) are plain
MSEs in (m/s)^2 and rad^2 on the validation frames.

Augmentation: brightness and contrast jitter per frame and a small per-channel gain (the light
of the room and the print of the mats vary). No horizontal flip: it would turn a right-hand-
traffic lane into a left-hand one and a left turn into a right turn.

The operating regime the data was recorded in (meta.json `regime`, a plain mapping: nets/ knows
nothing of the bench's regimes) is copied into the manifest as `regime`; every behaviour's dataset
must have the same one (or none), and networks kept from an earlier manifest must have it too.

The entry interface (manifest `networks.<b>.entry_interface`, for the interface-aware selector):
from each episode's first frame (where the recording hands the car to the behaviour) the 5th,
50th and 95th percentiles of measured speed, heading error, lateral offset and distance to the
next instruction, over the episodes; and the same percentiles over every frame of the windows.
"""

from __future__ import annotations

import math
import os
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import torch

from selector.behaviors import Behavior
from selector.config_checks import OneLineErrorParser, check_numbers, interval, naming_flags

from .dataset import BehaviorDataset, DatasetError, dataset_hash, load_dataset, route_split
from .model import DEFAULT_CONFIGS, NETWORK_BEHAVIORS, BehaviorNet, NetConfig, network_behavior
from .weights import (CAMERA_KEYS, FORMAT_VERSION, MANIFEST_FORMAT, camera_mismatches, save_weights,
                      weights_file_name, write_manifest)

SPEED_STD_FLOOR = 0.1  # m/s
STEER_STD_FLOOR = 0.02  # rad


@dataclass(frozen=True)
class TrainConfig:
    max_epochs: int = 40
    patience: int = 10  # epochs without a better validation loss before stopping
    batch_size: int = 128
    lr: float = 2e-3
    lr_final: float = 0.05  # final learning rate as a fraction of lr (cosine decay over max_epochs)
    weight_decay: float = 1e-4
    val_fraction: float = 0.175
    augment: bool = True
    brightness: float = 0.25  # gain uniform in 1 +- this
    offset: float = 20.0  # added grey level uniform in +- this
    channel_gain: float = 0.05  # per-channel gain uniform in 1 +- this
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        count = lambda text: interval(text, integer=True)  # noqa: E731
        check_numbers(self, {"max_epochs": count("[1, 100000]"), "patience": count("[1, 100000]"),
                             "batch_size": count("[1, 65536]"), "threads": count("[1, 1024]"),
                             "lr": "(0, 1]", "lr_final": "[0, 1]", "weight_decay": "[0, 1]",
                             "val_fraction": "(0, 0.9]", "brightness": "[0, 1)", "offset": "[0, 255]",
                             "channel_gain": "[0, 1)"})


@dataclass
class TrainResult:
    behavior: Behavior
    net: BehaviorNet
    info: dict[str, Any]


# ----------------------------------------------------------------------------- the split

def split_mask(ds: BehaviorDataset, val_fraction: float, seed: int) -> tuple[np.ndarray, str]:
    """(validation mask, how): by route if the data has two or more routes, else by episode."""
    if len(ds) == 0:
        raise DatasetError(f"{ds.path}: no frames")
    if len(np.unique(ds.route_key)) >= 2:
        return route_split(ds.route_key, val_fraction, seed), "route"
    episodes = np.unique(ds.episode)
    if len(episodes) < 2:
        raise DatasetError(f"{ds.path}: one route and one episode: nothing to validate on "
                           "(record two or more routes)")
    rng = np.random.default_rng(seed)
    n_val = max(1, round(val_fraction * len(episodes)))
    val_eps = rng.choice(episodes, size=min(n_val, len(episodes) - 1), replace=False)
    return np.isin(ds.episode, val_eps), "episode"


def _pct(values: np.ndarray, q: Sequence[float] = (5, 50, 95)) -> dict[str, float | None]:
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {f"p{int(x)}": None for x in q}
    return {f"p{int(x)}": round(float(np.percentile(v, x)), 5) for x in q}


def entry_interface(ds: BehaviorDataset) -> dict[str, Any]:
    """What state the behaviour's training data starts in and covers (module docstring)."""
    first = np.flatnonzero(np.r_[True, ds.episode[1:] != ds.episode[:-1]])
    fields = {"speed": ds.speed, "heading_error": ds.heading_error, "lateral_offset": ds.lateral_offset,
              "distance_to_next": ds.distance_to_next}
    return {
        "definition": "percentiles over the episodes' first frames (entry) and over every frame (window); "
                      "speed m/s, heading_error rad (yaw - lane heading), lateral_offset m (+ left), "
                      "distance_to_next m to the next instruction",
        "episodes": int(len(first)),
        "entry": {k: _pct(v[first]) for k, v in fields.items()},
        "window": {k: _pct(v) for k, v in fields.items()},
        "entry_target_speed": _pct(ds.target_speed[first]),
    }


# ----------------------------------------------------------------------------- training

def _augment(x: torch.Tensor, cfg: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    b = x.shape[0]
    gain = 1 + (torch.rand(b, 1, 1, 1, generator=gen) * 2 - 1) * cfg.brightness
    chan = 1 + (torch.rand(b, 3, 1, 1, generator=gen) * 2 - 1) * cfg.channel_gain
    off = (torch.rand(b, 1, 1, 1, generator=gen) * 2 - 1) * cfg.offset
    return (x * (gain * chan) + off).clamp_(0, 255)


def _predict(net: BehaviorNet, images: torch.Tensor, speed: torch.Tensor, batch: int = 1024) -> torch.Tensor:
    net.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            out.append(net(images[i:i + batch].float(), speed[i:i + batch]))
    return torch.cat(out) if out else torch.zeros(0, 2)


def train_network(ds: BehaviorDataset, config: NetConfig = NetConfig(), train_cfg: TrainConfig = TrainConfig(),
                  progress: bool = True, log: Callable[[str], None] | None = None) -> TrainResult:
    """Train one behaviour's network on its dataset (module docstring). Torch's thread count
    and deterministic-algorithms flag are set for the run and restored after it."""
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(train_cfg.threads)
    torch.use_deterministic_algorithms(True)
    try:
        return _train_network(ds, config, train_cfg, progress, log)
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)


def _train_network(ds: BehaviorDataset, config: NetConfig, train_cfg: TrainConfig, progress: bool,
                   log: Callable[[str], None] | None) -> TrainResult:
    behavior = network_behavior(ds.behavior)
    t0 = time.perf_counter()
    seed = train_cfg.seed * 100 + int(behavior)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    if ds.images.shape[1:] != (config.input_height, config.input_width, config.in_channels):
        raise DatasetError(f"{ds.path}: images are {ds.images.shape[1:]}, the network takes "
                           f"({config.input_height}, {config.input_width}, {config.in_channels})")

    val_mask, split_by = split_mask(ds, train_cfg.val_fraction, train_cfg.seed)
    tr_idx, va_idx = np.flatnonzero(~val_mask), np.flatnonzero(val_mask)
    images = torch.from_numpy(np.ascontiguousarray(ds.images.transpose(0, 3, 1, 2)))  # (N, 3, H, W) uint8
    speed = torch.from_numpy(ds.speed.astype(np.float32)).reshape(-1, 1)
    labels = torch.from_numpy(np.stack([ds.target_speed, ds.steering], 1).astype(np.float32))
    tr, va = torch.from_numpy(tr_idx), torch.from_numpy(va_idx)
    y_tr = labels[tr]
    std = y_tr.std(0, unbiased=False) if len(tr) > 1 else torch.ones(2)
    std = torch.maximum(std, torch.tensor([SPEED_STD_FLOOR, STEER_STD_FLOOR]))
    inv_var = 1.0 / std ** 2

    net = BehaviorNet(config)
    with torch.no_grad():  # start at the training mean: no huge first steps that kill ReLUs
        net.head.bias.copy_(y_tr.mean(0) / net.out_scale)
        net.head.weight.mul_(0.1)
    opt = torch.optim.AdamW(net.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    steps_per_epoch = max(1, math.ceil(len(tr) / train_cfg.batch_size))
    total_steps = steps_per_epoch * train_cfg.max_epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda step: train_cfg.lr_final + (1 - train_cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * min(step, total_steps) / total_steps)))

    def loss_of(pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return (((pred - y) ** 2) * inv_var).mean(0).sum()

    def evaluate(idx: torch.Tensor) -> tuple[float, torch.Tensor]:
        if len(idx) == 0:
            return float("nan"), torch.full((2,), float("nan"))
        pred = _predict(net, images[idx], speed[idx])
        err = ((pred - labels[idx]) ** 2).mean(0)
        return float((err * inv_var).sum()), err

    best = (math.inf, None, -1)
    history: list[dict[str, float]] = []
    from tqdm import tqdm

    bar = tqdm(total=train_cfg.max_epochs, desc=f"train {NETWORK_BEHAVIORS[behavior]:<14}", unit="epoch",
               disable=not progress, file=sys.stderr, leave=True)
    epochs_run = 0
    for epoch in range(train_cfg.max_epochs):
        net.train()
        perm = tr[torch.randperm(len(tr), generator=gen)]
        total, count = 0.0, 0
        for i in range(0, len(perm), train_cfg.batch_size):
            idx = perm[i:i + train_cfg.batch_size]
            x = images[idx].float()
            if train_cfg.augment:
                x = _augment(x, train_cfg, gen)
            pred = net(x, speed[idx])
            loss = loss_of(pred, labels[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
            count += len(idx)
        epochs_run = epoch + 1
        val_loss, val_err = evaluate(va)
        history.append({"epoch": epochs_run, "train_loss": round(total / max(count, 1), 6),
                        "val_loss": round(val_loss, 6)})
        improved = val_loss < best[0] - 1e-9 or best[1] is None
        if improved:
            best = (val_loss, {k: v.detach().clone() for k, v in net.state_dict().items()}, epochs_run)
        bar.set_postfix(train=f"{total / max(count, 1):.4f}", val=f"{val_loss:.4f}", best=best[2])
        bar.update(1)
        if epochs_run - best[2] >= train_cfg.patience:
            break
    bar.close()
    net.load_state_dict(best[1])
    net.eval()
    _, val_err = evaluate(va)
    _, train_err = evaluate(tr)
    baseline = ((labels[va] - y_tr.mean(0)) ** 2).mean(0) if len(va) else torch.full((2,), float("nan"))
    routes_val = sorted(set(ds.route_key[va_idx].tolist()))
    routes_train = sorted(set(ds.route_key[tr_idx].tolist()))

    def mse(e: torch.Tensor) -> dict[str, float]:
        return {"target_speed": float(f"{float(e[0]):.6g}"), "steering": float(f"{float(e[1]):.6g}")}

    info = {
        "split": split_by,
        "frames": {"train": int(len(tr_idx)), "val": int(len(va_idx))},
        "routes": {"train": len(routes_train), "val": len(routes_val)},
        "episodes": {"train": int(len(np.unique(ds.episode[tr_idx]))), "val": int(len(np.unique(ds.episode[va_idx])))},
        "val_routes": routes_val,
        "val_mse": mse(val_err),
        "train_mse": mse(train_err),
        "val_mse_of_mean": mse(baseline),
        "loss_std": {"target_speed": round(float(std[0]), 6), "steering": round(float(std[1]), 6)},
        "epochs": epochs_run,
        "best_epoch": best[2],
        "history": history,
        "train_time_s": round(time.perf_counter() - t0, 2),
    }
    if log:
        log(f"{NETWORK_BEHAVIORS[behavior]:<15} val MSE speed {info['val_mse']['target_speed']:.5f} (m/s)^2, "
            f"steering {info['val_mse']['steering']:.6f} rad^2 (predicting the mean: "
            f"{info['val_mse_of_mean']['target_speed']:.5f}, {info['val_mse_of_mean']['steering']:.6f}); "
            f"{info['frames']['train']}/{info['frames']['val']} train/val frames, "
            f"{info['routes']['train']}/{info['routes']['val']} routes, best epoch {best[2]} of {epochs_run}, "
            f"{info['train_time_s']:.0f} s")
    return TrainResult(behavior, net, info)


# ----------------------------------------------------------------------------- all of them

def _portable(path: Path) -> str:
    """A path for the manifest: relative as given, never an absolute machine path."""
    return path.name if path.is_absolute() else path.as_posix()


def train_all(data: str | Path, out: str | Path, behaviors: Iterable[Any] | None = None,
              train_cfg: TrainConfig = TrainConfig(), configs: Mapping[Behavior, NetConfig] | None = None,
              progress: bool = True, log: Callable[[str], None] | None = print,
              command: str | None = None) -> dict[str, Any]:
    """Train the behaviours' networks from `data/<behavior>/`, write `out/<behavior>.safetensors`
    and `out/manifest.json`; returns the manifest. Networks already in `out` that are not
    retrained are kept in the manifest if their data settings match (else it is an error)."""
    data, out = Path(data), Path(out)
    wanted = [network_behavior(b) for b in behaviors] if behaviors is not None else list(NETWORK_BEHAVIORS)
    configs = dict(DEFAULT_CONFIGS, **(configs or {}))
    t0 = time.perf_counter()
    datasets = {b: load_dataset(data / NETWORK_BEHAVIORS[b]) for b in wanted}
    first = datasets[wanted[0]]
    camera, turn_distance = first.meta.get("camera"), first.meta.get("turn_distance")
    if not isinstance(camera, dict) or turn_distance is None:
        raise DatasetError(f"{first.path}: meta.json lacks 'camera' or 'turn_distance'")
    regime = _regime_of(datasets)
    for b, ds in datasets.items():
        bad = camera_mismatches(camera, ds.meta.get("camera") or {})
        if bad:
            raise DatasetError(f"{ds.path}: camera settings differ from {first.path}'s ({'; '.join(bad)})")
        if ds.meta.get("turn_distance") != turn_distance:
            raise DatasetError(f"{ds.path}: turn distance {ds.meta.get('turn_distance')} differs from "
                               f"{first.path}'s {turn_distance}")
        cfg = configs[b]
        if (camera.get("input_width"), camera.get("input_height")) != (cfg.input_width, cfg.input_height):
            raise DatasetError(f"{ds.path}: camera input {camera.get('input_width')}x{camera.get('input_height')} "
                               f"differs from the network's {cfg.input_width}x{cfg.input_height}")

    manifest_path = out / "manifest.json"
    networks: dict[str, Any] = {}
    if manifest_path.exists():
        from .weights import read_manifest

        old = read_manifest(out)
        if (not camera_mismatches(camera, old["camera"]) and old.get("turn_distance") == turn_distance
                and old.get("regime") == regime):
            networks = {k: v for k, v in old["networks"].items() if network_behavior(k) not in wanted}
        elif any(network_behavior(k) not in wanted for k in old["networks"]):
            raise DatasetError(f"{manifest_path}: the networks there were trained on other camera settings, "
                               "turn distance or regime; retrain all of them (or write to another folder)")
    out.mkdir(parents=True, exist_ok=True)
    # Trained into a staging folder beside `out` and moved in with the manifest only once all are
    # done: a Ctrl-C (or a crash) mid-way left new weight files under the old manifest, and every
    # later use refused the folder (the shipped weights, for `make train`).
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.training-", dir=out.parent))
    try:
        for b in wanted:
            ds = datasets[b]
            res = train_network(ds, configs[b], train_cfg, progress=progress, log=log)
            file = weights_file_name(b)
            sha = save_weights(staging / file, res.net.state_dict(), configs[b], b, camera)
            networks[NETWORK_BEHAVIORS[b]] = {
                "behavior": b.name, "behavior_value": int(b), "file": file, "sha256": sha,
                "config": configs[b].to_dict(), "parameters": res.net.parameter_count(),
                "data_hash": dataset_hash(ds.path), **res.info,
                "entry_interface": entry_interface(ds),
            }
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)  # `out` as it was
        raise
    networks = {k: networks[k] for k in NETWORK_BEHAVIORS.values() if k in networks}
    total = round(time.perf_counter() - t0, 1)
    manifest = {
        "format": MANIFEST_FORMAT, "format_version": FORMAT_VERSION,
        "data": {"root": _portable(data), "hash": dataset_hash(data),
                 "behaviors": {n: v["data_hash"] for n, v in networks.items()}},
        "turn_distance": turn_distance,
        "stop_distance": first.meta.get("stop_distance"),
        "regime": regime,
        "camera": camera,
        "camera_checked_keys": list(CAMERA_KEYS),
        "input": {"image": f"(B, 3, {first.images.shape[1]}, {first.images.shape[2]}) float 0..255 RGB "
                           "(nets.dataset.to_net_input of the camera frame; the runtime takes (H, W, 3) uint8)",
                  "speed": "(B, 1) measured speed, m/s"},
        "outputs": {"0": "target_speed, m/s", "1": "steering, rad (bicycle angle, + left)"},
        "training": {**asdict(train_cfg), "behaviors_trained": [NETWORK_BEHAVIORS[b] for b in wanted],
                     "time_s": total, "torch": torch.__version__, "python": platform.python_version(),
                     "command": command},
        "networks": networks,
    }
    try:
        for b in wanted:  # each file whole (a rename), then the manifest that names them
            os.replace(staging / weights_file_name(b), out / weights_file_name(b))
        write_manifest(out, manifest)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    if log:
        log(f"trained {len(wanted)} network(s) in {total:.0f} s -> {out}/ ({', '.join(weights_file_name(b) for b in wanted)}, "
            "manifest.json)")
    return manifest


def _regime_of(datasets: Mapping[Behavior, BehaviorDataset]) -> dict[str, Any] | None:
    """The regime every dataset was recorded in (meta.json `regime`; None for data from before
    regimes were recorded); a DatasetError naming the first that differs."""
    items = list(datasets.values())
    regime = items[0].meta.get("regime")
    for ds in items[1:]:
        other = ds.meta.get("regime")
        if other != regime:
            def name(r: Any) -> str:
                return repr(r.get("name")) if isinstance(r, dict) else "none"
            keys = sorted(k for k in set(regime or {}) | set(other or {})
                          if (regime or {}).get(k) != (other or {}).get(k))
            raise DatasetError(f"{ds.path}: recorded in regime {name(other)}, {items[0].path} in {name(regime)} "
                               f"(differ in: {', '.join(keys)}); the behaviours of one set of weights share "
                               "one regime")
    return regime


_FLAGS = {"max_epochs": "--epochs", "patience": "--patience", "threads": "--threads"}  # TrainConfig field: flag


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m nets.train", description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="build/data/robust",
                    help="dataset root with one folder per behaviour (default %(default)s)")
    ap.add_argument("--out", default="nets/weights/robust", help="weights folder (default %(default)s)")
    ap.add_argument("--behaviors", nargs="+", metavar="B", choices=list(NETWORK_BEHAVIORS.values()),
                    help="behaviours to train (default: all four)")
    ap.add_argument("--epochs", type=int, default=TrainConfig.max_epochs, help="maximum epochs (default %(default)s)")
    ap.add_argument("--patience", type=int, default=TrainConfig.patience, help="early-stopping patience (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="a non-negative integer (default %(default)s)")
    ap.add_argument("--threads", type=int, default=TrainConfig.threads,
                    help="torch intra-op threads (default %(default)s)")
    ap.add_argument("--no-augment", action="store_true",
                    help="train on the frames as recorded (default: brightness, colour and offset jitter)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if args.seed < 0:  # numpy refuses it only after the data is loaded, without naming the flag
        print(f"error: --seed must be a non-negative integer, got {args.seed}", file=sys.stderr)
        return 2
    try:
        cfg = TrainConfig(max_epochs=args.epochs, patience=args.patience, seed=args.seed, threads=args.threads,
                          augment=not args.no_augment)
    except ValueError as exc:  # TrainConfig names its field: say the flag it came from
        print(f"error: {naming_flags(str(exc), _FLAGS)}", file=sys.stderr)
        return 2
    if (problem := _unwritable(Path(args.out))) is not None:  # before the data is loaded and trained on
        print(f"error: --out {args.out}: {problem}", file=sys.stderr)
        return 2
    try:
        train_all(args.data, args.out, args.behaviors, cfg, progress=not args.quiet,
                  command=" ".join(["python -m nets.train", "--data", _portable(Path(args.data)), "--out",
                                    _portable(Path(args.out)), "--epochs", str(args.epochs), "--seed", str(args.seed),
                                    *(["--behaviors", *args.behaviors] if args.behaviors else [])]))
    except (DatasetError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted: no network written, {args.out} is as it was", file=sys.stderr)
        return 130
    return 0


def _unwritable(out: Path) -> str | None:
    """Why `out` cannot take the weights (not a folder, read-only, full), or None."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-probe-"):
            pass
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=f".{out.name}.write-probe-"):
            pass  # the staging folder is made beside it
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


if __name__ == "__main__":
    sys.exit(main())
