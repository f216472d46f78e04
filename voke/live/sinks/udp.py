"""``udp://HOST:PORT``: one JSON datagram per estimate, never waiting for the receiver."""

from __future__ import annotations

import socket
from typing import TYPE_CHECKING

from voke.live.sinks.base import SinkOptions, encode_message, parse_host_port

if TYPE_CHECKING:
    from voke.live.pipeline import Estimate


def _resolve_udp(host: str, port: int) -> tuple:
    """The first UDP address of ``host:port`` as ``socket.getaddrinfo`` gives it.

    Raises:
        ValueError: the host name does not resolve (or is no address, like 256.1.1.1).
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except socket.gaierror as err:
        raise ValueError(
            f"sink udp://{host}:{port}: cannot resolve {host!r} ({err.strerror})"
        ) from None
    if not infos:
        raise ValueError(f"sink udp://{host}:{port}: cannot resolve {host!r}")
    return infos[0]


class UdpSink:
    """One JSON datagram per estimate to ``host:port``; never waits for the receiver.

    Datagrams that the kernel cannot take at once (full send buffer) are counted in ``dropped``.

    Args:
        host: the receiver's host name or address.
        port: the receiver's port.
    """

    def __init__(self, host: str, port: int) -> None:
        family, kind, proto, _, address = _resolve_udp(host, port)
        self.address = address
        self.name = f"udp://{host}:{port}"
        self._socket = socket.socket(family, kind, proto)
        self._socket.setblocking(False)
        self.sent = 0
        self.dropped = 0

    def send(self, estimate: Estimate) -> None:
        """Send the estimate's message (:func:`~voke.live.sinks.base.encode_message`)."""
        try:
            self._socket.sendto(encode_message(estimate), self.address)
            self.sent += 1
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            self.dropped += 1

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()


def open_udp(spec: str, target: str, options: SinkOptions) -> UdpSink:
    """The registry's factory: ``udp://HOST:PORT``.

    Args:
        spec: the whole spec, for messages.
        target: what follows ``udp:`` (``//HOST:PORT``).
        options: unused (a datagram carries every estimate as it is).

    Raises:
        ValueError: not ``udp://HOST:PORT``, or the host does not resolve.
    """
    if not target.startswith("//"):
        raise ValueError(f"sink {spec!r}: expected udp://HOST:PORT")
    return UdpSink(*parse_host_port(target[2:], spec))
