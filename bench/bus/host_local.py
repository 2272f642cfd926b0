"""The host-local bus: python-can's udp_multicast on an interface-local IPv6 group, made safe for the bench.

`open_bus` returns a plain python-can bus for every interface except `udp_multicast`, where it
returns `HostLocalUdpMulticastBus`, python-can's `UdpMulticastBus` with four changes (same wire
format, so stock python-can buses on the same group and port interoperate):
  - own frames: stock udp_multicast delivers every frame to every bus on the group and port, the
    sending bus included. This bus sends from a socket of its own (a unique source port) and drops
    what it sent itself, unless `receive_own=True` (then they come back with `is_rx=False`, as on
    SocketCAN). Other buses - in other processes *and in the same process* - do receive them,
    which is also what SocketCAN does;
  - a larger socket receive buffer (4 MiB asked; the kernel caps it at `net.core.rmem_max` and
    doubles it), because a burst of thousands of frames overruns the default one;
  - the receive socket is bound to the group address, not to `::` on every interface: no stray
    unicast datagram to the port, and no other group's traffic on the same port, is taken for a
    CAN frame;
  - it is pinned to one interface: `lo` if it can carry multicast, else the interface the kernel
    routes multicast through (`eth0` here; interface-local packets still never leave the host);
  - a frame no CAN bus could carry (e.g. 9 data bytes in a classic frame, an identifier 256.0) is
    refused by `send()` (as SocketCAN refuses it) and, arriving from another sender, dropped and counted in
    `.invalid_datagrams` instead of raising out of `recv()` (a listener must not die of one
    bad datagram).

Properties of udp_multicast that remain (they are UDP's): no delivery guarantee (a receiver whose
buffer is full drops frames silently), no ordering guarantee across senders (each sender's own
frames arrive in order on the loopback path), no arbitration and no bus-load limit.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
import struct
import time
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

UDP_MULTICAST_DEFAULT_PORT = 43113  # python-can's default, when a udp_multicast config names none
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
_IFF_UP = 0x1
_IFF_LOOPBACK = 0x8
_IFF_MULTICAST = 0x1000
_IPV6_MULTICAST_ALL = 29  # <linux/in6.h>; not exported by the socket module
_IP_MULTICAST_ALL = 49  # <linux/in.h>
_SO_TIMESTAMPNS = 35

log = logging.getLogger(__name__)

_FLAGS = ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch", "error_state_indicator")


def _checked(msg: can.Message) -> can.Message:
    """`msg` if its fields have a frame's types, else a ValueError: python-can's check takes an
    identifier or DLC of 256.0 and a flag of "no", which killed the capture ('%X' of a float)."""
    for name in ("arbitration_id", "dlc"):
        if type(getattr(msg, name)) is not int:
            raise ValueError(f"{name} {getattr(msg, name)!r} is not an integer")
    for name in _FLAGS:
        if type(getattr(msg, name)) is not bool:
            raise ValueError(f"{name} {getattr(msg, name)!r} is not a bool")
    return msg


def _iface_flags(name: str) -> int | None:
    try:
        with open(f"/sys/class/net/{name}/flags", encoding="ascii") as f:
            return int(f.read().strip(), 16)
    except (OSError, ValueError):
        return None


def _multicast_route_devices() -> list[str]:
    """Devices with an IPv6 multicast route (ff00::/8), lowest metric first (Linux)."""
    found = []
    try:
        with open("/proc/net/ipv6_route", encoding="ascii") as f:
            for line in f:
                parts = line.split()
                if len(parts) >= 10 and parts[0].startswith("ff") and int(parts[1], 16) <= 8:
                    found.append((int(parts[5], 16), parts[9]))
    except OSError:
        return []
    return [dev for _, dev in sorted(found)]


def _multicast_interface(group: str, port: int) -> tuple[int, str]:
    """(index, name) of the interface to carry `group`: `lo` if it can, else the kernel's multicast route.

    (0, "") where this cannot be worked out (not Linux): the kernel then chooses, as in python-can.
    """
    if not os.path.isdir("/sys/class/net"):
        return 0, ""
    candidates = []
    lo_flags = _iface_flags("lo")
    if lo_flags is not None and lo_flags & _IFF_UP and lo_flags & _IFF_MULTICAST:
        candidates.append("lo")
    candidates += _multicast_route_devices()
    for _, name in socket.if_nameindex():
        flags = _iface_flags(name)
        if flags is not None and flags & _IFF_UP and flags & _IFF_MULTICAST and not flags & _IFF_LOOPBACK:
            candidates.append(name)
    tried = []
    for name in dict.fromkeys(candidates):
        try:
            index = socket.if_nametoindex(name)
        except OSError:
            continue
        probe = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        try:
            probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, index)
            probe.connect((group, port, 0, index))  # route lookup only, nothing is sent
            return index, name
        except OSError as exc:
            tried.append(f"{name}: {exc.strerror or exc}")
        finally:
            probe.close()
    raise can.CanInitializationError(
        f"no interface here carries IPv6 multicast to {group} ({'; '.join(tried) or 'none up with MULTICAST'})")


class _PinnedMulticastSocket(GeneralPurposeUdpMulticastBus):
    """python-can's socket handler, with the receive socket bound to the group on one interface."""

    def __init__(self, group: str, port: int, hop_limit: int, ifindex: int, receive_buffer: int) -> None:
        self.ifindex = ifindex
        self.receive_buffer = receive_buffer
        self.effective_receive_buffer = 0
        super().__init__(group, port, hop_limit)

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        sock = socket.socket(address_family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.timestamp_nanosecond = True
            except OSError:
                self.timestamp_nanosecond = False
            if self.receive_buffer:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.receive_buffer)
            self.effective_receive_buffer = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            group = socket.inet_pton(address_family, self.group)
            if self.ip_version == 6:
                try:
                    sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
                except OSError:
                    pass
                try:
                    sock.bind((self.group, self.port, 0, self.ifindex))
                except OSError:
                    sock.bind(("", self.port))  # where binding to a group is not allowed
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP,
                                group + struct.pack("@I", self.ifindex))
            else:
                try:
                    sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
                except OSError:
                    pass
                try:
                    sock.bind((self.group, self.port))
                except OSError:
                    sock.bind(("", self.port))
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                                group + struct.pack("@I", socket.INADDR_ANY))
            return sock
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"could not open the multicast socket on [{self.group}]:{self.port}: {exc}") from exc

    def make_sender(self) -> socket.socket:
        """A connected sending socket: a source port of its own, so receivers can tell its frames apart."""
        family = socket.AF_INET6 if self.ip_version == 6 else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            hops = struct.pack("@I", self.hop_limit)
            if self.ip_version == 6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hops)
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
                if self.ifindex:
                    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, self.ifindex)
                sock.connect((self.group, self.port, 0, self.ifindex))
            else:
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, hops)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                sock.connect((self.group, self.port))
            # A connected UDP socket only accepts datagrams from its peer, the group: so nothing
            # ever queues up on it.
            return sock
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(f"could not open a sending socket to [{self.group}]:{self.port}: {exc}") from exc


class HostLocalUdpMulticastBus(UdpMulticastBus):
    """python-can's `udp_multicast` bus that does not hear itself (see the module's docstring).

    Frames this bus sends are dropped on its own receive path unless `receive_own_messages=True`;
    every other bus on the group and port receives them, in this process or another.
    `node` is a name for messages and `channel_info` only.
    """

    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv6, port: int = UDP_MULTICAST_DEFAULT_PORT,
                 hop_limit: int = 1, receive_own_messages: bool = False, fd: bool = True, *,
                 receive_buffer: int = RECEIVE_BUFFER_BYTES, node: str | None = None, **kwargs: Any) -> None:
        # Checked before python-can's bus exists: its own check (a ValueError out of the half-built
        # bus) left a bus behind that was "not properly shut down".
        try:
            version = ipaddress.ip_address(channel).version
        except ValueError:
            raise can.CanInitializationError(f"udp_multicast channel {channel!r} is not an IP address") from None
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise can.CanInitializationError(f"udp_multicast port {port!r} is not a UDP port number")
        super().__init__(channel=channel, port=port, hop_limit=hop_limit, receive_own_messages=False, fd=fd,
                         **kwargs)
        self._tx: socket.socket | None = None
        stock = self._multicast
        try:
            ifindex, ifname = (_multicast_interface(channel, port) if version == 6
                               else (0, ""))
            self._multicast = _PinnedMulticastSocket(channel, port, hop_limit, ifindex, receive_buffer)
            stock.shutdown()
            self._tx = self._multicast.make_sender()
        except Exception:
            stock.shutdown()
            super().shutdown()
            raise
        self._own_address = self._tx.getsockname()[:2]
        self._tx_timeout: float | None = None
        self._receive_own = receive_own_messages
        self.invalid_datagrams = 0
        self.node = node
        self.interface_name = ifname
        self.receive_buffer = self._multicast.effective_receive_buffer
        parts = [f"node {node}"] if node else []
        parts += [f"receive buffer {self.receive_buffer // 1024} KiB",
                  f"own frames {'kept' if receive_own_messages else 'dropped'}"]
        on = f" on {ifname}" if ifname else ""
        self.channel_info = f"udp_multicast [{channel}]:{port}{on} ({', '.join(parts)})"

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            result = self._multicast.recv(timeout)
            if not result:
                return None, False
            data, sender, timestamp = result
            own = tuple(sender[:2]) == tuple(self._own_address)
            if own and not self._receive_own:
                # Skip it; look again at once for frames queued behind it, then wait out the rest.
                timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
                continue
            try:
                msg = _checked(unpack_message(data, replace={"timestamp": timestamp}, check=True))
            except Exception as exc:
                # Not a frame a CAN bus could carry (or not python-can's format at all): a real bus
                # would never deliver it, so neither does this one. Counted, logged once.
                self.invalid_datagrams += 1
                if self.invalid_datagrams == 1:
                    log.warning("%s: dropped a datagram that is not a valid CAN frame (%s); further ones "
                                "are counted in .invalid_datagrams", self.channel_info, exc)
                timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
                continue
            if self.protocol is not can.CanProtocol.CAN_FD and msg.is_fd:
                return None, False
            if own:
                msg.is_rx = False
            return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._tx is None:
            raise can.CanOperationError("bus is shut down")
        if self.protocol is not can.CanProtocol.CAN_FD and msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        try:  # what every receiver does: refuse here what no receiver would accept
            _checked(unpack_message(data, check=True))
        except Exception as exc:
            raise can.CanOperationError(f"not a valid CAN frame, not sent: {exc}") from exc
        if timeout != self._tx_timeout:
            self._tx.settimeout(timeout)
            self._tx_timeout = timeout
        try:
            sent = self._tx.send(data)
        except TimeoutError:
            raise can.CanTimeoutError() from None
        except OSError as exc:
            raise can.CanOperationError(f"failed to send on {self.channel_info}: {exc}") from exc
        if sent < len(data):
            raise can.CanOperationError(f"short send on {self.channel_info}")

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        if self._tx is not None:
            self._tx.close()
            self._tx = None


