"""A diverging Lyapunov function, detected: V (6) risen too far above its value at the start.

Along the closed loop, V is non-increasing on free and constrained phases (passivity) and jumps
only a little at the switches (≤ 0.7 in the paper run, which starts at V = 3.3). A rise of
``control.V_rise_limit`` above its value at the task's first sample is therefore a divergence
(a loaded machine's late commands, a model far from the arm), which the controller node reacts
to (``control.V_rise_action``). Relative to the start, so that a task that begins far from the
nominal (after a fault, the arm braked wherever it was) is not taken for one.
"""

from __future__ import annotations

import math

__all__ = ["VRiseGuard"]


class VRiseGuard:
    """``check(V)`` per sample of one task: True once V > V(first sample) + ``limit``."""

    def __init__(self, limit: float) -> None:
        if not (limit >= 0.0 and math.isfinite(limit)):
            raise ValueError(f"V_rise_limit must be finite and >= 0, got {limit}")
        self.limit = float(limit)  # 0: no limit
        self.V_start: float | None = None

    def reset(self) -> None:
        """A new task: the next sample's V is the reference."""
        self.V_start = None

    def check(self, V: float) -> bool:
        if self.V_start is None:
            self.V_start = float(V)
        return self.limit > 0.0 and V > self.V_start + self.limit
