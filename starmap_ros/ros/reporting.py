"""Drops, warnings and errors of the node: counted in its ``NodeStats`` and logged, throttled per reason.

rclpy throttles a log call per call site, which would hide one reason behind another (a flood of bad images
would silence the first zero-stamp warning), so the throttle here is kept per reason key. Counted drops go to
``NodeStats.dropped`` under the reason; the message becomes the latest warning or error of /diagnostics.
"""

from __future__ import annotations

import threading
import time

THROTTLE_S = 5.0  # s between repeats of one message (per reason)


class Reporter:
    """Counts and logs drops for the node. stats: NodeStats; logger: an rclpy logger. Thread-safe."""

    def __init__(self, stats, logger, throttle_s: float = THROTTLE_S, clock=time.monotonic):
        self.stats = stats
        self.logger = logger
        self.throttle_s = float(throttle_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._last_logged: dict[str, float] = {}

    def should_log(self, key: str) -> bool:
        """True at most once per ``throttle_s`` seconds for each ``key``."""
        now = self._clock()
        with self._lock:
            if now - self._last_logged.get(key, -self.throttle_s) < self.throttle_s:
                return False
            self._last_logged[key] = now
            return True

    def error(self, reason: str, message: str, count: bool = True) -> None:
        """An error: counted as a drop for ``reason`` (unless ``count`` is False) and logged."""
        if count:
            self.stats.dropped(reason)
        self.stats.error(message)
        if self.should_log(reason):
            self.logger.error(message)

    def warn(self, reason: str, message: str, count: bool = True) -> None:
        """A warning: counted as a drop for ``reason`` (unless ``count`` is False) and logged."""
        if count:
            self.stats.dropped(reason)
        self.stats.warning(message)
        if self.should_log(reason):
            self.logger.warning(message)
