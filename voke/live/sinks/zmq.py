"""``zmq://HOST:PORT`` (or ``zmq:ENDPOINT``): a ZeroMQ PUB socket, one JSON message per estimate.

Subscribers subscribe to the empty topic; ZeroMQ drops messages for a subscriber that falls
behind (beyond the high-water mark) instead of blocking the sink.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from voke.live.sinks.base import SinkOptions, encode_message, parse_host_port

if TYPE_CHECKING:
    from voke.live.pipeline import Estimate


class ZmqSink:
    """A ZeroMQ PUB socket bound to ``endpoint``, one JSON message per estimate.

    Args:
        endpoint: a ZeroMQ endpoint to bind (``tcp://127.0.0.1:9871``).
        high_water_mark: messages queued per subscriber before ZeroMQ drops new ones.

    Raises:
        ValueError: the endpoint cannot be bound (taken, malformed).
    """

    def __init__(self, endpoint: str, high_water_mark: int = 100) -> None:
        import zmq

        self._zmq = zmq
        self.name = f"zmq:{endpoint}"
        self._socket = zmq.Context.instance().socket(zmq.PUB)
        self._socket.setsockopt(zmq.SNDHWM, high_water_mark)
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            self._socket.bind(endpoint)
        except zmq.ZMQError as err:
            self._socket.close()
            raise ValueError(f"sink {self.name}: cannot bind: {err}") from err
        self.endpoint = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self.sent = 0
        self.dropped = 0

    def send(self, estimate: Estimate) -> None:
        """Publish the estimate's message (:func:`~voke.live.sinks.base.encode_message`)."""
        try:
            self._socket.send(encode_message(estimate), self._zmq.NOBLOCK)
            self.sent += 1
        except self._zmq.Again:
            self.dropped += 1

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()


def open_zmq(spec: str, target: str, options: SinkOptions) -> ZmqSink:
    """The registry's factory: ``zmq://HOST:PORT`` binds ``tcp://HOST:PORT``, ``zmq:ENDPOINT``.

    Args:
        spec: the whole spec, for messages.
        target: what follows ``zmq:`` (``//HOST:PORT`` or a ZeroMQ endpoint).
        options: unused.

    Raises:
        ValueError: a malformed address, or one that cannot be bound.
    """
    if target.startswith("//"):
        host, port = parse_host_port(target[2:], spec, lowest_port=0)
        return ZmqSink(f"tcp://{host}:{port}")
    if not target:
        raise ValueError(f"sink {spec!r}: expected zmq://HOST:PORT or zmq:ENDPOINT")
    return ZmqSink(target)
