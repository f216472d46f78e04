"""The online pipeline's bounded queues, and the thread that feeds one sink.

:class:`DropOldestQueue` drops its oldest item when full (or blocks, for lossless replays), so a
slow stage makes the pipeline skip frames instead of falling behind; :class:`SinkWorker` runs a
sink behind such a queue in its own thread, so a slow sink delays only itself.
"""

from __future__ import annotations

import threading
import time
from collections import deque

from voke.live.estimate import Estimate


class QueueClosedError(Exception):
    """Raised by :meth:`DropOldestQueue.get` when the queue is closed and empty."""


class DropOldestQueue:
    """A bounded FIFO whose ``put`` drops the oldest item when full (or blocks when lossless).

    Args:
        maxsize: capacity (>= 1).
        lossless: block in ``put`` until there is room instead of dropping.
    """

    def __init__(self, maxsize: int, lossless: bool = False) -> None:
        if maxsize < 1:
            raise ValueError(f"queue size must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self.lossless = lossless
        self._items: deque = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.dropped = 0

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def put(self, item) -> bool:
        """Add ``item``; returns False if an old item was dropped to make room (or closed)."""
        with self._cond:
            if self.lossless:
                while len(self._items) >= self.maxsize and not self._closed:
                    self._cond.wait(0.1)
            if self._closed:
                return False
            dropped = len(self._items) >= self.maxsize
            if dropped:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify_all()
            return not dropped

    def get(self, timeout: float | None = None):
        """The oldest item; waits for one.

        Raises QueueClosedError when closed and empty, TimeoutError after ``timeout`` seconds.
        """
        deadline = None if timeout is None else time.perf_counter() + timeout
        with self._cond:
            while not self._items:
                if self._closed:
                    raise QueueClosedError
                remaining = None if deadline is None else deadline - time.perf_counter()
                if remaining is not None and remaining <= 0:
                    raise TimeoutError("queue empty")
                self._cond.wait(0.1 if remaining is None else min(remaining, 0.1))
            item = self._items.popleft()
            self._cond.notify_all()
            return item

    def close(self) -> None:
        """No more puts; ``get`` drains what is left, then raises QueueClosedError."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class SinkWorker:
    """Runs one sink in its own thread behind a bounded drop-oldest queue.

    Args:
        sink: the sink (``send(estimate)``, ``close()``, optional ``name``, optional
            ``queue_size``: its own capacity, e.g. large for a recorder).
        queue_size: estimates waiting at most when the sink names none; beyond, the oldest is
            dropped.
    """

    def __init__(self, sink, queue_size: int = 64) -> None:
        self.sink = sink
        self.name = getattr(sink, "name", type(sink).__name__)
        self.queue = DropOldestQueue(getattr(sink, "queue_size", queue_size))
        self.error: BaseException | None = None
        self.sent = 0
        self._sending = threading.Lock()  # held during send; close takes it, so never both
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name=f"voke-sink-{self.name}")
        self._thread.daemon = True
        self._thread.start()

    def _loop(self) -> None:
        while True:
            try:
                estimate = self.queue.get()
            except QueueClosedError:
                return
            if self.error is not None:
                continue
            with self._sending:
                if self._closed:  # closed after the wait for the queue ran out: the rest is lost
                    return
                try:
                    self.sink.send(estimate)
                    self.sent += 1
                except Exception as err:  # reported by the pipeline; the sink is skipped now
                    self.error = err

    def put(self, estimate: Estimate) -> None:
        self.queue.put(estimate)

    def close(self, timeout_s: float = 10.0) -> None:
        """Deliver what is queued (up to ``timeout_s``), then close the sink.

        A send still running then finishes first, so a recorder is never finished (an MCAP
        footer written) in the middle of a message.
        """
        self.queue.close()
        self._thread.join(timeout_s)
        with self._sending:
            self._closed = True
            self.sink.close()
