"""Energy behaviour of the Moreau–Jean θ-step in free motion (no gravity, contact or torque).

Exact energy balance of one θ = ½ step. The scheme (``flexjoint_sim/moreau_jean.py``) takes M
at q* = (q_k + q⁺)/2 and the smooth forces θ-weighted, f̃ = ½(C_k v_k + C⁺v⁺) here (G = 0).
With v̄ = (v_k + v⁺)/2, w̄, ē likewise, the link equation gives ½v⁺ᵀM*v⁺ − ½v_kᵀM*v_k =
v̄ᵀM*(v⁺ − v_k) = −h v̄ᵀf̃ − h v̄ᵀK ē, the motor equation ½w⁺ᵀJw⁺ − ½w_kᵀJw_k = h w̄ᵀK ē,
and the trapezoidal spring ½e⁺ᵀKe⁺ − ½e_kᵀKe_k = ēᵀK(e⁺ − e_k) = h ēᵀK(v̄ − w̄). The spring
terms cancel exactly, so

    E_{k+1} − E_k = −h v̄ᵀf̃ + ½ v⁺ᵀ(M_{k+1} − M*) v⁺ − ½ v_kᵀ(M_k − M*) v_k              (*)

— only the rigid-body terms create energy error. The step is symmetric (exchanging k and k + 1
with h → −h leaves q*, f̃, the θ = ½ position rule and the trapezoidal spring unchanged), so its
local error, and (*) with it, are odd in h: O(h³) per step, a drift of O(h²) over T.

The explicit variant it replaces (M_k, C_k v_k, G_k at t_k) had, with a = M⁻¹(−Cv − K(q − θ))
and vᵀ(Ṁ − 2C)v = 0 (Property 1), the per-step defect

    E_{k+1} − E_k = h² ε(q, v, a) + O(h³),
    ε = −½ aᵀC v + aᵀṀ v + ¼ vᵀ Ṁ(a) v + ¼ vᵀ M̈[v, v] v                         (**)

(Ṁ(a) = ∂M/∂q·a, M̈[v, v] the second derivative of M along v): a first-order drift h ∫ε dt
(1.6e-4 E over 10 s at h = 1 ms). The symmetric step cancels that term; the drift test checks
both the order and the cancellation.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from plant_cases import variant

from flexjoint_sim.plant import Plant
from flexjoint_sim.state import PlantState

T = 10.0
U0 = np.zeros(2)


def free_plant(h: float = 1e-3, theta_mj: float = 0.5, **arm: object) -> Plant:
    plant = variant(gravity=0.0, constraints=(), h=h, **arm)
    if theta_mj != 0.5:
        integ = dataclasses.replace(plant.integrator, theta_mj=theta_mj)
        plant = Plant(plant.model, plant.constraints, integ)
    return plant


def start(spring: bool = False) -> PlantState:
    """Links and motors spinning together (or with a loaded spring): E ≈ 1.2 J."""
    q = np.array([0.3, 1.0])
    dq = np.array([1.5, -1.0])
    theta = q + (np.array([0.004, -0.003]) if spring else 0.0)
    return PlantState(0.0, q, dq, theta, dq.copy())


def defect_density(plant: Plant, s: PlantState) -> float:
    """ε of (**): the explicit variant's leading-order energy error per step, h² ε."""
    model = plant.model
    q, v = s.q, s.dq
    C = model.C(q, v)
    a = np.linalg.solve(model.M(q), -C @ v - model.K @ (q - s.theta))
    ddM = model.M_jet(q, v, np.zeros(2))[2]
    return float(
        -0.5 * a @ C @ v + a @ model.dM(q, v) @ v + 0.25 * v @ model.dM(q, a) @ v
        + 0.25 * v @ ddM @ v
    )  # fmt: skip


def run(plant: Plant, state: PlantState, steps: int) -> tuple[list[PlantState], np.ndarray]:
    states = [state]
    for _ in range(steps):
        states.append(plant.step(states[-1], U0).state)
    return states, np.array([plant.energy(s) for s in states])


@pytest.mark.parametrize("fast", [True, False], ids=["kernel", "generic"])
def test_energy_balance_of_one_step_is_the_rigid_body_defect(fast: bool) -> None:
    """(*) holds to round-off: the implicit spring and the motors contribute exactly nothing."""
    plant = free_plant()
    if not fast:
        plant = Plant(plant.model, plant.constraints, plant.integrator, fast=False)
    model, h = plant.model, plant.h
    s = start(spring=True)
    for _ in range(200):
        n = plant.step(s, U0).state
        v, vp = s.dq, n.dq
        vbar = 0.5 * (v + vp)
        M_star = model.M(s.q + 0.5 * (n.q - s.q))
        f = model.C(s.q, v) @ v + 0.5 * (model.C(n.q, vp) @ vp - model.C(s.q, v) @ v)
        rigid = (
            -h * vbar @ f
            + 0.5 * vp @ (model.M(n.q) - M_star) @ vp
            - 0.5 * v @ (model.M(s.q) - M_star) @ v
        )
        dE = plant.energy(n) - plant.energy(s)
        # both sides are differences of O(1 J) quantities: round-off ~ 10 u E; the fixed point
        # stops within 8u‖q‖ of (q⁺, v⁺), which moves f̃ and M* by less than that
        assert abs(dE - rigid) <= 1e-14 * plant.energy(s)
        s = n


def test_spring_alone_conserves_energy_when_M_is_constant() -> None:
    """Centre of mass of link 2 on the elbow axis: a = m2 l1 c2 = 0, so M is constant, C = 0
    and, without gravity, the model is linear: the trapezoidal rule conserves E exactly.
    Round-off of ~u E per step over N = 1e4 steps gives ≤ 1e4 · 10 u ≈ 2e-11; 1e-10 allows
    for it."""
    plant = free_plant(link_com=(0.25, 0.0))
    assert plant.model.a == 0.0
    _, E = run(plant, start(spring=True), round(T / plant.h))
    assert np.abs(E - E[0]).max() <= 1e-10 * E[0]


@pytest.mark.parametrize("theta_mj", [0.6, 1.0])
def test_theta_above_half_dissipates_spring_energy(theta_mj: float) -> None:
    """θ > ½ damps the implicit spring numerically: with constant M, E never increases."""
    plant = free_plant(theta_mj=theta_mj, link_com=(0.25, 0.0))
    _, E = run(plant, start(spring=True), 2000)
    assert np.all(np.diff(E) <= 1e-14 * E[0])
    assert E[-1] < 0.999 * E[0]


def test_energy_drift_second_order() -> None:
    """Paper arm, no gravity, 10 s: measured drift −1.5e-8 E at h = 1 ms, −3.8e-9 E at
    0.5 ms (the explicit variant: 1.6e-4 and 7.9e-5)."""
    drift, spread, first_order = {}, {}, {}
    for h in (1e-3, 5e-4):
        plant = free_plant(h=h)
        states, E = run(plant, start(), round(T / h))
        drift[h] = (E[-1] - E[0]) / E[0]
        spread[h] = np.abs(E - E[0]).max() / E[0]
        eps = np.array([defect_density(plant, s) for s in states[:-1]])
        first_order[h] = h * h * eps.sum() / E[0]  # h ∫ ε dt of (**)
        # the O(h) drift of the explicit variant is cancelled, not merely reduced
        assert abs(drift[h]) <= 1e-3 * abs(first_order[h]), h
    # second order: halving h divides the drift, and the largest excursion, by 4 (the O(h⁴)
    # term shifts the ratio by O(h²))
    assert 3.6 <= drift[1e-3] / drift[5e-4] <= 4.4, drift
    assert 3.6 <= spread[1e-3] / spread[5e-4] <= 4.4, spread
    # the drift is real, not round-off (1e4 steps of ~10 u E: 2e-11 E): the test can fail
    assert abs(drift[1e-3]) > 1e-10
