"""Child processes of a run (actuator emulator, capture): started, waited for, always ended.

A child prints one line starting with its ready prefix once it listens on the bus, and a last
line with its totals when it ends. It ignores SIGINT (a Ctrl-C in the terminal reaches the whole
process group; the bench decides the order of shutdown), ends cleanly on SIGTERM, and ends by
itself when its parent dies (it polls the parent's pid), so no process outlives a run, even a
`kill -9` of the bench.
"""

from __future__ import annotations

import collections
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

#: the folder holding the `bench` package: first on a child's PYTHONPATH, so a child runs the same
#: code as its parent (a source tree, an editable or an installed package alike)
SOURCE_ROOT = Path(__file__).resolve().parents[2]


def child_environment() -> dict[str, str]:
    """The environment of a child process: ours, SOURCE_ROOT first on PYTHONPATH, unbuffered."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SOURCE_ROOT), env.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class ChildError(RuntimeError):
    pass


def parent_alive(parent_pid: int) -> bool:
    """True while `parent_pid` is still our parent (after its death we are re-parented)."""
    return os.getppid() == parent_pid


class ChildProcess:
    """A running `python -m MODULE ...` of this repository; `stop()` ends it cleanly.

    `error`: the exception raised when it does not get ready (a subclass of ChildError)."""

    error: type[ChildError] = ChildError

    def __init__(self, name: str, module: str, args: list[str], ready_prefix: str, ready_timeout: float = 15.0,
                 *, wait: bool = True):
        """Started, and (`wait`) returned once it printed its ready line; with `wait=False` the
        caller calls `wait_ready()` (to start several children at once: each takes a few hundred
        milliseconds to import and open its bus)."""
        self.name = name
        self.ready_prefix = ready_prefix
        self.ready_line = ""
        cmd = [sys.executable, "-m", module, "--parent-pid", str(os.getpid()), *args]
        self.popen = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True, env=child_environment())
        self.stdout: list[str] = []
        self._stderr: collections.deque[str] = collections.deque(maxlen=200)
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._readers = [threading.Thread(target=self._read, args=(self.popen.stdout, True), daemon=True),
                         threading.Thread(target=self._read, args=(self.popen.stderr, False), daemon=True)]
        for reader in self._readers:
            reader.start()
        self._ready_timeout = ready_timeout
        self._terminated = False  # SIGTERM sent
        if wait:
            self.wait_ready()

    def wait_ready(self) -> None:
        """Until its ready line (the `error` if it ends or times out first: then it is killed)."""
        if self.ready_line:
            return
        try:
            self._wait_ready(self._ready_timeout)
        except BaseException:
            self.kill()
            raise

    def _read(self, stream, is_stdout: bool) -> None:
        for line in stream:
            line = line.rstrip("\n")
            (self.stdout.append if is_stdout else self._stderr.append)(line)
            if is_stdout:
                self._lines.put(line)
        if is_stdout:
            self._lines.put(None)

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def stderr_text(self) -> str:
        return "\n".join(self._stderr)

    def running(self) -> bool:
        return self.popen.poll() is None

    def _wait_ready(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise self.error(f"{self.name} not ready within {timeout:.0f} s: {self.stderr_text[-2000:]}")
            try:
                line = self._lines.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                rc = self.popen.wait(timeout=5)
                for reader in self._readers:
                    reader.join(timeout=2)
                raise self.error(f"{self.name} exited ({rc}) before it was ready: {self.stderr_text[-2000:]}")
            if line.startswith(self.ready_prefix):
                self.ready_line = line
                return

    def terminate(self) -> None:
        """SIGTERM without waiting (to stop several children at once; `stop()` then waits). Sent
        once: one asks for the clean end, and a child must not be hurried out of it."""
        if self.running() and not self._terminated:
            self.popen.send_signal(signal.SIGTERM)
            self._terminated = True

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM (unless `terminate` sent it), wait for the clean exit (SIGKILL after `timeout`);
        the exit code."""
        if self.running():
            self.terminate()
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=5)
        for reader in self._readers:
            reader.join(timeout=2)
        return self.popen.returncode

    def kill(self) -> None:
        if self.running():
            self.popen.kill()
        try:
            self.popen.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass

    def __enter__(self) -> ChildProcess:
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.stop()
        except Exception:
            self.kill()
