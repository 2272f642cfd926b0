"""Route planner figures: map load, route query and route tracking on the shipped layouts.

    python -m bench.benchmarks.route_query [--repeats N]

Prints absolute times and ratios measured side by side in this run (the machines are shared and
noisy, so ratios travel better than milliseconds). Target from the issue: a route query on the
paper layout well under 10 ms.
"""

from __future__ import annotations

import random
import statistics
import tempfile
import time
from pathlib import Path

from selector.route import RoutingError
from selector.route_planner import RoutePlanner
from selector.route_tracker import RouteTracker
from track_tiles.layout import load_layout, route_pose_world
from track_tiles.network import build_network
from track_tiles.opendrive_export import write_opendrive
from track_tiles.spec import DEFAULT_SPEC
from bench.arguments import OneLineErrorParser

TARGET_MS = 10.0


def _median_ms(fn, repeats: int) -> tuple[float, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return statistics.median(times), times[min(len(times) - 1, int(0.95 * len(times)))]


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.route_query", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=200, help="timed repetitions per figure (default 200)")
    args = ap.parse_args(argv)
    rng = random.Random(0)
    print(f"{'layout':<10} {'roads':>5} {'load ms':>8} {'query ms':>9} {'p95 ms':>7} {'random ms':>9} "
          f"{'track us':>8} {'query/target':>12} {'query/track':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("paper", "city", "speedway", "loop"):
            layout = load_layout(name)
            path = write_opendrive(layout, Path(tmp) / f"{name}.xodr")
            t0 = time.perf_counter()
            planner = RoutePlanner.from_file(path)
            load_ms = (time.perf_counter() - t0) * 1e3
            spec = layout.routes["default"]
            start = route_pose_world(layout, spec.start, DEFAULT_SPEC.lane_centre_offset)
            goal = route_pose_world(layout, spec.goal, DEFAULT_SPEC.lane_centre_offset)[:2]
            query_ms, p95_ms = _median_ms(lambda: planner.plan(start, goal), args.repeats)

            # Random pairs of lane midpoints (unreachable pairs are timed too: they search the graph).
            lanes = [lane for lane in build_network(layout).directed_lanes() if lane.junction_id is None]
            pairs = []
            for _ in range(args.repeats):
                a, b = rng.sample(lanes, 2)
                ax, ay, ah = (float(v[0]) for v in a.path.pose_at(a.path.length / 2))
                bx, by, _ = (float(v[0]) for v in b.path.pose_at(b.path.length / 2))
                pairs.append(((ax, ay, ah), (bx, by)))
            it = iter(pairs)

            def random_query():
                s, g = next(it)
                try:
                    planner.plan(s, g)
                except RoutingError:
                    pass
            random_ms, _ = _median_ms(random_query, args.repeats)

            route = planner.plan(start, goal)
            tracker = RouteTracker(route)
            poses = [(float(route.x[i]), float(route.y[i]) + 0.03, float(route.heading[i]))
                     for i in range(0, len(route.x), max(1, len(route.x) // args.repeats))]
            t0 = time.perf_counter()
            for pose in poses:
                tracker.update(*pose)
            track_us = (time.perf_counter() - t0) / len(poses) * 1e6
            print(f"{name:<10} {len(planner.map.roads):>5} {load_ms:>8.1f} {query_ms:>9.3f} {p95_ms:>7.3f} "
                  f"{random_ms:>9.3f} {track_us:>8.1f} {query_ms / TARGET_MS:>12.3f} {query_ms * 1e3 / track_us:>11.1f}")
    print("\nquery: the layout's default route; random: random lane-midpoint pairs; track: one RouteTracker.update;")
    print(f"query/target: median query over the {TARGET_MS:g} ms target; query/track: one query costs that many updates.")
    _route_requests(args.repeats)
    return 0


def _route_requests(repeats: int) -> None:
    """A command centre's request answered by the pilot's RouteService (decode, E2E, replan from
    the car's pose or its manoeuvre's start, RouteStatus), against a cycle without one."""
    from can_dbc.codec import Codec
    from bench.nodes.route_link import CommandCentreNode, RouteService
    from selector.route_requests import RouteRequest

    codec = Codec()
    layout = load_layout("paper")
    with tempfile.TemporaryDirectory() as tmp:
        planner = RoutePlanner.from_file(write_opendrive(layout, Path(tmp) / "paper.xodr"))
    spec = layout.routes["default"]
    start = route_pose_world(layout, spec.start, DEFAULT_SPEC.lane_centre_offset)
    goal = route_pose_world(layout, spec.goal, DEFAULT_SPEC.lane_centre_offset)[:2]
    route = planner.plan(start, goal)
    tracker = RouteTracker(route)
    steps = [(float(route.x[i]), float(route.y[i]), float(route.heading[i]))
             for i in range(0, len(route.x), max(1, len(route.x) // repeats))][:repeats]
    states = [(pose, tracker.update(*pose)) for pose in steps]
    service, centre = RouteService(codec, planner, 1.5), CommandCentreNode(codec)
    frames = [centre.request(RouteRequest(n % 255 + 1, (7.5, 4.4))) for n in range(len(states))]

    def timed(with_request: bool) -> float:
        t0 = time.perf_counter()
        for n, (pose, progress) in enumerate(states):
            service.cycle(n * 0.02, [frames[n]] if with_request else [], pose, 1.0, route, progress)
        return (time.perf_counter() - t0) / len(states) * 1e3

    idle_ms, request_ms = timed(False), timed(True)
    print(f"\nroute request (paper, {len(states)} poses along the route): {request_ms:.3f} ms per answered request, "
          f"{idle_ms * 1e3:.1f} us per cycle without one; request/idle {request_ms / idle_ms:.0f}x, "
          f"request/pilot cycle (20 ms) {request_ms / 20.0:.3f}")


if __name__ == "__main__":
    raise SystemExit(main())
