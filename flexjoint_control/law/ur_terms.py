"""The rigid part of the controller: U_r of (5) and its first two time derivatives.

Joint-space form. With q̃ = q − q_d, q̇_r = q̇_d − γ₂q̃ and s₁ = q̇ − q̇_r (Section 3),

    U_nc = M(q) q̈_r + C(q, q̇) q̇_r + G(q) − γ₁ s₁                         (5), free motion
    U_c  = U_nc − P_d + K_f (P_q − P_d),  P = ∇g(q)ᵀλ on the regulated set     (5), constrained
    U_t  = M(q) q̈_r + C(q, q̇) q̇_r + G(q) − γ₁ s̄₁,  s̄₁ = q̄̇ + γ₂q̄, q̄ = q − q_d*    (5), after t₀

Why joint space: the passivity argument of (6) needs s₁ in the coordinates of the springs
K(q − θ); then the flexible closed loop is exactly M ṡ₁ + C s₁ + γ₁ s₁ + K(q̃ − θ̃) = ∇gᵀ(…)
with C the Christoffel matrix (NOTES 7). The task-space references (circle, projections, blends)
are mapped to joints by inverse kinematics with their jets, and contact forces act through the
tip Jacobian transposed, P = (N J_tip)ᵀ λ (NOTES 5).

U̇_r and Ü_r (needed by θ̇_d, θ̈_d of (4)) are computed from the model along the motion, without
acceleration measurement (NOTES 6): q̈ from the link equation with the measured spring torque
τ = K(θ − q) (and the measured contact force λ on the regulated set), q⁽³⁾ from its derivative,
which involves θ̇ but not U. On a regulated set the contact persists, so q⁽³⁾ and λ̇ solve the
derivative of the link equation together with the constraint at jerk level,

    M q⁽³⁾ = τ̇ + ∇̇gᵀλ + ∇gᵀλ̇ − Ṁq̈ − Ċq̇ − Cq̈ − Ġ,    ∇g q⁽³⁾ + 2∇̇g q̈ + ∇̈g q̇ = 0,

(λ̇ = A⁻¹(−2∇̇g q̈ − ∇̈g q̇ − ∇g M⁻¹r), A the Delassus matrix), state only; one order up, the
snap-level constraint gives λ̈ = λ̈₀ + Λ U, affine in the motor torque through τ̈ = K(θ̈ − q̈),
θ̈ = J⁻¹(U − τ), with Λ = −A⁻¹∇g M⁻¹K J⁻¹. With θ̃ evaluated at λ_d = λ* (below), (15) reads
λ_d = 2λ* − λ + A⁻¹g̈/(1 + K_f), g̈ = ∇g q̈ + ∇̇g q̇ the model's constraint acceleration, which
vanishes with all its rates on a persistent contact; so the force terms ∇gᵀμ of U_c,
μ = K_fλ − (1 + K_f)λ_d, have μ̇ = (1 + 2K_f)λ̇ − 2(1 + K_f)λ̇* and μ̈ = (1 + 2K_f)λ̈ −
2(1 + K_f)λ̈*. Ü_r is then affine in U, Ü_r = Ü_r⁰ + B U (``RigidTerms.ddU_r_dU``), and U of (4)
solves (I − J K⁻¹ B) U = U⁰ (:meth:`.FlexibleController.compute`): the closed loop is exactly
passive in continuous time on constrained phases too (test/test_controller.py).

Desired contact force (12), in its general form (15): λ_d = λ* + A⁻¹ b / (1 + K_f), with the
Delassus matrix A = ∇g M⁻¹ ∇gᵀ of the regulated set, b = ∇̇g q̇ − ∇g M⁻¹ F the free constraint
acceleration, F = −M q̈_r + (C + γ₁) s₁ + K(q̃ − θ̃) of (11), and λ* = ν_p (12) or the
detachment targets (C₁ ramp, C₂) of (18). θ̃ in F depends on λ_d itself through θ_d (4): (12) is
an implicit equation that degenerates (λ_d cancels); we evaluate θ̃ at λ_d = λ*, which keeps
(12)'s fixed point λ_d = λ* at zero tracking error, where (16) gives λ = λ* = ν_p.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import ArmModel
from flexjoint_common.sample import Sample
from flexjoint_control.config import ControlParams
from flexjoint_control.law.signals import Law, Reference

__all__ = ["LinkMotion", "RigidTerms", "link_motion", "rigid_terms"]

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LinkMotion:
    """The link motion at a sample and the model terms along it (jets up to q⁽³⁾)."""

    q: Array
    dq: Array
    ddq: Array
    d3q: Array
    M: Array
    dM: Array
    ddM: Array
    C: Array
    dC: Array
    ddC: Array
    G: Array
    dG: Array
    ddG: Array
    dlambda: Array  # λ̇ on the regulated set from the jerk-level constraint (empty without one)
    Minv: Array
    delassus: Array | None = None  # A = ∇g M⁻¹ ∇gᵀ of the regulated set
    ddlambda0: Array | None = None  # λ̈ = ddlambda0 + ddlambda_dU @ U (snap level), (p,)
    ddlambda_dU: Array | None = None  # (p, n)


@dataclass(frozen=True, slots=True)
class RigidTerms:
    """U_r and its derivatives, with the error signals that V (6) and (4) reuse."""

    U_r: Array
    dU_r: Array
    ddU_r: Array
    q_tilde: Array
    s1: Array
    lambda_d: Array  # (m,) desired force of (15)/(18) on the regulated set [N]
    P_q: Array  # measured generalised contact force ∇gᵀλ on the regulated set
    P_d: Array
    #: Ü_r = ddU_r + ddU_r_dU @ U on a regulated set (λ̈ depends on U), else None
    ddU_r_dU: Array | None = None


def link_motion(
    model: ArmModel,
    sample: Sample,
    constraints: HalfPlaneSet | None = None,
    regulated: tuple[int, ...] = (),
    *,
    snap: bool = False,
) -> LinkMotion:
    """q̈ and q⁽³⁾ from the link equation of (1) with measured spring torque (NOTES 6).

    On the ``regulated`` constraints (persistent contacts), the measured force λ enters q̈ and
    the jerk-level constraint gives q⁽³⁾ and λ̇ together; with ``snap`` also λ̈, affine in the
    motor torque U through θ̈ = J⁻¹(U − τ) (see the module docstring).
    """
    q, dq = sample.q, sample.dq
    tau = sample.tau_spring  # K(θ − q)
    dtau = model.K @ (sample.dtheta - dq)  # d/dt K(θ − q), uses θ̇, not U
    zero = np.zeros_like(q)
    C, dC, _ = model.C_jet(q, dq, zero, zero)
    M, dM, _ = model.M_jet(q, dq, zero)
    G, dG, _ = model.G_jet(q, dq, zero)
    Minv = np.linalg.inv(M)
    rows = list(regulated)
    if rows and constraints is not None:
        D = constraints.grad_gap(model, q)[rows]
        dD = constraints.dgrad_gap(model, q, dq)[rows]
        lam = sample.lambda_[rows]
        ddq = Minv @ (tau + D.T @ lam - C @ dq - G)
    else:
        D = None
        ddq = Minv @ (tau - C @ dq - G)
    # derivatives that need q̈
    _, dM, ddM = model.M_jet(q, dq, ddq)
    _, dC, _ = model.C_jet(q, dq, ddq, zero)
    _, dG, ddG = model.G_jet(q, dq, ddq)
    r = dtau - dM @ ddq - dC @ dq - C @ ddq - dG
    if D is not None:
        ddD = constraints.ddgrad_gap(model, q, dq, ddq)[rows]
        r = r + dD.T @ lam
        A = D @ Minv @ D.T  # Delassus matrix of the regulated set
        dlam = np.linalg.solve(A, -2.0 * dD @ ddq - ddD @ dq - D @ (Minv @ r))
        r = r + D.T @ dlam
    else:
        A = None
        dlam = np.zeros(0)
    d3q = Minv @ r
    _, _, ddC = model.C_jet(q, dq, ddq, d3q)
    ddlam0 = ddlam_dU = None
    if D is not None and snap:
        # M q⁽⁴⁾ = r₂ + ∇gᵀλ̈ (second derivative of the link equation) with
        # ∇g q⁽⁴⁾ + 3∇̇g q⁽³⁾ + 3∇̈g q̈ + ∇⃛g q̇ = 0; τ̈ = K(θ̈ − q̈), θ̈ = J⁻¹(U − τ)
        d3D = constraints.d3grad_gap(model, q, dq, ddq, d3q)[rows]
        Jinv = np.linalg.inv(model.J)
        dd_n = ddC @ dq + 2.0 * dC @ ddq + C @ d3q + ddG  # d²/dt² (C q̇ + G)
        r2 = (
            model.K @ (-Jinv @ tau - ddq)  # τ̈ at U = 0
            + ddD.T @ lam + 2.0 * dD.T @ dlam
            - 2.0 * dM @ d3q - ddM @ ddq - dd_n
        )
        ddlam0 = np.linalg.solve(
            A, -3.0 * dD @ d3q - 3.0 * ddD @ ddq - d3D @ dq - D @ (Minv @ r2)
        )
        ddlam_dU = -np.linalg.solve(A, D @ Minv @ model.K @ Jinv)
    return LinkMotion(
        q, dq, ddq, d3q, M, dM, ddM, C, dC, ddC, G, dG, ddG, dlam, Minv, A, ddlam0, ddlam_dU
    )


def rigid_terms(
    model: ArmModel,
    constraints: HalfPlaneSet,
    gains: ControlParams,
    sample: Sample,
    ref: Reference,
    *,
    flexible: bool = True,
) -> tuple[RigidTerms, LinkMotion]:
    """U_r of (5) for the reference's law, with U̇_r, Ü_r and λ_d of (15)/(18).

    ``flexible``: U drives the motors of a flexible arm, so Ü_r carries its part affine in U
    (``ddU_r_dU``); False for the rigid baseline, which needs no Ü_r.
    """
    g1, g2 = gains.gamma_1, gains.gamma_2
    S = ref.force_set
    m = constraints.m
    lambda_d = np.zeros(m)
    if S and ref.law is Law.CONSTRAINED:
        grad = constraints.grad_gap(model, sample.q)[list(S)]
        dgrad = constraints.dgrad_gap(model, sample.q, sample.dq)[list(S)]
        lam_meas = sample.lambda_[list(S)]
        P_q = grad.T @ lam_meas
    else:
        grad = None
        P_q = np.zeros(model.n)
    lm = link_motion(
        model, sample, constraints, tuple(S) if grad is not None else (), snap=flexible
    )

    qd = ref.q_d
    q_tilde = lm.q - qd[0]
    dq_tilde = lm.dq - qd[1]
    # q_r jets: q̇_r = q̇_d − γ₂ q̃, and its derivatives along the motion
    dq_r = qd[1] - g2 * q_tilde
    ddq_r = qd[2] - g2 * dq_tilde
    d3q_r = qd[3] - g2 * (lm.ddq - qd[2])
    d4q_r = qd[4] - g2 * (lm.d3q - qd[3])
    s1 = lm.dq - dq_r
    if ref.law is Law.TRANSITION:
        qs = ref.q_star if ref.q_star is not None else qd
        # s̄₁ = q̄̇ + γ₂ q̄ with q̄ = q − q_d*
        sig = (lm.dq - qs[1]) + g2 * (lm.q - qs[0])
        dsig = (lm.ddq - qs[2]) + g2 * (lm.dq - qs[1])
        ddsig = (lm.d3q - qs[3]) + g2 * (lm.ddq - qs[2])
    else:
        sig = s1
        dsig = lm.ddq - ddq_r
        ddsig = lm.d3q - d3q_r

    M, dM, ddM, C, dC, ddC = lm.M, lm.dM, lm.ddM, lm.C, lm.dC, lm.ddC
    U_r = M @ ddq_r + C @ dq_r + lm.G - g1 * sig
    dU_r = dM @ ddq_r + M @ d3q_r + dC @ dq_r + C @ ddq_r + lm.dG - g1 * dsig
    ddU_r = (
        ddM @ ddq_r
        + 2.0 * dM @ d3q_r
        + M @ d4q_r
        + ddC @ dq_r
        + 2.0 * dC @ ddq_r
        + C @ d3q_r
        + lm.ddG
        - g1 * ddsig
    )

    P_d = np.zeros(model.n)
    if grad is not None:
        lam_star = ref.lambda_target[list(S)] if ref.lambda_target is not None else np.zeros(len(S))
        Kf = gains.K_f
        # θ̃ at λ_d = λ*: θ_d⁰ = q_d + K⁻¹(U_nc − (1 + K_f) ∇gᵀλ* + K_f P_q)
        U_c0 = U_r - (1.0 + Kf) * (grad.T @ lam_star) + Kf * P_q
        theta_tilde0 = sample.theta - qd[0] - model.K_inv @ U_c0
        F = -M @ ddq_r + (C + g1 * np.eye(model.n)) @ s1 + model.K @ (q_tilde - theta_tilde0)
        b = dgrad @ lm.dq - grad @ (lm.Minv @ F)
        lam_d_S = lam_star + np.linalg.solve(lm.delassus, b) / (1.0 + Kf)
        lambda_d[list(S)] = lam_d_S
        P_d = grad.T @ lam_d_S
        U_r = U_r - (1.0 + Kf) * P_d + Kf * P_q
        # force terms ∇g(q)ᵀμ, μ = K_f λ − (1 + K_f) λ_d = (1 + 2K_f) λ − 2(1 + K_f) λ* − A⁻¹g̈
        # (module docstring): μ̇ and μ̈ from λ̇, λ̈ of the persistent contact and λ̇*, λ̈*
        kf2 = 1.0 + 2.0 * Kf
        mu = Kf * lam_meas - (1.0 + Kf) * lam_d_S
        dmu = kf2 * lm.dlambda
        ddmu = kf2 * lm.ddlambda0 if lm.ddlambda0 is not None else np.zeros(len(S))
        if ref.dlambda_target is not None:  # a prescribed profile: blend after t_f, ramp (18)
            dmu = dmu - 2.0 * (1.0 + Kf) * ref.dlambda_target[list(S)]
            ddmu = ddmu - 2.0 * (1.0 + Kf) * ref.ddlambda_target[list(S)]
        ddgrad = constraints.ddgrad_gap(model, lm.q, lm.dq, lm.ddq)[list(S)]
        dU_r = dU_r + dgrad.T @ mu + grad.T @ dmu
        ddU_r = ddU_r + ddgrad.T @ mu + 2.0 * dgrad.T @ dmu + grad.T @ ddmu
        if lm.ddlambda_dU is not None:
            ddU_r_dU = kf2 * grad.T @ lm.ddlambda_dU
            return RigidTerms(
                U_r, dU_r, ddU_r, q_tilde, s1, lambda_d, P_q, P_d, ddU_r_dU
            ), lm
    return RigidTerms(U_r, dU_r, ddU_r, q_tilde, s1, lambda_d, P_q, P_d), lm
