"""The one runner of many runs (the campaign's and the regime map's): resumable, on any engine.

Each planned run is identified by `run_key`: a hash of its full RunConfig (every field, defaults
included; the layout, a regime file and the weights folder by their content; not where the run
is written, nor which figures it draws). A run folder whose `campaign_run.json` carries that hash
and no error is finished: a rerun with the same arguments skips it and runs what is missing; a
changed configuration has another hash, so its folder is run again (cleared first). A run that
errors (the bench broke, not the car; or a worker lost after Ray's own retries) is run again
once; one that fails the same way twice is reported and not retried (a third try only when the
two errors differed). Rows go to results.csv and the results store as runs finish.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import shutil
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Callable

from tqdm import tqdm

from bench.drive.config import RunConfig
from bench.drive.run_folder import RunFolder
from bench.output import HeldCtrlC

from .engines import LocalEngine, Outcome, files_size, unpack_files
from .environment import code_hash, weights_hash
from .store import ResultsStore

MAX_ATTEMPTS = 3


def _file_hash(path: str) -> str | None:
    """The content hash of a layout or regime file (None: a shipped name), read each time (a few kB):
    a campaign rewrites its layouts/ files, and a cache by path gave a second campaign in the same
    process, with another seed, the first one's hashes (it resumed the first one's runs)."""
    p = Path(path)
    if p.suffix in (".yaml", ".yml", ".json") and p.is_file():
        return "sha256:" + hashlib.sha256(p.read_bytes()).hexdigest()
    return None


@functools.lru_cache(maxsize=None)
def _shipped_layout_hash(name: str) -> str:
    from track_tiles.layout import load_layout

    return "sha256:" + hashlib.sha256(load_layout(name).grid_text.encode()).hexdigest()


def run_key(task) -> tuple[str, str]:
    """(run hash, weights hash) of a planned run: what it is, wherever it is written."""
    config = RunConfig(**task.settings())
    values = config.to_dict()
    values.pop("out")
    values.pop("figures")  # which PNGs a run draws does not change what it is
    values["layout"] = _file_hash(config.layout) or _shipped_layout_hash(config.layout)
    values["regime"] = _file_hash(config.regime) or config.regime
    weights = weights_hash(config.weights_folder())
    values["weights"] = weights  # the weights by their content, wherever their folder is
    key = {"arm": task.arm.name, "config": values}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:32], weights


def route_keys(tasks: list) -> dict[tuple[str, str], str | None]:
    """Per (layout file, route name) what the run drives, whatever the names: a hash of the layout's
    grid and the route's start and goal (seeded routes of another --seed share names, not routes)."""
    from track_tiles.layout import load_layout

    layouts = {t.layout_file: load_layout(t.layout_file) for t in tasks}  # not cached: campaign files change
    keys = {}
    for t in tasks:
        layout = layouts[t.layout_file]
        spec = layout.routes.get(t.route)
        if spec is None:  # not a route of its layout (the planner gives none such): unknown, paired by name
            keys[(t.layout_file, t.route)] = None
            continue
        text = json.dumps([layout.content_hash, [spec.start.cell, str(spec.start.heading)],
                           [spec.goal.cell, str(spec.goal.heading)]])
        keys[(t.layout_file, t.route)] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return keys


def retry_after(errors: list[str]) -> bool:
    """Whether a run whose attempts ended with `errors` ("" = no error) is tried again."""
    if not errors[-1] or errors[-1] == "interrupted" or len(errors) >= MAX_ATTEMPTS:
        return False
    return len(errors) == 1 or errors[-1] != errors[-2]


def run_tasks(tasks: list, workers: int, progress: bool, rows: list[dict], results_csv: Path,
              desc: str = "runs", engine=None, on_flush: Callable[[], None] | None = None,
              result_fields: tuple[str, ...] = ()) -> dict:
    """The runs of `tasks` not finished yet on `engine` (default the local worker processes,
    `workers` of them); each final row into `rows`, results.csv and the store as its run
    finishes, a progress bar of runs done, failed and errored with the rate and ETA. Returns
    counts: planned, resumed, ran, retried, errors, bytes (sent home by a remote engine)."""
    from .campaign import RESULT_FIELDS

    fields = result_fields or RESULT_FIELDS
    out = results_csv.parent
    engine = engine or LocalEngine(workers)
    keys = {t.out: run_key(t) for t in tasks}
    store = ResultsStore(out)
    routes = route_keys(tasks)
    store.write_plan([{"run_hash": keys[t.out][0], "layout": t.layout, "route": t.route, "arm": t.arm.name,
                       "route_key": routes[(t.layout_file, t.route)]} for t in tasks])
    stored = store.stored_hashes()
    counts = {"planned": len(tasks), "resumed": 0, "ran": 0, "retried": 0, "errors": 0, "bytes": 0}
    code = code_hash()

    def extra(task, attempt: int, outcome: Outcome | None, marker: dict | None = None) -> dict:
        if marker is not None:
            return {k: marker.get(k) for k in ("run_hash", "attempt", "engine", "node", "bytes_sent", "weights_hash",
                                               "code_hash")}
        return {"run_hash": keys[task.out][0], "attempt": attempt, "engine": engine.name,
                "node": outcome.node if outcome else "", "bytes_sent": files_size(outcome.files) if outcome else 0,
                "weights_hash": keys[task.out][1], "code_hash": code}

    with ExitStack() as held, results_csv.open("w", newline="", buffering=1) as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        failed = errors = 0

        def record(row: dict, task, more: dict) -> None:
            nonlocal failed, errors
            rows.append(row)
            writer.writerow({**row, **more})
            f.flush()
            errors += bool(row.get("error"))
            failed += not row.get("error") and str(row.get("success")) not in ("True", "true", "1")
            if store.add(row, Path(task.out), more) and on_flush:
                on_flush()

        todo = []
        for task in tasks:
            marker = RunFolder(task.out).read_campaign_run()
            if marker and marker.get("run_hash") == keys[task.out][0] and not marker["row"].get("error"):
                counts["resumed"] += 1
                rows.append(marker["row"])
                writer.writerow({**marker["row"], **extra(task, 0, None, marker)})
                if marker["run_hash"] not in stored:  # finished, but the driver died before its batch was written
                    store.add(marker["row"], Path(task.out), extra(task, 0, None, marker))
            else:
                todo.append(task)
        # the resumed runs shown done (4/4 when all were) but left out of the rate and the ETA; the bar
        # starts here, once (it was drawn at 0 and again after the scan of the run folders)
        bar = held.enter_context(tqdm(total=len(tasks), initial=counts["resumed"], desc=desc, unit="run",
                                      disable=not progress, smoothing=0.1, postfix={"resumed": counts["resumed"]}))
        attempts: dict[str, list[str]] = {}
        ctrl_c = HeldCtrlC()
        told: list[bool] = []

        def stopping() -> int:
            if ctrl_c.pressed and not told:
                told.append(True)
                tqdm.write("Ctrl-C: no more runs start; the runs in flight end and write their results "
                           "(Ctrl-C again: stop at once)", file=sys.stderr)
            return ctrl_c.pressed

        try:
            if todo:
                engine.start(sorted({RunConfig(**t.settings()).weights_folder() for t in todo}))
            held.enter_context(ctrl_c)  # Ctrl-C from here: the runs in flight write their results, then it stops
            while todo:
                for task in todo:  # a stale or partial folder of an earlier configuration or attempt
                    if Path(task.out).exists():
                        shutil.rmtree(task.out)
                retry = []
                for task, outcome in engine.execute(todo, stopping):
                    row = outcome.row
                    errs = attempts.setdefault(task.out, [])
                    errs.append(row.get("error") or "")
                    more = extra(task, len(errs), outcome)
                    deliver(task, outcome, more)
                    counts["bytes"] += more["bytes_sent"]
                    if row.get("error") == "interrupted":  # not a result: run again on resuming
                        continue
                    if retry_after(errs) and not ctrl_c.pressed:
                        retry.append(task)
                        counts["retried"] += 1
                        bar.total += 1
                    else:
                        if len(errs) > 1 and errs[-1] and errs[-1] == errs[-2]:
                            row["error"] = f"{row['error']} (the same twice: not retried)"
                        record(row, task, more)
                        counts["ran"] += 1
                    bar.set_postfix({"failed": failed, "errors": errors, "resumed": counts["resumed"],
                                     "retried": counts["retried"]}, refresh=False)
                    bar.update(1)
                todo = retry if not ctrl_c.pressed else []
            if ctrl_c.pressed or any(e and e[-1] == "interrupted" for e in attempts.values()):
                raise KeyboardInterrupt
        finally:
            engine.close()
            store.flush()
            if on_flush:
                on_flush()
    counts["errors"] = errors
    return counts


def deliver(task, outcome: Outcome, more: dict) -> None:
    """A run's outcome into its run folder: the files a remote run sent (the local engine's run
    wrote them itself), then campaign_run.json, last: the mark of a run that has come home."""
    folder = RunFolder(task.out)
    if outcome.files is not None:
        if folder.path.exists():
            shutil.rmtree(folder.path)
        folder.create()
        unpack_files(outcome.files, folder.path)
    folder.create()
    folder.write_campaign_run({**more, "row": outcome.row})
