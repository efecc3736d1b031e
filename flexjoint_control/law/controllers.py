"""The passivity-based switching controller (4)–(5) and the rigid Slotine–Li baseline (§7.1).

Flexible law (4): θ_d = q_d + K⁻¹U_r, θ̃ = θ − θ_d, s₂ = θ̃̇ + γ₂θ̃, θ̇_r = θ̇_d − γ₂θ̃ and

    U = J θ̈_r + K(θ_d − q_d) − γ₁ s₂          (K𝒵 = 0: the plant is in joint coordinates)

with θ̇_d, θ̈_d from U̇_r, Ü_r computed along the motion (see :mod:`.ur_terms`). The rigid
baseline applies U = U_r to the motors: the same phase logic and desired trajectories, no
flexibility compensation. Both report V of (6).

References: Morărescu & Brogliato, "Passivity-based switching control of flexible-joint
complementarity mechanical systems"; Brogliato, Ortega & Lozano (1995), eq. (28).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import ArmModel
from flexjoint_common.sample import Sample
from flexjoint_control.config import ControlParams
from flexjoint_control.law.law_two_link import TwoLinkControlKernel
from flexjoint_control.law.signals import Command, Reference
from flexjoint_control.law.ur_terms import RigidTerms, rigid_terms

__all__ = ["LAWS", "FlexibleController", "RigidController", "lyapunov"]

Array = NDArray[np.float64]


def lyapunov(
    model: ArmModel,
    gains: ControlParams,
    M: Array,
    s1: Array,
    s2: Array,
    q_tilde: Array,
    theta_tilde: Array,
) -> float:
    """V of (6): ½s₁ᵀMs₁ + ½s₂ᵀJs₂ + γ₁γ₂(q̃ᵀq̃ + θ̃ᵀθ̃) + ½(q̃ − θ̃)ᵀK(q̃ − θ̃)."""
    e = q_tilde - theta_tilde
    return float(
        0.5 * s1 @ M @ s1
        + 0.5 * s2 @ model.J @ s2
        + gains.gamma_1 * gains.gamma_2 * (q_tilde @ q_tilde + theta_tilde @ theta_tilde)
        + 0.5 * e @ model.K @ e
    )


class FlexibleController:
    """Switching controller (4)–(5): input (Sample, Reference), output Command.

    For :class:`~flexjoint_common.model.TwoLinkArm` with half-planes, :meth:`compute` runs in
    the plain-float :class:`~.kernel_two_link.TwoLinkControlKernel` (``fast=None`` selects it
    automatically, ``fast=False`` forces the generic numpy path); both give the same Command
    (``test/test_controller_kernel.py``).
    """

    def __init__(
        self,
        model: ArmModel,
        constraints: HalfPlaneSet,
        params: ControlParams,
        *,
        fast: bool | None = None,
    ) -> None:
        self.model = model
        self.constraints = constraints
        self.gains = params  # γ₁, γ₂, K_f of (5): the control section itself
        cls = type(self)  # the kernel inlines these hooks: a subclass overriding them gets none
        supported = TwoLinkControlKernel.supports(model, constraints) and (
            cls.backstepping is FlexibleController.backstepping
            and cls.torque is FlexibleController.torque
        )
        if fast and not supported:
            raise ValueError(
                f"fast=True: no plain-float controller kernel for {type(model).__name__} with "
                f"{type(constraints).__name__} (or {cls.__name__} overrides its hooks)"
            )
        self.kernel: TwoLinkControlKernel | None = (
            TwoLinkControlKernel(model, constraints, self.gains)  # type: ignore[arg-type]
            if supported and fast is not False
            else None
        )

    def backstepping(self, sample: Sample, ref: Reference, rt: RigidTerms) -> tuple:
        """θ_d, θ̇_d, θ̈_d of (4) and the motor errors θ̃, s₂, θ̈_r."""
        Kinv = self.model.K_inv
        qd = ref.q_d
        theta_d = qd[0] + Kinv @ rt.U_r
        dtheta_d = qd[1] + Kinv @ rt.dU_r
        ddtheta_d = qd[2] + Kinv @ rt.ddU_r
        theta_tilde = sample.theta - theta_d
        dtheta_tilde = sample.dtheta - dtheta_d
        g2 = self.gains.gamma_2
        s2 = dtheta_tilde + g2 * theta_tilde
        ddtheta_r = ddtheta_d - g2 * dtheta_tilde
        return theta_d, theta_tilde, s2, ddtheta_r

    def compute(self, sample: Sample, ref: Reference) -> Command:
        """U of (4) for this sample."""
        kernel = self.kernel
        if kernel is not None and kernel.gains is self.gains:
            cmd = kernel.flexible(sample, ref)
            if cmd is not None:  # None: not covered (see the kernel), the generic path below
                return cmd
        rt, lm = rigid_terms(self.model, self.constraints, self.gains, sample, ref)
        theta_d, theta_tilde, s2, ddtheta_r = self.backstepping(sample, ref, rt)
        U = self.torque(rt, s2, ddtheta_r)
        if rt.ddU_r_dU is not None:  # Ü_r = ddU_r + B U: U = U⁰ + J K⁻¹ B U, solved for U
            model = self.model
            U = np.linalg.solve(np.eye(model.n) - model.J @ model.K_inv @ rt.ddU_r_dU, U)
        V = lyapunov(self.model, self.gains, lm.M, rt.s1, s2, rt.q_tilde, theta_tilde)
        return Command(U, V, rt.U_r, theta_d, rt.lambda_d)

    def torque(self, rt: RigidTerms, s2: Array, ddtheta_r: Array) -> Array:
        # K(θ_d − q_d) = U_r by (4)
        return self.model.J @ ddtheta_r + rt.U_r - self.gains.gamma_1 * s2


class _RigidModel:
    """The arm as a rigid robot: links rigidly on the motors, inertia M(q) + J."""

    def __init__(self, model: ArmModel) -> None:
        self._m = model
        self.J = model.J

    def __getattr__(self, name: str):
        return getattr(self._m, name)

    def M(self, q: Array) -> Array:
        return self._m.M(q) + self.J

    def M_jet(self, q: Array, dq: Array, ddq: Array) -> tuple[Array, Array, Array]:
        M, dM, ddM = self._m.M_jet(q, dq, ddq)
        return M + self.J, dM, ddM


class RigidController(FlexibleController):
    """Slotine–Li baseline (§7.1): the same (5) on the rigid model, U = U_r to the motors.

    A rigid-robot controller reads the motor encoders: q := θ, q̇ := θ̇, inertia M(θ) + J, no
    flexibility compensation. (Feeding back the link velocity through the undamped springs
    instead is unstable for any K: the closed loop's characteristic polynomial lacks its s²
    term.) V is Slotine–Li's ½s₁ᵀ(M + J)s₁ + γ₁γ₂q̃ᵀq̃ on those variables.
    """

    def __init__(
        self,
        model: ArmModel,
        constraints: HalfPlaneSet,
        params: ControlParams,
        *,
        fast: bool | None = None,
    ) -> None:
        super().__init__(model, constraints, params, fast=fast)
        self.rigid_model = _RigidModel(model)

    def compute(self, sample: Sample, ref: Reference) -> Command:
        kernel = self.kernel
        if kernel is not None and kernel.gains is self.gains:
            cmd = kernel.rigid(sample, ref)
            if cmd is not None:
                return cmd
        n = self.model.n
        motor_side = replace(
            sample, q=sample.theta, dq=sample.dtheta, tau_spring=np.zeros(n),
            dtheta=sample.dtheta,
        )
        rt, lm = rigid_terms(
            self.rigid_model, self.constraints, self.gains, motor_side, ref, flexible=False
        )
        g = self.gains
        V = float(0.5 * rt.s1 @ lm.M @ rt.s1 + g.gamma_1 * g.gamma_2 * rt.q_tilde @ rt.q_tilde)
        theta_d = ref.q_d[0] + self.model.K_inv @ rt.U_r
        return Command(rt.U_r.copy(), V, rt.U_r, theta_d, rt.lambda_d)


#: Control laws selectable by ``control.law``.
LAWS: dict[str, type[FlexibleController]] = {
    "flexible": FlexibleController,
    "rigid": RigidController,
}
