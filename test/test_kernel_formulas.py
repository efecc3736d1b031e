"""The two-link M, C, G that the compiled control law writes out by hand equal the one source,
:class:`flexjoint_common.model.TwoLinkArm`, on random states.

:mod:`flexjoint_control.law.law_two_link` repeats the formulas in plain floats for speed: U_r of
(5) on the desired motion itself is C(q, q̇) q̇ + G(q), and the kernel returns the M it used. (The
plant's step kernel, :mod:`flexjoint_sim.step_two_link`, is held to the generic Moreau–Jean step,
which calls model.M, C and G, on random states by test_kernel_equivalence.py.) The interpreted
function (``py_func``) is called: the same source as the compiled one, whose bits
test_controller_kernel.py ties to it.
"""

from __future__ import annotations

import numpy as np

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_control.config import load_control_config
from flexjoint_control.law import law_two_link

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
