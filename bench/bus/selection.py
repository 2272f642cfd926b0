"""Which CAN bus a run uses, and opening it: python-can's own configuration, with a host-local fallback.

Selection (`resolve_bus_config`), in this order:
  1. explicit arguments (`interface=`, `channel=`, extra keyword arguments, or the command line's
     `-i/--interface`, `-c/--channel`, `--bus-kwargs` from `can.cli.add_bus_arguments`);
  2. python-can's configuration, read with `can.util.load_config`: the environment
     (`CAN_INTERFACE`, `CAN_CHANNEL`, `CAN_BITRATE`, `CAN_CONFIG` as JSON), then the config files
     (`~/can.conf`, `/etc/can.conf`, `~/.can`, `~/.canrc`, section `[default]`);
  3. the default: `socketcan` on `vcan0` if the kernel accepts AF_CAN sockets and `vcan0` is up
     (`make vcan` creates it);
  4. otherwise, and the run says so, the host-local bus: python-can's `udp_multicast` interface on
     an *interface-local* IPv6 multicast group (`ff11::/16`). The kernel never lets a packet to an
     interface-local group leave the host (it loops a copy back to local sockets and drops it on
     any non-loopback device), so nothing reaches the network.

Run isolation on the host-local bus: group and port are derived from a run id
(`host_local_channel`): port 20000..29999 (below Linux's ephemeral range, 32768..60999), group
`ff11:7079:6e74::XXXX:XXXX`. Two runs with different ids use different ports *and* groups, so they
never hear each other; processes of one run meet because the bench hands its `BusConfig` to its
children (`BusConfig.to_cli_args()` or `.to_env()`). Without a run id (`run_id=None` and no
`SELECTOR_BENCH_RUN_ID` in the environment) every process uses the run id "default", so tools
started by hand in two terminals meet. `new_run_id()` makes a fresh one for an orchestrator.

`python -m bench bus` (or `python -m bench.bus`) prints the bus a run would use here and why.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import ipaddress
import json
import os
import secrets
import socket
import sys
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Iterator, Mapping

import can
import can.cli
import can.util

from bench.arguments import OneLineErrorParser
from selector.config_checks import ConfigError

from .host_local import _IFF_UP, UDP_MULTICAST_DEFAULT_PORT, HostLocalUdpMulticastBus, _iface_flags

DEFAULT_SOCKETCAN_CHANNEL = "vcan0"
RUN_ID_ENV = "SELECTOR_BENCH_RUN_ID"
DEFAULT_RUN_ID = "default"

# Host-local scheme: interface-local scope (ff11), then "py" "nt" (0x7079 0x6e74, the prefix
# python-can's own example groups use), then 32 bits from the run id.
HOST_LOCAL_PREFIX = 0xFF11_7079_6E74 << 80
PORT_BASE = 20000
PORT_SPAN = 10000

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# SocketCAN availability


def socketcan_available(channel: str = DEFAULT_SOCKETCAN_CHANNEL) -> tuple[bool, str]:
    """Whether python-can's `socketcan` interface can work on `channel` here, and why (not).

    The reason is one short sentence meant for output and for `pytest.skip(reason)`.
    """
    if not sys.platform.startswith("linux"):
        return False, f"SocketCAN is Linux only (this is {sys.platform})"
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return False, "this Python has no socket.AF_CAN"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return False, f"AF_CAN refused by the kernel ({exc.strerror or exc})"
    try:
        try:
            socket.if_nametoindex(channel)
        except OSError:
            return False, f"AF_CAN works but there is no interface {channel} (`make vcan` creates it)"
        flags = _iface_flags(channel)
        if flags is not None and not flags & _IFF_UP:
            return False, f"{channel} exists but is down (`sudo ip link set up {channel}`)"
        try:
            sock.bind((channel,))
        except OSError as exc:
            return False, f"cannot bind a CAN_RAW socket to {channel} ({exc.strerror or exc})"
    finally:
        sock.close()
    return True, f"AF_CAN works and {channel} is up"


# --------------------------------------------------------------------------------------------
# Host-local channel scheme


def new_run_id() -> str:
    """A fresh run id, unique across hosts and drivers (host, pid, time, 64 random bits): two
    runs on one node of a cluster never share a group and port."""
    host = hashlib.blake2b(socket.gethostname().encode(), digest_size=3).hexdigest()
    return f"{host}-{os.getpid()}-{time.time_ns():x}-{secrets.token_hex(8)}"


def host_local_channel(run_id: str) -> tuple[str, int]:
    """(group, port) of the host-local bus for a run id: the same id always gives the same pair."""
    digest = hashlib.blake2b(run_id.encode("utf-8"), digest_size=8, person=b"selbench-bus").digest()
    port = PORT_BASE + int.from_bytes(digest[:2], "big") % PORT_SPAN
    group = ipaddress.IPv6Address(HOST_LOCAL_PREFIX | int.from_bytes(digest[2:6], "big"))
    return str(group), port


def multicast_scope(group: str) -> str:
    """'interface-local', 'link-local', 'site-local', ... of a multicast group; 'ipv4' for IPv4."""
    addr = ipaddress.ip_address(group)
    if addr.version == 4:
        return "ipv4"
    scope = addr.packed[1] & 0x0F
    return {1: "interface-local", 2: "link-local", 4: "admin-local", 5: "site-local",
            8: "organization-local", 14: "global"}.get(scope, f"scope {scope:x}")


def _looks_like_multicast_group(channel: Any) -> bool:
    try:
        return ipaddress.ip_address(str(channel)).is_multicast
    except ValueError:
        return False


# --------------------------------------------------------------------------------------------
# Configuration


@dataclass(frozen=True)
class BusConfig:
    """One bus, as python-can opens it: `can.Bus(interface=..., channel=..., **kwargs)`.

    `source` says where the choice came from: "explicit", "python-can config", "default" or
    "fallback" (no SocketCAN here, host-local bus); `note` says why, for the run's output;
    `run_id` is set when the group and port were derived from it.
    """

    interface: str
    channel: Any
    kwargs: Mapping[str, Any] = field(default_factory=dict, hash=False)
    source: str = "explicit"
    note: str = ""
    run_id: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "kwargs", MappingProxyType(dict(self.kwargs)))

    @property
    def fallback(self) -> bool:
        return self.source == "fallback"

    @property
    def port(self) -> int | None:
        if self.interface != "udp_multicast":
            return None
        return int(self.kwargs.get("port", UDP_MULTICAST_DEFAULT_PORT))

    @property
    def host_local(self) -> bool:
        """True when no frame can leave this host by construction (interface-local group, or vcan)."""
        if self.interface == "udp_multicast":
            return multicast_scope(str(self.channel)) == "interface-local"
        if self.interface == "socketcan":
            return str(self.channel).startswith("vcan")
        return self.interface == "virtual"

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for `can.Bus(**config.bus_kwargs())` (stock python-can, no own-frame filter)."""
        return {"interface": self.interface, "channel": self.channel, **self.kwargs}

    def describe(self) -> str:
        """One line for a run's output and results, e.g. 'socketcan vcan0'."""
        if self.interface == "udp_multicast" and not _looks_like_multicast_group(self.channel):
            return f"udp_multicast [{self.channel}] (not a multicast group)"  # for the error that says so
        if self.interface == "udp_multicast":
            text = f"udp_multicast [{self.channel}]:{self.port}"
            scope = multicast_scope(str(self.channel))
            run = ""
            if self.run_id is not None:
                what = "group and port" if host_local_channel(self.run_id)[1] == self.port else "group"
                run = f"; {what} from run id {self.run_id!r}"
            if self.fallback:
                text += f" (host-local fallback: no SocketCAN here, {self.note}{run})"
            elif scope == "interface-local":
                text += f" (host-local: interface-local IPv6 group{run})"
            else:
                text += f" (WARNING: {scope} group, frames can leave this host)"
            return text
        text = f"{self.interface} {self.channel}"
        extras = [f"{k}={self.kwargs[k]}" for k in ("bitrate", "data_bitrate", "fd") if k in self.kwargs]
        if extras:
            text += " (" + ", ".join(extras) + ")"
        return text

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, for a run's results."""
        return {
            "interface": self.interface,
            "channel": self.channel,
            "kwargs": {k: v if isinstance(v, (str, int, float, bool, type(None))) else repr(v)
                       for k, v in self.kwargs.items()},
            "describe": self.describe(),
            "source": self.source,
            "note": self.note,
            "run_id": self.run_id,
            "host_local": self.host_local,
        }

    def _plain_kwargs(self) -> dict[str, Any]:
        plain = {}
        for key, value in self.kwargs.items():
            if not isinstance(value, (str, int, float, bool)):
                raise ValueError(f"bus option {key}={value!r} cannot be handed to another process as text")
            plain[key] = value
        return plain

    def to_cli_args(self) -> list[str]:
        """The same bus for a child process's `can.cli.add_bus_arguments` options."""
        args = ["--interface", self.interface, "--channel", str(self.channel)]
        plain = self._plain_kwargs()
        if plain:
            args += ["--bus-kwargs", *(f"{k}={v}" for k, v in plain.items())]
        return args

    def to_env(self) -> dict[str, str]:
        """The same bus as python-can environment variables (for `env=` of a child process)."""
        return {"CAN_INTERFACE": self.interface, "CAN_CHANNEL": str(self.channel),
                "CAN_CONFIG": json.dumps(self._plain_kwargs(), allow_nan=False)}


def _python_can_sources(path: str | None, context: str | None) -> Iterator[Mapping[str, Any]]:
    """python-can's configuration sources, in `can.util.load_config`'s order (highest first)."""
    yield can.rc
    if context:
        yield can.util.load_environment_config(context)
    yield can.util.load_environment_config()
    if context:
        yield can.util.load_file_config(path, context)
    yield can.util.load_file_config(path)


def _configured(key: str, path: str | None, context: str | None) -> Any:
    for source in _python_can_sources(path, context):
        value = source.get(key) or (source.get("bustype") if key == "interface" else None)
        if value not in (None, ""):
            return value
    return None


class BusUnavailable(ConfigError):
    """The configured bus cannot be used here: an interface python-can does not know, or one that
    does not open (no such channel, no driver). One line, before any process starts."""


def _finish(cfg: dict[str, Any], *, source: str, note: str = "", run_id: str) -> BusConfig:
    cfg = dict(cfg)
    interface = cfg.pop("interface")
    channel = cfg.pop("channel", None)
    used_run_id = None
    if interface == "udp_multicast" and channel is None:
        used_run_id = run_id
        channel, port = host_local_channel(run_id)
        cfg.setdefault("port", port)
    elif interface == "socketcan" and channel is None:
        channel = DEFAULT_SOCKETCAN_CHANNEL
    return BusConfig(interface, channel, cfg, source=source, note=note, run_id=used_run_id)


def resolve_bus_config(interface: str | None = None, channel: Any = None, *, run_id: str | None = None,
                       context: str | None = None, config_path: str | None = None,
                       **kwargs: Any) -> BusConfig:
    """The bus to use: explicit arguments, then python-can's configuration, then the default.

    `kwargs` are extra bus options (e.g. `port=`, `bitrate=`); `context` and `config_path` are
    python-can's (`CAN_INTERFACE_<context>`, section `[<context>]`; another config file).
    A channel given without any interface that is a multicast address means `udp_multicast`;
    any other channel given without an interface is taken as a SocketCAN channel.
    """
    try:
        config = _resolve(interface, channel, run_id=run_id, context=context, config_path=config_path, **kwargs)
    except can.CanInterfaceNotImplementedError as exc:  # python-can's config named an interface it lacks
        raise BusUnavailable(f"CAN bus: {exc} (from -i/--interface, CAN_INTERFACE, CAN_CONFIG or ~/can.conf; "
                             f"python-can knows {', '.join(sorted(can.VALID_INTERFACES))})") from None
    except json.JSONDecodeError as exc:  # python-can reads CAN_CONFIG with json.loads
        name = f"CAN_CONFIG_{context}" if context else "CAN_CONFIG"
        raise BusUnavailable(f"CAN bus: {name} is not JSON ({exc})") from None
    except (ValueError, TypeError) as exc:  # python-can's own checks, e.g. "Port config must be a number!"
        message = str(exc)
        if message.startswith("Port config must be inside"):  # "0-65535 range!", refusing 0 and 65535 themselves
            given = f" {kwargs['port']!r}" if "port" in kwargs else ""
            message = f"port{given} is not a UDP port number in 1..65534"
        raise BusUnavailable(f"CAN bus: {message} {_WHERE}") from None
    if (problem := bus_config_problem(config)) is not None:
        raise BusUnavailable(f"CAN bus: {problem} {_WHERE}")
    return config


_WHERE = "(from -i/--interface, -c/--channel, -b/--bitrate, --bus-kwargs, CAN_* variables or ~/can.conf)"


def bus_config_problem(config: BusConfig) -> str | None:
    """What python-can would only find when the bus opens (or never): a udp_multicast channel that
    is no multicast group, a port outside 1..65534, a bitrate that is not a positive whole number.
    None when there is none of these."""
    if config.interface == "udp_multicast":
        try:
            multicast = ipaddress.ip_address(str(config.channel)).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            return f"udp_multicast channel {config.channel!r} is not an IP multicast group (e.g. ff11:7079:6e74::1)"
        port = config.kwargs.get("port", UDP_MULTICAST_DEFAULT_PORT)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65535:
            return f"port {port!r} is not a UDP port number in 1..65534"
    for key in ("bitrate", "data_bitrate"):
        value = config.kwargs.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value <= 0):
            return f"{key} {value!r} is not a positive whole number of bit/s"
    return None


def _resolve(interface: str | None, channel: Any, *, run_id: str | None, context: str | None,
             config_path: str | None, **kwargs: Any) -> BusConfig:
    run_id = run_id or os.environ.get(RUN_ID_ENV) or DEFAULT_RUN_ID
    given = {k: v for k, v in {"interface": interface, "channel": channel, **kwargs}.items() if v is not None}

    configured = _configured("interface", config_path, context)
    if interface is not None or configured:
        cfg = can.util.load_config(path=config_path, config=given, context=context)
        if interface is not None and channel is None and configured not in (None, interface):
            cfg["channel"] = None  # a channel configured for another interface means nothing here
        return _finish(cfg, source="explicit" if interface is not None else "python-can config",
                       run_id=run_id)

    wanted = channel if channel is not None else _configured("channel", config_path, context)
    if wanted is not None and _looks_like_multicast_group(wanted):
        cfg = can.util.load_config(path=config_path, config={**given, "interface": "udp_multicast",
                                                             "channel": str(wanted)}, context=context)
        return _finish(cfg, source="explicit" if channel is not None else "python-can config",
                       note="a multicast group as channel means udp_multicast", run_id=run_id)

    sc_channel = str(wanted) if wanted is not None else DEFAULT_SOCKETCAN_CHANNEL
    ok, reason = socketcan_available(sc_channel)
    if ok:
        cfg = can.util.load_config(path=config_path, config={**given, "interface": "socketcan",
                                                             "channel": sc_channel}, context=context)
        return _finish(cfg, source="default", note=reason, run_id=run_id)

    rest = {k: v for k, v in given.items() if k != "channel"}
    cfg = can.util.load_config(path=config_path, context=context,
                               config={"hop_limit": 1, **rest, "interface": "udp_multicast"})
    cfg["channel"] = None  # derived from the run id in _finish
    return _finish(cfg, source="fallback", note=reason, run_id=run_id)


def add_bus_arguments(parser: argparse.ArgumentParser, run_id_help: str | None = None) -> None:
    """python-can's own bus options (-i, -c, -b, --fd, --data-bitrate, --timing, --bus-kwargs), plus
    --run-id (`run_id_help`: what it means for this tool, if not the default's)."""
    can.cli.add_bus_arguments(parser)
    parser.add_argument("--run-id", default=None,
                        help=run_id_help or f"run id for the host-local bus's group and port (default: "
                                            f"${RUN_ID_ENV} or {DEFAULT_RUN_ID!r})")


def config_from_args(args: argparse.Namespace) -> BusConfig:
    """`resolve_bus_config` from the options of `add_bus_arguments`."""
    ns = vars(args)
    extra = dict(ns.get("bus_kwargs") or {})
    for key in ("bitrate", "fd", "data_bitrate", "timing"):
        if key in ns:
            extra[key] = ns[key]
    return resolve_bus_config(ns.get("interface"), ns.get("channel"), run_id=ns.get("run_id"), **extra)


def open_bus(config: BusConfig, *, receive_own: bool = False, node: str | None = None,
             **overrides: Any) -> can.BusABC:
    """Open the configured bus. `overrides` go to the bus as extra keyword arguments (e.g. can_filters).

    On every interface a bus does not receive the frames it sent itself unless `receive_own`;
    other buses, also in the same process, do (SocketCAN's behaviour, and this module's
    `HostLocalUdpMulticastBus` for udp_multicast). `node` names the owner in messages.
    """
    kwargs = {**config.kwargs, **overrides}
    kwargs.pop("receive_own_messages", None)
    try:
        if config.interface == "udp_multicast":
            return HostLocalUdpMulticastBus(channel=str(config.channel), receive_own_messages=receive_own,
                                            node=node, **kwargs)
        if receive_own or config.interface == "socketcan":
            kwargs["receive_own_messages"] = receive_own
        return can.Bus(interface=config.interface, channel=config.channel, **kwargs)
    except (can.CanError, OSError, ValueError) as exc:
        who = f" for {node}" if node else ""
        raise can.CanInitializationError(f"could not open {config.describe()}{who}: {exc}") from exc


def refuse_in_process_bus(config: BusConfig, why: str) -> None:
    """BusUnavailable (one line) for python-can's `virtual` bus where another process must hear it:
    that bus exists only inside one process, so the other process would never hear a frame and the
    run would fail for a reason it cannot name (e.g. "actuator ECU lost"). `why` says who needs it.
    In-process use (tests, tools that open two buses in one process) goes on working."""
    if config.interface == "virtual":
        raise BusUnavailable(f"CAN bus: python-can's virtual bus exists only inside one process, and {why}; "
                             f"use udp_multicast (the host-local bus) or socketcan")


def probe_bus(config: BusConfig, node: str = "BENCH") -> None:
    """Open the bus and close it again: BusUnavailable (one line) if it cannot be opened, so that a
    run says so before it starts its emulator and capture processes."""
    try:
        open_bus(config, node=node).shutdown()
    except can.CanError as exc:
        raise BusUnavailable(str(exc)) from None


def main(argv: list[str] | None = None, prog: str = "python -m bench bus") -> int:
    parser = OneLineErrorParser(prog=prog, description="Print the CAN bus a run would use here, and why.")
    add_bus_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the configuration as JSON")
    args = parser.parse_args(argv)
    config = config_from_args(args)
    ok, reason = socketcan_available()
    if args.json:
        print(json.dumps({**config.as_dict(), "socketcan_available": ok, "socketcan_reason": reason}, indent=2, allow_nan=False))
        return 0
    print(f"bus        {config.describe()}")
    print(f"chosen by  {config.source}{': ' + config.note if config.note else ''}")
    print(f"socketcan  {'yes' if ok else 'no'}: {reason}")
    try:
        print(f"children   {' '.join(config.to_cli_args())}")
    except ValueError as exc:  # e.g. --timing: an object, not text
        print(f"children   none can be given this bus as text: {exc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
