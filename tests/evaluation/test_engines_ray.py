"""The campaign on a real two-node Ray cluster of this machine (a head and a second node, separate
`ray start` processes, one CPU each): the same table and run folders as the local engine, and a
campaign that loses its worker node midway still completes, and a rerun runs nothing."""

from __future__ import annotations

import json
import threading
import time

import pytest

from bench.evaluation.campaign import Arm, default_arms, run_campaign
from bench.evaluation.engines import RayEngine
from tests.evaluation.engine_checks import same_campaign

pytestmark = pytest.mark.slow

BASE = {"ecu": "inprocess", "time_limit": 30.0}


@pytest.fixture
def cluster():
    ray = pytest.importorskip("ray", reason="ray is not installed (make venv installs it)")
    from bench.benchmarks.ray_cluster import RayCluster

    reason = ""
    for _ in range(2):  # twice: a free port it picked may be taken by the time its node binds it
        c = RayCluster()
        try:
            c.start_head()
            c.worker = c.add_node()
            ray.init(address=c.address, log_to_driver=False, logging_level="ERROR")
            c.wait_for_nodes(2)
            ray.shutdown()
            break
        except (RuntimeError, OSError) as exc:
            reason = str(exc).splitlines()[0]
            if ray.is_initialized():
                ray.shutdown()
            c.stop()
    else:
        pytest.skip(f"a Ray cluster cannot start on this machine: {reason}")
    try:
        yield c
    finally:
        if ray.is_initialized():
            ray.shutdown()
        c.stop()


def test_a_campaign_on_ray_equals_the_local_engines(cluster, tmp_path):
    arms = default_arms(["basic", "interpolation"])
    a, b = tmp_path / "local", tmp_path / "ray"
    run_campaign(a, ["loop"], 2, arms, BASE, workers=2, progress=False)
    engine = RayEngine(cluster.address)
    rows, _ = run_campaign(b, ["loop"], 2, arms, BASE, workers=2, progress=False, engine=engine)
    assert len(rows) == 4 and all(r["error"] == "" for r in rows), rows
    same_campaign(a, b)
    marks = [json.loads(p.read_text()) for p in sorted((b / "runs").rglob("campaign_run.json"))]
    assert {m["engine"] for m in marks} == {"ray"} and all(m["bytes_sent"] > 0 for m in marks)
    assert len({m["node"] for m in marks}) == 2  # both nodes ran some


def test_a_lost_worker_node_is_survived_and_a_rerun_runs_nothing(cluster, tmp_path):
    arms = [Arm("expert", "basic", {"pilot": "expert"})]
    killed = threading.Event()

    def kill_when_running() -> None:  # the worker node dies once the first run has come home
        end = time.monotonic() + 300
        while time.monotonic() < end and not any((tmp_path / "runs").rglob("campaign_run.json")):
            time.sleep(0.2)
        cluster.kill_node(cluster.worker)
        killed.set()

    killer = threading.Thread(target=kill_when_running, daemon=True)
    killer.start()
    rows, _ = run_campaign(tmp_path, ["loop"], 6, arms, BASE, workers=2, progress=False,
                           engine=RayEngine(cluster.address))
    killer.join(timeout=60)
    assert killed.is_set()
    assert len(rows) == 6 and all(r["error"] == "" for r in rows), rows
    table = json.loads((tmp_path / "table.json").read_text())
    assert table["ran"] == 6 and table["runs"] == 6

    again = RayEngine(cluster.address)
    rows, _ = run_campaign(tmp_path, ["loop"], 6, arms, BASE, workers=2, progress=False, engine=again)
    table = json.loads((tmp_path / "table.json").read_text())
    assert (table["resumed"], table["ran"], len(rows)) == (6, 0, 6)
