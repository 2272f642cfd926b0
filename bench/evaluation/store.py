"""The campaign's results store: one Parquet row per run, the time series beside it by run hash.

    OUT/results/runs/part-*.parquet     a row per run: campaign fields, the summary's figures,
                                        every RunConfig field (config_<name>), config.json and
                                        summary.json whole (config_json, summary_json)
    OUT/results/series/part-*.parquet   every run's series.csv, a run_hash column first
    OUT/results/plan.parquet            the campaign's planned runs (run_hash, layout, route, arm,
                                        route_key: a hash of the layout's grid and the route's
                                        start and goal, what `eval compare` pairs runs by)

Parquet (pyarrow) rather than an embedded database: a folder of immutable files appended as runs
finish (a crash loses no written part, one writer: `hold_folder` makes sure), read alike by pandas,
DuckDB, Polars and Spark without the bench, copied or merged by copying files. A run's row is
written only after its run folder is whole, in batches (`flush_s`, `flush_runs`), so the driver
holds at most one batch of series. A run re-run in the same campaign (a retry, a changed
configuration) has a newer row: readers take the latest row per run hash, of the planned ones
(`current_runs`).

One writer per folder: a campaign (or regime map) holds an exclusive `flock` on OUT/.campaign.lock
for its whole life (`hold_folder`); a second one on the same folder is refused with one line, not
left to delete the first's run folders and mix its rows. The kernel drops the lock when the
holder exits, also on a crash or a kill, so a dead campaign never leaves its folder locked.
A damaged part file or plan (truncated, not Parquet) is a ConfigError naming the file.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from bench.drive.config import RunConfig
from bench.drive.run_folder import CONFIG, SERIES, SUMMARY
from bench.output import writing
from selector.config_checks import ConfigError

# Arrow's readers cancel themselves on SIGINT (ArrowCancelled, a traceback) even where the campaign
# holds Ctrl-C to write what ran (bench.output.HeldCtrlC); Python's own handler decides instead.
pa.enable_signal_handlers(False)

RESULTS = "results"
PLAN = "plan.parquet"
LOCK = ".campaign.lock"
_HELD: dict[Path, int] = {}  # folders this process holds (hold_folder is reentrant: main, then run_campaign)


@contextlib.contextmanager
def hold_folder(out: str | os.PathLike) -> Iterator[None]:
    """`out` for this process alone while inside: an exclusive, non-blocking flock on OUT/.campaign.lock
    (its pid written in it, for the message); a ConfigError when another process holds it."""
    folder = Path(out).resolve()
    if folder in _HELD:  # already ours (the command line took it before run_campaign)
        yield
        return
    path = folder / LOCK
    with writing(path):
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 32).decode(errors="replace").strip()
        os.close(fd)
        raise ConfigError(f"--out {out}: another campaign{f' (pid {holder})' if holder else ''} is writing to this "
                          "folder; wait for it to end or give another --out") from None
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        _HELD[folder] = fd
        yield
    finally:
        _HELD.pop(folder, None)
        os.close(fd)  # closing the descriptor releases the flock

_CAMPAIGN = [("run_hash", pa.string()), ("layout", pa.string()), ("route", pa.string()), ("arm", pa.string()),
             ("strategy", pa.string()), ("regime", pa.string()), ("ecu_max_decel", pa.float64()),
             ("turn_distance", pa.float64()), ("success", pa.bool_()), ("clean", pa.bool_()),
             ("result", pa.string()), ("reason", pa.string()), ("time_to_destination", pa.float64()),
             ("mean_squared_speed_error", pa.float64()), ("mse_after_launch", pa.float64()),
             ("rms_lateral_offset", pa.float64()), ("max_lateral_offset", pa.float64()),
             ("lane_departures", pa.int64()), ("interface_violations", pa.int64()), ("switches", pa.int64()),
             ("compute_ms_mean", pa.float64()), ("capture_complete", pa.bool_()), ("wall_s", pa.float64()),
             ("out", pa.string()), ("error", pa.string()), ("attempt", pa.int64()), ("engine", pa.string()),
             ("node", pa.string()), ("bytes_sent", pa.int64()), ("weights_hash", pa.string()),
             ("code_hash", pa.string()), ("finished_at", pa.timestamp("ms", tz="UTC"))]


def _config_type(default: Any) -> pa.DataType:
    if isinstance(default, bool):
        return pa.bool_()
    if isinstance(default, int) and not isinstance(default, bool) and not hasattr(default, "value"):
        return pa.int64()
    if isinstance(default, float):
        return pa.float64()
    return pa.string()  # strings, enums (their values), mappings (as JSON)


def _config_fields() -> list[tuple[str, pa.DataType]]:
    defaults = RunConfig().to_dict()
    return [(f"config_{k}", _config_type(getattr(RunConfig(), k))) for k in defaults]


RUN_SCHEMA = pa.schema(_CAMPAIGN + _config_fields() + [("config_json", pa.string()), ("summary_json", pa.string())])


def _cell(value: Any, kind: pa.DataType) -> Any:
    """A value as its column's type; what is not that type is None (summary_json keeps it whole)."""
    if value is None or (isinstance(value, str) and value == "" and kind != pa.string()):
        return None
    if kind == pa.bool_():
        return value if isinstance(value, bool) else str(value) in ("True", "true", "1")
    if kind in (pa.int64(), pa.float64()):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            try:
                value = float(value)
            except (TypeError, ValueError):
                return None
        return int(value) if kind == pa.int64() else float(value)
    if kind == pa.string():
        return value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return value


def _series_table(run_hash: str, path: Path) -> pa.Table | None:
    """series.csv as a table with a run_hash column first (columns Arrow could not type: float64)."""
    if not path.is_file():
        return None
    table = pacsv.read_csv(path)
    cols = [pa.array([run_hash] * table.num_rows, pa.string())]
    names = ["run_hash"]
    for name, col in zip(table.column_names, table.columns):
        cols.append(col.cast(pa.float64()) if pa.types.is_null(col.type) else col)
        names.append(name)
    return pa.Table.from_arrays(cols, names=names)


def _write_atomic(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, tmp, compression="zstd")
        tmp.replace(path)


class ResultsStore:
    """The store of the campaign in `out`: `add` a finished run (its row and run folder), rows
    written in batches (`flush`), the pending batch only in memory."""

    def __init__(self, out: str | os.PathLike, flush_s: float = 10.0, flush_runs: int = 200) -> None:
        self.root = Path(out) / RESULTS
        self.flush_s = flush_s
        self.flush_runs = flush_runs
        self._rows: list[dict] = []
        self._series: list[pa.Table] = []
        self._last = time.monotonic()

    def write_plan(self, plan: Sequence[dict]) -> None:
        """The planned runs (run_hash, layout, route, arm, route_key: what the route is, by content):
        the rows a table and a comparison read."""
        names = ("run_hash", "layout", "route", "arm", "route_key")
        _write_atomic(pa.table({k: pa.array([p.get(k) for p in plan], pa.string()) for k in names}),
                      self.root / PLAN)

    def stored_hashes(self) -> set[str]:
        """The run hashes that have a row in the store (what a resumed campaign need not re-add)."""
        if not (self.root / "runs").is_dir():
            return set()
        return set(_read(self.root / "runs", lambda: ds.dataset(self.root / "runs", format="parquet", schema=RUN_SCHEMA)
                         .to_table(columns=["run_hash"])).column("run_hash").to_pylist())

    def add(self, row: dict, folder: Path, extra: dict) -> bool:
        """A finished run's row (campaign fields `extra` on top), its config.json and summary.json
        whole, its series; True when a batch was written."""
        record = {**row, **extra, "finished_at": datetime.now(timezone.utc)}
        config = _read_json(folder / CONFIG)
        summary = _read_json(folder / SUMMARY)
        for key, value in ((config or {}).get("run") or {}).items():
            record[f"config_{key}"] = value
        record["config_json"] = json.dumps(config, sort_keys=True) if config is not None else None
        record["summary_json"] = json.dumps(summary, sort_keys=True) if summary is not None else None
        self._rows.append({f.name: _cell(record.get(f.name), f.type) if f.name != "finished_at" else record[f.name]
                           for f in RUN_SCHEMA})
        if not row.get("error"):
            series = _series_table(record["run_hash"], folder / SERIES)
            if series is not None:
                self._series.append(series)
        if len(self._rows) >= self.flush_runs or time.monotonic() - self._last >= self.flush_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """The pending batch as one part file of each dataset (series first: a row never points at
        series that were not written)."""
        self._last = time.monotonic()
        if not self._rows:
            return
        part = f"part-{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:8]}.parquet"
        if self._series:
            _write_atomic(pa.concat_tables(self._series, promote_options="permissive"), self.root / "series" / part)
        _write_atomic(pa.Table.from_pylist(self._rows, schema=RUN_SCHEMA), self.root / "runs" / part)
        self._rows, self._series = [], []


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def current_runs(out: str | os.PathLike, columns: Sequence[str] | None = None) -> list[dict]:
    """The planned runs' latest rows (one per run hash) of the campaign in `out`."""
    root = Path(out) / RESULTS
    if not (root / "runs").is_dir():
        return []
    planned = set(_read(root / PLAN, lambda: pq.read_table(root / PLAN, columns=["run_hash"]))
                  .column("run_hash").to_pylist()) if (root / PLAN).is_file() else None
    want = None if columns is None else list(dict.fromkeys(["run_hash", "finished_at", *columns]))
    table = _read(root / "runs", lambda: ds.dataset(root / "runs", format="parquet", schema=RUN_SCHEMA)
                  .to_table(columns=want))
    latest: dict[str, dict] = {}
    for row in sorted(table.to_pylist(), key=lambda r: r["finished_at"]):
        if planned is None or row["run_hash"] in planned:
            latest[row["run_hash"]] = row
    return list(latest.values())


def read_series(out: str | os.PathLike, run_hash: str) -> pa.Table:
    """One run's time series from the store (`run_hash`), its columns as series.csv has them."""
    root = Path(out) / RESULTS / "series"
    parts = sorted(root.glob("*.parquet")) if root.is_dir() else []
    if not parts:
        return pa.table({})
    table = _read(root, lambda: ds.dataset(parts, format="parquet", schema=pa.unify_schemas(
        [pq.read_schema(p) for p in parts], promote_options="permissive")).to_table(
        filter=ds.field("run_hash") == run_hash))
    return table.drop_columns(["run_hash"])


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def _damaged(path: Path, exc: BaseException) -> ConfigError:
    """The error of a store that did not read: the file at fault (the first part whose footer does not
    read, else `path` itself) and what is wrong with it, in one line."""
    parts = sorted(path.glob("*.parquet")) if path.is_dir() else [path]
    for part in parts:
        try:
            pq.read_metadata(part)
        except (pa.ArrowException, OSError, ValueError) as bad:
            exc, path = bad, part
            break
    if path.is_dir():  # every footer reads: the parts disagree in their columns, or a row group is damaged
        return ConfigError(f"{path}: the results store's part files do not read together ({_first_line(exc)})")
    advice = {"runs": "remove it and run the campaign again: its finished run folders add their rows again",
              "series": "remove or restore it (the run folders keep every run's series.csv)"}.get(
        path.parent.name, "run the campaign again: it writes the plan anew" if path.name == PLAN
        else "remove or restore it")
    return ConfigError(f"{path}: damaged results store file ({_first_line(exc)}); {advice}")


def _read(path: Path, read):
    """`read()` of the store's `path` (a part folder or the plan); a damaged file is one ConfigError naming it."""
    try:
        return read()
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise _damaged(path, exc) from None


def check_store(out: str | os.PathLike) -> None:
    """Every part file and the plan of the store in `out` readable as Parquet (their footers and
    schemas), before another engine (DuckDB) reads them; else the ConfigError naming the file."""
    root = Path(out) / RESULTS
    for path in [*iter_parts(out, "runs"), *([root / PLAN] if (root / PLAN).is_file() else [])]:
        _read(path, lambda: pq.read_schema(path))


def iter_parts(out: str | os.PathLike, kind: str = "runs") -> Iterable[Path]:
    root = Path(out) / RESULTS / kind
    return sorted(root.glob("*.parquet")) if root.is_dir() else []
