"""The combined report: numbers from the run folders, images embedded, clear errors."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.drive.metrics import TimeSeriesWriter
from bench.cli.main import main
from bench.evaluation.report import (ReportError, comparison_sentence, load_run, table_row, write_combined_report,
                                     write_report)

REPO = Path(__file__).resolve().parents[2]


TURN_RIGHT = {"speed_min": 0.0, "speed_max": 1.2, "heading_error_max": 0.25, "lateral_offset_max": 0.06}
FOLLOW_LANE = {"speed_min": 0.0, "speed_max": None, "heading_error_max": 0.5, "lateral_offset_max": 0.15}


def _run(folder, strategy: str, success: bool, speeds, targets, behaviors, time_to_destination=12.0, departures=0,
         lateral=0.0):
    folder.mkdir(parents=True)
    with TimeSeriesWriter(folder / "series.csv") as w:
        for i, (v, vt, b) in enumerate(zip(speeds, targets, behaviors)):
            w.write({"t": i * 0.02, "x": 0.0, "y": 0.0, "yaw": 0.0, "speed": v, "target_speed": vt,
                     "steering": 0.0, "steering_cmd": 0.0, "behavior": b, "blend": 0.0, "s": i * 0.02,
                     "lateral_offset": lateral, "heading_error": 0.0, "distance_to_next": 1.0, "progress": 0.5})
    err = (np.asarray(targets) - np.asarray(speeds)) ** 2
    (folder / "summary.json").write_text(json.dumps({
        "strategy": strategy, "success": success, "reason": "destination reached" if success else "left the road",
        "time_to_destination": time_to_destination if success else None, "mean_squared_speed_error": float(err.mean()),
        "duration": (len(speeds) - 1) * 0.02,
        "rms_lateral_offset": 0.01, "max_lateral_offset": 0.03, "lane_departures": departures, "switches": 2,
        "interface_violations": 1, "compute_ms_per_cycle": {"mean": 0.8, "p99": 1.5}, "layout": "paper",
        "route": "default", "bus": "test", "clock": "lockstep"}))
    (folder / "config.json").write_text(json.dumps({"selector": {"interfaces": {"TURN_RIGHT": TURN_RIGHT,
                                                                              "FOLLOW_LANE": FOLLOW_LANE}}}))
    return folder


def test_the_table_row_has_result_clean_and_the_error_after_the_launch(tmp_path):
    # launch: 0 -> 1.0 m/s over rows 0-4 against a command of 1.0 (errors 1, 0.5625, 0.25, 0.0625, 0),
    # then Follow Lane -> Turn Right at row 10 at 1.0 m/s against <= 1.2 m/s, commanded 0.5 (error 0.25)
    speeds = [0.0, 0.25, 0.5, 0.75, 1.0] + [1.0] * 15
    targets = [1.0] * 10 + [0.5] * 10
    beh = ["FOLLOW_LANE"] * 10 + ["TURN_RIGHT"] * 10
    r = load_run(_run(tmp_path / "b", "basic", True, speeds, targets, beh, departures=2))
    row = table_row(r)
    assert (row["result"], row["clean"], row["success"], row["departures"]) == ("success", False, True, 2)
    assert row["mse_after_launch"] == pytest.approx(10 * 0.25 / 16)  # rows 4..19
    assert row["launch_end_t"] == pytest.approx(0.08)
    assert row["peak"] == pytest.approx(0.25) and row["breaking"] == 0
    [switch] = r.switches
    assert switch["to"] == "TURN_RIGHT" and switch["verdict"] == "ok" and switch["interface"] == TURN_RIGHT


def test_report_has_table_sentences_and_embedded_images(tmp_path):
    n = 100
    beh = ["FOLLOW_LANE"] * 50 + ["TURN_RIGHT"] * 50
    runs = [
        _run(tmp_path / "basic", "basic", False, [2.0] * n, [2.0] * 50 + [1.0] * 50, beh),
        _run(tmp_path / "transition", "transition", True, [1.0] * n, [1.2] * n, beh, 14.0),
        _run(tmp_path / "interpolation", "interpolation", True, [1.0] * n, [1.1] * n, beh, 12.0),
        _run(tmp_path / "hybrid", "hybrid", True, [1.0] * n, [1.1] * n, beh, 16.25),
    ]
    out = write_report(runs, tmp_path / "report.html")
    text = out.read_text()
    for name in ("basic", "transition", "interpolation", "hybrid"):
        assert f"<h2>{name}</h2>" in text
    assert text.count("data:image/png;base64,") >= 1 + 3 * 4  # combined + speed/closeup/steering per run
    b64 = text.split("data:image/png;base64,", 1)[1].split("'", 1)[0]
    assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((tmp_path / "report.json").read_text())["runs"]
    assert report["basic"]["vs_paper"].startswith("Agrees")  # failed, as the paper's
    assert report["basic"]["peak"] == pytest.approx(1.0)
    # transition / interpolation MSE: 0.04 / 0.01 = 4.00x, computed from the runs
    assert "ours 4.00x" in report["transition"]["vs_paper"]
    # hybrid: 16.25 s against the mean of 14 and 12 = 13 s -> 1.25x
    assert "ours 1.25x" in report["hybrid"]["vs_paper"]
    assert "slower, as in the paper" in report["hybrid"]["vs_paper"]


def test_basic_success_is_a_difference_from_the_paper(tmp_path):
    r = load_run(_run(tmp_path / "b", "basic", True, [1.0] * 10, [1.0] * 10, ["FOLLOW_LANE"] * 10))
    row = table_row(r)
    assert comparison_sentence(row, {"basic": row}).startswith("Differs")


def test_report_errors_name_the_folder(tmp_path):
    with pytest.raises(ReportError, match="summary.json: no such file"):
        write_report([tmp_path], tmp_path / "r.html")
    bad = _run(tmp_path / "bad", "basic", True, [1.0], [1.0], ["FOLLOW_LANE"])
    (bad / "summary.json").write_text("{not json")
    with pytest.raises(ReportError, match=r"bad/summary.json: not valid JSON"):
        write_report([bad], tmp_path / "r.html")


def test_report_escapes_run_values_and_shows_failures_and_route_requests(tmp_path):
    """Every value from a run folder is text (autoescape), a failed run and an incomplete CAN log
    are marked, the command centre's requests get their table, a missing picture says so."""
    beh = ["FOLLOW_LANE"] * 10
    bad = _run(tmp_path / "basic", "basic", False, [1.0] * 10, [1.0] * 10, beh)
    summary = json.loads((bad / "summary.json").read_text())
    summary.update(reason="<script>alert(1)</script>", bus="can0 & <b>x</b>",
                   capture={"complete": False, "frames": 12, "until_t": 1.5, "lost_at_t": 1.6, "detail": "killed"})
    (bad / "summary.json").write_text(json.dumps(summary))
    (bad / "route_requests.json").write_text(json.dumps({"requests": [
        {"t": 1.0, "request_id": 3, "goal": [1.5, 2.0], "result": "REJECTED", "reason": "GOAL_OFF_ROAD",
         "detail": "goal <off> the road"}]}))
    text = write_report([bad], tmp_path / "report.html").read_text()
    assert "<script>" not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "can0 &amp; &lt;b&gt;x&lt;/b&gt;" in text
    assert "<span class='fail'>FAILED</span>" in text
    assert "<span class='fail'>INCOMPLETE: 12 frames up to t=1.50 s; capture lost at t=1.60 s (killed)</span>" in text
    section = text[text.index("Route requests from the command centre"):].split("</table>")[0]
    assert "REJECTED GOAL_OFF_ROAD" in section and "(1.5, 2.0)" in section and "goal &lt;off&gt; the road" in section
    assert "<p class='missing'>(driven path: not in this run)</p>" in text  # no path.png in this folder


def test_the_report_shows_the_bench_timing_of_a_realtime_run_and_na_in_lockstep(tmp_path):
    beh = ["FOLLOW_LANE"] * 10
    rt = _run(tmp_path / "basic", "basic", False, [1.0] * 10, [1.0] * 10, beh)
    lock = _run(tmp_path / "interpolation", "interpolation", True, [1.0] * 10, [1.0] * 10, beh)
    summary = json.loads((rt / "summary.json").read_text())
    summary.update(clock="realtime", reason="bench overrun: a cycle started 150 ms late", timing={
        "applicable": True, "cycles": 400, "lateness_ms": {"p50": 0.01, "p99": 0.5, "max": 150.2},
        "late_cycles": 15, "missed_cycles": 14, "longest_stall_ms": 150.4, "overruns": 1,
        "run_delay_ms": {"total": 3.0, "max_per_cycle": 1.0}, "contract_kept": False,
        "shield": {"scheduling": "not permitted (SCHED_FIFO 20: loop: Operation not permitted)",
                   "memory": "locked (mlockall)", "gc": "frozen", "permitted": False}})
    (rt / "summary.json").write_text(json.dumps(summary))
    lock_summary = json.loads((lock / "summary.json").read_text())
    lock_summary["timing"] = {"applicable": False, "why": "lockstep: the plant waits for the ECU"}
    (lock / "summary.json").write_text(json.dumps(lock_summary))
    text = write_report([rt, lock], tmp_path / "report.html").read_text()
    assert ("<span class='fail'>lateness p99 0.50 / max 150.20 ms; 14 missed, 15 late of 400 cycles; longest stall "
            "150.4 ms; 1 overrun(s); unscheduled 3.0 ms; scheduling not permitted (SCHED_FIFO 20: loop: Operation "
            "not permitted); the bench BROKE its timing contract</span>") in text
    assert "n/a (lockstep)" in text
    assert "bench overrun: a cycle started 150 ms late" in text  # the result's reason
    runs = json.loads((tmp_path / "report.json").read_text())["runs"]
    assert runs["basic"]["timing_kept"] is False and runs["interpolation"]["timing"] == "n/a (lockstep)"


def _preset(root, basic_ok: bool, basic_departures: int, interp_target: float, hybrid_time: float) -> list:
    """A preset's five runs: Follow Lane -> Turn Right at row 50 (t = 1.0 s); basic enters it at
    2.0 m/s (its interface: <= 1.2 m/s), the others at 1.0 m/s."""
    n, beh = 100, ["FOLLOW_LANE"] * 50 + ["TURN_RIGHT"] * 50
    return [
        _run(root / "basic", "basic", basic_ok, [2.0] * n, [2.0] * 50 + [1.0] * 50, beh, 12.0, basic_departures, 0.08),
        _run(root / "transition", "transition", True, [1.0] * n, [1.2] * n, beh, 14.0),
        _run(root / "interpolation", "interpolation", True, [1.0] * n, [interp_target] * n, beh, 12.0),
        _run(root / "hybrid", "hybrid", True, [1.0] * n, [1.1] * n, beh, hybrid_time),
    ]


def test_the_combined_report_sets_presets_side_by_side_against_the_paper(tmp_path):
    robust = _preset(tmp_path / "robust", True, 0, 1.1, 16.25)  # basic clean; interpolation 0.01 < 0.04; hybrid slowest
    paper = _preset(tmp_path / "paper", False, 0, 1.3, 11.0)  # basic failed; interpolation 0.09 > 0.04; hybrid fastest
    out = write_combined_report({"robust": robust, "paper": paper}, tmp_path / "report.html")
    data = json.loads((tmp_path / "report.json").read_text())
    assert set(data["presets"]) == {"robust", "paper"} and data["paper"]["transition"]["mse"] == 14.9
    runs = data["presets"]["paper"]["runs"]
    assert runs["basic"]["result"] == "failed" and runs["basic"]["reason"] == "left the road"
    assert runs["transition"]["time_s"] == 14.0 and runs["transition"]["mse"] == pytest.approx(0.04)
    assert runs["transition"]["mse_after_launch"] is None  # never within 0.05 m/s of its command
    [switch] = runs["basic"]["switches"]
    assert (switch["from"], switch["to"], switch["speed"]) == ("FOLLOW_LANE", "TURN_RIGHT", 2.0)
    assert switch["verdict"] == "speed 2.000 > 1.2 m/s; |lateral offset| 0.080 > 0.06 m"
    assert switch["heading_error"] == 0.0 and switch["lateral_offset"] == 0.08 and switch["interface_ok"] is False
    claims = {p: {c["claim"].split(" ")[0] + " " + c["claim"].split(" ")[1]: c
                  for c in data["presets"][p]["vs_paper"]} for p in data["presets"]}
    # robust: basic clean although handed the turn at 2.0 m/s: differs, with the measured mechanism
    basic = claims["robust"]["basic fails"]
    assert basic["agrees"] is False
    assert "1 of 1 entries to a turn or crossing network outside its interface" in basic["text"]
    assert "the fastest 2.00 m/s into TURN_RIGHT (its interface: speed <= 1.20 m/s)" in basic["text"]
    assert "lateral peak up to 8.0 cm" in basic["text"]
    assert claims["robust"]["interpolation's speed"]["agrees"] is True
    hybrid = claims["robust"]["hybrid is"]
    assert hybrid["agrees"] is True and "1.25x their mean" in hybrid["text"]
    # paper: basic failed after the switch (agrees); interpolation's error above transition's (differs)
    assert claims["paper"]["basic fails"]["agrees"] is True
    assert "FOLLOW_LANE -> TURN_RIGHT at 1.00 s: entry 2.00 m/s" in claims["paper"]["basic fails"]["text"]
    mse = claims["paper"]["interpolation's speed"]
    assert mse["agrees"] is False and "0.44x" in mse["text"] and "the largest spikes" in mse["text"]
    assert claims["paper"]["hybrid is"]["agrees"] is False
    assert data["presets"]["paper"]["summary"].startswith("paper: agrees with the paper that basic fails")
    html = out.read_text()
    assert "robust</th>" in html and "paper</th>" in html and "success; mean squared error 14.9" in html
    assert "full-size" not in html and "1 m x 1 m mats" in html
    assert html.count("data:image/png;base64,") == 2  # the squared error of each preset


def test_the_report_command_makes_the_combined_report(tmp_path, capsys):
    robust = _preset(tmp_path / "robust", True, 0, 1.1, 16.25)
    _preset(tmp_path / "paper", True, 3, 1.1, 16.25)
    out = tmp_path / "both" / "report.html"
    # a preset by its run folders, or by the folder that holds them
    assert main(["report", "--preset", f"robust={','.join(map(str, robust))}", "--preset",
                 f"paper={tmp_path / 'paper'}", "-o", str(out)]) == 0
    data = json.loads((out.parent / "report.json").read_text())
    assert set(data["presets"]["paper"]["runs"]) == {"basic", "transition", "interpolation", "hybrid"}
    assert data["presets"]["paper"]["runs"]["basic"]["result"] == "success"  # reached, 3 lane departures


@pytest.mark.slow
@pytest.mark.parametrize("args, says", [
    (["--preset", "robust", "-o", "r.html"], "--preset 'robust': give NAME=DIR[,DIR...]"),
    (["--preset", "robust=nowhere", "-o", "r.html"], "--preset robust: nowhere: neither a run folder nor"),
    (["-o", "r.html"], "give run folders (one preset) or --preset"),
])
def test_bad_report_arguments_are_one_line_and_exit_2(tmp_path, args, says):
    proc = subprocess.run([sys.executable, "-m", "bench", "report", *args], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    assert says in lines[0], lines


@pytest.mark.parametrize("output, says", [
    ("", "not an empty path"),
    ("{tmp}", "not a folder"),
    ("{tmp}/a-file/report.html", "a-file"),  # its folder cannot be made: a file is in the way
])
def test_a_report_output_that_is_not_a_writable_file_is_one_line_and_writes_nothing(tmp_path, capsys, output,
                                                                                     says, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where an empty -o would have drawn them
    # an empty -o drew every figure into the current folder before failing; a folder failed after the figures
    run = _run(tmp_path / "runs" / "basic", "basic", True, [0.5, 1.0], [1.0, 1.0], ["FOLLOW_LANE"] * 2)
    (tmp_path / "a-file").write_text("x")
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["report", str(run), "-o", output.format(tmp=tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def _set(folder, **summary):
    data = json.loads((folder / "summary.json").read_text())
    data.update(summary)
    (folder / "summary.json").write_text(json.dumps(data))
    return folder


def test_one_report_refuses_a_strategy_twice_and_runs_of_other_presets_layouts_or_routes(tmp_path, capsys):
    """Two basic runs kept one row (the other dropped) with the header of the dropped one; runs of
    two presets were labelled with one and checked against each other."""
    beh = ["FOLLOW_LANE"] * 10
    a = _set(_run(tmp_path / "base" / "basic", "basic", True, [1.0] * 10, [1.0] * 10, beh), regime="robust")
    b = _set(_run(tmp_path / "int1" / "basic", "basic", True, [1.0] * 10, [1.0] * 10, beh), regime="robust",
             bus="udp_multicast")
    with pytest.raises(ReportError, match=rf"{a} and {b}: both are runs of basic; give one run folder per strategy"):
        write_report([a, b], tmp_path / "r.html")
    c = _set(_run(tmp_path / "int1" / "interpolation", "interpolation", True, [1.0] * 10, [1.0] * 10, beh),
             regime="paper")
    with pytest.raises(ReportError, match=r"runs of different presets \(regimes\) in one report: .*base/basic "
                                          r"\(robust\), .*int1/interpolation \(paper\)"):
        write_report([a, c], tmp_path / "r.html")
    for key, value, what in (("layout", "city", "layouts"), ("route", "r3", "routes")):
        _set(c, regime="robust", **{key: value})
        with pytest.raises(ReportError, match=f"runs of different {what} in one report"):
            write_report([a, c], tmp_path / "r.html")
        _set(c, layout="paper", route="default")
    assert main(["report", str(a), str(b), "-o", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "both are runs of basic" in err[0], err
    assert not (tmp_path / "r.html").exists()
    # one preset's runs on other buses: the header names each run's, not the first's
    _set(c, bus="udp_multicast")
    text = write_report([a, c], tmp_path / "r.html").read_text()
    assert "bus: test (basic); udp_multicast (interpolation)" in text


@pytest.mark.parametrize("reason", ["interrupted", "stopped: cannot write to series.csv: No space left on device",
                                    "bench overrun: a cycle started 150 ms late", "timeout",
                                    "actuator ECU lost (then left the road in the bench's failsafe stop)"])
def test_a_drive_the_bench_ended_makes_no_paper_claim_false(tmp_path, reason):
    """Ctrl-C during the hybrid drive made "hybrid is the slowest" false: it cannot tell."""
    runs = _preset(tmp_path, False, 0, 1.1, 16.25)
    _set(runs[3], success=False, reason=reason, time_to_destination=None)  # hybrid
    write_report(runs, tmp_path / "report.html")
    report = json.loads((tmp_path / "report.json").read_text())
    claims = {c["claim"]: c for c in report["vs_paper"]}
    hybrid = claims["hybrid is the slowest"]
    assert hybrid["agrees"] is None and f"hybrid did not finish its drive ({reason})" in hybrid["text"], hybrid
    assert report["runs"]["hybrid"]["vs_paper"].startswith("Cannot tell: the drive did not finish")
    assert claims["basic fails at or right after the Follow Lane -> turn switch"]["agrees"] is True  # a real failure

    for name in ("basic", "transition"):  # the other claims alike
        _set(tmp_path / name, success=False, reason=reason, time_to_destination=None)
    write_report(runs, tmp_path / "report.html")
    claims = {c["claim"]: c for c in json.loads((tmp_path / "report.json").read_text())["vs_paper"]}
    assert all(c["agrees"] is None for c in claims.values()), claims
    assert "transition did not finish its drive" in claims["transition and interpolation succeed"]["text"]
    assert "basic did not finish its drive" in claims["basic fails at or right after the Follow Lane -> turn "
                                                      "switch"]["text"]
    assert "transition did not finish its drive" in claims["interpolation's speed error is below transition's"]["text"]
    _set(tmp_path / "interpolation", success=False, reason="left the road", time_to_destination=None)
    write_report(runs, tmp_path / "report.html")  # a real failure of the pair still refutes "both succeed"
    claims = {c["claim"]: c for c in json.loads((tmp_path / "report.json").read_text())["vs_paper"]}
    assert claims["transition and interpolation succeed"]["agrees"] is False


def test_a_run_with_faults_injected_is_no_paper_result_and_the_report_shows_its_faults(tmp_path):
    """A run with faults injected (frames dropped, corrupted) is no run of the paper's experiment,
    whatever its outcome: its claims cannot tell, and the table shows the faults, the ECU's rejects
    and SAFE_STOPs (the report said nothing of them)."""
    runs = _preset(tmp_path, False, 0, 1.1, 16.25)
    _set(tmp_path / "transition", faults_inserted={"dropped": 12, "corrupted": 0}, ecu_rejects={"CRC_ERROR": 3},
         ecu_safe_stops=2)
    text = write_report(runs, tmp_path / "report.html").read_text()
    claims = {c["claim"]: c for c in json.loads((tmp_path / "report.json").read_text())["vs_paper"]}
    pair = claims["transition and interpolation succeed"]
    assert pair["agrees"] is None and "transition ran with faults injected: dropped 12" in pair["text"], pair
    assert claims["interpolation's speed error is below transition's"]["agrees"] is None
    assert "inserted dropped 12; ECU rejected 3 (CRC_ERROR 3); ECU SAFE_STOP 2x" in text
    row = json.loads((tmp_path / "report.json").read_text())["runs"]["transition"]
    assert row["vs_paper"].startswith("Cannot tell: the run had faults injected: dropped 12")


def test_an_expert_runs_report_names_the_expert_as_its_pilot(tmp_path):
    """It said "pilot: behaviour networks (?) chosen by the Behavior Selector"."""
    beh = ["FOLLOW_LANE"] * 10
    run = _set(_run(tmp_path / "expert", "", True, [1.0] * 10, [1.0] * 10, beh), pilot="expert")
    text = write_report([run], tmp_path / "report.html").read_text()
    assert "pilot: the expert driver (no networks, no Behavior Selector);" in text and "(?)" not in text


def test_a_route_without_a_turn_tests_no_finding_about_turns(tmp_path):
    """On a straight route (Follow Lane, then Stop) a clean basic run refuted "basic fails at the
    Follow Lane -> turn switch" with "no switch to a turn or crossing network: the turn networks hold
    a car handed over outside their interface", and hybrid, which had no Transition to drive,
    refuted "hybrid is the slowest"."""
    n, beh = 100, ["FOLLOW_LANE"] * 80 + ["STOP"] * 20
    runs = [_run(tmp_path / s, s, True, [1.0] * n, [1.0 + e] * n, beh, time_s)
            for s, e, time_s in (("basic", 0.0, 12.0), ("transition", 0.2, 12.0), ("interpolation", 0.1, 12.5),
                                 ("hybrid", 0.1, 12.5))]
    write_report(runs, tmp_path / "report.html")
    claims = {c["claim"]: c for c in json.loads((tmp_path / "report.json").read_text())["vs_paper"]}
    basic = claims["basic fails at or right after the Follow Lane -> turn switch"]
    assert basic["agrees"] is None and "its route has no turn or crossing" in basic["text"], basic
    assert "outside their interface" not in basic["text"]
    hybrid = claims["hybrid is the slowest"]
    assert hybrid["agrees"] is None and "its route has no turn or crossing" in hybrid["text"], hybrid


def test_a_clean_basic_whose_entries_kept_the_interface_does_not_say_they_broke_it(tmp_path):
    n, beh = 100, ["FOLLOW_LANE"] * 50 + ["TURN_RIGHT"] * 50
    runs = [_run(tmp_path / s, s, True, [1.0] * n, [1.0] * n, beh) for s in ("basic", "transition", "interpolation")]
    write_report(runs, tmp_path / "report.html")
    claims = {c["claim"]: c for c in json.loads((tmp_path / "report.json").read_text())["vs_paper"]}
    basic = claims["basic fails at or right after the Follow Lane -> turn switch"]
    assert basic["agrees"] is False and basic["text"].startswith("basic is clean here: 0 of 1 entries"), basic
    assert basic["text"].endswith("every entry was inside the network's interface")


@pytest.mark.parametrize("result", [5, "great"])
def test_a_summary_whose_result_is_not_an_outcome_is_one_error_naming_it(tmp_path, result):
    # it was a ValueError traceback ('5' is not a valid RunOutcome) from the report's table
    folder = _run(tmp_path / "basic", "basic", True, [1.0] * 5, [1.0] * 5, ["FOLLOW_LANE"] * 5)
    summary = json.loads((folder / "summary.json").read_text())
    (folder / "summary.json").write_text(json.dumps({**summary, "result": result}))
    with pytest.raises(ReportError, match=rf"summary.json: `result` must be one of clean, success, failed, got {result!r}"):
        load_run(folder)
