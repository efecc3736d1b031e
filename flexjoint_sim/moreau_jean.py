"""One Moreau–Jean θ-step of the elastic-joint arm with unilateral constraints (generic numpy path).

References: V. Acary and B. Brogliato, *Numerical Methods for Nonsmooth Dynamical Systems*,
Springer 2008, ch. 10 (Moreau–Jean time-stepping, velocity-level Newton impact law);
V. Acary, "Projected event-capturing time-stepping schemes for nonsmooth mechanical systems
with unilateral contact and Coulomb's friction", CMAME 256, 2013 (the direct projection; Siconos
``MoreauJeanDirectProjectionOSI``).

Model, eq. (1) of the paper, x = (v, w) = (q̇, θ̇)::

    M(q) v̇ + C(q, v) v + G(q) + K(q − θ) = ∇g(q)ᵀ λ        (link)
    J ẇ + K(θ − q) = U                                        (motor)

Discretisation on [t_k, t_k + h] with U held constant: the θ-method of Acary & Brogliato
(ch. 10; Siconos ``MoreauJeanOSI`` with γ = θ, θ = ``theta_mj``). The mass matrix is taken at
``q* = q_k + θ(q_{k+1} − q_k)`` and the smooth forces f(q, v) = C(q, v)v + G(q) θ-weighted,
``f̃ = f_k + θ(f(q_{k+1}, v⁺) − f_k)``; the linear spring is implicit with the same θ: with
e = q − θ, d = v − w, ``e_k+θ := θ e_{k+1} + (1 − θ) e_k = e* + c/h (d_{k+1})`` where
``e* = e_k + h θ(1 − θ) d_k`` and ``c = h²θ²``. This gives::

    W x⁺ = rhs + Hᵀ P,   W = [[M* + cK, −cK], [−cK, J + cK]]  (SPD),  H = [∇g(q_{k+1}), 0]
    rhs = [M* v_k − h f̃ − h K e*,  J w_k + h U + h K e*]

so ``x⁺ = x_free + W⁻¹ Hᵀ P`` with ``x_free = W⁻¹ rhs``. With θ = ½ the step is symmetric
(k ↔ k + 1, h → −h leaves it unchanged), hence second order on smooth motion: the free-flight
error is divided by 4 when h is halved (``test/test_free_flight_order.py``, against DOP853),
and so is the energy drift (``test/test_energy.py``). (The explicit variant, M_k, C_k, G_k at
t_k, is first order: 3e-6 rad over 40 ms at h = 1 ms where this scheme makes 4e-8.)

M*, f̃ and ∇g(q_{k+1}) depend on the step's result: the step is a fixed point on (q⁺, v⁺),
iterated with the stiff spring kept implicit in W (the Picard map only sees the nonlinear
rigid-body terms). Its first iterate is (q_k, v_k), i.e. the explicit variant; each further one
evaluates M*, f̃ (and ∇g) at the previous iterate, and the iteration stops when an iterate
moves by at most ``FIXED_POINT_RTOL`` max(1, ‖q_k‖∞) in q and in hθ v (below). The smooth part
contracts with ρ ≈ hθ ‖∂f/∂v‖ / ‖M‖ ≈ hθ 2a‖v‖ / λ_min(M) (≈ 1e-3 at 1.5 rad/s): a free step
in motion converges in a few solves, one at rest (v⁺ = v_k = 0: the first iterate is the fixed
point); ``bench/plant_step.py`` times the cases.

**Active set.** Constraint i enters the step's LCP when its predicted gap
``g_i,k + h θ ġ_i,k ≤ activation_tolerance`` (ġ_k = ∇g(q_k) v_k), or when it is in persistent
contact: it carried a percussion in the previous step (``PlantState.contact``) and
``g_i,k ≤ contact_tolerance``. The second rule keeps a sliding contact in the LCP whatever the
sign of the round-off in ġ_k; a held constraint still leaves when the LCP gives it P = 0 (the
free motion separates), and then drops out of the memory.

**Newton's law with the end-of-step Jacobian.** On the active set the impact law is the LCP
``0 ≤ P ⊥ ġ⁺ + e ġ_k ≥ 0`` with ġ⁺ = ∇g(q_{k+1}) v⁺ — the gap rate the arm has at the end of
the step, the one the contract reports. q_{k+1} = q_k + h[(1 − θ) v_k + θ v⁺] depends on P, so
the law is solved inside the same fixed point (as Siconos' ``MoreauJeanOSI`` does in its Newton
loop): the first LCP uses ∇g(q_k), each further one ∇g at the previous iterate, so that at
convergence the Jacobian was taken at the returned q_{k+1} up to round-off. This part contracts
with ρ ≈ hθ ‖∇²g‖ ‖v‖ (≈ 1e-4 sliding at 0.1 m/s, ≈ 5e-4 in a 1 m/s impact: about 4 digits
per solve), so a step sliding on the wall takes 4–5 solves (more when the projection acts,
below), an impact step up to 10; at rest the first solve is already the fixed point.
Why: with ∇g(q_k) the reported
rate ∇g(q_{k+1}) v⁺ is hθ∇²g[v, v] = O(h) and the gap drifts by O(h²) per step along a curved
constraint (the wall, curved in joint space); with ∇g(q_{k+1}) both end rates of a sliding step
vanish and the θ = ½ rule leaves only the O(h³) remainder ``−h²/4 ∇²g[v̄, v⁺ − v_k]`` per step.
(The floor of the paper's arm, l1 = l2, is the straight line q1 + q2/2 = 0 in joint space:
no curvature, no drift either way.)

**Direct projection** (``integrator.projection``, Moreau–Jean with direct projection). The
velocity-level law cannot undo the penetration of the steps around an impact (up to −h|ġ_k|),
nor the O(h³) drift of a sliding contact. After the velocity step, if some gap is below
−``PROJECTION_TRIGGER``, or a constraint in persistent contact (P > 0 in this step and in the
previous one) has a gap above ``PROJECTION_TRIGGER``, q_{k+1} is projected in the M-metric::

    q ← q + M⁻¹∇gᵀ μ,   0 ≤ μ ⊥ g(q + M⁻¹∇gᵀ μ) ≥ 0    (μ free, g = 0 if persistent)

(M and ∇g at the unprojected q_{k+1}; the set is the step's active constraints plus the violated
ones; for persistent contacts the position-level law λ > 0 ⇒ g = 0 makes the row an equality,
so a positive drift is pulled back as well). It is solved by Newton–chord iterations on μ with
the SPD matrix ∇g M⁻¹∇gᵀ, each a (mixed) LCP, until every gap of the set is
≥ −``PROJECTION_TOLERANCE`` and those with μ ≠ 0 are within ±``PROJECTION_TOLERANCE``. The
velocities v⁺, w⁺ and the motors θ⁺ are not changed. Inside the Newton law's fixed point, the
converged iterate is projected; if that moved it, the iteration goes on with every iterate
projected, so that the law holds with ∇g at the configuration the step returns (after an e = 0
impact, the reported gap and gap rate are both zero to round-off).

Energy: the projection moves q by Δq = M⁻¹∇gᵀμ, of order the penetration / ‖∇g‖, with v
unchanged, so the energy changes by ``(G(q) − K(θ − q))ᵀΔq + ½ΔqᵀKΔq + ½v⁺ᵀ(M(q + Δq) −
M(q))v⁺ + O(|Δq|²)``: first order in the penetration (1.3e-2 J for the 5e-4 m of a 1 m/s
impact pressed with 20 N, ``test/test_sliding_contact.py``), none in free flight away from the
constraints. Energy is not what the projection conserves: it restores admissibility.

The contact force over the step is λ = P / h [N] (NOTES 8).

Brake mode (CONTRACT: motor brakes engaged): θ is held and θ̇ = 0 over the step, so only the
link block remains, ``(M* + cK) v⁺ = M* v_k − h f̃ − h K e* + ∇g(q_{k+1})ᵀ P`` with
``e* = e_k + hθ(1 − θ) v_k``, and the Delassus matrix is ``∇g (M* + cK)⁻¹ ∇gᵀ`` (the same
fixed point).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import ArmModel
from flexjoint_sim.config import IntegratorParams
from flexjoint_sim.lcp import (
    LCP_EMPTY,
    LCPResult,
    _scipy_linalg,
    clean_percussions,
    solve_lcp,
    solve_mixed_lcp,
)
from flexjoint_sim.state import PlantState, StepResult, frozen_array

__all__ = [
    "FIXED_POINT_MAX",
    "FIXED_POINT_RTOL",
    "NEWTON_JACOBIANS",
    "PROJECTION_MAX",
    "PROJECTION_TOLERANCE",
    "PROJECTION_TRIGGER",
    "MoreauJean",
    "project_positions",
]

Array = NDArray[np.float64]

_EPS = float(np.finfo(float).eps)
#: The fixed point on q_{k+1} has converged when an iterate moves by at most this times
#: max(1, ‖q‖∞): q_{k+1} = q_k + h(…) itself carries a rounding error of ~u‖q‖, so successive
#: iterates closer than a few u‖q‖ are indistinguishable (8u ≈ 1.8e-15 relative). The induced
#: error of the law, ∇²g[Δq, v⁺] ≤ (l1 + 2 l2) 8u ‖v⁺‖, is round-off too.
FIXED_POINT_RTOL = 8.0 * _EPS
#: Most solves per step in the fixed point: free flight in motion and sliding need 4–5, a 1 m/s
#: impact up to 10 (about 5 before and 5 after its projection; ρ ≤ 1e-3: 3–4 digits per solve);
#: more means no contraction, and the step reports ``lcp.status = "inaccurate"``.
FIXED_POINT_MAX = 16
#: A step is projected when some gap is below −1e-12 m, and the projection iterates until every
#: gap of its set is ≥ −1e-12 m (and within ±1e-12 m where μ > 0). 1e-12 m is far above the
#: round-off of g(q) = n·p(q) + o (~u · 1 m ≈ 2e-16 m) and far below any physical length.
PROJECTION_TRIGGER = 1e-12
PROJECTION_TOLERANCE = 1e-12
#: Most Newton–chord iterations of the projection. The chord matrix differs from the exact
#: linearisation by ∇²g Δq, so each iteration shrinks the error by ~‖∇²g‖‖Δq‖ ≤ 1e-3 for
#: penetrations below 1 mm: a 1e-3 m penetration reaches 1e-12 m in 3 iterations.
PROJECTION_MAX = 10
#: Where the Newton law takes its constraint Jacobian: ``end`` ∇g(q_{k+1}) (fixed point, the
#: scheme), ``predicted`` ∇g at the first iterate (one extra solve, no convergence test),
#: ``start`` ∇g(q_k) (the classical explicit choice). The last two exist for comparison only
#: (``test/test_sliding_contact.py`` measures the drift each one leaves).
NEWTON_JACOBIANS = ("end", "predicted", "start")


class MoreauJean:
    """Moreau–Jean θ-scheme for eq. (1) with frictionless unilateral constraints.

    Generic in the number of joints n and constraints m; every step is a pure function of
    (state, U, brake). Input validation is the :class:`~flexjoint_sim.plant.Plant`'s job.
    ``newton_jacobian`` (one of :data:`NEWTON_JACOBIANS`, default ``end``) exists to compare
    the scheme with its explicit variants; the plant always uses ``end``.
    """

    def __init__(
        self,
        model: ArmModel,
        constraints: HalfPlaneSet,
        integrator: IntegratorParams,
        *,
        newton_jacobian: str = "end",
    ) -> None:
        if newton_jacobian not in NEWTON_JACOBIANS:
            raise ValueError(
                f"newton_jacobian: must be one of {', '.join(NEWTON_JACOBIANS)}; "
                f"got {newton_jacobian!r}"
            )
        self.model = model
        self.constraints = constraints
        self.integrator = integrator
        self.newton_jacobian = newton_jacobian
        self.h = integrator.h
        self.theta_mj = integrator.theta_mj
        self.c = (integrator.h * integrator.theta_mj) ** 2
        self.projection = integrator.projection
        self._zero_m = frozen_array(np.zeros(constraints.m))
        self._none_active = np.zeros(constraints.m, dtype=bool)
        self._none_active.setflags(write=False)

    # -- the pieces of one step ----------------------------------------------------------------
    def iteration_matrix(self, M: Array, brake: bool = False) -> Array:
        """W of the θ-step for the mass matrix M = M(q*) ((2n, 2n)), or the link block
        M + cK (n, n) when braked."""
        K, J, c = self.model.K, self.model.J, self.c
        if brake:
            return M + c * K
        return np.block([[M + c * K, -c * K], [-c * K, J + c * K]])

    def smooth_force(self, q: Array, dq: Array) -> Array:
        """f(q, q̇) = C(q, q̇) q̇ + G(q): the nonlinear rigid-body terms of eq. (1)."""
        model = self.model
        return model.C(q, dq) @ dq + model.G(q)

    def active_set(
        self, gap: Array, dgap: Array, contact: NDArray[np.bool_] | None = None
    ) -> NDArray[np.bool_]:
        """Constraints of the step's LCP: predicted gap g + hθ ġ ≤ ``activation_tolerance``,
        or persistent contact (``contact`` and g ≤ ``contact_tolerance``)."""
        integ = self.integrator
        active = gap + self.h * self.theta_mj * dgap <= integ.activation_tolerance
        if contact is not None:
            active |= np.asarray(contact, dtype=bool) & (gap <= integ.contact_tolerance)
        return active

    def update_positions(self, q: Array, dq: Array, v_new: Array) -> Array:
        """θ-rule ``q⁺ = q + h[(1 − θ) v + θ v⁺]``."""
        h, th = self.h, self.theta_mj
        return q + h * ((1.0 - th) * dq + th * v_new)

    def project(
        self,
        q: Array,
        active: NDArray[np.bool_],
        held: NDArray[np.bool_] | None = None,
        *,
        force: bool = False,
    ) -> tuple[Array, int]:
        """:func:`project_positions` with this scheme's model and constraints."""
        return project_positions(self.model, self.constraints, q, active, held, force=force)

    # -- the step --------------------------------------------------------------------------------
    def step(self, state: PlantState, U: Array, brake: bool = False) -> StepResult:
        """Advance ``state`` by h under torque U (or with brakes engaged): the fixed point of
        free velocity → LCP → update → projection (module docstring).

        Overflow is not trapped here: it yields non-finite arrays, which the Plant reports.
        """
        with np.errstate(over="ignore", invalid="ignore"):
            return self._step(state, U, brake)

    def _step(self, state: PlantState, U: Array, brake: bool) -> StepResult:
        model, cons, h, th = self.model, self.constraints, self.h, self.theta_mj
        n, m = model.n, cons.m
        q, dq, theta, dtheta = state.q, state.dq, state.theta, state.dtheta
        U = np.asarray(U, dtype=float)
        d = dq if brake else dq - dtheta
        Ke = model.K @ ((q - theta) + h * th * (1.0 - th) * d)  # K e*
        f_k = self.smooth_force(q, dq)
        r_w = None if brake else model.J @ dtheta + h * U + h * Ke  # motor rows: fixed

        active, memory, idx = self._none_active, None, np.zeros(0, dtype=np.intp)
        if m:
            gap = cons.gap(model, q)
            grad_k = cons.grad_gap(model, q)
            dgap = grad_k @ dq
            memory = None if state.contact is None else np.asarray(state.contact, dtype=bool)
            active = self.active_set(gap, dgap, memory)
            idx = np.flatnonzero(active)
        if idx.size:
            e_dgap = cons.restitution[idx] * dgap[idx]
            grad = grad_k[idx]
        H = np.zeros((idx.size, n if brake else 2 * n))
        full = self._zero_m
        lcp = LCP_EMPTY
        tol = FIXED_POINT_RTOL * max(1.0, float(np.max(np.abs(q))))
        end_jacobian = self.newton_jacobian == "end"
        q_hat, v_hat = q, dq  # the iterate (q⁺, v⁺): q* = q + θ(q̂ − q), f at (q̂, v̂)
        M_star, f = model.M(q), f_k
        converged = projecting = False  # iterates are projected once the converged one was
        for solves in range(1, FIXED_POINT_MAX + 1):
            if solves > 1:
                M_star = model.M(q + th * (q_hat - q))
                f = f_k + th * (self.smooth_force(q_hat, v_hat) - f_k)
            W = self.iteration_matrix(M_star, brake)
            W_cho = _scipy_linalg().cho_factor(W, lower=True)  # W is SPD (module docstring)
            r_v = M_star @ dq - h * f - h * Ke
            x = _scipy_linalg().cho_solve(
                W_cho, r_v if brake else np.concatenate([r_v, r_w]), check_finite=False
            )  # x_free
            if idx.size:
                H[:, :n] = grad
                W_inv_Ht = _scipy_linalg().cho_solve(W_cho, H.T, check_finite=False)
                P, lcp = solve_lcp(H @ W_inv_Ht, H @ x + e_dgap)
                P = clean_percussions(P)
                x = x + W_inv_Ht @ P
                full = np.zeros(m)
                full[idx] = np.where(P > 0.0, P, 0.0)  # the LCP's P ≥ 0; never −0.0
            v_new = x[:n]
            q_new = self.update_positions(q, dq, v_new)
            held = None if memory is None else memory & (full > 0.0)
            if projecting:
                q_new, _ = self.project(q_new, active, held, force=True)
            dist = max(
                float(np.max(np.abs(q_new - q_hat))),
                h * th * float(np.max(np.abs(v_new - v_hat))),
            )
            if not math.isfinite(float(np.sum(q_new) + np.sum(v_new))):
                break  # overflow: the Plant reports the non-finite state
            if dist <= tol:  # (q̂, v̂) is the returned (q⁺, v⁺) up to round-off
                if self.projection and idx.size and end_jacobian and not projecting:
                    q_proj, p_solves = self.project(q_new, active, held)
                    if p_solves and float(np.max(np.abs(q_proj - q_new))) > tol:
                        # the projection moved q: iterate on, projecting every iterate
                        projecting = True
                        q_hat, v_hat = q_proj, v_new
                        grad = cons.grad_gap(model, q_hat)[idx]
                        continue
                    q_new = q_proj
                elif self.projection and m and not projecting:  # free flight, or a variant
                    q_new, _ = self.project(q_new, active, held)
                converged = True
                break
            q_hat, v_hat = q_new, v_new
            if idx.size and (end_jacobian or (self.newton_jacobian == "predicted" and solves == 1)):
                grad = cons.grad_gap(model, q_hat)[idx]
        if not converged and lcp.status == "solved":
            lcp = LCPResult("inaccurate", lcp.method, lcp.residual, lcp.m)

        impulse = lambda_ = self._zero_m
        contact = self._none_active
        if idx.size:
            impulse = frozen_array(full)
            lambda_ = frozen_array(full / h)
            contact = full > 0.0
            contact.setflags(write=False)
            active = active.copy()
            active.setflags(write=False)
        else:
            active = self._none_active
        if brake:
            theta_new, w_new = np.array(theta, dtype=float), np.zeros(n)
            U_applied = np.zeros(n)
        else:
            w_new = x[n:]
            theta_new = theta + h * ((1.0 - th) * dtheta + th * w_new)
            U_applied = U
        new = PlantState(
            state.t + h,
            frozen_array(q_new),
            frozen_array(v_new),
            frozen_array(theta_new),
            frozen_array(w_new),
            contact,
        )
        return StepResult(new, frozen_array(U_applied), impulse, lambda_, active, lcp)


def project_positions(
    model: ArmModel,
    cons: HalfPlaneSet,
    q: Array,
    active: NDArray[np.bool_],
    held: NDArray[np.bool_] | None = None,
    *,
    force: bool = False,
) -> tuple[Array, int]:
    """Direct projection of q onto the admissible set in the M(q)-metric (module docstring).

    ``active``: the step's LCP set, projected with the violated constraints so that pushing one
    out cannot push another in. ``held``: constraints in persistent contact (a percussion in
    this step and in the previous one); for them the position-level law λ > 0 ⇒ g = 0 makes the
    projection an equality (μ of either sign), which also removes a positive drift of the gap.
    ``force``: project even if no gap is beyond the trigger (the fixed point of the Newton
    law projects every iterate once one was, so that the map it iterates does not switch).
    Returns (q, number of LCP solves; 0 when nothing is to be done).
    """
    gap = cons.gap(model, q)
    violated = gap < -PROJECTION_TRIGGER
    if held is None:
        held = np.zeros(cons.m, dtype=bool)
    if not (force or violated.any() or (held & (gap > PROJECTION_TRIGGER)).any()):
        return q, 0
    selected = active | violated
    solves = 0
    while True:  # grows ``selected`` if projecting pushes another constraint in (rare)
        idx = np.flatnonzero(selected)
        free = held[idx]
        grad = cons.grad_gap(model, q)[idx]
        D = np.linalg.solve(model.M(q), grad.T)  # M⁻¹∇gᵀ, (n, k)
        B = grad @ D  # SPD for independent constraints
        mu = np.zeros(idx.size)
        q_j, g = q, gap
        for _ in range(PROJECTION_MAX):
            # chord step of 0 ≤ μ ⊥ g(q + Dμ) ≥ 0: g(q_j + D(μ' − μ)) ≈ g(q_j) + B(μ' − μ)
            mu, _ = solve_mixed_lcp(B, g[idx] - B @ mu, free)
            solves += 1
            q_j = q + D @ mu
            g = cons.gap(model, q_j)
            gs = g[idx]
            if np.all(gs >= -PROJECTION_TOLERANCE) and np.all(
                np.abs(gs[(mu > 0.0) | free]) <= PROJECTION_TOLERANCE
            ):
                break
        newly = (g < -PROJECTION_TRIGGER) & ~selected
        if not newly.any():
            return q_j, solves
        selected = selected | newly
