"""Real-time factor of the expert driving a layout's default route headless.

    python -m bench.benchmarks.expert_run [--layout paper] [--repeats 3]

Three variants side by side, interleaved per repeat (the machine is shared and noisy, so the
ratios between them are the figures to trust): no camera, the camera at its rate (20 Hz,
160x120) with the TinyRenderer backend, and with the homography backend. The ECU runs in
process (frames through the DBC, no bus); `bench.benchmarks.can_loop` measures the bus.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from bench.plant.camera import CameraConfig
from bench.drive.loop import drive
from bench.nodes.ecu_link import InProcessEcu
from can_dbc.codec import Codec
from bench.drive.expert import ExpertDriver
from bench.drive.plant_setup import bench_plant_config
from bench.plant.simulator import Plant
from selector.route_planner import RoutePlanner
from track_tiles.layout import load_layout, route_pose_world
from track_tiles.opendrive_export import write_opendrive
from track_tiles.spec import DEFAULT_SPEC
from track_tiles.surface import RoadSurface
from bench.arguments import OneLineErrorParser

VARIANTS = {
    "no camera": (bench_plant_config(), False),
    "camera tiny 160x120 @20 Hz": (bench_plant_config(camera=CameraConfig(backend="tiny")), True),
    "camera homography 160x120 @20 Hz": (bench_plant_config(camera=CameraConfig(backend="homography")), True),
}


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.expert_run", description=__doc__.split("\n\n")[0])
    ap.add_argument("--layout", default="paper", help="shipped layout or layout file (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=3, help="runs timed (default %(default)s)")
    args = ap.parse_args(argv)
    layout = load_layout(args.layout)
    spec = layout.routes["default"]
    off = DEFAULT_SPEC.lane_centre_offset
    surface = RoadSurface(layout)
    codec = Codec()
    with tempfile.TemporaryDirectory() as tmp:
        planner = RoutePlanner.from_file(write_opendrive(layout, Path(tmp) / "map.xodr"))
        route = planner.plan(route_pose_world(layout, spec.start, off), route_pose_world(layout, spec.goal, off)[:2])
        rtf: dict[str, list[float]] = {name: [] for name in VARIANTS}
        frames: dict[str, int] = {}
        sim_time = 0.0
        for _ in range(args.repeats):
            for name, (cfg, camera) in VARIANTS.items():
                count = [0]

                def sink(t, image, count=count):
                    count[0] += 1
                with Plant(layout, cfg) as plant:
                    t0 = time.perf_counter()
                    result = drive(plant, route, ExpertDriver(route), surface, Path(tmp) / "s.csv",
                                   InProcessEcu(codec), frame_sink=sink if camera else None)
                    wall = time.perf_counter() - t0
                sim_time = result.summary.duration
                rtf[name].append(sim_time / wall)
                frames[name] = count[0]
    base = statistics.median(rtf["no camera"])
    print(f"expert on {args.layout}'s default route ({route.length:.1f} m, {sim_time:.1f} s simulated), "
          f"median of {args.repeats}:")
    print(f"  {'variant':<34} {'real-time factor':>16} {'frames':>7} {'vs no camera':>13}")
    for name, values in rtf.items():
        m = statistics.median(values)
        print(f"  {name:<34} {m:>15.1f}x {frames[name]:>7} {m / base:>12.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
