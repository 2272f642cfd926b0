"""The campaign's engines side by side: runs per minute on the local pool and on a Ray cluster of
this machine, in one run, and what a run costs besides its drive.

    python -m bench.benchmarks.campaign_engines [--routes 4] [--strategies basic,interpolation] [--ecu emulator]
                                                [--figures not-clean]

The same campaign (seeded routes of the `loop` layout x strategies, lockstep) twice: the local
engine with 2 worker processes, then a two-node Ray cluster started here (a head and a second
node, `ray start` processes of one CPU each: the same 2 CPUs) and stopped after. Printed: runs
per minute of each and their ratio, the overhead per run of each (wall x CPUs less the runs' own
walls, per run: start-up, scheduling, transfer), bytes sent home per run (compressed) and as stored in
the run folder, and the driver's memory per thousand runs (the runner and store taking 1,000
runs of canned outcomes, RSS growth).
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from pathlib import Path

from bench.arguments import OneLineErrorParser


def _rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


class CannedEngine:
    """Hands back one real run's files for every task at once: the driver's side alone."""

    name = "canned"
    workers = 1

    def __init__(self, files: dict, row: dict) -> None:
        self.files, self.row = files, row

    def start(self, weights_folders=()) -> None:
        pass

    def execute(self, tasks, stopping=lambda: 0):
        from bench.evaluation.engines import Outcome

        for task in tasks:
            yield task, Outcome({**self.row, "out": task.out, "route": task.route}, self.files, "canned")

    def close(self) -> None:
        pass


def driver_memory(run_folder: Path, n: int, work: Path) -> dict:
    """RSS growth of the driver taking `n` runs (the files of `run_folder`, figures left out)."""
    from bench.evaluation.campaign import Task, default_arms, run_tasks
    from bench.evaluation.engines import pack_files

    files = {k: v for k, v in pack_files(run_folder).items() if not k.endswith(".png")}
    row = json.loads((run_folder / "campaign_run.json").read_text())["row"]
    template = Task("loop", "loop", "default", default_arms(["basic"])[0], "", {"ecu": "inprocess"})
    tasks = [dataclasses.replace(template, out=str(work / "runs" / f"r{i}"), base={"ecu": "inprocess", "seed": i})
             for i in range(n)]
    before = _rss_kb()
    rows: list[dict] = []
    t0 = time.perf_counter()
    run_tasks(tasks, 0, False, rows, work / "results.csv", engine=CannedEngine(files, row))
    return {"runs": n, "rss_growth_mb": (_rss_kb() - before) / 1024, "driver_s_per_run": (time.perf_counter() - t0) / n}


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.campaign_engines", description=__doc__.split("\n\n")[0])
    ap.add_argument("--routes", type=int, default=4, help="seeded routes of the loop layout (default %(default)s)")
    ap.add_argument("--strategies", default="basic,interpolation", help="comma-separated (default %(default)s)")
    ap.add_argument("--ecu", default="emulator", choices=("emulator", "inprocess"),
                    help="the runs' ECU (default %(default)s)")
    ap.add_argument("--time-limit", type=float, default=30.0, help="simulated seconds per run (default %(default)g)")
    ap.add_argument("--memory-runs", type=int, default=1000,
                    help="runs the driver's memory is measured over (default %(default)s)")
    ap.add_argument("--figures", default="not-clean", choices=("all", "not-clean", "none"),
                    help="which runs draw their PNGs (default not-clean, the campaign's default)")
    args = ap.parse_args(argv)
    from bench.benchmarks.ray_cluster import RayCluster
    from bench.evaluation.campaign import default_arms, run_campaign
    from bench.evaluation.engines import RayEngine

    arms = default_arms(args.strategies.split(","))
    base = {"ecu": args.ecu, "time_limit": args.time_limit, "figures": args.figures}
    with tempfile.TemporaryDirectory(prefix="campaign-engines-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        rows, _ = run_campaign(tmp / "local", ["loop"], args.routes, arms, base, workers=2, progress=False)
        local = time.perf_counter() - t0
        cluster = RayCluster()
        try:
            t0 = time.perf_counter()
            cluster.start_head()
            cluster.add_node()
            up = time.perf_counter() - t0
            engine = RayEngine(cluster.address)
            t0 = time.perf_counter()
            engine.start(["nets/weights/robust"])
            joined = time.perf_counter() - t0
            t0 = time.perf_counter()
            rows_ray, _ = run_campaign(tmp / "ray", ["loop"], args.routes, arms, base, workers=2, progress=False,
                                       engine=engine)
            ray_wall = time.perf_counter() - t0
        finally:
            cluster.stop()
        n = len(rows)
        table = json.loads((tmp / "ray" / "table.json").read_text())
        on_disk = sum(p.stat().st_size for p in (tmp / "ray" / "runs").rglob("*") if p.is_file()) / n
        store = sum(p.stat().st_size for p in (tmp / "ray" / "results").rglob("*.parquet")) / n
        drive_s = sum(float(r["wall_s"]) for r in rows) / n
        first = sorted((tmp / "ray" / "runs").rglob("campaign_run.json"))[0].parent
        memory = driver_memory(first, args.memory_runs, tmp / "memory")
    errors = sum(1 for r in rows + rows_ray if r.get("error"))
    per_min_local, per_min_ray = n / local * 60, n / ray_wall * 60
    clean = sum(1 for r in rows if str(r.get("clean")) in ("True", "true", "1"))
    print(f"campaign of {n} runs (loop, {args.routes} routes x {len(arms)} strategies, ECU {args.ecu}, lockstep, "
          f"figures {args.figures}; {clean} clean), {errors} errors")
    print(f"  local pool, 2 workers:        {per_min_local:6.1f} runs/min ({local:.1f} s)")
    print(f"  Ray, 2 nodes x 1 CPU:         {per_min_ray:6.1f} runs/min ({ray_wall:.1f} s; cluster up in {up:.1f} s, "
          f"joined and checked in {joined:.1f} s)")
    print(f"  ratio Ray / local:            {per_min_ray / per_min_local:.2f}")
    print(f"  a run's own wall (mean):      {drive_s:.2f} s; runs per core-minute local "
          f"{per_min_local / 2:.1f}, Ray {per_min_ray / 2:.1f}")
    own_local = sum(float(r["wall_s"]) for r in rows)
    own_ray = sum(float(r["wall_s"]) for r in rows_ray)
    print(f"  overhead per run (CPU-s):     local {(local * 2 - own_local) / n:.2f}, Ray {(ray_wall * 2 - own_ray) / n:.2f} "
          f"(wall x CPUs less the runs' own walls: start-up, scheduling, transfer, the driver's writing)")
    print(f"  bytes per run:                {table['bytes'] / max(table['ran'], 1) / 1e3:.0f} kB sent home "
          f"(compressed), {on_disk / 1e3:.0f} kB in its run folder, {store / 1e3:.0f} kB in the Parquet store")
    print(f"  driver memory:                {memory['rss_growth_mb'] / memory['runs'] * 1000:.1f} MB RSS per "
          f"1000 runs; {memory['driver_s_per_run'] * 1e3:.1f} ms of driver per run (writing its files and row)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
