"""Compute per control cycle of each selector strategy: networks + selector, side by side.

    python -m bench.benchmarks.selector_cycle [--weights nets/weights/robust] [--repeats 3]

Inputs are recorded once: the expert drives the paper layout's default route in process, and
every pilot cycle (50 Hz) keeps the camera frame, the measured speed and the route tracker's
progress. Then every strategy's `SelectorPilot` is fed the same inputs, interleaved cycle by
cycle (so machine noise hits all strategies alike), with a new camera frame every cycle so the
networks run every cycle (the bench's pilot runs them per camera frame, 20 Hz; this is the worst
case). Printed: mean, p50, p99 per cycle and the ratio to basic; the issue's target is
interpolation <= 1.3x basic. Nothing asserts on time.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench.drive.config import RunConfig
from bench.drive.loop import PILOT_HZ
from bench.nodes.ecu_link import InProcessEcu
from bench.drive.expert import ExpertDriver
from bench.plant.simulator import Plant
from bench.drive.run import prepare
from bench.drive.selector_pilot import build_selector_pilot
from can_dbc.codec import Codec
from selector.route_tracker import RouteTracker
from selector.selector_config import Strategy
from bench.arguments import OneLineErrorParser


def record_inputs(config: RunConfig, run, plant_cfg, max_cycles: int = 5000):
    """(frame, speed, progress) per pilot cycle of an expert drive of the route."""
    inputs = []
    expert = ExpertDriver(run.route)
    ecu = InProcessEcu(Codec())
    with Plant(run.layout, plant_cfg) as plant:
        x0, y0, yaw0 = run.route.start_pose
        state = plant.reset(x0, y0, yaw0)
        tracker = RouteTracker(run.route)
        every = plant_cfg.control_hz // PILOT_HZ
        for cycle in range(max_cycles):
            cmd = None
            if cycle % every == 0:
                progress = tracker.update(state.x, state.y, state.yaw)
                inputs.append((plant.camera_image(), state.speed, progress))
                cmd = expert.command(state.x, state.y, state.yaw, state.speed, progress)
                if run.route.length - progress.s <= 0.15 and abs(state.speed) < 0.05:
                    break
            state = plant.step(ecu.actuate(cycle, state, cmd).actuator)
    return inputs


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.selector_cycle", description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default="nets/weights/robust", help="networks' weights folder (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=3, help="passes over the recorded cycles (default 3)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = RunConfig(out=str(Path(tmp) / "prep"), weights=args.weights)
        run = prepare(base)
        pilots = {}
        plant_cfg = None
        for s in Strategy:
            cfg = RunConfig(out=str(Path(tmp) / s), weights=args.weights, strategy=s)
            pilots[s], plant_cfg, _ = build_selector_pilot(cfg, run, log=lambda *a: None)
        inputs = record_inputs(base, run, plant_cfg)
    times = {s: [] for s in Strategy}
    nets_per_cycle = {s: [] for s in Strategy}
    for rep in range(args.repeats):
        for s in Strategy:
            pilots[s].selector.reset()
        for k, (frame, speed, progress) in enumerate(inputs):
            for s in Strategy:
                p = pilots[s]
                p.on_frame(k * 0.02, frame)  # a new frame every cycle: the networks run every cycle
                calls = p.network_calls
                t0 = time.perf_counter()
                p.command(0.0, 0.0, 0.0, speed, progress)
                dt = time.perf_counter() - t0
                if rep > 0 or k >= 50:  # warm-up
                    times[s].append(dt)
                    nets_per_cycle[s].append(len(p._last[1].networks) if p.network_calls > calls else 0)
    basic = float(np.mean(times["basic"]))
    print(f"== compute per 20 ms pilot cycle (networks + selector), {len(inputs)} cycles of the paper route "
          f"x {args.repeats}, strategies interleaved per cycle, networks every cycle (worst case)")
    print(f"  {'strategy':<14} {'mean us':>8} {'p50 us':>8} {'p99 us':>8} {'x basic':>8} {'networks/cycle':>15}")
    for s in Strategy:
        t = np.asarray(times[s]) * 1e6
        print(f"  {s:<14} {t.mean():>8.0f} {np.percentile(t, 50):>8.0f} {np.percentile(t, 99):>8.0f} "
              f"{t.mean() / (basic * 1e6):>8.2f} {np.mean(nets_per_cycle[s]):>15.2f}")
    ratio = float(np.mean(times["interpolation"])) / basic
    print(f"  interpolation / basic {ratio:.2f} (target <= 1.3); hybrid / basic "
          f"{float(np.mean(times['hybrid'])) / basic:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
