"""`python -m bench eval compare OLD NEW`: two campaigns (before and after a change), side by side.

Per arm and layout (from each campaign's table.json): runs, success and clean rates, mean squared
speed error and time to destination, old -> new; then the runs present in both (matched by
layout, route and arm, from the results stores through DuckDB) whose verdict changed. A run in
only one of them is counted, not listed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from bench.arguments import OneLineErrorParser

from .store import PLAN, RESULTS

CHANGED_SQL = """
WITH o AS (SELECT * FROM read_parquet(?) WHERE run_hash IN (SELECT run_hash FROM read_parquet(?))
           QUALIFY row_number() OVER (PARTITION BY run_hash ORDER BY finished_at DESC) = 1),
     n AS (SELECT * FROM read_parquet(?) WHERE run_hash IN (SELECT run_hash FROM read_parquet(?))
           QUALIFY row_number() OVER (PARTITION BY run_hash ORDER BY finished_at DESC) = 1)
SELECT coalesce(o.layout, n.layout) AS layout, coalesce(o.route, n.route) AS route,
       coalesce(o.arm, n.arm) AS arm, o.result AS old, n.result AS new,
       o.mean_squared_speed_error AS old_mse, n.mean_squared_speed_error AS new_mse,
       o.run_hash IS NULL AS only_new, n.run_hash IS NULL AS only_old
FROM o FULL JOIN n ON o.layout = n.layout AND o.route = n.route AND o.arm = n.arm
ORDER BY 1, 2, 3
"""


class CompareError(ValueError):
    pass


def _table(folder: Path) -> dict:
    path = folder / "table.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CompareError(f"{path}: no such file (not a campaign folder of `python -m bench eval`?)") from None
    except (OSError, ValueError) as exc:
        raise CompareError(f"{path}: not valid JSON: {exc}") from None


def _store(folder: Path) -> tuple[str, str]:
    runs = folder / RESULTS / "runs"
    if not any(runs.glob("*.parquet")) or not (folder / RESULTS / PLAN).is_file():
        raise CompareError(f"{folder / RESULTS}: no results store (a campaign from before the store?)")
    return str(runs / "*.parquet"), str(folder / RESULTS / PLAN)


def changed_runs(old: Path, new: Path) -> list[dict]:
    """Every run of either campaign, matched by layout, route and arm, with both verdicts."""
    import duckdb

    with duckdb.connect() as con:
        cur = con.execute(CHANGED_SQL, [*_store(old), *_store(new)])
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r)) for r in cur.fetchall()]


def _f(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def _rate(g: dict | None, key: str) -> str:
    return "-" if not g or g.get(f"{key}_rate") is None else f"{g[f'{key}_rate'] * 100:.0f} %"


def compare(old: Path, new: Path) -> str:
    a = {(g["arm"], g["layout"]): g for g in _table(old)["groups"]}
    b = {(g["arm"], g["layout"]): g for g in _table(new)["groups"]}
    lines = [f"compare {old} -> {new}", "",
             "| arm | layout | runs | success | clean | mean sq. speed error | time (s) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for key in sorted(set(a) | set(b), key=lambda k: (k[1] != "all", k[1], k[0])):
        x, y = a.get(key), b.get(key)
        get = (lambda g, k: None if g is None else g.get(k))
        lines.append(f"| {key[0]} | {key[1]} | {get(x, 'runs') or 0} -> {get(y, 'runs') or 0} | "
                     f"{_rate(x, 'success')} -> {_rate(y, 'success')} | {_rate(x, 'clean')} -> {_rate(y, 'clean')} | "
                     f"{_f(get(x, 'mse_speed'), '.4f')} -> {_f(get(y, 'mse_speed'), '.4f')} | "
                     f"{_f(get(x, 'time_s'), '.2f')} -> {_f(get(y, 'time_s'), '.2f')} |")
    runs = changed_runs(old, new)
    both = [r for r in runs if not r["only_new"] and not r["only_old"]]
    flipped = [r for r in both if r["old"] != r["new"]]
    lines += ["", f"{len(both)} runs in both, {sum(r['only_old'] for r in runs)} only in the old, "
                  f"{sum(r['only_new'] for r in runs)} only in the new; {len(flipped)} changed their result"]
    for r in flipped[:20]:
        lines.append(f"  {r['layout']}/{r['route']}/{r['arm']}: {r['old']} -> {r['new']} "
                     f"(mean sq. speed error {_f(r['old_mse'], '.4f')} -> {_f(r['new_mse'], '.4f')})")
    if len(flipped) > 20:
        lines.append(f"  ... and {len(flipped) - 20} more")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None, prog: str = "python -m bench eval compare") -> int:
    p = OneLineErrorParser(prog=prog, description=__doc__.split("\n\n")[0],
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("old", help="the campaign folder before the change")
    p.add_argument("new", help="the campaign folder after it")
    args = p.parse_args(argv)
    try:
        print(compare(Path(args.old), Path(args.new)))
    except CompareError as exc:
        print(f"eval compare: {exc}", file=sys.stderr)
        return 2
    return 0
