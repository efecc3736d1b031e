"""The two-link M, C, G that the compiled kernels write out by hand equal the one source,
:class:`flexjoint_common.model.TwoLinkArm`, on random states.

The plant's step (:mod:`flexjoint_sim.step_two_link`) and the control law
(:mod:`flexjoint_control.law.law_two_link`) repeat the formulas in plain floats for speed; the
suite also checks each kernel against its generic path (test_kernel_equivalence.py,
test_controller_kernel.py), and here the formulas themselves: the braked, contact-free step is
v⁺ = (M + cK)⁻¹ (M v − h (C v + G + K e*)) with e* = q − θ + h* v (Moreau–Jean, θ held), so any
difference in M, C or G changes v⁺; and the law's kernel returns the M it used.
The interpreted functions (``py_func``) are called: the same source as the compiled ones,
whose bits test_jit.py and test_kernel_equivalence.py tie to them.
"""

from __future__ import annotations

import numpy as np
from plant_cases import variant

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import TwoLinkArm, build_model
from flexjoint_control.config import load_control_config
from flexjoint_control.law import law_two_link
from flexjoint_sim import step_interface

N = 300
RNG_SEED = 20261221


def _py(f):
    return getattr(f, "py_func", f)


def _random(rng: np.random.Generator):
    q = rng.uniform(-np.pi, np.pi, 2)
    v = rng.uniform(-3.0, 3.0, 2)
    theta = q + rng.uniform(-0.05, 0.05, 2)
    w = v + rng.uniform(-2.0, 2.0, 2)
    return q, v, theta, w


def test_the_plant_step_uses_the_model_M_C_G() -> None:
    plant = variant()
    model = plant.model
    assert isinstance(model, TwoLinkArm) and plant.kernel is not None
    consts, _ = plant.kernel.compiled_arguments
    c = np.asarray(consts, dtype=float)
    h, h_star = c[0], c[1]
    cK = np.array([[c[24], c[25]], [c[25], c[26]]])  # braked: S = M + cK
    step = _py(step_interface.step)
    no_planes = np.zeros((0, 4))
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(N):
        q, v, theta, w = _random(rng)
        out = step(*q, *v, *theta, *w, 0.0, 0.0, True, 0, consts, no_planes)
        M = model.M(q)
        e_star = q - theta + h_star * v
        y = M @ v - h * (model.C(q, v) @ v + model.G(q) + model.K @ e_star)
        v_plus = np.linalg.solve(M + cK, y)
        np.testing.assert_allclose(out[2:4], v_plus, rtol=1e-12, atol=1e-12)
        assert out[4:6] == tuple(theta) and out[6:8] == (0.0, 0.0)  # θ held, θ̇ = 0


def test_the_control_law_uses_the_model_M_C_G() -> None:
    """U_r of (5) on the desired motion itself (q̃ = 0, q̇ = q̇_d, q̈_d = 0) is C(q, q̇) q̇ + G(q),
    and the kernel returns the M (+ J for the rigid baseline) it used."""
    cc = load_control_config("config/paper.yaml")
    model = build_model(cc.arm)
    kernel = law_two_link.TwoLinkControlKernel(
        model, HalfPlaneSet.from_params(cc.constraints), cc.control
    )
    c, planes = (np.asarray(x, dtype=float).tolist() for x in kernel.compiled_arguments)
    terms = _py(law_two_link._terms)
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(N):
        q, v, theta, w = _random(rng)
        tau = model.K @ (theta - q)
        jet = [*q, *v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # (q_d, q̇_d, q̈_d, …) = (q, q̇, 0, …)
        for flexible, add in ((True, np.zeros((2, 2))), (False, model.J)):
            res = terms(c, planes, *q, *v, *tau, *theta, *w, jet, jet, law_two_link.CODE_FREE,
                        0, 0, 0, 0.0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, add[0, 0],
                        add[0, 1], add[1, 1], flexible, [0.0] * 8)  # fmt: skip
            assert res[0]
            M = model.M(q) + add
            np.testing.assert_allclose(res[11:14], (M[0, 0], M[0, 1], M[1, 1]), rtol=1e-15)
            if flexible:
                U_r = model.C(q, v) @ v + model.G(q)
                np.testing.assert_allclose(res[1:3], U_r, rtol=1e-12, atol=1e-12)
