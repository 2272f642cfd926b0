"""`python -m bench eval compare OLD NEW`: two campaigns (before and after a change), side by side.

Per arm and layout (from each campaign's table.json): runs, success and clean rates, mean squared
speed error and time to destination, old -> new; then the runs present in both (matched by
layout, route and arm, from the results stores through DuckDB, and only when they drove the same
route: the plans' route_key, the layout's grid and the route's start and goal) whose verdict
changed. A run in only one of them is counted, not listed; runs whose names match but whose
routes differ (campaigns of another --seed) are counted apart, not compared.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from bench.arguments import OneLineErrorParser

import pyarrow.parquet as pq

from selector.config_checks import ConfigError

from .store import PLAN, RESULTS, check_store

# Each side: the planned runs' latest rows, with the plan's route_key (what the route is, by content;
# NULL for a plan from before it was recorded). Pairs are matched by names; the caller keeps only
# those that drove the same route.
SIDE_SQL = """SELECT r.*, p.route_key FROM read_parquet(?) r
    JOIN (SELECT run_hash, any_value({route_key}) AS route_key FROM read_parquet(?) GROUP BY run_hash) p
    ON r.run_hash = p.run_hash
    QUALIFY row_number() OVER (PARTITION BY r.run_hash ORDER BY r.finished_at DESC) = 1"""
CHANGED_SQL = """
WITH o AS ({old}), n AS ({new})
SELECT coalesce(o.layout, n.layout) AS layout, coalesce(o.route, n.route) AS route,
       coalesce(o.arm, n.arm) AS arm, o.result AS old, n.result AS new,
       o.mean_squared_speed_error AS old_mse, n.mean_squared_speed_error AS new_mse,
       o.route_key AS old_route, n.route_key AS new_route,
       o.run_hash IS NULL AS only_new, n.run_hash IS NULL AS only_old
FROM o FULL JOIN n ON o.layout = n.layout AND o.route = n.route AND o.arm = n.arm
ORDER BY 1, 2, 3
"""


class CompareError(ValueError):
    pass


def _table(folder: Path) -> dict:
    path = folder / "table.json"
    try:
        table = json.loads(path.read_text())
    except FileNotFoundError:
        raise CompareError(f"{path}: no such file (not a campaign folder of `python -m bench eval`?)") from None
    except (OSError, ValueError) as exc:
        raise CompareError(f"{path}: not valid JSON: {exc}") from None
    groups = table.get("groups") if isinstance(table, dict) else None
    if not isinstance(groups, list) or not all(map(_is_group, groups)):
        raise CompareError(f"{path}: not a campaign's table (`groups` must be a list of groups, each with its "
                           f"arm and layout, and numbers or null for {', '.join(NUMBERS)})")
    return table


NUMBERS = ("runs", "success_rate", "clean_rate", "mse_speed", "time_s")  # what the comparison prints


def _is_group(g) -> bool:
    number = (lambda v: v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)))
    return (isinstance(g, dict) and isinstance(g.get("arm"), str) and isinstance(g.get("layout"), str)
            and all(number(g.get(k)) for k in NUMBERS))


def _store(folder: Path) -> tuple[str, str, bool]:
    """The run parts' glob, the plan, and whether the plan records its routes' content."""
    runs = folder / RESULTS / "runs"
    plan = folder / RESULTS / PLAN
    if not any(runs.glob("*.parquet")) or not plan.is_file():
        raise CompareError(f"{folder / RESULTS}: no results store (a campaign from before the store?)")
    check_store(folder)  # a damaged part or plan: the ConfigError naming it, before DuckDB reads it
    return str(runs / "*.parquet"), str(plan), "route_key" in pq.read_schema(plan).names


def changed_runs(old: Path, new: Path) -> tuple[list[dict], list[str]]:
    """Every run of either campaign, matched by layout, route and arm, with both verdicts and both
    route keys; and the folders whose plan does not record its routes' content."""
    import duckdb

    sides = {folder: _store(folder) for folder in (old, new)}
    sql = CHANGED_SQL.format(**{k: SIDE_SQL.format(route_key="route_key" if sides[f][2] else "NULL::VARCHAR")
                                for k, f in (("old", old), ("new", new))})
    try:
        with duckdb.connect() as con:
            cur = con.execute(sql, [*sides[old][:2], *sides[new][:2]])
            names = [d[0] for d in cur.description]
            rows = [dict(zip(names, r)) for r in cur.fetchall()]
    except duckdb.Error as exc:  # what the footer check did not catch (a damaged row group, odd columns)
        raise CompareError(f"{old / RESULTS} or {new / RESULTS}: the results store does not read "
                           f"({str(exc).splitlines()[0]})") from None
    return rows, [str(f) for f in (old, new) if not sides[f][2]]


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
    runs, unknown = changed_runs(old, new)
    named = [r for r in runs if not r["only_new"] and not r["only_old"]]
    # a pair is one route driven twice; the same names on another route (another --seed) are not
    other = [r for r in named if r["old_route"] and r["new_route"] and r["old_route"] != r["new_route"]]
    both = [r for r in named if r not in other]
    flipped = [r for r in both if r["old"] != r["new"]]
    lines += ["", f"{len(both)} runs in both, {sum(r['only_old'] for r in runs)} only in the old, "
                  f"{sum(r['only_new'] for r in runs)} only in the new; {len(flipped)} changed their result"]
    if other:
        lines.append(f"{len(other)} runs of the same layout, route name and arm drove another route (campaigns of "
                     "another --seed?): not paired, their results not compared")
    if unknown:
        lines.append(f"(the plan of {' and '.join(unknown)} does not record its routes' content: runs paired by "
                     "name only)")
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
    except (CompareError, ConfigError) as exc:
        print(f"eval compare: {exc}", file=sys.stderr)
        return 2
    return 0
