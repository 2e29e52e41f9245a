"""The newest-frame slot between the node's input callbacks and its inference worker (no ROS).

Only the newest unprocessed frame waits: inference slower than the input replaces the waiting frame (the
node counts that "frame_replaced") instead of queueing latency.
"""

from __future__ import annotations

import threading


class LatestFrameSlot:
    """Holds only the newest unprocessed item: a producer ``put``s, a worker ``take``s.

    Putting while an item is still waiting replaces it and counts a drop (inference slower than input).
    ``close`` wakes every waiting ``take`` (for shutdown). Thread-safe.
    """

    def __init__(self):
        self._condition = threading.Condition()
        self._item = None
        self._has_item = False
        self._closed = False
        self._dropped = 0
        self._accepted = 0

    def put(self, item) -> bool:
        """Store ``item``; returns True when it replaced an unprocessed one (counted in ``dropped``)."""
        with self._condition:
            replaced = self._has_item
            if replaced:
                self._dropped += 1
            self._item, self._has_item = item, True
            self._accepted += 1
            self._condition.notify()
            return replaced

    def take(self, timeout: float | None = 0.0):
        """The waiting item (removing it), or None after ``timeout`` s (None = wait forever) or on close."""
        with self._condition:
            if timeout is None or timeout > 0:
                self._condition.wait_for(lambda: self._has_item or self._closed, timeout=timeout)
            if not self._has_item:
                return None
            item, self._item, self._has_item = self._item, None, False
            return item

    def close(self) -> None:
        """Wake all waiters; later ``take`` calls still return a waiting item, then None without waiting."""
        with self._condition:
            self._closed = True
            self._condition.notify_all()

    @property
    def closed(self) -> bool:
        with self._condition:
            return self._closed

    @property
    def dropped(self) -> int:
        """Items replaced before a worker took them."""
        with self._condition:
            return self._dropped

    @property
    def accepted(self) -> int:
        """Items ever put."""
        with self._condition:
            return self._accepted
