"""Behaviour-network inference speed: per-network latency at batch 1 on the CPU, torch and ONNX
Runtime, and the cost of running two (and four) networks batched against one.

    python -m bench.benchmarks.nets_speed [--weights nets/weights/robust] [--rounds 15] [--calls 200]
                                          [--threads 1]

The machine is shared and noisy, so every variant is timed in the same run, interleaved round
by round (each round times `--calls` calls of every variant in turn), and the comparisons are
printed as ratios of medians measured side by side. Variants:

- torch `predict`, the runtime call (`nets.inference.BehaviorNetworks.predict`: frame (60, 80, 3)
  uint8 and speed in, {behaviour: (speed, steering)} out), one network each, then two (Follow Lane
  + Turn Left, what the interpolation strategy runs) and four in one batched forward pass;
- torch forward only (`nets.stacked.StackedNets` on a ready tensor) for 1, 2, 4 networks, and the
  plain `BehaviorNet` module (channels-first, what training uses) for scale;
- ONNX Runtime (1 intra-op thread): each network's exported graph, and the stacked graphs of 2 and
  4 networks (grouped convolutions).

Without shipped weights (a fresh checkout before `make train`) the networks are randomly
initialised: the latency does not depend on the values. No test asserts on time.
"""

from __future__ import annotations

import statistics
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from nets.inference import DEFAULT_WEIGHTS, BehaviorNetworks
from nets.model import DEFAULT_CONFIGS, NETWORK_BEHAVIORS, BehaviorNet
from nets.weights import WeightsError
from selector.behaviors import Behavior
from bench.arguments import OneLineErrorParser

TARGET_RATIO = 1.3  # two networks batched vs one (issue 5)


def _samples(fn: Callable[[], object], calls: int) -> list[float]:
    out = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _stats(xs: list[float]) -> tuple[float, float]:
    xs = sorted(xs)
    return statistics.median(xs) * 1e6, xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.nets_speed", description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=None, help="weights folder (default: the shipped nets/weights/robust)")
    ap.add_argument("--rounds", type=int, default=15, help="interleaved rounds (default %(default)s)")
    ap.add_argument("--calls", type=int, default=200, help="timed calls per variant and round (default %(default)s)")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default %(default)s)")
    args = ap.parse_args(argv)

    weights = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    try:
        nets = BehaviorNetworks.load(weights, num_threads=args.threads)
        source = "shipped weights" if weights == DEFAULT_WEIGHTS else f"weights {weights.name}/"
    except WeightsError as exc:
        torch.manual_seed(0)
        nets = BehaviorNetworks.from_modules({b: BehaviorNet(DEFAULT_CONFIGS[b]).eval() for b in NETWORK_BEHAVIORS})
        torch.set_num_threads(args.threads)
        source = f"random weights (no usable weights: {exc})"
    cfg = nets.configs[Behavior.FOLLOW_LANE]
    params = nets.module(Behavior.FOLLOW_LANE).parameter_count()
    print(f"networks  {source}; {params} parameters each, input {cfg.input_width}x{cfg.input_height}; "
          f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)")

    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (cfg.input_height, cfg.input_width, 3), dtype=np.uint8)
    speed = 1.2
    fl, tl = Behavior.FOLLOW_LANE, Behavior.TURN_LEFT
    all4 = list(NETWORK_BEHAVIORS)
    sets = {1: [fl], 2: [fl, tl], 4: all4}

    variants: dict[str, Callable[[], object]] = {}
    for b in all4:
        variants[f"predict {NETWORK_BEHAVIORS[b]}"] = (lambda b=b: nets.predict(frame, speed, [b]))
    variants["predict x2"] = lambda: nets.predict(frame, speed, sets[2])
    variants["predict x4"] = lambda: nets.predict(frame, speed, sets[4])
    img_t = torch.from_numpy(frame)[None]
    sp_t = torch.tensor([speed])
    for k, bs in sets.items():
        model = nets.stack(bs)[0][0]
        variants[f"forward x{k}"] = (lambda m=model: m(img_t, sp_t))
    module = nets.module(fl)
    chw = img_t.permute(0, 3, 1, 2).float().contiguous()
    variants["module (plain)"] = lambda: module(chw, sp_t.reshape(1, 1))

    ort_note = ""
    try:
        import onnxruntime  # noqa: F401

        from nets.export_onnx import export_module, ort_session
        from nets.stacked import GroupedStackedNets

        feed = {"image": chw.numpy(), "speed": np.array([[speed]], np.float32)}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for b in all4:
                sess = ort_session(export_module(nets.module(b), cfg))
                variants[f"ort {NETWORK_BEHAVIORS[b]}"] = (lambda s=sess: s.run(None, feed))
            for k in (2, 4):
                stacked = GroupedStackedNets(cfg, [nets.state_dicts[b] for b in sets[k]])
                sess = ort_session(export_module(stacked, cfg, stacked=True))
                variants[f"ort x{k}"] = (lambda s=sess: s.run(None, feed))
    except ImportError as exc:
        ort_note = f"ONNX Runtime not measured ({exc})"

    samples: dict[str, list[float]] = {name: [] for name in variants}
    with torch.inference_mode():
        for fn in variants.values():  # warm-up (builds and caches the stacks)
            _samples(fn, 50)
        for _ in range(args.rounds):
            for name, fn in variants.items():
                samples[name] += _samples(fn, args.calls)
    st = {name: _stats(xs) for name, xs in samples.items()}

    print(f"\nbatch 1, {args.rounds} rounds x {args.calls} calls, interleaved")
    print(f"{'variant':<24} {'p50 us':>8} {'p99 us':>8} {'frames/s':>9}")
    for name, (p50, p99) in st.items():
        print(f"{name:<24} {p50:8.1f} {p99:8.1f} {1e6 / p50:9.0f}")
    if ort_note:
        print(ort_note)

    # "One network": the mean of the four single-network medians (they differ only by noise).
    one = statistics.fmean(st[f"predict {NETWORK_BEHAVIORS[b]}"][0] for b in all4)
    print("\nratios of medians (same run; one = the mean of the four single networks)")
    print(f"  torch predict  two / one {st['predict x2'][0] / one:.2f}  (target <= {TARGET_RATIO}), "
          f"four / one {st['predict x4'][0] / one:.2f}")
    f1 = st["forward x1"][0]
    print(f"  torch forward  two / one {st['forward x2'][0] / f1:.2f}, four / one {st['forward x4'][0] / f1:.2f}; "
          f"plain module / stacked one {st['module (plain)'][0] / f1:.2f}")
    if "ort x2" in st:
        o1 = statistics.fmean(st[f"ort {NETWORK_BEHAVIORS[b]}"][0] for b in all4)
        print(f"  onnxruntime    two / one {st['ort x2'][0] / o1:.2f}, four / one {st['ort x4'][0] / o1:.2f}; "
              f"torch predict / ort one {one / o1:.2f}")
        print(f"  two networks: torch predict {st['predict x2'][0]:.0f} us, ort stacked {st['ort x2'][0]:.0f} us, "
              f"two ort calls ~{2 * o1:.0f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
