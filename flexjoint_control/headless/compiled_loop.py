"""The headless closed loop of :mod:`.runner`, sample after sample in one compiled function.

:func:`run_samples` is the body of :func:`.runner.simulate` for the samples on which the phase
machine changes nothing: the reference of the current segment (:func:`.segments.segment_jets`,
the IK jet, the force targets :func:`.phase_machine.lambda_targets`), the control law
(:mod:`.law_two_link`), the arm's saturation, the Moreau–Jean step and the contract outputs
(:mod:`flexjoint_sim.step_interface`), written into the run's arrays. These are the functions the
interpreted loop calls, so both give the same values bit for bit. It returns to Python at the
first sample that needs it (:data:`REASONS`): a guard of the phase machine may fire (a designer's
instant reached, an impact on a new constraint, the contact settled), a kernel does not cover the
case (a generic solver, an error to raise with its message), the command is not finite, or the
run is complete. Python then takes that sample through the phase machine and the objects of the
interpreted loop (:class:`.runner.Loop`) and comes back.

Its arguments are named tuples (numba types each field): :class:`PlantArgs`,
:class:`ControllerArgs`, :class:`ReferenceArgs` (with the phase machine's
:class:`~.phase_machine.LambdaArgs` and :class:`~.segments.Segment`), the machine's
:class:`~.phase_machine.Guards` and the run's arrays :class:`RunRows`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.jit import njit
from flexjoint_common.model import IK_OK, ik_jet_two_link
from flexjoint_control.law.law_two_link import (
    CODE_CONSTRAINED,
    CODE_TRANSITION,
    LAW_CODES,
    flexible_kernel,
    rigid_kernel,
)
from flexjoint_control.task.geometry import circle_jet
from flexjoint_control.task.phase_machine import (
    Guards,
    LambdaArgs,
    impact_detected,
    lambda_targets,
    settled,
)
from flexjoint_control.task.segments import Segment, segment_jets
from flexjoint_sim.step_interface import IMPULSE_NONE, IMPULSE_ROWS, UNSUPPORTED, outputs, step

__all__ = [
    "DONE", "GUARD", "LAW_CODES", "NON_FINITE", "PYTHON", "REASONS", "ControllerArgs",
    "PlantArgs", "ReferenceArgs", "RunRows", "run_samples",
]  # fmt: skip

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Why :func:`run_samples` returned at sample k.
DONE, GUARD, PYTHON, NON_FINITE = range(4)
REASONS = ("done", "guard", "python", "non_finite")
JET_ROWS = 5  # (q, q̇, q̈, q⁽³⁾, q⁽⁴⁾): JET_ORDER + 1 of .task


class PlantArgs(NamedTuple):
    """The plant (:mod:`flexjoint_sim.step_interface`) and its memory."""

    consts: Array  # TwoLinkKernel.compiled_arguments
    planes: Array
    held: int  # the contact memory's bits (Plant.contact_bits)
    limit: Array  # the arm's torque limits


class ControllerArgs(NamedTuple):
    """The controller (:mod:`flexjoint_control.law.law_two_link`) and the law of the phase."""

    consts: Array  # TwoLinkControlKernel.compiled_arguments
    planes: Array
    rigid: bool  # the rigid baseline (else the flexible law (4))
    law: int  # LAW_CODES of the phase's Law
    force_set: IntArray  # the regulated constraints (constrained law, ≤ 2), else empty


class ReferenceArgs(NamedTuple):
    """The reference of the phase: the segment, the IK, the force targets."""

    circle: Array  # TaskPlan.circle_data
    poly: Array  # Polygon.data
    segment: Segment
    l1: float
    l2: float
    elbow: float
    forces: LambdaArgs


class RunRows(NamedTuple):
    """The run's arrays (:func:`.runner.simulate`): row k is sample k."""

    t: Array
    q: Array
    dq: Array
    theta: Array
    dtheta: Array
    U: Array  # applied over the step that ends at sample k
    U_cmd: Array
    V: Array
    gap: Array
    dgap: Array
    lambda_: Array
    lambda_d: Array
    p_d: Array
    p_nc: Array
    phase: NDArray[np.int8]
    stamp: NDArray[np.int64]
    tau: Array
    wrench: Array


@njit
def run_samples(
    k0: int, n: int, h_ns: int, inv_h: float, plant: PlantArgs, ctrl: ControllerArgs,
    ref: ReferenceArgs, guards: Guards, phase_code: int, rows: RunRows,
) -> tuple[int, int, int, int]:  # fmt: skip
    """Samples k0, k0 + 1, … up to n; returns (k, reason, contact memory, saturated commands).

    Rows k0 and below of ``rows`` are complete. At return row k holds sample k's states; its
    command is recorded only if reason is DONE or NON_FINITE (for GUARD and PYTHON, Python
    computes it). ``phase_code``: the phase's index in the run's phase column.
    """
    plant_c, plant_planes, held, limit = plant
    ctrl_c, ctrl_planes, rigid, law, force_set = ctrl
    circle, poly, segment, l1, l2, elbow, forces = ref
    (seg_kind, seg_blended, seg_S, seg_released, seg_remaining, seg_blend_end, seg_depth,
     seg_frame, seg_blend) = segment  # fmt: skip
    lam_mode, active, nu_p, lam_t0, lam_t1, lam0, removed, C_2 = forces
    (t_guard, new, settle, impact_force, impact_gap, impact_velocity, settle_gap,
     settle_velocity) = guards  # fmt: skip
    (t_a, q_a, dq_a, th_a, dth_a, U_a, Uc_a, V_a, gap_a, dgap_a, lam_a, lamd_a, pd_a, pnc_a,
     phase_a, stamp_a, tau_a, wrench_a) = rows  # fmt: skip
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
        if new.shape[0] and impact_detected(new, lam_k, gap_k, dgap_a[k], impact_force,
                                            impact_gap, impact_velocity):  # fmt: skip
            return k, GUARD, held, saturated
        if settle.shape[0] and settled(settle, gap_k, dgap_a[k], lam_k, settle_gap,
                                       settle_velocity, impact_force):  # fmt: skip
            return k, GUARD, held, saturated
        # -- the reference (PhaseMachine.reference) ---------------------------------------------
        code = segment_jets(circle, poly, seg_kind, seg_blended, seg_S, seg_released,
                            seg_remaining, seg_blend_end, seg_depth, seg_frame, seg_blend, t,
                            p_jet, p_star)  # fmt: skip
        if code < 0 or ik_jet_two_link(l1, l2, elbow, p_jet, q_d) != IK_OK:
            return k, PYTHON, held, saturated
        qs = q_d
        if code == 1:
            if ik_jet_two_link(l1, l2, elbow, p_star, q_star) != IK_OK:
                return k, PYTHON, held, saturated
            qs = q_star
        circle_jet(circle, t, nominal)
        lambda_targets(lam_mode, active, nu_p, t, lam_t0, lam_t1, lam0, removed, C_2, lt, dlt,
                       ddlt)  # fmt: skip
        # -- the law (TwoLinkControlKernel._run) --------------------------------------------------
        ia = ib = 0
        la = lb = lta = ltb = dlta = dltb = ddlta = ddltb = 0.0
        nf = 0
        if law == CODE_CONSTRAINED and n_force:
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
        qs_flat = qs.ravel() if law == CODE_TRANSITION else qd_flat
        th1, th2, w1, w2 = th_a[k, 0], th_a[k, 1], dth_a[k, 0], dth_a[k, 1]
        if rigid:
            ok, V = rigid_kernel(
                ctrl_c, ctrl_planes, th1, th2, w1, w2, 0.0, 0.0, th1, th2, w1, w2, qd_flat,
                qs_flat, law, nf, ia, ib, la, lb, lta, ltb, nf > 0, dlta, dltb, ddlta, ddltb,
                out,
            )  # fmt: skip
        else:
            ok, V = flexible_kernel(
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
         _method, _residual, _size) = step(
            q_a[k, 0], q_a[k, 1], dq_a[k, 0], dq_a[k, 1], th1, th2, w1, w2, s1, s2, False, held,
            plant_c, plant_planes,
        )  # fmt: skip
        if status == UNSUPPORTED or not math.isfinite(nq1 + nq2 + nv1 + nv2 + nt1 + nt2 + nw1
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
        if kind == IMPULSE_ROWS:
            lam_out[ia] = za * inv_h
            if ib >= 0:
                lam_out[ib] = zb * inv_h
        lam_step = no_lambda if kind == IMPULSE_NONE else lam_out
        tau1, tau2, fx, fy, gd = outputs(nq1, nq2, nv1, nv2, nt1, nt2, lam_step, plant_c,
                                         plant_planes)  # fmt: skip
        tau_a[j, 0], tau_a[j, 1] = tau1, tau2
        wrench_a[j, 0], wrench_a[j, 1] = fx, fy
        for i in range(m):
            lam_a[j, i] = lam_out[i]
            gap_a[j, i] = gd[i]
            dgap_a[j, i] = gd[m + i]
        held = contact
    return n, DONE, held, saturated
