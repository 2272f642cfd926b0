"""Bus selection and the host-local bus (bench.bus).

Every test that needs SocketCAN skips with socketcan_available()'s reason where the kernel has
none; the same test body runs on the host-local udp_multicast bus. Each test gets a fresh run id,
so its group and port are its own; timeouts everywhere, and child processes are killed in finally.
"""

from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import can.util
import msgpack
import pytest

from bench.bus.selection import (DEFAULT_SOCKETCAN_CHANNEL, BusUnavailable, PORT_BASE, PORT_SPAN, RUN_ID_ENV, BusConfig,
                                 add_bus_arguments, config_from_args, host_local_channel, multicast_scope,
                                 new_run_id, open_bus, probe_bus, refuse_in_process_bus, resolve_bus_config,
                                 socketcan_available)
from bench.bus.host_local import HostLocalUdpMulticastBus

REPO = Path(__file__).resolve().parents[2]
CAN_ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG", RUN_ID_ENV)


@pytest.fixture(autouse=True)
def _no_user_can_config(monkeypatch):
    """No CAN_* variables or ~/.canrc of the developer's leak into the tests (or their children)."""
    for name in CAN_ENV:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    monkeypatch.setattr(can, "rc", {})


def udp_config(run_id: str | None = None) -> BusConfig:
    group, port = host_local_channel(run_id or new_run_id())
    return resolve_bus_config("udp_multicast", group, port=port)


@pytest.fixture(params=["socketcan", "udp_multicast"])
def bus_config(request) -> BusConfig:
    return _socketcan_config() if request.param == "socketcan" else udp_config()


def _msg(arbitration_id: int, data: bytes = b"", extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended)


def _key(msg: can.Message) -> tuple:
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data))


def _recv_all(bus: can.BusABC, n: int, timeout: float = 5.0, accept=lambda m: True) -> list[can.Message]:
    got: list[can.Message] = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        msg = bus.recv(timeout=min(0.2, max(0.0, end - time.monotonic())))
        if msg is not None and accept(msg):
            got.append(msg)
    return got


class Child:
    """A Python child process with line-wise stdout read by a thread (so reads can time out)."""

    def __init__(self, code: str, env: dict[str, str] | None = None) -> None:
        full_env = {**os.environ, **(env or {}), "PYTHONUNBUFFERED": "1",
                    "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=full_env)
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._pump, args=(self.proc.stdout, self.lines.put), daemon=True).start()
        threading.Thread(target=self._pump, args=(self.proc.stderr, self.stderr.append), daemon=True).start()

    @staticmethod
    def _pump(stream, put) -> None:
        for line in stream:
            put(line.rstrip("\n"))
        put(None)

    def wait_for(self, prefix: str, timeout: float = 10.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            if line.startswith(prefix):
                return line
        raise AssertionError(f"child did not print {prefix!r} within {timeout} s; stderr: {''.join(self.stderr)[-2000:]}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


# ------------------------------------------------------------------------------------------
# Selection


def test_socketcan_available_says_why():
    ok, reason = socketcan_available()
    assert isinstance(ok, bool) and reason
    ok_missing, reason_missing = socketcan_available("vcan-no-such")
    assert not ok_missing and reason_missing


def test_explicit_arguments_beat_python_can_config(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    config = resolve_bus_config("udp_multicast", "ff11:7079:6e74::42", port=23001)
    assert (config.interface, config.channel, config.port, config.source) == (
        "udp_multicast", "ff11:7079:6e74::42", 23001, "explicit")
    # An explicit interface does not take the channel configured for another one.
    derived = resolve_bus_config("udp_multicast", run_id="r-explicit")
    assert (derived.channel, derived.port) == host_local_channel("r-explicit")


def test_environment_is_python_can_config(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench-env")
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"preserve_timestamps": True}))
    config = resolve_bus_config()
    assert (config.interface, config.channel, config.source) == ("virtual", "bench-env", "python-can config")
    assert config.kwargs["preserve_timestamps"] is True
    assert config.describe() == "virtual bench-env"

    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    monkeypatch.delenv("CAN_CHANNEL")
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"port": 24680}))
    config = resolve_bus_config(run_id="r-env")
    assert config.channel == host_local_channel("r-env")[0] and config.port == 24680


def test_config_file_and_context(tmp_path):
    path = tmp_path / "can.conf"
    path.write_text("[default]\ninterface = virtual\nchannel = from-file\nbitrate = 500000\n\n"
                    "[ecu]\ninterface = virtual\nchannel = ecu-file\n")
    config = resolve_bus_config(config_path=str(path))
    assert (config.interface, config.channel, config.kwargs["bitrate"]) == ("virtual", "from-file", 500000)
    assert "bitrate=500000" in config.describe()
    assert resolve_bus_config(config_path=str(path), context="ecu").channel == "ecu-file"


def test_default_is_socketcan_vcan0_else_the_host_local_fallback():
    ok, reason = socketcan_available()
    config = resolve_bus_config(run_id="r-default")
    if ok:
        assert (config.interface, config.channel, config.source) == ("socketcan", "vcan0", "default")
        assert config.describe() == "socketcan vcan0"
        return
    assert (config.interface, config.source, config.note) == ("udp_multicast", "fallback", reason)
    assert (config.channel, config.port) == host_local_channel("r-default")
    assert config.host_local and config.kwargs["hop_limit"] == 1
    text = config.describe()
    assert text.startswith(f"udp_multicast [{config.channel}]:{config.port} (host-local fallback: no SocketCAN here")
    assert reason in text and "'r-default'" in text


def test_a_multicast_channel_alone_means_udp_multicast():
    config = resolve_bus_config(channel="ff11:7079:6e74::7", port=23456)
    assert (config.interface, config.channel, config.port) == ("udp_multicast", "ff11:7079:6e74::7", 23456)
    assert "host-local" in config.describe()
    # A group that is not interface-local is said to be one that can leave the host.
    assert "WARNING" in resolve_bus_config("udp_multicast", "ff15::1234", port=23456).describe()


def test_run_id_scheme():
    assert host_local_channel("run-a") == host_local_channel("run-a")
    pairs = {host_local_channel(f"run-{i}") for i in range(2000)}
    groups = {g for g, _ in pairs}
    ports = {p for _, p in pairs}
    assert len(groups) == 2000  # 32 bits of group per run id
    assert len(ports) > 1500  # 10,000 ports: a few collisions, the group still tells them apart
    assert all(PORT_BASE <= p < PORT_BASE + PORT_SPAN < 32768 for p in ports)  # below the ephemeral range
    assert all(g.startswith("ff11:7079:6e74:") and multicast_scope(g) == "interface-local" for g in groups)
    assert new_run_id() != new_run_id()


def test_config_goes_to_children_as_env_or_cli_args(monkeypatch):
    import argparse

    config = udp_config()
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    again = config_from_args(parser.parse_args(config.to_cli_args()))
    assert (again.interface, again.channel, dict(again.kwargs)) == (config.interface, config.channel,
                                                                    dict(config.kwargs))
    for name, value in config.to_env().items():
        monkeypatch.setenv(name, value)
    again = resolve_bus_config()
    assert (again.interface, again.channel, dict(again.kwargs)) == (config.interface, config.channel,
                                                                    dict(config.kwargs))
    assert json.loads(json.dumps(config.as_dict()))["describe"] == config.describe()


def test_open_bus_error_names_the_bus():
    ok, _ = socketcan_available("vcan-no-such")
    assert not ok
    with pytest.raises(can.CanInitializationError, match="socketcan vcan-no-such"):
        open_bus(BusConfig("socketcan", "vcan-no-such"))


def test_an_interface_python_can_lacks_is_one_line_from_the_environment_too(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "bogus")
    with pytest.raises(BusUnavailable, match=r"^CAN bus: Unknown interface type \"bogus\" \(from -i/--interface, "
                                             r"CAN_INTERFACE.*python-can knows .*udp_multicast"):
        resolve_bus_config()


def test_probe_bus_turns_a_bus_that_does_not_open_into_one_line():
    with pytest.raises(BusUnavailable, match=r"^could not open socketcan vcan-no-such for BENCH: "):
        probe_bus(BusConfig("socketcan", "vcan-no-such"))
    probe_bus(udp_config())  # one that opens: opened and closed, nothing raised


@pytest.mark.parametrize("args, env, says", [
    ({"port": "abc"}, {}, "Port config must be a number"),
    ({"port": "99999999"}, {}, "port '99999999' is not a UDP port number in 1..65534"),
    # python-can's own message for these said "must be inside 0-65535 range!"
    ({"port": 0}, {}, r"port 0 is not a UDP port number in 1\.\.65534"),
    ({"port": "65535"}, {}, "port '65535' is not a UDP port number in 1..65534"),
    ({"interface": "udp_multicast", "channel": "notanaddress"}, {}, "channel 'notanaddress' is not an IP multicast"),
    ({"interface": "udp_multicast", "channel": "10.0.0.1"}, {}, "channel '10.0.0.1' is not an IP multicast"),
    ({}, {"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "zzz"}, "channel 'zzz' is not an IP multicast"),
    ({}, {"CAN_CONFIG": "{bad"}, "CAN_CONFIG is not JSON"),
    ({"bitrate": -5}, {}, "bitrate -5 is not a positive whole number"),
    ({"bitrate": 0}, {}, "bitrate 0 is not a positive whole number"),
    ({"interface": "virtual", "channel": "x", "data_bitrate": -1}, {}, "data_bitrate -1 is not a positive"),
    ({}, {"CAN_INTERFACE": "virtual", "CAN_BITRATE": "-250000"}, "bitrate -250000 is not a positive"),
])
def test_a_bus_configuration_python_can_refuses_is_one_line(monkeypatch, args, env, says):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(BusUnavailable, match=r"^CAN bus: .*" + says) as caught:
        resolve_bus_config(run_id="r-bad", **args)
    assert "\n" not in str(caught.value)


def test_a_positive_bitrate_is_kept():
    assert resolve_bus_config("virtual", "x", bitrate=500000).kwargs["bitrate"] == 500000


def test_the_host_local_bus_refuses_a_channel_that_is_no_address_and_leaves_no_bus_behind(caplog):
    import gc

    with pytest.raises(can.CanInitializationError, match="'zzz' is not an IP address"):
        HostLocalUdpMulticastBus(channel="zzz", port=23001)
    gc.collect()
    assert "not properly shut down" not in caplog.text
    with pytest.raises(can.CanInitializationError, match="could not open udp_multicast \\[zzz\\]"):
        open_bus(BusConfig("udp_multicast", "zzz", {"port": 23001}))  # describe() of it does not raise


@pytest.mark.parametrize("argv, env, says", [
    (["bus", "--bus-kwargs", "port=abc"], {}, "Port config must be a number"),
    (["bus", "-b", "-5"], {}, "bitrate -5"),
    (["ecu-check", "--bus-kwargs", "port=99999999"], {}, "port 99999999 is not a UDP port number in 1..65534"),
    (["emulator"], {"CAN_CONFIG": "{bad"}, "CAN_CONFIG is not JSON"),
    (["command-centre", "--goal", "1,1", "-i", "udp_multicast", "-c", "notanaddress"], {}, "'notanaddress'"),
    (["replay", "bus", "--no-progress", "LOG"], {"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "zzz"}, "'zzz'"),
    (["run", "--pilot", "expert", "-i", "udp_multicast", "-c", "notanaddress"], {}, "'notanaddress'"),
])
def test_a_bad_bus_configuration_is_one_line_and_exit_2_on_every_entry_point(tmp_path, argv, env, says):
    log = tmp_path / "one.log"
    log.write_text("(1.0) vcan0 123#00\n")
    out = tmp_path / "out"
    argv = [str(log) if a == "LOG" else a for a in argv] + (["--out", str(out)] if argv[0] == "run" else [])
    run = subprocess.run([sys.executable, "-m", "bench", *argv], cwd=REPO, capture_output=True, text=True,
                         timeout=120, env={k: v for k, v in os.environ.items() if k not in CAN_ENV} | env)
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr and "not properly shut down" not in run.stderr
    errors = [line for line in run.stderr.splitlines() if "CAN bus:" in line]
    assert len(errors) == 1 and says in errors[0], run.stderr
    assert not out.exists() or not any(out.rglob("*"))


def test_the_virtual_bus_is_refused_where_another_process_must_hear_it_and_kept_in_process():
    with pytest.raises(BusUnavailable, match=r"^CAN bus: python-can's virtual bus exists only inside one process, "
                                             r"and the capture needs it; use udp_multicast"):
        refuse_in_process_bus(resolve_bus_config("virtual", "x"), "the capture needs it")
    refuse_in_process_bus(udp_config(), "the capture needs it")  # a bus other processes hear: nothing raised
    config = resolve_bus_config("virtual", f"bench-test-{new_run_id()}")  # in one process it carries frames
    with open_bus(config, node="a") as a, open_bus(config, node="b") as b:
        a.send(_msg(0x123, b"\x01"))
        assert _key(b.recv(timeout=2)) == _key(_msg(0x123, b"\x01"))


@pytest.mark.parametrize("argv, env", [
    (["run", "--pilot", "expert"], {}),
    (["run", "--pilot", "expert", "--ecu", "external"], {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "x"}),
    (["ecu-check"], {}),
    (["ecu-check", "--spawn-emulator"], {}),
    (["emulator"], {}),
    (["replay", "bus", "--no-progress", "LOG"], {}),
    (["command-centre", "--goal", "1,1"], {}),
    (["-m", "bench.bus.capture", "--out", "OUT"], {}),
])
def test_the_virtual_bus_is_one_line_and_exit_2_where_the_bench_needs_other_processes(tmp_path, argv, env):
    """python-can's virtual bus lives in one process: a run on it failed with 'actuator ECU lost',
    ecu-check with '0/12 requirements passed', as if the ECU were at fault."""
    log = tmp_path / "one.log"
    log.write_text("(1.0) vcan0 123#00\n")
    out = tmp_path / "out"
    argv = [str(log) if a == "LOG" else str(out) if a == "OUT" else a for a in argv]
    argv = (argv[1:] if argv[0] == "-m" else ["bench", *argv]) + (["--out", str(out)] if argv[0] == "run" else [])
    argv += [] if env else ["-i", "virtual", "-c", "x"]
    run = subprocess.run([sys.executable, "-m", *argv], cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={k: v for k, v in os.environ.items() if k not in CAN_ENV} | env)
    assert run.returncode == 2, run.stderr
    errors = [line for line in run.stderr.splitlines() if "CAN bus:" in line]
    assert len(errors) == 1 and "virtual bus exists only inside one process" in errors[0], run.stderr
    assert "Traceback" not in run.stderr and "sent" not in run.stdout
    assert not out.exists() or not any(out.rglob("*"))


@pytest.mark.parametrize("argv, env", [
    (["run", "--layout", "loop", "--strategy", "basic", "-i", "socketcan", "-c", "vcan-no-such"], {}),
    (["run", "--layout", "loop", "--strategy", "basic"], {"CAN_INTERFACE": "bogus"}),
    (["bus"], {"CAN_INTERFACE": "bogus"}),
    (["command-centre", "--goal", "1,1", "-i", "socketcan", "-c", "vcan-no-such"], {}),
])
def test_a_bus_that_cannot_be_used_is_one_line_and_exit_2_before_anything_is_written(tmp_path, argv, env):
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "bench", *argv, *(["--out", str(out)] if argv[0] == "run" else [])],
                         cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={k: v for k, v in os.environ.items() if k not in CAN_ENV} | env)
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    errors = [line for line in run.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and ("vcan-no-such" in errors[0] or "bogus" in errors[0]), run.stderr
    assert not out.exists() or not any(out.rglob("*"))  # no map, no route: nothing started


# ------------------------------------------------------------------------------------------
# Frames in one process


@pytest.fixture(params=["socketcan", "udp_multicast", "virtual"])
def any_bus_config(request) -> BusConfig:
    if request.param == "virtual":  # python-can's in-process bus: the generic open_bus path
        return resolve_bus_config("virtual", f"bench-test-{new_run_id()}")
    return udp_config() if request.param == "udp_multicast" else _socketcan_config()


def _socketcan_config() -> BusConfig:
    ok, reason = socketcan_available()
    if not ok:
        pytest.skip(reason)
    return resolve_bus_config("socketcan", DEFAULT_SOCKETCAN_CHANNEL)


def test_own_frames_filtered_others_receive(any_bus_config):
    """A bus does not hear itself; every other bus does, also in this process (SocketCAN's rule)."""
    bus_config = any_bus_config
    with open_bus(bus_config, node="a") as a, open_bus(bus_config, node="b") as b, \
            open_bus(bus_config, receive_own=True, node="c") as c:
        sent = [_msg(0x6A0 + i % 4, bytes([i, 255 - i])) for i in range(20)]
        for msg in sent:
            a.send(msg)
        ours = lambda m: 0x6A0 <= m.arbitration_id <= 0x6AF  # noqa: E731 (vcan0 may carry other traffic)
        assert [_key(m) for m in _recv_all(b, 20, accept=ours)] == [_key(m) for m in sent]
        got_c = _recv_all(c, 20, accept=ours)
        assert [_key(m) for m in got_c] == [_key(m) for m in sent] and all(m.is_rx for m in got_c)
        assert _recv_all(a, 1, timeout=0.3, accept=ours) == []

        c.send(_msg(0x6AF, b"own"))
        back = _recv_all(c, 1, timeout=2.0, accept=ours)
        assert [_key(m) for m in back] == [_key(_msg(0x6AF, b"own"))] and back[0].is_rx is False
        assert [bytes(m.data) for m in _recv_all(a, 1, timeout=2.0, accept=ours)] == [b"own"]


def test_host_local_bus_interoperates_with_stock_python_can():
    config = udp_config()
    with open_bus(config) as ours, can.Bus(**config.bus_kwargs()) as stock:
        assert isinstance(ours, HostLocalUdpMulticastBus) and not isinstance(stock, HostLocalUdpMulticastBus)
        ours.send(_msg(0x111, b"\x01"))
        assert [bytes(m.data) for m in _recv_all(stock, 1, 2.0)] == [b"\x01"]
        stock.send(_msg(0x222, b"\x02"))
        assert [bytes(m.data) for m in _recv_all(ours, 1, 2.0)] == [b"\x02"]
        # The stock bus hears itself; that is what open_bus filters.
        assert [bytes(m.data) for m in _recv_all(stock, 1, 2.0)] == [b"\x02"]


def test_runs_are_isolated():
    run_a, run_b = new_run_id(), new_run_id()
    config_a, config_b = udp_config(run_a), udp_config(run_b)
    assert (config_a.channel, config_a.port) != (config_b.channel, config_b.port)
    # Same port, another group: still apart (the socket is bound to its group).
    same_port = resolve_bus_config("udp_multicast", host_local_channel(new_run_id())[0], port=config_a.port)
    with open_bus(config_a) as a1, open_bus(config_a) as a2, open_bus(config_b) as b1, open_bus(same_port) as p1:
        a1.send(_msg(0x101, b"run a"))
        assert [bytes(m.data) for m in _recv_all(a2, 1, 2.0)] == [b"run a"]
        b1.send(_msg(0x102, b"run b"))
        p1.send(_msg(0x103, b"sameport"))
        assert _recv_all(a2, 1, timeout=0.3) == []
        assert _recv_all(b1, 1, timeout=0.2) == [] and _recv_all(p1, 1, timeout=0.2) == []


def test_host_local_socket_is_bound_to_its_group_and_drops_foreign_datagrams():
    config = udp_config()
    with open_bus(config) as bus:
        with socket.socket(fileno=os.dup(bus.fileno())) as view:
            assert view.getsockname()[:2] == (config.channel, config.port)
        limit = int(Path("/proc/sys/net/core/rmem_max").read_text()) if Path("/proc/sys/net/core/rmem_max").exists() else 0
        assert bus.receive_buffer >= min(4 * 1024 * 1024, limit)
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as raw:
            raw.sendto(b"unicast, not CAN", ("::1", config.port))  # loopback unicast: not taken
            raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 1)
            raw.sendto(b"\x81\xa1x\x01", (config.channel, config.port))  # msgpack, not a frame: dropped
        assert bus.recv(timeout=0.3) is None
        assert bus.invalid_datagrams == 1
        with open_bus(config) as other:
            other.send(_msg(0x100, b"ok"))
        assert [bytes(m.data) for m in _recv_all(bus, 1, 2.0)] == [b"ok"]


@pytest.mark.parametrize("field, value", [("arbitration_id", 256.0), ("dlc", 8.0), ("is_extended_id", "no"),
                                          ("is_remote_frame", 2)])
def test_a_datagram_whose_fields_are_no_frames_types_is_dropped(field, value):
    """python-can's check takes an identifier 256.0: the capture died of it ('%X' of a float, exit 1),
    and the ECU decoded it as a DriveCommand."""
    config = udp_config()
    frame = dict(timestamp=1.0, arbitration_id=0x100, is_extended_id=False, is_remote_frame=False,
                 is_error_frame=False, channel=None, dlc=8, data=bytes(8), is_fd=False, bitrate_switch=False,
                 error_state_indicator=False)
    with open_bus(config) as bus:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as raw:
            raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 1)
            raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, bus._multicast.ifindex)
            raw.sendto(msgpack.packb({**frame, field: value}, use_bin_type=True), (config.channel, config.port))
        assert bus.recv(timeout=0.3) is None
        assert bus.invalid_datagrams == 1
        with pytest.raises(can.CanOperationError, match="not a valid CAN frame"):
            bus.send(can.Message(**{**frame, field: value}, check=False))


def test_send_refuses_a_frame_no_bus_could_carry():
    with open_bus(udp_config()) as bus:
        with pytest.raises(can.CanOperationError, match="not a valid CAN frame"):
            bus.send(can.Message(arbitration_id=0x100, data=bytes(9), is_extended_id=False, check=False))


# ------------------------------------------------------------------------------------------
# Two processes

ECHO = r"""
import can, os, sys
from bench.bus.selection import open_bus, resolve_bus_config
parent = os.getppid()
echoed = 0
with open_bus(resolve_bus_config(), node="echo") as bus:   # the bus from CAN_INTERFACE/CAN_CHANNEL/CAN_CONFIG
    print("READY", bus.channel_info, flush=True)
    for _ in range(100000):                                  # bounded
        if os.getppid() != parent:
            break
        msg = bus.recv(timeout=0.2)
        if msg is None or not 0x6E0 <= msg.arbitration_id <= 0x6EF:
            continue
        if msg.arbitration_id == 0x6EF:
            break
        # The reply uses the request's own ID: were its own frames not filtered, it would echo its echoes.
        bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False))
        echoed += 1
        if echoed > 1000:
            break
print("ECHOED", echoed, flush=True)
"""


def test_two_processes_exchange_frames(bus_config):
    n = 200
    child = Child(ECHO, env=bus_config.to_env())
    try:
        child.wait_for("READY")
        with open_bus(bus_config, node="test") as bus:
            for i in range(n):
                request = _msg(0x6E0 + i % 8, i.to_bytes(2, "big"))
                bus.send(request)
                reply = _recv_all(bus, 1, timeout=3.0, accept=lambda m: 0x6E0 <= m.arbitration_id <= 0x6EE)
                assert [_key(m) for m in reply] == [_key(request)], f"no echo of frame {i}"
            bus.send(_msg(0x6EF))
        assert child.wait_for("ECHOED") == f"ECHOED {n}"
        assert child.proc.wait(timeout=10) == 0
    finally:
        child.close()


def test_replay_bus_on_a_bus_that_does_not_open_is_exit_2(tmp_path):
    """A bus that does not open is the setup's, exit 2 as on every entry point (replay said 1)."""
    log = tmp_path / "one.log"
    log.write_text("(1.0) vcan0 123#00\n")
    run = subprocess.run([sys.executable, "-m", "bench", "replay", "bus", "--no-progress", "-i", "socketcan", "-c",
                          "vcan-no-such", str(log)], cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={k: v for k, v in os.environ.items() if k not in CAN_ENV})
    assert run.returncode == 2, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.strip() and not line.startswith("pybullet")]
    assert len(lines) == 1 and lines[0].startswith("replay: ") and "vcan-no-such" in lines[0], run.stderr
