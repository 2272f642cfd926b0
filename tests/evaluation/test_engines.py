"""The campaign's engines in process: the remote path (a run in a private folder, its files sent
home) against the local engine, resuming, retries, the results store, the environment check,
the command line's bad input. The same on a real Ray cluster: test_engines_ray.py."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.evaluation import engines
from bench.evaluation.campaign import Arm, plan_tasks, run_campaign
from bench.evaluation.engines import LocalEngine, Outcome, execute_remote, pack_files, payload, unpack_files
from bench.evaluation.environment import differences, digest, fingerprint
from bench.evaluation.runner import retry_after, run_key
from tests.evaluation.engine_checks import same_campaign

BASE = {"ecu": "inprocess", "time_limit": 30.0}
REPO = Path(__file__).resolve().parents[2]
EXPERT = [Arm("expert", "basic", {"pilot": "expert"})]  # no networks: quick


class FakeRemoteEngine:
    """The Ray engine's task (`execute_remote`) and transport (a dict of bytes) without Ray: each
    run through `execute_remote`, its outcome as the driver gets it. `lose` names run folders
    whose first attempt is lost (as Ray reports a task lost after its retries)."""

    name = "fake"

    def __init__(self, lose: tuple[str, ...] = (), always_lose: tuple[str, ...] = ()) -> None:
        self.workers = 1
        self.ran: list[str] = []
        self.lose, self.always_lose = set(lose), set(always_lose)
        self.expected: dict | None = None

    def start(self, weights_folders=()) -> None:
        mine = fingerprint(weights_folders)
        self.expected = {"digest": digest(mine), "print": mine}

    def execute(self, tasks, stopping=lambda: 0):
        from bench.evaluation.campaign import error_row

        for task in tasks:
            self.ran.append(task.out)
            if task.out in self.lose or task.out in self.always_lose:
                self.lose.discard(task.out)
                yield task, Outcome(error_row(task, "lost: WorkerCrashedError after 2 Ray retries"))
                continue
            got = execute_remote(payload(task, self.expected))
            yield task, Outcome(got["row"], got["files"], got["node"])

    def close(self) -> None:
        pass


@pytest.mark.slow
def test_the_remote_path_gives_the_local_engines_campaign_and_resumes(tmp_path):
    a, b = tmp_path / "local", tmp_path / "remote"
    rows_a, _ = run_campaign(a, ["loop"], 2, EXPERT, BASE, workers=0, progress=False)
    fake = FakeRemoteEngine()
    rows_b, _ = run_campaign(b, ["loop"], 2, EXPERT, BASE, workers=0, progress=False, engine=fake)
    assert len(fake.ran) == 2 and all(r["error"] == "" for r in rows_a + rows_b)
    same_campaign(a, b)
    config = json.loads((b / "runs/loop/r0/expert/config.json").read_text())["run"]
    assert config["out"] == str(b / "runs/loop/r0/expert") and config["layout"] == str(b / "layouts/loop.yaml")

    again = FakeRemoteEngine()  # the same arguments again: nothing runs
    run_campaign(b, ["loop"], 2, EXPERT, BASE, workers=0, progress=False, engine=again)
    assert again.ran == []
    assert json.loads((b / "table.json").read_text())["resumed"] == 2
    same_campaign(a, b)

    shutil.rmtree(b / "runs/loop/r1")  # one missing: only it runs
    again = FakeRemoteEngine()
    run_campaign(b, ["loop"], 2, EXPERT, BASE, workers=0, progress=False, engine=again)
    assert again.ran == [str(b / "runs/loop/r1/expert")]

    changed = FakeRemoteEngine()  # another configuration is never a finished run
    run_campaign(b, ["loop"], 2, EXPERT, {**BASE, "time_limit": 29.0}, workers=0, progress=False, engine=changed)
    assert len(changed.ran) == 2


@pytest.mark.slow
def test_a_lost_run_is_retried_and_one_that_fails_twice_the_same_way_is_reported(tmp_path):
    tasks = plan_tasks(tmp_path, ["loop"], 2, EXPERT, BASE)
    r0, r1 = (t.out for t in tasks)
    fake = FakeRemoteEngine(lose=(r0,), always_lose=(r1,))
    rows, _ = run_campaign(tmp_path, ["loop"], 2, EXPERT, BASE, workers=0, progress=False, engine=fake)
    assert fake.ran.count(r0) == 2 and fake.ran.count(r1) == 2  # retried once, not forever
    by_out = {r["out"]: r for r in rows}
    assert by_out[r0]["error"] == "" and by_out[r0]["success"] is True
    assert by_out[r1]["error"] == "lost: WorkerCrashedError after 2 Ray retries (the same twice: not retried)"
    table = json.loads((tmp_path / "table.json").read_text())
    assert table["retried"] == 2 and table["errors"] == 1
    overall = [g for g in table["groups"] if g["layout"] == "all"][0]
    assert (overall["runs"], overall["errors"]) == (2, 1)


def test_retry_policy():
    assert retry_after(["boom"]) and not retry_after([""])
    assert not retry_after(["boom", "boom"])  # the same way twice: reported
    assert retry_after(["boom", "bang"]) and not retry_after(["boom", "bang", "pow"])
    assert not retry_after(["interrupted"])


def test_run_key_is_the_full_configuration_with_the_weights_content(tmp_path):
    weights = tmp_path / "w"
    shutil.copytree("nets/weights/robust", weights)
    arms = [Arm("basic", "basic")]
    one = plan_tasks(tmp_path / "a", ["paper@default"], 1, arms, {"weights": str(weights)})[0]
    elsewhere = plan_tasks(tmp_path / "b", ["paper@default"], 1, arms, {"weights": str(weights)})[0]
    assert run_key(one) == run_key(elsewhere)  # where it is written is not what it is
    longer = plan_tasks(tmp_path / "a", ["paper@default"], 1, arms, {"weights": str(weights), "time_limit": 91.0})[0]
    assert run_key(longer)[0] != run_key(one)[0]
    from bench.evaluation import environment

    shipped = run_key(plan_tasks(tmp_path / "c", ["paper@default"], 1, arms, {})[0])
    assert run_key(one) == shipped  # a copy of the shipped weights is the same weights
    manifest = weights / "manifest.json"
    manifest.write_text(manifest.read_text() + " ")  # other weights, under the same name
    environment.weights_hash.cache_clear()
    assert run_key(one)[0] != shipped[0] and run_key(one)[1] != shipped[1]


def test_files_travel_compressed_and_come_back_whole(tmp_path):
    run = tmp_path / "run"
    (run / "sub").mkdir(parents=True)
    (run / "can.log").write_text("(0.000000) vcan0 100#00\n" * 1000)
    (run / "speed.png").write_bytes(b"\x89PNG" + bytes(range(256)))
    (run / "sub" / "x.json").write_text("{}\n")
    files = pack_files(run)
    assert files["can.log"][0] and len(files["can.log"][1]) < 1000  # the CAN log compressed
    assert files["speed.png"] == (False, (run / "speed.png").read_bytes())
    unpack_files(files, tmp_path / "home")
    assert all((tmp_path / "home" / n).read_bytes() == (run / n).read_bytes() for n in files)
    with pytest.raises(ValueError, match="outside its run folder"):
        unpack_files({"../evil": (False, b"")}, tmp_path / "home")


def test_a_worker_with_another_bench_refuses_the_run(tmp_path):
    task = plan_tasks(tmp_path, ["paper@default"], 1, EXPERT, BASE)[0]
    mine = fingerprint(["nets/weights/robust"])
    other = {**mine, "packages": {**mine["packages"], "torch": "0.0.1"}}
    engines._CHECKED.clear()
    got = execute_remote(payload(task, {"digest": digest(other), "print": other}))
    assert got["files"] == {} and got["row"]["error"].startswith("environment: ")
    assert "torch " + str(mine["packages"]["torch"]) + " (driver 0.0.1)" in got["row"]["error"]
    assert differences(mine, mine) == []
    assert differences(mine, {**mine, "code": "f" * 64}) == [
        f"bench code ffffffffffff at commit {str(mine['commit'])[:12] if mine['commit'] else 'none'} "
        f"(driver {mine['code'][:12]} at {str(mine['commit'])[:12] if mine['commit'] else 'none'})"]


def test_the_ray_engine_refuses_a_node_with_another_bench():
    """check_nodes with Ray's calls stood in for: the node's fingerprint differs in its weights."""
    mine = fingerprint(["nets/weights/robust"])
    theirs = {**mine, "weights": {"nets/weights/robust": "0" * 64}}

    class Remote:
        def options(self, **_):
            return self

        def remote(self, *_):
            return "ref"

    class FakeRay:
        def remote(self, **_):
            return lambda fn: Remote()

        def get(self, ref, timeout=None):
            return theirs

    engine = engines.RayEngine("127.0.0.1:1")
    engine._ray = FakeRay()
    with pytest.raises(engines.EngineError, match=r"node 10\.0\.0\.7 \(abcdef01\) runs another bench than this "
                                                  r"driver: weights nets/weights/robust 000000000000"):
        engine.check_nodes([{"NodeID": "abcdef01" * 7, "NodeManagerAddress": "10.0.0.7"}], mine)


def test_the_store_reads_with_pandas_and_duckdb_and_compares(tmp_path):
    pytest.importorskip("pandas")
    duckdb = pytest.importorskip("duckdb")
    from bench.evaluation.store import ResultsStore, current_runs, read_series

    store = ResultsStore(tmp_path, flush_s=1e9, flush_runs=2)
    store.write_plan([{"run_hash": h, "layout": "l", "route": "r0", "arm": a} for h, a in (("h1", "basic"), ("h2", "x"))])
    folder = tmp_path / "runs" / "one"
    folder.mkdir(parents=True)
    (folder / "series.csv").write_text("t,speed,behavior,speed_limit\n0.0,0.5,FOLLOW_LANE,nan\n0.02,0.6,TURN_LEFT,nan\n")
    (folder / "summary.json").write_text(json.dumps({"success": True, "capture": None}))
    (folder / "config.json").write_text(json.dumps({"run": {"time_limit": 30.0, "strategy": "basic",
                                                            "bus_kwargs": {"a": 1}}}))
    row = {"layout": "l", "route": "r0", "arm": "basic", "strategy": "basic", "success": True, "clean": True,
           "result": "clean", "mean_squared_speed_error": 0.25, "switches": 3, "error": "", "out": str(folder)}
    assert store.add(row, folder, {"run_hash": "h1", "attempt": 1}) is False  # one pending, not yet written
    assert store.add({**row, "arm": "x", "error": "boom"}, folder, {"run_hash": "h2", "attempt": 2}) is True
    runs = current_runs(tmp_path)
    assert [(r["run_hash"], r["config_time_limit"], r["config_bus_kwargs"]) for r in runs] == [
        ("h1", 30.0, '{"a": 1}'), ("h2", 30.0, '{"a": 1}')]
    import pandas as pd

    frame = pd.read_parquet(tmp_path / "results" / "runs")
    assert list(frame.sort_values("run_hash")["mean_squared_speed_error"]) == [0.25, 0.25]
    got = duckdb.sql(f"SELECT arm, switches FROM read_parquet('{tmp_path}/results/runs/*.parquet') "
                     f"ORDER BY arm").fetchall()
    assert got == [("basic", 3), ("x", 3)]
    series = read_series(tmp_path, "h1")
    assert series.column_names == ["t", "speed", "behavior", "speed_limit"] and series.num_rows == 2
    assert read_series(tmp_path, "h2").num_rows == 0  # an errored run has no series in the store


@pytest.mark.slow
def test_compare_two_campaigns_from_the_command_line(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_campaign(a, ["loop"], 2, EXPERT, BASE, workers=0, progress=False)
    run_campaign(b, ["loop"], 2, EXPERT, {**BASE, "time_limit": 3.0}, workers=0, progress=False)  # too short: fails
    got = subprocess.run([sys.executable, "-m", "bench", "eval", "compare", str(a), str(b)], capture_output=True,
                         text=True)
    assert got.returncode == 0, got.stderr
    assert "| expert | all | 2 -> 2 | 100 % -> 0 % |" in got.stdout
    assert "2 runs in both, 0 only in the old, 0 only in the new; 2 changed their result" in got.stdout
    assert "loop/r0/expert: " in got.stdout


@pytest.mark.parametrize("args, says", [
    (["eval", "--engine", "spark"], "argument --engine: invalid choice: 'spark'"),
    (["eval", "--engine", "ray", "--address", "127.0.0.1:1", "--layouts", "loop", "--routes", "1"],
     "eval: --address 127.0.0.1:1: no Ray cluster answers there"),
    (["eval", "--engine", "ray", "--address", "nowhere", "--layouts", "loop", "--routes", "1"],
     "eval: --address 'nowhere': not auto, HOST:PORT or ray://HOST:PORT"),
    (["eval", "compare", "no-such-a", "no-such-b"], "eval compare: no-such-a/table.json: no such file"),
])
def test_bad_engine_input_is_one_line_and_exit_2(tmp_path, args, says):
    if "--engine" in args and "ray" in args:
        args = [*args, "--out", str(tmp_path / "out")]
    got = subprocess.run([sys.executable, "-m", "bench", *args], capture_output=True, text=True, cwd=Path.cwd())
    assert got.returncode == 2, got
    lines = got.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in got.stderr, got.stderr


def test_local_engine_is_the_default_process_pool():
    assert LocalEngine(2).workers == 2 and engines.make_engine("local", 3, "auto").workers == 3
    assert isinstance(engines.make_engine("ray", 3, "auto"), engines.RayEngine)


def test_run_key_reads_a_rewritten_layout_file_again(tmp_path):
    """A campaign rewrites its layouts/ files; a second campaign in the same process, with another
    seed, got the first one's layout hash from a cache by path, and would resume its runs."""
    arms = [Arm("basic", "basic")]
    first = plan_tasks(tmp_path / "c", ["loop"], 1, arms, {}, seed=1)[0]
    key = run_key(first)[0]
    second = plan_tasks(tmp_path / "c", ["loop"], 1, arms, {}, seed=2)[0]
    assert second.layout_file == first.layout_file and run_key(second)[0] != key


EVAL_3_RUNS = ["--layouts", "loop", "--routes", "3", "--strategies", "basic", "--workers", "2", "--ecu", "inprocess",
               "--figures", "none"]


def _eval_driving(out: Path, rows: int, **popen) -> subprocess.Popen:
    """A 3-run campaign into `out` in a session of its own, returned once a run has driven `rows`
    rows (the moment to interrupt or kill it)."""

    proc = subprocess.Popen([sys.executable, "-m", "bench", "eval", *EVAL_3_RUNS, "--out", str(out)], cwd=REPO,
                            start_new_session=True, **popen)
    deadline = time.monotonic() + 120
    while not any(p.read_text().count("\n") > rows for p in out.glob("runs/*/*/*/series.csv")):
        if time.monotonic() > deadline or proc.poll() is not None:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            raise AssertionError("no run started driving")
        time.sleep(0.02)
    return proc


@pytest.mark.slow
def test_ctrl_c_lets_the_runs_in_flight_write_their_results_and_resuming_finishes_the_rest(tmp_path):
    # the pool was terminated at once: a run interrupted mid-drive lost its summary.json and events
    from bench.evaluation.store import current_runs

    out = tmp_path / "eval"
    proc = _eval_driving(out, 50, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err, err
    driven = list(out.glob("runs/*/*/*/series.csv"))
    assert driven and all((p.parent / "summary.json").is_file() for p in driven), [str(p) for p in driven]
    reasons = [json.loads((p.parent / "summary.json").read_text())["reason"] for p in driven]
    assert "interrupted" in reasons, reasons
    again = subprocess.run([sys.executable, "-m", "bench", "eval", *EVAL_3_RUNS, "--out", str(out)], cwd=REPO,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    rows = current_runs(out, ("route", "error"))
    assert sorted(r["route"] for r in rows) == ["r0", "r1", "r2"] and not any(r["error"] for r in rows)


@pytest.mark.slow
def test_a_worker_killed_mid_run_loses_only_its_pools_runs_which_are_run_again(tmp_path):
    # multiprocessing.Pool never returned the killed worker's run: the campaign hung for ever
    from bench.evaluation.store import current_runs

    out = tmp_path / "eval"
    proc = _eval_driving(out, 20, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        kids = [int(d) for d in os.listdir("/proc") if d.isdigit() and _parent(d) == proc.pid]
        workers = [k for k in kids if b"spawn_main" in _cmdline(k) and b"resource_tracker" not in _cmdline(k)]
        os.kill(workers[0], signal.SIGKILL)
        stdout, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0 and "Traceback" not in err, err[-2000:]
    assert "retries" in stdout and "(0 retries)" not in stdout, stdout
    rows = current_runs(out, ("route", "error"))
    assert sorted(r["route"] for r in rows) == ["r0", "r1", "r2"] and not any(r["error"] for r in rows)


def _parent(pid: str) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def _cmdline(pid: int) -> bytes:
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return f.read()


def test_the_fingerprint_takes_a_weights_folder_as_a_path_or_text():
    # `eval --engine ray` passed a Path: json.dumps of its keys was a TypeError traceback before any run
    folder = REPO / "nets" / "weights" / "robust"
    assert digest(fingerprint([folder])) == digest(fingerprint([str(folder)]))


@pytest.mark.slow
def test_the_progress_bar_is_drawn_once_from_the_start_and_no_worker_banner_breaks_it(tmp_path):
    # it was drawn at 0/1 twice (made, then reset after the scan of the run folders), and every
    # worker's PyBullet banner ("pybullet build time: ...") cut into its line
    proc = subprocess.run([sys.executable, "-m", "bench", "eval", "--layouts", "loop", "--routes", "1", "--strategies",
                           "basic", "--workers", "1", "--ecu", "inprocess", "--figures", "none", "--out",
                           str(tmp_path / "eval")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "pybullet build time" not in proc.stderr + proc.stdout, proc.stderr
    assert proc.stderr.count("0/1 [") == 1, proc.stderr


@pytest.mark.slow
def test_the_workers_of_a_killed_driver_end_once_their_run_is_written(tmp_path):
    # the executor's workers hold their own queue's writing end: with the driver killed they waited for ever
    out = tmp_path / "eval"
    proc = _eval_driving(out, 20, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 90
        while (left := _in_group(proc.pid)) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not left, f"processes of the killed campaign left: {left}"
    finally:
        for pid in _in_group(proc.pid):
            os.kill(pid, signal.SIGKILL)


def _in_group(pgid: int) -> list[int]:
    pids = []
    for d in os.listdir("/proc"):
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            pids.append(int(d))
    return pids
