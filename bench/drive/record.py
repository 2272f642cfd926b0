"""Record the behaviour datasets with the expert driver: `python -m bench record --out build/data`.

What is recorded (the paper's sections 3 and 4.2: recording on only inside the behaviour's
window, one dataset per behaviour), in one operating regime (`--regime`, a preset of
`bench/drive/regimes.yaml` or a regime file; default `robust`, whose numbers are the ones below;
meta.json records it as `regime`):

- Windows are those of `selector.behaviors.behavior_windows` with the expert's Turn Distance
  (0.6 m; it goes into meta.json, and the selector's Turn Distance must equal it): a turn or a
  crossing from the Turn Distance before the instruction until its end; Follow Lane between.
  A frame is kept only when the route position at which it was rendered lies in the episode's
  window.
- Labels are the expert's clean command for the exact state the frame was rendered at: steering
  is its pure pursuit on the route's lane centre (a corrective command when the car is off the
  line); the set-point target speed is its planned profile in turn and crossing windows (1.0 and
  1.5 m/s, rising towards cruise as the car leaves the window) and the cruise speed on Follow Lane
  (the Follow Lane network does not know that a turn is coming, as in the paper; the expert's own
  braking before the next window is not in its label). The regime's `speed_label` says what the
  speed label is: `setpoint` that target; `followable` (both presets) the target clipped to what
  the car can follow from its measured speed v within tau = `label_horizon_s`,
  clip(target, v - decel tau, v + accel tau) at the expert's planned braking and acceleration, and
  the expert's executed speed command in the window is that same value (so the label is what the
  expert did, a rate the ECU can follow, not a step it cannot).
- Robustness (Conditional Imitation Learning style), per behaviour as the regime's `entry` says:
  in a share of the episodes of a behaviour with `noise`, triangular perturbations are added to
  the executed steering (up to 0.25 rad) and speed (up to +-25 %) while the label stays the clean
  command; every episode starts from a pose off the lane centre (robust: +-5 cm, +-10 deg) at a
  speed spread over what the car meets there (robust: turns and crossings entered at 0.6-2.0 m/s,
  from Transition's 1.0 m/s to Follow Lane's 2.0 m/s of the basic strategy, so the turn networks
  learn to slow down a car that arrives too fast; Follow Lane from standstill to 2.2 m/s; paper:
  turns at 0.95-1.05 m/s and crossings at 1.45-1.55, aligned, no noise). Domain randomisation of
  the plant (`--randomise`) is optional.
- Episodes are short: the car is spawned on the route a little before the window (turns,
  crossings; holding its start speed until the window) or inside it (Follow Lane), driven
  through the plant (PyBullet, 100 Hz, the regime's grip), the ECU logic in process (the DBC's
  frames, no bus; the regime's limits) and the pilot at 50 Hz, and ended at the window's end,
  after a lane departure beyond
  `max_lateral_offset`, or at the time limit.

Sources: random layouts (`track_tiles.generator.random_layout`) with a random route each (the
most eventful of a few random start/goal pairs), and every `shipped_every`-th source a shipped
layout (loop, city, speedway, paper) with a random route. **Hold-out rule**: random-layout seeds
>= HOLDOUT_SEED_BASE (10000) are never recorded from; the closed-loop evaluation of the networks
on "a layout no training data came from" uses random layouts with seeds >= 10000.

Reproducible: every source and episode draws from numpy generators seeded by (master seed,
source index, window, repeat); sources run in parallel worker processes but are written in
source order, and which behaviours a source records is decided from the results of sources at
least LOOKAHEAD before it, so the output (down to the npz bytes) does not depend on the number
of workers or the machine's load.

Modules: `record_config.py` (the settings and the dataset's meta.json), `record_sources.py` (which
layout and route a source drives), `record_episodes.py` (planning and driving the episodes of a
source); this one runs the recording (worker processes, writing in source order) and the CLI.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from nets.dataset import BEHAVIOR_FOLDERS, DatasetWriter
from track_tiles.generator import HOLDOUT_SEED_BASE

from .record_config import (BEHAVIORS, CONTROL_HZ, LOOKAHEAD, MAX_SOURCES, PILOT_HZ, SHIPPED_SOURCES, NoiseConfig,
                            RecordConfig, dataset_meta)
from .record_episodes import (EpisodeSpec, SourceResult, SourceTask, expert_label, plan_episodes, plant_config,
                              pulse_value, record_source, run_episode)
from .record_sources import Source, build_source, load_source_layout, source_identity
from bench.arguments import OneLineErrorParser
from bench.output import OutputError, check_writable
from selector.config_checks import ConfigError, naming_flags

from .regime import load_regime

__all__ = ["BEHAVIORS", "CONTROL_HZ", "HOLDOUT_SEED_BASE", "LOOKAHEAD", "MAX_SOURCES", "PILOT_HZ", "SHIPPED_SOURCES",
           "EpisodeSpec", "NoiseConfig", "RecordConfig", "RecordSummary", "Source", "SourceResult", "SourceTask",
           "build_source", "dataset_meta", "expert_label", "load_source_layout", "main", "plan_episodes",
           "plant_config", "pulse_value", "record", "record_source", "run_episode", "source_identity"]


DATA_ROOT = "build/data"  # a recording's default --out is DATA_ROOT/<regime name>, as `make data` writes
RECORD_FLAGS = {"frames_per_behavior": "--frames-per-behavior", "behaviors": "--behaviors"}  # RecordConfig field: flag
MAX_WORKERS = 64  # a typo such as 100000 would otherwise fork that many processes


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the main process, which keeps what is finished and ends them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker(args: tuple[RecordConfig, SourceTask]) -> SourceResult:
    return record_source(*args)


# ------------------------------------------------------------------------------- the recording

@dataclass
class RecordSummary:
    out: Path
    frames: dict[str, int]
    episodes: dict[str, int]
    sources: int
    dropped: int  # episodes recorded beyond a behaviour's target (not written)
    skipped: int  # episodes without a frame
    wall: float
    interrupted: bool = False

    def format(self) -> str:
        total = sum(self.frames.values())
        lines = [f"{'behaviour':<16} {'frames':>7} {'episodes':>9} {'disk MB':>8}"]
        for b in self.frames:
            size = sum(f.stat().st_size for f in (self.out / b).glob("*")) / 1e6 if (self.out / b).exists() else 0
            lines.append(f"{b:<16} {self.frames[b]:>7} {self.episodes[b]:>9} {size:>8.1f}")
        lines.append(f"{total} frames from {self.sources} sources in {self.wall:.0f} s "
                     f"({total / max(self.wall, 1e-9):.0f} frames/s); {self.dropped} episodes beyond the targets "
                     f"not written, {self.skipped} without a frame; folder {self.out}"
                     + (" (INTERRUPTED: the finished episodes are kept)" if self.interrupted else ""))
        return "\n".join(lines)


_SHORT = {"follow_lane": "FL", "turn_left": "TL", "turn_right": "TR", "cross_crossing": "CC"}


class _Serial:
    """Pool stand-in for one process: tasks run when their result is asked for."""

    class _Lazy:
        def __init__(self, fn, args):
            self.fn, self.args = fn, args

        def get(self):
            return self.fn(self.args)

    def apply_async(self, fn, args):
        return self._Lazy(fn, args[0])

    def terminate(self):
        pass

    def close(self):
        pass

    def join(self):
        pass


def record(cfg: RecordConfig, out: str | Path, workers: int = 1, progress: bool = True,
           log=print) -> RecordSummary:
    """Record every behaviour of `cfg` into `out/<behavior>/` (existing folders are replaced)."""
    out = Path(out)
    meta = dataset_meta(cfg)
    writers = {b: DatasetWriter(out, b, meta) for b in cfg.behaviors}
    target = cfg.frames_per_behavior
    dropped = skipped = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=target * len(writers), unit="frame", desc="recording", dynamic_ncols=True,
                   file=sys.stderr)
    pool = mp.get_context("spawn").Pool(workers, initializer=_ignore_sigint) if workers > 1 else _Serial()
    pending: deque = deque()
    next_index = 0
    consumed = 0
    t0 = time.perf_counter()
    interrupted = False
    try:
        while True:
            # Schedule every source whose behaviours are decided: index <= consumed + lookahead.
            while next_index <= consumed + cfg.lookahead:
                needed = tuple(b for b in cfg.behaviors if writers[b].frames < target)
                if not needed:
                    break
                if next_index >= MAX_SOURCES:
                    raise RuntimeError(f"{MAX_SOURCES} sources did not give {target} frames for {', '.join(needed)}")
                pending.append(pool.apply_async(_worker, ((cfg, SourceTask(next_index, needed)),)))
                next_index += 1
            if not pending or all(w.frames >= target for w in writers.values()):
                break
            result: SourceResult = pending.popleft().get()
            consumed += 1
            skipped += result.skipped
            for behavior, arrays, ep_meta in result.episodes:
                w = writers[behavior]
                if w.frames >= target:
                    dropped += 1
                    continue
                before = sum(min(x.frames, target) for x in writers.values())
                w.append(arrays, ep_meta, flush=False)
                if bar is not None:
                    bar.update(sum(min(x.frames, target) for x in writers.values()) - before)
            for w in writers.values():
                w.flush()  # meta.json once per source: every episode of it is now part of the dataset
            if bar is not None:
                bar.set_postfix_str(" ".join(f"{_SHORT[b]} {min(w.frames, target) * 100 // target}%"
                                             for b, w in writers.items()), refresh=False)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for w in writers.values():
            w.flush()  # also after an interrupt: the episode files already written are kept
        pool.terminate()
        pool.join()
        if bar is not None:
            bar.close()
    return RecordSummary(out, {b: w.frames for b, w in writers.items()},
                         {b: len(w.episodes) for b, w in writers.items()}, consumed, dropped, skipped,
                         time.perf_counter() - t0, interrupted)


def main(argv: list[str] | None = None, prog: str = "python -m bench record") -> int:
    ap = OneLineErrorParser(
        prog=prog,
        description="Record the behaviour networks' datasets with the expert driver on the plant: one folder per "
                    "behaviour (follow_lane, turn_left, turn_right, cross_crossing) with meta.json and episode "
                    "files (format: nets/dataset.py, nets/README.md). Frames are kept only inside the "
                    "behaviour's window; labels are the expert's clean commands while the executed commands "
                    "carry noise; starts are spread in speed, lateral offset and heading.",
        epilog=f"Sources are random layouts (seeds < {HOLDOUT_SEED_BASE}; seeds >= {HOLDOUT_SEED_BASE} are "
               "held out for evaluation and never recorded) and the shipped layouts "
               f"{', '.join(SHIPPED_SOURCES)}. Same arguments, same bytes, whatever --workers. "
               "Existing behaviour folders in --out are replaced when their first new episode is written "
               "(a recording stopped before it leaves them as they were).")
    ap.add_argument("--regime", default="robust", metavar="NAME|FILE",
                    help="the operating regime: a preset of bench/drive/regimes.yaml (robust, paper) or a YAML file "
                         "with one regime (default: %(default)s)")
    ap.add_argument("--out", default=None,
                    help="output root (default: build/data/<regime>, the folder `make train REGIME=<regime>` reads)")
    ap.add_argument("--frames-per-behavior", type=int, default=RecordConfig.frames_per_behavior, metavar="N",
                    help="frames to record for each behaviour (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, metavar="S",
                    help="master seed, a non-negative integer (default: %(default)s)")
    ap.add_argument("--behaviors", default=",".join(BEHAVIOR_FOLDERS), metavar="B,B",
                    help="comma-separated behaviours to record (default: all four)")
    ap.add_argument("--workers", type=int, default=2, metavar="W",
                    help=f"worker processes, 1..{MAX_WORKERS} (default: %(default)s)")
    ap.add_argument("--randomise", action="store_true",
                    help="domain randomisation of the plant (light, camera height and pitch, ground tint)")
    ap.add_argument("--backend", default="homography", choices=("homography", "tiny"),
                    help="camera renderer (default: %(default)s; pixel-identical on the ground, 4.6x faster)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.seed < 0:  # numpy's seeding would only refuse it inside a worker, as a traceback
        print(f"error: --seed must be a non-negative integer, got {args.seed}", file=sys.stderr)
        return 2
    if not 1 <= args.workers <= MAX_WORKERS:
        print(f"error: --workers must be in 1..{MAX_WORKERS}, got {args.workers}", file=sys.stderr)
        return 2
    try:
        regime = load_regime(args.regime)
    except ConfigError as exc:  # a regime file's own errors name its file, line and key
        print(f"error: --regime: {exc}", file=sys.stderr)
        return 2
    if args.out is None:  # the regime's own folder: a paper recording never replaces robust's data
        args.out = f"{DATA_ROOT}/{regime.name}"
    try:
        behaviors = tuple(b.strip() for b in args.behaviors.split(",") if b.strip())
        cfg = RecordConfig(seed=args.seed, frames_per_behavior=args.frames_per_behavior, behaviors=behaviors,
                           backend=args.backend, randomise=args.randomise, regime=regime)
    except ValueError as exc:  # RecordConfig names its field: say the flag it came from
        print(f"error: {naming_flags(str(exc), RECORD_FLAGS)}", file=sys.stderr)
        return 2
    try:
        check_writable(args.out)  # before any worker starts: a file or read-only folder as --out
    except OutputError as exc:
        print(f"error: --out: {exc}", file=sys.stderr)
        return 2
    print(f"recording {', '.join(cfg.behaviors)} in regime {cfg.regime.name} ({cfg.regime.speed_label} speed labels): "
          f"{cfg.frames_per_behavior} frames each, seed {cfg.seed}, "
          f"{args.workers} worker(s), camera {cfg.backend}{', domain randomisation' if cfg.randomise else ''} "
          f"-> {args.out}")
    summary = record(cfg, args.out, workers=args.workers, progress=not args.no_progress)
    print(summary.format())
    return 130 if summary.interrupted else 0


if __name__ == "__main__":
    raise SystemExit(main())
