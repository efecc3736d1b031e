"""When the arm's samples go out: decimation, transport delay and jitter, like other hardware.

The plant steps every h; a sample (the four state topics, one stamp) is taken after every
``publish_every``-th step, so the sample period is T = N·h (a UR-class 500 Hz arm from a 1 kHz
plant: N = 2). Each sample is *taken* at its stamp (the time of the sample, CONTRACT.md) and
*released* (published) d_k later::

    d_k = transport_delay + jitter · (1 + v_k),   v_k uniform in [−1, 1] (seeded)

i.e. ±``jitter`` around a mean delay of ``transport_delay + jitter``; releases keep the order of
the samples (one link is FIFO), so stamps stay strictly increasing on the wire.

Deadlines scale with T and start at the release: the command gate ticks once per sample period,
and the tick requires the command answering the newest sample released before it
(:meth:`PublicationQueue.required`). A tick after which no new sample was released cannot be
answered and is not judged (the held command goes on, no miss). With no delay and no jitter,
every tick requires the sample taken just before it: the contract's rule, unchanged.

Time base: integer ns of whatever clock the caller uses (wall clock in realtime, sim time in
lockstep, where the node releases before the tick at sim time τ every sample due before
τ + T: the tick's wall-clock equivalent).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

__all__ = ["PublicationQueue", "PublicationTiming"]

P = TypeVar("P")


@dataclass(frozen=True, slots=True)
class PublicationTiming:
    """Sample period and release delays [ns] (from ``simulator.*``, see the module docstring)."""

    h_ns: int
    publish_every: int = 1
    delay_ns: int = 0
    jitter_ns: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.h_ns <= 0 or self.publish_every < 1 or self.delay_ns < 0 or self.jitter_ns < 0:
            raise ValueError(f"invalid publication timing {self}")

    @property
    def period_ns(self) -> int:
        """The sample period T = N·h [ns]."""
        return self.h_ns * self.publish_every

    @property
    def immediate(self) -> bool:
        """No delay and no jitter: every sample is released when it is taken."""
        return self.delay_ns == 0 and self.jitter_ns == 0


class PublicationQueue(Generic[P]):
    """FIFO of samples in transit: :meth:`push` when taken, :meth:`pop_due` when released."""

    def __init__(self, timing: PublicationTiming) -> None:
        self.timing = timing
        self._rng = np.random.default_rng(timing.seed)
        self._queue: deque[tuple[int, int, P]] = deque()  # (release, stamp, payload)
        self._last_release = -(1 << 62)
        self.released_stamp_ns = -1  # stamp of the newest released sample
        self._judged_stamp_ns = -1  # stamp the previous judged tick required

    def delay(self) -> int:
        """The next sample's release delay d_k [ns]."""
        t = self.timing
        if t.jitter_ns == 0:
            return t.delay_ns
        return t.delay_ns + round(t.jitter_ns * (1.0 + self._rng.uniform(-1.0, 1.0)))

    def push(self, stamp_ns: int, taken_ns: int, payload: P) -> None:
        """A sample taken at ``taken_ns`` (caller's clock), stamped ``stamp_ns``."""
        release = max(taken_ns + self.delay(), self._last_release)
        self._last_release = release
        self._queue.append((release, stamp_ns, payload))

    def pop_due(self, now_ns: int) -> list[P]:
        """Payloads released at or before ``now_ns``, in order (the newest's stamp is kept)."""
        out: list[P] = []
        q = self._queue
        while q and q[0][0] <= now_ns:
            _, stamp, payload = q.popleft()
            self.released_stamp_ns = stamp
            out.append(payload)
        return out

    def due_before_tick(self, tick_ns: int) -> list[P]:
        """Lockstep (sim time): what is released before the tick at ``tick_ns``, i.e. due
        before ``tick_ns`` + T, the tick's wall-clock equivalent (the step it decides is
        computed at its end)."""
        return self.pop_due(tick_ns + self.timing.period_ns - 1)

    def flush(self) -> list[P]:
        """Release everything in transit now (an arm held in waiting / fault: time stands)."""
        return self.pop_due(1 << 62)

    def clear(self) -> None:
        """Drop what is in transit (the state topics stop)."""
        self._queue.clear()

    @property
    def next_release_ns(self) -> int | None:
        """Release time of the oldest sample in transit, or None."""
        return self._queue[0][0] if self._queue else None

    def __len__(self) -> int:
        return len(self._queue)

    def required(self) -> int | None:
        """Stamp of the sample the coming tick must have the command of, or None if no new
        sample was released since the previous judged tick (the tick is not judged)."""
        stamp = self.released_stamp_ns
        if stamp < 0 or stamp == self._judged_stamp_ns:
            return None
        return stamp

    def judge(self) -> int | None:
        """:meth:`required`, marked as judged by the coming tick."""
        stamp = self.required()
        if stamp is not None:
            self._judged_stamp_ns = stamp
        return stamp
