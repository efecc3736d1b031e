"""Rigid-body model of the elastic-joint arm, eq. (1), and its time derivatives along a motion.

Link side ``M(q) q̈ + C(q, q̇) q̇ + G(q) + K(q − θ) = ∇g(q)ᵀ λ``, motor side
``J θ̈ + K(θ − q) = U``. :class:`ArmModel` is the small interface the integrator and the controller
use; :class:`TwoLinkArm` is the closed-form planar two-link arm of Section 7 (q₂ relative to link
1, base at the origin, gravity along −y). C is the Christoffel-symbol matrix, so Ṁ − 2C is skew
(Property 1, NOTES 7).

The ``*_jet`` methods return a quantity and its first time derivatives along a motion given by
the derivatives of q (``dq, ddq, d3q``); the controller needs them for U̇_r, Ü_r (NOTES 6).
The model is immutable once built (MuJoCo/Pinocchio model–data split); every call is a pure
function of its arguments.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.config import ArmParams
from flexjoint_common.jit import ENABLED as JIT_ENABLED
from flexjoint_common.jit import njit

__all__ = [
    "IK_OK", "ArmModel", "TwoLinkArm", "build_model", "ik_jet", "ik_jet_generic", "ik_jet_two_link",
]  # fmt: skip

Array = NDArray[np.float64]


def _frozen(a: Array) -> Array:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


class ArmModel(ABC):
    """Planar n-link elastic-joint arm: constant data and the functions of eq. (1)."""

    n: int
    joint_names: tuple[str, ...]
    K: Array  # stiffness [N m/rad], (n, n) SPD
    K_inv: Array
    J: Array  # motor inertia [kg m^2], (n, n) diagonal
    torque_limit: Array  # [N m], (n,)

    @abstractmethod
    def M(self, q: Array) -> Array:
        """Inertia matrix M(q), (n, n) SPD."""

    @abstractmethod
    def C(self, q: Array, dq: Array) -> Array:
        """Coriolis/centrifugal matrix from Christoffel symbols, (n, n)."""

    @abstractmethod
    def G(self, q: Array) -> Array:
        """Gravity torques G(q) = ∂U_g/∂q, (n,)."""

    @abstractmethod
    def potential(self, q: Array) -> float:
        """Gravitational potential energy U_g(q) [J]."""

    @abstractmethod
    def tip(self, q: Array) -> Array:
        """Tip position p(q) in the world frame, (2,) [m]."""

    def tips(self, q_rows: Array) -> Array:
        """:meth:`tip` of each row of ``q_rows`` (k, n): (k, 2)."""
        return np.array([self.tip(q) for q in q_rows]).reshape(len(q_rows), 2)

    @abstractmethod
    def jac_tip(self, q: Array) -> Array:
        """Tip Jacobian ∂p/∂q, (2, n)."""

    @abstractmethod
    def djac_tip(self, q: Array, dq: Array) -> Array:
        """Time derivative of the tip Jacobian along q̇, (2, n)."""

    @abstractmethod
    def ddjac_tip(self, q: Array, dq: Array, ddq: Array) -> Array:
        """Second time derivative of the tip Jacobian along (q̇, q̈), (2, n)."""

    @abstractmethod
    def d3jac_tip(self, q: Array, dq: Array, ddq: Array, d3q: Array) -> Array:
        """d³/dt³ J_tip(q(t)) along (q̇, q̈, q⁽³⁾)."""

    @abstractmethod
    def tip_taylor(self, q_coeffs: Array) -> Array:
        """Taylor coefficients of p(q(t)) from those of q(t): (r+1, n) -> (r+1, 2)."""

    @abstractmethod
    def M_jet(self, q: Array, dq: Array, ddq: Array) -> tuple[Array, Array, Array]:
        """(M, Ṁ, M̈) along the motion."""

    @abstractmethod
    def C_jet(self, q: Array, dq: Array, ddq: Array, d3q: Array) -> tuple[Array, Array, Array]:
        """(C, Ċ, C̈) of C(q, q̇) along the motion."""

    @abstractmethod
    def G_jet(self, q: Array, dq: Array, ddq: Array) -> tuple[Array, Array, Array]:
        """(G, Ġ, G̈) along the motion."""

    @abstractmethod
    def ik(self, p: Array, elbow: float) -> Array:
        """Joint angles placing the tip at p on the elbow branch sign(q₂) = elbow."""

    def dM(self, q: Array, dq: Array) -> Array:
        """Ṁ(q, q̇)."""
        return self.M_jet(q, dq, np.zeros(self.n))[1]

    def kinetic_energy(self, q: Array, dq: Array, dtheta: Array) -> float:
        """½ q̇ᵀM q̇ + ½ θ̇ᵀJ θ̇ [J]."""
        return 0.5 * float(dq @ self.M(q) @ dq) + 0.5 * float(dtheta @ self.J @ dtheta)

    def energy(self, q: Array, dq: Array, theta: Array, dtheta: Array) -> float:
        """Total mechanical energy: kinetic + gravity + spring ½(q − θ)ᵀK(q − θ) [J]."""
        e = q - theta
        return self.kinetic_energy(q, dq, dtheta) + self.potential(q) + 0.5 * float(e @ self.K @ e)


class TwoLinkArm(ArmModel):
    """Planar two-link arm of Section 7 in closed form (NOTES, "Closed-form model")."""

    def __init__(self, params: ArmParams) -> None:
        if params.n != 2:
            raise ValueError(f"TwoLinkArm has 2 joints, got {params.n}")
        self.params = params
        self.n = 2
        self.joint_names = params.joints
        l1, l2 = params.link_lengths
        m1, m2 = params.link_masses
        i1, i2 = params.link_inertias
        c1, c2 = params.link_com
        self.l1, self.l2 = l1, l2
        self.gravity = params.gravity
        # M11 = alpha + 2 a cos q2, M12 = beta + a cos q2, M22 = beta
        self.a = m2 * l1 * c2
        self.alpha = m1 * c1 * c1 + i1 + i2 + m2 * (l1 * l1 + c2 * c2)
        self.beta = i2 + m2 * c2 * c2
        # gravity: U_g = g (A sin q1 + B sin(q1 + q2))
        self.gA = params.gravity * (m1 * c1 + m2 * l1)
        self.gB = params.gravity * m2 * c2
        self.K = _frozen(params.stiffness_matrix())
        self.K_inv = _frozen(np.linalg.inv(self.K))
        self.J = _frozen(np.diag(params.motor_inertias))
        self.torque_limit = _frozen(params.torque_limit)

    # -- dynamics -------------------------------------------------------------------------------
    def M(self, q: Array) -> Array:
        c = math.cos(q[1])
        m12 = self.beta + self.a * c
        return np.array([[self.alpha + 2.0 * self.a * c, m12], [m12, self.beta]])

    def C(self, q: Array, dq: Array) -> Array:
        h = -self.a * math.sin(q[1])
        return np.array([[h * dq[1], h * (dq[0] + dq[1])], [-h * dq[0], 0.0]])

    def G(self, q: Array) -> Array:
        c12 = math.cos(q[0] + q[1])
        return np.array([self.gA * math.cos(q[0]) + self.gB * c12, self.gB * c12])

    def potential(self, q: Array) -> float:
        return self.gA * math.sin(q[0]) + self.gB * math.sin(q[0] + q[1])

    def M_jet(self, q: Array, dq: Array, ddq: Array) -> tuple[Array, Array, Array]:
        c, s = math.cos(q[1]), math.sin(q[1])
        dc = -s * dq[1]
        ddc = -c * dq[1] ** 2 - s * ddq[1]
        a = self.a
        M = np.array([[self.alpha + 2 * a * c, self.beta + a * c], [self.beta + a * c, self.beta]])
        dM = np.array([[2 * a * dc, a * dc], [a * dc, 0.0]])
        ddM = np.array([[2 * a * ddc, a * ddc], [a * ddc, 0.0]])
        return M, dM, ddM

    def C_jet(self, q: Array, dq: Array, ddq: Array, d3q: Array) -> tuple[Array, Array, Array]:
        c, s = math.cos(q[1]), math.sin(q[1])
        a = self.a
        h = -a * s
        dh = -a * c * dq[1]
        ddh = a * s * dq[1] ** 2 - a * c * ddq[1]
        v1, v2 = dq
        a1, a2 = ddq
        j1, j2 = d3q
        C = np.array([[h * v2, h * (v1 + v2)], [-h * v1, 0.0]])
        dC = np.array(
            [[dh * v2 + h * a2, dh * (v1 + v2) + h * (a1 + a2)], [-dh * v1 - h * a1, 0.0]]
        )
        ddC = np.array(
            [
                [
                    ddh * v2 + 2 * dh * a2 + h * j2,
                    ddh * (v1 + v2) + 2 * dh * (a1 + a2) + h * (j1 + j2),
                ],
                [-ddh * v1 - 2 * dh * a1 - h * j1, 0.0],
            ]
        )
        return C, dC, ddC

    def G_jet(self, q: Array, dq: Array, ddq: Array) -> tuple[Array, Array, Array]:
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
        w1, w12 = dq[0], dq[0] + dq[1]
        al1, al12 = ddq[0], ddq[0] + ddq[1]
        A, B = self.gA, self.gB
        g12 = B * c12
        dg12 = -B * s12 * w12
        ddg12 = -B * (c12 * w12 * w12 + s12 * al12)
        G = np.array([A * c1 + g12, g12])
        dG = np.array([-A * s1 * w1 + dg12, dg12])
        ddG = np.array([-A * (c1 * w1 * w1 + s1 * al1) + ddg12, ddg12])
        return G, dG, ddG

    # -- kinematics ------------------------------------------------------------------------------
    def tip(self, q: Array) -> Array:
        q12 = q[0] + q[1]
        return np.array(
            [
                self.l1 * math.cos(q[0]) + self.l2 * math.cos(q12),
                self.l1 * math.sin(q[0]) + self.l2 * math.sin(q12),
            ]
        )

    def tips(self, q_rows: Array) -> Array:
        q_rows = np.ascontiguousarray(q_rows, dtype=float)
        out = np.empty((q_rows.shape[0], 2))
        _tips_two_link(self.l1, self.l2, q_rows, out)
        return out

    def jac_tip(self, q: Array) -> Array:
        q12 = q[0] + q[1]
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q12), math.cos(q12)
        l1, l2 = self.l1, self.l2
        return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])

    def djac_tip(self, q: Array, dq: Array) -> Array:
        q12 = q[0] + q[1]
        w1, w12 = dq[0], dq[0] + dq[1]
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q12), math.cos(q12)
        l1, l2 = self.l1, self.l2
        return np.array(
            [
                [-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12],
                [-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12],
            ]
        )

    def ddjac_tip(self, q: Array, dq: Array, ddq: Array) -> Array:
        q12 = q[0] + q[1]
        w1, w12 = dq[0], dq[0] + dq[1]
        a1, a12 = ddq[0], ddq[0] + ddq[1]
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q12), math.cos(q12)
        l1, l2 = self.l1, self.l2
        e12 = l2 * (s12 * w12 * w12 - c12 * a12)
        f12 = -l2 * (c12 * w12 * w12 + s12 * a12)
        return np.array(
            [
                [l1 * (s1 * w1 * w1 - c1 * a1) + e12, e12],
                [-l1 * (c1 * w1 * w1 + s1 * a1) + f12, f12],
            ]
        )

    def d3jac_tip(self, q: Array, dq: Array, ddq: Array, d3q: Array) -> Array:
        # columns of J are l e⊥(φ) sums, e⊥ = (−sin φ, cos φ): d³e⊥/dt³ = (φ̇³ − φ⃛) e − 3φ̇φ̈ e⊥
        l1, l2 = self.l1, self.l2
        cols = []
        for phi, w, a, j in (
            (q[0], dq[0], ddq[0], d3q[0]),
            (q[0] + q[1], dq[0] + dq[1], ddq[0] + ddq[1], d3q[0] + d3q[1]),
        ):
            c, s = math.cos(phi), math.sin(phi)
            u, v = w * w * w - j, 3.0 * w * a
            cols.append((u * c + v * s, u * s - v * c))
        (x1, y1), (x12, y12) = cols
        return np.array([[l1 * x1 + l2 * x12, l2 * x12], [l1 * y1 + l2 * y12, l2 * y12]])

    def tip_taylor(self, q_coeffs: Array) -> Array:
        # p = Re/Im of l1 exp(i q1) + l2 exp(i (q1 + q2)), exponentials of Taylor series
        q_coeffs = np.asarray(q_coeffs, dtype=float)
        z = self.l1 * _exp_i_taylor(q_coeffs[:, 0]) + self.l2 * _exp_i_taylor(
            q_coeffs[:, 0] + q_coeffs[:, 1]
        )
        return np.stack([z.real, z.imag], axis=1)

    def ik_jet(self, p_jet: Array, elbow: float) -> Array:
        """:func:`ik_jet` in closed form up to the 4th derivative (:func:`ik_jet_two_link`).

        Raises ValueError on an unreachable target or a singular configuration, with the
        messages of :meth:`_ik`.
        """
        pj = p_jet if type(p_jet) is np.ndarray and p_jet.dtype == _F64 else None
        if pj is None:
            pj = np.asarray(p_jet, dtype=float)
        rows = pj.shape[0]
        if rows > 5 or pj.ndim != 2 or pj.shape[1] != 2:
            return ik_jet_generic(self, pj, elbow)
        if JIT_ENABLED:
            out = np.empty((rows, 2))
            if ik_jet_two_link(self.l1, self.l2, float(elbow), pj, out) == IK_OK:
                return out
        else:
            rows_out = [[0.0, 0.0] for _ in range(rows)]
            if ik_jet_two_link(self.l1, self.l2, float(elbow), pj.tolist(), rows_out) == IK_OK:
                return np.array(rows_out)
        q1, q2 = self._ik(float(pj[0, 0]), float(pj[0, 1]), elbow)  # raises if unreachable
        raise ValueError(f"singular configuration at q = ({q1:.6g}, {q2:.6g})")

    def _ik(self, x: float, y: float, elbow: float) -> tuple[float, float]:
        l1, l2 = self.l1, self.l2
        c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if not -1.0 <= c2 <= 1.0:  # also refuses NaN
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"tip target ({x}, {y}) is unreachable: not a finite point")
            r = math.hypot(x, y)
            raise ValueError(
                f"tip target ({x:.4g}, {y:.4g}) is unreachable: distance {r:.4g} m outside "
                f"[{abs(l1 - l2):.4g}, {l1 + l2:.4g}] m"
            )
        q2 = math.copysign(math.acos(c2), elbow if elbow != 0.0 else 1.0)
        q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        return q1, q2

    def ik(self, p: Array, elbow: float) -> Array:
        return np.array(self._ik(float(p[0]), float(p[1]), elbow))


_F64 = np.dtype(np.float64)
IK_OK, IK_UNREACHABLE, IK_SINGULAR = 0, 1, 2


@njit
def ik_jet_two_link(l1: float, l2: float, elbow: float, pj: Array, out: Array) -> int:
    """Joint jet of the tip jet ``pj`` (r + 1 ≤ 5 rows) into ``out``; a status code.

    With φ₁ = q₁, φ₂ = q₁ + q₂, e_i = (cos φ_i, sin φ_i) and e_i⊥ its rotation by +π/2,
    p = l₁e₁ + l₂e₂ and, per link, the derivatives of e(φ(t)) are
    ė = φ̇ e⊥,  ë = φ̈ e⊥ − φ̇² e,  e⃛ = (φ⃛ − φ̇³) e⊥ − 3φ̇φ̈ e,
    e⁽⁴⁾ = (φ⁽⁴⁾ − 6φ̇²φ̈) e⊥ − (4φ̇φ⃛ + 3φ̈² − φ̇⁴) e.
    The unknown φ⁽ᵏ⁾ enters through B = [l₁e₁⊥ | l₂e₂⊥] only (det B = l₁l₂ sin q₂), so
    each order is a 2 × 2 solve: φ⁽ᵏ⁾ = B⁻¹(p⁽ᵏ⁾ − rest_k). Position: the elbow branch of
    ``elbow`` (sign of q₂), as :meth:`TwoLinkArm._ik`. ``pj`` and ``out`` are (rows, 2) arrays,
    or nested lists when interpreted (``a[i][j]`` indexing: a third of the cost of ``a[i, j]``
    on numpy scalars).
    """
    rows = len(pj)
    x, y = pj[0][0], pj[0][1]
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= c2 <= 1.0:  # also refuses NaN
        return IK_UNREACHABLE
    q2 = math.copysign(math.acos(c2), elbow if elbow != 0.0 else 1.0)
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    c1, s1 = math.cos(q1), math.sin(q1)
    c2, s2 = math.cos(q1 + q2), math.sin(q1 + q2)
    # B = [[-l1 s1, -l2 s2], [l1 c1, l2 c2]] maps (φ̇₁, φ̇₂) to ṗ; J_tip = B [[1, 0], [1, 1]]
    det = l1 * l2 * (s2 * c1 - s1 * c2)
    if abs(det) < 1e-9:
        return IK_SINGULAR
    b11, b12, b21, b22 = l2 * c2 / det, l2 * s2 / det, -l1 * c1 / det, -l1 * s1 / det
    out[0][0], out[0][1] = q1, q2
    if rows == 1:
        return IK_OK
    # order 1
    x, y = pj[1][0], pj[1][1]
    f1, f2 = b11 * x + b12 * y, b21 * x + b22 * y
    out[1][0], out[1][1] = f1, f2 - f1
    if rows == 2:
        return IK_OK
    # order 2: rest = −Σ l φ̇² e
    A1, A2 = l1 * f1 * f1, l2 * f2 * f2
    x, y = pj[2][0] + (A1 * c1 + A2 * c2), pj[2][1] + (A1 * s1 + A2 * s2)
    g1, g2 = b11 * x + b12 * y, b21 * x + b22 * y
    out[2][0], out[2][1] = g1, g2 - g1
    if rows == 3:
        return IK_OK
    # order 3: rest = Σ l(−φ̇³ e⊥ − 3φ̇φ̈ e), e⊥ = (−sin, cos)
    P1, P2 = -l1 * f1 * f1 * f1, -l2 * f2 * f2 * f2
    Q1, Q2 = -3.0 * l1 * f1 * g1, -3.0 * l2 * f2 * g2
    x = pj[3][0] - ((-P1 * s1 + Q1 * c1) + (-P2 * s2 + Q2 * c2))
    y = pj[3][1] - ((P1 * c1 + Q1 * s1) + (P2 * c2 + Q2 * s2))
    h1, h2 = b11 * x + b12 * y, b21 * x + b22 * y
    out[3][0], out[3][1] = h1, h2 - h1
    if rows == 4:
        return IK_OK
    # order 4: rest = Σ l(−6φ̇²φ̈ e⊥ − (4φ̇φ⃛ + 3φ̈² − φ̇⁴) e)
    P1, P2 = -6.0 * l1 * f1 * f1 * g1, -6.0 * l2 * f2 * f2 * g2
    Q1 = -l1 * (4.0 * f1 * h1 + 3.0 * g1 * g1 - f1 * f1 * f1 * f1)
    Q2 = -l2 * (4.0 * f2 * h2 + 3.0 * g2 * g2 - f2 * f2 * f2 * f2)
    x = pj[4][0] - ((-P1 * s1 + Q1 * c1) + (-P2 * s2 + Q2 * c2))
    y = pj[4][1] - ((P1 * c1 + Q1 * s1) + (P2 * c2 + Q2 * s2))
    k1, k2 = b11 * x + b12 * y, b21 * x + b22 * y
    out[4][0], out[4][1] = k1, k2 - k1
    return IK_OK


@njit
def _tips_two_link(l1: float, l2: float, q: Array, out: Array) -> None:
    """:meth:`TwoLinkArm.tip` row by row (the same arithmetic)."""
    for k in range(q.shape[0]):
        q12 = q[k, 0] + q[k, 1]
        out[k, 0] = l1 * math.cos(q[k, 0]) + l2 * math.cos(q12)
        out[k, 1] = l1 * math.sin(q[k, 0]) + l2 * math.sin(q12)


def _warm_up() -> None:
    """Compile (or load) this module's kernels (:func:`flexjoint_common.jit.warm_up`)."""
    pj = np.array([[1.0, 0.5], [0.1, 0.2], [0.0, 0.1], [0.3, 0.0], [0.0, 0.0]])
    ik_jet_two_link(1.0, 1.0, 1.0, pj, np.empty((5, 2)))


def _exp_i_taylor(phi: Array) -> Array:
    """Taylor coefficients of exp(i φ(t)) from those of φ(t) (standard recurrence)."""
    r = len(phi) - 1
    out = np.zeros(r + 1, dtype=complex)
    out[0] = complex(math.cos(phi[0]), math.sin(phi[0]))
    for k in range(1, r + 1):
        acc = 0j
        for j in range(1, k + 1):
            acc += j * phi[j] * out[k - j]
        out[k] = 1j * acc / k
    return out


_FACT = (1.0, 1.0, 2.0, 6.0, 24.0, 120.0, 720.0)


def ik_jet(model: ArmModel, p_jet: Array, elbow: float) -> Array:
    """Joint jet (q, q̇, …, q⁽ʳ⁾) whose tip follows the task jet p_jet = (p, ṗ, …, p⁽ʳ⁾).

    Solved order by order in Taylor coefficients: p_k = J(q) q_k + [p(q_<k)]_k.
    Raises ValueError on unreachable targets or a singular Jacobian.
    """
    p_jet = np.asarray(p_jet, dtype=float)
    fast = getattr(model, "ik_jet", None)
    if fast is not None:
        return fast(p_jet, elbow)
    return ik_jet_generic(model, p_jet, elbow)


def ik_jet_generic(model: ArmModel, p_jet: Array, elbow: float) -> Array:
    """:func:`ik_jet` for any model, through ``tip_taylor`` (the reference for fast paths)."""
    p_jet = np.asarray(p_jet, dtype=float)
    r = p_jet.shape[0] - 1
    pc = p_jet / np.array(_FACT[: r + 1])[:, None]  # derivatives -> Taylor coefficients
    qc = np.zeros((r + 1, model.n))
    qc[0] = model.ik(p_jet[0], elbow)
    jac = model.jac_tip(qc[0])
    if abs(np.linalg.det(jac)) < 1e-9:
        raise ValueError(f"singular configuration at q = {qc[0]} (tip Jacobian not invertible)")
    for k in range(1, r + 1):
        rest = model.tip_taylor(qc[: k + 1])[k]  # with qc[k] = 0
        qc[k] = np.linalg.solve(jac, pc[k] - rest)
    return qc * np.array(_FACT[: r + 1])[:, None]


def build_model(params: ArmParams) -> ArmModel:
    """The model named by ``arm.model`` (a registry, so that another arm can be added)."""
    models: dict[str, type[ArmModel]] = {"two_link": TwoLinkArm}
    return models[params.model](params)  # type: ignore[call-arg]
