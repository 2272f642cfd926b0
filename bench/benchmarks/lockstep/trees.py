"""The bench as it was before issue 14's part 4, from git, run beside today's for measuring.

`before_tree()` writes the files of `BEFORE_REV` (the commit before part 4's first change) into a
temporary folder with `git archive`, with today's network weights copied over its own, so both
paths drive the same networks and their series.csv can be compared. `TreeWorker(tree)` is one
Python process running a tree's code (cwd and PYTHONPATH the tree, this interpreter and venv): it
prepares the paper route once, then drives or runs campaign tasks on request, one JSON line per
answer; the emulator and capture processes it starts run the same tree's code. Today's path runs
in a worker of the repository itself, so both paths pay the same process and start-up costs and
only the drive (or the campaign tasks) is timed.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator

REPO = Path(__file__).resolve().parents[3]
BEFORE_REV = "6184119"  # "Merge branch 'i14-e2e'": the last commit before part 4's first speed change

# Runs inside the worker: only API that both trees have (RunConfig's layout, ecu, pilot,
# strategy, out; prepare, drive_configured; the campaign's default_arms, plan_tasks, run_task).
_WORKER = r'''
import dataclasses, json, sys, time
from pathlib import Path
import bench.drive.run as run_mod
from bench.drive.config import RunConfig

walls = []
original = run_mod.drive

def timed_drive(*args, **kwargs):
    t0 = time.perf_counter()
    try:
        return original(*args, **kwargs)
    finally:
        walls.append(time.perf_counter() - t0)

run_mod.drive = timed_drive
has_figures = "figures" in {f.name for f in dataclasses.fields(RunConfig)}
prepared = None
for line in sys.stdin:
    req = json.loads(line)
    if req["op"] == "drive":
        extra = {"figures": "all"} if has_figures else {}  # as before, when every run drew its figures
        cfg = RunConfig(layout="paper", ecu=req["ecu"], pilot="nets", strategy=req["strategy"], out=req["out"],
                        **extra)
        if prepared is None:
            prepared = run_mod.prepare(cfg)
        t0 = time.perf_counter()
        done = run_mod.drive_configured(cfg, prepared, log=lambda *a, **k: None)
        answer = {"sim_s": done.result.summary.duration, "wall_s": walls[-1],
                  "run_wall_s": time.perf_counter() - t0, "series": str(done.result.series_path)}
    else:  # campaign: seeded routes on the paper layout, one arm, in this process one after the other
        from bench.evaluation.campaign import default_arms, plan_tasks, run_task
        arms = [a for a in default_arms() if a.name == req["strategy"]]
        base = {"figures": req["figures"]} if req["figures"] and has_figures else {}
        tasks = plan_tasks(Path(req["out"]), ["paper"], req["runs"], arms, base, seed=14)
        t0 = time.perf_counter()
        rows = [run_task(t) for t in tasks]
        answer = {"runs": len(rows), "wall_s": time.perf_counter() - t0,
                  "ok": sum(1 for r in rows if not r.get("error"))}
    print(json.dumps(answer), flush=True)
'''


class TreeError(RuntimeError):
    """The tree before could not be made (no git, or a clone without that commit)."""


@contextlib.contextmanager
def before_tree(rev: str = BEFORE_REV) -> Iterator[Path]:
    """The files of commit `rev` with today's network weights, in a folder removed afterwards."""
    with tempfile.TemporaryDirectory(prefix="lockstep_before_") as tmp:
        tree = Path(tmp) / "tree"
        tree.mkdir()
        try:
            archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], capture_output=True, timeout=120)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise TreeError(f"cannot run git to get commit {rev}: {exc}") from exc
        if archive.returncode != 0:
            raise TreeError(f"git has no commit {rev} here (a shallow clone or a copy without history?): "
                            f"{archive.stderr.decode(errors='replace').strip().splitlines()[-1:]}")
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True, timeout=120)
        shutil.rmtree(tree / "nets" / "weights", ignore_errors=True)
        shutil.copytree(REPO / "nets" / "weights", tree / "nets" / "weights")
        yield tree


class TreeWorker:
    """One process running `tree`'s code; `drive` and `campaign` answer with what it measured."""

    def __init__(self, tree: Path, scratch: Path) -> None:
        script = scratch / "lockstep_worker.py"
        script.write_text(_WORKER)
        env = {**os.environ, "PYTHONPATH": str(tree)}
        self._stderr_path = scratch / f"worker-{tree.name}-{os.getpid()}-{id(self)}.stderr"
        self._stderr = self._stderr_path.open("w")
        self.proc = subprocess.Popen([sys.executable, str(script)], cwd=tree, env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr)

    def _ask(self, **request: Any) -> dict:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            tail = self._stderr_path.read_text(errors="replace").strip().splitlines()[-1:]
            raise RuntimeError(f"the benchmark's worker ended ({self.proc.wait()}) during {request['op']}: "
                               f"{tail[0] if tail else 'no message'}")
        return json.loads(line)

    def drive(self, ecu: str, strategy: str, out: Path) -> dict:
        return self._ask(op="drive", ecu=ecu, strategy=strategy, out=str(out))

    def campaign(self, runs: int, strategy: str, out: Path, figures: str | None) -> dict:
        return self._ask(op="campaign", runs=runs, strategy=strategy, out=str(out), figures=figures)

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._stderr.close()
