"""The closed-form two-link model (flexjoint_common.model) against its defining properties.

Finite differences use test/fd.py; the step and tolerance choice is documented there (ε = 1e-5:
truncation ≤ 1e-8 and round-off ≤ 1e-10 relative, below the 1e-5 jet and 1e-7 first-derivative
tolerances).
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fd import (
    PolynomialMotion,
    assert_fd_close,
    central_difference,
    directional_fd,
    jacobian_fd,
    relative_error,
)

from flexjoint_common import jit, model
from flexjoint_common.config import default_config_path
from flexjoint_common.model import TwoLinkArm, ik_jet, ik_jet_generic
from flexjoint_sim.config import load_sim_config

RNG_SEED = 20240611
EPS_JET = 1e-5  # jets: truncation ≤ 1e-8 (measured 1e-6 at ε = 1e-4), round-off ≤ 1e-10
RTOL_JET = 1e-5
EPS_FIRST = 1e-5  # first derivatives: truncation ~1e-10, round-off ~1e-11
RTOL_FIRST = 1e-7


@pytest.fixture(scope="module")
def arm() -> TwoLinkArm:
    return TwoLinkArm(load_sim_config(default_config_path()).arm)


def random_states(n: int, seed: int = RNG_SEED) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-math.pi, math.pi, 2), rng.uniform(-3.0, 3.0, 2)) for _ in range(n)]


def motion(seed: int) -> PolynomialMotion:
    """A smooth joint motion with velocities of order 1 rad/s near t = 0.3 s."""
    rng = np.random.default_rng(seed)
    coeffs = rng.uniform(-1.0, 1.0, (6, 2))
    coeffs[0] = rng.uniform(-2.5, 2.5, 2)
    return PolynomialMotion(coeffs)


def test_inertia_matrix_symmetric_positive_definite(arm: TwoLinkArm) -> None:
    for q, _ in random_states(200):
        M = arm.M(q)
        assert np.array_equal(M, M.T)
        # M = alpha + 2a cos q2 ... has det = (alpha beta - beta^2) - a^2 cos^2 q2 > 0
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_property1_Mdot_minus_2C_skew(arm: TwoLinkArm) -> None:
    for q, dq in random_states(200):
        N = arm.dM(q, dq) - 2.0 * arm.C(q, dq)
        # exact identity in closed form: only round-off of O(u ‖Ṁ‖) may remain
        scale = np.abs(arm.dM(q, dq)).max() + np.abs(arm.C(q, dq)).max()
        assert np.abs(N + N.T).max() <= 1e-14 * max(scale, 1.0)


def test_Mdot_is_derivative_of_M_along_dq(arm: TwoLinkArm) -> None:
    for q, dq in random_states(50):
        fd = directional_fd(arm.M, q, dq, EPS_FIRST)
        assert_fd_close(arm.dM(q, dq), fd, RTOL_FIRST, "Ṁ")


def test_euler_lagrange_equations(arm: TwoLinkArm) -> None:
    """M q̈ + C q̇ + G is d/dt ∂L/∂q̇ − ∂L/∂q for L = ½ q̇ᵀM q̇ − U_g.

    d/dt(M q̇) − ∂/∂q(½ q̇ᵀM q̇) + ∇U_g = M q̈ + [Ṁ q̇ − ½ ∇_q(q̇ᵀM q̇)] + ∇U_g, so the identity is
    C q̇ = Ṁ q̇ − ½ ∇_q(q̇ᵀM q̇) and G = ∇U_g, both with derivatives taken by finite differences
    of M and U_g only.
    """
    for q, dq in random_states(50):
        dM_fd = directional_fd(arm.M, q, dq, EPS_FIRST)
        grad_T = jacobian_fd(lambda x, dq=dq: dq @ arm.M(x) @ dq, q, EPS_FIRST)
        assert_fd_close(arm.C(q, dq) @ dq, dM_fd @ dq - 0.5 * grad_T, RTOL_FIRST, "C q̇")
        assert_fd_close(arm.G(q), jacobian_fd(arm.potential, q, EPS_FIRST), RTOL_FIRST, "G")


def test_gravity_zero_when_gravity_off() -> None:
    params = load_sim_config(default_config_path()).arm
    arm0 = TwoLinkArm(dataclasses.replace(params, gravity=0.0))
    for q, _ in random_states(10):
        assert np.all(arm0.G(q) == 0.0) and arm0.potential(q) == 0.0


def test_tip_jacobian_and_its_derivative(arm: TwoLinkArm) -> None:
    for q, dq in random_states(50):
        assert_fd_close(arm.jac_tip(q), jacobian_fd(arm.tip, q, EPS_FIRST), RTOL_FIRST, "J_tip")
        djac = directional_fd(arm.jac_tip, q, dq, EPS_FIRST)
        assert_fd_close(arm.djac_tip(q, dq), djac, RTOL_FIRST, "J̇_tip")


@pytest.mark.parametrize("seed", range(5))
def test_M_C_G_jets_along_smooth_motion(arm: TwoLinkArm, seed: int) -> None:
    qt = motion(seed)

    def jets(t: float) -> tuple:
        q, dq, ddq, d3q = qt.jet(t, 3)
        return arm.M_jet(q, dq, ddq), arm.C_jet(q, dq, ddq, d3q), arm.G_jet(q, dq, ddq)

    for t in (0.0, 0.3, 0.7):
        (M, dM, ddM), (C, dC, ddC), (G, dG, ddG) = jets(t)
        q, dq = qt.jet(t, 1)
        # the zeroth order is the plain function (same formula: equal up to round-off)
        assert relative_error(M, arm.M(q)) <= 1e-15 and relative_error(C, arm.C(q, dq)) <= 1e-15
        assert relative_error(G, arm.G(q)) <= 1e-15
        for k, (name, exact) in enumerate(
            (("Ṁ", dM), ("M̈", ddM), ("Ċ", dC), ("C̈", ddC), ("Ġ", dG), ("G̈", ddG))
        ):
            group, order = divmod(k, 2)

            def lower(s: float, group: int = group, order: int = order) -> np.ndarray:
                return jets(s)[group][order]  # the jet entry one order below

            assert_fd_close(exact, central_difference(lower, t, EPS_JET), RTOL_JET, name)


@pytest.mark.parametrize("seed", range(5))
def test_tip_taylor_along_smooth_motion(arm: TwoLinkArm, seed: int) -> None:
    qt = motion(seed)
    r = 4
    for t in (0.0, 0.4):
        pc = arm.tip_taylor(qt.taylor(t, r))
        assert pc.shape == (r + 1, 2)
        assert_fd_close(pc[0], arm.tip(qt.derivative(t, 0)), 1e-15, "p")
        for k in range(1, r + 1):
            # k! p_k(t) is d/dt of (k−1)! p_{k−1}(t): differentiate the same function
            def lower(s: float, k: int = k) -> np.ndarray:
                return arm.tip_taylor(qt.taylor(s, r))[k - 1] * math.factorial(k - 1)

            fd = central_difference(lower, t, EPS_JET)
            assert_fd_close(pc[k] * math.factorial(k), fd, RTOL_JET, f"p^({k})")


@pytest.mark.parametrize("solver", [ik_jet, ik_jet_generic], ids=["ik_jet", "ik_jet_generic"])
@pytest.mark.parametrize("seed", range(5))
def test_ik_jet_along_smooth_task_motion(arm: TwoLinkArm, seed: int, solver) -> None:
    rng = np.random.default_rng(100 + seed)
    coeffs = rng.uniform(-0.2, 0.2, (6, 2))
    coeffs[0] = [0.55, 0.25]  # well inside the workspace, away from the singular q₂ = 0
    pt = PolynomialMotion(coeffs)
    r = 4
    for t in (0.0, 0.3):
        qj = solver(arm, pt.jet(t, r), elbow=-1.0)
        assert qj.shape == (r + 1, 2)
        assert qj[0, 1] < 0.0
        assert_fd_close(arm.tip(qj[0]), pt.derivative(t, 0), 1e-13, "tip(q)")
        for k in range(1, r + 1):

            def lower(s: float, k: int = k) -> np.ndarray:
                return solver(arm, pt.jet(s, r), elbow=-1.0)[k - 1]

            assert_fd_close(qj[k], central_difference(lower, t, EPS_JET), RTOL_JET, f"q^({k})")


def test_ik_inverts_tip_on_both_elbow_branches(arm: TwoLinkArm) -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(200):
        q = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 3.0)])
        for elbow in (1.0, -1.0):
            qe = q * np.array([1.0, elbow])
            q_ik = arm.ik(arm.tip(qe), elbow=elbow)
            wrapped = (q_ik - qe + math.pi) % (2 * math.pi) - math.pi
            # acos loses digits near |cos q₂| = 1 (error ~ u / sin q₂); q₂ ≥ 0.1 keeps it ≤ 1e-14
            assert np.abs(wrapped).max() <= 1e-9, (qe, q_ik)
            assert relative_error(arm.tip(q_ik), arm.tip(qe)) <= 1e-13


@pytest.mark.parametrize(
    ("lengths", "target"),
    [
        ((0.5, 0.5), (1.2, 0.0)),  # beyond l1 + l2
        ((0.5, 0.5), (0.6, 0.9)),  # |p| = 1.08 m
        ((0.6, 0.3), (0.1, 0.1)),  # inside the hole |p| < l1 − l2
        ((0.5, 0.5), (float("nan"), 0.1)),  # not a point: named as such
    ],
)
def test_ik_unreachable_target_raises_clear_error(lengths: tuple, target: tuple) -> None:
    params = load_sim_config(default_config_path()).arm
    arm = TwoLinkArm(dataclasses.replace(params, link_lengths=lengths, link_com=(0.1, 0.1)))
    reason = "not a finite point" if np.isnan(target).any() else "distance"
    with pytest.raises(ValueError, match=rf"tip target .* is unreachable: {reason}"):
        arm.ik(np.array(target), elbow=-1.0)


@pytest.mark.parametrize("seed", range(3))
def test_tip_jacobian_second_and_third_derivatives_along_motion(arm: TwoLinkArm, seed: int) -> None:
    qt = motion(seed)
    for t in (0.0, 0.4):
        q, dq, ddq, d3q = qt.jet(t, 3)

        def dd(s: float) -> np.ndarray:
            return arm.ddjac_tip(*qt.jet(s, 2))

        assert_fd_close(arm.d3jac_tip(q, dq, ddq, d3q), central_difference(dd, t, EPS_JET),
                        RTOL_JET, "J⃛_tip")


def _random_tip_jets(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    jets = []
    for i in range(n):
        pj = rng.normal(size=(1 + i % 5, 2)) * 0.3
        pj[0] = [0.2 + 0.9 * rng.random(), 0.6 * rng.random() - 0.1]  # some unreachable
        jets.append(pj)
    return jets


@pytest.mark.skipif(not jit.ENABLED, reason="numba not enabled (FLEXJOINT_JIT=0 or missing)")
def test_ik_jet_compiled_equals_interpreted(arm: TwoLinkArm) -> None:
    """The closed-form IK jet gives the same bits compiled and interpreted (one source)."""
    interpreted = model.ik_jet_two_link.py_func
    for pj in _random_tip_jets(2000, RNG_SEED):
        out = np.empty(pj.shape)
        rows = [[0.0, 0.0] for _ in range(len(pj))]
        status = model.ik_jet_two_link(arm.l1, arm.l2, -1.0, pj, out)
        assert interpreted(arm.l1, arm.l2, -1.0, pj.tolist(), rows) == status
        if status == 0:
            assert np.array_equal(out, np.array(rows)), pj


def test_ik_jet_fully_interpreted_process_gives_the_same_bits(arm: TwoLinkArm) -> None:
    """FLEXJOINT_JIT=0 in a fresh interpreter: the same joint jets (and errors), bit for bit."""
    script = (
        "import sys, numpy as np\n"
        "from test_model import _random_tip_jets, RNG_SEED\n"
        "from flexjoint_common import jit\n"
        "from flexjoint_common.config import default_config_path\n"
        "from flexjoint_common.model import TwoLinkArm\n"
        "from flexjoint_sim.config import load_sim_config\n"
        "assert not jit.ENABLED\n"
        "arm = TwoLinkArm(load_sim_config(default_config_path()).arm)\n"
        "for pj in _random_tip_jets(300, RNG_SEED + 1):\n"
        "    try:\n"
        "        print(' '.join(x.hex() for x in arm.ik_jet(pj, 1.0).ravel().tolist()))\n"
        "    except ValueError as exc:\n"
        "        print(exc)\n"
    )
    env = {**os.environ, "FLEXJOINT_JIT": "0", "PYTHONPATH": str(Path(__file__).parent)}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, check=True, timeout=120).stdout.splitlines()
    expected = []
    for pj in _random_tip_jets(300, RNG_SEED + 1):
        try:
            expected.append(" ".join(x.hex() for x in arm.ik_jet(pj, 1.0).ravel().tolist()))
        except ValueError as exc:
            expected.append(str(exc))
    assert out == expected
    assert sum("unreachable" in line for line in out) > 10  # both paths exercised
