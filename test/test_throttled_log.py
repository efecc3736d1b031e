"""ThrottledLog: one message per key and period, the held-back count on the next one."""

from __future__ import annotations

import pytest

from flexjoint_common.ros.throttled_log import ThrottledLog


class _Logger:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warn(self, message: str) -> None:
        self.lines.append(("warn", message))

    def error(self, message: str) -> None:
        self.lines.append(("error", message))


class _Clock:
    """A monotonic clock the test moves by hand [ns]."""

    def __init__(self) -> None:
        self.now = 1_000_000_000

    def __call__(self) -> int:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += round(seconds * 1e9)


def test_one_message_per_key_and_period_then_the_count_held_back() -> None:
    logger, clock = _Logger(), _Clock()
    log = ThrottledLog(logger, period=0.2, clock_ns=clock)
    assert log("warn", "a", "first")
    assert not any(log("warn", "a", f"again {i}") for i in range(5))
    assert log("error", "b", "other key")  # keys are independent
    clock.advance(0.199)
    assert not log("warn", "a", "still within the period")
    clock.advance(0.001)  # exactly one period after the first: due again
    assert log("warn", "a", "later")
    assert logger.lines == [
        ("warn", "first"),
        ("error", "other key"),
        ("warn", "later (and 6 more since the last report)"),
    ]


def test_per_call_period() -> None:
    logger, clock = _Logger(), _Clock()
    log = ThrottledLog(logger, period=10.0, clock_ns=clock)
    log("warn", "k", "x", period=0.01)
    clock.advance(0.01)
    assert log("warn", "k", "y")  # the 10 ms period of the first call has passed
    clock.advance(9.999)
    assert not log("warn", "k", "held")  # the default 10 s one now
    clock.advance(0.001)
    assert log("warn", "k", "z")
    assert logger.lines == [
        ("warn", "x"), ("warn", "y"), ("warn", "z (and 1 more since the last report)")
    ]


def test_unknown_level_is_refused() -> None:
    log = ThrottledLog(_Logger(), clock_ns=_Clock())
    with pytest.raises(ValueError, match="unknown level 'debug'"):
        log("debug", "k", "m")
