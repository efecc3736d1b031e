"""The task of Sections 2–5 and 7: nominal q^nc, its projections, and the schedule of (3).

The nominal is a circle of the tip (NOTES 1). Its Euclidean projection onto Φ has a piecewise
constant tight set; the changes of that set over one period are the task's events: an increase
(B → B' ⊋ B) needs a transition phase I_k with impacts, started at τ₀ by (10); a decrease needs a
detachment (18)–(19). Everything here is derived from the YAML circle and half-planes, so another
circle or other constraints need no code change.

Desired trajectories are built in the *special coordinates* of a constraint set S (NOTES 5):
X = (g_S(p), tangential), the gaps of S first — in which (7)–(9) and (19) are written — and
mapped back to the tip and then to the joints by inverse kinematics with their jets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.jit import njit
from flexjoint_common.model import ArmModel, build_model, ik_jet
from flexjoint_common.schema import ConfigError
from flexjoint_control.config import ControlConfig, TaskParams
from flexjoint_control.task.geometry import Circle, Polygon, crossing_time

__all__ = ["Event", "FaceFrame", "TaskPlan"]

Array = NDArray[np.float64]
JET_ORDER = 4  # θ̈_d of (4) needs q_d⁽⁴⁾ (NOTES 3)
SINGULAR_DET = 1e-3  # |det J_tip| below which a configuration counts as singular [m²]


class FaceFrame:
    """Special coordinates X = T p + c of a constraint set S: gaps of S, then tangential.

    |S| = 0: X = p. |S| = 1: X = (n·p + o, t·p) with t ⟂ n. |S| = 2: X = (g_i(p), g_j(p)).
    Zeroing the gap rows of a jet in X and mapping back is the projection onto the face.
    """

    def __init__(self, constraints: HalfPlaneSet, S: tuple[int, ...]) -> None:
        N, o = constraints.normals, constraints.offsets
        if len(S) == 0:
            T, c = np.eye(2), np.zeros(2)
        elif len(S) == 1:
            n = N[S[0]]
            T = np.array([n, [-n[1], n[0]]])
            c = np.array([o[S[0]], 0.0])
        elif len(S) == 2:
            T = N[list(S)]
            c = o[list(S)]
            if abs(np.linalg.det(T)) < 1e-9:
                raise ValueError(f"constraints {S} are parallel: no vertex")
        else:
            raise ValueError(f"at most two constraints meet at a point of the plane, got {S}")
        self.S = S
        self.T, self.c = T, c
        self.T_inv = np.linalg.inv(T)
        #: T, T⁻¹ (row-major) and c, for the compiled maps :func:`frame_to_X`, :func:`frame_to_p`
        self.data = np.concatenate((T.ravel(), self.T_inv.ravel(), c)).astype(float)
        self.data.setflags(write=False)

    @property
    def p(self) -> int:
        """Number of gap coordinates."""
        return len(self.S)

    def to_X(self, p_jet: Array) -> Array:
        X = np.empty(p_jet.shape)
        frame_to_X(self.data, p_jet, X)
        return X

    def to_p(self, X_jet: Array) -> Array:
        p = np.empty(X_jet.shape)
        frame_to_p(self.data, X_jet, p)
        return p


@njit
def frame_to_X(frame: Array, p_jet: Array, out: Array) -> None:
    """X = T p + c row by row (c on row 0 only), ``frame`` = :attr:`FaceFrame.data`."""
    for k in range(p_jet.shape[0]):
        x, y = p_jet[k, 0], p_jet[k, 1]
        out[k, 0] = frame[0] * x + frame[1] * y
        out[k, 1] = frame[2] * x + frame[3] * y
    out[0, 0] += frame[8]
    out[0, 1] += frame[9]


@njit
def frame_to_p(frame: Array, X_jet: Array, out: Array) -> None:
    """p = T⁻¹ (X − c) row by row (c on row 0 only); ``out`` may not be ``X_jet``."""
    for k in range(X_jet.shape[0]):
        x, y = X_jet[k, 0], X_jet[k, 1]
        if k == 0:
            x, y = x - frame[8], y - frame[9]
        out[k, 0] = frame[4] * x + frame[5] * y
        out[k, 1] = frame[6] * x + frame[7] * y


@dataclass(frozen=True, slots=True)
class Event:
    """A change of the nominal's tight set at time ``t`` (absolute) [s].

    ``tau_0`` is the transition start of (10) for an increase; ``t_ramp`` the start of the force
    ramp (18) for a decrease (t − ramp_duration).
    """

    t: float
    before: tuple[int, ...]
    after: tuple[int, ...]
    tau_0: float | None = None
    t_ramp: float | None = None

    @property
    def increase(self) -> bool:
        return len(self.after) > len(self.before)

    @property
    def added(self) -> tuple[int, ...]:
        return tuple(i for i in self.after if i not in self.before)

    @property
    def removed(self) -> tuple[int, ...]:
        return tuple(i for i in self.before if i not in self.after)


class TaskPlan:
    """Nominal, projections, IK and the per-period schedule of events (3)."""

    @classmethod
    def from_config(cls, cfg: ControlConfig, model: ArmModel | None = None) -> TaskPlan:
        """The plan of a validated configuration; ConfigError (not a traceback) if infeasible.

        Checks the initial configuration (not singular) and that the task is reachable.
        """
        model = model if model is not None else build_model(cfg.arm)
        q0 = np.asarray(cfg.arm.initial.q, dtype=float)
        det = abs(float(np.linalg.det(model.jac_tip(q0))))
        if det < SINGULAR_DET:
            raise ConfigError(
                "arm.initial.q",
                f"singular initial configuration {q0.tolist()} (|det J_tip| = {det:.2e} < "
                f"{SINGULAR_DET:g}: the arm is stretched or folded)",
            )
        elbow = 1.0 if q0[1] >= 0.0 else -1.0
        try:
            plan = cls(cfg.task, HalfPlaneSet.from_params(cfg.constraints), model, elbow)
            plan.source = cfg
            return plan
        except ValueError as exc:
            msg = str(exc)
            key, sep, reason = msg.partition(": ")
            if sep and key.startswith("task"):
                raise ConfigError(key, reason) from None
            raise ConfigError("task", msg) from None

    def __init__(
        self,
        task: TaskParams,
        constraints: HalfPlaneSet,
        model: ArmModel,
        elbow: float,
    ) -> None:
        c = task.circle
        self.task = task
        self.circle = Circle(tuple(c.center), c.radius, c.period, c.phase0, c.ccw)
        self.circle_data = self.circle.data
        self.circle_data.setflags(write=False)
        self.constraints = constraints
        self.polygon = Polygon.of(constraints)
        self.model = model
        self.elbow = elbow
        self.period = c.period
        self._frames: dict[tuple[int, ...], FaceFrame] = {}
        self._nominal_t: float | None = None
        self._nominal: Array = np.zeros((JET_ORDER + 1, 2))
        self._event_cache: tuple[int, Event] | None = None
        self.source: ControlConfig | None = None  # the configuration of from_config
        self.events_in_period = self._schedule()
        self._check_reachable()

    # -- geometry ----------------------------------------------------------------------------
    def frame(self, S: tuple[int, ...]) -> FaceFrame:
        f = self._frames.get(S)
        if f is None:
            f = self._frames[S] = FaceFrame(self.constraints, S)
        return f

    def nominal(self, t: float) -> Array:
        """Jet of q^nc (the circle) at t, (5, 2), read-only (the last one is cached)."""
        if t != self._nominal_t:
            jet = self.circle.jet(t, JET_ORDER)
            jet.setflags(write=False)
            self._nominal_t, self._nominal = t, jet
        return self._nominal

    def projected(self, t: float, S: tuple[int, ...]) -> Array:
        """Jet of the nominal projected onto the face S (the orbit of (ii), Section 3.2)."""
        if S and not all(0 <= i < self.polygon.m for i in S):
            return self.polygon.project_on(self.nominal(t), S)  # raises naming the face
        return self.polygon.project_on_valid(self.nominal(t), S)

    def tight_set(self, t: float) -> tuple[int, ...]:
        """The tight set of the nominal's projection at t (the schedule scans it)."""
        p = self.circle.jet(t, 0)
        return self.polygon.tight_set(float(p[0, 0]), float(p[0, 1]), tol=1e-12)

    def joint_jet(self, p_jet: Array) -> Array:
        """Joint jet (5, n) of a tip jet by inverse kinematics on the initial elbow branch."""
        return ik_jet(self.model, p_jet, self.elbow)

    # -- schedule ------------------------------------------------------------------------------
    def _schedule(self) -> tuple[Event, ...]:
        """Changes of the projection's tight set over one period (0, T], with τ₀ and ramps."""
        T = self.period
        n = 4000
        dt = T / n
        ts = [dt * (k + 0.5) for k in range(n)] + [T + 0.5 * dt]
        sets = [self.tight_set(t) for t in ts]
        if sets[0]:
            raise ValueError(
                "task.circle: the nominal must start inside the admissible region (at t = 0+ "
                f"it is on constraint(s) {[self.constraints.names[i] for i in sets[0]]})"
            )
        raw: list[tuple[float, tuple[int, ...], tuple[int, ...]]] = []
        for k in range(1, len(ts)):
            if sets[k] != sets[k - 1]:
                lo, hi = ts[k - 1], ts[k]
                for _ in range(60):  # bisection on the tight set
                    mid = 0.5 * (lo + hi)
                    if self.tight_set(mid) == sets[k - 1]:
                        lo = mid
                    else:
                        hi = mid
                raw.append((hi, sets[k - 1], sets[k]))
        if not raw:
            raise ValueError("task: the nominal never leaves the admissible region (no contact)")
        events = []
        prev_t = 0.0
        for t, before, after in raw:
            if len(after) > len(before):
                events.append(Event(t, before, after, tau_0=self._tau_0(prev_t, t, before, after)))
            elif len(after) < len(before):
                events.append(Event(t, before, after, t_ramp=t - self.task.ramp_duration))
            else:
                raise ValueError(
                    f"task: at t = {t:.4f} s the nominal jumps from constraint(s) "
                    f"{before} to {after}; switching faces needs a vertex in between"
                )
            prev_t = t
        return tuple(events)

    def _tau_0(
        self, t_lo: float, t_hi: float, before: tuple[int, ...], after: tuple[int, ...]
    ) -> float:
        """τ₀ of (10): the reference's gap to the new constraint(s) falls to ν₁."""
        nu_1 = self.task.nu_1
        new = [i for i in after if i not in before]
        N, o = self.constraints.normals, self.constraints.offsets

        def gap(t: float) -> float:
            p = self.projected(t, before)[0]
            return float(min(N[i] @ p + o[i] for i in new))

        if gap(t_lo + 1e-9) <= nu_1:
            return t_lo
        tau = crossing_time(gap, t_lo + 1e-9, t_hi, nu_1, direction=-1, step=self.period / 2000)
        return t_lo if tau is None else tau

    def event_at(self, index: int) -> Event:
        """The index-th event of the infinite periodic schedule, in absolute time."""
        cached = self._event_cache
        if cached is not None and cached[0] == index:
            return cached[1]
        ev = self._event_at(index)
        self._event_cache = (index, ev)
        return ev

    def _event_at(self, index: int) -> Event:
        k, i = divmod(index, len(self.events_in_period))
        e = self.events_in_period[i]
        shift = k * self.period
        return Event(
            e.t + shift,
            e.before,
            e.after,
            None if e.tau_0 is None else e.tau_0 + shift,
            None if e.t_ramp is None else e.t_ramp + shift,
        )

    def _check_reachable(self) -> None:
        """Every point the arm must reach over a period is reachable, away from singularity."""
        T = self.period
        for k in range(400):
            t = T * (k + 0.5) / 400
            S = self.tight_set(t)
            p = self.projected(t, S)[0]
            try:
                q = self.model.ik(p, self.elbow)
            except ValueError as exc:
                raise ValueError(f"task.circle: unreachable at t = {t:.3f} s: {exc}") from None
            det = abs(np.linalg.det(self.model.jac_tip(q)))
            if det < SINGULAR_DET:
                raise ValueError(
                    f"task.circle: the arm is (nearly) singular at t = {t:.3f} s, tip "
                    f"({p[0]:.3f}, {p[1]:.3f}) (|det J| = {det:.2e})"
                )

    # -- blends' targets ------------------------------------------------------------------------
    def approach_depth(self, V_tau0: float) -> float:
        """ν V^{1/2}(τ₀) of (7)–(8) with exponent ½ (NOTES 2), capped by max_approach_depth."""
        return min(self.task.nu * math.sqrt(max(V_tau0, 0.0)), self.task.max_approach_depth)
