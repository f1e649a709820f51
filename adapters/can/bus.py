"""Open a python-can bus from an address ``can:<interface>:<channel>``.

``can:virtual:<name>`` (in-process), ``can:socketcan:vcan0``, ``can:udp_multicast:<IPv4 group>``
and any other python-can interface. An unknown interface or one python-can cannot open is a
one-line ``UserError``.

udp_multicast is pinned to loopback here (network safety): python-can's ``UdpMulticastBus`` as
shipped joins its group on the default interface with TTL 1, so traffic would leave the machine.
:class:`LoopbackUdpMulticastBus` sends with ``IP_MULTICAST_IF`` = 127.0.0.1 and TTL 0, joins the
group on 127.0.0.1 only, and binds to the group address. Only IPv4 multicast groups are accepted.
"""

from __future__ import annotations

import errno
import os
import ipaddress
import socket
import struct
import sys

import can
from can import BusABC, CanProtocol
from can.interfaces.udp_multicast import bus as _udp

from hydrotwin.adapters.address import Address, parse_address
from hydrotwin.adapters.errors import UserError

LOOPBACK = "127.0.0.1"
DEFAULT_UDP_PORT = 43113
# a receive buffer asked for (the kernel doubles it, and caps SO_RCVBUF at net.core.rmem_max;
# SO_RCVBUFFORCE passes the cap when run as root): seconds of a busy bus instead of the default
# fraction of one, so that a reader stalled by a loaded machine or the GIL loses nothing
RCVBUF_BYTES = 16 << 20
# Linux's SO_RCVBUFFORCE (asm-generic/socket.h), which Python's socket module does not name
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform.startswith("linux") else None)


class _LoopbackMulticast(_udp.GeneralPurposeUdpMulticastBus):
    """python-can's multicast socket handler with the socket made loopback-only."""

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        if address_family != socket.AF_INET:
            raise OSError(errno.EAFNOSUPPORT, "only IPv4 multicast is pinned to loopback")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            lo = socket.inet_aton(LOOPBACK)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, lo)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            try:
                sock.setsockopt(socket.SOL_SOCKET, _udp.SO_TIMESTAMPNS, 1)
                self.timestamp_nanosecond = True
            except OSError:
                self.timestamp_nanosecond = False
            deepen_receive_buffer(sock)
            sock.bind((self.group, self.port))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                            socket.inet_aton(self.group) + lo)
            return sock
        except OSError:
            sock.close()
            raise


class LoopbackUdpMulticastBus(_udp.UdpMulticastBus):
    """UdpMulticastBus whose traffic never leaves the machine (see module docstring).
    CAN FD is left on so that FD frames reach the decoder and are counted, not dropped unseen."""

    def __init__(self, channel: str = _udp.UdpMulticastBus.DEFAULT_GROUP_IPv4,
                 port: int = DEFAULT_UDP_PORT, fd: bool = True, **kwargs) -> None:
        check_ipv4_multicast(channel)
        _udp.is_msgpack_installed()
        BusABC.__init__(self, channel, **kwargs)
        self._multicast = _LoopbackMulticast(channel, port, 0)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20

    @property
    def socket(self) -> socket.socket:
        return self._multicast._socket


def deepen_receive_buffer(sock: socket.socket) -> int:
    """Ask for ``RCVBUF_BYTES`` of receive buffer (forced where permitted); the size granted."""
    for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, RCVBUF_BYTES)
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def deepen_bus_buffer(bus: BusABC) -> int | None:
    """The same for a python-can bus that has a socket (SocketCAN's raw socket: its default
    buffer holds about 280 frames, a third of a second of a 1 kHz actuator's stream), through
    its public ``fileno()`` on a duplicate of the descriptor; None for a bus without one."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError, ValueError):
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        dup = socket.socket(fileno=os.dup(fd))
    except OSError:
        return None
    try:
        return deepen_receive_buffer(dup)
    except OSError:
        return None
    finally:
        dup.close()


def check_ipv4_multicast(channel: str) -> str:
    try:
        ip = ipaddress.ip_address(channel)
    except ValueError:
        raise UserError(f"udp_multicast channel {channel!r}: expected an IPv4 multicast group "
                        "such as 239.74.163.2") from None
    if ip.version != 4 or not ip.is_multicast:
        raise UserError(f"udp_multicast channel {channel!r}: only IPv4 multicast groups "
                        "(224.0.0.0/4) are supported, pinned to loopback")
    return channel


def open_bus(address: str | Address, **kwargs) -> BusABC:
    """Open the bus named by ``address`` (``can:<interface>:<channel>``); UserError if not."""
    addr = parse_address(address) if isinstance(address, str) else address
    if addr.kind != "can":
        raise UserError(f"address {str(addr)!r}: not a CAN bus (expected can:<interface>:<channel>)")
    iface, channel = addr.interface, addr.channel
    if iface == "udp_multicast":
        try:
            return LoopbackUdpMulticastBus(channel, **kwargs)
        except UserError:
            raise
        except ImportError as exc:
            raise UserError(f"{addr}: udp_multicast needs msgpack ({exc})") from None
        except (can.CanError, OSError, ValueError) as exc:
            raise UserError(f"{addr}: cannot open: {_one_line(exc)}") from None
    if iface not in can.interfaces.VALID_INTERFACES:
        raise UserError(f"{addr}: unknown python-can interface {iface!r} "
                        f"(known: {', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    try:
        bus = can.Bus(interface=iface, channel=channel, **kwargs)
    except Exception as exc:  # python-can raises many kinds (CanError, OSError, ImportError, ...)
        raise UserError(f"{addr}: cannot open: {_one_line(exc)}") from None
    if iface == "socketcan":
        deepen_bus_buffer(bus)
    return bus


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    cause = exc.__cause__
    if cause is not None and str(cause):
        text += f" ({cause})"
    return " ".join(text.split())
