"""The network pilot's lockstep loop, the path before issue 14's part 4 against today's, side by side.

    python -m bench.benchmarks.lockstep [--repeats 3] [--campaign-runs 4] [--strategy basic]

1. The pieces: a 160x120 homography frame, the E2E CRC, `Codec.encode` of a VehicleState, the
   event detector's cycle, each before (`todays_path`, the functions as they were) and now,
   interleaved.
2. The network pilot (`--strategy`) on the paper route in lockstep, over the host-local bus and
   in process: the drive loop's real-time factor before and now, interleaved per repeat, and
   whether the two paths' series.csv are the same (they must be: the same images, the same
   frames). "Before" is the bench at `trees.BEFORE_REV`, from git, with today's weights
   (`trees.before_tree`): its own plant, codec, emulator and capture processes.
3. The campaign's runs per minute: `--campaign-runs` runs of the evaluation campaign
   (`run_task`, seeded routes on the paper layout, over the bus, one after the other) before
   (every run drew its figures), now with every run's figures, and now as a campaign runs by
   default (figures only for the runs that were not clean).
The machine is shared: the ratios measured side by side are the figures; the load is printed.
Sections 2 and 3 need the repository's git history (a shallow clone skips them, saying so).
"""

from __future__ import annotations

import contextlib
import csv
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

from bench.arguments import OneLineErrorParser

from .todays_path import todays_path
from .trees import REPO, TreeError, TreeWorker, before_tree

PATHS = ("before", "now")


def _per_call(fn: Callable[[], object], n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def pieces(repeats: int) -> None:
    import numpy as np

    from bench.drive.metrics import EventDetector
    from bench.drive.plant_setup import bench_plant_config
    from bench.plant.camera import CameraConfig
    from bench.plant.simulator import Plant
    import can_dbc.e2e as e2e
    from can_dbc.codec import Codec
    from track_tiles.layout import load_layout, route_pose_world
    from track_tiles.spec import DEFAULT_SPEC

    layout = load_layout("paper")
    codec = Codec()
    signals = {"VehicleState_Cycle": 17, "Speed": 1.234, "YawRate": 0.5, "MeasuredSteeringAngle": -0.1}
    signals = {s: signals.get(s, codec.limits(s)[0]) for s in codec.signal_names("VehicleState")}
    payload = codec.encode("VehicleState", signals, 3).data
    data_id = codec.data_id("VehicleState")
    offsets, on = np.array([0.01, 0.02, -0.01, 0.0]), np.ones(4, bool)
    with Plant(layout, bench_plant_config(camera=CameraConfig(backend="homography"))) as plant:
        x, y, yaw = route_pose_world(layout, layout.routes["default"].start, DEFAULT_SPEC.lane_centre_offset)
        plant.reset(x, y, yaw)
        eye, rot = plant.camera_pose()
        light, tint = plant.episode_randomisation.lighting, plant.episode_randomisation.tint
        cam = plant._camera
        figures: dict[str, dict[str, list[float]]] = {}
        cases = {
            "camera frame 160x120 (homography)": (lambda: cam.render(eye, rot, light, tint), 100, 1e3, "ms"),
            "E2E CRC (Profile 11)": (lambda: e2e.e2e_crc(data_id, payload), 5000, 1e6, "us"),
            "Codec.encode VehicleState": (lambda: codec.encode("VehicleState", signals, 3), 2000, 1e6, "us"),
            "event detector, one cycle": (lambda: EventDetector().update(0.0, 0.0, offsets, on, 0), 2000, 1e6, "us"),
        }
        for r in range(repeats):
            for name in (PATHS if r % 2 == 0 else PATHS[::-1]):
                with (todays_path() if name == "before" else contextlib.nullcontext()):
                    for label, (fn, n, scale, _) in cases.items():
                        fn()
                        figures.setdefault(label, {p: [] for p in PATHS})[name].append(_per_call(fn, n) * scale)
    print(f"== 1. the pieces, median of {repeats}, interleaved")
    print(f"  {'piece':<36} {'before':>10} {'now':>10} {'speed-up':>9}")
    for label, (_, _, _, unit) in cases.items():
        b, n = (statistics.median(figures[label][p]) for p in PATHS)
        print(f"  {label:<36} {b:>7.2f} {unit} {n:>7.2f} {unit} {b / n:>8.2f}x")


def _series(path_: Path) -> list[dict]:
    with path_.open() as f:
        return [{k: v for k, v in row.items() if k != "compute_ms"} for row in csv.DictReader(f)]


def network_rtf(workers: dict[str, TreeWorker], tmp: Path, repeats: int, strategy: str) -> None:
    ecus = ("emulator", "inprocess")
    rtf: dict[tuple[str, str], list[float]] = {(p, e): [] for p in PATHS for e in ecus}
    fixed: dict[tuple[str, str], list[float]] = {(p, e): [] for p in PATHS for e in ecus}
    series: dict[tuple[str, str], list[dict]] = {}
    sim_s = 0.0
    for r in range(repeats):
        for name in (PATHS if r % 2 == 0 else PATHS[::-1]):
            for ecu in (ecus if r % 2 == 0 else ecus[::-1]):
                out = tmp / f"{name}-{ecu}-{r}"
                out.mkdir()
                done = workers[name].drive(ecu, strategy, out)
                sim_s = done["sim_s"]
                rtf[name, ecu].append(sim_s / done["wall_s"])
                fixed[name, ecu].append(done["run_wall_s"] - done["wall_s"])
                series[name, ecu] = _series(Path(done["series"]))
    print(f"== 2. network pilot ({strategy}) on the paper route, lockstep, {sim_s:.2f} s simulated: drive loop "
          f"real-time factor, median of {repeats}, interleaved")
    print(f"  {'ECU':<36} {'before':>8} {'now':>8} {'speed-up':>9}  series.csv before = now")
    for ecu, label in (("emulator", "emulator process over the bus"), ("inprocess", "in process (no bus)")):
        b, n = statistics.median(rtf["before", ecu]), statistics.median(rtf["now", ecu])
        same = "identical" if series["before", ecu] == series["now", ecu] else "DIFFER"
        print(f"  {label:<36} {b:>7.1f}x {n:>7.1f}x {n / b:>8.2f}x  {same} ({len(series['now', ecu])} rows)")
    print("  a run's fixed costs (the whole run but its drive: plant, child processes, results and figures):")
    for ecu, label in (("emulator", "over the bus"), ("inprocess", "in process")):
        b, n = statistics.median(fixed["before", ecu]), statistics.median(fixed["now", ecu])
        print(f"  {label:<36} {b:>6.2f} s {n:>6.2f} s {b / n:>8.2f}x")


def campaign(workers: dict[str, TreeWorker], tmp: Path, runs: int, strategy: str) -> None:
    # before: every run drew its figures; now: the campaign's default draws them only for runs not clean
    variants = (("before", None), ("now", "all"), ("now", "not-clean"))
    walls = {v: 0.0 for v in variants}
    done = {v: 0 for v in variants}
    ok = {v: 0 for v in variants}
    for i, (name, figures) in enumerate(variants + variants[::-1]):
        answer = workers[name].campaign(max(1, runs // 2), strategy, tmp / f"campaign-{name}-{figures}-{i}", figures)
        walls[name, figures] += answer["wall_s"]
        done[name, figures] += answer["runs"]
        ok[name, figures] += answer["ok"]
    print(f"== 3. the campaign's runs per minute (run_task, seeded routes on paper, {strategy}, over the bus, one "
          f"after the other; {done['now', 'all']} runs per variant, interleaved)")
    per_min = {v: done[v] / walls[v] * 60 for v in variants}
    before = per_min["before", None]
    for v in variants:
        figures = v[1] or "all"
        print(f"  {v[0]:<6} figures {figures:<9} {per_min[v]:5.1f} runs/min: {per_min[v] / before:.2f}x of before "
              f"({ok[v]}/{done[v]} without error)")


def runs_side_by_side(repeats: int, campaign_runs: int, strategy: str) -> None:
    """Sections 2 and 3, each path in a worker process of its own tree."""
    try:
        with before_tree() as tree, tempfile.TemporaryDirectory(prefix="lockstep_") as tmp_name:
            tmp = Path(tmp_name)
            workers = {"before": TreeWorker(tree, tmp), "now": TreeWorker(REPO, tmp)}
            try:
                network_rtf(workers, tmp, repeats, strategy)
                if campaign_runs:
                    campaign(workers, tmp, campaign_runs, strategy)
            finally:
                for worker in workers.values():
                    worker.close()
    except TreeError as exc:
        print(f"== 2. and 3. skipped: {exc}")


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.lockstep", description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="repeats of sections 1 and 2 (default 3)")
    ap.add_argument("--campaign-runs", type=int, default=4, help="campaign runs per path (default 4; 0: skip)")
    ap.add_argument("--strategy", default="basic", help="the selector strategy of section 2 (default basic)")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.campaign_runs < 0:
        ap.error("--repeats must be >= 1 and --campaign-runs >= 0")
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores")
    pieces(args.repeats)
    runs_side_by_side(args.repeats, args.campaign_runs, args.strategy)
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
