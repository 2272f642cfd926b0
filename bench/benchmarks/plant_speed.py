"""Plant speed: physics steps/s, control steps/s, camera frames/s per backend and resolution.

    python -m bench.benchmarks.plant_speed [--layout paper] [--seconds 10] [--frames 200]
                                           [--sections physics,camera,texture]

The machine is shared and noisy, so every comparison is measured side by side in one run
(backends interleaved frame by frame) and printed as a ratio as well as absolute figures; no
test asserts on time.

Sections:
- physics: driving the route's start lane with a slow slalom; the wall time of `Plant.step`
  (servo, differential, physics substeps, state measurement), and of bare `p.stepSimulation`.
- camera: frames/s of the `tiny` (TinyRenderer) and `homography` backends at 160x120 and
  320x240 along the same drive, and how far their images differ.
- texture: how far TinyRenderer's nearest-neighbour images are from an 8x8-supersampled
  reference (flat-ground renderer on a 800 px/m texture), per ground texture resolution, in
  three image bands (far: beyond 1.5 m, mid, near: closer than 0.4 m), with frame-to-frame flicker.
"""

from __future__ import annotations

import math
import statistics
import time

import cv2
import numpy as np
import pybullet as p

from bench.plant.camera import CameraConfig, HomographyCamera, Pinhole
from bench.plant.simulator import SURROUND_M, ActuatorInput, Plant, PlantConfig
from track_tiles.layout import load_layout, route_pose_world
from track_tiles.spec import DEFAULT_SPEC
from bench.arguments import OneLineErrorParser


def _start(layout):
    route = next(iter(layout.routes.values()))
    return route_pose_world(layout, route.start, DEFAULT_SPEC.lane_centre_offset)


def _slalom(k: int) -> ActuatorInput:
    return ActuatorInput(1.5, 0.08 * math.sin(k / 15.0))


def physics(layout, seconds: float) -> None:
    print(f"== physics ({layout.name}, {seconds:.0f} simulated s per rate)")
    start = _start(layout)
    rows = []
    for hz in (200, 400):
        with Plant(layout, PlantConfig(physics_hz=hz)) as plant:
            plant.reset(*start)
            n = int(seconds * plant.config.control_hz)
            t0 = time.perf_counter()
            for k in range(n):
                plant.step(_slalom(k))
            wall = time.perf_counter() - t0
            # bare physics: the same world, no actuator / measurement work in Python
            m = n * plant.substeps
            t1 = time.perf_counter()
            for _ in range(m):
                p.stepSimulation(physicsClientId=plant.client)
            bare = time.perf_counter() - t1
        rows.append((hz, plant.config.control_hz, n / wall, n * plant.substeps / wall, m / bare, seconds / wall))
    print(f"{'physics Hz':>10} {'control Hz':>10} {'control steps/s':>16} {'physics steps/s':>16} "
          f"{'bare steps/s':>13} {'real-time x':>12}")
    for hz, ctrl, cps, pps, bare, rtf in rows:
        print(f"{hz:>10} {ctrl:>10} {cps:>16.0f} {pps:>16.0f} {bare:>13.0f} {rtf:>12.1f}")
    print(f"ratio 400 Hz / 200 Hz control steps/s: {rows[1][2] / rows[0][2]:.2f}")


def camera(layout, frames: int) -> None:
    print(f"== camera ({layout.name}, {frames} frames per backend and resolution, interleaved)")
    start = _start(layout)
    print(f"{'resolution':>10} {'backend':>11} {'ms/frame':>9} {'frames/s':>9}   images")
    for w, h in ((160, 120), (320, 240)):
        plants = {b: Plant(layout, PlantConfig(camera=CameraConfig(width=w, height=h, backend=b)))
                  for b in ("tiny", "homography")}
        times = {b: [] for b in plants}
        differ, mae = [], []
        try:
            for pl in plants.values():
                pl.reset(*start)
            for k in range(frames):
                images = {}
                for b, pl in plants.items():
                    pl.step(_slalom(k))
                    t0 = time.perf_counter()
                    images[b] = pl.camera_image()
                    times[b].append(time.perf_counter() - t0)
                a, c = images["tiny"].astype(int), images["homography"].astype(int)
                differ.append(np.any(a != c, axis=2).mean())
                mae.append(np.abs(a - c).mean())
        finally:
            for pl in plants.values():
                pl.close()
        med = {b: statistics.median(v) for b, v in times.items()}
        for b in plants:
            note = (f"pixels differing {100 * max(differ):.3f} % (worst frame), mean abs diff {np.mean(mae):.4f}"
                    if b == "homography" else "")
            print(f"{w}x{h:<6} {b:>11} {med[b] * 1e3:>9.2f} {1 / med[b]:>9.0f}   {note}")
        print(f"{'':>10} ratio homography / tiny frames/s: {med['tiny'] / med['homography']:.2f}")


def texture(frames: int) -> None:
    layout = load_layout("loop")
    print(f"== texture (loop, {frames} frames 4 mm apart on the south straight, 160x120, tiny backend)")
    poses = [(1.0 + 0.004 * i, 0.4, 0.0) for i in range(frames)]
    with Plant(layout, PlantConfig(camera=CameraConfig(texture_px_per_m=800, backend="homography"))) as ref_plant:
        rgb = cv2.cvtColor(cv2.imread(str(ref_plant.texture_path)), cv2.COLOR_BGR2RGB)
        ref_cam = HomographyCamera(Pinhole(160, 120, ref_plant.car.camera_vfov), ref_plant.config.camera, rgb,
                                   ref_plant.size_m, ref_plant.track.grass_rgb, SURROUND_M, supersample=8)
        refs = []
        for pose in poses:
            ref_plant.reset(*pose)
            eye, rot = ref_plant.camera_pose()
            refs.append(ref_cam.render(eye, rot, ref_plant.config.camera.lighting).astype(np.float32))
    refs = np.array(refs)
    bands = {"far": (32, 45), "mid": (45, 70), "near": (70, 120)}
    print(f"{'px/m':>6}  mean abs error far / mid / near    flicker far / mid / near")
    for ppm in (64, 100, 128, 200, 256, 400):
        with Plant(layout, PlantConfig(camera=CameraConfig(texture_px_per_m=ppm))) as pl:
            imgs = []
            for pose in poses:
                pl.reset(*pose)
                imgs.append(pl.camera_image().astype(np.float32))
        imgs = np.array(imgs)
        err = np.abs(imgs - refs).mean(axis=3)
        flicker = np.abs(np.diff(imgs, axis=0) - np.diff(refs, axis=0)).mean(axis=3)
        e = " / ".join(f"{err[:, a:b].mean():5.2f}" for a, b in bands.values())
        f = " / ".join(f"{flicker[:, a:b].mean():4.2f}" for a, b in bands.values())
        print(f"{ppm:>6}  {e:>30}    {f:>22}")


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.plant_speed", description=__doc__.split("\n\n")[0])
    ap.add_argument("--layout", default="paper", help="shipped layout or layout file (default %(default)s)")
    ap.add_argument("--seconds", type=float, default=10.0,
                    help="simulated seconds per physics rate (default %(default)g)")
    ap.add_argument("--frames", type=int, default=200,
                    help="camera frames per backend and resolution (default %(default)s)")
    ap.add_argument("--sections", default="physics,camera,texture", help="comma-separated (default %(default)s)")
    args = ap.parse_args(argv)
    layout = load_layout(args.layout)
    sections = set(args.sections.split(","))
    if "physics" in sections:
        physics(layout, args.seconds)
    if "camera" in sections:
        camera(layout, args.frames)
    if "texture" in sections:
        texture(40)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
