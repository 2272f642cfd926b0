"""The report against the paper: its figures, and where our runs agree with them and where not.

The paper (section 4.3) drives one route with each strategy: basic fails (unstable after the
Follow Lane -> turn switch), transition and interpolation succeed, interpolation with the lower
mean squared speed error (5.8 against 14.9), hybrid succeeds about 25 % slower than the others.
It names no car size (its track is of 1 m x 1 m mats). Every sentence here is computed from a
preset's table rows and measured switches (`report.table_row`, `metrics.SwitchMetrics` as dicts);
where the outcome differs, the sentence gives the mechanism as measured: the entry state at the
switches against the next network's interface, the lateral peak and the grip used after them.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

# The paper's results (section 4.3), in its own units: what it says, nothing added.
PAPER = {
    "basic": {"text": "failed (unstable after the Follow Lane -> turn switch)", "success": False},
    "transition": {"text": "success; mean squared error 14.9", "success": True, "mse": 14.9},
    "interpolation": {"text": "success; mean squared error 5.8 (the lowest), no spikes at switches", "success": True,
                      "mse": 5.8},
    "hybrid": {"text": "success; about 25 s, 25 % slower than the others", "success": True, "time_ratio": 1.25},
    "interface": {"text": "(not in the paper: our fifth strategy)", "success": None},
}
PAPER_NOTE = ("The paper names no car size (its track is of 1 m x 1 m mats) and gives its errors in its own "
              "units; ours are of a 1:16 model car in (m/s)², so compare orderings and ratios, not values.")
PAPER_RATIO = 14.9 / 5.8  # transition / interpolation mean squared error, the paper's
NETWORK_ENTRIES = ("TURN_LEFT", "TURN_RIGHT", "CROSS_CROSSING")  # switches that hand the car to a manoeuvre network


# metrics.summarise's reasons of a drive the bench ended, not the car: Ctrl-C, a run folder that took
# no more output ("stopped: ..."), the bench braking the car after a lost capture ("stopped: ..."), the
# bench's own timing broken, the ECU lost (the bench's failsafe stop drove the rest), the time limit
# (the user's: a 2 s limit said "basic fails at the turn"). Such a run says nothing about its
# strategy: a claim on it is null.
NOT_A_RESULT = ("interrupted", "stopped: ", "bench overrun", "actuator ECU lost", "timeout")


def faults_inserted(summary: Mapping) -> dict[str, int]:
    """The faults a run's frames had inserted (summary.json's `faults_inserted`), those that happened."""
    return {k: v for k, v in (summary.get("faults_inserted") or {}).items() if v}


def not_a_result(row: Mapping | None) -> str | None:
    """Why a run is no result of its strategy (a failed run's reason, or the faults injected into
    any run: the paper's experiment has none), or None (it is one)."""
    if row is None:
        return None
    faults = faults_inserted(row)
    if faults:
        return "faults injected: " + ", ".join(f"{k} {v}" for k, v in sorted(faults.items()))
    if row.get("result") != "failed":
        return None
    reason = str(row.get("reason") or "")
    return reason if reason.startswith(NOT_A_RESULT) else None


def _no_result(row: Mapping) -> str:
    """'<strategy> did not finish its drive (why)', or for a run with faults '<strategy> ran with faults
    injected: ...' (it may have finished: it is still no result of the paper's experiment)."""
    why = not_a_result(row)
    if why and why.startswith("faults injected"):
        return f"{row['strategy']} ran with {why}"
    return f"{row['strategy']} did not finish its drive ({why})"


def _no_result_text(rows: Sequence[Mapping]) -> str:
    return "; ".join(f"{_no_result(r)}: it says nothing about the claim" for r in rows)


def outcome_text(row: Mapping) -> str:
    result = row.get("result")
    if result == "clean":
        return "clean (at the goal, no lane departure)"
    if result == "success":
        return f"success but not clean ({row.get('departures', 0)} lane departures, max {_cm(row.get('max_lat_cm'))})"
    return f"failed ({row.get('reason', '')})"


def _cm(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.1f} cm"


def _bound(value, unit: str, scale: float = 1.0, spec: str = ".2f") -> str:
    return "unbounded" if value is None else f"{value * scale:{spec}} {unit}"


def entry_text(m: Mapping) -> str:
    """One switch's entry state against the next behaviour's interface, and what followed it."""
    iface = m.get("interface") or {}
    state = (f"{m['from']} -> {m['to']} at {m['t']:.2f} s: entry {m['speed']:.2f} m/s, heading "
             f"{math.degrees(m['heading_error']):+.1f} deg, offset {m['lateral_offset'] * 100:+.1f} cm")
    bounds = (f" against speed <= {_bound(iface.get('speed_max'), 'm/s')}, |heading| <= "
              f"{_bound(iface.get('heading_error_max'), 'deg', math.degrees(1), '.1f')}, |offset| <= "
              f"{_bound(iface.get('lateral_offset_max'), 'cm', 100, '.1f')}") if iface else ""
    after = ""
    if m.get("peak_sq_error") is not None:
        after = (f"; then peak squared error {m['peak_sq_error']:.3f}, lateral peak "
                 f"{m['peak_lateral_offset'] * 100:.1f} cm, grip use {m['grip_use']:.2f}")
    return f"{state}{bounds} ({m.get('verdict', 'unknown')}){after}"


def _network_entries(switches: Sequence[Mapping]) -> list[Mapping]:
    return [m for m in switches if m.get("to") in NETWORK_ENTRIES]


def _worst_entry(switches: Sequence[Mapping]) -> Mapping | None:
    """The network entry that mattered most: the one followed by the largest lateral peak."""
    entries = [m for m in _network_entries(switches) if m.get("peak_lateral_offset") is not None]
    return max(entries, key=lambda m: m["peak_lateral_offset"]) if entries else None


def _before_failure(row: Mapping, switches: Sequence[Mapping]) -> Mapping | None:
    """The last switch before a failed run ended (its duration), or None."""
    end = row.get("duration")
    before = [m for m in switches if end is None or m["t"] <= end]
    return before[-1] if before else None


NO_TURN = "its route has no turn or crossing: no Follow Lane -> turn switch to test the finding on"


def _no_turn(switches: Sequence[Mapping]) -> bool:
    """A run's switches (there are some: at least into Stop) and none into a turn or crossing network."""
    return bool(switches) and not _network_entries(switches)


def _entries_summary(switches: Sequence[Mapping]) -> str:
    entries = _network_entries(switches)
    if not entries:
        return "no switch to a turn or crossing network"
    broken = [m for m in entries if m.get("interface_ok") is False]
    fastest = max(entries, key=lambda m: m["speed"])
    grip = [m["grip_use"] for m in entries if m.get("grip_use") is not None] or [float("nan")]
    lat = [m["peak_lateral_offset"] for m in entries if m.get("peak_lateral_offset") is not None] or [float("nan")]
    return (f"{len(broken)} of {len(entries)} entries to a turn or crossing network outside its interface, the "
            f"fastest {fastest['speed']:.2f} m/s into {fastest['to']} (its interface: speed <= "
            f"{_bound((fastest.get('interface') or {}).get('speed_max'), 'm/s')}); after them lateral peak up to "
            f"{max(lat) * 100:.1f} cm, grip use up to {max(grip):.2f}")


def paper_claims(rows: Mapping[str, Mapping], switches: Mapping[str, Sequence[Mapping]]) -> list[dict]:
    """The paper's four findings checked on one preset: each `{"claim", "agrees" (bool, None when
    the runs needed are missing), "text"}`; a finding that does not hold says what was measured."""
    claims = []
    sw = {k: list(v) for k, v in switches.items()}

    basic = rows.get("basic")
    if basic is None:
        claims.append({"claim": "basic fails", "agrees": None, "text": "no basic run"})
    elif not_a_result(basic):
        claims.append({"claim": "basic fails at or right after the Follow Lane -> turn switch", "agrees": None,
                       "text": _no_result_text([basic])})
    else:
        worst = _worst_entry(sw.get("basic", []))
        if basic["result"] == "failed":
            last = _before_failure(basic, sw.get("basic", []))
            text = f"basic {outcome_text(basic)}" + (f"; the last switch before: {entry_text(last)}" if last else "")
            agrees = True
        elif basic["result"] == "success":
            text = (f"basic reached the goal but is not clean ({basic['departures']} lane departures, max "
                    f"{_cm(basic['max_lat_cm'])}), the instability the paper describes without leaving the road"
                    + (f"; the largest after {entry_text(worst)}" if worst else ""))
            agrees = True
        elif _no_turn(sw.get("basic", [])):
            text, agrees = f"basic is clean here, and {NO_TURN}", None
        else:
            entries = _network_entries(sw.get("basic", []))
            held = ("the turn networks hold a car handed over outside their interface"
                    if any(m.get("interface_ok") is False for m in entries) else
                    "every entry was inside the network's interface")
            text = f"basic is clean here: {_entries_summary(sw.get('basic', []))}: {held}"
            agrees = False
        claims.append({"claim": "basic fails at or right after the Follow Lane -> turn switch", "agrees": agrees,
                       "text": text})

    pair = [rows.get("transition"), rows.get("interpolation")]
    if None in pair:
        claims.append({"claim": "transition and interpolation succeed", "agrees": None,
                       "text": "transition or interpolation did not run"})
    else:
        failed = [r for r in pair if r["result"] == "failed"]
        unfinished = [r for r in pair if not_a_result(r)]  # a success with faults injected too
        text = "; ".join(f"{r['strategy']} {outcome_text(r)}" for r in pair if r not in unfinished)
        for r in failed:
            last = _before_failure(r, sw.get(r["strategy"], []))
            if last and r not in unfinished:
                text += f"; {r['strategy']}'s last switch before: {entry_text(last)}"
        if unfinished:
            text = "; ".join(t for t in (_no_result_text(unfinished), text) if t)
        # a real failure refutes the claim; a drive the bench ended can neither refute nor support it
        agrees = False if len(failed) > len(unfinished) else (None if unfinished else True)
        claims.append({"claim": "transition and interpolation succeed", "agrees": agrees, "text": text})

        tr, ip = pair
        claim = "interpolation's speed error is below transition's"
        if tr["mse"] is None or ip["mse"] is None or not ip["mse"] > 0:
            claims.append({"claim": claim, "agrees": None, "text": "no speed error to compare"})
        else:
            ratio = tr["mse"] / ip["mse"]
            text = (f"mean squared speed error transition {tr['mse']:.4f}, interpolation {ip['mse']:.4f} "
                    f"(transition / interpolation {ratio:.2f}x, the paper's {PAPER_RATIO:.2f}x)")
            if tr.get("mse_after_launch") is not None and ip.get("mse_after_launch") is not None:
                text += f"; after the launch {tr['mse_after_launch']:.4f} and {ip['mse_after_launch']:.4f}"
            if failed or unfinished:  # a failed run's error is of the part of the route it drove
                text = ("not comparable, " + " and ".join(
                    _no_result(r) if not_a_result(r) else f"{r['strategy']} failed"
                    for r in failed + [u for u in unfinished if u not in failed]) + ": " + text)
            elif ratio <= 1:
                peaks = {k: max((m for m in sw.get(k, []) if m.get("peak_sq_error") is not None),
                                key=lambda m: m["peak_sq_error"], default=None)
                         for k in ("transition", "interpolation")}
                text += "; the largest spikes: " + "; ".join(
                    f"{k} {m['peak_sq_error']:.3f} after {m['from']} -> {m['to']} at {m['t']:.2f} s"
                    for k, m in peaks.items() if m is not None)
            claims.append({"claim": claim, "agrees": None if failed or unfinished else ratio > 1, "text": text})

    hybrid = rows.get("hybrid")
    others = [rows[k] for k in ("transition", "interpolation") if k in rows and rows[k].get("time_s")]
    unfinished = [r for r in (hybrid, rows.get("transition"), rows.get("interpolation")) if not_a_result(r)]
    if hybrid is not None and unfinished:  # no time of a drive the bench ended: hybrid may have been the slowest
        claims.append({"claim": "hybrid is the slowest", "agrees": None, "text": _no_result_text(unfinished)})
    elif hybrid is None or not others:
        claims.append({"claim": "hybrid is the slowest", "agrees": None, "text": "hybrid or the others did not run"})
    elif _no_turn(sw.get("hybrid", [])):  # no Transition before a turn: hybrid drove as interpolation
        claims.append({"claim": "hybrid is the slowest", "agrees": None, "text": f"hybrid: {NO_TURN}"})
    elif not hybrid.get("time_s"):
        claims.append({"claim": "hybrid is the slowest", "agrees": False, "text": f"hybrid {outcome_text(hybrid)}"})
    else:
        mean = sum(r["time_s"] for r in others) / len(others)
        slowest = all(hybrid["time_s"] > r["time_s"] for r in others)
        text = (f"hybrid {hybrid['time_s']:.2f} s against " + ", ".join(f"{r['strategy']} {r['time_s']:.2f} s"
                                                                      for r in others)
                + f" ({hybrid['time_s'] / mean:.2f}x their mean, the paper's about 1.25x)")
        claims.append({"claim": "hybrid is the slowest", "agrees": slowest, "text": text})
    return claims


def claims_sentence(preset: str, claims: Sequence[Mapping]) -> str:
    """One sentence per preset: where it agrees with the paper and where not."""
    agree = [c["claim"] for c in claims if c["agrees"] is True]
    differ = [c["claim"] for c in claims if c["agrees"] is False]
    parts = []
    if agree:
        parts.append("agrees with the paper that " + "; ".join(agree))
    if differ:
        parts.append("differs on: " + "; ".join(differ))
    if not parts:
        parts.append("has not the runs to compare with the paper")
    return f"{preset}: " + ", and ".join(parts) + "."


def comparison_sentence(row: Mapping, rows: Mapping[str, Mapping], switches: Sequence[Mapping] = ()) -> str:
    """One strategy against the paper's result for it, from the numbers."""
    name = row["strategy"]
    paper = PAPER.get(name)
    if paper is None or paper["success"] is None:
        base = rows.get("interpolation")
        ref = (f"; against interpolation: mean squared error {row['mse']:.4f} vs {base['mse']:.4f}"
               if base and base is not row and row["mse"] is not None and base["mse"] is not None else "")
        return (f"Beyond the paper: {outcome_text(row)}, {_or_na(row['violations'])} interface violations at "
                f"switches{ref}.")
    ours = outcome_text(row)
    if why := not_a_result(row):
        what = f"the run had {why}" if why.startswith("faults injected") else f"the drive did not finish ({why})"
        return f"Cannot tell: {what}, so it says nothing against the paper's result: {paper['text']}."
    succeeded = row["result"] != "failed"
    if name == "basic":
        agree = "Agrees" if row["result"] != "clean" else "Differs"
    else:
        agree = "Agrees" if paper["success"] == succeeded else "Differs"
    text = f"{agree} with the paper on the outcome: ours {ours}; the paper: {paper['text']}."
    if name == "basic" and row["result"] == "clean":
        text += f" Measured: {_entries_summary(switches)}."
    elif not succeeded and (last := _before_failure(row, switches)) is not None:
        text += f" The last switch before the end: {entry_text(last)}."
    tr, ip = rows.get("transition"), rows.get("interpolation")
    if (name in ("transition", "interpolation") and tr and ip and tr["result"] != "failed"
            and ip["result"] != "failed" and ip["mse"] and tr["mse"] is not None):
        ratio = tr["mse"] / ip["mse"]
        text += (f" Transition / interpolation mean squared error: ours {ratio:.2f}x, the paper's "
                 f"{PAPER_RATIO:.2f}x ({'same ordering' if ratio > 1 else 'opposite ordering'}).")
    if name == "hybrid" and succeeded and row["time_s"]:
        others = [rows[k]["time_s"] for k in ("transition", "interpolation") if k in rows and rows[k]["time_s"]]
        if others:
            ratio = row["time_s"] / (sum(others) / len(others))
            text += (f" Time against transition and interpolation: ours {ratio:.2f}x, the paper's about 1.25x "
                     f"({'slower, as in the paper' if ratio > 1.02 else 'not slower here'}).")
    return text


def _or_na(v) -> str:
    return "n/a" if v is None else str(v)
