"""Rate-limited logging for the nodes' error paths (no ROS import: it takes the node's logger).

rclpy's ``throttle_duration_sec`` costs about 0.2 ms per call even when it prints nothing
(measured: 216 µs per suppressed call, against 0.8 µs for a disabled debug call), a fifth of the
1 kHz period: a storm of bad messages would then starve the node. :class:`ThrottledLog` keeps
the decision in Python: at most one message per key and period, then the count it held back.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

__all__ = ["ThrottledLog"]


class ThrottledLog:
    """``log(level, key, message)``: ``logger.<level>(message)`` at most once per ``period``
    seconds and key; the next one that prints says how many were held back meanwhile.

    ``clock_ns`` is the time source (monotonic nanoseconds; injected by tests)."""

    def __init__(
        self,
        logger: Any,
        period: float = 1.0,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._logger = logger
        self._clock_ns = clock_ns
        self._period_ns = round(period * 1e9)
        self._due: dict[str, int] = {}
        self._held: dict[str, int] = {}

    def __call__(self, level: str, key: str, message: str, period: float | None = None) -> bool:
        """Log (True) or hold back (False) ``message`` under ``key``."""
        now = self._clock_ns()
        if now < self._due.get(key, 0):
            self._held[key] = self._held.get(key, 0) + 1
            return False
        held = self._held.pop(key, 0)
        self._due[key] = now + (self._period_ns if period is None else round(period * 1e9))
        if held:
            message += f" (and {held} more since the last report)"
        # one call site per severity: rclpy identifies a log call by its line and refuses one
        # line used with two severities
        if level == "error":
            self._logger.error(message)
        elif level == "warn":
            self._logger.warn(message)
        elif level == "info":
            self._logger.info(message)
        else:
            raise ValueError(f"ThrottledLog: unknown level {level!r}")
        return True
