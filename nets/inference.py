"""Batched inference: several behaviour networks on the same frame in one forward pass.

    nets = BehaviorNetworks.load("nets/weights/robust")            # checks every file (nets/weights.py)
    out = nets.predict(frame, speed, [Behavior.FOLLOW_LANE, Behavior.TURN_LEFT])
    out[Behavior.TURN_LEFT]  # (target_speed m/s, steering rad)

`frame` is the networks' input, (60, 80, 3) uint8 RGB (`nets.dataset.to_net_input` of the
camera frame; a (B, 60, 80, 3) stack works with `predict_batch`). The networks asked for are
stacked into one `StackedNets` (built once per subset, cached), so two networks cost about 1.25x
one (`python -m bench.benchmarks.nets_speed`). Transition and Stop are not networks (the
selector reuses Follow Lane's steering with a fixed speed): asking for them is a ValueError.

Threads: at batch 1 these networks are too small to gain from intra-op threads; one thread is
the fastest and leaves the other core to the plant. `load` sets `torch.set_num_threads(1)`
unless told otherwise (`num_threads=None` leaves torch's setting alone).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import torch

from selector.behaviors import Behavior

from .model import NETWORK_BEHAVIORS, BehaviorNet, NetConfig, network_behavior
from .stacked import StackedNets
from .weights import MANIFEST_NAME, WeightsError, load_network_weights, read_manifest

WEIGHTS_ROOT = Path(__file__).resolve().parent / "weights"  # one folder per regime preset (bench/drive/regimes.yaml)
DEFAULT_WEIGHTS = WEIGHTS_ROOT / "robust"


class BehaviorNetworks:
    """The loaded networks (a subset of the four, all four by default) and their manifest."""

    def __init__(self, state_dicts: Mapping[Behavior, Mapping[str, torch.Tensor]],
                 configs: Mapping[Behavior, NetConfig], manifest: Mapping[str, Any] | None = None,
                 source: Path | None = None):
        self.state_dicts = {network_behavior(b): dict(sd) for b, sd in state_dicts.items()}
        self.configs = {network_behavior(b): c for b, c in configs.items()}
        if set(self.state_dicts) != set(self.configs):
            raise ValueError("state_dicts and configs must name the same behaviours")
        self.manifest = dict(manifest or {})
        self.source = source
        self._stacks: dict[tuple[Behavior, ...], list[tuple[StackedNets, list[int]]]] = {}
        self._fast: dict[tuple, tuple[list[Behavior], StackedNets | None, tuple[int, int, int]]] = {}

    # ----------------------------------------------------------------------------- loading
    @classmethod
    def load(cls, weights_dir: str | Path = DEFAULT_WEIGHTS, behaviors: Iterable[Behavior | int | str] | None = None,
             camera: Mapping[str, Any] | None = None, turn_distance: float | None = None,
             num_threads: int | None = 1) -> "BehaviorNetworks":
        """Load from a weights folder (its manifest.json and safetensors files), every file
        checked. `behaviors`: the ones needed (default all four networks; each must be in the
        manifest). `camera`: the camera the networks will see (`bench.plant.camera.camera_settings` for the bench's);
        `turn_distance`: the selector's, which must equal the data's. Any mismatch: WeightsError."""
        weights_dir = Path(weights_dir)
        manifest = read_manifest(weights_dir)
        mpath = weights_dir / MANIFEST_NAME
        if turn_distance is not None and abs(float(manifest["turn_distance"]) - float(turn_distance)) > 1e-9:
            raise WeightsError(f"{mpath}: the networks were trained with turn distance {manifest['turn_distance']} m, "
                               f"the selector uses {turn_distance} m (they must be equal)")
        wanted = [network_behavior(b) for b in behaviors] if behaviors is not None else list(NETWORK_BEHAVIORS)
        sds, cfgs = {}, {}
        for b in wanted:
            sds[b], cfgs[b], _ = load_network_weights(weights_dir, b, manifest, camera)
        if num_threads is not None:
            torch.set_num_threads(num_threads)
        return cls(sds, cfgs, manifest, weights_dir)

    @classmethod
    def from_modules(cls, nets: Mapping[Behavior, BehaviorNet]) -> "BehaviorNetworks":
        return cls({b: n.state_dict() for b, n in nets.items()}, {b: n.config for b, n in nets.items()})

    @property
    def behaviors(self) -> list[Behavior]:
        return sorted(self.state_dicts)

    @property
    def turn_distance(self) -> float | None:
        return self.manifest.get("turn_distance")

    def entry_interface(self, behavior: Behavior | int | str) -> dict[str, Any] | None:
        """The manifest's entry interface of a network (None if not loaded from a manifest)."""
        entry = self.manifest.get("networks", {}).get(NETWORK_BEHAVIORS[network_behavior(behavior)])
        return None if entry is None else entry.get("entry_interface")

    def module(self, behavior: Behavior | int | str) -> BehaviorNet:
        """A plain BehaviorNet of one network (eval mode), e.g. for export or training."""
        b = self._check([behavior])[0]
        net = BehaviorNet(self.configs[b])
        net.load_state_dict(self.state_dicts[b])
        return net.eval()

    # ----------------------------------------------------------------------------- inference
    def _check(self, behaviors: Iterable[Behavior | int | str]) -> list[Behavior]:
        out = []
        for b in behaviors:
            nb = network_behavior(b)
            if nb not in self.state_dicts:
                raise ValueError(f"{nb.name} is not loaded (loaded: {[x.name for x in self.behaviors]})")
            if nb in out:
                raise ValueError(f"{nb.name} asked for twice")
            out.append(nb)
        if not out:
            raise ValueError("no behaviour asked for")
        return out

    def stack(self, behaviors: Sequence[Behavior]) -> list[tuple[StackedNets, list[int]]]:
        """The stacked model(s) for these behaviours (one per distinct NetConfig; one in
        practice), with the positions in `behaviors` each one fills. Cached."""
        key = tuple(behaviors)
        stacks = self._stacks.get(key)
        if stacks is None:
            groups: dict[NetConfig, list[int]] = {}
            for i, b in enumerate(behaviors):
                groups.setdefault(self.configs[b], []).append(i)
            stacks = [(StackedNets(cfg, [self.state_dicts[behaviors[i]] for i in idx]).eval(), idx)
                      for cfg, idx in groups.items()]
            self._stacks[key] = stacks
        return stacks

    def predict_batch(self, images: np.ndarray | torch.Tensor, speeds: np.ndarray | torch.Tensor | float,
                      behaviors: Sequence[Behavior | int | str]) -> np.ndarray:
        """images (B, 60, 80, 3) uint8 (or any real dtype 0..255), speeds (B,) m/s ->
        (B, len(behaviors), 2) float32: target_speed (m/s), steering (rad)."""
        bs = self._check(behaviors)
        img = torch.as_tensor(images)
        if img.ndim != 4 or img.shape[3] != 3:
            raise ValueError(f"images must be (B, H, W, 3), got {tuple(img.shape)}")
        cfg0 = self.configs[bs[0]]
        if tuple(img.shape[1:3]) != (cfg0.input_height, cfg0.input_width):
            raise ValueError(f"images are {img.shape[2]}x{img.shape[1]}, the networks take "
                             f"{cfg0.input_width}x{cfg0.input_height} (nets.dataset.to_net_input)")
        speed = torch.as_tensor(speeds, dtype=torch.float32).reshape(-1)
        if speed.numel() == 1 and img.shape[0] != 1:
            speed = speed.expand(img.shape[0])
        if speed.numel() != img.shape[0]:
            raise ValueError(f"{speed.numel()} speeds for {img.shape[0]} images")
        with torch.inference_mode():
            stacks = self.stack(bs)
            if len(stacks) == 1:
                return stacks[0][0](img, speed).numpy()
            out = torch.empty(img.shape[0], len(bs), 2)
            for model, idx in stacks:
                out[:, idx] = model(img, speed)
            return out.numpy()

    def predict(self, image: np.ndarray, speed: float,
                behaviors: Sequence[Behavior | int | str]) -> dict[Behavior, tuple[float, float]]:
        """One frame (60, 80, 3) uint8 and the measured speed (m/s) through the networks asked
        for, in one batched forward pass -> {behaviour: (target_speed m/s, steering rad)}."""
        key = tuple(behaviors)
        fast = self._fast.get(key)
        if fast is None:
            bs = self._check(key)
            stacks = self.stack(bs)
            cfg = self.configs[bs[0]]
            fast = self._fast[key] = (bs, stacks[0][0] if len(stacks) == 1 else None,
                                      (cfg.input_height, cfg.input_width, 3))
        bs, model, shape = fast
        if model is None or not isinstance(image, np.ndarray) or image.shape != shape or image.dtype != np.uint8:
            out = self.predict_batch(np.asarray(image)[None], np.float32(speed), bs)[0]
        else:
            with torch.inference_mode():
                img = torch.from_numpy(np.ascontiguousarray(image) if image.flags.writeable
                                       else image.copy())[None]
                out = model(img, torch.tensor([float(speed)])).numpy()[0]
        return {b: (float(out[i, 0]), float(out[i, 1])) for i, b in enumerate(bs)}
