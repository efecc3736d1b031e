"""The controller (4)–(6) of :mod:`flexjoint_control.controller` for the two-link arm, in floats.

Same equations, same order of evaluation as the generic path (:func:`.rigid.link_motion`,
:func:`.rigid.rigid_terms`, :meth:`.FlexibleController.backstepping`, :func:`.lyapunov`, and
:meth:`.RigidController.compute`); for n = 2 the numpy calls on 2 × 2 arrays cost 20–30 times the
arithmetic, so this kernel writes them out by hand:

- M, C (Christoffel), G and their jets in the closed form of
  :class:`~flexjoint_common.model.TwoLinkArm` (``M_jet``, ``C_jet``, ``G_jet``), the tip
  Jacobian and its derivative for ∇g, ∇̇g of the half-planes;
- M⁻¹ and the Delassus matrix A = ∇g M⁻¹ ∇gᵀ of (15) inverted in closed form (|S| ≤ 2);
- every law of the Reference: U_nc (free), U_c with λ_d of (15) on force sets of size 0, 1, 2,
  U_t with s̄₁ on q_d*; the backstepping (4), V (6), and the rigid baseline (q := θ, M + J).

Anything else (more than two regulated constraints, a singular Delassus matrix, inputs that are
not float arrays of the expected sizes) returns ``None``, and the controller takes the generic
path, which computes the same thing or raises the same error. ``test/test_controller_kernel.py``
checks the kernel against the generic path.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import ArmModel, TwoLinkArm
from flexjoint_common.sample import Sample

from .reference import Law, Reference
from .rigid import Gains

__all__ = ["TwoLinkControlKernel"]

_TRANSITION = Law.TRANSITION
_CONSTRAINED = Law.CONSTRAINED
_array = np.array


class _UnsupportedError(Exception):
    """The kernel does not cover this input: the caller takes the generic path."""


def _delassus(rows: list, i11: float, i12: float, i22: float) -> tuple[float, ...]:
    """A = ∇g M⁻¹ ∇gᵀ of one or two regulated rows ``(i, ∇g_i1, ∇g_i2, …)``: ``(A,)`` or
    ``(A11, A12, A21, A22, det A)``; _UnsupportedError if singular (the generic path raises)."""
    if len(rows) == 1:
        ((_, g1, g2, _, _),) = rows
        A = g1 * (i11 * g1 + i12 * g2) + g2 * (i12 * g1 + i22 * g2)
        if not A != 0.0:  # zero or NaN
            raise _UnsupportedError
        return (A,)
    (i, ga1, ga2, _, _), (j, gb1, gb2, _, _) = rows
    ua1, ua2 = i11 * ga1 + i12 * ga2, i12 * ga1 + i22 * ga2  # M⁻¹∇g_iᵀ
    ub1, ub2 = i11 * gb1 + i12 * gb2, i12 * gb1 + i22 * gb2
    A11, A12 = ga1 * ua1 + ga2 * ua2, ga1 * ub1 + ga2 * ub2
    A21, A22 = gb1 * ua1 + gb2 * ua2, gb1 * ub1 + gb2 * ub2
    dA = A11 * A22 - A12 * A21
    if not dA != 0.0 or i == j:
        raise _UnsupportedError
    return (A11, A12, A21, A22, dA)


def _solve(A: tuple[float, ...], b: Any) -> tuple[float, ...]:
    """A⁻¹b for a :func:`_delassus` result (Cramer's rule for two rows)."""
    if len(A) == 1:
        return (b[0] / A[0],)
    A11, A12, A21, A22, dA = A
    b0, b1 = b
    return ((A22 * b0 - A12 * b1) / dA, (A11 * b1 - A21 * b0) / dA)


def _make_command_factory() -> Any:
    # ``Command(...)`` without the frozen dataclass ``__init__`` (hot path, like the plant's
    # ``make_sample``); imported lazily: controller.py imports this module
    from .controller import Command

    setters = tuple(Command.__dict__[f.name].__set__ for f in dataclasses.fields(Command))
    if [f.name for f in dataclasses.fields(Command)] != ["U", "V", "U_r", "theta_d", "lambda_d"]:
        raise RuntimeError("Command fields changed: update kernel_two_link._make_command")
    sU, sV, sUr, sth, slam = setters
    new = object.__new__

    def make_command(U: Any, V: float, U_r: Any, theta_d: Any, lambda_d: Any) -> Any:
        c = new(Command)
        sU(c, U)
        sV(c, V)
        sUr(c, U_r)
        sth(c, theta_d)
        slam(c, lambda_d)
        return c

    return make_command


class TwoLinkControlKernel:
    """Plain-float controller terms of the two-link arm with half-plane constraints.

    :meth:`flexible` is :meth:`FlexibleController.compute`, :meth:`rigid` is
    :meth:`RigidController.compute`; both take (Sample, Reference) and return a ``Command``
    with fresh numpy arrays (or ``None``: see the module docstring).
    """

    @staticmethod
    def supports(model: ArmModel, constraints: HalfPlaneSet) -> bool:
        """Whether this kernel implements the controller for ``model`` with ``constraints``."""
        return (
            type(model) is TwoLinkArm
            and type(constraints) is HalfPlaneSet
            and constraints.normals.shape[1:] == (2,)
            and model.J[0, 1] == model.J[1, 0]  # M + J stays symmetric (the rigid baseline)
        )

    def __init__(self, model: TwoLinkArm, constraints: HalfPlaneSet, gains: Gains) -> None:
        if not self.supports(model, constraints):
            raise ValueError(
                "TwoLinkControlKernel needs a TwoLinkArm (symmetric J) and a HalfPlaneSet"
            )
        self.gains = gains
        self.m = constraints.m
        K = np.asarray(model.K, dtype=float)
        Ki = np.asarray(model.K_inv, dtype=float)  # the model's own K⁻¹, as the generic path
        J = np.asarray(model.J, dtype=float)
        self._arm = (model.a, model.alpha, model.beta, model.gA, model.gB, model.l1, model.l2)
        self._K = tuple(float(x) for x in K.ravel())
        self._K_inv = tuple(float(x) for x in Ki.ravel())
        self._J = tuple(float(x) for x in J.ravel())
        self._J_inv = tuple(float(x) for x in np.linalg.inv(J).ravel())
        self._gains = (float(gains.gamma_1), float(gains.gamma_2), float(gains.K_f))
        self._zero_J = (0.0, 0.0, 0.0)
        self._rigid_J = (self._J[0], self._J[1], self._J[3])  # M + J (symmetric J)
        self._planes = tuple((float(n[0]), float(n[1])) for n in constraints.normals)
        self._zeros_m = [0.0] * self.m
        self._make_command = _make_command_factory()

    # -- the two controllers ---------------------------------------------------------------------
    def flexible(self, sample: Sample, ref: Reference) -> Any:
        """:meth:`FlexibleController.compute`: U of (4), V of (6); ``None`` if not covered."""
        try:
            q1, q2 = sample.q.tolist()
            v1, v2 = sample.dq.tolist()
            tau1, tau2 = sample.tau_spring.tolist()
            th1, th2 = sample.theta.tolist()
            w1, w2 = sample.dtheta.tolist()
            qd = ref.q_d.ravel().tolist()
            (d01, d02, d11, d12, d21, d22, _, _, _, _) = qd
            out = self._terms(
                q1, q2, v1, v2, tau1, tau2, w1, w2, th1, th2, sample, ref, qd, self._zero_J, True
            )
        except (_UnsupportedError, AttributeError, TypeError, ValueError):
            return None
        (U1, U2, dU1, dU2, ddU1, ddU2, qt1, qt2, s11, s12, lam, M11, M12, M22, B) = out
        g1, g2, _ = self._gains
        ki11, ki12, ki21, ki22 = self._K_inv
        j11, j12, j21, j22 = self._J
        k11, k12, k21, k22 = self._K
        # backstepping (4)
        thd1 = d01 + (ki11 * U1 + ki12 * U2)
        thd2 = d02 + (ki21 * U1 + ki22 * U2)
        dthd1 = d11 + (ki11 * dU1 + ki12 * dU2)
        dthd2 = d12 + (ki21 * dU1 + ki22 * dU2)
        ddthd1 = d21 + (ki11 * ddU1 + ki12 * ddU2)
        ddthd2 = d22 + (ki21 * ddU1 + ki22 * ddU2)
        tt1, tt2 = th1 - thd1, th2 - thd2
        dtt1, dtt2 = w1 - dthd1, w2 - dthd2
        s21, s22 = dtt1 + g2 * tt1, dtt2 + g2 * tt2
        ddr1, ddr2 = ddthd1 - g2 * dtt1, ddthd2 - g2 * dtt2
        # U = J θ̈_r + U_r − γ₁ s₂  (K(θ_d − q_d) = U_r)
        Ua = (j11 * ddr1 + j12 * ddr2) + U1 - g1 * s21
        Ub = (j21 * ddr1 + j22 * ddr2) + U2 - g1 * s22
        if B is not None:  # Ü_r = ddU_r + B U: solve (I − J K⁻¹ B) U = U⁰
            b11, b12, b21, b22 = B
            x11, x12 = j11 * ki11 + j12 * ki21, j11 * ki12 + j12 * ki22  # J K⁻¹
            x21, x22 = j21 * ki11 + j22 * ki21, j21 * ki12 + j22 * ki22
            a11 = 1.0 - (x11 * b11 + x12 * b21)
            a12 = -(x11 * b12 + x12 * b22)
            a21 = -(x21 * b11 + x22 * b21)
            a22 = 1.0 - (x21 * b12 + x22 * b22)
            dA = a11 * a22 - a12 * a21
            Ua, Ub = (a22 * Ua - a12 * Ub) / dA, (a11 * Ub - a21 * Ua) / dA
        # V (6)
        e1, e2 = qt1 - tt1, qt2 - tt2
        V = (
            0.5 * ((s11 * M11 + s12 * M12) * s11 + (s11 * M12 + s12 * M22) * s12)
            + 0.5 * ((s21 * j11 + s22 * j21) * s21 + (s21 * j12 + s22 * j22) * s22)
            + g1 * g2 * ((qt1 * qt1 + qt2 * qt2) + (tt1 * tt1 + tt2 * tt2))
            + 0.5 * ((e1 * k11 + e2 * k21) * e1 + (e1 * k12 + e2 * k22) * e2)
        )
        a = _array
        return self._make_command(a((Ua, Ub)), V, a((U1, U2)), a((thd1, thd2)), a(lam))

    def rigid(self, sample: Sample, ref: Reference) -> Any:
        """:meth:`RigidController.compute`: U = U_r on the motor side (q := θ, M + J)."""
        try:
            th1, th2 = sample.theta.tolist()
            w1, w2 = sample.dtheta.tolist()
            qd = ref.q_d.ravel().tolist()
            (d01, d02, _, _, _, _, _, _, _, _) = qd
            out = self._terms(
                th1, th2, w1, w2, 0.0, 0.0, w1, w2, th1, th2, sample, ref, qd, self._rigid_J,
                False,
            )
        except (_UnsupportedError, AttributeError, TypeError, ValueError):
            return None
        (U1, U2, _, _, _, _, qt1, qt2, s11, s12, lam, M11, M12, M22, _) = out
        g1, g2, _ = self._gains
        ki11, ki12, ki21, ki22 = self._K_inv
        V = 0.5 * ((s11 * M11 + s12 * M12) * s11 + (s11 * M12 + s12 * M22) * s12) + (
            g1 * g2 * (qt1 * qt1 + qt2 * qt2)
        )
        thd1 = d01 + (ki11 * U1 + ki12 * U2)
        thd2 = d02 + (ki21 * U1 + ki22 * U2)
        a = _array
        return self._make_command(a((U1, U2)), V, a((U1, U2)), a((thd1, thd2)), a(lam))

    # -- U_r of (5) with its derivatives and λ_d of (15) ------------------------------------------
    def _terms(
        self,
        q1: float,
        q2: float,
        v1: float,
        v2: float,
        tau1: float,
        tau2: float,
        w1: float,
        w2: float,
        th1: float,
        th2: float,
        sample: Sample,
        ref: Reference,
        qd: list[float],
        mj: tuple[float, float, float],
        flexible: bool,
    ) -> tuple:
        """:func:`.rigid.rigid_terms` in floats; ``mj`` is added to M (J for the rigid model).

        Returns (U_r, U̇_r, Ü_r, q̃, s₁) flattened, λ_d (list, m), (M₁₁, M₁₂, M₂₂) and B of
        Ü_r = ddU_r + B U (row-major 4-tuple, or None without a regulated set or ``flexible``).
        """
        a, alpha, beta, gA, gB, l1, l2 = self._arm
        k11, k12, k21, k22 = self._K
        g1, g2, Kf = self._gains
        (d01, d02, d11, d12, d21, d22, d31, d32, d41, d42) = qd
        cos, sin = math.cos, math.sin
        c, s = cos(q2), sin(q2)
        q12 = q1 + q2
        c1, sn1 = cos(q1), sin(q1)
        c12, s12 = cos(q12), sin(q12)
        w12 = v1 + v2

        # regulated set: ∇g rows, ∇̇g q̇, measured λ, targets λ*, P_q = ∇gᵀλ
        law = ref.law
        S = ref.force_set
        rows = None
        P1 = P2 = dP1 = dP2 = 0.0
        if S and law is _CONSTRAINED:
            if len(S) > 2:
                raise _UnsupportedError
            lam_meas = sample.lambda_.tolist()
            target = ref.lambda_target
            lam_t = target.tolist() if target is not None else None
            jt11, jt12 = -l1 * sn1 - l2 * s12, -l2 * s12  # tip Jacobian
            jt21, jt22 = l1 * c1 + l2 * c12, l2 * c12
            dj12, dj22 = -l2 * c12 * w12, -l2 * s12 * w12  # its derivative along q̇
            dj11, dj21 = -l1 * c1 * v1 + dj12, -l1 * sn1 * v1 + dj22
            rows = []
            for i in S:
                nx, ny = self._planes[i]
                gr1 = nx * jt11 + ny * jt21
                gr2 = nx * jt12 + ny * jt22
                dgq = (nx * dj11 + ny * dj21) * v1 + (nx * dj12 + ny * dj22) * v2
                lm_i = lam_meas[i]
                rows.append((i, gr1, gr2, dgq, lam_t[i] if lam_t is not None else 0.0))
                P1 += gr1 * lm_i
                P2 += gr2 * lm_i
                dP1 += (nx * dj11 + ny * dj21) * lm_i  # ∇̇gᵀλ, λ held
                dP2 += (nx * dj12 + ny * dj22) * lm_i

        # link motion (NOTES 6): q̈ from (1) with the measured spring torque, q⁽³⁾ from its rate
        mj11, mj12, mj22 = mj
        ac = a * c
        M11 = alpha + 2.0 * ac + mj11
        M12 = beta + ac + mj12
        M22 = beta + mj22
        det = M11 * M22 - M12 * M12
        i11, i12, i22 = M22 / det, -M12 / det, M11 / det
        h = -a * s  # C = [[h v2, h (v1 + v2)], [−h v1, 0]]
        C11, C12, C21 = h * v2, h * w12, -h * v1
        G2 = gB * c12
        G1 = gA * c1 + G2
        r1 = tau1 + P1 - (C11 * v1 + C12 * v2) - G1
        r2 = tau2 + P2 - C21 * v1 - G2
        a1 = i11 * r1 + i12 * r2
        a2 = i12 * r1 + i22 * r2
        al12 = a1 + a2
        dc = -s * v2
        ddc = -c * v2 * v2 - s * a2
        dM11, dM12 = 2.0 * a * dc, a * dc
        ddM11, ddM12 = 2.0 * a * ddc, a * ddc
        dh = -ac * v2
        ddh = a * s * v2 * v2 - ac * a2
        dC11 = dh * v2 + h * a2
        dC12 = dh * w12 + h * al12
        dC21 = -dh * v1 - h * a1
        dG2 = -gB * s12 * w12
        dG1 = -gA * sn1 * v1 + dG2
        ddG2 = -gB * (c12 * w12 * w12 + s12 * al12)
        ddG1 = -gA * (c1 * v1 * v1 + sn1 * a1) + ddG2
        e1, e2 = w1 - v1, w2 - v2
        dtau1 = k11 * e1 + k12 * e2 + dP1
        dtau2 = k21 * e1 + k22 * e2 + dP2
        r1 = dtau1 - (dM11 * a1 + dM12 * a2) - (dC11 * v1 + dC12 * v2) - (C11 * a1 + C12 * a2) - dG1
        r2 = dtau2 - dM12 * a1 - dC21 * v1 - C21 * a1 - dG2
        dlam = None
        if rows is not None:
            # persistent contacts: q⁽³⁾ and λ̇ from the jerk-level constraint
            # ∇g q⁽³⁾ + 2∇̇g q̈ + ∇̈g q̇ = 0 (.rigid.link_motion); ∇̈g from the tip's J̈
            ww = w12 * w12
            jdd12 = l2 * (s12 * ww - c12 * al12)
            jdd22 = -l2 * (c12 * ww + s12 * al12)
            jdd11 = l1 * (sn1 * v1 * v1 - c1 * a1) + jdd12
            jdd21 = -l1 * (c1 * v1 * v1 + sn1 * a1) + jdd22
            mr1 = i11 * r1 + i12 * r2
            mr2 = i12 * r1 + i22 * r2
            rhs = []
            kin = []  # per row: ∇̇g, ∇̈g
            for i, gr1, gr2, _, _ in rows:
                nx, ny = self._planes[i]
                dg1, dg2 = nx * dj11 + ny * dj21, nx * dj12 + ny * dj22
                ddg1, ddg2 = nx * jdd11 + ny * jdd21, nx * jdd12 + ny * jdd22
                kin.append((dg1, dg2, ddg1, ddg2))
                rhs.append(
                    -2.0 * (dg1 * a1 + dg2 * a2) - (ddg1 * v1 + ddg2 * v2)
                    - (gr1 * mr1 + gr2 * mr2)
                )
            delassus = _delassus(rows, i11, i12, i22)  # reused by the snap level and λ_d
            dlam = _solve(delassus, rhs)
            dr1 = dr2 = 0.0  # ∇gᵀλ̇
            for (_, gr1, gr2, _, _), dl in zip(rows, dlam, strict=True):
                dr1 += gr1 * dl
                dr2 += gr2 * dl
            r1 += dr1
            r2 += dr2
        j1 = i11 * r1 + i12 * r2
        j2 = i12 * r1 + i22 * r2
        ddC11 = ddh * v2 + 2.0 * dh * a2 + h * j2
        ddC12 = ddh * w12 + 2.0 * dh * al12 + h * (j1 + j2)
        ddC21 = -ddh * v1 - 2.0 * dh * a1 - h * j1
        ddlam = B = None
        if rows is not None and flexible:
            # snap level (.rigid.link_motion): λ̈ = λ̈₀ + Λ U, Λ = −A⁻¹ ∇g M⁻¹ K J⁻¹
            ji11, ji12, ji21, ji22 = self._J_inv
            # ∇⃛g rows from J⃛_tip: columns l e⊥(φ), d³e⊥ = (φ̇³ − φ⃛) e − 3φ̇φ̈ e⊥
            u1_, x1_ = v1 * v1 * v1 - j1, 3.0 * v1 * a1
            j12_ = j1 + j2
            u2_, x2_ = w12 * w12 * w12 - j12_, 3.0 * w12 * al12
            X1, Y1 = u1_ * c1 + x1_ * sn1, u1_ * sn1 - x1_ * c1
            X2, Y2 = u2_ * c12 + x2_ * s12, u2_ * s12 - x2_ * c12
            t11, t12, t21, t22 = l1 * X1 + l2 * X2, l2 * X2, l1 * Y1 + l2 * Y2, l2 * Y2
            # θ̈ at U = 0 and τ̈ = K(θ̈ − q̈)
            tha1 = -(ji11 * tau1 + ji12 * tau2)
            tha2 = -(ji21 * tau1 + ji22 * tau2)
            ta1, ta2 = tha1 - a1, tha2 - a2
            r1 = k11 * ta1 + k12 * ta2
            r2 = k21 * ta1 + k22 * ta2
            # − 2Ṁ q⁽³⁾ − M̈ q̈ − d²/dt²(C q̇ + G)
            r1 -= 2.0 * (dM11 * j1 + dM12 * j2) + (ddM11 * a1 + ddM12 * a2) + (
                (ddC11 * v1 + ddC12 * v2) + 2.0 * (dC11 * a1 + dC12 * a2)
                + (C11 * j1 + C12 * j2) + ddG1
            )
            r2 -= 2.0 * dM12 * j1 + ddM12 * a1 + (
                ddC21 * v1 + 2.0 * dC21 * a1 + C21 * j1 + ddG2
            )
            for (i, _, _, _, _), (dg1, dg2, ddg1, ddg2), dl in zip(rows, kin, dlam, strict=True):
                lm_i = lam_meas[i]
                r1 += lm_i * ddg1 + 2.0 * dl * dg1
                r2 += lm_i * ddg2 + 2.0 * dl * dg2
            mr1 = i11 * r1 + i12 * r2
            mr2 = i12 * r1 + i22 * r2
            # W = M⁻¹ K J⁻¹
            kj11, kj12 = k11 * ji11 + k12 * ji21, k11 * ji12 + k12 * ji22
            kj21, kj22 = k21 * ji11 + k22 * ji21, k21 * ji12 + k22 * ji22
            W11, W12 = i11 * kj11 + i12 * kj21, i11 * kj12 + i12 * kj22
            W21, W22 = i12 * kj11 + i22 * kj21, i12 * kj12 + i22 * kj22
            rhs2, dw = [], []
            for (i, gr1, gr2, _, _), (dg1, dg2, ddg1, ddg2) in zip(rows, kin, strict=True):
                nx, ny = self._planes[i]
                d3g1, d3g2 = nx * t11 + ny * t21, nx * t12 + ny * t22
                rhs2.append(
                    -3.0 * (dg1 * j1 + dg2 * j2) - 3.0 * (ddg1 * a1 + ddg2 * a2)
                    - (d3g1 * v1 + d3g2 * v2) - (gr1 * mr1 + gr2 * mr2)
                )
                dw.append((gr1 * W11 + gr2 * W21, gr1 * W12 + gr2 * W22))  # (∇g W) row
            ddlam = _solve(delassus, rhs2)
            # Λ = −A⁻¹ ∇g W, column by column; B = (1 + 2K_f) ∇gᵀΛ (row-major)
            col1 = _solve(delassus, [w[0] for w in dw])
            col2 = _solve(delassus, [w[1] for w in dw])
            kf2 = 1.0 + 2.0 * Kf
            b11 = b12 = b21 = b22 = 0.0
            for (_, gr1, gr2, _, _), L1, L2 in zip(rows, col1, col2, strict=True):
                b11 -= gr1 * L1
                b12 -= gr1 * L2
                b21 -= gr2 * L1
                b22 -= gr2 * L2
            B = (kf2 * b11, kf2 * b12, kf2 * b21, kf2 * b22)

        # q_r jets and s₁ (Section 3)
        qt1, qt2 = q1 - d01, q2 - d02
        dqr1, dqr2 = d11 - g2 * qt1, d12 - g2 * qt2
        ddqr1, ddqr2 = d21 - g2 * (v1 - d11), d22 - g2 * (v2 - d12)
        d3qr1, d3qr2 = d31 - g2 * (a1 - d21), d32 - g2 * (a2 - d22)
        d4qr1, d4qr2 = d41 - g2 * (j1 - d31), d42 - g2 * (j2 - d32)
        s11, s12_ = v1 - dqr1, v2 - dqr2
        if law is _TRANSITION:  # s̄₁ = q̄̇ + γ₂ q̄, q̄ = q − q_d*
            qs = ref.q_star
            (p01, p02, p11, p12, p21, p22, p31, p32, _, _) = (
                qd if qs is None else qs.ravel().tolist()
            )
            sg1, sg2 = (v1 - p11) + g2 * (q1 - p01), (v2 - p12) + g2 * (q2 - p02)
            dsg1, dsg2 = (a1 - p21) + g2 * (v1 - p11), (a2 - p22) + g2 * (v2 - p12)
            ddsg1, ddsg2 = (j1 - p31) + g2 * (a1 - p21), (j2 - p32) + g2 * (a2 - p22)
        else:
            sg1, sg2 = s11, s12_
            dsg1, dsg2 = a1 - ddqr1, a2 - ddqr2
            ddsg1, ddsg2 = j1 - d3qr1, j2 - d3qr2

        # U_r of (5) and its two derivatives along the motion
        Mddqr1 = M11 * ddqr1 + M12 * ddqr2
        Mddqr2 = M12 * ddqr1 + M22 * ddqr2
        U1 = Mddqr1 + (C11 * dqr1 + C12 * dqr2) + G1 - g1 * sg1
        U2 = Mddqr2 + C21 * dqr1 + G2 - g1 * sg2
        dU1 = (
            (dM11 * ddqr1 + dM12 * ddqr2)
            + (M11 * d3qr1 + M12 * d3qr2)
            + (dC11 * dqr1 + dC12 * dqr2)
            + (C11 * ddqr1 + C12 * ddqr2)
            + dG1
            - g1 * dsg1
        )
        dU2 = (
            dM12 * ddqr1 + (M12 * d3qr1 + M22 * d3qr2) + dC21 * dqr1 + C21 * ddqr1 + dG2 - g1 * dsg2
        )
        ddU1 = (
            (ddM11 * ddqr1 + ddM12 * ddqr2)
            + 2.0 * (dM11 * d3qr1 + dM12 * d3qr2)
            + (M11 * d4qr1 + M12 * d4qr2)
            + (ddC11 * dqr1 + ddC12 * dqr2)
            + 2.0 * (dC11 * ddqr1 + dC12 * ddqr2)
            + (C11 * d3qr1 + C12 * d3qr2)
            + ddG1
            - g1 * ddsg1
        )
        ddU2 = (
            ddM12 * ddqr1
            + 2.0 * dM12 * d3qr1
            + (M12 * d4qr1 + M22 * d4qr2)
            + ddC21 * dqr1
            + 2.0 * dC21 * ddqr1
            + C21 * d3qr1
            + ddG2
            - g1 * ddsg2
        )

        lam = self._zeros_m
        if rows is not None:
            lam = self._zeros_m.copy()
            # θ̃ at λ_d = λ*: U_c⁰ = U_nc − (1 + K_f) ∇gᵀλ* + K_f P_q, θ̃⁰ = θ − q_d − K⁻¹U_c⁰
            kf1 = 1.0 + Kf
            L1 = L2 = 0.0
            for _, gr1, gr2, _, ls in rows:
                L1 += gr1 * ls
                L2 += gr2 * ls
            Uc1 = U1 - kf1 * L1 + Kf * P1
            Uc2 = U2 - kf1 * L2 + Kf * P2
            ki11, ki12, ki21, ki22 = self._K_inv
            tt1 = th1 - d01 - (ki11 * Uc1 + ki12 * Uc2)
            tt2 = th2 - d02 - (ki21 * Uc1 + ki22 * Uc2)
            # F of (11) = −M q̈_r + (C + γ₁) s₁ + K(q̃ − θ̃⁰), and M⁻¹F
            x1, x2 = qt1 - tt1, qt2 - tt2
            F1 = -Mddqr1 + ((C11 + g1) * s11 + C12 * s12_) + (k11 * x1 + k12 * x2)
            F2 = -Mddqr2 + (C21 * s11 + g1 * s12_) + (k21 * x1 + k22 * x2)
            mf1 = i11 * F1 + i12 * F2
            mf2 = i12 * F1 + i22 * F2
            # (15): λ_d = λ* + A⁻¹b / (1 + K_f), b = ∇̇g q̇ − ∇g M⁻¹F (A from the jerk level)
            corr = _solve(delassus, [dgq - (gr1 * mf1 + gr2 * mf2)
                                     for _, gr1, gr2, dgq, _ in rows])  # fmt: skip
            Pd1 = Pd2 = 0.0
            for (i, gr1, gr2, _, ls), c in zip(rows, corr, strict=True):
                lam_i = ls + c / kf1
                lam[i] = lam_i
                Pd1 += gr1 * lam_i
                Pd2 += gr2 * lam_i
            U1 = U1 - kf1 * Pd1 + Kf * P1
            U2 = U2 - kf1 * Pd2 + Kf * P2
            # force terms ∇gᵀμ: μ̇ = (1 + 2K_f)λ̇ − 2(1 + K_f)λ̇*, μ̈ likewise (.rigid docstring)
            dlt, ddlt = ref.dlambda_target, ref.ddlambda_target
            dlt = dlt.tolist() if dlt is not None else None
            ddlt = ddlt.tolist() if ddlt is not None else None
            kf2 = 1.0 + 2.0 * Kf
            for k, (i, gr1, gr2, _, _) in enumerate(rows):
                nx, ny = self._planes[i]
                mu = Kf * lam_meas[i] - kf1 * lam[i]
                dmu = kf2 * dlam[k]
                ddmu = kf2 * ddlam[k] if ddlam is not None else 0.0
                if dlt is not None:  # a prescribed profile: blend after t_f, ramp (18)
                    dmu -= 2.0 * kf1 * dlt[i]
                    ddmu -= 2.0 * kf1 * ddlt[i]
                dg1, dg2 = nx * dj11 + ny * dj21, nx * dj12 + ny * dj22
                dU1 += mu * dg1 + gr1 * dmu
                dU2 += mu * dg2 + gr2 * dmu
                ddU1 += mu * (nx * jdd11 + ny * jdd21) + 2.0 * dg1 * dmu + gr1 * ddmu
                ddU2 += mu * (nx * jdd12 + ny * jdd22) + 2.0 * dg2 * dmu + gr2 * ddmu
        return (U1, U2, dU1, dU2, ddU1, ddU2, qt1, qt2, s11, s12_, lam, M11, M12, M22, B)
