"""Controller derivatives (NOTES 6) and closed-loop passivity (6) in free motion.

Every derivative the controller uses is checked against central finite differences of the same
function along an accurate solution of the free flexible-joint dynamics (1): the motion comes
from scipy's DOP853 at rtol 1e-12. The springs make the motion fast (ω ≈ √(K/J) ≈ 140 rad/s),
so the second-order stencil's truncation ε²f⁽³⁾/6 would be ~1e-5 relative at ε = 1e-4 s; the
fourth-order central stencil's ε⁴f⁽⁵⁾/30 is ~1e-9, and its round-off (dense-output error
~1e-12 / ε) ~1e-8: both well inside the 1e-5 asked.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.sample import Sample
from flexjoint_control.config import load_control_config
from flexjoint_control.law.controllers import FlexibleController
from flexjoint_control.law.signals import Law, Reference
from flexjoint_control.law.ur_terms import rigid_terms
from flexjoint_control.task.plan import TaskPlan

CONFIG = "config/paper.yaml"
EPS = 1e-4
RTOL = 1e-5


@pytest.fixture(scope="module")
def setup():
    cfg = load_control_config(CONFIG)
    model = build_model(cfg.arm)
    constraints = HalfPlaneSet.from_params(cfg.constraints)
    plan = TaskPlan(cfg.task, constraints, model, elbow=-1.0)
    ctrl = FlexibleController(model, constraints, cfg.control)
    return cfg, model, constraints, plan, ctrl


def _free_motion(model, x0, U_of, t_end):
    """Accurate solution of the free dynamics (1) with a smooth input U(t)."""
    n = model.n

    def f(t, x):
        q, th, dq, dth = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau = model.K @ (th - q)
        ddq = np.linalg.solve(model.M(q), tau - model.C(q, dq) @ dq - model.G(q))
        ddth = np.linalg.solve(model.J, U_of(t) - tau)
        return np.concatenate([dq, dth, ddq, ddth])

    return solve_ivp(
        f, (0.0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True
    )


def _sample(model, constraints, x, t):
    n = model.n
    q, th, dq, dth = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
    m = constraints.m
    return Sample(
        t,
        q,
        dq,
        model.K @ (th - q),
        th,
        dth,
        np.zeros(n),
        constraints.gap(model, q),
        constraints.grad_gap(model, q) @ dq,
        np.zeros(m),
        np.zeros(2),
    )


def _fd(f, t, eps=EPS):
    """Fourth-order central difference."""
    return (8 * (f(t + eps) - f(t - eps)) - (f(t + 2 * eps) - f(t - 2 * eps))) / (12 * eps)


def _close(a, b, scale):
    assert np.allclose(a, b, rtol=RTOL, atol=RTOL * scale), (a, b)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_notes6_derivatives_match_finite_differences(setup, seed):
    _cfg, model, constraints, plan, ctrl = setup
    rng = np.random.default_rng(seed)
    q0 = np.array([1.4, -1.0]) + 0.2 * rng.standard_normal(2)
    x0 = np.concatenate(
        [q0, q0 + 0.01 * rng.standard_normal(2), rng.standard_normal(2), rng.standard_normal(2)]
    )
    a, w = rng.standard_normal(2), 2 + rng.random(2)
    U_of = lambda t: model.G(q0) + a * np.sin(w * t)  # noqa: E731 - smooth input
    sol = _free_motion(model, x0, U_of, 1.0)
    t_c = 0.5
    sample_at = lambda t: _sample(model, constraints, sol.sol(t), t)  # noqa: E731
    ref_at = lambda t: Reference(t, plan.joint_jet(plan.nominal(2.0 + t)), Law.FREE)  # noqa: E731

    def terms(t):
        return rigid_terms(model, constraints, ctrl.gains, sample_at(t), ref_at(t))

    rt, lm = terms(t_c)
    # link motion: q̈, q⁽³⁾ from the model (no acceleration measured) vs the exact motion
    n = model.n
    _close(lm.ddq, _fd(lambda t: sol.sol(t)[2 * n : 3 * n], t_c), 1.0)
    _close(lm.d3q, _fd(lambda t: terms(t)[1].ddq, t_c), np.abs(lm.d3q).max())
    # reference jets along time (ik_jet): each row is the derivative of the row above
    for r in range(4):
        _close(
            ref_at(t_c).q_d[r + 1],
            _fd(lambda t, r=r: ref_at(t).q_d[r], t_c),
            np.abs(ref_at(t_c).q_d[r + 1]).max() + 1e-3,
        )
    # U̇_r, Ü_r of (5)
    _close(rt.dU_r, _fd(lambda t: terms(t)[0].U_r, t_c), np.abs(rt.dU_r).max())
    _close(rt.ddU_r, _fd(lambda t: terms(t)[0].dU_r, t_c), np.abs(rt.ddU_r).max())

    # θ̇_d, θ̈_d of (4)
    def theta_d(t, row):
        s, ref = sample_at(t), ref_at(t)
        r, _ = rigid_terms(model, constraints, ctrl.gains, s, ref)
        U = (r.U_r, r.dU_r, r.ddU_r)[row]
        return ref.q_d[row] + model.K_inv @ U

    _close(theta_d(t_c, 1), _fd(lambda t: theta_d(t, 0), t_c), 1.0)
    _close(theta_d(t_c, 2), _fd(lambda t: theta_d(t, 1), t_c), np.abs(theta_d(t_c, 2)).max())


def test_transition_law_derivatives(setup):
    """U_t of (5) with s̄₁ built on q_d* (its own jet): derivatives by FD too."""
    _cfg, model, constraints, plan, ctrl = setup
    q0 = np.array([1.5, -0.9])
    x0 = np.concatenate([q0, q0, [0.3, -0.2], [0.1, 0.4]])
    sol = _free_motion(model, x0, lambda t: model.G(q0), 1.0)
    star = lambda t: plan.joint_jet(plan.nominal(3.0 + t))  # noqa: E731

    def terms(t):
        ref = Reference(t, plan.joint_jet(plan.nominal(2.0 + t)), Law.TRANSITION, star(t))
        return rigid_terms(
            model, constraints, ctrl.gains, _sample(model, constraints, sol.sol(t), t), ref
        )[0]

    rt = terms(0.4)
    _close(rt.dU_r, _fd(lambda t: terms(t).U_r, 0.4), np.abs(rt.dU_r).max())
    _close(rt.ddU_r, _fd(lambda t: terms(t).dU_r, 0.4), np.abs(rt.ddU_r).max())


def test_property1_closed_loop_V_nonincreasing_free_motion(setup):
    """Free motion under (4)–(5): V̇ ≤ 0 of Theorem 1(b), on the continuous closed loop.

    The loop is integrated with the controller evaluated at every right-hand-side call (no
    zero-order hold), so V must not increase beyond the integrator's error (rtol 1e-10).
    """
    cfg, model, constraints, plan, ctrl = setup
    n = model.n
    ref_at = lambda t: Reference(t, plan.joint_jet(plan.nominal(t)), Law.FREE)  # noqa: E731

    def f(t, x):
        s = _sample(model, constraints, x, t)
        U = ctrl.compute(s, ref_at(t)).U
        q, th, dq = x[:n], x[n : 2 * n], x[2 * n : 3 * n]
        tau = model.K @ (th - q)
        ddq = np.linalg.solve(model.M(q), tau - model.C(q, dq) @ dq - model.G(q))
        ddth = np.linalg.solve(model.J, U - tau)
        return np.concatenate([dq, x[3 * n :], ddq, ddth])

    q0 = np.array(cfg.arm.initial.q)
    x0 = np.concatenate([q0, q0, np.zeros(2), np.zeros(2)])
    ts = np.linspace(0.0, 2.0, 201)
    sol = solve_ivp(f, (0.0, 2.0), x0, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=ts)
    V = np.array(
        [
            ctrl.compute(_sample(model, constraints, x, t), ref_at(t)).V
            for t, x in zip(sol.t, sol.y.T, strict=True)
        ]
    )
    assert V[0] > 1.0  # the initial state is far from the circle: a real transient
    dV = np.diff(V)
    assert np.all(dV <= 1e-9 * V[:-1] + 1e-12), dV.max()
    assert V[-1] < 0.2 * V[0]


def test_tip_jacobian_second_derivative_matches_fd(setup):
    """∇̈g = N J̈_tip, used for the rates of the held force terms of (5) (NOTES 6)."""
    _cfg, model, constraints, _plan, _ctrl = setup
    rng = np.random.default_rng(7)
    for _ in range(5):
        q0, v0, a0, j0 = (rng.standard_normal(2) for _ in range(4))

        def q_at(t, q0=q0, v0=v0, a0=a0, j0=j0):
            return q0 + v0 * t + a0 * t**2 / 2 + j0 * t**3 / 6

        def dq_at(t, v0=v0, a0=a0, j0=j0):
            return v0 + a0 * t + j0 * t**2 / 2

        def djac(t):
            return constraints.dgrad_gap(model, q_at(t), dq_at(t))

        expect = _fd(djac, 0.0)
        got = constraints.ddgrad_gap(model, q0, v0, a0)
        _close(got, expect, np.abs(got).max())


def _contact_acceleration(model, constraints, rows, x):
    """(λ on ``rows``, q̈) of (1) in persistent contact: λ from the acceleration-level
    constraint ∇g q̈ + ∇̇g q̇ = 0 (index reduction)."""
    n = model.n
    q, th, dq = x[:n], x[n : 2 * n], x[2 * n : 3 * n]
    D = constraints.grad_gap(model, q)[rows]
    dD = constraints.dgrad_gap(model, q, dq)[rows]
    Minv = np.linalg.inv(model.M(q))
    free = model.K @ (th - q) - model.C(q, dq) @ dq - model.G(q)
    lam = np.linalg.solve(D @ Minv @ D.T, -dD @ dq - D @ Minv @ free)
    return lam, Minv @ (free + D.T @ lam)


def _sliding_motion(model, constraints, rows, x0, U_of, t_end):
    """Accurate solution of (1) in persistent contact with the constraints ``rows``, which
    stays on them up to the integrator's tolerance."""
    n = model.n

    def lam_acc(x):
        return _contact_acceleration(model, constraints, rows, x)

    def f(t, x):
        q, th = x[:n], x[n : 2 * n]
        _, ddq = lam_acc(x)
        ddth = np.linalg.solve(model.J, U_of(t) - model.K @ (th - q))
        return np.concatenate([x[2 * n : 3 * n], x[3 * n :], ddq, ddth])

    sol = solve_ivp(
        f, (0.0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True
    )
    return sol, lambda t: lam_acc(sol.sol(t))[0]


@pytest.mark.parametrize("seed", [0, 1])
def test_jerk_level_constraint_gives_q3_and_lambda_rate(setup, seed):
    """On a persistent (sliding) contact q⁽³⁾ and λ̇ are exact: FD of the constrained motion."""
    from flexjoint_control.law.ur_terms import link_motion

    _cfg, model, constraints, _plan, _ctrl = setup
    rng = np.random.default_rng(seed)
    floor = 0  # y ≥ 0 in config/paper.yaml
    n = model.n
    q0 = model.ik(np.array([0.35 + 0.1 * rng.random(), 0.0]), -1.0)
    D = constraints.grad_gap(model, q0)[[floor]]
    v = 0.3 * rng.standard_normal(2)
    dq0 = v - D.T @ np.linalg.solve(D @ D.T, D @ v)  # tangent to the floor
    tau0 = model.G(q0) - D[0] * 10.0  # the springs press the tip on the floor with ≈ 10 N
    th0 = q0 + model.K_inv @ tau0
    x0 = np.concatenate([q0, th0, dq0, dq0 + 0.1 * rng.standard_normal(2)])
    U_of = lambda t: tau0 + 0.5 * np.sin(3.0 * t + seed)  # noqa: E731
    sol, lam_of = _sliding_motion(model, constraints, [floor], x0, U_of, 0.4)
    t_c = 0.2
    assert min(lam_of(t)[0] for t in np.linspace(0, 0.4, 41)) > 0.5  # contact persists

    def lm_at(t):
        x = sol.sol(t)
        s = _sample(model, constraints, x, t)
        lam = np.zeros(constraints.m)
        lam[floor] = lam_of(t)[0]
        from dataclasses import replace

        return link_motion(model, replace(s, lambda_=lam), constraints, (floor,))

    lm = lm_at(t_c)
    _close(lm.ddq, _fd(lambda t: sol.sol(t)[2 * n : 3 * n], t_c), np.abs(lm.ddq).max())
    _close(lm.d3q, _fd(lambda t: lm_at(t).ddq, t_c), np.abs(lm.d3q).max())
    _close(lm.dlambda, _fd(lam_of, t_c), np.abs(lm.dlambda).max())
    # the held-force rate alone (∇̇gᵀλ, λ̇ = 0) would miss M⁻¹∇gᵀλ̇ in q⁽³⁾: far above RTOL
    D_c = constraints.grad_gap(model, lm.q)[[floor]]
    missed = np.linalg.solve(lm.M, D_c.T @ lm.dlambda)
    assert np.abs(missed).max() > 1e3 * RTOL * np.abs(lm.d3q).max()


def _smoothstep7(x):
    x = min(max(x, 0.0), 1.0)
    return (
        35 * x**4 - 84 * x**5 + 70 * x**6 - 20 * x**7,
        140 * x**3 - 420 * x**4 + 420 * x**5 - 140 * x**6,
        420 * x**2 - 1680 * x**3 + 2100 * x**4 - 840 * x**5,
    )


@pytest.mark.parametrize("fast", [False, True], ids=["generic", "kernel"])
def test_closed_loop_V_nonincreasing_on_constrained_motion(setup, fast):
    """Prop. 2 and (6): sliding on the floor under U_c with a C³ force ramp λ*: 3 → 10 N.

    The closed loop (1), (4), (5) with λ from the acceleration-level constraint, integrated by
    DOP853 (rtol 1e-10); V must not increase beyond the integrator's error (1e-12 · V₀). With
    λ̈ taken as λ̈* instead of solving for U (the previous law), V rose by 0.016 from V₀ = 0.073.
    """
    cfg, model, constraints, plan, _ = setup
    ctrl = FlexibleController(model, constraints, cfg.control, fast=fast)
    floor, m, n = 0, constraints.m, model.n
    T_b, lam0, lam1 = 0.3, 3.0, 10.0

    def ref_at(t):
        pj = plan.projected(3.0 + t, (floor,))
        sg, dsg, ddsg = _smoothstep7(t / T_b)
        lam, dlam, ddlam = np.zeros(m), np.zeros(m), np.zeros(m)
        lam[floor] = lam0 + (lam1 - lam0) * sg
        dlam[floor] = (lam1 - lam0) * dsg / T_b
        ddlam[floor] = (lam1 - lam0) * ddsg / T_b**2
        return Reference(t, plan.joint_jet(pj), Law.CONSTRAINED, None, (floor,), lam,
                         pj[0].copy(), pj[0].copy(), dlam, ddlam)

    def contact(x):
        lam, ddq = _contact_acceleration(model, constraints, [floor], x)
        s = _sample(model, constraints, x, 0.0)
        full = np.zeros(m)
        full[floor] = lam[0]
        return s, full, ddq, s.tau_spring

    def command(t, x):
        from dataclasses import replace

        s, lam, ddq, tau = contact(x)
        return ctrl.compute(replace(s, t=t, lambda_=lam), ref_at(t)), ddq, tau

    def f(t, x):
        cmd, ddq, tau = command(t, x)
        ddth = np.linalg.solve(model.J, cmd.U - tau)
        return np.concatenate([x[2 * n : 3 * n], x[3 * n :], ddq, ddth])

    r0 = ref_at(0.0)
    q0 = r0.q_d[0]
    D0 = constraints.grad_gap(model, q0)[[floor]]
    dq0 = r0.q_d[1] - D0.T @ np.linalg.solve(D0 @ D0.T, D0 @ r0.q_d[1])
    x = np.concatenate([q0, q0, dq0, dq0])
    th0 = command(0.0, x)[0].theta_d + 1e-3  # start off the motor reference: V₀ ≈ 0.07
    x0 = np.concatenate([q0, th0, dq0, dq0])
    ts = np.linspace(0.0, 0.4, 401)
    sol = solve_ivp(f, (0.0, 0.4), x0, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=ts)
    assert sol.success
    V = np.array([command(t, sol.y[:, k])[0].V for k, t in enumerate(ts)])
    assert V[-1] < 1e-3 * V[0]  # the errors converge: the check is not vacuous
    assert np.diff(V).max() <= 1e-12 * V[0], np.diff(V).max()
