"""A campaign's tables: success and clean rates with 95 % Wilson intervals and the means per arm
and layout (and per arm over all layouts) of the runs' rows, as `table.md`, `table.json` and the
regime map show them. Pure functions of the rows, whatever order the runs finished in."""

from __future__ import annotations

import math
from typing import Any


def truthy(value: Any) -> bool:
    """A boolean of a row, as a worker returns it (bool) or results.csv holds it (text)."""
    return str(value) in ("True", "true", "1")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k/n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean(values: list) -> float | None:
    """The mean of the finite values, whatever their order (fsum: the rows come as runs finished)."""
    vals = [float(v) for v in values if v not in (None, "") and math.isfinite(float(v))]
    return math.fsum(vals) / len(vals) if vals else None


def rates(rows: list[dict]) -> dict:
    """Success and clean counts of `rows`, their rates and 95 % Wilson intervals (None: no rows)."""
    n = len(rows)
    out: dict[str, Any] = {"runs": n}
    for key in ("success", "clean"):
        k = sum(1 for r in rows if truthy(r.get(key)))
        lo, hi = wilson(k, n)
        out.update({key: k, f"{key}_rate": k / n if n else None, f"{key}_ci95": [round(lo, 3), round(hi, 3)]})
    return out


def summarise_results(rows: list[dict]) -> list[dict]:
    """Per arm and layout (and per arm over all layouts): success and clean rates, intervals, means."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["arm"], r["layout"]), []).append(r)
        groups.setdefault((r["arm"], "all"), []).append(r)
    out = []
    for (arm, layout), rs in groups.items():
        ok = [r for r in rs if truthy(r.get("success"))]
        results: dict[str, int] = {}
        for r in rs:
            if r.get("result") not in (None, ""):
                results[str(r["result"])] = results.get(str(r["result"]), 0) + 1
        out.append({"arm": arm, "layout": layout, **rates(rs),
                    "mse_speed": mean([r.get("mean_squared_speed_error") for r in rs]),
                    "mse_after_launch": mean([r.get("mse_after_launch") for r in rs]),
                    "time_s": mean([r.get("time_to_destination") for r in ok]),
                    "rms_lateral_cm": (lambda v: v * 100 if v is not None else None)(
                        mean([r.get("rms_lateral_offset") for r in rs])),
                    "results": results,  # the summaries' `result` verdicts, counted (when they have one)
                    "errors": sum(1 for r in rs if r.get("error"))})
    return sorted(out, key=lambda g: (g["layout"] != "all", g["layout"], g["arm"]))


def format_table(groups: list[dict]) -> str:
    lines = ["| arm | layout | runs | success | 95 % interval | clean | 95 % interval | mean sq. speed error | "
             "time (s) | RMS lateral (cm) |",
             "| --- | --- | ---: | ---: | --- | ---: | --- | ---: | ---: | ---: |"]
    f = (lambda v, spec: "n/a" if v is None else format(v, spec))

    def rate(g: dict, key: str) -> str:
        lo, hi = g[f"{key}_ci95"]
        return f"{g[f'{key}_rate'] * 100:.0f} % | {lo * 100:.0f}-{hi * 100:.0f} %"

    for g in groups:
        lines.append(f"| {g['arm']} | {g['layout']} | {g['runs']} | {rate(g, 'success')} | {rate(g, 'clean')} | "
                     f"{f(g['mse_speed'], '.4f')} | {f(g['time_s'], '.2f')} | {f(g['rms_lateral_cm'], '.1f')} |")
    return "\n".join(lines)
