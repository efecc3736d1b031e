"""The headless closed loop of :mod:`.runner`, sample after sample in one compiled function.

:func:`run_samples` is the body of :func:`.runner.simulate` for the samples on which the phase
machine changes nothing: the reference of the current segment (:func:`.segments.segment_jets`,
the IK jet, the force targets :func:`.supervisor.lambda_targets`), the control law
(:mod:`.kernel_two_link`), the arm's saturation, the Moreau–Jean step and the contract outputs
(:mod:`flexjoint_sim.step_two_link`), written into the run's arrays. These are the functions the
interpreted loop calls, so both give the same values bit for bit. It returns to Python at the
first sample that needs it (:data:`REASONS`): a guard of the phase machine may fire (a designer's
instant reached, an impact on a new constraint, the contact settled), a kernel does not cover the
case (a generic solver, an error to raise with its message), the command is not finite, or the
run is complete. Python then takes that sample through the phase machine and the objects of the
interpreted loop (:class:`.runner.Loop`) and comes back.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.jit import njit
from flexjoint_common.model import _IK_OK, _ik_jet_two_link
from flexjoint_control.law.law_two_link import (
    _CONSTRAINED,
    _FREE,
    _TRANSITION,
    _flexible_kernel,
    _rigid_kernel,
)
from flexjoint_control.law.signals import Law
from flexjoint_control.task.geometry import circle_jet
from flexjoint_control.task.phase_machine import impact_detected, lambda_targets, settled
from flexjoint_control.task.segments import segment_jets
from flexjoint_sim.step_two_link import (
    _IMP_NONE,
    _IMP_ROWS,
    _UNSUPPORTED,
    _outputs,
    _step,
)

__all__ = ["DONE", "GUARD", "NON_FINITE", "PYTHON", "REASONS", "run_samples"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Why :func:`run_samples` returned at sample k.
DONE, GUARD, PYTHON, NON_FINITE = range(4)
REASONS = ("done", "guard", "python", "non_finite")
LAW_CODES = {Law.FREE: _FREE, Law.CONSTRAINED: _CONSTRAINED, Law.TRANSITION: _TRANSITION}
JET_ROWS = 5  # (q, q̇, q̈, q⁽³⁾, q⁽⁴⁾): JET_ORDER + 1 of .task


@njit
def run_samples(
    k0: int, n: int, h_ns: int, inv_h: float,
    # the plant (flexjoint_sim.step_two_link: its constants and planes) and its memory
    plant_c: Array, plant_planes: Array, held: int, limit: Array,
    # the controller (.kernel_two_link) and its law
    ctrl_c: Array, ctrl_planes: Array, rigid: bool, law: int, force_set: IntArray,
    # the reference: segment, IK, force targets
    circle: Array, poly: Array, seg_i: IntArray, seg_f: Array, blend: Array,
    l1: float, l2: float, elbow: float,
    lam_mode: int, active: IntArray, nu_p: Array, lam_t0: float, lam_t1: float, lam0: Array,
    removed: IntArray, C_2: float,
    # the phase machine's guards on these samples
    t_guard: float, new: IntArray, settle: IntArray, impact_force: float, impact_gap: float,
    settle_gap: float, settle_velocity: float, phase_code: int,
    # the run's arrays: row k is sample k (rows k0 and below are complete)
    t_a: Array, q_a: Array, dq_a: Array, th_a: Array, dth_a: Array, U_a: Array, Uc_a: Array,
    V_a: Array, gap_a: Array, dgap_a: Array, lam_a: Array, lamd_a: Array, pd_a: Array,
    pnc_a: Array, phase_a: NDArray[np.int8], stamp_a: NDArray[np.int64], tau_a: Array,
    wrench_a: Array,
) -> tuple[int, int, int, int]:  # fmt: skip
    """Samples k0, k0 + 1, … up to n; returns (k, reason, contact memory, saturated commands).

    At return row k holds sample k's states; its command is recorded only if reason is DONE or
    NON_FINITE (for GUARD and PYTHON, Python computes it).
    """
    m = lam_a.shape[1]
    p_jet = np.empty((JET_ROWS, 2))
    p_star = np.empty((JET_ROWS, 2))
    q_d = np.empty((JET_ROWS, 2))
    q_star = np.empty((JET_ROWS, 2))
    nominal = np.empty((JET_ROWS, 2))
    lt, dlt, ddlt = np.empty(m), np.empty(m), np.empty(m)
    out = np.empty(6 + m)
    lam_out = np.empty(m)
    no_lambda = np.empty(0)
    n_force = force_set.shape[0]
    saturated = 0
    for k in range(k0, n + 1):
        t = t_a[k]
        lam_k, gap_k = lam_a[k], gap_a[k]
        # -- guards of the phase machine: Python takes the sample if one may fire --------------
        if t >= t_guard:
            return k, GUARD, held, saturated
        if new.shape[0] and impact_detected(new, lam_k, gap_k, impact_force, impact_gap):
            return k, GUARD, held, saturated
        if settle.shape[0] and settled(settle, gap_k, dgap_a[k], lam_k, settle_gap,
                                       settle_velocity, impact_force):  # fmt: skip
            return k, GUARD, held, saturated
        # -- the reference (PhaseMachine.reference) ---------------------------------------------
        code = segment_jets(circle, poly, seg_i, seg_f, blend, t, p_jet, p_star)
        if code < 0 or _ik_jet_two_link(l1, l2, elbow, p_jet, q_d) != _IK_OK:
            return k, PYTHON, held, saturated
        qs = q_d
        if code == 1:
            if _ik_jet_two_link(l1, l2, elbow, p_star, q_star) != _IK_OK:
                return k, PYTHON, held, saturated
            qs = q_star
        circle_jet(circle, t, nominal)
        lambda_targets(lam_mode, active, nu_p, t, lam_t0, lam_t1, lam0, removed, C_2, lt, dlt,
                       ddlt)  # fmt: skip
        # -- the law (TwoLinkControlKernel._run) --------------------------------------------------
        ia = ib = 0
        la = lb = lta = ltb = dlta = dltb = ddlta = ddltb = 0.0
        nf = 0
        if law == _CONSTRAINED and n_force:
            if n_force > 2:
                return k, PYTHON, held, saturated
            nf = n_force
            ia = force_set[0]
            la, lta, dlta, ddlta = lam_k[ia], lt[ia], dlt[ia], ddlt[ia]
            if nf == 2:
                ib = force_set[1]
                lb, ltb, dltb, ddltb = lam_k[ib], lt[ib], dlt[ib], ddlt[ib]
        for i in range(out.shape[0]):
            out[i] = 0.0  # as TwoLinkControlKernel._run's fresh zeros: λ_d stays 0 off a force set
        qd_flat = q_d.ravel()
        qs_flat = qs.ravel() if law == _TRANSITION else qd_flat
        th1, th2, w1, w2 = th_a[k, 0], th_a[k, 1], dth_a[k, 0], dth_a[k, 1]
        if rigid:
            ok, V = _rigid_kernel(
                ctrl_c, ctrl_planes, th1, th2, w1, w2, 0.0, 0.0, th1, th2, w1, w2, qd_flat,
                qs_flat, law, nf, ia, ib, la, lb, lta, ltb, nf > 0, dlta, dltb, ddlta, ddltb,
                out,
            )  # fmt: skip
        else:
            ok, V = _flexible_kernel(
                ctrl_c, ctrl_planes, q_a[k, 0], q_a[k, 1], dq_a[k, 0], dq_a[k, 1], tau_a[k, 0],
                tau_a[k, 1], th1, th2, w1, w2, qd_flat, qs_flat, law, nf, ia, ib, la, lb, lta,
                ltb, nf > 0, dlta, dltb, ddlta, ddltb, out,
            )  # fmt: skip
        if not ok:
            return k, PYTHON, held, saturated
        u1, u2 = out[0], out[1]
        # -- record sample k's command (simulate's rows) -----------------------------------------
        Uc_a[k, 0], Uc_a[k, 1] = u1, u2
        V_a[k] = V
        for i in range(m):
            lamd_a[k, i] = out[6 + i]
        pd_a[k, 0], pd_a[k, 1] = p_jet[0, 0], p_jet[0, 1]
        pnc_a[k, 0], pnc_a[k, 1] = nominal[0, 0], nominal[0, 1]
        phase_a[k] = phase_code
        if not (math.isfinite(V) and math.isfinite(u1) and math.isfinite(u2)):
            return k, NON_FINITE, held, saturated
        if k == n:
            return k, DONE, held, saturated
        # -- the arm: saturation (Loop.advance), the step (Plant.step), the outputs (sample) --
        s1 = min(max(u1, -limit[0]), limit[0])
        s2 = min(max(u2, -limit[1]), limit[1])
        if s1 != u1 or s2 != u2:
            saturated += 1
        (nq1, nq2, nv1, nv2, nt1, nt2, nw1, nw2, kind, ia, za, ib, zb, _mask, contact, status,
         _method, _residual, _size) = _step(
            q_a[k, 0], q_a[k, 1], dq_a[k, 0], dq_a[k, 1], th1, th2, w1, w2, s1, s2, False, held,
            plant_c, plant_planes,
        )  # fmt: skip
        if status == _UNSUPPORTED or not math.isfinite(nq1 + nq2 + nv1 + nv2 + nt1 + nt2 + nw1
                                                      + nw2):  # fmt: skip
            return k, PYTHON, held, saturated
        j = k + 1
        t_j = j * h_ns / 1e9
        t_a[j] = t_j
        stamp_a[j] = round(t_j * 1e9)
        q_a[j, 0], q_a[j, 1], dq_a[j, 0], dq_a[j, 1] = nq1, nq2, nv1, nv2
        th_a[j, 0], th_a[j, 1], dth_a[j, 0], dth_a[j, 1] = nt1, nt2, nw1, nw2
        U_a[j, 0], U_a[j, 1] = s1, s2
        for i in range(m):
            lam_out[i] = 0.0
        if kind == _IMP_ROWS:
            lam_out[ia] = za * inv_h
            if ib >= 0:
                lam_out[ib] = zb * inv_h
        tau1, tau2, fx, fy, gd = _outputs(nq1, nq2, nv1, nv2, nt1, nt2,
                                          no_lambda if kind == _IMP_NONE else lam_out, plant_c,
                                          plant_planes)  # fmt: skip
        tau_a[j, 0], tau_a[j, 1] = tau1, tau2
        wrench_a[j, 0], wrench_a[j, 1] = fx, fy
        for i in range(m):
            lam_a[j, i] = lam_out[i]
            gap_a[j, i] = gd[i]
            dgap_a[j, i] = gd[m + i]
        held = contact
    return n, DONE, held, saturated
