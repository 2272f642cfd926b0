"""The reports of runs: one per preset (one run per strategy) and one over several presets.

    python -m bench report RUN_DIR [RUN_DIR ...] -o report.html          # one preset
    python -m bench report --preset robust=DIR,DIR --preset paper=DIR,DIR -o report.html

What people look at (the paper's section 4): per run, the squared error between predicted
(commanded) and actual speed over time with the behaviour switches marked (the paper's figures
3-6), close-ups (around the Follow Lane -> Turn Right switch, around the run's largest spike, and
around Turn Right and the Cross Crossing nearest it), speed and steering over time and the driven
path over the track; a table of the figures of merit beside the paper's own results, every switch
measured (entry state against the next network's interface, peak and integrated squared error,
grip use), and where ours agrees with the paper or differs, with the mechanism as measured
(`report_paper.py`). Every number comes from the run folders (summary.json, series.csv,
switches.json, config.json); nothing is typed in except the paper's figures. Images are embedded
(base64), so the HTML file can be mailed or archived alone. The pages are Jinja2 templates in
`templates/` (autoescaped: a value from a run folder is always text).
"""

from __future__ import annotations

import base64
import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import jinja2

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from selector.selector_config import Strategy  # noqa: E402

from bench.drive.figures import (speed_figure, spike_closeup_figure, steering_figure,  # noqa: E402
                                 stretch_closeup_figure, switch_closeup_figure)
from bench.drive.metrics import (LAUNCH_TOLERANCE, MOVED_SPEED, SWITCH_WINDOW_S, launch_end_index,  # noqa: E402
                                 RunOutcome, outcome_of, switch_indices)
from bench.drive.run_folder import RunFolder, RunFolderError  # noqa: E402

from .report_paper import (PAPER, PAPER_NOTE, claims_sentence, comparison_sentence, faults_inserted,  # noqa: E402
                           paper_claims)

ORDER = tuple(s.value for s in Strategy)


class ReportError(ValueError):
    pass


@dataclass
class RunResult:
    folder: Path
    strategy: str
    summary: dict
    series: dict[str, np.ndarray]
    switches: list[dict] = field(default_factory=list)  # SwitchMetrics.to_dict() per switch
    switch_figures: dict = field(default_factory=dict)  # their summary figures (metrics.switch_summary)

    @property
    def name(self) -> str:
        return self.strategy or self.folder.name


def load_run(folder: str | Path) -> RunResult:
    """A run folder's summary and series, and its switches measured (from series.csv, the switch
    log in switches.json and the interfaces and grip of config.json)."""
    run = RunFolder(folder)
    try:
        summary, series = run.read_summary(), run.read_series()
        log = run.read_switches()
    except RunFolderError as exc:
        raise ReportError(str(exc)) from None
    if summary.get("result") not in (None, "", *RunOutcome):  # it was a ValueError traceback in the table
        raise ReportError(f"{run.path / 'summary.json'}: `result` must be one of {', '.join(RunOutcome)}, "
                          f"got {summary['result']!r}")
    measured, figures = run.measure_switches(series, log)
    return RunResult(run.path, str(summary.get("strategy", "")), summary, series,
                     [m.to_dict() for m in measured], figures)


def _number(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def table_row(r: RunResult) -> dict:
    """The figures of one run, as every table of the reports shows them (keys stable: report.json)."""
    s = r.summary
    compute = s.get("compute_ms_per_cycle", {})
    outcome = outcome_of(s)
    err = (r.series["target_speed"] - r.series["speed"]) ** 2
    k = launch_end_index(r.series["target_speed"], r.series["speed"])
    peaks = [m["peak_sq_error"] for m in r.switches if m.get("peak_sq_error") is not None]
    return {
        "strategy": r.name,
        "result": outcome.value,
        "clean": outcome.value == "clean",
        "success": outcome.value != "failed",
        "reason": s.get("reason", ""),
        "time_s": _number(s.get("time_to_destination")),
        "duration": _number(s.get("duration")),
        "mse": _number(s.get("mean_squared_speed_error")),
        "mse_after_launch": float(np.mean(err[k:])) if k is not None else None,
        "launch_end_t": float(r.series["t"][k]) if k is not None else None,
        "launch_share": (float(err[:k].sum() / err.sum()) if err.sum() > 0 else 0.0) if k is not None else None,
        "peak": max(peaks) if peaks else None,
        "rms_lat_cm": float(s.get("rms_lateral_offset", float("nan"))) * 100,
        "max_lat_cm": float(s.get("max_lateral_offset", float("nan"))) * 100,
        "departures": int(s.get("lane_departures", 0)),
        "violations": s.get("interface_violations"),
        "breaking": sum(1 for m in r.switches if m.get("interface_ok") is False),
        "switches": s.get("switches"),
        "grip": r.switch_figures.get("grip"),
        "grip_use_max": r.switch_figures.get("grip_use_max"),
        "compute_ms": compute.get("mean"),
        "compute_p99_ms": compute.get("p99"),
        "capture": s.get("capture", "n/a"),  # n/a: a summary from before the capture block
        "faults_inserted": faults_inserted(s),
        "faults": faults_text(s),
        "timing": timing_text(s.get("timing")),
        "timing_kept": (s.get("timing") or {}).get("contract_kept"),  # None: no deadlines (lockstep)
        "regime": s.get("regime"),
        "regime_mismatch": [str(x) for x in s.get("regime_mismatch") or ()],
    }


def faults_text(summary: Mapping) -> str:
    """What the run's frames went through: the faults inserted, the ECU's rejects and SAFE_STOPs
    ("none" for a run without any: the paper's experiment); a run with faults is no paper result."""
    parts = []
    inserted = faults_inserted(summary)
    if inserted:
        parts.append("inserted " + ", ".join(f"{k} {v}" for k, v in sorted(inserted.items())))
    rejects = {k: v for k, v in (summary.get("ecu_rejects") or {}).items() if v}
    if rejects:
        parts.append(f"ECU rejected {sum(rejects.values())} (" + ", ".join(f"{k} {v}" for k, v in sorted(rejects.items()))
                     + ")")
    if summary.get("ecu_safe_stops"):
        parts.append(f"ECU SAFE_STOP {summary['ecu_safe_stops']}x")
    return "; ".join(parts) or "none"


def capture_text(capture: dict | None) -> str:
    """The CAN log's state from the summary's `capture` block: complete, or up to when it holds."""
    if capture == "n/a":
        return "n/a"
    if not capture:
        return "no bus"
    if capture.get("complete"):
        return f"complete, {capture.get('frames')} frames"
    until = capture.get("until_t")
    lost = capture.get("lost_at_t")
    return (f"INCOMPLETE: {capture.get('frames')} frames" + (f" up to t={until:.2f} s" if until is not None else "")
            + (f"; capture lost at t={lost:.2f} s" if lost is not None else "") + f" ({capture.get('detail', '')})")


def timing_text(timing: dict | None) -> str:
    """The bench's own timing from the summary's `timing` block (real time), in one cell."""
    if not timing:
        return "n/a"
    if not timing.get("applicable"):
        return "n/a (" + str(timing.get("why", "")).split(":")[0] + ")"
    lat = timing.get("lateness_ms") or {}
    if lat.get("p99") is None:
        return "no cycles"
    text = (f"lateness p99 {lat['p99']:.2f} / max {lat['max']:.2f} ms; {timing.get('missed_cycles')} missed, "
            f"{timing.get('late_cycles')} late of {timing.get('cycles')} cycles; longest stall "
            f"{timing.get('longest_stall_ms', 0):.1f} ms; {timing.get('overruns')} overrun(s)")
    if timing.get("run_delay_ms"):
        text += f"; unscheduled {timing['run_delay_ms']['total']:.1f} ms"
    shield = timing.get("shield") or {}
    if shield and not shield.get("permitted", True):
        text += "; " + "; ".join(f"{k} {v}" for k, v in shield.items() if isinstance(v, str) and "not permitted" in v)
    if timing.get("contract_kept") is False:
        text += "; the bench BROKE its timing contract"
    return text


def _json_number(v):
    """report.json is strict JSON: a number a summary did not have (NaN here) is null, as "n/a" in the HTML."""
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _or_none(v) -> str:
    return "n/a" if v is None else str(v)


def combined_error_figure(results: Sequence[RunResult], out: Path, title: str = "") -> Path:
    fig, axes = plt.subplots(len(results), 1, figsize=(10, 2.0 * len(results) + 0.6), sharex=True,
                             constrained_layout=True, squeeze=False)
    for ax, r in zip(axes[:, 0], results):
        t, err = r.series["t"], (r.series["target_speed"] - r.series["speed"]) ** 2
        sw = switch_indices(r.series["behavior"])
        ax.plot(t, err, color="#d95f02", lw=1.0)
        ax.plot(t[sw], err[sw], "o", color="red", ms=4)
        ax.set_ylabel("(m/s)$^2$")
        ax.set_title(f"{r.name}: mean {np.mean(err):.4f}, {outcome_of(r.summary).value}", fontsize=9, loc="left")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle((f"{title}: " if title else "") + "squared error between predicted and actual speed "
                 "(red dots: behaviour switches)", fontsize=10)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


TEMPLATES = Path(__file__).with_name("templates")
TEMPLATE = "report.html.j2"  # the page of one preset; autoescaped, so every value from a run folder is text
COMBINED_TEMPLATE = "combined.html.j2"  # the page over several presets


def _data_uri(path: Path | None) -> str | None:
    """A PNG as a data URI (the report is one file), or None if the run has no such picture."""
    if path is None or not Path(path).is_file():
        return None
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def _deg(v) -> float | None:
    return None if v is None else math.degrees(v)


def _cm(v) -> float | None:
    return None if v is None else v * 100


@functools.lru_cache(maxsize=1)
def _environment() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["fmt"] = _fmt
    env.filters["or_none"] = _or_none
    env.filters["deg"] = _deg
    env.filters["cm"] = _cm
    return env


def definitions() -> dict:
    """The constants the reports' definitions name."""
    return {"launch_tolerance": LAUNCH_TOLERANCE, "moved_speed": MOVED_SPEED, "window_s": SWITCH_WINDOW_S}


def _route_requests(results: Sequence[RunResult]) -> list[dict[str, object]]:
    """The command centre's requests per run (route_requests.json), as the report's table shows them."""
    rows = []
    for r in results:
        try:
            answered = RunFolder(r.folder).read_route_requests()
        except RunFolderError as exc:
            raise ReportError(str(exc)) from None
        for q in (answered or {}).get("requests", []):
            goal = q.get("goal", ["?", "?"])
            rows.append({"strategy": r.name, "t": q.get("t"), "request_id": str(q.get("request_id")),
                         "goal": (str(goal[0]), str(goal[1])), "result": str(q.get("result")),
                         "reason": str(q.get("reason")), "detail": str(q.get("detail", ""))})
    return rows


def _load_preset(run_dirs: Sequence[str | Path]) -> list[RunResult]:
    results = sorted((load_run(d) for d in run_dirs),
                     key=lambda r: ORDER.index(r.name) if r.name in ORDER else len(ORDER))
    if not results:
        raise ReportError("no run folders given")
    check_one_preset(results)
    return results


def check_one_preset(results: Sequence[RunResult]) -> None:
    """One preset's runs: each strategy once (the table has a row per strategy), all of one regime,
    layout and route (the paper's checks compare them with each other); else a ReportError naming
    the folders. Several presets: `--preset NAME=DIR ...` (write_combined_report)."""
    seen: dict[str, Path] = {}
    for r in results:
        if r.name in seen:
            raise ReportError(f"{seen[r.name]} and {r.folder}: both are runs of {r.name}; give one run folder per "
                              "strategy (runs of several presets: --preset NAME=DIR,... per preset)")
        seen[r.name] = r.folder
    for key, what in (("regime", "presets (regimes)"), ("layout", "layouts"), ("route", "routes")):
        values: dict[str, Path] = {}
        for r in results:
            if r.summary.get(key) is not None:  # a summary without it (older runs) says nothing against
                values.setdefault(str(r.summary[key]), r.folder)
        if len(values) > 1:
            shown = ", ".join(f"{folder} ({value})" for value, folder in values.items())
            raise ReportError(f"runs of different {what} in one report: {shown}; one report is of one preset's "
                              "runs on one route (several presets: --preset NAME=DIR,... per preset)")


def _header(results: Sequence[RunResult]) -> dict[str, str]:
    """What the page's first lines say of the runs: a value all share, else each run's (not the first's)."""
    header = {}
    for k in ("layout", "route", "weights", "bus", "clock"):
        values = {r.name: str(r.summary.get(k, "?")) for r in results}
        header[k] = (next(iter(values.values())) if len(set(values.values())) == 1
                     else "; ".join(f"{v} ({name})" for name, v in values.items()))
    experts = [r.name for r in results if r.summary.get("pilot") == "expert"]
    # the expert drives without networks and selector: the page says so, not "behaviour networks (?)"
    header["pilot"] = ("the expert driver (no networks, no Behavior Selector)" if len(experts) == len(results) else
                       f"behaviour networks ({header['weights']}) chosen by the Behavior Selector"
                       + (f"; the expert driver ({', '.join(experts)})" if experts else ""))
    return header


@dataclass
class PresetReport:
    """One preset's runs with their table rows, switches and comparison with the paper."""

    name: str
    results: list[RunResult]
    rows: dict[str, dict]
    claims: list[dict]

    @classmethod
    def of(cls, name: str | None, run_dirs: Sequence[str | Path]) -> "PresetReport":
        results = _load_preset(run_dirs)
        rows = {r.name: table_row(r) for r in results}
        claims = paper_claims(rows, {r.name: r.switches for r in results})
        regime = next((row["regime"] for row in rows.values() if row.get("regime")), None)
        return cls(name or (str(regime) if regime else ""), results, rows, claims)

    def page_rows(self) -> list[dict]:
        switches = {r.name: r.switches for r in self.results}
        return [{**row, "log": capture_text(row["capture"]), "paper": PAPER.get(name, {}).get("text", ""),
                 "vs_paper": comparison_sentence(row, self.rows, switches[name])} for name, row in self.rows.items()]

    def to_json(self) -> dict:
        runs = {}
        for r in self.results:
            row = self.rows[r.name]
            runs[r.name] = {**{k: _json_number(v) for k, v in row.items()},
                            "vs_paper": comparison_sentence(row, self.rows, r.switches),
                            "switches": [{k: _json_number(v) for k, v in m.items()} for m in r.switches]}
        return {"preset": self.name or None, "runs": runs, "vs_paper": self.claims,
                "summary": claims_sentence(self.name or "this preset", self.claims)}


def write_report(run_dirs: Sequence[str | Path], out: str | Path, title: str = "selector-bench report",
                 preset: str | None = None) -> Path:
    """The report of one preset's runs (one per strategy): `out` (HTML), report.json and
    report_figures/ beside it. `preset`: its name (default: the runs' `regime`)."""
    report = PresetReport.of(preset, run_dirs)
    results = report.results
    out = Path(out)
    fig_dir = out.parent / "report_figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    combined = combined_error_figure(results, fig_dir / "squared_error_all.png", report.name)
    runs = []
    for r in results:
        f = lambda kind: fig_dir / f"{r.name}_{kind}.png"  # noqa: E731
        runs.append({
            "name": r.name,
            "speed": _data_uri(speed_figure(r.series, f("speed"), f"{r.name}: speed and squared speed error")),
            "closeups": [
                {"alt": "close-up at the Follow Lane -> Turn Right switch",
                 "uri": _data_uri(switch_closeup_figure(r.series, f("closeup"), r.name))},
                {"alt": "close-up at the largest spike after the launch",
                 "uri": _data_uri(spike_closeup_figure(r.series, f("spike"), r.name))},
                {"alt": "close-up around Turn Right and the Cross Crossing nearest it",
                 "uri": _data_uri(stretch_closeup_figure(r.series, f("turn_right_crossing"), r.name))},
            ],
            "path": _data_uri(r.folder / "path.png"),
            "steering": _data_uri(steering_figure(r.series, f("steering"), f"{r.name}: steering and blend")),
            "switches": r.switches,
        })
    page = _environment().get_template(TEMPLATE).render(
        title=title,
        preset=report.name,
        first=_header(results),
        rows=report.page_rows(),
        claims=report.claims,
        summary=claims_sentence(report.name or "this preset", report.claims),
        paper_note=PAPER_NOTE,
        defs=definitions(),
        route_requests=_route_requests(results),
        combined=_data_uri(combined),
        runs=runs,
    )
    out.write_text(page, encoding="utf-8")
    (out.parent / "report.json").write_text(json.dumps(report.to_json(), indent=2, default=str, allow_nan=False)
                                            + "\n")
    return out


def write_combined_report(presets: Mapping[str, Sequence[str | Path]], out: str | Path,
                          title: str = "selector-bench: the presets against the paper") -> Path:
    """One report over several presets ({name: its run folders}): their tables side by side with
    the paper's figures, per preset where it agrees with the paper and where not (with the
    measured mechanism), every switch measured; `out` (HTML), report.json and report_figures/."""
    if not presets:
        raise ReportError("no presets given")
    reports = [PresetReport.of(name, dirs) for name, dirs in presets.items()]
    out = Path(out)
    fig_dir = out.parent / "report_figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    strategies = sorted({n for rep in reports for n in rep.rows},
                        key=lambda n: ORDER.index(n) if n in ORDER else len(ORDER))
    pages = []
    for rep in reports:
        figure = combined_error_figure(rep.results, fig_dir / f"{_safe(rep.name)}_squared_error_all.png", rep.name)
        own = out.parent / _safe(rep.name) / "report.html"
        pages.append({"name": rep.name, "rows": rep.rows, "claims": rep.claims,
                      "summary": claims_sentence(rep.name, rep.claims), "figure": _data_uri(figure),
                      "link": f"{_safe(rep.name)}/report.html" if own.is_file() else None,
                      "layout": str(rep.results[0].summary.get("layout", "?")),
                      "route": str(rep.results[0].summary.get("route", "?")),
                      "mismatch": sorted({m for row in rep.rows.values() for m in row["regime_mismatch"]}),
                      "switches": {r.name: r.switches for r in rep.results}})
    page = _environment().get_template(COMBINED_TEMPLATE).render(
        title=title, presets=pages, strategies=strategies, paper=PAPER, paper_note=PAPER_NOTE, defs=definitions())
    out.write_text(page, encoding="utf-8")
    data = {"presets": {rep.name: rep.to_json() for rep in reports}, "paper": PAPER}
    (out.parent / "report.json").write_text(json.dumps(data, indent=2, default=str, allow_nan=False) + "\n")
    return out


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "preset"
