"""A run folder: the files one run writes, and the one writer and reader of them.

`python -m bench run` writes a run's files here (through `RunFolder`), and everything that reads a
run folder afterwards (the campaign's tables, the report, the re-drive) reads it here, so the
names and formats of the files live in one place:

| file | written | what |
| --- | --- | --- |
| `config.json` | before the drive | the RunConfig (enums as their strings) and the effective settings of every part |
| `<layout>.xodr`, `route.json`, `route.png` | when the run is prepared | the map, the planned route, its picture |
| `series.csv` | row by row during the drive | the time series (`bench.drive.metrics`) |
| `summary.json`, `events.json` | first after the drive | the run's figures and what happened |
| `switches.json` | after the drive, network runs | every behaviour switch, measured (`metrics.switch_metrics`) |
| `route_requests.json` | after the drive | the command centre's requests and their answers |
| `speed.png`, `path.png` | last | the figures |
| `can.log` (`.asc`, `.blf`) | frame by frame, by the capture process | the bus |
| `video.mp4` | with `--video` | chase view and car camera |
| `campaign_run.json` | by a campaign, last | the run's hash (its full configuration), its row, attempt, engine and node: a finished run of a resumable campaign |

A run prepared in a folder removes these files of an earlier run there once its route is planned
(`RunFolder.clear`: these names, maps and temporary files); other files are left alone. The JSON files are strict JSON (no NaN, no Infinity) and whole or absent (a temporary file renamed
over the old one); a folder that cannot take one raises `OutputError` naming the file. A file
that is missing or unreadable when read is a `RunFolderError` naming it.
"""

from __future__ import annotations

import enum
import io
import json
import os
from dataclasses import asdict, is_dataclass
from pathlib import Path
import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from selector.interface import EntryInterface, interfaces_from_manifest, interfaces_from_networks_manifest
from selector.behaviors import Behavior

from bench.output import writing

from .config import REGIME_KNOBS, RunConfig
from .metrics import DEFAULT_GRIP, Event, SwitchMetrics, read_time_series, switch_metrics, switch_summary

CONFIG = "config.json"
ROUTE = "route.json"
ROUTE_PNG = "route.png"
SERIES = "series.csv"
SUMMARY = "summary.json"
EVENTS = "events.json"
SWITCHES = "switches.json"
ROUTE_REQUESTS = "route_requests.json"
SPEED_PNG = "speed.png"
PATH_PNG = "path.png"
CAN_LOG = "can.log"
VIDEO = "video.mp4"
CAMPAIGN_RUN = "campaign_run.json"
WRITTEN = (CONFIG, ROUTE, ROUTE_PNG, SERIES, SUMMARY, EVENTS, SWITCHES, ROUTE_REQUESTS, SPEED_PNG, PATH_PNG, CAN_LOG,
           "can.asc", "can.blf", VIDEO, CAMPAIGN_RUN)  # and the map, <layout>.xodr


class RunFolderError(ValueError):
    """A file of a run folder is missing or cannot be read; the message names it."""


def _plain(value: Any) -> Any:
    """What JSON cannot hold as it is: enums as their values, paths and the rest as text."""
    if isinstance(value, enum.Enum):
        return value.value
    return str(value)


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """`data` as strict JSON into `path`, whole or not at all (a temporary file renamed over it);
    a folder that cannot take it raises `OutputError` naming `path`."""
    path = Path(path)
    buf = io.StringIO()
    json.dump(data, buf, indent=2, allow_nan=False, default=_plain)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with writing(path):
            tmp.write_text(buf.getvalue() + "\n")
            tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class RunFolder:
    """The folder of one run (`path`); its files by name (`folder / SUMMARY`), their writers and
    readers."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    def map_file(self, layout_name: str) -> Path:
        return self.path / f"{layout_name}.xodr"

    # ------------------------------------------------------------------ writing

    def create(self) -> Path:
        with writing(self.path):
            self.path.mkdir(parents=True, exist_ok=True)
        return self.path

    def clear(self, keep: Path | None = None) -> None:
        """Remove what an earlier run wrote here: the files named above, any map (`*.xodr`) and
        temporary file (`.*.tmp`) but `keep`, nothing else; so that a new run in the same folder is
        never read together with the old one's switches, logs or figures. Called by `prepare` once
        the new run's route is planned."""
        with writing(self.path):
            for name in WRITTEN:
                (self.path / name).unlink(missing_ok=True)
            for stale in [*self.path.glob("*.xodr"), *self.path.glob(".*.tmp")]:
                if stale != keep:
                    stale.unlink(missing_ok=True)

    def write_config(self, config: RunConfig, **effective: Any) -> Path:
        """config.json: `config` (enums as their strings, a regime knob left to the regime as null:
        a --config file again) plus the effective settings of every part of the run (dataclasses or
        plain mappings)."""
        run = config.to_dict()
        for knob in REGIME_KNOBS:  # 0, RunConfig's marker, is written as null: "the regime's value"
            if run[knob] == 0:
                run[knob] = None
        data = {"run": run}
        data.update({k: asdict(v) if is_dataclass(v) else v for k, v in effective.items()})
        return write_json(self / CONFIG, data)

    def write_route(self, data: dict) -> Path:
        return write_json(self / ROUTE, data)

    def write_summary(self, data: dict) -> Path:
        return write_json(self / SUMMARY, data)

    def write_events(self, events: Iterable[Event]) -> Path:
        return write_json(self / EVENTS, [e.to_dict() for e in events])

    def write_switches(self, switches: list[dict]) -> Path:
        return write_json(self / SWITCHES, switches)

    def write_route_requests(self, data: dict) -> Path:
        return write_json(self / ROUTE_REQUESTS, data)

    def write_campaign_run(self, data: dict) -> Path:
        return write_json(self / CAMPAIGN_RUN, data)

    # ------------------------------------------------------------------ reading

    def _json(self, name: str) -> Any:
        path = self / name
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, NotADirectoryError):  # NotADirectory: the "folder" given is a file
            raise RunFolderError(f"{path}: no such file (not a run folder of `python -m bench run`?)") from None
        except OSError as exc:
            raise RunFolderError(f"{path}: cannot read it: {exc.strerror or exc}") from None
        except ValueError as exc:
            raise RunFolderError(f"{path}: not valid JSON: {exc}") from None

    def _mapping(self, name: str) -> dict:
        data = self._json(name)
        if not isinstance(data, dict):
            raise RunFolderError(f"{self / name}: not a {name} of a run (a mapping)")
        return data

    def read_config(self) -> dict:
        return self._mapping(CONFIG)

    def read_route(self) -> dict:
        return self._mapping(ROUTE)

    def read_summary(self) -> dict:
        return self._mapping(SUMMARY)

    def read_campaign_run(self) -> dict | None:
        """campaign_run.json, or None when the folder has none (or an unreadable one: not finished)."""
        try:
            return self._mapping(CAMPAIGN_RUN) if (self / CAMPAIGN_RUN).is_file() else None
        except RunFolderError:
            return None

    def read_events(self) -> list:
        return self._json(EVENTS)

    def read_route_requests(self) -> dict | None:
        """route_requests.json, or None when the run has none (a run from before they existed)."""
        return self._mapping(ROUTE_REQUESTS) if (self / ROUTE_REQUESTS).is_file() else None

    def read_switches(self) -> list | None:
        """switches.json (the selector's switch log, measured), or None when the run has none (the expert's)."""
        if not (self / SWITCHES).is_file():
            return None
        data = self._json(SWITCHES)
        if not isinstance(data, list):
            raise RunFolderError(f"{self / SWITCHES}: not a switches.json of a run (a list)")
        return data

    def measure_switches(self, series: Mapping[str, np.ndarray],
                         log: Sequence[Mapping] | None) -> tuple[list[SwitchMetrics], dict]:
        """Every switch of the run measured (`switch_metrics`) against the entry interfaces and with
        the grip of its config.json (`run_interfaces`, `run_grip`), and their summary.json figures."""
        try:
            config = self.read_config() if (self / CONFIG).is_file() else {}
        except RunFolderError:
            config = {}
        grip = run_grip(config)
        switches = switch_metrics(series, log, run_interfaces(config), grip)
        return switches, switch_summary(switches, series, grip)

    def read_series(self, min_rows: int = 1) -> dict[str, np.ndarray]:
        """series.csv by column (numbers as float arrays); at least `min_rows` rows."""
        path = self / SERIES
        try:
            series = read_time_series(path)
        except (FileNotFoundError, NotADirectoryError):
            raise RunFolderError(f"{path}: no such file (not a run folder of `python -m bench run`?)") from None
        except (OSError, ValueError) as exc:
            raise RunFolderError(f"{path}: cannot read it: {exc}") from None
        if len(series.get("t", ())) < min_rows:
            raise RunFolderError(f"{path}: no rows" if min_rows == 1 else f"{path}: fewer than {min_rows} rows")
        return series


def run_grip(config: Mapping[str, Any]) -> float:
    """The run's tyre grip (friction coefficient): its config.json's `regime.grip`, else the URDF's."""
    regime = config.get("regime")
    grip = regime.get("grip") if isinstance(regime, Mapping) else None
    if isinstance(grip, (int, float)) and not isinstance(grip, bool) and math.isfinite(grip) and grip > 0:
        return float(grip)
    return DEFAULT_GRIP


def run_interfaces(config: Mapping[str, Any]) -> dict[Behavior, EntryInterface] | None:
    """The entry interfaces the run's selector judged its switches by: config.json's
    `selector.interfaces` (what `interfaces_from_networks_manifest` made of the weights' measured
    interfaces), else those of the run's weights manifest; None when neither can be read."""
    selector = config.get("selector")
    table = selector.get("interfaces") if isinstance(selector, Mapping) else None
    try:
        if isinstance(table, Mapping) and table:
            return interfaces_from_manifest(table)
        run = config.get("run")
        weights = run.get("weights") if isinstance(run, Mapping) else None
        if weights:
            from nets.weights import read_manifest

            return interfaces_from_networks_manifest(read_manifest(weights))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return None
