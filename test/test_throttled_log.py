"""ThrottledLog: one message per key and period, the held-back count on the next one."""

from __future__ import annotations

import time

from flexjoint_common.ros.throttled_log import ThrottledLog


class _Logger:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warn(self, message: str) -> None:
        self.lines.append(("warn", message))

    def error(self, message: str) -> None:
        self.lines.append(("error", message))


def test_one_message_per_key_and_period_then_the_count_held_back() -> None:
    logger = _Logger()
    log = ThrottledLog(logger, period=0.2)
    assert log("warn", "a", "first")
    assert not any(log("warn", "a", f"again {i}") for i in range(5))
    assert log("error", "b", "other key")  # keys are independent
    time.sleep(0.25)
    assert log("warn", "a", "later")
    assert logger.lines == [
        ("warn", "first"),
        ("error", "other key"),
        ("warn", "later (and 5 more since the last report)"),
    ]


def test_per_call_period() -> None:
    logger = _Logger()
    log = ThrottledLog(logger, period=10.0)
    log("warn", "k", "x", period=0.01)
    time.sleep(0.02)
    assert log("warn", "k", "y")  # the 10 ms period of the first call has passed
    assert not log("warn", "k", "held")  # the default 10 s one now
    assert logger.lines == [("warn", "x"), ("warn", "y")]
