"""The Moreau–Jean step of :mod:`flexjoint_sim.moreau_jean` for the two-link arm, in plain floats.

Same equations, same order of decisions (active set, LCP, update); for n = 2 the numpy calls on
2 × 2 arrays cost 20–30 times the arithmetic, so this kernel writes the step out by hand:

- the 4 × 4 iteration matrix W is never formed: with the constant motor block
  ``J_c = J + cK`` the free velocity is ``v_free = S⁻¹ (r_v + T r_w)`` and
  ``w_free = J_c⁻¹ r_w + Tᵀ v_free`` with ``T = cK J_c⁻¹`` and the Schur complement
  ``S = M* + cK − T cK`` (``M* + cK`` when braked), inverted in closed form; only M* = M(q*)
  (one cosine) and the smooth forces change from one iterate of the fixed point to the next
  (r_w, T and cK − T cK are the same), so an iterate costs four trigonometric calls in free
  flight;
- the percussions move the motors through the same coupling, ``w⁺ − w_free = Tᵀ (v⁺ − v_free)``;
- the LCP is solved in closed form for one or two active constraints (the four supports of a
  2 × 2 P-matrix LCP, tried in the order of :func:`flexjoint_sim.lcp.solve_lcp`), and by
  :func:`~flexjoint_sim.lcp.solve_lcp` otherwise (more active constraints, or a numerically
  singular 2 × 2 Delassus matrix);
- in contact, each iterate also re-evaluates the active rows' gradients at q̂ (two more
  sine calls: the cosines are those of G(q̂)); at rest it stops after the first solve;
- the direct projection is skipped without trigonometry when a bound on the gaps at q_{k+1}
  (from g(q_k), ∇g(q_k) and ∇²g of a tip half-plane) shows nothing to do, and is otherwise
  solved in closed form for one or two rows (mixed 1 × 1 / 2 × 2 LCPs), by
  :func:`~flexjoint_sim.moreau_jean.project_positions` for more constraints.

One source, compiled or interpreted. The arithmetic is in module-level functions (``_step``,
``_contact``, ``_lcp2``, ``_project``, ``_maybe_project``, ``_mixed_small``, ``_tip``,
``_outputs``) on floats, ints, bools, homogeneous tuples and small float64 arrays, decorated
with :func:`flexjoint_common.jit.njit`: numba compiles them when it is installed, and they run
as plain Python otherwise (``FLEXJOINT_JIT=0``), with the same values bit for bit (IEEE
arithmetic without fast-math, the same libm sin and cos; ``test/test_kernel_equivalence.py``
checks it). The constants go in as one float64 array ``consts`` and the planes as an (m, 4) array
of rows (n_x, n_y, offset, e) when compiled (numba checks an array argument faster than a long
tuple), as tuples when interpreted (an item of a tuple is a Python float, one of an array a
numpy scalar, ~5× slower to fetch and multiply). The step returns a flat tuple of numbers
(``_step``'s docstring) that :class:`TwoLinkKernel` turns into the :data:`RawStep` of the plant.

The generic numpy solvers are out of reach of compiled code. Where the algebra above hands a
problem to them (more than two active rows or a degenerate 2 × 2 Delassus matrix for
:func:`~flexjoint_sim.lcp.solve_lcp`, more than two planes or a degenerate mixed LCP for
:func:`~flexjoint_sim.moreau_jean.project_positions`) the step calls a hook (``_lcp_generic``,
``_project_generic``) whose module-level version declines, and the step returns the status
``_UNSUPPORTED``. The wrapper then runs the same source again, interpreted, in a namespace
where the hooks are the generic solvers (:meth:`TwoLinkKernel._step_generic`): the same
operations in the same order up to each hook, whose result is then the generic solver's on the
very problem the compiled attempt stopped at (a rare path: redundant constraints, or more than
two in contact).

``test/test_kernel_equivalence.py`` checks it against the generic path.
"""

from __future__ import annotations

import functools
import math
import types
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.jit import ENABLED as JIT_ENABLED
from flexjoint_common.jit import njit
from flexjoint_common.model import ArmModel, TwoLinkArm
from flexjoint_sim.config import IntegratorParams
from flexjoint_sim.lcp import (
    CLEAN_RTOL,
    LCP_EMPTY,
    RESIDUAL_TOLERANCE,
    LCPResult,
    clean_percussions,
    solve_lcp,
)
from flexjoint_sim.moreau_jean import (
    FIXED_POINT_MAX,
    FIXED_POINT_RTOL,
    PROJECTION_MAX,
    PROJECTION_TOLERANCE,
    PROJECTION_TRIGGER,
    project_positions,
)

__all__ = ["RawStep", "TwoLinkKernel"]

#: (q1, q2, v1, v2, θ1, θ2, w1, w2, impulse or None, active bit mask, LCPResult,
#: contact bit mask: the constraints with a percussion P > 0)
RawStep = tuple[
    float,
    float,
    float,
    float,
    float,
    float,
    float,
    float,
    tuple[float, ...] | None,
    int,
    LCPResult,
    int,
]

_EPS = float(np.finfo(float).eps)
_F64 = np.dtype(np.float64)
_CLEAN_2 = CLEAN_RTOL * 2  # clean_percussions' threshold for two rows
#: The kernel skips computing the gaps at q_{k+1} when a bound keeps them within ±_SKIP of
#: zero: the trigger less 1e-14 m, a margin far above the round-off of g (~2e-16 m), so that
#: the kernel skips only what the generic path's exact test would not trigger either.
_SKIP = PROJECTION_TRIGGER - 1e-14

# -- the step's report, as numbers (``_step``'s docstring) ----------------------------------------
#: LCPResult.status by code; ``_UNSUPPORTED`` (−1): the step needs the generic numpy solvers.
_STATUSES = ("solved", "inaccurate", "failed")
_SOLVED, _INACCURATE, _UNSUPPORTED = 0, 1, -1
#: LCPResult.method by code: the kernel's own two, then every method solve_lcp reports.
_METHODS = ("empty", "closed_form", "enumeration", "nnls", "psd_enumeration", "regularised",
            "input", "non_finite", "exception")  # fmt: skip
_EMPTY, _CLOSED_FORM = 0, 1
_STATUS_CODE = {s: i for i, s in enumerate(_STATUSES)}
_METHOD_CODE = {s: i for i, s in enumerate(_METHODS)}
#: The impulse: none (no active row), all zero, P_ia = za and P_ib = zb (ib < 0: one row) with
#: zeros elsewhere, or the one of the last generic LCP solve (``_step_generic`` only).
_IMP_NONE, _IMP_ZERO, _IMP_ROWS, _IMP_GENERIC = 0, 1, 2, 3
#: The return of a step that needs the generic solvers (same types as a step's report).
_NOT_HERE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, _IMP_NONE, -1, 0.0, -1, 0.0, 0, 0,
             _UNSUPPORTED, _EMPTY, 0.0, 0)  # fmt: skip


@njit
def _step(
    q1: float,
    q2: float,
    v1: float,
    v2: float,
    t1: float,
    t2: float,
    w1: float,
    w2: float,
    U1: float,
    U2: float,
    brake: bool,
    held: int,
    consts: Any,
    planes: Any,
) -> tuple:
    """One step from (q, q̇, θ, θ̇) under U (ignored when braked); see the module docstring.

    ``held``: bit mask of the constraints in contact memory; ``consts``: the constants, in the
    order unpacked below (:meth:`TwoLinkKernel.__init__`); ``planes``: rows (n_x, n_y, offset,
    e). Returns (q⁺1, q⁺2, v⁺1, v⁺2, θ⁺1, θ⁺2, w⁺1, w⁺2, kind, ia, za, ib, zb, active mask,
    contact mask, status, method, residual, LCP size): the impulse by ``kind`` (``_IMP_*``; for
    ``_IMP_ROWS`` P_ia = za and, if ib ≥ 0, P_ib = zb, zero elsewhere), the LCP report by the
    indices in ``_STATUSES`` and ``_METHODS``. Status ``_UNSUPPORTED`` (the rest is then
    meaningless): the step needs a generic solver (module docstring).
    """
    (h, hs, ho, hn, a, alpha, beta, gA, gB, k11, k12, k22, j1, j2, T11, T12, T21, T22, s11, s12,
     s22, ji11, ji12, ji22, b11, b12, b22, l1, l2, hth, tol, ctol, project,
     th) = consts  # fmt: skip
    cos, sin = math.cos, math.sin
    c1 = cos(q1)
    c2 = cos(q2)
    q12 = q1 + q2
    c12 = cos(q12)
    M11 = alpha + 2.0 * a * c2
    M12 = beta + a * c2
    hc = -a * sin(q2)  # C = [[hc v2, hc (v1 + v2)], [−hc v1, 0]] (Christoffel)
    G2 = gB * c12
    fk1 = hc * v2 * (2.0 * v1 + v2) + gA * c1 + G2  # f_k = C(q_k, v_k) v_k + G(q_k)
    fk2 = G2 - hc * v1 * v1
    if brake:  # θ held, θ̇ = 0: e* = e_k + hθ(1 − θ) v_k
        es1 = q1 - t1 + hs * v1
        es2 = q2 - t2 + hs * v2
    else:
        es1 = q1 - t1 + hs * (v1 - w1)
        es2 = q2 - t2 + hs * (v2 - w2)
    Ke1 = k11 * es1 + k12 * es2
    Ke2 = k12 * es1 + k22 * es2
    if brake:  # braked: S = M(q*) + cK
        o11, o12, o22 = b11, b12, b22
        rw1 = rw2 = 0.0
    else:  # S = M(q*) + cK − T cK; the motor rows r_w are the same in every iterate
        o11, o12, o22 = s11, s12, s22
        rw1 = j1 * w1 + h * (U1 + Ke1)
        rw2 = j2 * w2 + h * (U2 + Ke2)
    tr1 = T11 * rw1 + T12 * rw2
    tr2 = T21 * rw1 + T22 * rw2

    kind, ia, za, ib, zb = _IMP_NONE, -1, 0.0, -1, 0.0
    mask = contact = 0
    status, method, residual, size = _SOLVED, _EMPTY, 0.0, 0
    m = len(planes)
    # the active rows: k of them, the first two kept as (ra, ∇g_ra, e ġ_ra), (rb, …); more go
    # to the generic solver, which rebuilds them from the mask
    k, ra, ga1, ga2, ea, rb, gb1, gb2, eb = 0, -1, 0.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
    g_min = math.inf  # min g_i(q_k), and max over the rows in contact memory
    g_held = -math.inf
    x = y = l2s = l2c = 0.0
    if m:
        l2s, l2c = l2 * sin(q12), l2 * c12
        x = l1 * c1 + l2c
        y = l1 * sin(q1) + l2s
        for i in range(m):
            nx, ny, off, e = planes[i]
            gr1 = ny * x - nx * y  # ∇g_i = n_iᵀ J_tip, J_tip = [[−y, −l2 s12], [x, l2 c12]]
            gr2 = ny * l2c - nx * l2s
            dg = gr1 * v1 + gr2 * v2
            g = nx * x + ny * y + off
            if g < g_min:
                g_min = g
            active = False
            if held and held >> i & 1:
                if g > g_held:
                    g_held = g
                active = g <= ctol  # persistent contact
            if active or g + hth * dg <= tol:  # or predicted gap
                mask |= 1 << i
                if k == 0:
                    ra, ga1, ga2, ea = i, gr1, gr2, e * dg
                elif k == 1:
                    rb, gb1, gb2, eb = i, gr1, gr2, e * dg
                k += 1

    # the fixed point on (q⁺, v⁺) (MoreauJean._step): M at q* = q + θ(q̂ − q), the smooth
    # forces f_k + θ(f(q̂, v̂) − f_k), Newton's law with ∇g(q̂); projected once the converged
    # iterate needed it. The first iterate is (q̂, v̂) = (q_k, v_k).
    qh1, qh2, vh1, vh2 = q1, q2, v1, v2
    X, Y, L2s, L2c = x, y, l2s, l2c  # tip and l2 (sin, cos) q12 at q̂
    Ms11, Ms12, f1, f2 = M11, M12, fk1, fk2  # M(q*) (M22 = β is constant) and f̃
    tol_q = FIXED_POINT_RTOL * max(1.0, abs(q1), abs(q2))
    solves = 0
    projecting = False
    converged = True
    while True:
        solves += 1
        if solves > 1:
            cs = cos(q2 + th * (qh2 - q2))
            Ms11, Ms12 = alpha + 2.0 * a * cs, beta + a * cs
            hh = -a * sin(qh2)
            ch1 = cos(qh1)
            sh12 = qh1 + qh2
            ch12 = cos(sh12)
            Gh2 = gB * ch12
            f1 = fk1 + th * (hh * vh2 * (2.0 * vh1 + vh2) + gA * ch1 + Gh2 - fk1)
            f2 = fk2 + th * (Gh2 - hh * vh1 * vh1 - fk2)
            if k:
                L2s, L2c = l2 * sin(sh12), l2 * ch12
                X = l1 * ch1 + L2c
                Y = l1 * sin(qh1) + L2s
        # the free velocity v_free = S⁻¹ (r_v + T r_w), S = M(q*) + (S − M)
        y1 = Ms11 * v1 + Ms12 * v2 - h * (f1 + Ke1) + tr1
        y2 = Ms12 * v1 + beta * v2 - h * (f2 + Ke2) + tr2
        d11, d12, d22 = Ms11 + o11, Ms12 + o12, beta + o22
        det = d11 * d22 - d12 * d12
        i11, i12, i22 = d22 / det, -d12 / det, d11 / det
        n1 = vf1 = i11 * y1 + i12 * y2  # (n1, n2) becomes v⁺ below when percussions act
        n2 = vf2 = i12 * y1 + i22 * y2
        if k:
            if solves > 1:  # the active rows' gradients at q̂
                nx, ny, _, _ = planes[ra]
                ga1, ga2 = ny * X - nx * Y, ny * L2c - nx * L2s
                if k == 2:
                    nx, ny, _, _ = planes[rb]
                    gb1, gb2 = ny * X - nx * Y, ny * L2c - nx * L2s
            code = 0
            if k <= 2:
                code, za, zb, n1, n2, contact, residual = _contact(
                    k, ra, ga1, ga2, ea, rb, gb1, gb2, eb, vf1, vf2, i11, i12, i22
                )
            if code:  # _contact's codes are the impulse kinds
                kind, ia, ib, status, method, size = code, ra, rb, _SOLVED, _CLOSED_FORM, k
            else:  # more rows, or a degenerate problem: the generic solver
                ok, n1, n2, contact, status, method, residual, size = _lcp_generic(
                    mask, X, Y, L2s, L2c, x, y, l2s, l2c, v1, v2, vf1, vf2, i11, i12, i22
                )
                if not ok:
                    return _NOT_HERE
                kind = _IMP_GENERIC
        nq1 = q1 + ho * v1 + hn * n1
        nq2 = q2 + ho * v2 + hn * n2
        if projecting:
            ok, nq1, nq2 = _project(
                nq1, nq2, mask, held & contact, True, a, alpha, beta, l1, l2, planes
            )
            if not ok:
                return _NOT_HERE
        d1, d2 = nq1 - qh1, nq2 - qh2
        d3, d4 = hn * (n1 - vh1), hn * (n2 - vh2)
        d1 = d1 if d1 > 0.0 else -d1
        d2 = d2 if d2 > 0.0 else -d2
        d3 = d3 if d3 > 0.0 else -d3
        d4 = d4 if d4 > 0.0 else -d4
        d1 = d1 if d1 > d2 else d2
        d3 = d3 if d3 > d4 else d4
        if not math.isfinite(nq1 + nq2 + n1 + n2):  # overflow: the Plant reports it
            converged = False
            break
        if (d1 if d1 > d3 else d3) <= tol_q:  # (q̂, v̂) is (q⁺, v⁺) up to round-off
            if not k or not project or projecting:
                break
            hold = held & contact
            # no gap can be beyond ±_SKIP at nq (see _maybe_project): done. The reference is
            # q_k, or the last Jacobian's point q̂ (within d of nq)
            if solves == 1:
                rq1, rq2, rx, ry, rs, rc = q1, q2, x, y, l2s, l2c
                lo, hi = g_min, g_held
            else:
                rq1, rq2, rx, ry, rs, rc = qh1, qh2, X, Y, L2s, L2c
                lo, hi = math.inf, -math.inf
                for i in range(m):
                    nx, ny, off, _ = planes[i]
                    g = nx * X + ny * Y + off
                    if g < lo:
                        lo = g
                    if hold >> i & 1 and g > hi:
                        hi = g
            dq1, dq12 = nq1 - rq1, nq1 - rq1 + nq2 - rq2
            reach = l1 * (dq1 if dq1 > 0.0 else -dq1) + l2 * (dq12 if dq12 > 0.0 else -dq12)
            if lo - reach >= -_SKIP and (not hold or hi + reach <= _SKIP):
                break
            ok, p1, p2 = _maybe_project(
                nq1, nq2, rx, ry, rs, rc, rq1, rq2, mask, hold, a, alpha, beta, l1, l2, planes
            )
            if not ok:
                return _NOT_HERE
            d1, d2 = p1 - nq1, p2 - nq2
            d1 = d1 if d1 > 0.0 else -d1
            d2 = d2 if d2 > 0.0 else -d2
            nq1, nq2 = p1, p2
            if (d1 if d1 > d2 else d2) <= tol_q:
                break
            # the projection moved q: iterate on, projecting every iterate
            projecting = True
        if solves == FIXED_POINT_MAX:
            converged = False
            break
        qh1, qh2, vh1, vh2 = nq1, nq2, n1, n2
    if not converged and status == _SOLVED:
        status = _INACCURATE  # the fixed point did not converge
    if not k and project and m:  # free flight: the projection of an unconstrained step
        dq1, dq12 = nq1 - q1, nq1 - q1 + nq2 - q2
        reach = l1 * (dq1 if dq1 > 0.0 else -dq1) + l2 * (dq12 if dq12 > 0.0 else -dq12)
        if g_min - reach < -_SKIP:
            ok, nq1, nq2 = _maybe_project(
                nq1, nq2, x, y, l2s, l2c, q1, q2, 0, 0, a, alpha, beta, l1, l2, planes
            )
            if not ok:
                return _NOT_HERE

    if brake:
        return (nq1, nq2, n1, n2, t1, t2, 0.0, 0.0, kind, ia, za, ib, zb, mask, contact,
                status, method, residual, size)  # fmt: skip
    nw1 = ji11 * rw1 + ji12 * rw2 + T11 * n1 + T21 * n2  # w⁺ = J_c⁻¹ r_w + Tᵀ v⁺
    nw2 = ji12 * rw1 + ji22 * rw2 + T12 * n1 + T22 * n2
    return (nq1, nq2, n1, n2, t1 + ho * w1 + hn * nw1, t2 + ho * w2 + hn * nw2, nw1, nw2,
            kind, ia, za, ib, zb, mask, contact, status, method, residual, size)  # fmt: skip


@njit
def _contact(
    k: int,
    ra: int,
    ga1: float,
    ga2: float,
    ea: float,
    rb: int,
    gb1: float,
    gb2: float,
    eb: float,
    vf1: float,
    vf2: float,
    i11: float,
    i12: float,
    i22: float,
) -> tuple[int, float, float, float, float, int, float]:
    """LCP ``0 ≤ P ⊥ A P + b ≥ 0`` on k = 1 or 2 active rows (ra, ∇g, e ġ), (rb, …) in closed
    form: (code, P_ra, P_rb, v⁺1, v⁺2, bit mask of the rows with P > 0, residual).

    ``code``: ``_IMP_ZERO`` (P = 0), ``_IMP_ROWS`` (P as returned), or 0: not solved here
    (A ≤ 0, or a degenerate 2 × 2 problem), for the generic solver."""
    if k == 1:
        u1, u2 = i11 * ga1 + i12 * ga2, i12 * ga1 + i22 * ga2  # S⁻¹ ∇g_iᵀ
        A = ga1 * u1 + ga2 * u2
        b = ga1 * vf1 + ga2 * vf2 + ea
        if A > 0.0:
            if b >= 0.0:
                return _IMP_ZERO, 0.0, 0.0, vf1, vf2, 0, 0.0
            z = -b / A
            w = A * z + b  # round-off only; b < 0 so scale = max(|b|, A z) = -b
            r = (w if w > 0.0 else -w) / -b + 0.0  # min(A z, w) = w (A z = −b ≫ |w|); +0: no −0
            return _IMP_ROWS, z, 0.0, vf1 + z * u1, vf2 + z * u2, 1 << ra, r
        return 0, 0.0, 0.0, vf1, vf2, 0, 0.0
    ua1, ua2 = i11 * ga1 + i12 * ga2, i12 * ga1 + i22 * ga2
    ub1, ub2 = i11 * gb1 + i12 * gb2, i12 * gb1 + i22 * gb2
    A11 = ga1 * ua1 + ga2 * ua2
    A12 = ga1 * ub1 + ga2 * ub2
    A22 = gb1 * ub1 + gb2 * ub2
    b1 = ga1 * vf1 + ga2 * vf2 + ea
    b2 = gb1 * vf1 + gb2 * vf2 + eb
    ok, za, zb = _lcp2(A11, A12, A22, b1, b2)
    if ok:
        # clean_percussions, inline: round-off next to the other percussion is zero
        if za < zb:
            if za <= _CLEAN_2 * zb:
                za = 0.0
        elif zb <= _CLEAN_2 * za:
            zb = 0.0
        # lcp_residual in plain arithmetic (builtins cost ~50 ns per call when interpreted);
        # _lcp2 ensures A11, A22 > 0 and z ≥ 0
        w1 = A11 * za + A12 * zb + b1
        w2 = A12 * za + A22 * zb + b2
        alpha = (A11 if A11 > A22 else A22) + (A12 if A12 > 0.0 else -A12)
        r1 = alpha * za if alpha * za < w1 else w1
        r2 = alpha * zb if alpha * zb < w2 else w2
        r1 = r1 if r1 > 0.0 else -r1
        r2 = r2 if r2 > 0.0 else -r2
        scale = alpha * (za if za > zb else zb)
        ab1, ab2 = (b1 if b1 > 0.0 else -b1), (b2 if b2 > 0.0 else -b2)
        scale = scale if scale > ab1 else ab1
        scale = scale if scale > ab2 else ab2
        r = (r1 if r1 > r2 else r2) / scale + 0.0 if scale > 0.0 else 0.0  # +0: no −0
        if r <= RESIDUAL_TOLERANCE:
            bits = (1 << ra if za > 0.0 else 0) | (1 << rb if zb > 0.0 else 0)
            return _IMP_ROWS, za, zb, vf1 + za * ua1 + zb * ub1, vf2 + za * ua2 + zb * ub2, bits, r
    return 0, 0.0, 0.0, vf1, vf2, 0, 0.0


@njit
def _lcp2(A11: float, A12: float, A22: float, b1: float, b2: float) -> tuple[bool, float, float]:
    """Closed-form 2 × 2 SPD LCP: supports ∅, {1}, {2}, {1, 2} in turn; (ok, z1, z2), ok False
    if degenerate.

    The sign tests are strict; a degenerate problem (z_i = w_i = 0 up to round-off, e.g. a
    contact whose force just vanishes) may then return a round-off z_i > 0 where the generic
    enumeration, with its round-off allowance, returns 0: the percussions then go through
    :func:`~flexjoint_sim.lcp.clean_percussions` (inline in ``_contact``), as on the generic
    path.
    """
    if A11 <= 0.0 or A22 <= 0.0:
        return False, 0.0, 0.0
    det = A11 * A22 - A12 * A12
    if det <= 1e3 * _EPS * A11 * A22:  # numerically redundant constraints
        return False, 0.0, 0.0
    if b1 >= 0.0 and b2 >= 0.0:
        return True, 0.0, 0.0
    z1 = -b1 / A11
    if z1 > 0.0 and A12 * z1 + b2 >= 0.0:
        return True, z1, 0.0
    z2 = -b2 / A22
    if z2 > 0.0 and A12 * z2 + b1 >= 0.0:
        return True, 0.0, z2
    z1 = (A12 * b2 - A22 * b1) / det
    z2 = (A12 * b1 - A11 * b2) / det
    if z1 >= 0.0 and z2 >= 0.0:
        return True, z1 if z1 > 0.0 else 0.0, z2 if z2 > 0.0 else 0.0  # never −0.0
    return False, 0.0, 0.0


@njit
def _mixed_small(
    k: int, B11: float, B12: float, B22: float, r1: float, r2: float, f1: bool, f2: bool
) -> tuple[bool, float, float]:
    """Mixed LCP of size k = 1 or 2 (SPD B): ``B μ + r = 0`` on free rows (f), ``0 ≤ μ ⊥ B μ +
    r ≥ 0`` on the others; the free rows are eliminated as in
    :func:`~flexjoint_sim.lcp.solve_mixed_lcp`. (ok, μ1, μ2), ok False if degenerate."""
    if k == 1:
        if B11 <= 0.0:
            return False, 0.0, 0.0
        if f1:
            return True, -r1 / B11, 0.0
        return True, -r1 / B11 if r1 < 0.0 else 0.0, 0.0
    if B11 <= 0.0 or B22 <= 0.0:
        return False, 0.0, 0.0
    det = B11 * B22 - B12 * B12
    if det <= 1e3 * _EPS * B11 * B22:
        return False, 0.0, 0.0
    if f1 and f2:
        return True, (B12 * r2 - B22 * r1) / det, (B12 * r1 - B11 * r2) / det
    if f1 or f2:
        # eliminate the free row f: μ_f = −(r_f + B_fc μ_c)/B_ff; Schur complement det / B_ff
        rf, rc, Bff = (r1, r2, B11) if f1 else (r2, r1, B22)
        bc = rc - B12 * rf / Bff
        mc = -bc * Bff / det if bc < 0.0 else 0.0
        mf = -(rf + B12 * mc) / Bff
        if f1:
            return True, mf, mc
        return True, mc, mf
    return _lcp2(B11, B12, B22, r1, r2)


@njit
def _tip(q1: float, q2: float, l1: float, l2: float) -> tuple[float, float, float, float]:
    """The tip (x, y) at q, and l2 (sin, cos) q12."""
    q12 = q1 + q2
    l2s, l2c = l2 * math.sin(q12), l2 * math.cos(q12)
    return l1 * math.cos(q1) + l2c, l1 * math.sin(q1) + l2s, l2s, l2c


@njit
def _maybe_project(
    p1: float,
    p2: float,
    x: float,
    y: float,
    l2s: float,
    l2c: float,
    q1: float,
    q2: float,
    active: int,
    hold: int,
    a: float,
    alpha: float,
    beta: float,
    l1: float,
    l2: float,
    planes: Any,
) -> tuple[bool, float, float]:
    """(ok, p1, p2), p projected if some gap at it is < −trigger (or > trigger on ``hold``).

    (x, y), l2 (sin, cos) q12 and q are those of a reference configuration r: the step's
    start q_k, or the point of the Newton law's last Jacobian. The gaps at p are bounded
    without trigonometry: |g(p) − g(r)| ≤ |tip(p) − tip(r)| ≤ l1 |Δq1| + l2 |Δq12| (chords
    of arcs; the caller's first test), and more tightly g(p) ∈ g(r) + ∇g(r) Δq ±
    ½(l1 Δq1² + l2 Δq12²) (∇²g[Δq, Δq] = −n·(l1 e1 Δq1² + l2 e12 Δq12²), |e| = 1). Only
    when a bound reaches ±``_SKIP`` (the trigger less a round-off margin) are the gaps
    computed and the projection run (``ok``: as :func:`_project`'s).
    """
    dq1, dq2 = p1 - q1, p2 - q2
    dq12 = dq1 + dq2
    quad = 0.5 * (l1 * dq1 * dq1 + l2 * dq12 * dq12)
    for i in range(len(planes)):
        nx, ny, off, _ = planes[i]
        lin = nx * x + ny * y + off + (ny * x - nx * y) * dq1 + (ny * l2c - nx * l2s) * dq2
        if lin - quad < -_SKIP or (hold >> i & 1 and lin + quad > _SKIP):
            return _project(p1, p2, active, hold, False, a, alpha, beta, l1, l2, planes)
    return True, p1, p2


@njit
def _project(
    q1: float,
    q2: float,
    active: int,
    hold: int,
    force: bool,
    a: float,
    alpha: float,
    beta: float,
    l1: float,
    l2: float,
    planes: Any,
) -> tuple[bool, float, float]:
    """:func:`~flexjoint_sim.moreau_jean.project_positions` in floats (m ≤ 2): (ok, q1, q2).

    ``ok`` is False when the generic projection is needed (m > 2, or a degenerate mixed LCP)
    and ``_project_generic`` declines (module docstring)."""
    m = len(planes)
    x, y, l2s, l2c = _tip(q1, q2, l1, l2)
    violated = 0
    need = force
    for i in range(m):
        nx, ny, off, _ = planes[i]
        g = nx * x + ny * y + off
        if g < -PROJECTION_TRIGGER:
            violated |= 1 << i
            need = True
        elif hold >> i & 1 and g > PROJECTION_TRIGGER:
            need = True
    if not need:
        return True, q1, q2
    if m > 2:
        return _project_generic(q1, q2, active, hold, force)
    c2 = math.cos(q2)
    M11, M12 = alpha + 2.0 * a * c2, beta + a * c2
    det = M11 * beta - M12 * M12
    mi11, mi12, mi22 = beta / det, -M12 / det, M11 / det
    selected = active | violated
    while True:
        # the selected rows in index order: (ia, and 1 when both planes are), their gaps g
        # and gradients G at q, D = M⁻¹∇gᵀ and B = ∇g D; free: equality rows (held)
        if selected < 1 or selected > 3:
            return _project_generic(q1, q2, active, hold, force)
        k = 2 if selected == 3 else 1
        ia = 1 if selected == 2 else 0
        fa = hold >> ia & 1 == 1
        fb = hold >> 1 & 1 == 1
        nx, ny, off, _ = planes[ia]
        ga, Ga1, Ga2 = nx * x + ny * y + off, ny * x - nx * y, ny * l2c - nx * l2s
        Da1, Da2 = mi11 * Ga1 + mi12 * Ga2, mi12 * Ga1 + mi22 * Ga2
        Baa = Ga1 * Da1 + Ga2 * Da2
        gb = Db1 = Db2 = Bab = Bba = Bbb = 0.0
        if k == 2:
            nx, ny, off, _ = planes[1]
            gb, Gb1, Gb2 = nx * x + ny * y + off, ny * x - nx * y, ny * l2c - nx * l2s
            Db1, Db2 = mi11 * Gb1 + mi12 * Gb2, mi12 * Gb1 + mi22 * Gb2
            Bab = Ga1 * Db1 + Ga2 * Db2
            Bba = Gb1 * Da1 + Gb2 * Da2
            Bbb = Gb1 * Db1 + Gb2 * Db2
        mu1 = mu2 = 0.0
        p1, p2 = q1, q2
        g0 = g1 = 0.0  # the planes' gaps at p
        for _ in range(PROJECTION_MAX):
            # chord step of 0 ≤ μ ⊥ g(q + Dμ) ≥ 0: g(q_j + D(μ' − μ)) ≈ g(q_j) + B(μ' − μ);
            # the sums as the generic path's (0 + Σ, in row order)
            if k == 1:
                ok, mu1, mu2 = _mixed_small(1, Baa, 0.0, 0.0, ga - (0.0 + Baa * mu1), 0.0, fa, fb)
            else:
                ok, mu1, mu2 = _mixed_small(
                    2, Baa, Bab, Bbb, ga - (0.0 + Baa * mu1 + Bab * mu2),
                    gb - (0.0 + Bba * mu1 + Bbb * mu2), fa, fb,
                )  # fmt: skip
            if not ok:  # degenerate 2 × 2: the generic projection
                return _project_generic(q1, q2, active, hold, force)
            if k == 1:
                p1 = q1 + (0.0 + Da1 * mu1)
                p2 = q2 + (0.0 + Da2 * mu1)
            else:
                p1 = q1 + (0.0 + Da1 * mu1 + Db1 * mu2)
                p2 = q2 + (0.0 + Da2 * mu1 + Db2 * mu2)
            px, py, _, _ = _tip(p1, p2, l1, l2)
            nx, ny, off, _ = planes[0]
            g0 = nx * px + ny * py + off
            if m == 2:
                nx, ny, off, _ = planes[1]
                g1 = nx * px + ny * py + off
            ga = g1 if ia == 1 else g0
            gb = g1
            # done when no selected row is violated and those with μ > 0 or held are on g = 0
            if ga < -PROJECTION_TOLERANCE or ((mu1 > 0.0 or fa) and ga > PROJECTION_TOLERANCE):
                continue
            if k == 2 and (
                gb < -PROJECTION_TOLERANCE or ((mu2 > 0.0 or fb) and gb > PROJECTION_TOLERANCE)
            ):
                continue
            break
        newly = 0
        if not selected & 1 and g0 < -PROJECTION_TRIGGER:
            newly |= 1
        if m == 2 and not selected & 2 and g1 < -PROJECTION_TRIGGER:
            newly |= 2
        if not newly:
            return True, p1, p2
        selected |= newly  # projecting pushed another constraint in (rare): with it, from q


@njit
def _lcp_generic(
    mask: int,
    X: float,
    Y: float,
    L2s: float,
    L2c: float,
    x: float,
    y: float,
    l2s: float,
    l2c: float,
    v1: float,
    v2: float,
    vf1: float,
    vf2: float,
    i11: float,
    i12: float,
    i22: float,
) -> tuple[bool, float, float, int, int, int, float, int]:
    """Hook for :func:`~flexjoint_sim.lcp.solve_lcp` on the rows of ``mask`` (gradients at the
    tip (X, Y) and l2 (sin, cos) q12 = (L2s, L2c), e ġ at q_k's): (ok, v⁺1, v⁺2, contact bits,
    status, method, residual, size). This version declines (ok False: ``_UNSUPPORTED``);
    :meth:`TwoLinkKernel._lcp_generic` solves."""
    return False, vf1, vf2, 0, _UNSUPPORTED, _EMPTY, 0.0, 0


@njit
def _project_generic(
    q1: float, q2: float, active: int, hold: int, force: bool
) -> tuple[bool, float, float]:
    """Hook for :func:`~flexjoint_sim.moreau_jean.project_positions`: (ok, q1, q2). This version
    declines (ok False: ``_UNSUPPORTED``); :meth:`TwoLinkKernel._project_generic` projects."""
    return False, q1, q2


@njit
def _outputs(
    q1: float,
    q2: float,
    v1: float,
    v2: float,
    t1: float,
    t2: float,
    lam: Any,
    consts: Any,
    planes: Any,
) -> tuple[float, float, float, float, Any]:
    """Contract outputs: K(θ − q), the wrench Σ λ_i n_i (``lam``: λ, or empty for none), and
    the gaps g(q) then the rates ∇g(q) q̇ in one (2m,) vector: (τ1, τ2, f_x, f_y, [g, ġ]).
    ``consts`` and ``planes``: as :func:`_step`'s."""
    k11, k12, k22, l1, l2 = consts[9], consts[10], consts[11], consts[27], consts[28]
    tau1 = k11 * (t1 - q1) + k12 * (t2 - q2)
    tau2 = k12 * (t1 - q1) + k22 * (t2 - q2)
    q12 = q1 + q2  # the tip, as _tip (inline: a call costs more than this when interpreted)
    l2s, l2c = l2 * math.sin(q12), l2 * math.cos(q12)
    x = l1 * math.cos(q1) + l2c
    y = l1 * math.sin(q1) + l2s
    m = len(planes)
    wrench = len(lam) > 0
    if wrench and len(lam) != m:  # (compiled code does not check bounds)
        raise ValueError("lambda_: expected one contact force per constraint")
    out = _vector(2 * m)
    fx = fy = 0.0
    for i in range(m):
        nx, ny, off, _ = planes[i]
        out[i] = nx * x + ny * y + off
        out[m + i] = (ny * x - nx * y) * v1 + (ny * l2c - nx * l2s) * v2
        if wrench:
            fx += lam[i] * nx
            fy += lam[i] * ny
    return tau1, tau2, fx, fy, out


if JIT_ENABLED:

    @njit
    def _vector(n: int) -> Any:
        """A float vector of n entries to fill: an array in compiled code, a list in plain
        Python (item assignment on a list costs ~60 % of that on an array)."""
        return np.empty(n)

else:

    def _vector(n: int) -> Any:
        """A float vector of n entries to fill: an array in compiled code, a list in plain
        Python (item assignment on a list costs ~60 % of that on an array)."""
        return [0.0] * n


#: The module's compiled functions, by name (``_step_generic`` rebinds their Python sources).
_KERNELS = ("_step", "_contact", "_lcp2", "_mixed_small", "_tip", "_maybe_project", "_project",
            "_lcp_generic", "_project_generic")  # fmt: skip


class TwoLinkKernel:
    """Plain-float Moreau–Jean step of the two-link arm with half-plane constraints."""

    @staticmethod
    def supports(model: ArmModel, constraints: HalfPlaneSet) -> bool:
        """Whether this kernel implements the step of ``model`` with ``constraints``."""
        return (
            type(model) is TwoLinkArm
            and type(constraints) is HalfPlaneSet
            and constraints.normals.shape[1:] == (2,)
            and model.J[0, 1] == 0.0 == model.J[1, 0]  # the kernel uses J = diag(j1, j2)
        )

    def __init__(
        self, model: TwoLinkArm, constraints: HalfPlaneSet, integrator: IntegratorParams
    ) -> None:
        if not self.supports(model, constraints):
            raise ValueError("TwoLinkKernel needs a TwoLinkArm (diagonal J) and a HalfPlaneSet")
        h, th = integrator.h, integrator.theta_mj
        self.model, self.constraints = model, constraints
        self.h, self.theta_mj = h, th
        self.projection = integrator.projection
        self.h_new = h * th  # weight of v⁺ in q⁺
        self.h_old = h * (1.0 - th)  # weight of v_k in q⁺
        self.h_star = h * th * (1.0 - th)  # e* = e_k + h θ (1 − θ) d_k
        self.tol = integrator.activation_tolerance
        c = (h * th) ** 2
        self.a, self.alpha, self.beta = model.a, model.alpha, model.beta
        self.gA, self.gB, self.l1, self.l2 = model.gA, model.gB, model.l1, model.l2
        K = np.asarray(model.K, dtype=float)
        J = np.asarray(model.J, dtype=float)
        self.k11, self.k22 = float(K[0, 0]), float(K[1, 1])
        self.k12 = float(0.5 * (K[0, 1] + K[1, 0]))
        self.j1, self.j2 = float(J[0, 0]), float(J[1, 1])
        # constant motor block J_c = J + cK, its inverse, T = cK J_c⁻¹, and S − M = cK − T cK
        Jc = J + c * K
        Jc_inv = np.linalg.inv(Jc)
        T = c * K @ Jc_inv
        S_off = c * K - T @ (c * K)
        S_off = 0.5 * (S_off + S_off.T)
        self.ji11, self.ji12, self.ji22 = (
            float(Jc_inv[0, 0]),
            float(0.5 * (Jc_inv[0, 1] + Jc_inv[1, 0])),
            float(Jc_inv[1, 1]),
        )
        self.T11, self.T12, self.T21, self.T22 = (float(x) for x in T.ravel())
        self.s11, self.s12, self.s22 = float(S_off[0, 0]), float(S_off[0, 1]), float(S_off[1, 1])
        self.b11, self.b12, self.b22 = c * self.k11, c * self.k12, c * self.k22  # braked: cK
        self.m = constraints.m
        #: (n_x, n_y, offset, e) per constraint
        self.planes = tuple(
            (float(n[0]), float(n[1]), float(o), float(e))
            for n, o, e in zip(
                constraints.normals, constraints.offsets, constraints.restitution, strict=True
            )
        )
        self._zero_impulse = (0.0,) * self.m
        #: the constants of ``_step``, in the order it unpacks them
        consts = (h, self.h_star, self.h_old, self.h_new, self.a, self.alpha, self.beta,
                  self.gA, self.gB, self.k11, self.k12, self.k22,
                  self.j1, self.j2, self.T11, self.T12, self.T21, self.T22,
                  self.s11, self.s12, self.s22, self.ji11, self.ji12, self.ji22,
                  self.b11, self.b12, self.b22,
                  self.l1, self.l2, h * th, self.tol, integrator.contact_tolerance,
                  1.0 if self.projection else 0.0, th)  # fmt: skip
        self._consts_py, self._planes_py = tuple(float(x) for x in consts), self.planes
        # what the compiled functions get (module docstring): arrays; plain Python: tuples
        self._C, self._P = _arguments(self._consts_py, self.planes)
        #: (constants, planes) as the compiled ``_step`` and ``_outputs`` take them (callers
        #: that compile their own loop around them: flexjoint_control.headless.compiled_loop)
        self.compiled_arguments = (self._C, self._P)
        self._no_lambda = self._C[:0]  # the empty λ of _outputs (no wrench)

    def step(
        self,
        q1: float,
        q2: float,
        v1: float,
        v2: float,
        t1: float,
        t2: float,
        w1: float,
        w2: float,
        U1: float,
        U2: float,
        brake: bool,
        held: int = 0,
    ) -> RawStep:
        """One step from (q, q̇, θ, θ̇) under U (ignored when braked); see the module docstring.

        ``held``: bit mask of the constraints in contact memory (``PlantState.contact``).
        """
        brake = True if brake else False  # one compiled signature (a bool, not 0 / 1)
        (nq1, nq2, n1, n2, nt1, nt2, nw1, nw2, kind, ia, za, ib, zb, mask, contact, status,
         method, residual, size) = _step(
            q1, q2, v1, v2, t1, t2, w1, w2, U1, U2, brake, held, self._C, self._P
        )  # fmt: skip
        if status == _UNSUPPORTED:
            return self._step_generic(q1, q2, v1, v2, t1, t2, w1, w2, U1, U2, brake, held)
        if kind == _IMP_NONE:
            impulse: tuple[float, ...] | None = None
        elif kind == _IMP_ZERO:
            impulse = self._zero_impulse
        elif self.m == 2:  # kind == _IMP_ROWS: rows (0, 1), or a single row ia
            impulse = (za, zb) if ib >= 0 else (za, 0.0) if ia == 0 else (0.0, za)
        else:
            impulse = self._rows_impulse(ia, za, ib, zb)
        if method == _EMPTY and status == _SOLVED:  # (free flight whose fixed point failed:
            lcp = LCP_EMPTY  # "inaccurate" with method "empty", as on the generic path)
        else:
            lcp = _lcp_result(_STATUSES[status], _METHODS[method], residual, size)
        return (nq1, nq2, n1, n2, nt1, nt2, nw1, nw2, impulse, mask, lcp, contact)

    def _rows_impulse(self, ia: int, za: float, ib: int, zb: float) -> tuple[float, ...]:
        imp = [0.0] * self.m
        imp[ia] = za
        if ib >= 0:
            imp[ib] = zb
        return tuple(imp)

    def _step_generic(
        self,
        q1: float,
        q2: float,
        v1: float,
        v2: float,
        t1: float,
        t2: float,
        w1: float,
        w2: float,
        U1: float,
        U2: float,
        brake: bool,
        held: int,
    ) -> RawStep:
        """The step that needs the generic solvers: ``_step``'s source run interpreted, with the
        hooks bound to :meth:`_lcp_generic` and :meth:`_project_generic` (module docstring)."""
        ns = dict(globals())  # a fresh namespace per call: the hooks' state is this call's
        for name in _KERNELS:
            f = ns[name].py_func
            ns[name] = types.FunctionType(f.__code__, ns, name, f.__defaults__, f.__closure__)
        impulses: list[tuple[float, ...]] = []  # those of the generic LCP solves, in turn
        ns["_lcp_generic"] = functools.partial(self._lcp_generic, impulses)
        ns["_project_generic"] = self._project_generic
        (nq1, nq2, n1, n2, nt1, nt2, nw1, nw2, kind, ia, za, ib, zb, mask, contact, status,
         method, residual, size) = ns["_step"](
            q1, q2, v1, v2, t1, t2, w1, w2, U1, U2, brake, held, self._consts_py, self._planes_py
        )  # fmt: skip
        if kind == _IMP_NONE:
            impulse: tuple[float, ...] | None = None
        elif kind == _IMP_ZERO:
            impulse = self._zero_impulse
        elif kind == _IMP_ROWS:
            impulse = self._rows_impulse(ia, za, ib, zb)
        else:
            impulse = impulses[-1]
        lcp = (
            LCP_EMPTY
            if method == _EMPTY and status == _SOLVED
            else LCPResult(_STATUSES[status], _METHODS[method], residual, size)
        )
        return (nq1, nq2, n1, n2, nt1, nt2, nw1, nw2, impulse, mask, lcp, contact)

    def _lcp_generic(
        self,
        impulses: list[tuple[float, ...]],
        mask: int,
        X: float,
        Y: float,
        L2s: float,
        L2c: float,
        x: float,
        y: float,
        l2s: float,
        l2c: float,
        v1: float,
        v2: float,
        vf1: float,
        vf2: float,
        i11: float,
        i12: float,
        i22: float,
    ) -> tuple[bool, float, float, int, int, int, float, int]:
        """``_lcp_generic`` (the hook) by :func:`~flexjoint_sim.lcp.solve_lcp`; the percussions
        are appended to ``impulses``."""
        rows = []  # (i, ∇g_i at (X, Y), e_i ġ_i at q_k): the expressions of _step
        for i, (nx, ny, _, e) in enumerate(self._planes_py):
            if mask >> i & 1:
                dg = (ny * x - nx * y) * v1 + (ny * l2c - nx * l2s) * v2
                rows.append((i, ny * X - nx * Y, ny * L2c - nx * L2s, e * dg))
        G = np.array([[g1, g2] for _, g1, g2, _ in rows])
        Sinv = np.array([[i11, i12], [i12, i22]])
        U_ = G @ Sinv
        zz, lcp = solve_lcp(G @ U_.T, G @ np.array([vf1, vf2]) + np.array([r[3] for r in rows]))
        zz = clean_percussions(zz)
        n1, n2 = (np.array([vf1, vf2]) + U_.T @ zz).tolist()
        impulse = [0.0] * self.m
        bits = 0
        for (i, _, _, _), zi in zip(rows, zz.tolist(), strict=True):
            if zi > 0.0:  # solve_lcp's z ≥ 0; never −0.0
                impulse[i] = zi
                bits |= 1 << i
        impulses.append(tuple(impulse))
        return (True, n1, n2, bits, _STATUS_CODE[lcp.status], _METHOD_CODE[lcp.method],
                lcp.residual, lcp.m)  # fmt: skip

    def _project_generic(
        self, q1: float, q2: float, active: int, hold: int, force: bool
    ) -> tuple[bool, float, float]:
        """``_project_generic`` (the hook) by
        :func:`~flexjoint_sim.moreau_jean.project_positions`."""
        q, _ = project_positions(
            self.model, self.constraints, np.array([q1, q2]), self._bits(active),
            self._bits(hold), force=force,
        )  # fmt: skip
        return True, float(q[0]), float(q[1])

    def _bits(self, bits: int) -> NDArray[np.bool_]:
        return np.array([(bits >> i) & 1 == 1 for i in range(self.m)], dtype=bool)

    def outputs(
        self,
        q1: float,
        q2: float,
        v1: float,
        v2: float,
        t1: float,
        t2: float,
        lambda_: Sequence[float] | NDArray[np.float64] | None,
    ) -> tuple[float, float, list[float], list[float], float, float]:
        """Contract outputs in floats: K(θ − q), gaps g(q), rates ∇g(q) q̇, wrench Σ λ_i n_i.

        ``lambda_``: the m contact forces (an array, or a sequence), or None (no wrench)."""
        if lambda_ is None:
            lam: Any = self._no_lambda
        elif JIT_ENABLED:  # a float64 array (one compiled signature); _outputs checks its size
            lam = lambda_
            if type(lam) is not np.ndarray or lam.dtype != _F64:
                lam = np.asarray(lam, dtype=np.float64)
        else:  # plain Python: list items are floats (array items numpy scalars, slower)
            lam = lambda_.tolist() if type(lambda_) is np.ndarray else lambda_
        tau1, tau2, fx, fy, out = _outputs(q1, q2, v1, v2, t1, t2, lam, self._C, self._P)
        if JIT_ENABLED:
            out = out.tolist()
        m = self.m
        return tau1, tau2, out[:m], out[m:], fx, fy


def _arguments(consts: tuple[float, ...], planes: tuple[tuple[float, ...], ...]) -> tuple[Any, Any]:
    """The constants and planes as ``_step`` gets them: float64 arrays when compiled, else
    the tuples themselves."""
    if not JIT_ENABLED:
        return consts, planes
    return np.array(consts, dtype=np.float64), np.array(planes, dtype=np.float64).reshape(-1, 4)


_new = object.__new__
_set_status, _set_method, _set_residual, _set_m = (
    LCPResult.__dict__[k].__set__ for k in ("status", "method", "residual", "m")
)


def _lcp_result(status: str, method: str, residual: float, m: int) -> LCPResult:
    """``LCPResult(...)`` without the frozen ``__init__`` overhead (hot path)."""
    r = _new(LCPResult)
    _set_status(r, status)
    _set_method(r, method)
    _set_residual(r, residual)
    _set_m(r, m)
    return r


def _warm_up() -> None:
    """Compile (or load) this module's kernels (:func:`flexjoint_common.jit.warm_up`): the
    signatures :class:`TwoLinkKernel` calls (numba compiles whole functions: the types matter,
    not the values; these are of a floor and a wall, and no planes)."""
    consts = np.full(34, 1e-3)
    consts[4:9] = 0.1, 0.5, 0.2, 1.0, 0.5  # a, α, β, gA, gB
    consts[27:29] = 0.5, 0.5  # l1, l2
    two = np.array([[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.7, 0.2]])
    for planes in (two, two[:0]):
        for brake in (False, True):
            _step(0.1, 1.2, 0.0, 0.0, 0.1, 1.2, 0.0, 0.0, 1.0, 1.0, brake, 1, consts, planes)
        lam = np.ones(len(planes))
        _outputs(0.1, 1.2, 0.0, 0.0, 0.1, 1.2, consts[:0], consts, planes)  # no λ
        _outputs(0.1, 1.2, 0.0, 0.0, 0.1, 1.2, lam, consts, planes)
        lam.setflags(write=False)  # the plant's λ: read-only arrays (another numba type)
        _outputs(0.1, 1.2, 0.0, 0.0, 0.1, 1.2, lam, consts, planes)
