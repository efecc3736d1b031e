"""The contract's command semantics (CONTRACT.md, "Command semantics"), without ROS.

:class:`CommandGate` sits between the command topics and the plant. It validates each command
whole, saturates it, holds the latest valid one (zero-order hold), judges the per-step deadline,
and runs the arm's state machine::

    waiting --first valid command--> running --max_missed_commands misses--> fault
       ^                                                                       |
       +------------------------------- reset() -------------------------------+

Timeline of one step (the node's loop)::

    publish sample k (stamp s_k)  ...commands arrive...  tick(s_k) -> Applied  step  publish k+1

``tick(s_k)`` is called once per step, just before the step from sample k to sample k + 1. The
command computed from sample k (stamp s_k) is on time if it was accepted since the previous tick;
otherwise the step is *missed* and reuses the held command (counted in ``running`` only).
A tick that comes late (the loop stalled) counts the periods it skipped as missed deadlines too.

ros2_control-style arrays (``offer_array``) carry no stamp. Unless the caller supplies one, such a
command is judged by arrival: accepted between two ticks, it counts as the command computed from
the latest sample published before the next tick (so it is on time for that tick), and it never
fails the stale-stamp rule. Stamped commands keep the stale-stamp floor for both inputs.

Conventions: torques are in the configuration's joint order [N m]; stamps are integer ns; the
gate is not thread-safe (the node serialises calls).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.contract import FAULT, RUNNING, WAITING

__all__ = ["IGNORED_IN_FAULT", "REJECT_REASONS", "Applied", "CommandGate", "Verdict"]

Array = NDArray[np.float64]

#: Why a command can be rejected (each counted separately in ``status()`` as ``rejected.<r>``).
REJECT_REASONS = (
    "malformed",
    "position_not_empty",
    "velocity_not_empty",
    "size_mismatch",
    "duplicate_joint",
    "unknown_joint",
    "missing_joint",
    "non_finite",
    "stale_stamp",
)
#: Verdict.reason of a command that arrives while the fault is latched (ignored, not rejected).
IGNORED_IN_FAULT = "ignored_in_fault"

_ARRIVAL = 1 << 63  # deadline stamp of an unstamped command: on time for the next tick


def _frozen(a: Array) -> Array:
    a.setflags(write=False)
    return a


def _as_vector(values: Any) -> Array | None:
    """A float copy of ``values`` (U is frozen and held), or None if they are not numbers."""
    try:
        a = np.asarray(values)
    except (TypeError, ValueError):
        return None
    if a.dtype.kind not in "fiu":
        return None
    return np.array(a, dtype=float)


@dataclass(frozen=True, slots=True)
class Verdict:
    """Outcome of one offered command."""

    accepted: bool
    reason: str = ""  # "" if accepted, one of REJECT_REASONS, or IGNORED_IN_FAULT
    detail: str = ""  # human-readable explanation of a rejection
    saturated: bool = False  # accepted, with at least one torque clipped to the limit
    U: Array | None = None  # accepted torque after saturation, configuration order [N m]


@dataclass(frozen=True, slots=True)
class Applied:
    """What the plant does over the coming step."""

    U: Array  # torque applied over the step [N m] (zeros when braked); read-only
    brake: bool  # motor brakes engaged: θ held, θ̇ = 0
    missed: bool  # the step's deadline was missed (running only)
    state: str  # gate state after this tick: waiting | running | fault


class CommandGate:
    """Zero-order hold, validation, saturation, deadline and brake-fault latch of CONTRACT.md.

    Parameters
    ----------
    joint_names
        The arm's joints, in the configuration's order (the order of ``Applied.U``).
    torque_limit
        |U_i| limits [N m], one per joint, > 0.
    max_missed_commands
        Consecutive missed deadlines that latch the fault (the last one still reuses U).
    array_joints
        Order of ``offer_array`` values (ros2_control ``joints`` parameter); default
        ``joint_names``. Must be a permutation of ``joint_names``.
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        torque_limit: Sequence[float],
        max_missed_commands: int = 20,
        array_joints: Sequence[str] | None = None,
    ) -> None:
        names = tuple(joint_names)
        n = len(names)
        if n == 0 or len(set(names)) != n or not all(isinstance(s, str) for s in names):
            raise ValueError(f"joint_names must be unique strings, got {list(names)}")
        limit = np.array(torque_limit, dtype=float).reshape(-1)
        if limit.shape != (n,) or not np.all(np.isfinite(limit)) or np.any(limit <= 0.0):
            raise ValueError(f"torque_limit must be {n} finite values > 0, got {list(limit)}")
        if isinstance(max_missed_commands, bool) or int(max_missed_commands) < 1:
            raise ValueError(f"max_missed_commands must be >= 1, got {max_missed_commands}")
        order = names if array_joints is None else tuple(array_joints)
        if sorted(order) != sorted(names) or len(set(order)) != n:
            raise ValueError(
                f"array_joints must be a permutation of {list(names)}, got {list(order)}"
            )
        self._names = names
        self._names_list = list(names)
        self._index = {s: i for i, s in enumerate(names)}
        self._limit = _frozen(limit)
        self._limit_list = limit.tolist()  # the per-command checks on floats (2.5x cheaper)
        self._max_missed = int(max_missed_commands)
        self._array_joints = order
        # values[k] belongs to joint array_joints[k]: U[perm[k]] = values[k]
        self._array_perm = np.array([self._index[s] for s in order], dtype=np.intp)
        self._array_identity = order == names
        self._zero = _frozen(np.zeros(n))
        self._state = WAITING
        self._U = self._zero  # held command (zero-order hold)
        self._stamp_ns: int | None = None  # stamp of the latest stamped valid command
        self._pending: int | None = None  # deadline stamp of a command accepted since the tick
        self._fault_reason = ""
        self._last_rejection = ""
        self.commands_received = 0
        self.commands_rejected = 0
        self.commands_saturated = 0
        self.commands_missed = 0
        self.commands_ignored = 0
        self.consecutive_missed = 0
        self.overruns = 0
        self.ticks = 0
        self.rejected_by_reason: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)

    # --- inputs ---------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def array_joints(self) -> tuple[str, ...]:
        return self._array_joints

    @property
    def state(self) -> str:
        return self._state

    @property
    def fault_reason(self) -> str:
        return self._fault_reason

    @property
    def held(self) -> Array:
        """The held command U [N m] (configuration order; zeros before the first command)."""
        return self._U

    def offer(
        self,
        names: Sequence[str],
        effort: Sequence[float] | Array,
        position_len: int = 0,
        velocity_len: int = 0,
        stamp_ns: int | None = None,
    ) -> Verdict:
        """Offer a ``motor_command`` (JointState): matched by name, validated whole.

        ``stamp_ns`` is the stamp of the sample it was computed from; ``None`` judges it by
        arrival, like an array command.
        """
        self.commands_received += 1
        if self._state == FAULT:
            self.commands_ignored += 1
            return Verdict(False, IGNORED_IN_FAULT, "fault latched: command ignored until reset")
        if position_len:
            return self._reject("position_not_empty", f"position has {position_len} entries")
        if velocity_len:
            return self._reject("velocity_not_empty", f"velocity has {velocity_len} entries")
        names = list(names)
        e = _as_vector(effort)
        if e is None:
            return self._reject("non_finite", "effort values are not numbers")
        if e.ndim != 1 or e.shape[0] != len(names):
            return self._reject("size_mismatch", f"{len(names)} names but {e.size} effort values")
        if names == self._names_list:
            U = e
        else:
            U = self._by_name(names, e)
            if isinstance(U, Verdict):
                return U
        return self._accept(U, stamp_ns)

    def offer_array(self, values: Sequence[float] | Array, stamp_ns: int | None = None) -> Verdict:
        """Offer an ``effort_controller/commands`` array, ordered by ``array_joints``.

        Without ``stamp_ns`` the deadline is judged by arrival (see the module docstring).
        """
        self.commands_received += 1
        if self._state == FAULT:
            self.commands_ignored += 1
            return Verdict(False, IGNORED_IN_FAULT, "fault latched: command ignored until reset")
        e = _as_vector(values)
        if e is None:
            return self._reject("non_finite", "values are not numbers")
        n = len(self._names)
        if e.ndim != 1 or e.shape[0] != n:
            return self._reject("size_mismatch", f"expected {n} values, got {e.size}")
        if self._array_identity:
            U = e
        else:
            U = np.empty(n)
            U[self._array_perm] = e
        return self._accept(U, stamp_ns)

    def offer_malformed(self, detail: str) -> Verdict:
        """A command that could not even be decoded (e.g. bad serialized bytes): rejected."""
        self.commands_received += 1
        if self._state == FAULT:
            self.commands_ignored += 1
            return Verdict(False, IGNORED_IN_FAULT, "fault latched: command ignored until reset")
        return self._reject("malformed", detail)

    def _by_name(self, names: Sequence[str], e: Array) -> Array | Verdict:
        n = len(self._names)
        if len(set(names)) != len(names):
            dup = sorted({s for s in names if list(names).count(s) > 1})
            return self._reject("duplicate_joint", f"duplicated joint names {dup}")
        unknown = [s for s in names if s not in self._index]
        if unknown:
            return self._reject("unknown_joint", f"unknown joint names {unknown}")
        if len(names) != n:
            missing = [s for s in self._names if s not in names]
            return self._reject("missing_joint", f"missing joint names {missing}")
        U = np.empty(n)
        for s, v in zip(names, e, strict=True):
            U[self._index[s]] = v
        return U

    def _accept(self, U: Array, stamp_ns: int | None) -> Verdict:
        values = U.tolist()  # a few joints: plain floats beat numpy's per-call overhead
        if not all(map(math.isfinite, values)):
            bad = [self._names[i] for i in np.flatnonzero(~np.isfinite(U))]
            return self._reject("non_finite", f"non-finite torque for {bad}")
        if stamp_ns is not None:
            stamp_ns = int(stamp_ns)
            if self._stamp_ns is not None and stamp_ns < self._stamp_ns:
                return self._reject(
                    "stale_stamp",
                    f"stamp {stamp_ns} ns older than the applied command's {self._stamp_ns} ns",
                )
        saturated = any(abs(u) > lim for u, lim in zip(values, self._limit_list, strict=True))
        if saturated:
            U = np.clip(U, -self._limit, self._limit)
            self.commands_saturated += 1
        _frozen(U)
        self._U = U
        if stamp_ns is None:
            self._pending = _ARRIVAL
        else:
            self._stamp_ns = stamp_ns
            self._pending = stamp_ns if self._pending is None else max(self._pending, stamp_ns)
        if self._state == WAITING:
            self._state = RUNNING
        return Verdict(True, saturated=saturated, U=U)

    def _reject(self, reason: str, detail: str) -> Verdict:
        self.commands_rejected += 1
        self.rejected_by_reason[reason] += 1
        self._last_rejection = f"{reason}: {detail}"
        return Verdict(False, reason, detail)

    # --- the step ---------------------------------------------------------------------------
    def command_ready(self, sample_stamp_ns: int) -> bool:
        """True if the command for the sample stamped ``sample_stamp_ns`` has arrived."""
        return self._pending is not None and self._pending >= sample_stamp_ns

    def tick(self, sample_stamp_ns: int, skipped: int = 0) -> Applied:
        """Decide the coming step, once per step; ``sample_stamp_ns`` = stamp of sample k.

        ``skipped``: whole periods that passed since the previous tick without one (a loop that
        started late, realtime); each is a missed deadline, as a catch-up step would be, so the
        held command is never applied more than ``max_missed_commands`` periods after the
        deadline it met: a tick that would go beyond brakes at once (fault).
        """
        self.ticks += 1
        on_time = self.command_ready(sample_stamp_ns)
        self._pending = None
        if self._state != RUNNING:
            return Applied(self._zero, True, False, self._state)
        skipped = max(int(skipped), 0)
        if on_time and not skipped:
            self.consecutive_missed = 0
            return Applied(self._U, False, False, RUNNING)
        missed = skipped + (0 if on_time else 1)
        self.commands_missed += missed
        self.consecutive_missed = (0 if on_time else self.consecutive_missed) + missed
        if self.consecutive_missed >= self._max_missed:
            self._state = FAULT
            late = f", {skipped} of them skipped periods of a late tick" if skipped else ""
            self._fault_reason = (
                f"{self.consecutive_missed} consecutive missed command deadlines{late} "
                f"(max_missed_commands = {self._max_missed})"
            )
            if self.consecutive_missed > self._max_missed:  # the held command is too old
                return Applied(self._zero, True, True, FAULT)
        return Applied(self._U, False, True, self._state)

    def hold(self) -> Applied:
        """A tick with no new sample to answer (its publication is still in transit:
        :mod:`flexjoint_sim.publication`): the held command, or the brakes, and never a miss; a
        command accepted since the last judged tick stays pending for the next one."""
        self.ticks += 1
        if self._state != RUNNING:
            return Applied(self._zero, True, False, self._state)
        return Applied(self._U, False, False, RUNNING)

    def latch_fault(self, reason: str) -> None:
        """Latch the fault for a reason outside the command path (e.g. a plant error)."""
        self._state = FAULT
        self._fault_reason = str(reason) or "fault"
        self._pending = None

    def note_overrun(self, count: int = 1) -> None:
        """Count loop ticks that started more than one period late (the node measures them)."""
        self.overruns += int(count)

    def reset(self) -> tuple[bool, str]:
        """``reset_fault``: fault → waiting (brakes stay engaged until a new valid command).

        The held command is dropped; the stale-stamp floor is kept, so a command older than one
        applied before the fault is still refused. Calling it in ``waiting`` succeeds and
        changes nothing; in ``running`` it is refused (there is no fault to reset).
        """
        if self._state == FAULT:
            reason = self._fault_reason
            self._state = WAITING
            self._fault_reason = ""
            self._U = self._zero
            self._pending = None
            self.consecutive_missed = 0
            return True, f"fault cleared ({reason}); waiting for a command"
        if self._state == WAITING:
            return True, "no fault latched; already waiting for a command"
        return False, "no fault latched; the arm is running"

    # --- diagnostics ----------------------------------------------------------------------
    def status(self, rate_hz: float = math.nan) -> dict[str, Any]:
        """Diagnostic values: the contract's keys first (CONTRACT.md ``diagnostics``), then extras.

        ``commands_received`` counts every offered command (valid, rejected or ignored);
        ``rejected.<reason>`` break ``commands_rejected`` down.
        """
        out: dict[str, Any] = {
            "state": self._state,
            "fault_reason": self._fault_reason,
            "rate_hz": float(rate_hz),
            "overruns": self.overruns,
            "commands_received": self.commands_received,
            "commands_rejected": self.commands_rejected,
            "commands_saturated": self.commands_saturated,
            "commands_missed": self.commands_missed,
            "consecutive_missed": self.consecutive_missed,
            "commands_ignored": self.commands_ignored,
            "max_missed_commands": self._max_missed,
            "last_rejection": self._last_rejection,
        }
        for reason, count in self.rejected_by_reason.items():
            out[f"rejected.{reason}"] = count
        return out
