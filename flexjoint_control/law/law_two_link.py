"""The controller (4)–(6) of :mod:`.controllers` for the two-link arm, in floats.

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

Anything else (more than two regulated constraints, a singular Delassus matrix, a plane index
out of range, inputs that are not float arrays of the expected sizes) returns ``None``, and the
controller takes the generic path, which computes the same thing or raises the same error.
``test/test_controller_kernel.py`` checks the kernel against the generic path.

One source, compiled or interpreted. The arithmetic is in module-level functions
(:func:`flexible_kernel`, :func:`rigid_kernel`, their shared :func:`_terms`, :func:`_delassus`
and :func:`_solve`) on floats, ints, bools, tuples and 1-D float sequences only, decorated with
:func:`flexjoint_common.jit.njit`: numba compiles them when it is installed and
``FLEXJOINT_JIT`` is not ``0``, else they run as they are in CPython. The methods
:meth:`TwoLinkControlKernel.flexible` and :meth:`~TwoLinkControlKernel.rigid` unpack the Sample
into floats (``tolist``: any dtype, read-only views), the Reference into its jets q_d, q_d* (1-D
views, 10 floats), an int law code and, for each regulated row, the plane index, measured λ,
target λ* and its rates, call the kernel once, and make the Command from the flat float64 buffer
the kernel fills (U, U_r, θ_d, λ_d are views of it). The constants (arm, K, K⁻¹, J, J⁻¹, gains;
the planes' normals) are float64 arrays. Interpreted, constants and jets are lists of floats
instead: indexing a numpy array gives numpy scalars, whose arithmetic is several times slower
(same values). The compiled code raises nothing for control flow: what the kernel does not cover
makes it return ``ok = False``, the unsupported flag (the exception _UnsupportedError of the
earlier, interpreted-only kernel), and the method returns ``None``; a zero division (a singular
M, or a singular I − J K⁻¹B in the snap level) raises ZeroDivisionError both ways. Both ways
give the same floats bit for bit: numba compiles without fast-math (no reassociation, no fused
multiply-add) and calls the same libm; ``test/test_controller_kernel.py`` checks it, in process
and against a ``FLEXJOINT_JIT=0`` process. :func:`_warm_up` compiles the signatures the
controller passes (``python -m flexjoint_common.jit``); jets of another dtype or layout, or
read-only, would make numba compile one more specialization at their first call.
"""

from __future__ import annotations

import dataclasses
import math
from operator import index as _index
from typing import Any

import numpy as np

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.jit import ENABLED, njit
from flexjoint_common.model import ArmModel, TwoLinkArm
from flexjoint_common.sample import Sample
from flexjoint_control.config import ControlParams
from flexjoint_control.law.signals import Command, Law, Reference

__all__ = [
    "CODE_CONSTRAINED", "CODE_FREE", "CODE_TRANSITION", "LAW_CODES", "TwoLinkControlKernel",
    "flexible_kernel", "rigid_kernel",
]  # fmt: skip

# law codes of the kernels (Law members are Python objects)
CODE_FREE, CODE_CONSTRAINED, CODE_TRANSITION = 0, 1, 2
LAW_CODES = {Law.FREE: CODE_FREE, Law.CONSTRAINED: CODE_CONSTRAINED,
             Law.TRANSITION: CODE_TRANSITION}  # fmt: skip
_LAW_CONSTRAINED = Law.CONSTRAINED
_LAW_TRANSITION = Law.TRANSITION
#: the kernels' output buffer: U, U_r, θ_d (2 each), then λ_d (m)
_OUT_U, _OUT_UR, _OUT_THD, _OUT_LAM = slice(0, 2), slice(2, 4), slice(4, 6), slice(6, None)
_N_OUT = 6
_zeros = np.zeros


# -- compiled kernels (numba nopython subset: floats, ints, tuples, 1-D float sequences) ---------
@njit
def _delassus(
    n: int, ia: int, ib: int, ga1: float, ga2: float, gb1: float, gb2: float,
    i11: float, i12: float, i22: float,
) -> tuple:  # fmt: skip
    """A = ∇g M⁻¹ ∇gᵀ of the ``n`` (1 or 2) regulated rows ``ia``, ``ib`` with gradients
    ``(ga1, ga2)``, ``(gb1, gb2)``: ``(ok, (A11, A12, A21, A22, det A))`` (A11 = A for one row);
    ok is False if singular (the generic path raises) or a row is repeated."""
    if n == 1:
        A = ga1 * (i11 * ga1 + i12 * ga2) + ga2 * (i12 * ga1 + i22 * ga2)
        return A != 0.0, (A, 0.0, 0.0, 0.0, 0.0)  # ok: not zero, not NaN
    ua1, ua2 = i11 * ga1 + i12 * ga2, i12 * ga1 + i22 * ga2  # M⁻¹∇g_iᵀ
    ub1, ub2 = i11 * gb1 + i12 * gb2, i12 * gb1 + i22 * gb2
    A11, A12 = ga1 * ua1 + ga2 * ua2, ga1 * ub1 + ga2 * ub2
    A21, A22 = gb1 * ua1 + gb2 * ua2, gb1 * ub1 + gb2 * ub2
    dA = A11 * A22 - A12 * A21
    return dA != 0.0 and ia != ib, (A11, A12, A21, A22, dA)


@njit
def _solve(n: int, A: tuple, b0: float, b1: float) -> tuple[float, float]:
    """A⁻¹b for a :func:`_delassus` matrix (Cramer's rule for two rows); b1 unused for one."""
    if n == 1:
        return b0 / A[0], 0.0
    A11, A12, A21, A22, dA = A
    return (A22 * b0 - A12 * b1) / dA, (A11 * b1 - A21 * b0) / dA


@njit
def _ur_rates(
    M11: float, M12: float, M22: float, dM11: float, dM12: float, ddM11: float, ddM12: float,
    C11: float, C12: float, C21: float, dC11: float, dC12: float, dC21: float, ddC11: float,
    ddC12: float, ddC21: float, G1: float, G2: float, dG1: float, dG2: float, ddG1: float,
    ddG2: float, dqr1: float, dqr2: float, ddqr1: float, ddqr2: float, d3qr1: float,
    d3qr2: float, d4qr1: float, d4qr2: float, sg1: float, sg2: float, dsg1: float, dsg2: float,
    ddsg1: float, ddsg2: float, g1: float,
) -> tuple:  # fmt: skip
    """U_r of (5), M q̈_r + C q̇_r + G − γ₁ s̄₁, and its first two time derivatives, from the jets
    of M (M₂₂ constant, C₂₂ = 0), C, G, q_r and s̄₁ along the motion; also M q̈_r (for F of
    (11)). Returns (M q̈_r, U_r, U̇_r, Ü_r), each as two floats."""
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
    return Mddqr1, Mddqr2, U1, U2, dU1, dU2, ddU1, ddU2


@njit
def _terms(
    c: Any, planes: Any,
    q1: float, q2: float, v1: float, v2: float, tau1: float, tau2: float,
    th1: float, th2: float, w1: float, w2: float,
    qd: Any, qs: Any, law: int,
    n: int, ia: int, ib: int, la: float, lb: float, lta: float, ltb: float,
    rates: bool, dlta: float, dltb: float, ddlta: float, ddltb: float,
    mj11: float, mj12: float, mj22: float, flexible: bool, out: Any,
) -> tuple:  # fmt: skip
    """:func:`.rigid.rigid_terms` in floats; ``(mj11, mj12, mj22)`` is added to M (J for the
    rigid model).

    ``c`` the constants (:meth:`TwoLinkControlKernel._setup`), ``planes`` the normals (n_x, n_y
    of plane i at 2i, 2i + 1), ``qd``/``qs`` the jets q_d, q_d* (10 floats, row-major (5, 2);
    ``qs`` used by U_t only). ``n`` regulated rows (0 unless U_c): plane indices ``ia``, ``ib``
    (in [0, m)), measured λ ``la``, ``lb``, targets λ* ``lta``, ``ltb``; ``rates``: λ̇*
    ``dlta``, ``dltb`` and λ̈* ``ddlta``, ``ddltb`` are given. λ_d is written to ``out[6:]``.

    Returns (ok, U_r, U̇_r, Ü_r, q̃, s₁ flattened, M₁₁, M₁₂, M₂₂, B) with B of
    Ü_r = ddU_r + B U row-major (zeros without a regulated set or ``flexible``); ok is False
    (the rest zeros) if the kernel does not cover the input.
    """
    (a, alpha, beta, gA, gB, l1, l2, k11, k12, k21, k22, ki11, ki12, ki21, ki22,
     _, _, _, _, ji11, ji12, ji21, ji22, g1, g2, Kf) = c  # fmt: skip
    if len(qd) != 10 or len(qs) != 10:
        return (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                0.0, 0.0, 0.0, 0.0)  # fmt: skip
    (d01, d02, d11, d12, d21, d22, d31, d32, d41, d42) = qd
    cos, sin = math.cos, math.sin
    c_, s = cos(q2), sin(q2)
    q12 = q1 + q2
    c1, sn1 = cos(q1), sin(q1)
    c12, s12 = cos(q12), sin(q12)
    w12 = v1 + v2

    # regulated set (rows a, b): ∇g rows, ∇̇g q̇, measured λ, targets λ*, P_q = ∇gᵀλ
    rows = n > 0
    two = n == 2
    P1 = P2 = dP1 = dP2 = 0.0
    nxa = nya = nxb = nyb = 0.0
    ga1 = ga2 = gb1 = gb2 = dgqa = dgqb = 0.0  # ∇g_i, ∇̇g_i q̇
    dga1 = dga2 = dgb1 = dgb2 = 0.0  # ∇̇g_i
    if rows:
        jt11, jt12 = -l1 * sn1 - l2 * s12, -l2 * s12  # tip Jacobian
        jt21, jt22 = l1 * c1 + l2 * c12, l2 * c12
        dj12, dj22 = -l2 * c12 * w12, -l2 * s12 * w12  # its derivative along q̇
        dj11, dj21 = -l1 * c1 * v1 + dj12, -l1 * sn1 * v1 + dj22
        nxa, nya = planes[2 * ia], planes[2 * ia + 1]
        ga1 = nxa * jt11 + nya * jt21
        ga2 = nxa * jt12 + nya * jt22
        dga1, dga2 = nxa * dj11 + nya * dj21, nxa * dj12 + nya * dj22
        dgqa = dga1 * v1 + dga2 * v2
        P1 += ga1 * la
        P2 += ga2 * la
        dP1 += dga1 * la  # ∇̇gᵀλ, λ held
        dP2 += dga2 * la
        if two:
            nxb, nyb = planes[2 * ib], planes[2 * ib + 1]
            gb1 = nxb * jt11 + nyb * jt21
            gb2 = nxb * jt12 + nyb * jt22
            dgb1, dgb2 = nxb * dj11 + nyb * dj21, nxb * dj12 + nyb * dj22
            dgqb = dgb1 * v1 + dgb2 * v2
            P1 += gb1 * lb
            P2 += gb2 * lb
            dP1 += dgb1 * lb
            dP2 += dgb2 * lb

    # link motion (NOTES 6): q̈ from (1) with the measured spring torque, q⁽³⁾ from its rate
    ac = a * c_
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
    ddc = -c_ * v2 * v2 - s * a2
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
    jdd11 = jdd12 = jdd21 = jdd22 = 0.0
    ddga1 = ddga2 = ddgb1 = ddgb2 = 0.0  # ∇̈g_i
    dla = dlb = 0.0  # λ̇
    delassus = (0.0, 0.0, 0.0, 0.0, 0.0)
    if rows:
        # persistent contacts: q⁽³⁾ and λ̇ from the jerk-level constraint
        # ∇g q⁽³⁾ + 2∇̇g q̈ + ∇̈g q̇ = 0 (.rigid.link_motion); ∇̈g from the tip's J̈
        ww = w12 * w12
        jdd12 = l2 * (s12 * ww - c12 * al12)
        jdd22 = -l2 * (c12 * ww + s12 * al12)
        jdd11 = l1 * (sn1 * v1 * v1 - c1 * a1) + jdd12
        jdd21 = -l1 * (c1 * v1 * v1 + sn1 * a1) + jdd22
        mr1 = i11 * r1 + i12 * r2
        mr2 = i12 * r1 + i22 * r2
        ddga1, ddga2 = nxa * jdd11 + nya * jdd21, nxa * jdd12 + nya * jdd22
        rhsa = (
            -2.0 * (dga1 * a1 + dga2 * a2) - (ddga1 * v1 + ddga2 * v2)
            - (ga1 * mr1 + ga2 * mr2)
        )  # fmt: skip
        rhsb = 0.0
        if two:
            ddgb1, ddgb2 = nxb * jdd11 + nyb * jdd21, nxb * jdd12 + nyb * jdd22
            rhsb = (
                -2.0 * (dgb1 * a1 + dgb2 * a2) - (ddgb1 * v1 + ddgb2 * v2)
                - (gb1 * mr1 + gb2 * mr2)
            )  # fmt: skip
        ok, delassus = _delassus(n, ia, ib, ga1, ga2, gb1, gb2, i11, i12, i22)
        if not ok:  # reused by the snap level and λ_d
            return (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                    0.0, 0.0, 0.0, 0.0)  # fmt: skip
        dla, dlb = _solve(n, delassus, rhsa, rhsb)
        dr1 = dr2 = 0.0  # ∇gᵀλ̇
        dr1 += ga1 * dla
        dr2 += ga2 * dla
        if two:
            dr1 += gb1 * dlb
            dr2 += gb2 * dlb
        r1 += dr1
        r2 += dr2
    j1 = i11 * r1 + i12 * r2
    j2 = i12 * r1 + i22 * r2
    ddC11 = ddh * v2 + 2.0 * dh * a2 + h * j2
    ddC12 = ddh * w12 + 2.0 * dh * al12 + h * (j1 + j2)
    ddC21 = -ddh * v1 - 2.0 * dh * a1 - h * j1
    ddla = ddlb = 0.0  # λ̈
    B11 = B12 = B21 = B22 = 0.0
    if rows and flexible:
        # snap level (.rigid.link_motion): λ̈ = λ̈₀ + Λ U, Λ = −A⁻¹ ∇g M⁻¹ K J⁻¹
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
        r1 += la * ddga1 + 2.0 * dla * dga1
        r2 += la * ddga2 + 2.0 * dla * dga2
        if two:
            r1 += lb * ddgb1 + 2.0 * dlb * dgb1
            r2 += lb * ddgb2 + 2.0 * dlb * dgb2
        mr1 = i11 * r1 + i12 * r2
        mr2 = i12 * r1 + i22 * r2
        # W = M⁻¹ K J⁻¹
        kj11, kj12 = k11 * ji11 + k12 * ji21, k11 * ji12 + k12 * ji22
        kj21, kj22 = k21 * ji11 + k22 * ji21, k21 * ji12 + k22 * ji22
        W11, W12 = i11 * kj11 + i12 * kj21, i11 * kj12 + i12 * kj22
        W21, W22 = i12 * kj11 + i22 * kj21, i12 * kj12 + i22 * kj22
        d3g1, d3g2 = nxa * t11 + nya * t21, nxa * t12 + nya * t22  # ∇⃛g_i
        rhs2a = (
            -3.0 * (dga1 * j1 + dga2 * j2) - 3.0 * (ddga1 * a1 + ddga2 * a2)
            - (d3g1 * v1 + d3g2 * v2) - (ga1 * mr1 + ga2 * mr2)
        )
        dwa1, dwa2 = ga1 * W11 + ga2 * W21, ga1 * W12 + ga2 * W22  # (∇g W) row
        rhs2b = dwb1 = dwb2 = 0.0
        if two:
            d3g1, d3g2 = nxb * t11 + nyb * t21, nxb * t12 + nyb * t22
            rhs2b = (
                -3.0 * (dgb1 * j1 + dgb2 * j2) - 3.0 * (ddgb1 * a1 + ddgb2 * a2)
                - (d3g1 * v1 + d3g2 * v2) - (gb1 * mr1 + gb2 * mr2)
            )
            dwb1, dwb2 = gb1 * W11 + gb2 * W21, gb1 * W12 + gb2 * W22
        ddla, ddlb = _solve(n, delassus, rhs2a, rhs2b)
        # Λ = −A⁻¹ ∇g W, column by column; B = (1 + 2K_f) ∇gᵀΛ (row-major)
        La1, Lb1 = _solve(n, delassus, dwa1, dwb1)
        La2, Lb2 = _solve(n, delassus, dwa2, dwb2)
        kf2 = 1.0 + 2.0 * Kf
        b11 = b12 = b21 = b22 = 0.0
        b11 -= ga1 * La1
        b12 -= ga1 * La2
        b21 -= ga2 * La1
        b22 -= ga2 * La2
        if two:
            b11 -= gb1 * Lb1
            b12 -= gb1 * Lb2
            b21 -= gb2 * Lb1
            b22 -= gb2 * Lb2
        B11, B12, B21, B22 = kf2 * b11, kf2 * b12, kf2 * b21, kf2 * b22

    # q_r jets and s₁ (Section 3)
    qt1, qt2 = q1 - d01, q2 - d02
    dqr1, dqr2 = d11 - g2 * qt1, d12 - g2 * qt2
    ddqr1, ddqr2 = d21 - g2 * (v1 - d11), d22 - g2 * (v2 - d12)
    d3qr1, d3qr2 = d31 - g2 * (a1 - d21), d32 - g2 * (a2 - d22)
    d4qr1, d4qr2 = d41 - g2 * (j1 - d31), d42 - g2 * (j2 - d32)
    s11, s12_ = v1 - dqr1, v2 - dqr2
    if law == CODE_TRANSITION:  # s̄₁ = q̄̇ + γ₂ q̄, q̄ = q − q_d* (the caller passes q_d if none)
        (p01, p02, p11, p12, p21, p22, p31, p32, _, _) = qs
        sg1, sg2 = (v1 - p11) + g2 * (q1 - p01), (v2 - p12) + g2 * (q2 - p02)
        dsg1, dsg2 = (a1 - p21) + g2 * (v1 - p11), (a2 - p22) + g2 * (v2 - p12)
        ddsg1, ddsg2 = (j1 - p31) + g2 * (a1 - p21), (j2 - p32) + g2 * (a2 - p22)
    else:
        sg1, sg2 = s11, s12_
        dsg1, dsg2 = a1 - ddqr1, a2 - ddqr2
        ddsg1, ddsg2 = j1 - d3qr1, j2 - d3qr2

    # U_r of (5) and its two derivatives along the motion
    Mddqr1, Mddqr2, U1, U2, dU1, dU2, ddU1, ddU2 = _ur_rates(
        M11, M12, M22, dM11, dM12, ddM11, ddM12, C11, C12, C21, dC11, dC12, dC21, ddC11, ddC12,
        ddC21, G1, G2, dG1, dG2, ddG1, ddG2, dqr1, dqr2, ddqr1, ddqr2, d3qr1, d3qr2, d4qr1, d4qr2,
        sg1, sg2, dsg1, dsg2, ddsg1, ddsg2, g1,
    )  # fmt: skip

    if rows:
        # θ̃ at λ_d = λ*: U_c⁰ = U_nc − (1 + K_f) ∇gᵀλ* + K_f P_q, θ̃⁰ = θ − q_d − K⁻¹U_c⁰
        kf1 = 1.0 + Kf
        L1 = L2 = 0.0
        L1 += ga1 * lta
        L2 += ga2 * lta
        if two:
            L1 += gb1 * ltb
            L2 += gb2 * ltb
        Uc1 = U1 - kf1 * L1 + Kf * P1
        Uc2 = U2 - kf1 * L2 + Kf * P2
        tt1 = th1 - d01 - (ki11 * Uc1 + ki12 * Uc2)
        tt2 = th2 - d02 - (ki21 * Uc1 + ki22 * Uc2)
        # F of (11) = −M q̈_r + (C + γ₁) s₁ + K(q̃ − θ̃⁰), and M⁻¹F
        x1, x2 = qt1 - tt1, qt2 - tt2
        F1 = -Mddqr1 + ((C11 + g1) * s11 + C12 * s12_) + (k11 * x1 + k12 * x2)
        F2 = -Mddqr2 + (C21 * s11 + g1 * s12_) + (k21 * x1 + k22 * x2)
        mf1 = i11 * F1 + i12 * F2
        mf2 = i12 * F1 + i22 * F2
        # (15): λ_d = λ* + A⁻¹b / (1 + K_f), b = ∇̇g q̇ − ∇g M⁻¹F (A from the jerk level)
        corra, corrb = _solve(
            n, delassus, dgqa - (ga1 * mf1 + ga2 * mf2), dgqb - (gb1 * mf1 + gb2 * mf2)
        )
        Pd1 = Pd2 = 0.0
        lda = lta + corra / kf1
        out[_N_OUT + ia] = lda
        Pd1 += ga1 * lda
        Pd2 += ga2 * lda
        ldb = 0.0
        if two:
            ldb = ltb + corrb / kf1
            out[_N_OUT + ib] = ldb
            Pd1 += gb1 * ldb
            Pd2 += gb2 * ldb
        U1 = U1 - kf1 * Pd1 + Kf * P1
        U2 = U2 - kf1 * Pd2 + Kf * P2
        # force terms ∇gᵀμ: μ̇ = (1 + 2K_f)λ̇ − 2(1 + K_f)λ̇*, μ̈ likewise (.rigid docstring)
        kf2 = 1.0 + 2.0 * Kf
        mu = Kf * la - kf1 * lda
        dmu = kf2 * dla
        ddmu = kf2 * ddla if flexible else 0.0
        if rates:  # a prescribed profile: blend after t_f, ramp (18)
            dmu -= 2.0 * kf1 * dlta
            ddmu -= 2.0 * kf1 * ddlta
        dU1 += mu * dga1 + ga1 * dmu
        dU2 += mu * dga2 + ga2 * dmu
        ddU1 += mu * ddga1 + 2.0 * dga1 * dmu + ga1 * ddmu
        ddU2 += mu * ddga2 + 2.0 * dga2 * dmu + ga2 * ddmu
        if two:
            mu = Kf * lb - kf1 * ldb
            dmu = kf2 * dlb
            ddmu = kf2 * ddlb if flexible else 0.0
            if rates:
                dmu -= 2.0 * kf1 * dltb
                ddmu -= 2.0 * kf1 * ddltb
            dU1 += mu * dgb1 + gb1 * dmu
            dU2 += mu * dgb2 + gb2 * dmu
            ddU1 += mu * ddgb1 + 2.0 * dgb1 * dmu + gb1 * ddmu
            ddU2 += mu * ddgb2 + 2.0 * dgb2 * dmu + gb2 * ddmu
    return (True, U1, U2, dU1, dU2, ddU1, ddU2, qt1, qt2, s11, s12_, M11, M12, M22,
            B11, B12, B21, B22)  # fmt: skip


@njit
def flexible_kernel(
    c: Any, planes: Any,
    q1: float, q2: float, v1: float, v2: float, tau1: float, tau2: float,
    th1: float, th2: float, w1: float, w2: float,
    qd: Any, qs: Any, law: int,
    n: int, ia: int, ib: int, la: float, lb: float, lta: float, ltb: float,
    rates: bool, dlta: float, dltb: float, ddlta: float, ddltb: float, out: Any,
) -> tuple[bool, float]:  # fmt: skip
    """:meth:`FlexibleController.compute`: ``(ok, V)`` of (6); U, U_r, θ_d, λ_d into ``out``.

    Arguments as :func:`_terms` (the link state q, q̇, τ, then the motors' θ, θ̇)."""
    (ok, U1, U2, dU1, dU2, ddU1, ddU2, qt1, qt2, s11, s12, M11, M12, M22,
     b11, b12, b21, b22) = _terms(
        c, planes, q1, q2, v1, v2, tau1, tau2, th1, th2, w1, w2, qd, qs, law,
        n, ia, ib, la, lb, lta, ltb, rates, dlta, dltb, ddlta, ddltb, 0.0, 0.0, 0.0, True, out,
    )  # fmt: skip
    if not ok:
        return False, 0.0
    (_, _, _, _, _, _, _, k11, k12, k21, k22, ki11, ki12, ki21, ki22,
     j11, j12, j21, j22, _, _, _, _, g1, g2, _) = c  # fmt: skip
    d01, d02, d11, d12, d21, d22 = qd[0], qd[1], qd[2], qd[3], qd[4], qd[5]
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
    if n > 0:  # Ü_r = ddU_r + B U: solve (I − J K⁻¹ B) U = U⁰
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
    out[0], out[1], out[2], out[3], out[4], out[5] = Ua, Ub, U1, U2, thd1, thd2
    return True, V


@njit
def rigid_kernel(
    c: Any, planes: Any,
    q1: float, q2: float, v1: float, v2: float, tau1: float, tau2: float,
    th1: float, th2: float, w1: float, w2: float,
    qd: Any, qs: Any, law: int,
    n: int, ia: int, ib: int, la: float, lb: float, lta: float, ltb: float,
    rates: bool, dlta: float, dltb: float, ddlta: float, ddltb: float, out: Any,
) -> tuple[bool, float]:  # fmt: skip
    """:meth:`RigidController.compute`: U = U_r on the motor side (q := θ, M + J), ``(ok, V)``.

    The arguments of :func:`flexible_kernel`; the caller passes θ, θ̇, 0 as q, q̇, τ."""
    (_, _, _, _, _, _, _, _, _, _, _, ki11, ki12, ki21, ki22,
     j11, j12, _, j22, _, _, _, _, g1, g2, _) = c  # fmt: skip
    (ok, U1, U2, _, _, _, _, qt1, qt2, s11, s12, M11, M12, M22, _, _, _, _) = _terms(
        c, planes, q1, q2, v1, v2, tau1, tau2, th1, th2, w1, w2, qd, qs, law,
        n, ia, ib, la, lb, lta, ltb, rates, dlta, dltb, ddlta, ddltb, j11, j12, j22, False, out,
    )  # fmt: skip  (M + J: J symmetric)
    if not ok:
        return False, 0.0
    V = 0.5 * ((s11 * M11 + s12 * M12) * s11 + (s11 * M12 + s12 * M22) * s12) + (
        g1 * g2 * (qt1 * qt1 + qt2 * qt2)
    )
    d01, d02 = qd[0], qd[1]
    thd1 = d01 + (ki11 * U1 + ki12 * U2)
    thd2 = d02 + (ki21 * U1 + ki22 * U2)
    out[0], out[1], out[2], out[3], out[4], out[5] = U1, U2, U1, U2, thd1, thd2
    return True, V


def _command_setters() -> tuple[type, tuple[Any, ...]]:
    """Command and its fields' slot setters: ``Command(...)`` without the frozen dataclass
    ``__init__`` (hot path, like the plant's ``make_sample``)."""
    fields = dataclasses.fields(Command)
    if [f.name for f in fields] != ["U", "V", "U_r", "theta_d", "lambda_d"]:
        raise RuntimeError("Command fields changed: update law_two_link.TwoLinkControlKernel")
    return Command, tuple(Command.__dict__[f.name].__set__ for f in fields)


class TwoLinkControlKernel:
    """Plain-float controller terms of the two-link arm with half-plane constraints.

    :meth:`flexible` is :meth:`FlexibleController.compute`, :meth:`rigid` is
    :meth:`RigidController.compute`; both take (Sample, Reference) and return a ``Command``
    with fresh numpy arrays (views of one buffer per call), or ``None``: see the module
    docstring.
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

    def __init__(self, model: TwoLinkArm, constraints: HalfPlaneSet, gains: ControlParams) -> None:
        if not self.supports(model, constraints):
            raise ValueError(
                "TwoLinkControlKernel needs a TwoLinkArm (symmetric J) and a HalfPlaneSet"
            )
        arm = (model.a, model.alpha, model.beta, model.gA, model.gB, model.l1, model.l2)
        # the model's own K⁻¹, as the generic path
        self._setup(arm, model.K, model.K_inv, model.J, gains, constraints.normals)

    def _setup(
        self, arm: tuple[float, ...], K: Any, K_inv: Any, J: Any, gains: ControlParams, normals: Any
    ) -> None:
        """The constants as the kernels take them (float64 arrays; lists when interpreted)."""
        self.gains = gains
        self.m = len(normals)
        J = np.asarray(J, dtype=float)
        consts = np.array(
            (
                *arm,
                *np.asarray(K, dtype=float).ravel(),
                *np.asarray(K_inv, dtype=float).ravel(),
                *J.ravel(),
                *np.linalg.inv(J).ravel(),
                gains.gamma_1, gains.gamma_2, gains.K_f,
            ),
            dtype=np.float64,
        )  # fmt: skip
        if consts.shape != (26,):
            raise ValueError(f"TwoLinkControlKernel: {consts.size} constants, expected 26")
        planes = np.array(normals, dtype=np.float64).ravel()  # n_x, n_y of plane i at 2i, 2i + 1
        # compiled: float64 arrays; interpreted: lists of floats (numpy scalars are slow)
        self._c = consts if ENABLED else consts.tolist()
        self._planes = planes if ENABLED else planes.tolist()
        #: (constants, plane normals) as ``flexible_kernel`` / ``rigid_kernel`` take them
        #: (flexjoint_control.headless.compiled_loop)
        self.compiled_arguments = (self._c, self._planes)
        self._n_out = _N_OUT + self.m
        self._command, self._setters = _command_setters()
        self._new = object.__new__

    # -- the two controllers ---------------------------------------------------------------------
    def flexible(self, sample: Sample, ref: Reference) -> Any:
        """:meth:`FlexibleController.compute`: U of (4), V of (6); ``None`` if not covered."""
        return self._run(flexible_kernel, False, sample, ref)

    def rigid(self, sample: Sample, ref: Reference) -> Any:
        """:meth:`RigidController.compute`: U = U_r on the motor side (q := θ, M + J)."""
        return self._run(rigid_kernel, True, sample, ref)

    def _run(self, kernel: Any, rigid: bool, sample: Sample, ref: Reference) -> Any:
        """Sample and Reference unpacked for ``kernel`` (:func:`_terms`), its call, the
        Command; ``None`` if not covered (the kernel's flag, or inputs of other types/sizes)."""
        try:
            th1, th2 = sample.theta.tolist()
            w1, w2 = sample.dtheta.tolist()
            if rigid:  # the motor side: q := θ, q̇ := θ̇, no spring torque
                q1, q2, v1, v2, tau1, tau2 = th1, th2, w1, w2, 0.0, 0.0
            else:
                q1, q2 = sample.q.tolist()
                v1, v2 = sample.dq.tolist()
                tau1, tau2 = sample.tau_spring.tolist()
            qd = ref.q_d.ravel()
            if not ENABLED:
                qd = qd.tolist()
            qs = qd
            law = ref.law
            n = ia = ib = 0
            la = lb = lta = ltb = dlta = dltb = ddlta = ddltb = 0.0
            rates = False
            if law is _LAW_CONSTRAINED:
                code = CODE_CONSTRAINED
                S = ref.force_set
                n = len(S)
                if n:
                    if n > 2:
                        return None
                    m = self.m
                    lam = sample.lambda_.tolist()
                    target = ref.lambda_target
                    lt = target.tolist() if target is not None else None
                    dlt, ddlt = ref.dlambda_target, ref.ddlambda_target
                    if dlt is not None:
                        dlt, ddlt = dlt.tolist(), ddlt.tolist()
                        rates = True
                    ia = _index(S[0])  # plane indices (Python ints), negative ones too
                    if ia < 0:
                        ia += m
                    if not 0 <= ia < m:
                        return None
                    la = lam[ia]
                    if lt is not None:
                        lta = lt[ia]
                    if rates:
                        dlta, ddlta = dlt[ia], ddlt[ia]
                    if n == 2:
                        ib = _index(S[1])
                        if ib < 0:
                            ib += m
                        if not 0 <= ib < m:
                            return None
                        lb = lam[ib]
                        if lt is not None:
                            ltb = lt[ib]
                        if rates:
                            dltb, ddltb = dlt[ib], ddlt[ib]
            elif law is _LAW_TRANSITION:
                code = CODE_TRANSITION
                if ref.q_star is not None:
                    qs = ref.q_star.ravel()
                    if not ENABLED:
                        qs = qs.tolist()
            else:
                code = CODE_FREE
            out = _zeros(self._n_out)
            ok, V = kernel(
                self._c, self._planes, q1, q2, v1, v2, tau1, tau2, th1, th2, w1, w2, qd, qs,
                code, n, ia, ib, la, lb, lta, ltb, rates, dlta, dltb, ddlta, ddltb, out,
            )  # fmt: skip
        except (AttributeError, TypeError, ValueError):
            return None
        if not ok:
            return None
        # the Command without the frozen dataclass __init__ (see _command_setters)
        cmd = self._new(self._command)
        sU, sV, sUr, sth, slam = self._setters
        sU(cmd, out[_OUT_U])
        sV(cmd, V)
        sUr(cmd, out[_OUT_UR])
        sth(cmd, out[_OUT_THD])
        slam(cmd, out[_OUT_LAM])
        return cmd


def _warm_up() -> None:
    """Compile (or load from numba's cache) the kernels for the types the controller passes:
    every law (U_nc, U_t with and without q_d*, U_c with 0, 1, 2 regulated rows, with and
    without λ* and its rates), flexible and rigid, on a two-link arm and the floor and wall."""
    kernel = object.__new__(TwoLinkControlKernel)
    arm = (0.25, 1.5, 0.6, 14.7, 2.45, 0.5, 0.5)
    K = np.diag((2000.0, 2000.0))
    kernel._setup(
        arm, K, np.linalg.inv(K), np.diag((0.1, 0.1)),
        ControlParams(gamma_1=10.0, gamma_2=1.0, K_f=0.5, nu_p=(10.0, 10.0)),
        np.array(((0.0, 1.0), (-1.0, 0.0))),
    )  # fmt: skip
    two = np.array((0.3, -0.4))
    sample = Sample(
        0.0, np.array((1.5, -0.9)), two, two, np.array((1.51, -0.91)), two, two, two, two,
        np.array((5.0, 3.0)), two,
    )  # fmt: skip
    jet = np.array(((1.5, -0.9), (0.1, 0.2), (0.3, 0.4), (0.5, 0.6), (0.7, 0.8)))
    lam = np.array((10.0, 20.0))
    refs = [
        Reference(0.0, jet, Law.FREE),
        Reference(0.0, jet, Law.TRANSITION, jet + 0.01),
        Reference(0.0, jet, Law.TRANSITION),
        Reference(0.0, jet, Law.CONSTRAINED, None, (), lam),
    ]
    for S in ((0,), (1,), (0, 1)):
        refs.append(Reference(0.0, jet, Law.CONSTRAINED, None, S, lam))
        refs.append(Reference(0.0, jet, Law.CONSTRAINED, None, S, None))
        refs.append(Reference(0.0, jet, Law.CONSTRAINED, None, S, lam, None, None, lam, lam))
    for ref in refs:
        for method in (kernel.flexible, kernel.rigid):
            if method(sample, ref) is None:
                raise RuntimeError(f"controller kernel warm-up: {ref.law} {ref.force_set}")
