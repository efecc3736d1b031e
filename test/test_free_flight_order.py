"""Free flight is second order: the plant against a DOP853 solution of the smooth eq. (1).

Away from the constraints the Moreau–Jean step of ``flexjoint_sim/moreau_jean.py`` is the
θ = ½ method with M at the midpoint and θ-weighted smooth forces, iterated to its fixed point:
a symmetric one-step method, so its global error is O(h²). Over the same 40 ms, halving h must
divide the state error by 4 (3.6–4.4: the next term is O(h²) relative). The explicit variant it
replaced (M, C, G at t_k) showed ratio 2: 3.1e-6 rad at h = 1 ms on the smooth case below,
3.7e-8 rad now.

Two motions, no constraint (the paper arm and gravity, U held constant):

- ``smooth``: the springs preloaded with the torque G(q) + C(q, q̇)q̇ that the motion needs
  and the motors moving with the links, so the fast spring modes (√(K/J) h ≈ 0.14) are
  hardly excited;
- ``excited``: the springs 2e-3 rad off that preload: the error is then dominated by the phase
  error of the trapezoidal spring, (ωh)²/12 per radian, also second order;

running and braked (θ held, the links on the springs). The reference error is bounded by a
second DOP853 solution at 100× looser tolerances: it must be below 1e-3 of the smallest error
measured, so that the ratios are the plant's.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from plant_cases import variant
from scipy.integrate import solve_ivp

from flexjoint_common.model import ArmModel
from flexjoint_sim.state import PlantState

T = 0.04  # [s]
STEPS = (1e-3, 5e-4, 2.5e-4)
#: the entries of (q, q̇, θ, θ̇) compared, running and braked (θ is held exactly when braked)
POS = {False: [0, 1, 4, 5], True: [0, 1]}
VEL = {False: [2, 3, 6, 7], True: [2, 3]}


def initial(model: ArmModel, excited: bool) -> tuple[PlantState, np.ndarray]:
    """The start state and the constant torque (module docstring)."""
    q, dq = np.array([1.5, -0.9]), np.array([1.0, -1.5])
    tau = model.G(q) + model.C(q, dq) @ dq
    theta = q + model.K_inv @ tau + (np.array([2e-3, -1e-3]) if excited else 0.0)
    return PlantState(0.0, q, dq, theta, dq.copy()), tau


def reference(model: ArmModel, s: PlantState, U: np.ndarray, brake: bool, tol: float):
    """(q, q̇, θ, θ̇) at T of the smooth eq. (1) by DOP853 (θ̇ = 0 and θ held when braked)."""

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        q, v, th, w = x[:2], x[2:4], x[4:6], x[6:]
        a = np.linalg.solve(model.M(q), -model.C(q, v) @ v - model.G(q) - model.K @ (q - th))
        b = np.zeros(2) if brake else np.linalg.solve(model.J, U - model.K @ (th - q))
        return np.concatenate([v, a, w, b])

    w0 = np.zeros(2) if brake else s.dtheta
    x0 = np.concatenate([s.q, s.dq, s.theta, w0])
    sol = solve_ivp(f, (0.0, T), x0, method="DOP853", rtol=tol, atol=tol)
    assert sol.success
    return sol.y[:, -1]


CASES = {  # id: (fast, brake, excited)
    "kernel": (True, False, False),
    "generic": (False, False, False),
    "kernel-braked": (True, True, False),
    "generic-braked": (False, True, False),
    "kernel-excited": (True, False, True),
    "generic-braked-excited": (False, True, True),
}


@pytest.mark.parametrize(("fast", "brake", "excited"), CASES.values(), ids=CASES.keys())
def test_free_flight_error_is_second_order(fast: bool, brake: bool, excited: bool) -> None:
    base = variant(constraints=(), fast=fast)
    s0, U = initial(base.model, excited)
    ref = reference(base.model, s0, U, brake, 1e-13)
    ref_error = np.abs(reference(base.model, s0, U, brake, 1e-11) - ref)
    pos, vel = {}, {}
    for h in STEPS:
        plant = variant(constraints=(), fast=fast, h=h)
        s = s0
        for _ in range(round(T / h)):
            r = plant.step(s, U, brake=brake)
            assert r.lcp.success  # the fixed point converged
            s = r.state
        err = np.abs(np.concatenate([s.q, s.dq, s.theta, s.dtheta]) - ref)
        pos[h], vel[h] = err[POS[brake]].max(), err[VEL[brake]].max()
        assert ref_error[POS[brake]].max() <= 1e-3 * pos[h]
        assert ref_error[VEL[brake]].max() <= 1e-3 * vel[h]
    for coarse, fine in itertools.pairwise(STEPS):
        assert 3.6 <= pos[coarse] / pos[fine] <= 4.4, pos
        assert 3.6 <= vel[coarse] / vel[fine] <= 4.4, vel
