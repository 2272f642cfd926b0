"""What the engine tests compare: two campaigns' run folders and tables, less the wall clock."""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path

from bench.drive.run_folder import CAMPAIGN_RUN

WALL_CLOCK_COLUMNS = ("compute_ms",)  # series.csv: the bench's compute time per cycle
WALL_CLOCK_KEYS = ("compute_ms_per_cycle",)  # summary.json


def comparable(path: Path, out: Path) -> bytes:
    """A run folder's file as two equal lockstep runs have it byte for byte: the wall-clock figures
    (compute time, the map's creation date) and the campaign folder's own path taken out."""
    data = path.read_bytes()
    if path.name == "series.csv":
        rows = list(csv.reader(io.StringIO(data.decode())))
        drop = [i for i, name in enumerate(rows[0]) if name in WALL_CLOCK_COLUMNS]
        return "\n".join(",".join(c for i, c in enumerate(r) if i not in drop) for r in rows).encode()
    if path.name == "summary.json":
        summary = json.loads(data)
        for key in WALL_CLOCK_KEYS:
            summary.pop(key, None)
        return json.dumps(summary, sort_keys=True).encode()
    if path.suffix == ".xodr":
        return re.sub(rb'date="[^"]*"', b'date=""', data)
    return data.replace(str(out).encode(), b"OUT")


def run_folders(out: Path) -> dict[str, bytes]:
    """Every file of a campaign's run folders (but the campaign's own campaign_run.json), comparable."""
    return {str(p.relative_to(out)): comparable(p, out) for p in sorted((out / "runs").rglob("*"))
            if p.is_file() and p.name != CAMPAIGN_RUN}


def same_campaign(a: Path, b: Path) -> None:
    assert (a / "table.md").read_text() == (b / "table.md").read_text()
    assert json.loads((a / "table.json").read_text())["groups"] == json.loads((b / "table.json").read_text())["groups"]
    fa, fb = run_folders(a), run_folders(b)
    assert sorted(fa) == sorted(fb)
    different = [name for name in fa if fa[name] != fb[name]]
    assert not different, different
