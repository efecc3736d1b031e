"""Sustained contact: sliding along the floor and the wall, held in the corner, taking off.

What the plant must show in persistent contact (the closed loop found a simulator artefact: a
sliding contact dropped out of the LCP for a step and re-impacted, λ alternating 0 / 20 N):

- λ > 0 at every step, the constraint in every step's LCP (no chatter);
- |gap| ≤ PROJECTION_TOLERANCE = 1e-12 m at every step. Derivation: the state starts in
  contact memory, so every step's constraint is *persistent* (P > 0 now and before) and the
  direct projection makes it an equality row: a gap beyond ±PROJECTION_TRIGGER (1e-12 m) is
  projected to within ±PROJECTION_TOLERANCE (1e-12 m), a gap inside it is left alone;
- λ = F up to what the dynamics adds, with derived tolerances (per test below);
- a real take-off (normal pull) releases the contact: λ = 0, the gap grows, the memory clears.

The tip is driven by Jᵀ-mapped Cartesian forces, U = G(q) + J_tip(q)ᵀ f, computed from the
state at each step as a torque controller would (the flexible joints then filter U).

Why the end-of-step Jacobian: ``test_end_of_step_jacobian_removes_the_curvature_drift`` runs
the same slide with the Newton law on ∇g(q_k) (the old scheme) and on ∇g(q_{k+1}) and checks
the orders: O(h) rate and O(h²) drift per step (with chatter) versus a rate at round-off and
an O(h³) drift per step (no chatter).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from plant_cases import paper_config, variant

from flexjoint_common.config import default_config_path
from flexjoint_common.schema import ConfigError
from flexjoint_sim.config import load_sim_config
from flexjoint_sim.moreau_jean import PROJECTION_TOLERANCE, MoreauJean
from flexjoint_sim.plant import Plant
from flexjoint_sim.state import PlantState

PATHS = pytest.mark.parametrize("fast", [True, False], ids=["kernel", "generic"])
FLOOR, WALL = 0, 1
#: surface: (start of the tip, inward normal n, tangent t, constraint index)
SURFACES = {
    "floor": ((0.45, 0.0), (0.0, 1.0), (1.0, 0.0), FLOOR),
    "wall": ((0.7, 0.3), (-1.0, 0.0), (0.0, 1.0), WALL),
}
F_PUSH = 10.0  # normal push [N]
K_T = 5.0  # tangential spring of the push towards the start [N/m]: slides back and forth
V0 = 0.1  # initial sliding speed [m/s]


def slide(plant: Plant, surface: str, seconds: float):
    """Tip on ``surface`` at V0 along it, pushed with f = −F n − K_T s t (s: the tangential
    excursion): it slides back and forth (period ≈ 4.4 s, |s| ≤ 0.072 m) pressed with F.

    The state starts in contact memory on that constraint, with the springs at the static
    deflection of the first torque. Returns (states, results, torques, index of the constraint).
    """
    model, cons = plant.model, plant.constraints
    p0, n, t, i = (np.asarray(x, dtype=float) if k < 3 else x for k, x in
                   enumerate(SURFACES[surface]))  # fmt: skip

    def torque(s: PlantState) -> np.ndarray:
        f = -F_PUSH * n - K_T * float((model.tip(s.q) - p0) @ t) * t
        return model.G(s.q) + model.jac_tip(s.q).T @ f

    q = model.ik(p0, -1.0)
    dq = np.linalg.solve(model.jac_tip(q), V0 * t)
    memory = np.zeros(cons.m, dtype=bool)
    memory[i] = True
    s = PlantState(0.0, q, dq, q, dq.copy(), memory)
    s = dataclasses.replace(s, theta=q + model.K_inv @ torque(s))
    states, results, torques = [s], [], []
    for _ in range(round(seconds / plant.h)):
        U = torque(states[-1])
        r = plant.step(states[-1], U)
        torques.append(U)
        results.append(r)
        states.append(r.state)
    return states, results, torques, i


def contact_multiplier(plant: Plant, s: PlantState, i: int) -> float:
    """λ of the continuous model at state s: the multiplier that keeps g̈_i = 0 for the links
    under the spring torque K(θ − q) (Lagrange multiplier of the constrained link equation)."""
    model, cons = plant.model, plant.constraints
    q, v = s.q, s.dq
    grad = cons.grad_gap(model, q)[i]
    M_inv = np.linalg.inv(model.M(q))
    tau = model.K @ (s.theta - q) - model.C(q, v) @ v - model.G(q)
    return -float(grad @ M_inv @ tau + cons.dgrad_gap(model, q, v)[i] @ v) / float(
        grad @ M_inv @ grad
    )


@PATHS
@pytest.mark.parametrize("surface", ["floor", "wall"])
def test_sliding_contact_holds_without_chatter(surface: str, fast: bool) -> None:
    """Several seconds of sliding: in every step's LCP, λ > 0, |gap| ≤ 1e-12 m, ġ at
    round-off, and λ = F + the inertial normal force of the motion.

    λ = F tolerance. Summing the link and motor equations of one step with U = G_k + J_kᵀf
    (J = J_tip) gives ``∇g(q_{k+1})ᵀλ = M* a_k + J_m a^w_k + f̃ − G_k − J_kᵀf`` with the step's
    accelerations a = (v⁺ − v_k)/h, a^w = (w⁺ − w_k)/h, M* = M(q_k + θ(q⁺ − q_k)) and the
    smooth forces f̃ = f_k + θ(f⁺ − f_k), f = C(q, v)v + G(q) (the scheme's fixed point, at the
    returned (q⁺, v⁺) up to its tolerance 8u‖q‖: ≤ 1e-12 N here). With y = J_k⁻¹n, n·f = −F:
    ``λ c_k = F + N_k``, c_k = ∇g(q_{k+1}) y = 1 + O(h), N_k = y·(M* a_k + J_m a^w_k + f̃ −
    G_k) the normal force the arm's inertia adds. So λ = F within |N_k| + |λ||1 − c_k|, and
    the identity itself holds to round-off: a = Δv/h carries u‖v‖/h ≈ 1e-13 rad/s² of it,
    times ‖y‖ ‖M‖ ≈ 10 (measured ≤ 2e-13 N): 1e-9 F is a wide margin. The slide is slow
    (0.1 m/s, the push towards the start ≤ 0.36 N), so N stays a small fraction of F
    (measured ≤ 0.15 N over 6 s): ≤ 0.03 F.
    """
    plant = variant(fast=fast)
    model, cons = plant.model, plant.constraints
    seconds = 4.0 if fast else 1.0
    states, results, _, i = slide(plant, surface, seconds)
    n = np.asarray(SURFACES[surface][1])
    h = plant.h
    tips = np.array([model.tip(s.q) for s in states])
    travel = np.ptp(tips[:, 0 if surface == "floor" else 1])
    assert travel >= (0.1 if fast else 0.05)  # it really slides
    for k, (s, r) in enumerate(zip(states[:-1], results, strict=True)):
        e = r.state
        assert r.active[i] and r.lambda_[i] > 0.0, f"contact dropped at step {k}"
        assert e.contact[i] and r.lcp.success
        assert abs(cons.gap(model, e.q)[i]) <= PROJECTION_TOLERANCE
        assert abs(float(cons.grad_gap(model, e.q)[i] @ e.dq)) <= 1e-12 * V0
        # λ = F + N_k (docstring)
        y = np.linalg.solve(model.jac_tip(s.q), n)
        a, a_w = (e.dq - s.dq) / h, (e.dtheta - s.dtheta) / h
        th = plant.integrator.theta_mj
        M_star = model.M(s.q + th * (e.q - s.q))
        f_k = model.C(s.q, s.dq) @ s.dq + model.G(s.q)
        f = f_k + th * (model.C(e.q, e.dq) @ e.dq + model.G(e.q) - f_k)
        N = float(y @ (M_star @ a + model.J @ a_w + f - model.G(s.q)))
        c = float(cons.grad_gap(model, e.q)[i] @ y)
        assert abs(r.lambda_[i] * c - (F_PUSH + N)) <= 1e-9 * F_PUSH
        assert abs(r.lambda_[i] - F_PUSH) <= abs(N) + r.lambda_[i] * abs(1.0 - c) + 1e-9
        assert abs(N) <= 0.03 * F_PUSH


@pytest.mark.parametrize("surface", ["floor", "wall"])
def test_sliding_contact_force_converges_to_the_continuous_multiplier(surface: str) -> None:
    """The step's λ approximates the continuous model's contact force at first order, and the
    O(h) term is the direction of the percussion: λ_k − λ(t_k+½) = O(h).

    The smooth terms are second order (M at the midpoint, θ-weighted forces), but the Newton
    law carries P along ∇g(q_{k+1})ᵀ (the end-of-step Jacobian that makes the reported rate
    vanish). Summing the step's normal equation with ∇g(q_k)v_k = ∇g(q_{k+1})v⁺ = 0 gives the
    Delassus number D_h = ½(∇g_k + ∇g_{k+1}) M*⁻¹ ∇g_{k+1}ᵀ where the continuous model has
    D = ∇g_m M_m⁻¹ ∇g_mᵀ at the midpoint: λ_k − λ(t_k+½) = −λ (D_h − D)/D + O(h²), with
    D_h − D = O(h). Checked: the difference is that prediction up to 5 % of the largest
    difference, and halving h halves the largest difference over the same second of sliding
    (ratio 2 ± 10 %: the O(h²) remainder is O(h) relative)."""
    worst = {}
    for h in (1e-3, 5e-4):
        plant = variant(h=h)
        model, cons = plant.model, plant.constraints
        states, results, _, i = slide(plant, surface, 1.0)
        diff, miss = [], []
        for a, b, r in zip(states[:-1], states[1:], results, strict=True):
            lam = r.lambda_[i]
            d = lam - 0.5 * (contact_multiplier(plant, a, i) + contact_multiplier(plant, b, i))
            g_k, g_p = cons.grad_gap(model, a.q)[i], cons.grad_gap(model, b.q)[i]
            q_m = 0.5 * (a.q + b.q)
            g_m, M_inv = cons.grad_gap(model, q_m)[i], np.linalg.inv(model.M(q_m))
            D = g_m @ M_inv @ g_m
            diff.append(abs(d))
            miss.append(abs(d + lam * (0.5 * (g_k + g_p) @ M_inv @ g_p - D) / D))
        worst[h] = max(diff)
        assert max(miss) <= 0.05 * worst[h], (h, max(miss), worst[h])
    assert 1.8 <= worst[1e-3] / worst[5e-4] <= 2.2, worst
    assert worst[1e-3] <= 1e-3 * F_PUSH  # and the O(h) constant is small


@PATHS
def test_held_in_the_corner_under_varying_forces(fast: bool) -> None:
    """Tip held in the corner while the Jᵀ-mapped push varies, F(t) = F0 + F1 sin Ωt.

    With both constraints active ∇g is invertible (n = m = 2): v⁺ = 0 and q stays at the corner
    q_c. The motors then obey the linear J θ̈ + K(θ − q_c) = U(t), U = G(q_c) − ∇gᵀF(t), whose
    forced response (no free oscillation, by the initial θ̇) is K(θ − q_c) = U0 + R U1 sin Ωt,
    R = diag(1 / (1 − Ω²/ω_i²)), ω_i² = K_i/J_i, so the exact contact force is
    ``λ(t) = ∇g⁻ᵀ(G(q_c) − U0 − R U1 sin Ωt)``: λ = F(t) up to the springs' quasi-static lag
    ‖∇g⁻ᵀ(R − I)U1‖ ≈ 4e-3 N. The θ = ½ rule reproduces λ(t) with U sampled at mid-step up
    to second-order errors relative to the forcing: averaging over the step ((Ωh)²/24),
    frequency warping ((ωh)²/12 of the lag term, (Ωh)²/12 overall) and the discrete initial
    condition (same order): all ≤ (Ωh)² ‖∇g⁻ᵀU1‖ ≈ 1e-4 N.
    """
    plant = variant(fast=fast)
    model, cons = plant.model, plant.constraints
    q_c = model.ik(np.array([0.7, 0.0]), -1.0)
    grad = cons.grad_gap(model, q_c)
    F0, F1, omega_f = np.array([20.0, 15.0]), np.array([8.0, -6.0]), math.pi
    U0 = model.G(q_c) - grad.T @ F0
    U1 = -grad.T @ F1
    R = 1.0 / (1.0 - omega_f**2 * np.diag(model.J) / np.diag(model.K))
    z = np.zeros(2)
    s = PlantState(
        0.0, q_c, z, q_c + model.K_inv @ U0, model.K_inv @ (R * U1) * omega_f, np.ones(2, bool)
    )
    h = plant.h
    lag = np.abs(np.linalg.solve(grad.T, (R - 1.0) * U1)).max()
    tol = (omega_f * h) ** 2 * np.abs(np.linalg.solve(grad.T, U1)).max()
    for k in range(round((3.0 if fast else 0.6) / h)):
        t_mid = (k + 0.5) * h
        r = plant.step(s, U0 + U1 * math.sin(omega_f * t_mid))
        s = r.state
        assert r.active.all() and np.all(r.lambda_ > 0.0) and s.contact.all()
        assert np.abs(s.q - q_c).max() <= 1e-15 and np.abs(s.dq).max() <= 1e-15
        assert np.abs(cons.gap(model, s.q)).max() <= PROJECTION_TOLERANCE
        exact = np.linalg.solve(grad.T, model.G(q_c) - U0 - R * U1 * math.sin(omega_f * t_mid))
        assert np.abs(r.lambda_ - exact).max() <= tol
        F = F0 + F1 * math.sin(omega_f * t_mid)
        assert np.abs(r.lambda_ - F).max() <= lag + tol
    assert lag > 10 * tol  # the lag is resolved: the comparison with F means something


@PATHS
def test_take_off_by_a_normal_pull_releases_the_contact(fast: bool) -> None:
    """Resting on the floor, the normal force ramps from a 10 N push to a 3 N pull in 0.5 s.

    Before the release λ follows F(t) within the springs' response to the ramp: each motor
    spring lags a torque ramp by a free oscillation of amplitude U̇/ω (ω = √(K/J), equal for
    both joints), i.e. a normal force ±Ḟ/ω; the release comes when λ reaches 0, within that
    lag of the instant t× where F = 0: |t_off − t×| ≤ (Ḟ/ω)/Ḟ + h. After it: λ = 0, the
    memory is cleared, the constraint leaves the LCP and the gap grows: the 3 N pull on the
    6.1 kg of normal effective mass (J_tip⁻ᵀ M J_tip⁻¹ at the start) accelerates the tip at
    ≈ 0.5 m/s², the paper's a (measured median 0.54 m/s², ≥ 0.23 m/s² under the spring
    oscillation; the gap bound below uses 0.3 m/s² on average).
    """
    plant = variant(fast=fast)
    model, cons = plant.model, plant.constraints
    h = plant.h
    push, pull, ramp = 10.0, 3.0, 0.5
    rate = (push + pull) / ramp  # Ḟ [N/s]
    omega = math.sqrt(float(model.K[0, 0] / model.J[0, 0]))
    assert omega == pytest.approx(math.sqrt(float(model.K[1, 1] / model.J[1, 1])))
    n = np.array([0.0, 1.0])

    def force(t: float) -> float:  # F > 0 pushes into the floor, F < 0 pulls
        return push - rate * min(t, ramp)

    def torque(s: PlantState, t: float) -> np.ndarray:
        return model.G(s.q) + model.jac_tip(s.q).T @ (-force(t) * n)

    q = model.ik(np.array([0.45, 0.0]), -1.0)
    z = np.zeros(2)
    s = PlantState(0.0, q, z, q, z, np.array([True, False]))
    s = dataclasses.replace(s, theta=q + model.K_inv @ torque(s, 0.5 * h))
    steps = 1000 if fast else 700
    lam, gaps, active, memory = [], [], [], []
    for k in range(steps):
        r = plant.step(s, torque(s, (k + 0.5) * h))
        s = r.state
        lam.append(r.lambda_[FLOOR])
        gaps.append(cons.gap(model, s.q)[FLOOR])
        active.append(bool(r.active[FLOOR]))
        memory.append(bool(s.contact[FLOOR]))
    lam_a, gap_a = np.array(lam), np.array(gaps)
    k_off = int(np.argmax(lam_a == 0.0))
    assert k_off > 0 and lam_a[k_off] == 0.0
    t_cross = push / rate
    assert abs((k_off + 0.5) * h - t_cross) <= 1.0 / omega + h
    before = slice(0, k_off)
    F_before = np.array([force((k + 0.5) * h) for k in range(k_off)])
    assert np.all(lam_a[before] > 0.0) and all(active[before]) and all(memory[before])
    assert np.abs(gap_a[before]).max() <= PROJECTION_TOLERANCE
    assert np.abs(lam_a[before] - F_before).max() <= 1.05 * rate / omega
    # released: no force, no memory, out of the LCP after its first free step, moving away
    assert np.all(lam_a[k_off:] == 0.0) and not any(memory[k_off:])
    assert not any(active[k_off + 2 :])
    assert np.all(np.diff(gap_a[k_off:]) >= 0.0) and np.all(gap_a[k_off + 1 :] > 0.0)
    t_free = (steps - 1 - k_off) * h
    assert gap_a[-1] >= 0.5 * 0.3 * t_free**2  # accelerating away at ≥ 0.3 m/s²


@PATHS
def test_persistent_contact_rule_keeps_and_releases(fast: bool) -> None:
    """The memory keeps a pressed contact in the LCP whatever the sign of a tiny ġ; a separating
    motion still leaves.

    At g = 0 with ġ = +1e-5 m/s the predicted gap g + hθġ = 5e-9 m exceeds the activation
    tolerance (1e-9 m): without memory the step is free (the pressed tip then re-impacts one
    step later: chatter); with memory the constraint is in the LCP, takes P > 0 and ends with
    ġ⁺ = 0. Pulled instead of pushed, the held constraint is in the LCP but gets P = 0, and
    the memory clears.
    """
    plant = variant(fast=fast)
    model, cons = plant.model, plant.constraints
    q = model.ik(np.array([0.45, 0.0]), -1.0)
    dq = np.linalg.solve(model.jac_tip(q), np.array([0.0, 1e-5]))
    assert cons.grad_gap(model, q)[FLOOR] @ dq == pytest.approx(1e-5)
    for F, keeps in ((10.0, True), (-10.0, False)):
        U = model.G(q) - cons.grad_gap(model, q).T @ np.array([F, 0.0])
        for memory in (None, np.array([True, False])):
            r = plant.step(PlantState(0.0, q, dq, q + model.K_inv @ U, dq, memory), U)
            if memory is None:
                assert not r.active[FLOOR]  # predicted gap 5e-9 m > 1e-9 m
            else:
                assert r.active[FLOOR]
                assert bool(r.lambda_[FLOOR] > 0.0) is keeps
                assert bool(r.state.contact[FLOOR]) is keeps
                if keeps:
                    rate = cons.grad_gap(model, r.state.q)[FLOOR] @ r.state.dq
                    assert abs(rate) <= 1e-15


def _jacobian_plant(newton_jacobian: str, h: float) -> Plant:
    """Generic plant without projection, the Newton law's Jacobian chosen (comparison only)."""
    base = variant(fast=False, h=h, projection=False)
    plant = Plant(base.model, base.constraints, base.integrator, fast=False)
    plant.moreau_jean = MoreauJean(
        plant.model, plant.constraints, plant.integrator, newton_jacobian=newton_jacobian
    )
    return plant


def test_end_of_step_jacobian_removes_the_curvature_drift() -> None:
    """Wall slide without projection, 0.3 s at h and h/2 (medians over the steps).

    ∇g(q_k): the reported rate ∇g(q_{k+1})v⁺ = hθ∇²g[v, v] + … is O(h) (ratio 2) and the gap
    drifts by O(h²) per step (ratio 4): ~1.5e-8 m per step at h = 1 ms, so the predicted gap
    leaves the activation tolerance and the contact chatters (λ = 0 on some steps).
    ∇g(q_{k+1}): the rate is round-off and the drift is the O(h³) remainder −h²/4 ∇²g[v̄, Δv]
    (ratio 8), ~2e-12 m per step: no chatter even without the projection. (Ratios ± 15 %: the
    next order is O(h) relative, and medians of a slowly varying motion.)
    """
    drift, rate, lam_min = {}, {}, {}
    for jac in ("start", "end"):
        for h in (1e-3, 5e-4):
            plant = _jacobian_plant(jac, h)
            states, results, _, i = slide(plant, "wall", 0.3)
            cons, model = plant.constraints, plant.model
            g = np.array([cons.gap(model, s.q)[i] for s in states])
            drift[jac, h] = float(np.median(np.abs(np.diff(g))))
            rate[jac, h] = float(
                np.median([abs(cons.grad_gap(model, s.q)[i] @ s.dq) for s in states[1:]])
            )
            lam_min[jac, h] = min(r.lambda_[i] for r in results)
    assert 1.7 <= rate["start", 1e-3] / rate["start", 5e-4] <= 2.3
    assert 3.4 <= drift["start", 1e-3] / drift["start", 5e-4] <= 4.6
    assert lam_min["start", 1e-3] == 0.0  # the chatter of the old scheme
    assert 6.8 <= drift["end", 1e-3] / drift["end", 5e-4] <= 9.2
    assert max(rate["end", 1e-3], rate["end", 5e-4]) <= 1e-15
    assert min(lam_min["end", 1e-3], lam_min["end", 5e-4]) > 0.0
    assert drift["end", 1e-3] <= 1e-3 * drift["start", 1e-3]


@PATHS
def test_projection_energy_change_is_first_order_in_the_penetration(fast: bool) -> None:
    """The projection moves q by Δq with v, θ, θ̇ unchanged, so the energy changes by
    ``ΔE = (G − K(θ − q))ᵀΔq + ½ΔqᵀKΔq + ½vᵀ(M(q + Δq) − M(q))v + r``, where the spring and
    kinetic terms are exact and the gravity remainder is |r| ≤ ½(gA Δq1² + gB Δq12²) (the
    potential gA sin q1 + gB sin q12). Measured on the impact step of a 1 m/s drop pressed
    with 20 N: 5.2e-4 m of penetration, Δq ≈ 1e-3 rad, ΔE ≈ 1.3e-2 J."""
    plant = variant(fast=fast, projection=False)
    model, cons = plant.model, plant.constraints
    q0 = model.ik(np.array([0.45, 0.003]), -1.0)
    U = model.G(q0) - cons.grad_gap(model, q0).T @ np.array([20.0, 0.0])
    z = np.zeros(2)
    s = PlantState(0.0, q0, np.linalg.solve(model.jac_tip(q0), [0.0, -1.0]), q0, z)
    s = dataclasses.replace(s, theta=q0 + model.K_inv @ U, dtheta=s.dq.copy())
    for _ in range(20):
        r = plant.step(s, U)
        if r.impulse.any():
            break
        s = r.state
    unprojected = r.state
    assert cons.gap(model, unprojected.q)[FLOOR] < -1e-4  # the plain step penetrates
    q_p, solves = plant.moreau_jean.project(unprojected.q, r.active)
    assert solves >= 1 and abs(cons.gap(model, q_p)[FLOOR]) <= PROJECTION_TOLERANCE
    dq = q_p - unprojected.q
    v, theta, q = unprojected.dq, unprojected.theta, unprojected.q
    dE = plant.energy(dataclasses.replace(unprojected, q=q_p)) - plant.energy(unprojected)
    first = float((model.G(q) - model.K @ (theta - q)) @ dq) + 0.5 * float(dq @ model.K @ dq)
    first += 0.5 * float(v @ (model.M(q_p) - model.M(q)) @ v)
    remainder = 0.5 * (model.gA * dq[0] ** 2 + model.gB * (dq[0] + dq[1]) ** 2)
    assert abs(dE - first) <= remainder + 1e-15
    assert 1e-4 <= abs(dE) <= 1e-1  # of order ‖G − K(θ − q)‖ |Δq| ≈ 20 N·m × 1e-3 rad


@PATHS
def test_outputs_are_finite_and_forces_never_negative(fast: bool) -> None:
    """CONTRACT: λ ≥ 0 (never −0.0) and every published value finite, over random states near
    the floor, the wall and the corner, with random torques and contact memory."""
    plant = variant(fast=fast)
    model = plant.model
    rng = np.random.default_rng(2024)
    contacts = 0
    for _ in range(300 if fast else 150):
        p = np.array([0.7, 0.0]) + rng.uniform([-0.3, -2e-4], [2e-4, 0.3])
        p[rng.integers(0, 2)] = (0.7, 0.0)[rng.integers(0, 2)] + rng.uniform(-3e-4, 3e-4)
        q = model.ik(p, -1.0)
        if abs(math.sin(q[1])) < 0.2:
            continue
        dq = rng.uniform(-3.0, 3.0, 2)
        memory = None if rng.uniform() < 0.3 else rng.uniform(size=2) < 0.5
        state = PlantState(0.0, q, dq, q + rng.uniform(-0.02, 0.02, 2), dq, memory)
        r = plant.step(state, rng.uniform(-100.0, 100.0, 2))
        sample = plant.sample(r.state, r)
        contacts += bool(r.impulse.any())
        assert np.all(r.lambda_ >= 0.0) and not np.any(np.signbit(r.lambda_))
        assert np.all(r.impulse >= 0.0) and not np.any(np.signbit(r.impulse))
        for name in ("q", "dq", "tau_spring", "theta", "dtheta", "U", "gap", "dgap", "lambda_"):
            assert np.all(np.isfinite(getattr(sample, name))), name
        assert np.all(np.isfinite(sample.wrench))
        assert np.all(sample.gap >= -PROJECTION_TOLERANCE)
    assert contacts >= 30  # the sample exercises the contact code


def test_projection_switch_is_validated_config(tmp_path: Path) -> None:
    """``integrator.projection`` is a validated boolean (default true in config/paper.yaml)."""
    assert paper_config().integrator.projection is True
    text = default_config_path().read_text()
    assert "projection: true" in text
    for value, message in (
        ("3", "integrator.projection: expected true or false"),
        ("'no'", "integrator.projection: expected true or false"),
    ):
        bad = tmp_path / "bad.yaml"
        bad.write_text(text.replace("projection: true", f"projection: {value}"))
        with pytest.raises(ConfigError, match=message):
            load_sim_config(bad)
    off = tmp_path / "off.yaml"
    off.write_text(text.replace("projection: true", "projection: false"))
    assert load_sim_config(off).integrator.projection is False
    bad = tmp_path / "tol.yaml"
    bad.write_text(text.replace("contact_tolerance: 1.0e-6", "contact_tolerance: 0.0"))
    with pytest.raises(ConfigError, match=r"integrator\.contact_tolerance: must be > 0"):
        load_sim_config(bad)
