"""One run-folder reader and writer (issue 13): run writes through `RunFolder`, the campaign uses
the result it holds, report and re-drive read through it (one wording of a missing file)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from bench.drive.config import RunConfig
from bench.drive.metrics import Event, EventKind
from bench.drive.run_folder import CONFIG, SUMMARY, RunFolder, RunFolderError
from bench.evaluation.campaign import Arm, Task, run_task
from bench.evaluation.report import ReportError, load_run
from bench.evaluation.redrive import redrive
from bench.bus.can_log import ReplayError


def test_the_folder_writes_and_reads_its_files(tmp_path):
    folder = RunFolder(tmp_path / "run")
    folder.create()
    folder.write_config(RunConfig(strategy="basic"), plant={"control_hz": 100})
    folder.write_summary({"success": True, "strategy": "basic"})
    folder.write_events([Event(1.5, EventKind.DESTINATION, 2.0, "here")])
    assert folder.read_config()["run"]["strategy"] == "basic" and folder.read_config()["plant"] == {"control_hz": 100}
    assert folder.read_summary() == {"success": True, "strategy": "basic"}
    assert folder.read_events() == [Event(1.5, EventKind.DESTINATION, 2.0, "here").to_dict()]
    assert folder.read_route_requests() is None  # a run without the file
    with pytest.raises(ValueError, match="JSON compliant"):
        folder.write_summary({"x": math.nan})
    assert folder.read_summary()["success"] is True  # whole or not at all: the old one stands
    assert sorted(p.name for p in folder.path.iterdir()) == ["config.json", "events.json", "summary.json"]


def test_a_missing_or_broken_file_is_named(tmp_path):
    folder = RunFolder(tmp_path)
    with pytest.raises(RunFolderError) as caught:
        folder.read_summary()
    assert str(caught.value) == f"{tmp_path / SUMMARY}: no such file (not a run folder of `python -m bench run`?)"
    (tmp_path / CONFIG).write_text("{not json")
    with pytest.raises(RunFolderError, match=rf"^{tmp_path / CONFIG}: not valid JSON"):
        folder.read_config()


def test_a_file_given_as_the_run_folder_or_a_folder_as_its_json_is_no_json_error(tmp_path):
    # both said "not valid JSON: [Errno 20] Not a directory: ..." (or "[Errno 21] Is a directory")
    afile = tmp_path / "afile"
    afile.touch()
    with pytest.raises(RunFolderError) as caught:
        RunFolder(afile).read_config()
    assert str(caught.value) == f"{afile / CONFIG}: no such file (not a run folder of `python -m bench run`?)"
    (tmp_path / "run" / CONFIG).mkdir(parents=True)
    with pytest.raises(RunFolderError) as caught:
        RunFolder(tmp_path / "run").read_config()
    assert str(caught.value) == f"{tmp_path / 'run' / CONFIG}: cannot read it: Is a directory"


def test_report_and_redrive_name_a_missing_file_alike(tmp_path):
    expected = "{}: no such file (not a run folder of `python -m bench run`?)"
    with pytest.raises(ReportError) as report:
        load_run(tmp_path)
    assert str(report.value) == expected.format(tmp_path / SUMMARY)
    with pytest.raises(ReplayError) as replay:
        redrive(tmp_path)
    assert str(replay.value) == expected.format(tmp_path / CONFIG)


def test_the_campaign_takes_a_runs_summary_from_its_result(tmp_path, monkeypatch):
    """The row of a run comes from the result the worker holds, not from summary.json re-read."""
    read = Path.read_text

    def no_summary_reads(self, *args, **kwargs):
        if self.name == SUMMARY:
            raise AssertionError(f"{self} read back")
        return read(self, *args, **kwargs)

    monkeypatch.setattr(Path, "read_text", no_summary_reads)
    task = Task("loop", "loop", "default", Arm("expert", "basic", {"pilot": "expert"}), str(tmp_path / "run"),
                {"ecu": "inprocess", "time_limit": 60.0})
    row = run_task(task)
    assert row["error"] == "" and row["success"] is True, row
    on_disk = json.loads(read(tmp_path / "run" / SUMMARY))
    assert row["mean_squared_speed_error"] == on_disk["mean_squared_speed_error"]


def test_a_run_prepared_in_a_used_folder_removes_the_earlier_runs_files_and_nothing_else(tmp_path):
    """A network run's switches.json, a can.asc, an old map stayed beside a new expert run's files
    and were read with them (the report, the campaign tables)."""
    from bench.drive.run import prepare
    from bench.drive.run_folder import WRITTEN

    folder = tmp_path / "run"
    folder.mkdir()
    for name in (*WRITTEN, "city.xodr", ".summary.json.tmp"):
        (folder / name).write_text("an earlier run's\n")
    (folder / "notes.txt").write_text("the user's\n")
    prepare(RunConfig(layout="loop", out=str(folder)))
    assert sorted(p.name for p in folder.iterdir()) == sorted(["notes.txt", "loop.xodr", "route.json", "route.png"])
    assert (folder / "route.json").read_text() != "an earlier run's\n"


@pytest.mark.parametrize("config", [{"layout": "loop", "route": "nosuch"}, {"layout": "nosuch-layout"},
                                    {"layout": str(Path(__file__).parents[1] / "track_tiles/fixtures/islands.yaml"), "route": "across"}])
def test_a_run_refused_before_it_starts_keeps_the_earlier_runs_files(tmp_path, config):
    """An unknown route, a missing layout, an unreachable goal: the earlier run stays whole."""
    from bench.drive.run import prepare
    from bench.drive.run_folder import WRITTEN

    folder = tmp_path / "run"
    folder.mkdir()
    for name in (*WRITTEN, "paper.xodr"):
        (folder / name).write_text("an earlier run's\n")
    before = {p.name: p.read_text() for p in folder.iterdir()}
    with pytest.raises(Exception):
        prepare(RunConfig(out=str(folder), **config))
    assert {p.name: p.read_text() for p in folder.iterdir()} == before
