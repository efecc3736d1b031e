"""The controller's replica of the supervisor's phase machine, kept in step by ``task_phase``.

Both nodes run the same deterministic :class:`~.phase_machine.PhaseMachine` on the same samples, so
they normally switch on the same sample. They part when the controller misses samples (it
answers the newest one when it falls behind), joins a task late, or sees a sample the supervisor
lost. Each ``task_phase`` message therefore carries the supervisor's whole machine state after
that sample (:func:`snapshot`, JSON: the current phase, event index, segment with its blend's end
jets, force blend, settle dwell, last cycle and detachment), and :class:`Replica` pairs the
supervisor's announcements with its own transitions by sample stamp: on a disagreement after
the replica lost samples (a gap in the stamps it saw: more than 1.5 times the shortest step
seen) or joined the task late, it takes the supervisor's state (:func:`restore`), so no such
disagreement outlives the supervisor's next message. A replica that saw every sample since it
last agreed keeps its own state: the supervisor, then, is the one that lost samples. Nothing
here imports ROS.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexjoint_common.sample import Sample
from flexjoint_control.config import ControlParams, TaskParams
from flexjoint_control.law.signals import Phase, Reference
from flexjoint_control.task.blends import Blend7
from flexjoint_control.task.phase_machine import CycleRecord, DetachRecord, PhaseMachine, _Segment
from flexjoint_control.task.plan import TaskPlan

__all__ = ["Announcement", "Replica", "restore", "snapshot"]

NS = 1_000_000_000
#: PhaseMachine fields :func:`snapshot` carries (or that are configuration / history only);
#: a test fails if the machine gains a field this module does not know.
STATE_FIELDS = ("phase", "active", "cycle", "cycles", "detaches", "_event", "_seg",
                "_settle_since", "_settle_armed", "_settle_band", "_reason", "failure",
                "_force_blend")  # fmt: skip
CONFIG_FIELDS = ("plan", "task", "control", "transitions", "timeouts")


def _floats(a: Any) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=float).ravel()]


def snapshot(m: PhaseMachine) -> dict[str, Any]:
    """The machine's state as plain JSON values (floats round-trip exactly through ``json``)."""
    seg = m._seg
    blend = None
    if seg.blend is not None:
        b = seg.blend
        blend = {"t0": b.t0, "t1": b.t1, "d": b.d, "start": _floats(b.start_jet),
                 "end": _floats(b.end_jet)}  # fmt: skip
    fb = m._force_blend
    c = m.cycles[-1] if m.cycles else None
    d = m.detaches[-1] if m.detaches else None
    return {
        "phase": m.phase.value,
        "active": list(m.active),
        "cycle": m.cycle,
        "event": m._event,
        "settle_since": m._settle_since,
        "settle_armed": m._settle_armed,
        "settle_band": None if m._settle_band is None else [_floats(b) for b in m._settle_band],
        "reason": m._reason,
        "failure": m.failure,
        "force_blend": None if fb is None else [fb[0], fb[1], _floats(fb[2])],
        "seg": {"kind": seg.kind, "S": list(seg.S), "blend": blend, "blend_end": seg.blend_end,
                "depth": seg.depth, "new": list(seg.new), "released": list(seg.released),
                "remaining": list(seg.remaining)},
        "last_cycle": None if c is None else {
            "k": c.k, "round": c.round, "added": list(c.added), "tau_0": c.tau_0,
            "tau_1": c.tau_1, "V_tau_0": c.V_tau_0, "depth": c.depth, "t_0": c.t_0, "t_f": c.t_f,
            "timed_out": c.timed_out},
        "last_detach": None if d is None else {
            "round": d.round, "removed": list(d.removed), "t_ramp": d.t_ramp,
            "t_release": d.t_release, "t_d": d.t_d, "timed_out": d.timed_out},
    }  # fmt: skip


def _indices(values: Any, m: int, what: str) -> tuple[int, ...]:
    out = tuple(int(i) for i in values)
    if any(not 0 <= i < m for i in out):
        raise ValueError(f"{what}: constraint index out of range in {list(out)}")
    return out


def restore(m: PhaseMachine, snap: Mapping[str, Any]) -> None:
    """Set the machine's state to a :func:`snapshot` (history before its last cycle and
    detachment is kept, later records replaced). ValueError if the snapshot is malformed; the
    machine is then unchanged."""
    try:
        n = len(m.names)
        s = snap["seg"]
        b = s["blend"]
        blend = None
        if b is not None:
            d = int(b["d"])
            blend = Blend7(float(b["t0"]), float(b["t1"]),
                           np.reshape(np.asarray(b["start"], dtype=float), (-1, d)),
                           np.reshape(np.asarray(b["end"], dtype=float), (-1, d)))  # fmt: skip
        seg = _Segment(
            str(s["kind"]), S=_indices(s["S"], n, "seg.S"), blend=blend,
            blend_end=float(s["blend_end"]), depth=float(s["depth"]),
            new=_indices(s["new"], n, "seg.new"), released=_indices(s["released"], n, "released"),
            remaining=_indices(s["remaining"], n, "seg.remaining"),
        )  # fmt: skip
        fb = snap["force_blend"]
        force_blend = None if fb is None else (float(fb[0]), float(fb[1]),
                                               np.asarray(fb[2], dtype=float))  # fmt: skip
        if force_blend is not None and force_blend[2].shape != (n,):
            raise ValueError("force_blend: wrong number of forces")
        c, d = snap["last_cycle"], snap["last_detach"]
        cycle = None if c is None else CycleRecord(
            int(c["k"]), int(c["round"]), tuple(c["added"]), float(c["tau_0"]),
            float(c["tau_1"]), float(c["V_tau_0"]), float(c["depth"]), c["t_0"], c["t_f"],
            bool(c["timed_out"]))
        detach = None if d is None else DetachRecord(
            int(d["round"]), tuple(d["removed"]), float(d["t_ramp"]), float(d["t_release"]),
            d["t_d"], bool(d["timed_out"]))  # fmt: skip
        phase = Phase(snap["phase"])
        active = _indices(snap["active"], n, "active")
        settle = snap["settle_since"]
        settle = None if settle is None else float(settle)
        band = snap["settle_band"]
        band = None if band is None else tuple(np.asarray(b, dtype=float) for b in band)
        if band is not None and (len(band) != 2 or any(b.shape != (n,) for b in band)):
            raise ValueError("settle_band: wrong shape")
        armed, reason, failure = bool(snap["settle_armed"]), str(snap["reason"]), str(
            snap["failure"])
        event, cyc = int(snap["event"]), int(snap["cycle"])
    except (KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"phase machine snapshot: {type(exc).__name__}: {exc}") from None
    m.phase, m.active, m.cycle, m._event = phase, active, cyc, event
    m._seg, m._settle_since, m._force_blend = seg, settle, force_blend
    m._settle_armed, m._settle_band, m._reason, m.failure = armed, band, reason, failure
    if cycle is not None:
        m.cycles[:] = [r for r in m.cycles if r.k < cycle.k] + [cycle]
    if detach is not None:
        m.detaches[:] = [r for r in m.detaches if r.t_ramp < detach.t_ramp] + [detach]


@dataclass(frozen=True, slots=True)
class Announcement:
    """One ``task_phase`` transition: the sample's stamp, (cycle, phase, active names), and the
    supervisor's machine state after it (None if the message carries none)."""

    stamp_ns: int
    key: tuple[int, str, tuple[str, ...]]
    state: Mapping[str, Any] | None = None

    @classmethod
    def from_message(cls, data: Mapping[str, Any]) -> Announcement:
        """From a parsed task_phase JSON object; ValueError / KeyError / TypeError if malformed."""
        stamp = data.get("stamp_ns")
        if isinstance(stamp, bool) or not isinstance(stamp, int):
            stamp = round(float(data["stamp"]) * NS)
        state = data.get("machine")
        key = (int(data["cycle"]), str(data["phase"]), tuple(str(a) for a in data["active"]))
        return cls(int(stamp), key, state if isinstance(state, Mapping) else None)


class Replica:
    """A PhaseMachine of one task, following the supervisor's announcements.

    :meth:`update` is the machine's (one sample, in stamp order); :meth:`announce` takes the
    supervisor's ``task_phase`` transitions. :meth:`_reconcile` pairs both by stamp; a pair that
    differs, an announcement the replica did not make, or one it made alone is a disagreement;
    if the replica lost samples since it last took the supervisor's state (or since the task's
    start), it takes the state of the supervisor's latest announcement already due (stamp ≤
    the last sample seen). ``on_disagreement(text)`` is called for each one.
    """

    def __init__(
        self, plan: TaskPlan, task: TaskParams, control: ControlParams, origin_ns: int,
        on_disagreement: Callable[[str], None] = lambda text: None,
    ) -> None:  # fmt: skip
        self.machine = PhaseMachine(plan, task, control)
        self.origin_ns = int(origin_ns)
        self.last_stamp = -1
        self.agreements = self.disagreements = self.resyncs = 0
        self.lost = False  # a gap in the stamps seen since the last restore (or a late join)
        self._step = float("inf")  # the shortest step between stamps seen [ns]
        self._on_disagreement = on_disagreement
        self._ann: deque[Announcement] = deque()
        self._rep: deque[tuple[int, tuple[int, str, tuple[str, ...]]]] = deque()

    def join(self, first: Announcement) -> bool:
        """The first announcement seen of this task: False if it is the task's start, else (a
        late join) its state is taken at once when it has one (True)."""
        if first.stamp_ns == self.origin_ns and first.key[1] == Phase.FREE.value:
            return False
        if first.state is not None and self._restore(first):
            return True
        self._ann.append(first)  # no state to take: reported as disagreements
        self.lost = True
        return True

    def update(self, sample: Sample, stamp_ns: int, V_of: Callable[[Reference], float]
               ) -> Reference:  # fmt: skip
        m = self.machine
        n = len(m.transitions)
        ref = m.update(sample, V_of)
        d = stamp_ns - self.last_stamp
        if self.last_stamp >= 0 and d > 0:
            if d < self._step:
                self._step = d
            elif d > 1.5 * self._step:
                self.lost = True
        self.last_stamp = stamp_ns
        for ps in m.transitions[n:]:
            self._rep.append((stamp_ns, (ps.cycle, ps.phase.value, tuple(ps.active))))
        if self._ann or self._rep:
            if self._reconcile():
                ref = m.reference(sample.t)  # this sample's reference in the adopted state
        return ref

    def announce(self, a: Announcement) -> None:
        self._ann.append(a)
        self._reconcile()

    def _disagree(self, text: str) -> None:
        self.disagreements += 1
        self._on_disagreement(text + ("; the replica lost samples: it takes the supervisor's state"
                                      if self.lost else "; the replica saw every sample"))

    def _restore(self, a: Announcement) -> bool:
        try:
            restore(self.machine, a.state)  # type: ignore[arg-type]
        except ValueError as exc:
            self._on_disagreement(f"cannot take the supervisor's state: {exc}")
            return False
        self.resyncs += 1
        self.lost = False
        return True

    def _reconcile(self) -> bool:
        """Pair announcements with the replica's transitions in stamp order; True if the
        replica took the supervisor's state."""
        ann, rep = self._ann, self._rep
        latest: Announcement | None = None
        differed = False
        while ann and (rep or ann[0].stamp_ns <= self.last_stamp):
            a = ann[0]
            r = rep[0] if rep else None
            if r is not None and a.stamp_ns == r[0]:
                ann.popleft()
                rep.popleft()
                latest = a
                if a.key == r[1]:
                    self.agreements += 1
                    continue
                self._disagree(f"supervisor {a.key} vs replica {r[1]} at {a.stamp_ns} ns")
            elif r is None or a.stamp_ns < r[0]:
                ann.popleft()
                latest = a
                self._disagree(f"supervisor changed to {a.key} at {a.stamp_ns} ns, the replica "
                               "did not")  # fmt: skip
            else:
                rep.popleft()
                self._disagree(f"replica changed to {r[1]} at {r[0]} ns, the supervisor did not")
            differed = True
        if not differed or latest is None or latest.state is None or not self.lost:
            return False  # (a replica that saw every sample keeps its own decisions)
        rep.clear()  # made from the state that parted: superseded
        return self._restore(latest)
