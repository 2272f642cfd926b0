"""The results store's folder: one writer at a time, a damaged file named in one line, runs
compared only when they drove the same route."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.evaluation.campaign import Arm, plan_tasks, run_campaign, write_tables
from bench.evaluation.runner import route_keys
from bench.evaluation.store import ResultsStore, current_runs, hold_folder
from selector.config_checks import ConfigError

REPO = Path(__file__).resolve().parents[2]
EXPERT = [Arm("expert", "basic", {"pilot": "expert"})]
BASE = {"ecu": "inprocess", "time_limit": 30.0}
HOLD = "import sys, time\nfrom bench.evaluation.store import hold_folder\n" \
       "with hold_folder(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(120)\n"


def _eval(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", "eval", *args], capture_output=True, text=True,
                          timeout=120, cwd=REPO)


def _one_line(done: subprocess.CompletedProcess, says: str) -> None:
    assert done.returncode == 2, done
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in done.stderr, done.stderr


def test_a_second_campaign_on_a_busy_folder_is_refused_and_a_killed_one_frees_it(tmp_path):
    out = tmp_path / "c"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=rf"--out {out}: another campaign \(pid {holder.pid}\) is writing"):
            run_campaign(out, ["loop"], 2, EXPERT, BASE, workers=0, progress=False)
        assert not (out / "layouts").exists()  # refused before the plan rewrote the other's layout files
        campaign = _eval("--out", str(out), "--layouts", "loop", "--routes", "1", "--strategies", "basic",
                         "--ecu", "inprocess", "--workers", "1")
        _one_line(campaign, "another campaign")
        assert campaign.stdout == ""  # refused before the campaign's header, its engine, any run
        _one_line(_eval("--regime-map", "--out", str(out), "--presets", "paper", "--braking", "3",
                        "--turn-distances", "0.6", "--strategies", "basic", "--layouts", "loop", "--routes", "1",
                        "--ecu", "inprocess", "--workers", "1"), "another campaign")
        assert not (out / "runs").exists()
    finally:
        holder.kill()  # SIGKILL: no cleanup of its own; the kernel drops its flock
        holder.wait()
    with hold_folder(out):  # free again
        with hold_folder(out):  # and reentrant within this process (the command line, then run_campaign)
            pass


def _store(out: Path, route_key: str = "k0") -> None:
    """A store of one finished run (and its table.json)."""
    store = ResultsStore(out)
    store.write_plan([{"run_hash": "h1", "layout": "loop", "route": "r0", "arm": "basic", "route_key": route_key}])
    folder = out / "runs" / "r0"
    folder.mkdir(parents=True)
    (folder / "series.csv").write_text("t,speed\n0.0,0.5\n")
    store.add({"layout": "loop", "route": "r0", "arm": "basic", "strategy": "basic", "success": True,
               "result": "clean", "error": ""}, folder, {"run_hash": "h1"})
    store.flush()
    write_tables(out, {})


def test_a_damaged_store_is_one_line_naming_the_file(tmp_path):
    good, bad = tmp_path / "good", tmp_path / "bad"
    _store(good)
    _store(bad)
    [part] = (bad / "results" / "runs").glob("*.parquet")
    part.write_bytes(part.read_bytes()[:100])  # truncated
    with pytest.raises(ConfigError, match=rf"{part}: damaged results store file \(.*magic bytes"):
        ResultsStore(bad).stored_hashes()  # what a resumed campaign reads first
    with pytest.raises(ConfigError, match=rf"{part}: damaged"):
        current_runs(bad)
    _one_line(_eval("compare", str(bad), str(good)), f"{part}: damaged results store file")
    # a resumed campaign on it: one line before any run, not pyarrow's traceback
    _one_line(_eval("--out", str(bad), "--layouts", "loop", "--routes", "1", "--strategies", "basic", "--ecu",
                    "inprocess", "--workers", "0", "--time-limit", "5"), f"{part}: damaged results store file")
    assert not (bad / "runs" / "loop").exists()

    plan = tmp_path / "plan"
    _store(plan)
    (plan / "results" / "plan.parquet").write_bytes(b"garbage\n")
    _one_line(_eval("compare", str(plan), str(good)), f"{plan / 'results' / 'plan.parquet'}: damaged")

    table = tmp_path / "table"
    _store(table)
    for text in ('{"groups": 5}', "[1]", '{"groups": [{"arm": "basic", "layout": "loop", "runs": "x"}]}'):
        (table / "table.json").write_text(text)
        _one_line(_eval("compare", str(table), str(good)), f"{table / 'table.json'}: not a campaign's table")


def test_compare_pairs_runs_only_when_they_drove_the_same_route(tmp_path):
    arms = [Arm("basic", "basic")]
    seed0 = route_keys(plan_tasks(tmp_path / "a", ["loop", "paper@default"], 2, arms, {}, seed=0))
    again = route_keys(plan_tasks(tmp_path / "b", ["loop", "paper@default"], 2, arms, {}, seed=0))
    seed1 = route_keys(plan_tasks(tmp_path / "c", ["loop", "paper@default"], 2, arms, {}, seed=1))
    assert list(seed0.values()) == list(again.values())  # the same routes, wherever the campaign is
    # loop r0, r1 of another seed: other routes; the paper's own route: the same
    assert [a == b for a, b in zip(seed0.values(), seed1.values())] == [False, False, True]

    old, new, same = tmp_path / "old", tmp_path / "new", tmp_path / "same"
    _store(old, "k0")
    _store(new, "k1")  # the same names (loop/r0/basic), another route: another --seed
    _store(same, "k0")
    done = subprocess.run([sys.executable, "-m", "bench", "eval", "compare", str(old), str(new)], capture_output=True,
                          text=True, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert "0 runs in both, 0 only in the old, 0 only in the new; 0 changed their result" in done.stdout
    assert "1 runs of the same layout, route name and arm drove another route" in done.stdout
    done = subprocess.run([sys.executable, "-m", "bench", "eval", "compare", str(old), str(same)],
                          capture_output=True, text=True, cwd=REPO)
    assert "1 runs in both" in done.stdout and "another route" not in done.stdout, done.stdout


@pytest.mark.slow
def test_a_fully_resumed_campaign_shows_its_runs_done(tmp_path, capsys):
    run_campaign(tmp_path, ["loop"], 2, EXPERT, BASE, workers=0, progress=False)
    capsys.readouterr()
    run_campaign(tmp_path, ["loop"], 2, EXPERT, BASE, workers=0, progress=True)
    bar = capsys.readouterr().err.split("\r")[-1]
    assert "2/2" in bar and "resumed=2" in bar, bar
    assert json.loads((tmp_path / "table.json").read_text())["resumed"] == 2


def test_ctrl_c_while_a_series_is_read_is_held_not_an_arrow_error(tmp_path):
    # pyarrow's read_csv cancels itself on SIGINT (ArrowCancelled: a traceback, exit 1) even where
    # the campaign holds Ctrl-C to write what ran
    import os
    import signal
    import threading

    from bench.evaluation.store import _series_table
    from bench.output import HeldCtrlC

    path = tmp_path / "series.csv"
    path.write_text("t,speed,offset\n" + "".join(f"{i * 0.01:.2f},{i % 7 * 0.3:.3f},{i % 5 * 0.01:.3f}\n"
                                                 for i in range(400_000)))
    done = threading.Event()

    def press() -> None:
        while not done.is_set():
            os.kill(os.getpid(), signal.SIGINT)
            done.wait(0.002)

    with HeldCtrlC() as ctrl_c:
        presser = threading.Thread(target=press)
        presser.start()
        try:
            for _ in range(5):
                assert _series_table("h", path).num_rows == 400_000
        finally:
            done.set()
            presser.join()
    assert ctrl_c.pressed > 0
