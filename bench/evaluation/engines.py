"""Engines: what executes the campaign planner's runs. The planner decides the runs; an engine
only runs them and hands each one's outcome back to the driver.

- `LocalEngine` (the default, nothing to install or start): worker processes of this machine
  (`--workers`, 0 = one after the other in this process); each run writes its run folder itself;
  a worker that dies loses its pool's runs in flight (rows `lost: ...`, retried), not the campaign.
- `RayEngine` (`--engine ray --address auto|HOST:PORT|ray://...`): every run a Ray task on an
  existing cluster. No shared filesystem is assumed: the task (`execute_remote`, a pure function
  of its run's configuration) runs in a private folder of its node and returns the run folder's
  files, compressed where that pays, and the driver writes them where the local engine would
  have (`unpack_files`). Ray retries a task whose worker or node was lost (`RAY_RETRIES`); a run
  that raises is a result row with its error, never a Ray retry.

Each run keeps its isolation on any node: its own bus, emulator and capture processes, on a run
id unique across nodes and drivers (`bench.bus.selection.new_run_id`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import socket
import sys
import tempfile
import threading
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Iterator

from bench.output import writing

from .environment import differences, digest, fingerprint, project_root

if TYPE_CHECKING:
    from .campaign import Task

RAY_RETRIES = 2  # Ray's retries of a task whose worker process or node died
COMPRESSED_SUFFIXES = (".log", ".asc", ".csv", ".json", ".xodr")  # text: zlib pays; PNG, BLF, MP4 do not


class EngineError(Exception):
    """The engine cannot start (no Ray, an unreachable address, a node with another bench): one line."""


@dataclass
class Outcome:
    """One run's result as an engine hands it back: the campaign's row, and the run folder's files
    when the run wrote them elsewhere (None: it wrote its folder in place)."""

    row: dict
    files: dict[str, tuple[bool, bytes]] | None = None  # relative name -> (zlib-compressed, bytes)
    node: str = ""


def host_name() -> str:
    """This host, and the Ray node of this worker where it is one (several nodes may share a host)."""
    ray = sys.modules.get("ray")  # a Ray worker has it; a local one need not import it (slow) to be told no
    if ray is not None and ray.is_initialized():
        return f"{socket.gethostname()}/{ray.get_runtime_context().get_node_id()[:8]}"
    return socket.gethostname()


# ----------------------------------------------------------------------------- the local engine


STOP_GRACE_S = 60.0  # after Ctrl-C, how long the runs in flight get to end their drives and write their results
_driver: int | None = None  # in a worker of the local engine's pool: its driver's pid (None: not a pool worker)
_stopped = False  # in a pool worker: Ctrl-C came (a run was interrupted) or the driver is gone: no run starts
_running = False  # in a pool worker: a run is under way


def _init_worker() -> None:
    global _driver
    _driver = os.getppid()
    signal.signal(signal.SIGINT, _on_sigint)
    threading.Thread(target=_watch_driver, daemon=True).start()
    _quiet_import("pybullet")


def _driver_gone() -> bool:
    return _driver is not None and os.getppid() != _driver


def _watch_driver() -> None:
    """A pool worker ends once its driver is gone (`kill -9`; the executor's workers hold their
    queue's writing end, so they waited for a next run for ever); a run under way ends first."""
    global _stopped
    while not _driver_gone():
        time.sleep(1.0)
    _stopped = True
    if not _running:
        os._exit(0)


def _quiet_import(module: str) -> None:
    """Import `module` with this process's stdout and stderr closed: PyBullet's banner (C stdio, at
    import) from every worker broke the driver's progress bar line."""
    import importlib

    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        importlib.import_module(module)
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def _on_sigint(signum, frame) -> None:
    """A pool worker's Ctrl-C between its runs: no traceback of the pool's loop, no further run."""
    global _stopped
    _stopped = True


def _local_run(task: "Task") -> tuple["Task", Outcome | None]:
    global _stopped, _running
    from .campaign import run_task

    if _stopped:  # Ctrl-C came, or the driver is gone: no run starts (None)
        return task, None
    if _driver is not None:  # in the run, Ctrl-C is the run's (it holds it to end its drive and write its results)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    _running = True
    try:
        row = run_task(task)
    finally:
        _running = False
        if _driver is not None:
            signal.signal(signal.SIGINT, _on_sigint)
    if _driver_gone():
        os._exit(0)  # no one takes the row
    _stopped = _stopped or (_driver is not None and row.get("error") == "interrupted")
    return task, Outcome(row, None, host_name())


def _end_pool(pool, running: dict) -> None:
    pool.shutdown(wait=not running, cancel_futures=True)
    if running:  # left early (a second Ctrl-C, the grace over): its runs are run again on resuming
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.terminate()


class LocalEngine:
    """Worker processes of this machine (spawned: a clean interpreter each, no inherited PyBullet
    state), one run each at a time; `workers` 0 runs one after the other in this process. A
    worker that dies (killed, out of memory) loses its pool's runs in flight: each is a row
    `lost: ...` (the runner retries it) and the rest go to a new pool. Once `stopping()` (the
    driver's Ctrl-C count) is nonzero no run starts, and the runs in flight, interrupted by the
    same Ctrl-C, end their drives and write their results (at most `STOP_GRACE_S`; a second
    Ctrl-C: the workers are terminated at once)."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def start(self, weights_folders: Iterable[str] = ()) -> None:
        pass

    def execute(self, tasks: list["Task"], stopping=lambda: 0) -> Iterator[tuple["Task", Outcome]]:
        if self.workers == 0:
            for task in tasks:
                if stopping():
                    return
                yield _local_run(task)
            return
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        from .campaign import error_row

        todo = list(reversed(tasks))
        asked = None
        while todo:  # a new pool after a worker died
            pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_init_worker, max_tasks_per_child=20)
            running: dict = {}
            broken = False
            try:
                while (todo and not broken) or running:
                    pressed = stopping()
                    asked = asked or (time.monotonic() if pressed else None)
                    if pressed > 1 or (asked is not None and time.monotonic() - asked > STOP_GRACE_S):
                        return
                    while todo and not (pressed or broken) and len(running) < self.workers:
                        task = todo.pop()
                        running[pool.submit(_local_run, task)] = task
                    if not running:
                        return
                    for future in wait(running, timeout=0.2, return_when=FIRST_COMPLETED).done:
                        task = running.pop(future)
                        try:
                            outcome = future.result()[1]
                        except BrokenProcessPool:
                            broken = True
                            outcome = Outcome(error_row(task, "lost: its worker process died"), None, host_name())
                        if outcome is not None:  # None: not started, Ctrl-C came first
                            yield task, outcome
            finally:
                _end_pool(pool, running)
            if stopping():
                return

    def close(self) -> None:
        pass


# ----------------------------------------------------------------------------- a run away from home


def payload(task: "Task", expected: str) -> dict:
    """What a remote task needs besides the code: the task, its layout file's text when the layout
    is a file of the driver's (a campaign's seeded layouts are), the driver's fingerprint digest."""
    path = Path(task.layout_file)
    text = path.read_text() if path.suffix in (".yaml", ".yml") and path.is_file() else None
    return {"task": task, "layout_text": text, "expected": expected}


@contextlib.contextmanager
def _cwd(path: Path) -> Iterator[None]:
    before = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(before)


def pack_files(folder: Path) -> dict[str, tuple[bool, bytes]]:
    files: dict[str, tuple[bool, bytes]] = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        data = path.read_bytes()
        squeeze = path.suffix in COMPRESSED_SUFFIXES
        files[str(path.relative_to(folder))] = (squeeze, zlib.compress(data, 6) if squeeze else data)
    return files


def unpack_files(files: dict[str, tuple[bool, bytes]], folder: Path) -> None:
    """A remote run's files into its run folder, as the run would have written them; a folder
    that cannot take one raises `OutputError` naming the file."""
    for name, (squeezed, data) in files.items():
        path = folder / name
        if Path(name).is_absolute() or ".." in Path(name).parts:
            raise ValueError(f"a remote run sent a file outside its run folder: {name!r}")
        with writing(path):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(zlib.decompress(data) if squeezed else data)


def files_size(files: dict[str, tuple[bool, bytes]] | None) -> int:
    return sum(len(data) for _, data in (files or {}).values())



_CHECKED: dict[str, list[str]] = {}  # per expected digest: this worker's differences (computed once)


def execute_remote(job: dict) -> dict:
    """One run on whichever node Ray chose: a pure function of its task. The run goes into a
    private folder of this node, with the layout file the driver sent, in this node's checkout
    (where `nets/weights/` is); config.json then names the driver's layout file and run folder,
    as the local engine's would; the folder's files go back to the driver."""
    from .campaign import error_row, run_task

    task = job["task"]
    expected = job["expected"]
    if expected["digest"] not in _CHECKED:
        mine = fingerprint(expected["print"].get("weights", {}))
        _CHECKED[expected["digest"]] = [] if digest(mine) == expected["digest"] else \
            differences(expected["print"], mine)
    if _CHECKED[expected["digest"]]:
        row = error_row(task, f"environment: {host_name()} differs from the driver: "
                              f"{'; '.join(_CHECKED[expected['digest']])}")
        return {"row": row, "files": {}, "node": host_name()}
    with tempfile.TemporaryDirectory(prefix="selector-bench-run-") as private, _cwd(project_root()):
        here = Path(private)
        local = dataclasses.replace(task, out=str(here / "run"))
        if job["layout_text"] is not None:
            layout_file = here / "layouts" / Path(task.layout_file).name
            layout_file.parent.mkdir(parents=True)
            layout_file.write_text(job["layout_text"])
            local = dataclasses.replace(local, layout_file=str(layout_file))
        row = run_task(local)
        row["out"] = task.out
        config = here / "run" / "config.json"
        if config.is_file():  # the run's record of where it was: the driver's names, not this node's
            from bench.drive.run_folder import write_json

            data = json.loads(config.read_text())
            data["run"].update({"out": task.out, "layout": task.layout_file})
            write_json(config, data)
        files = pack_files(here / "run") if (here / "run").is_dir() else {}
    return {"row": row, "files": files, "node": host_name()}


# ----------------------------------------------------------------------------- the Ray engine


def _check_address(address: str) -> None:
    """HOST:PORT reachable at all (a quick TCP connect), else one line before Ray's long retries."""
    if address in ("auto", "local") or address.startswith("ray://"):
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise EngineError(f"--address {address!r}: not auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise EngineError(f"--address {address}: no Ray cluster answers there ({exc.strerror or exc})") from None


class RayEngine:
    """Every run a Ray task on an existing cluster (`address`); at most `in_flight` runs submitted
    at a time (default twice the cluster's CPUs), so the driver holds a bounded number of results."""

    name = "ray"

    def __init__(self, address: str, in_flight: int | None = None) -> None:
        self.address = address
        self.in_flight = in_flight
        self.workers = 0
        self._expected: dict | None = None
        self._ray: Any = None

    def start(self, weights_folders: Iterable[str] = ()) -> None:
        """Join the cluster and check every node's bench against this one (once)."""
        if self._ray is not None:
            return
        try:
            import ray
        except ImportError as exc:
            raise EngineError(f"--engine ray: Ray cannot be imported here ({exc}); `make venv` installs it") from None
        _check_address(self.address)
        try:
            ray.init(address=self.address, log_to_driver=False, logging_level="ERROR", configure_logging=False)
        except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError, ImportError (ray://)
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise EngineError(f"--address {self.address}: cannot join a Ray cluster ({first})") from None
        self._ray = ray
        mine = fingerprint(weights_folders)
        self._expected = {"digest": digest(mine), "print": mine}
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        self.workers = int(sum(n.get("Resources", {}).get("CPU", 0) for n in nodes))
        try:
            self.check_nodes(nodes, mine)
        except EngineError:
            self.close()
            raise

    def check_nodes(self, nodes: list[dict], mine: dict) -> None:
        """Every alive node's fingerprint against the driver's: a differing node is refused (the
        campaign does not start) with what differs."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        probe = self._ray.remote(num_cpus=0, max_retries=1)(_node_fingerprint)
        refs = {probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
                .remote(list(mine["weights"])): n for n in nodes}
        for ref, node in refs.items():
            theirs = self._ray.get(ref, timeout=300)
            diff = differences(mine, theirs)
            if diff:
                raise EngineError(f"--engine ray: node {node.get('NodeManagerAddress')} "
                                  f"({node['NodeID'][:8]}) runs another bench than this driver: "
                                  f"{'; '.join(diff)}; `make venv` at the driver's commit there, or leave it out")

    def execute(self, tasks: list["Task"], stopping=lambda: 0) -> Iterator[tuple["Task", Outcome]]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False)(execute_remote)
        limit = self.in_flight or max(2, 2 * self.workers)
        todo = iter(tasks)
        pending: dict[Any, "Task"] = {}

        def fill() -> None:
            for task in todo:
                pending[remote.remote(payload(task, self._expected))] = task
                if len(pending) >= limit:
                    return

        fill()
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            if stopping():  # Ctrl-C: the driver leaves; the runs not home are run again on resuming
                return
            if not done:
                continue
            task = pending.pop(done[0])
            try:
                got = ray.get(done[0])
                outcome = Outcome(got["row"], got["files"], got["node"])
            except ray.exceptions.RayError as exc:  # lost after Ray's retries: a result row, retried by the runner
                from .campaign import error_row

                outcome = Outcome(error_row(task, f"lost: {type(exc).__name__} after {RAY_RETRIES} Ray retries"))
            fill()
            yield task, outcome

    def close(self) -> None:
        if self._ray is not None and self._ray.is_initialized():
            self._ray.shutdown()
        self._ray = None


def _node_fingerprint(weights_folders: list[str]) -> dict:
    with _cwd(project_root()):
        return fingerprint(weights_folders)


def make_engine(name: str, workers: int, address: str):
    if name == "local":
        return LocalEngine(workers)
    if name == "ray":
        return RayEngine(address)
    raise EngineError(f"--engine {name!r}: not local or ray")
