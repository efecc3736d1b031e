"""Task-phase logic (Sections 2–5): which phase, which constraints, which desired motion.

The cycle of (3) as a table of guards, each on the state or on the designer's instants:

=============  ======================================================  =====================
from           guard                                                   to
=============  ======================================================  =====================
free/constr.   t ≥ τ₀ of the next increase (10)                        approach
free/constr.   t ≥ t_d − ramp of the next decrease (18)                detach (force ramp)
approach       first impact t₀ on a new constraint (λ > 0, or gap ≈ 0  impact
               with ġ ≈ 0 or away: the percussion applied)
impact         t_f: all of B' at gap ≈ 0, ġ ≈ 0, λ > 0 within a band,  constrained (NOTES 9)
               for a dwell that starts after the last percussion
approach/imp.  t ≥ τ₀ + transition_timeout (Prop. 1 (a): I_k bounded)  fallback (below)
detach ramp    t ≥ t_d and measured λ_h released (Prop. 3)             detach (take-off (19))
take-off       t ≥ t_d + ε                                             constrained / free
=============  ======================================================  =====================

t_f (NOTES 9, Prop. 1–3): the end of the impact accumulation [t₀, t_∞] and the start of a phase
the constrained law keeps permanently constrained. A sample is *settled* when every gap of B' is
closed (g ≤ settle_gap, |ġ| ≤ settle_velocity, λ > impact_force); the sample at which a contact
closes carries that impact's percussion (λ = impulse / h), so the dwell starts at the next one;
and over the dwell each λ_i stays within a factor ``settle_force_ratio`` of its maximum: a force
still swinging with the motor–spring transient that the impact excited (it may fall to zero and
lift the tip off, the re-impact then landing on the constrained law) restarts the dwell.

I_k = [τ₀, t_f] is bounded by ``transition_timeout`` (Prop. 1 needs λ[I_k] < ∞, Assumption 1): at
the bound, an impact phase is closed as a plastic impact (Section 3.3: "the impact process can be
considered in some way equivalent to a plastic impact") and the constrained law takes over
(``transition_fallback: constrained``, the cycle marked ``timed_out``, the transition's reason
``timeout``), or the task stops (``abort``: :attr:`PhaseMachine.failure`); an approach that met no
impact within the bound always stops the task (there is no contact to constrain).

Desired trajectories (all C³ except q_d at t₀, NOTES 3), in the special coordinates of the set
being reached (:class:`~.task.FaceFrame`): the approach blend (7)–(9) brings the new gaps to
−νV^{1/2}(τ₀) at rest at τ₁ and the tangential coordinate to rest; after t₀, q_d has those gaps
set on the boundary while q_d* keeps the penetrating target for U_t; after t_f a blend joins the
projected nominal; on detachment the released gap follows the take-off profile (19).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.jit import njit
from flexjoint_common.sample import Sample
from flexjoint_control.config import ControlParams, TaskParams
from flexjoint_control.law.signals import PHASE_INDEX, Law, Phase, Reference
from flexjoint_control.task import segments
from flexjoint_control.task.blends import Blend7, approach_blend, takeoff_blend
from flexjoint_control.task.plan import JET_ORDER, Event, TaskPlan
from flexjoint_control.task.segments import segment_jets

__all__ = ["CycleRecord", "Guards", "LambdaArgs", "NumericPhase", "PhaseMachine", "PhaseState"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@njit
def _smoothstep7(s: float) -> tuple[float, float, float]:
    """C³ step σ from 0 (s ≤ 0) to 1 (s ≥ 1), 35s⁴ − 84s⁵ + 70s⁶ − 20s⁷, with σ′ and σ″."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    u = 1.0 - s
    s2, su = s * s, s * u  # products, not **: the same bits compiled and interpreted
    return (s2 * s2 * (35.0 + s * (-84.0 + s * (70.0 - 20.0 * s))), 140.0 * (su * su * su),
            420.0 * (su * su) * (u - s))


#: :func:`lambda_targets` modes: ν_p held, the blend after t_f, the detachment ramp (18).
LAMBDA_STEADY, LAMBDA_BLEND, LAMBDA_RAMP = 0, 1, 2


@njit
def lambda_targets(
    mode: int, active: NDArray[np.int64], nu_p: Array, t: float, t0: float, t1: float,
    lam0: Array, removed: NDArray[np.int64], C_2: float, lam: Array, dlam: Array, ddlam: Array,
) -> None:  # fmt: skip
    """λ*, λ̇*, λ̈* into ``lam``, ``dlam``, ``ddlam`` (zeroed here), on the ``active`` rows.

    Steady: ν_p (12). Blend: from the force ``lam0`` measured at t_f = ``t0`` to ν_p at ``t1``
    by a C³ step. Ramp (18): the ``removed`` rows from ν_p at ``t0`` (the ramp's start) to 0 at
    ``t1`` (t_d) by a C³ step (mean rate C₁ = ν_h / (t1 − t0)), the others at ``C_2`` (NaN: ν_p).
    """
    for i in range(lam.shape[0]):
        lam[i] = dlam[i] = ddlam[i] = 0.0
    for a in range(active.shape[0]):
        i = active[a]
        lam[i] = nu_p[i]
    if mode == LAMBDA_BLEND:
        T = t1 - t0
        sg, dsg, ddsg = _smoothstep7((t - t0) / T)
        for a in range(active.shape[0]):
            i = active[a]
            jump = nu_p[i] - lam0[i]
            lam[i] = lam0[i] + jump * sg
            dlam[i] = jump * dsg / T
            ddlam[i] = jump * ddsg / (T * T)
    elif mode == LAMBDA_RAMP:
        T = t1 - t0
        for a in range(active.shape[0]):
            i = active[a]
            is_removed = False
            for b in range(removed.shape[0]):
                if removed[b] == i:
                    is_removed = True
            if is_removed:
                if T > 0:
                    sg, dsg, ddsg = _smoothstep7((t - t0) / T)
                else:
                    sg, dsg, ddsg = 1.0, 0.0, 0.0
                lam[i] = nu_p[i] * (1.0 - sg)
                if T > 0:
                    dlam[i] = -nu_p[i] * dsg / T
                    ddlam[i] = -nu_p[i] * ddsg / (T * T)
            elif C_2 == C_2:  # not NaN: (18), the remaining constraints keep λ = C₂
                lam[i] = C_2


@njit
def impact_detected(
    new: NDArray[np.int64], lambda_: Array, gap: Array, dgap: Array, impact_force: float,
    impact_gap: float, impact_velocity: float,
) -> bool:  # fmt: skip
    """The first impact t₀ on a new constraint: λ_i > impact_force, or g_i ≤ impact_gap with
    ġ_i ≥ −impact_velocity. A sample on the boundary that still approaches it (ġ_i below
    −impact_velocity, no λ yet: Moreau–Jean applies the percussion at the next step, a real arm's
    contact is still being loaded) is t₀⁻: the transition law evaluated there on the approach
    velocity would make V and U jump for one sample."""
    for a in range(new.shape[0]):
        i = new[a]
        if lambda_[i] > impact_force or (gap[i] <= impact_gap and dgap[i] >= -impact_velocity):
            return True
    return False


@njit
def settled(
    target: NDArray[np.int64], gap: Array, dgap: Array, lambda_: Array, settle_gap: float,
    settle_velocity: float, impact_force: float,
) -> bool:  # fmt: skip
    """All of B' at rest on the boundary with a force (t_f, NOTES 9): g ≤ settle_gap,
    |ġ| ≤ settle_velocity and λ > impact_force."""
    for a in range(target.shape[0]):
        i = target[a]
        if not (gap[i] <= settle_gap and abs(dgap[i]) <= settle_velocity
                and lambda_[i] > impact_force):
            return False
    return True


@dataclass(slots=True)
class CycleRecord:
    """Instants of one transition cycle k (Section 3.2): τ₀, τ₁, t₀, t_f, and V(τ₀)."""

    k: int
    round: int
    added: tuple[str, ...]
    tau_0: float
    tau_1: float
    V_tau_0: float
    depth: float
    t_0: float | None = None
    t_f: float | None = None
    #: t_f forced by the bound on I_k (task.transition_timeout), not by the settled contact
    timed_out: bool = False


@dataclass(slots=True)
class DetachRecord:
    """Instants of one detachment: ramp start, desired t_d, actual t_d, take-off end."""

    round: int
    removed: tuple[str, ...]
    t_ramp: float
    t_release: float
    t_d: float | None = None
    timed_out: bool = False


@dataclass(frozen=True, slots=True)
class PhaseState:
    """What the phase machine publishes (CONTRACT `task_phase`)."""

    phase: Phase
    cycle: int
    round: int
    active: tuple[str, ...]
    stamp: float
    #: why the phase was entered when not by its guard: "timeout" (t_f forced at the bound on
    #: I_k), "abort" (the task stopped in this phase); "" otherwise
    reason: str = ""

    def as_json_dict(self) -> dict:
        d = {
            "cycle": self.cycle,
            "phase": self.phase.value,
            "active": list(self.active),
            "stamp": self.stamp,
            "round": self.round,
        }
        if self.reason:
            d["reason"] = self.reason
        return d


_NO_BLEND = np.zeros(0)
_NO_BLEND.setflags(write=False)
_NO_FORCE = np.zeros(0)
_NONE = np.zeros(0, dtype=np.int64)


def _indices(idx: tuple[int, ...]) -> NDArray[np.int64]:
    """A constraint index set as the int64 array of the compiled predicates (cached)."""
    a = _INDEX_ARRAYS.get(idx)
    if a is None:
        a = _INDEX_ARRAYS[idx] = np.array(idx, dtype=np.int64)
    return a


_INDEX_ARRAYS: dict[tuple[int, ...], NDArray[np.int64]] = {}


@dataclass(slots=True)
class _Segment:
    """The desired motion of the current phase, in task space."""

    kind: str  # free | face | approach | impact | takeoff
    S: tuple[int, ...] = ()  # face / frame constraint set
    blend: Blend7 | None = None  # slide, approach or take-off blend
    blend_end: float = 0.0
    depth: float = 0.0
    new: tuple[int, ...] = ()  # gaps reached by the transition
    released: tuple[int, ...] = ()  # gap leaving on take-off
    remaining: tuple[int, ...] = ()
    #: the :class:`~.segments.Segment` of :func:`~.segments.segment_jets`, built on first use
    records: segments.Segment | None = field(default=None, init=False)

    def numeric(self, plan: TaskPlan) -> segments.Segment:
        """This segment as :func:`~.segments.segment_jets` takes it (cached)."""
        rec = self.records
        if rec is None:
            blend = self.blend.data if self.blend is not None else _NO_BLEND
            rec = self.records = segments.Segment(
                segments.KINDS.index(self.kind), self.blend is not None, _indices(self.S),
                len(self.released), _indices(self.remaining), float(self.blend_end),
                float(self.depth), plan.frame(self.S).data, blend,
            )  # fmt: skip
        return rec


@dataclass
class PhaseMachine:
    """Phases of (3) driven by samples; deterministic (same samples → same phases)."""

    plan: TaskPlan
    task: TaskParams
    control: ControlParams
    phase: Phase = Phase.FREE
    active: tuple[int, ...] = ()
    cycle: int = 0
    cycles: list[CycleRecord] = field(default_factory=list)
    detaches: list[DetachRecord] = field(default_factory=list)
    transitions: list[PhaseState] = field(default_factory=list)
    #: one line per t_f forced at the bound on I_k (transition_fallback: constrained)
    timeouts: list[str] = field(default_factory=list)
    _event: int = 0
    _seg: _Segment = field(default_factory=lambda: _Segment("free"))
    _settle_since: float | None = None
    _settle_armed: bool = False  # the previous sample was settled (the percussion is behind)
    _settle_band: tuple[Array, Array] | None = None  # min, max of λ on B' over the dwell
    _reason: str = ""
    #: why the task stopped (transition_fallback: abort, or an approach without impact); the
    #: machine changes nothing any more once this is set
    failure: str = ""
    _force_blend: tuple[float, float, Array] | None = None

    def __post_init__(self) -> None:
        self.nu_p = np.asarray(self.control.nu_p, dtype=float)
        self.C_2 = self.task.C_2
        self.C_2_or_nan = math.nan if self.C_2 is None else float(self.C_2)
        self.names = self.plan.constraints.names
        self._steady_targets: dict[tuple[int, ...], tuple[Array, Array, Array]] = {}

    # -- public ----------------------------------------------------------------------------------
    def round_at(self, t: float) -> int:
        """Round r of §7: t ∈ [rT, (r + 1)T) with T the nominal's period."""
        return int(t // self.plan.period)

    def state(self, t: float) -> PhaseState:
        return PhaseState(
            self.phase, self.cycle, self.round_at(t), tuple(self.names[i] for i in self.active), t,
            self._reason,
        )  # fmt: skip

    def update(self, sample: Sample, V_of: Callable[[Reference], float]) -> Reference:
        """Advance the phase logic with this sample and return the reference for it.

        ``V_of(ref)`` evaluates V (6) at this sample for a reference; it is called only at τ₀.
        """
        self.advance(sample, V_of)
        return self.reference(sample.t)

    def advance(self, sample: Sample, V_of: Callable[[Reference], float]) -> bool:
        """Advance the phase logic with this sample; True if the phase changed."""
        n = len(self.transitions)
        guard = 0
        # t_d may fire right after a ramp
        while guard < 4 and not self.failure and self._step_guards(sample, V_of):
            guard += 1
        return len(self.transitions) != n

    def task_points(self, t: float) -> tuple[Array, Array]:
        """(p_d, p_nc): desired and nominal tip positions at t (ee_reference, ee_nominal)."""
        return self._task_jets(t)[0][0].copy(), self.plan.nominal(t)[0]

    # -- guards ------------------------------------------------------------------------------------
    def _enter(self, phase: Phase, t: float, active: tuple[int, ...], reason: str = "") -> None:
        self.phase = phase
        self.active = active
        self._reason = reason
        self.transitions.append(self.state(t))

    def _abort(self, t: float, why: str) -> None:
        """Stop the task in its phase: the transition is recorded with reason ``abort``."""
        self.failure = why
        self._enter(self.phase, t, self.active, "abort")

    def _transition_bound(self) -> float:
        """The end of the bound on I_k = [τ₀, t_f] of the current cycle (τ₀ + timeout)."""
        return self.cycles[-1].tau_0 + self.task.transition_timeout

    def _step_guards(self, sample: Sample, V_of: Callable[[Reference], float]) -> bool:
        t = sample.t
        det = self.task.detection
        ev = self.plan.event_at(self._event)
        if self.phase in (Phase.FREE, Phase.CONSTRAINED):
            if ev.increase and ev.tau_0 is not None and t >= ev.tau_0:
                self._start_approach(sample, ev, V_of)
                return True
            if not ev.increase and ev.t_ramp is not None and t >= ev.t_ramp:
                self.detaches.append(
                    DetachRecord(self.round_at(t), self._names(ev.removed), t, ev.t)
                )
                self._enter(Phase.DETACH, t, self.active)
                return True
            return False
        if self.phase is Phase.APPROACH:
            seg = self._seg
            if impact_detected(_indices(seg.new), sample.lambda_, sample.gap, sample.dgap,
                               det.impact_force, det.impact_gap, det.impact_velocity):  # fmt: skip
                self.cycles[-1].t_0 = t
                self._seg = replace(seg, kind="impact")
                self._enter(Phase.IMPACT, t, self.active)
                return True
            if t >= self._transition_bound():
                c = self.cycles[-1]
                self._abort(t, f"cycle {c.k} ({'+'.join(c.added)}): no impact within "
                            f"task.transition_timeout = {self.task.transition_timeout:g} s of "
                            f"tau_0 = {c.tau_0:.3f} s")  # fmt: skip
                return False
            return False
        if self.phase is Phase.IMPACT:
            target = self.settle_target()
            if t >= self._transition_bound():
                return self._impact_timeout(sample, target)
            ok = settled(_indices(target), sample.gap, sample.dgap, sample.lambda_,
                         det.settle_gap, det.settle_velocity, det.impact_force)  # fmt: skip
            if not ok:
                self._settle_since, self._settle_armed, self._settle_band = None, False, None
                return False
            if not self._settle_armed:  # the contact closed here: this λ holds its percussion
                self._settle_armed = True
                return False
            lam = sample.lambda_[list(target)]
            band = self._settle_band
            if band is not None:
                lo, hi = np.minimum(band[0], lam), np.maximum(band[1], lam)
                if np.any(lo < det.settle_force_ratio * hi):  # still swinging: start again
                    band = None
            if band is None:
                self._settle_since = t
                lo, hi = lam, lam
            self._settle_band = (lo, hi)
            if t - self._settle_since + 1e-12 < det.settle_dwell:
                return False
            self._close_impact(sample, target)
            return True
        if self.phase is Phase.DETACH:
            rec = self.detaches[-1]
            if self._seg.kind != "takeoff":
                removed = ev.removed
                released = all(sample.lambda_[i] <= det.release_force for i in removed)
                timeout = t >= ev.t + self.task.ramp_duration
                if t >= ev.t and (released or timeout):
                    rec.t_d = t
                    rec.timed_out = not released
                    self._start_takeoff(t, ev)
                    self._enter(Phase.DETACH, t, ev.after)
                    return True
                return False
            if t >= self._seg.blend_end:
                self._event += 1
                after = self._seg.remaining
                if after:
                    self._seg = _Segment("face", S=after)
                    self._enter(Phase.CONSTRAINED, t, after)
                else:
                    self._seg = _Segment("free")
                    self._enter(Phase.FREE, t, ())
                return True
        return False

    def _close_impact(self, sample: Sample, target: tuple[int, ...], reason: str = "") -> None:
        """t_f: the constrained phase on B', the force target blended from the measured λ."""
        t = sample.t
        self._settle_since, self._settle_armed, self._settle_band = None, False, None
        self.cycles[-1].t_f = t
        self._start_face(t, target)
        self._force_blend = (t, t + self.task.slide_duration, sample.lambda_.copy())
        self._event += 1
        self._enter(Phase.CONSTRAINED, t, target, reason)

    def _impact_timeout(self, sample: Sample, target: tuple[int, ...]) -> bool:
        """The bound on I_k reached in the impact phase: the fallback of the task section."""
        c = self.cycles[-1]
        why = (f"cycle {c.k} ({'+'.join(c.added)}): the impact phase did not settle within "
               f"task.transition_timeout = {self.task.transition_timeout:g} s of tau_0 = "
               f"{c.tau_0:.3f} s (t_0 = {c.t_0:.3f} s)")  # fmt: skip
        if self.task.transition_fallback == "abort":
            self._abort(sample.t, why)
            return False
        c.timed_out = True
        self.timeouts.append(why + f"; t_f forced at {sample.t:.3f} s")
        self._close_impact(sample, target, "timeout")
        return True

    def settle_target(self) -> tuple[int, ...]:
        """B' of the impact phase: the active set and the constraints being reached."""
        return tuple(sorted(set(self.active) | set(self._seg.new)))

    def _names(self, idx: tuple[int, ...]) -> tuple[str, ...]:
        return tuple(self.names[i] for i in idx)

    # -- segment construction ----------------------------------------------------------------------
    def _current_task_jet(self, t: float) -> Array:
        return self._task_jets(t)[0]

    def _start_approach(
        self, sample: Sample, ev: Event, V_of: Callable[[Reference], float]
    ) -> None:
        t = sample.t
        V_tau0 = V_of(self.reference(t))  # V (6) at τ₀ with the reference before the switch
        depth = self.plan.approach_depth(V_tau0)
        S = ev.after
        frame = self.plan.frame(S)
        X0 = frame.to_X(self._current_task_jet(t))
        tau_1 = t + self.task.approach_duration
        target = np.zeros(2)
        for j, i in enumerate(S):
            target[j] = -depth if i in ev.added else 0.0
        if frame.p < 2:  # tangential coordinate (9): frozen, brought to rest C³ (NOTES 3)
            target[1] = X0[0, 1] + 0.5 * X0[1, 1] * self.task.approach_duration
        for j, i in enumerate(S):
            if i not in ev.added:  # already in contact: stay on the face
                X0[:, j] = 0.0
        blend = approach_blend(t, tau_1, X0[:4], target)
        self._seg = _Segment(
            "approach", S=S, blend=blend, blend_end=tau_1, depth=depth, new=ev.added
        )
        self.cycle += 1
        self.cycles.append(
            CycleRecord(
                self.cycle, self.round_at(t), self._names(ev.added), t, tau_1, V_tau0, depth
            )
        )
        self._enter(Phase.APPROACH, t, self.active)

    def _start_face(self, t: float, S: tuple[int, ...]) -> None:
        """After t_f: C³ blend from the current desired state to the projected nominal."""
        start = self._task_jets(t)[0]
        t1 = t + self.task.slide_duration
        end = self.plan.projected(t1, S)
        self._seg = _Segment("face", S=S, blend=Blend7(t, t1, start[:4], end[:4]), blend_end=t1)

    def _start_takeoff(self, t: float, ev: Event) -> None:
        """(19): the released gap leaves 0 at rest with acceleration a, C³ into the nominal."""
        released = ev.removed
        remaining = ev.after
        order = released + remaining
        frame = self.plan.frame(order)
        t1 = t + self.task.takeoff_duration
        X_end = frame.to_X(self.plan.projected(t1, remaining))
        cols = list(range(len(released)))
        blend = takeoff_blend(
            t, self.task.takeoff_duration, X_end[:4, cols], self.task.takeoff_acceleration
        )
        self._seg = _Segment(
            "takeoff", S=order, blend=blend, blend_end=t1, released=released, remaining=remaining
        )

    # -- references ------------------------------------------------------------------------------
    def _task_jets(self, t: float) -> tuple[Array, Array | None]:
        """(p_d jet, p_d* jet or None) of the current segment, task space, (5, 2)
        (:func:`~.segments.segment_jets`)."""
        seg = self._seg
        plan = self.plan
        p_jet, p_star = np.empty((JET_ORDER + 1, 2)), np.empty((JET_ORDER + 1, 2))
        code = segment_jets(plan.circle_data, plan.polygon.data, *seg.numeric(plan), t, p_jet,
                            p_star)  # fmt: skip
        if code < 0:  # parallel disjoint faces: the checked projection raises, naming them
            plan.polygon.project_on(plan.nominal(t), seg.remaining or seg.S)
        return p_jet, (p_star if code == 1 else None)

    def _lambda_target(self, t: float) -> tuple[Array, Array, Array]:
        """Physical force targets λ* and their first two time derivatives.

        ν_p (12), reached after t_f by a C³ blend from the force measured at t_f; on detachment
        (18), λ_h brought to 0 at t_d by a C³ ramp (mean rate C₁ = ν_h / ramp_duration) while
        the others keep C₂ (default ν_p).
        """
        mode, t0, t1, lam0, removed = self.lambda_mode(t)
        m = len(self.names)
        if mode == LAMBDA_STEADY:  # ν_p on the active set, read-only arrays shared by samples
            steady = self._steady_targets.get(self.active)
            if steady is None:
                lam, zero = np.empty(m), np.empty(m)
                lambda_targets(mode, _indices(self.active), self.nu_p, t, t0, t1, lam0, removed,
                               self.C_2_or_nan, lam, zero, np.empty(m))  # fmt: skip
                lam.setflags(write=False)
                zero.setflags(write=False)
                steady = self._steady_targets[self.active] = (lam, zero, zero)
            return steady
        lam, dlam, ddlam = np.empty(m), np.empty(m), np.empty(m)
        lambda_targets(mode, _indices(self.active), self.nu_p, t, t0, t1, lam0, removed,
                       self.C_2_or_nan, lam, dlam, ddlam)  # fmt: skip
        return lam, dlam, ddlam

    def lambda_mode(self, t: float) -> tuple[int, float, float, Array, NDArray[np.int64]]:
        """The arguments of :func:`lambda_targets` at t: (mode, t0, t1, λ(t_f), removed)."""
        fb = self._force_blend
        if self.phase is Phase.CONSTRAINED and fb is not None and t < fb[1]:
            return LAMBDA_BLEND, fb[0], fb[1], fb[2], _NONE
        if self.phase is Phase.DETACH and self.detaches:
            rec = self.detaches[-1]
            ev = self.plan.event_at(self._event)
            return LAMBDA_RAMP, rec.t_ramp, rec.t_release, _NO_FORCE, _indices(ev.removed)
        return LAMBDA_STEADY, 0.0, 0.0, _NO_FORCE, _NONE

    @property
    def law(self) -> Law:
        """The law of the current phase: free, transition (impact) or constrained."""
        if self.phase is Phase.FREE:
            return Law.FREE
        if self.phase is Phase.IMPACT:
            return Law.TRANSITION
        return Law.CONSTRAINED

    def reference(self, t: float) -> Reference:
        p_jet, p_star = self._task_jets(t)
        q_d = self.plan.joint_jet(p_jet)
        p_nc = self.plan.nominal(t)[0]
        law = self.law
        q_star = self.plan.joint_jet(p_star) if p_star is not None else None
        force_set = self.active if law is Law.CONSTRAINED else ()
        lam, dlam, ddlam = self._lambda_target(t)
        return Reference(t, q_d, law, q_star, force_set, lam, p_jet[0].copy(), p_nc, dlam, ddlam)

    # -- the numeric form, for the compiled loop -------------------------------------------------
    def numeric(self, t: float) -> NumericPhase | None:
        """The current phase as numbers for samples from t on (:mod:`.compiled_loop`): what
        :meth:`reference` evaluates, and guards that hold while :meth:`advance` would change
        nothing. None if the next sample needs this machine (a settle dwell running, or the
        task stopped).

        The guards (:func:`~.compiled_loop.run_samples` returns to the machine at the first
        sample where one holds) cover every change of :meth:`_step_guards` and of the force
        targets: free/constrained, t ≥ τ₀ or t ≥ t_ramp of the next event; approach, an impact
        on a new constraint (:func:`impact_detected`) or the bound on I_k; impact, the contact
        settled (:func:`settled`: the dwell then runs here) or the bound on I_k; detach, t ≥ t_d
        (the release is checked here) and on take-off t ≥ the blend's end; and the end of the
        force blend after t_f.
        """
        if self.failure:
            return None
        plan, inf = self.plan, math.inf
        phase, seg = self.phase, self._seg
        t_guard, new, settle = inf, _NONE, _NONE
        if phase in (Phase.FREE, Phase.CONSTRAINED):
            ev = plan.event_at(self._event)
            if ev.increase and ev.tau_0 is not None:
                t_guard = ev.tau_0
            elif not ev.increase and ev.t_ramp is not None:
                t_guard = ev.t_ramp
        elif phase is Phase.APPROACH:
            new = _indices(seg.new)
            t_guard = self._transition_bound()
        elif phase is Phase.IMPACT:
            if self._settle_armed:
                return None
            settle = _indices(self.settle_target())
            t_guard = self._transition_bound()
        elif phase is Phase.DETACH:
            t_guard = seg.blend_end if seg.kind == "takeoff" else plan.event_at(self._event).t
        lam_mode, lam_t0, lam_t1, lam0, removed = self.lambda_mode(t)
        if lam_mode == LAMBDA_BLEND:
            t_guard = min(t_guard, lam_t1)  # then ν_p is held (steady)
        law = self.law
        det = self.task.detection
        return NumericPhase(
            law, _indices(self.active if law is Law.CONSTRAINED else ()), seg.numeric(plan),
            LambdaArgs(lam_mode, _indices(self.active), self.nu_p, lam_t0, lam_t1, lam0, removed,
                       self.C_2_or_nan),
            Guards(t_guard, new, settle, det.impact_force, det.impact_gap, det.impact_velocity,
                   det.settle_gap, det.settle_velocity),
            PHASE_INDEX[phase],
        )  # fmt: skip


class LambdaArgs(NamedTuple):
    """The arguments of :func:`lambda_targets` but t and its outputs."""

    mode: int  # LAMBDA_STEADY, LAMBDA_BLEND or LAMBDA_RAMP
    active: IntArray  # the active set
    nu_p: Array  # ν_p of (12), per constraint
    t0: float  # the blend's or the ramp's start
    t1: float  # its end
    lam0: Array  # λ measured at t_f (blend)
    removed: IntArray  # the constraints released by the ramp (18)
    C_2: float  # the force kept by the others during the ramp (NaN: ν_p)


class Guards(NamedTuple):
    """What :func:`~.compiled_loop.run_samples` checks at each sample: it returns to the
    machine at the first sample where one may fire."""

    t_guard: float  # a designer's instant (τ₀, t_ramp, t_d, a blend's end) or the bound on I_k
    new: IntArray  # approach: the new constraints (:func:`impact_detected`)
    settle: IntArray  # impact: the set to settle (:func:`settled`)
    impact_force: float
    impact_gap: float
    impact_velocity: float
    settle_gap: float
    settle_velocity: float


class NumericPhase(NamedTuple):
    """:meth:`PhaseMachine.numeric`: the phase's part of :func:`~.compiled_loop.run_samples`."""

    law: Law
    force_set: IntArray  # the regulated constraints (constrained law), else empty
    segment: segments.Segment  # the desired motion (segment_jets)
    lambda_args: LambdaArgs
    guards: Guards
    phase_index: int  # PHASE_INDEX of the phase (the runs' phase column)

