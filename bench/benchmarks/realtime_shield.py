"""The bench's 100 Hz real-time loop (plant + bus) idle and beside a busy core, with and without
the shield: period jitter, lateness, late and missed cycles, ECU gaps, false `ecu_lost`.

    python -m bench.benchmarks.realtime_shield [--seconds 15] [--priority 20]
    python -m bench.benchmarks.realtime_shield --seconds 600 --configs idle-shielded,busy-shielded   # 10 minutes

Each of four configurations runs `--seconds` of the loop a real-time drive runs: every 10 ms
`RealTimeCanEcu.actuate` (paced to absolute deadlines, VehicleState every cycle, DriveCommand every
second, the latest ActuatorCommand taken) against a fresh actuator-emulator process ticking on its
own clock, then one step of the PyBullet plant with the answer; no camera, no networks (the heavy
work the shield is about is the machine's other load here):
- idle / busy: busy starts one child process that burns a CPU (`while True: pass`) for the
  configuration's length: one of this machine's cores kept busy, as by a campaign beside the run;
- unshielded / shielded: `RealTimeShield(0)` or `RealTimeShield(priority, pids=[emulator])`
  (SCHED_FIFO for the loop and the emulator, memory locked, the collector held), as a run does.
The bench's own timing comes from the loop's `CycleTiming` (the run's summary block); an EcuLost
with no fault injected is a false `ecu_lost`, counted, and the loop goes on with a new link. The
table's ratios are of configurations measured in the same run (the machine is shared).
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

from bench.arguments import OneLineErrorParser
from bench.drive.plant_setup import bench_plant_config
from bench.nodes.ecu_link import EcuLost, RealTimeCanEcu
from bench.nodes.rt_shield import DEFAULT_PRIORITY, RealTimeShield
from bench.plant.simulator import Plant
from can_dbc import messages as dbc
from can_dbc.codec import Codec
from selector.behaviors import Behavior
from selector.command import DriveCommand
from track_tiles.layout import load_layout, route_pose_world
from track_tiles.spec import DEFAULT_SPEC

from .can_loop.common import bench_bus, emulator, fresh_bus, stop_with_totals

HOLD = DriveCommand(0.0, 0.0, Behavior.FOLLOW_LANE)  # the car held still: the plant steps all the same
CONFIGS = (("idle", False), ("idle", True), ("busy", False), ("busy", True))


def config_name(load: str, shielded: bool) -> str:
    return f"{load}-{'shielded' if shielded else 'unshielded'}"


def parse_configs(text: str) -> list[tuple[str, bool]]:
    """`idle-shielded,busy-shielded` -> the configurations to run, in CONFIGS' order; ValueError naming a bad one."""
    names = {config_name(*c): c for c in CONFIGS}
    asked = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in asked if t not in names]
    if bad or not asked:
        raise ValueError(f"unknown configuration {', '.join(bad) or '(none)'}; choose from {', '.join(names)}")
    return [c for c in CONFIGS if config_name(*c) in asked]


@dataclasses.dataclass
class LoopResult:
    load: str
    shielded: bool
    seconds: float
    timing: dict
    shield: str
    false_ecu_lost: int
    emulator: dict


def _burner() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def run_loop(codec: Codec, plant: Plant, seconds: float, busy: bool, priority: int) -> dict:
    """`seconds` of the real-time loop against a fresh emulator; its timing summary and counts."""
    cycle_s = codec.cycle_time_s(dbc.VehicleState.NAME)
    config = fresh_bus()
    burner = _burner() if busy else None
    false_lost = 0
    try:
        with emulator(config, "realtime") as emu, bench_bus(config) as bus:
            link = RealTimeCanEcu(bus, codec, cycle_s)
            timing = link.timing
            layout = plant.layout
            start = route_pose_world(layout, layout.routes["default"].start, DEFAULT_SPEC.lane_centre_offset)
            state = plant.reset(*start)
            with RealTimeShield(priority, pids=[emu.pid]) as shield:
                for k in range(int(round(seconds / cycle_s))):
                    try:
                        reply = link.actuate(k, state, HOLD if k % 2 == 0 else None)
                    except EcuLost:
                        false_lost += 1  # no fault injected: the loop goes on with a fresh link
                        link = RealTimeCanEcu(bus, codec, cycle_s, timing=timing)  # its grid starts now
                        continue
                    state = plant.step(reply.actuator)
                report = shield.report.line()
            totals = stop_with_totals(emu)
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
    return {"timing": timing.summary(), "shield": report, "false_ecu_lost": false_lost, "emulator": totals}


def _ms(x) -> str:
    return f"{x:8.3f}" if isinstance(x, (int, float)) and math.isfinite(x) else f"{'-':>8}"


def _ratio(a, b) -> str:
    if not all(isinstance(v, (int, float)) for v in (a, b)) or b <= 0:
        return f"{'-':>7}"
    return f"{a / b:7.3g}"


def print_results(results: list[LoopResult]) -> None:
    print(f"== real-time loop, 100 Hz (RealTimeCanEcu + plant step, emulator on its own clock), "
          f"{results[0].seconds:.0f} s per configuration")
    head = (f"  {'configuration':<20} {'jitter p50':>10} {'p99':>8} {'max':>8} {'late p99':>9} {'cycles':>7} "
            f"{'late':>5} {'missed':>6} {'stall max':>9} {'overruns':>8} {'bench gaps':>10} {'ecu_lost':>8} "
            f"{'unsched.':>8}")
    print(head + "\n  " + " " * 20 + " (ms: |period - 10 ms|, lateness vs deadline, stall; unscheduled: run_delay total)")
    for r in results:
        t = r.timing
        j, lat = t["period_jitter_ms"], t["lateness_ms"]
        delay = (t["run_delay_ms"] or {}).get("total")
        print(f"  {r.load + (' shielded' if r.shielded else ' unshielded'):<20} {_ms(j['p50']):>10} {_ms(j['p99'])} "
              f"{_ms(j['max'])} {_ms(lat['p99']):>9} {t['cycles']:>7} {t['late_cycles']:>5} {t['missed_cycles']:>6} "
              f"{_ms(t['longest_stall_ms']):>9} {t['overruns']:>8} {t['ecu_gaps_from_bench']:>10} "
              f"{r.false_ecu_lost:>8} {_ms(delay)}")
    for r in results:
        print(f"  {r.load + (' shielded' if r.shielded else ' unshielded'):<20} {r.shield}")
    by = {(r.load, r.shielded): r.timing for r in results}
    print("  ratios (same run)            jitter p99   late   missed  longest stall")

    def row(label, a, b):
        if a is None or b is None:
            return  # a configuration not run
        print(f"  {label:<28} {_ratio(a['period_jitter_ms']['p99'], b['period_jitter_ms']['p99']):>10} "
              f"{_ratio(a['late_cycles'], b['late_cycles']):>6} {_ratio(a['missed_cycles'], b['missed_cycles']):>8} "
              f"{_ratio(a['longest_stall_ms'], b['longest_stall_ms']):>14}")
    row("busy / idle, unshielded", by.get(("busy", False)), by.get(("idle", False)))
    row("busy / idle, shielded", by.get(("busy", True)), by.get(("idle", True)))
    row("shielded / unshielded, busy", by.get(("busy", True)), by.get(("busy", False)))
    row("shielded / unshielded, idle", by.get(("idle", True)), by.get(("idle", False)))
    busy = by.get(("busy", True))
    if busy is None:
        return
    print(f"  target (issue 14): busy, shielded, 100 Hz jitter p99 <= 1 ms: {_ms(busy['period_jitter_ms']['p99'])} ms, "
          f"false ecu_lost {next(r.false_ecu_lost for r in results if r.load == 'busy' and r.shielded)}")


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.realtime_shield", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="per configuration (default 15; 600 for 10 minutes)")
    ap.add_argument("--priority", type=int, default=DEFAULT_PRIORITY,
                    help="SCHED_FIFO priority when shielded (default %(default)s)")
    ap.add_argument("--configs", default=",".join(config_name(*c) for c in CONFIGS),
                    help="comma-separated configurations to run (default all four: "
                         f"{', '.join(config_name(*c) for c in CONFIGS)})")
    args = ap.parse_args(argv)
    try:
        configs = parse_configs(args.configs)
    except ValueError as exc:
        ap.error(f"argument --configs: {exc}")
    if not (0 < args.seconds <= 3600):
        ap.error(f"argument --seconds: must be in (0, 3600], got {args.seconds:g}")
    if not (1 <= args.priority <= 98):
        ap.error(f"argument --priority: must be in [1, 98], got {args.priority}")
    codec = Codec()
    results = []
    with Plant(load_layout("paper"), bench_plant_config()) as plant:
        for load, shielded in configs:
            r = run_loop(codec, plant, args.seconds, load == "busy", args.priority if shielded else 0)
            results.append(LoopResult(load, shielded, args.seconds, r["timing"], r["shield"], r["false_ecu_lost"],
                                      r["emulator"]))
    print_results(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
