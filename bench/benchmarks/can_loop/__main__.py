"""`python -m bench.benchmarks.can_loop`: every section, or those of --sections (the package's
docstring says what each measures)."""

from __future__ import annotations

from bench.arguments import OneLineErrorParser
import statistics

from can_dbc.codec import Codec

from . import __doc__ as PACKAGE_DOC
from .common import FULL_BUS_FPS, HOP_TARGET_US, JITTER_TARGET_MS, fresh_bus, stats
from .flood import flood, flood_frames, max_rate, print_flood
from .hop import lockstep_hop, print_hop
from .realtime import print_realtime, realtime_session
from .rtf import expert_rtf, print_rtf


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.can_loop", description=PACKAGE_DOC.split("\n")[0])
    ap.add_argument("--seconds-jitter", type=float, default=60.0, help="real-time run length (default 60 s)")
    ap.add_argument("--quick", action="store_true", help="5 s real-time run, fewer and shorter flood rates, 1 repeat")
    ap.add_argument("--cycles", type=int, default=2000, help="lockstep cycles per path (default 2000)")
    ap.add_argument("--spin-us", type=float, default=500.0, help="spin before each real-time deadline (default 500)")
    ap.add_argument("--flood-seconds", type=float, default=None, help="seconds per flood rate (default 3, quick 1)")
    ap.add_argument("--repeats", type=int, default=None, help="expert runs per ECU variant (default 3, quick 1)")
    ap.add_argument("--sections", default="hop,realtime,flood,rtf", help="comma-separated (default %(default)s)")
    args = ap.parse_args(argv)
    sections = set(args.sections.split(","))
    jitter_s = 5.0 if args.quick and args.seconds_jitter == 60.0 else args.seconds_jitter
    flood_s = args.flood_seconds or (1.0 if args.quick else 3.0)
    repeats = args.repeats or (1 if args.quick else 3)
    rates = (1000, FULL_BUS_FPS, 7500, 15000) if args.quick else (1000, 2000, FULL_BUS_FPS, 5000, 7500, 10000, 15000)

    codec = Codec()
    config = fresh_bus()
    print(f"bus: {config.describe().split(';')[0]}) - a fresh run id per section")
    summary = []
    if "hop" in sections:
        hop = lockstep_hop(codec, args.cycles)
        print_hop(hop, args.cycles)
        p99 = stats(hop.rows["bare: send -> echo decoded"])[1]
        summary.append(f"lockstep hop p99 {p99 * 1e6:.0f} us (target <= {HOP_TARGET_US:.0f})")
    if "realtime" in sections:
        rt = realtime_session(codec, jitter_s, args.spin_us * 1e-6)
        print_realtime(rt)
        p99 = stats(rt.period_dev["DriveCommand"])[1]
        summary.append(f"50 Hz jitter p99 {p99 * 1e3:.3f} ms over {jitter_s:.0f} s (target <= {JITTER_TARGET_MS:.0f}), "
                       f"{rt.late['DriveCommand']} late / {rt.missed['DriveCommand']} missed; "
                       f"real-time hop p50 {stats(rt.hop)[0] * 1e3:.1f} ms (tick -> rx p99 "
                       f"{stats(rt.tick_to_rx)[1] * 1e6:.0f} us)")
    if "flood" in sections:
        frames = flood_frames(codec)
        rows = []
        for rate in rates:
            for clock in ("lockstep", "realtime"):
                rows.append(flood(codec, frames, clock, rate, flood_s))
        print_flood(rows, flood_s)
        summary.append(f"emulator kept up with 0 loss to {max_rate(rows, 'lockstep', 'kept_up'):.0f} (lockstep) / "
                       f"{max_rate(rows, 'realtime', 'kept_up'):.0f} (realtime) frames/s of those tested "
                       f"(target >= {FULL_BUS_FPS})")
    if "rtf" in sections:
        r = expert_rtf(repeats)
        print_rtf(r, repeats)
        e, i = statistics.median(r.drive["emulator"]), statistics.median(r.drive["inprocess"])
        summary.append(f"expert RTF {e:.1f}x over the bus vs {i:.1f}x in process ({e / i:.2f})")
    print("summary: " + " | ".join(summary))
    return 0



if __name__ == "__main__":
    raise SystemExit(main())
