"""Closed-loop check of each network alone on its own manoeuvre, on layouts no training data came from.

    python -m bench closed-loop [--trials 20] [--weights nets/weights/robust] [--out build/closed_loop]

A trial: a seeded random route on a held-out random layout (generator seed >= 10000, see
bench/drive/record.py) that contains the behaviour's window (Follow Lane: a Follow Lane window of at
least `min_follow_lane` m; a turn or crossing: one with at least 0.5 m of Follow Lane before
it, at least 1 m into the route, so the expert hands over a settled car at the window's speed). The expert drives the route and arrives at the window's start at the
speed that window expects (its speed profile plans that); there it hands over to the network,
which drives alone - its own speed and steering, through the in-process ECU - to the window's
end (where the selector would hand over to the next behaviour; the network's training data ends
there too); then the expert takes the car again. Success: the car got `margin` past the window's
end with no lane departure and without leaving the road between the window's start and that
point (so a car the network leaves badly placed at the exit counts as a failure). The routes and their windows come from the same functions the selector uses
(`selector.behaviors.behavior_windows`), with the Turn Distance from the networks' manifest.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from selector.behaviors import Behavior, BehaviorWindow, behavior_windows
from selector.command import DriveCommand
from track_tiles.generator import HOLDOUT_SEED_BASE

from nets.dataset import to_net_input
from nets.inference import BehaviorNetworks
from nets.weights import WeightsError, read_manifest

from bench.arguments import OneLineErrorParser
from bench.drive.pilot import PilotBase
from bench.output import OutputError, check_writable

NETWORKS = (Behavior.FOLLOW_LANE, Behavior.TURN_LEFT, Behavior.TURN_RIGHT, Behavior.CROSS_CROSSING)
MIN_HANDOVER_S = 1.0  # m of route before a window: the expert reaches the window's speed by then
MIN_FOLLOW_LANE_BEFORE = 0.5  # m of Follow Lane right before a turn or crossing window
MAX_TRIALS = 10000  # per behaviour: a bound, so a typo cannot start a run of days


class HandoverPilot(PilotBase):
    """The expert outside [window start, window end), the network alone inside."""

    uses_camera = True

    def __init__(self, expert, networks: BehaviorNetworks, behavior: Behavior, window: BehaviorWindow):
        self.expert, self.networks, self.behavior = expert, networks, behavior
        self.start, self.end = window.s_start, window.s_end
        self._frame = None
        self.handed_over_speed: float | None = None

    def on_frame(self, t: float, image: np.ndarray) -> None:
        self._frame = to_net_input(image)

    def command(self, x, y, yaw, speed, progress) -> DriveCommand:
        if self.start <= progress.s < self.end and self._frame is not None:
            if self.handed_over_speed is None:
                self.handed_over_speed = speed
            v, steer = self.networks.predict(self._frame, speed, [self.behavior])[self.behavior]
            return DriveCommand(max(0.0, v), steer, self.behavior)
        return self.expert.command(x, y, yaw, speed, progress)


@dataclass
class Trial:
    behavior: str
    layout: str
    route: str
    window: tuple[float, float]
    success: bool
    reason: str
    handover_speed: float | None
    max_abs_offset_cm: float | None  # None: the car never got into the window


def _candidate_windows(route, behavior: Behavior, turn_distance: float, stop_distance: float,
                       min_follow_lane: float) -> list[BehaviorWindow]:
    windows = behavior_windows(route.instructions, route.length, turn_distance, stop_distance)
    # Handover "at the speed the window expects": not in the first metre of the route, where the
    # expert is still accelerating from standstill.
    # And only after a stretch of Follow Lane: a window that begins where another manoeuvre ends
    # (a turn right after a crossing) hands over a car still in the previous manoeuvre.
    settled = {id(b) for a, b in zip(windows, windows[1:])
               if a.behavior is Behavior.FOLLOW_LANE and a.s_end - a.s_start >= MIN_FOLLOW_LANE_BEFORE}
    out = [w for w in windows if w.behavior is behavior and w.s_start >= MIN_HANDOVER_S
           and (behavior is Behavior.FOLLOW_LANE or id(w) in settled)]
    if behavior is Behavior.FOLLOW_LANE:  # a real stretch of lane
        out = [w for w in out if w.s_end - w.s_start >= min_follow_lane]
    return out


def trained_regime(manifest: dict, weights: str | Path):
    """The regime the weights were trained in (their manifest's), else the robust preset."""
    from bench.drive.regime import Regime, load_regime

    recorded = manifest.get("regime")
    return Regime.from_dict(recorded, f"{weights}/manifest.json") if recorded else load_regime("robust")


def run_trials(weights: str | Path, trials: int, out: Path, seed: int = 0, margin: float = 0.3,
               min_follow_lane: float = 1.5, progress: bool = True,
               behaviors: tuple[Behavior, ...] = NETWORKS) -> list[Trial]:
    from .campaign import campaign_layout
    from bench.drive.config import RunConfig
    from bench.drive.loop import DriveConfig, drive
    from bench.nodes.ecu_link import InProcessEcu
    from bench.drive.expert import ExpertDriver, expert_config
    from bench.ecu.logic import EcuConfig
    from bench.drive.metrics import EventKind, read_time_series
    from bench.drive.plant_setup import bench_plant_config
    from bench.plant.simulator import Plant
    from bench.drive.run import prepare
    from bench.plant.camera import CameraConfig, camera_settings
    from can_dbc.codec import Codec
    from track_tiles.surface import RoadSurface


    if not 1 <= trials <= MAX_TRIALS:
        raise ValueError(f"trials must be an integer in [1, {MAX_TRIALS}], got {trials}")
    manifest = read_manifest(weights)
    camera = CameraConfig(backend=str(manifest.get("camera", {}).get("backend", "homography")))
    networks = BehaviorNetworks.load(weights, camera=camera_settings(camera))
    turn_distance = float(manifest["turn_distance"])
    # The networks are checked in the regime they were trained in (the manifest's; weights from before
    # regimes: the robust preset, the bench's data of then): its expert, grip and ECU limits.
    regime = trained_regime(manifest, weights)
    expert_cfg = expert_config(regime, turn_distance)
    codec = Codec()
    ecu_config = EcuConfig.from_dbc(codec, limits=regime.actuator_limits())
    rng = random.Random(seed)
    results: list[Trial] = []
    bar = tqdm(total=trials * len(behaviors), desc="closed loop", unit="trial", disable=not progress)
    layouts_dir = out / "layouts"
    layouts_dir.mkdir(parents=True, exist_ok=True)
    for behavior in behaviors:
        done = 0
        attempts = 0
        while done < trials:
            attempts += 1
            if attempts > 40 * trials:
                raise RuntimeError(f"could not find {trials} routes with a {behavior.name} window")
            layout_seed = HOLDOUT_SEED_BASE + rng.randrange(1, 200)
            path = layouts_dir / f"{behavior.name.lower()}-{done}.yaml"
            try:
                path.write_text(campaign_layout(f"random:{layout_seed}", 1, seed=rng.randrange(1 << 30)))
                config = RunConfig(layout=str(path), route="r0", out=str(out / "runs" / path.stem), ecu="inprocess")
                run = prepare(config)
            except (ValueError, RuntimeError):  # no long enough route on this layout, or unreachable: draw again
                continue
            windows = _candidate_windows(run.route, behavior, turn_distance, expert_cfg.stop_distance, min_follow_lane)
            if not windows:
                continue
            window = rng.choice(windows)
            pilot = HandoverPilot(ExpertDriver(run.route, expert_cfg), networks, behavior, window)
            plant_cfg = bench_plant_config(seed=done, camera=camera, grip=regime.grip)
            with Plant(run.layout, plant_cfg) as plant:
                result = drive(plant, run.route, pilot, RoadSurface(run.layout), Path(config.out) / "series.csv",
                               InProcessEcu(codec, ecu_config), DriveConfig(time_limit=60.0),
                               frame_sink=pilot.on_frame)
            end = window.s_end + margin
            bad = [e for e in result.events if window.s_start <= e.s <= end and e.kind in
                   (EventKind.LANE_DEPARTURE, EventKind.LEFT_ROAD, EventKind.COLLISION, EventKind.OFF_ROUTE)]
            series = read_time_series(result.series_path)
            inside = (series["s"] >= window.s_start) & (series["s"] <= end)
            reached = bool(series["s"].max() >= end)
            offset = float(np.abs(series["lateral_offset"][inside]).max() * 100) if inside.any() else None
            ok = reached and not bad
            reason = "ok" if ok else (f"{bad[0].kind.value} at s {bad[0].s:.2f} ({bad[0].s - window.s_start:.2f} m "
                                      f"into the window): {bad[0].detail}" if bad else "did not get through the window")
            results.append(Trial(behavior.name, run.layout.name, "r0", (window.s_start, window.s_end), ok, reason,
                                 pilot.handed_over_speed, offset))
            done += 1
            bar.update(1)
            bar.set_postfix({behavior.name: f"{sum(t.success for t in results if t.behavior == behavior.name)}/{done}"})
    bar.close()
    (out / "trials.json").write_text(json.dumps([asdict(t) for t in results], indent=1, allow_nan=False) + "\n")
    return results


def build_parser(prog: str = "python -m bench closed-loop") -> argparse.ArgumentParser:
    ap = OneLineErrorParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="nets/weights/robust",
                    help="folder of the networks' weights and manifest.json (default nets/weights/robust, shipped)")
    ap.add_argument("--trials", type=int, default=20, help=f"trials per behaviour, 1..{MAX_TRIALS} (default 20)")
    ap.add_argument("--seed", type=int, default=0,
                    help="seed of the trials' layouts, routes and windows: same seed, same trials (default 0)")
    ap.add_argument("--behaviors", default=",".join(b.name.lower() for b in NETWORKS),
                    help="comma-separated networks to check (default: all four)")
    ap.add_argument("--out", type=Path, default=None, help="folder for the trials' runs (default: a temporary one)")
    return ap


def main(argv: list[str] | None = None, prog: str = "python -m bench closed-loop") -> int:
    ap = build_parser(prog)
    args = ap.parse_args(argv)
    given = [n.strip() for n in args.behaviors.split(",") if n.strip()]
    names = [n.upper() for n in given]
    bad = [g for g, n in zip(given, names) if n not in {b.name for b in NETWORKS}]  # as typed
    problem = None
    if bad or not names:
        problem = (f"--behaviors: unknown {', '.join(bad) or '(empty)'} (known: "
                   f"{', '.join(b.name.lower() for b in NETWORKS)})")
    elif not 1 <= args.trials <= MAX_TRIALS:
        problem = f"--trials must be an integer in [1, {MAX_TRIALS}], got {args.trials}"
    if problem is None:
        try:
            read_manifest(args.weights)
        except WeightsError as exc:
            problem = str(exc)
    if problem is None and args.out is not None:
        try:
            check_writable(args.out)  # a file as --out was a NotADirectoryError after the first layout
        except OutputError as exc:
            problem = f"--out: {exc}"
    if problem:  # one line, as every bad input of the project
        print(f"{ap.prog}: error: {problem}", file=sys.stderr)
        return 2
    behaviors = tuple(b for b in NETWORKS if b.name in names)
    regime = trained_regime(read_manifest(args.weights), args.weights)
    print(f"regime   {regime.name} (the weights' own): Follow Lane {regime.cruise_speed:g} m/s, turns "
          f"{regime.turn_speed:g}, crossings {regime.cross_speed:g}; ECU {regime.ecu_max_accel:g} / "
          f"{regime.ecu_max_decel:g} m/s^2; grip {regime.grip:g}", flush=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        trials = run_trials(args.weights, args.trials, out, args.seed, behaviors=behaviors)
    wall = time.perf_counter() - t0
    from .tables import wilson

    print(f"{'network':<16} {'success':>9} {'rate':>6} {'95 % CI':>11}  {'handover m/s (mean)':>20}  "
          f"{'max |offset| cm (mean)':>22}")
    summary = {}
    for b in behaviors:
        ts = [t for t in trials if t.behavior == b.name]
        ok = sum(t.success for t in ts)
        lo, hi = wilson(ok, len(ts))
        hs = [t.handover_speed for t in ts if t.handover_speed is not None]
        offsets = [t.max_abs_offset_cm for t in ts if t.max_abs_offset_cm is not None]
        summary[b.name] = {"trials": len(ts), "success": ok, "rate": ok / len(ts), "wilson_95": [lo, hi],
                           "failures": [f"{t.layout}: {t.reason}" for t in ts if not t.success]}
        print(f"{b.name:<16} {ok:>4}/{len(ts):<4} {ok / len(ts) * 100:>5.0f}% {lo * 100:>4.0f}-{hi * 100:<3.0f}%  "
              f"{np.mean(hs) if hs else float('nan'):>20.2f}  {np.mean(offsets) if offsets else float('nan'):>22.1f}")
    print(f"{len(trials)} trials in {wall:.0f} s on held-out random layouts (seeds >= {HOLDOUT_SEED_BASE})")
    print(json.dumps(summary, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
