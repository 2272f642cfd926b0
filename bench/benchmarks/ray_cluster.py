"""A real Ray cluster of separate `ray start` processes on this machine, for the engine's tests and
benchmark: a head and worker nodes, each with its own CPUs, all on this machine (Ray names its
nodes by the machine's own interface address: the traffic stays on the host), stopped
by their own process (`ray start --block` tears down what it started when it gets SIGTERM; never
`ray stop`, which ends every Ray process of the machine)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RAY = str(Path(sys.executable).with_name("ray"))
ROOT = Path(__file__).resolve().parents[2]  # the checkout: where the nodes start (their workers' folder)


def _cause(log: str) -> str:
    """The line of a `ray start` log that says why it failed (its last error line), else its last line."""
    lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
    errors = [ln for ln in lines if re.search(r"error|exception|failed|address already in use", ln, re.I)]
    return (errors or lines or ["(empty log)"])[-1][:300]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RayCluster:
    def __init__(self) -> None:
        # Ray's socket paths must stay under ~100 characters: a short folder of its own, removed at stop
        self.temp = tempfile.mkdtemp(prefix="sbray-")
        self.nodes: list[subprocess.Popen] = []
        self.address = ""

    def _start(self, args: list[str], log: str, head: bool = False) -> subprocess.Popen:
        ports = ["--node-manager-port", free_port(), "--object-manager-port", free_port(),
                 "--metrics-export-port", free_port(), "--dashboard-agent-listen-port", free_port(),
                 "--dashboard-agent-grpc-port", free_port(), "--runtime-env-agent-port", free_port(),
                 "--min-worker-port", 0, "--max-worker-port", 0]
        env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_health_check_period_ms": "1000",
               "RAY_health_check_failure_threshold": "3", "RAY_health_check_timeout_ms": "1000"}
        cmd = ["nice", "-n", "15", RAY, "start", "--block", "--num-cpus", "1",
               "--node-ip-address", "127.0.0.1", "--temp-dir", self.temp, "--disable-usage-stats", *args, *map(str, ports)]
        with open(Path(self.temp) / log, "w") as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT, env=env,
                                    start_new_session=True)
        self.nodes.append(proc)
        return proc

    def _wait_for(self, log: str, pattern: str, proc: subprocess.Popen, timeout: float = 120) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            text = (Path(self.temp) / log).read_text()
            m = re.search(pattern, text)
            if m:
                return m.group(0)
            if proc.poll() is not None:
                raise RuntimeError(f"ray start exited {proc.returncode}: {_cause(text)}\n{text[-2000:]}")
            time.sleep(0.5)
        raise RuntimeError(f"ray start did not come up in {timeout} s: {text[-2000:]}")

    def start_head(self) -> str:
        port = free_port()
        proc = self._start(["--head", "--port", str(port), "--include-dashboard", "false"], "head.log",
                           head=True)
        self._wait_for("head.log", r"Ray runtime started", proc)
        self.address = f"127.0.0.1:{port}"
        return self.address

    def add_node(self) -> subprocess.Popen:
        n = len(self.nodes)
        proc = self._start(["--address", self.address], f"node{n}.log")
        self._wait_for(f"node{n}.log", r"Ray runtime started", proc)
        return proc

    def wait_for_nodes(self, n: int, timeout: float = 60) -> None:
        import ray

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if len([x for x in ray.nodes() if x.get("Alive")]) >= n:
                return
            time.sleep(0.5)
        raise RuntimeError(f"fewer than {n} Ray nodes alive after {timeout} s")

    def kill_node(self, proc: subprocess.Popen) -> None:
        """A lost node: every process of that node killed at once (its own process group)."""
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)

    def stop(self) -> None:
        for proc in reversed(self.nodes):
            if proc.poll() is None:
                proc.terminate()  # ray start --block stops its node's processes on SIGTERM
        for proc in reversed(self.nodes):
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=30)
        for proc in self.nodes:  # anything of ours left in the node's process group
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        shutil.rmtree(self.temp, ignore_errors=True)
