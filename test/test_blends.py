"""C³ blends (NOTES 3): degree-7 Blend7, the approach (7)–(8) and the take-off (19) profiles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fd import assert_fd_close, central_difference
from numpy.polynomial import Chebyshev

from flexjoint_control.task.blends import Blend7, approach_blend, as_jet, takeoff_blend
from flexjoint_control.task.geometry import Circle, Polygon, crossing_time

# The paper's task (NOTES 1, Section 7): circle and the two constraints floor y ≥ 0, wall x ≤ 0.7.
CIRCLE = Circle(center=(0.7, 0.0), radius=0.5, period=10.0, phase0=math.pi / 2)
PHI = Polygon([[0.0, 1.0], [-1.0, 0.0]], [0.0, 0.7])
FLOOR, WALL = 0, 1
NU, NU_1 = 10.0, 0.1


def random_jets(seed: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(4, d)), rng.normal(size=(5, d))  # extra row of end jet is ignored


def assert_rows_are_derivatives(jet_fn, ts, h: float, rtol: float, what: str) -> None:
    """Row k of jet_fn(t) vs the central difference of row k − 1, norm-wise over the times ts."""
    J = np.array([jet_fn(t) for t in ts])  # (nt, r+1, d)
    FD = np.array([central_difference(lambda s: jet_fn(s)[:-1], t, h) for t in ts])
    for k in range(1, J.shape[1]):
        assert_fd_close(FD[:, k - 1], J[:, k], rtol, f"{what}, row {k}")


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("T", [0.01, 0.7, 5.0])
def test_notes3_blend7_end_conditions(d: int, T: float) -> None:
    start, end = random_jets(d + int(100 * T), d)
    b = Blend7(2.0, 2.0 + T, start, end)
    for t, want in ((2.0, start), (2.0 + T, end[:4])):
        # entrywise relative 1e-12 (each end is the anchor of one expansion: a few ulp)
        np.testing.assert_allclose(b.jet(t)[:4], want, rtol=1e-12, atol=0)


@pytest.mark.parametrize("T", [0.05, 0.7, 5.0])
def test_notes3_blend7_is_one_degree7_polynomial_matching_both_jets(T: float) -> None:
    # Independent of Blend7's internals: a Chebyshev least-squares fit of degree 7 to positions
    # sampled on [t0, t1] must reproduce the samples to rounding (one polynomial of degree ≤ 7,
    # no switch between expansions) and its derivatives must be the prescribed end jets.
    start, end = random_jets(7, 2)
    t0, t1 = 1.0, 1.0 + T
    b = Blend7(t0, t1, start, end)
    ts = np.linspace(t0, t1, 41)
    for col in range(2):
        ys = np.array([b.jet(t, order=0)[0, col] for t in ts])
        fit = Chebyshev.fit(ts, ys, 7, domain=[t0, t1])
        # residual: rounding of ys (1e-16 × value scale ~1e2 for random jets) × cond of the fit
        assert np.max(np.abs(fit(ts) - ys)) < 1e-11 * max(1.0, np.abs(ys).max())
        for k in range(4):
            dk = fit.deriv(k) if k else fit
            for t, want in ((t0, start[k, col]), (t1, end[k, col])):
                # Markov's inequality: the k-th derivative of a degree-7 fit amplifies the fit's
                # error ~1e-13 by up to (2·49/T)^k; 1e-6 relative covers k = 3 with margin
                tol = 1e-6 * max(1.0, abs(want), np.abs(ys).max() / T**k)
                assert abs(dk(t) - want) < tol, (col, k, t)


@pytest.mark.parametrize("T", [0.05, 0.7, 5.0])
def test_notes3_blend7_jet_rows_are_derivatives(T: float) -> None:
    # Central differences with h = 1e-4·T: truncation h²/6·|p⁽ᵏ⁺³⁾| ≲ (1e-4·7)²/6 ≈ 1e-7 of the
    # row scale for a degree-7 polynomial on [0, T]; rounding 1e-16·|p⁽ᵏ⁻¹⁾|/h ≈ 1e-12. Points
    # keep 2h away from t0, t1 where p⁽⁴⁾ jumps; they include the midpoint and both outsides
    # (Taylor continuation).
    start, end = random_jets(3, 2)
    t0, t1 = -0.3, -0.3 + T
    b = Blend7(t0, t1, start, end)
    h = 1e-4 * T
    ts = np.concatenate(
        [np.linspace(t0 + 3 * h, t1 - 3 * h, 37), [t0 + 0.5 * T], [t0 - 0.3 * T, t1 + 0.4 * T]]
    )
    assert_rows_are_derivatives(lambda t: b.jet(t, order=4), ts, h, 1e-5, f"Blend7 T={T}")


def test_notes3_blend7_continuation_is_c3_and_only_d4q_jumps() -> None:
    start, end = random_jets(11, 2)
    b = Blend7(0.0, 0.8, start, end)
    delta = 1e-9
    for t in (0.0, 0.8):
        left, right = b.jet(t - delta), b.jet(t + delta)
        # rows 0..3 are C⁰ across t: the difference is ≤ 2δ·|next row| (~1e-7) plus rounding
        bound = 2 * delta * (np.abs(b.jet(t, order=5)[1:5]).max(axis=1) + 1.0)
        assert np.all(np.abs(right[:4] - left[:4]).max(axis=1) <= bound)
        # the fourth derivative jumps (cubic continuation outside): the C³ test above is sharp
        assert np.abs(right[4] - left[4]).max() > 1e-3
    # beyond t1 the continuation is the end jet's cubic Taylor polynomial
    dt = 0.37
    want = end[0] + end[1] * dt + end[2] * dt**2 / 2 + end[3] * dt**3 / 6
    np.testing.assert_allclose(b.jet(0.8 + dt)[0], want, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(b.jet(0.8 + dt)[4], 0.0)


def test_blend7_order_argument() -> None:
    start, end = random_jets(5, 2)
    b = Blend7(0.0, 1.0, start, end)
    assert b.jet(0.3, order=0).shape == (1, 2)
    J9 = b.jet(0.3, order=9)
    assert J9.shape == (10, 2)
    np.testing.assert_array_equal(J9[:5], b.jet(0.3))
    np.testing.assert_array_equal(J9[8:], 0.0)  # degree 7
    assert np.abs(J9[7]).min() > 0.0


def test_notes4_eq7_approach_blend_chained_with_the_nominal_circle() -> None:
    # τ₀ by (10): the nominal's floor gap falls to ν₁ (first quarter after the upper-left one)
    def gap_floor(t: float) -> float:
        return CIRCLE.jet(t, order=0)[0, 1]

    tau_0 = crossing_time(gap_floor, 0.0, 10.0, NU_1, direction=-1)
    assert tau_0 is not None
    tau_1 = tau_0 + 0.4
    V_tau_0 = 2e-5
    target = -NU * math.sqrt(V_tau_0)  # exponent ½ (NOTES 2)

    def nominal(t: float) -> np.ndarray:
        return PHI.gap_jet(CIRCLE.jet(t))[:, [FLOOR]]

    b = approach_blend(tau_0, tau_1, nominal(tau_0), target)
    # starts from the nominal's jet (NOTES 4), ends at rest at the target (7)
    np.testing.assert_allclose(b.jet(tau_0)[:4], nominal(tau_0)[:4], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(b.jet(tau_1)[:4, 0], [target, 0, 0, 0], rtol=1e-12, atol=1e-13)
    # piecewise q_d: nominal before τ₀, blend after; rows 0..3 continuous at τ₀ (≤ 2δ·|next|)
    delta = 1e-9
    jump = np.abs(b.jet(tau_0 + delta) - nominal(tau_0 - delta))[:, 0]
    assert np.all(jump[:4] <= 2 * delta * (np.abs(b.jet(tau_0, order=5)[1:5, 0]) + 1.0))
    # (7)'s second branch: held at the target with zero derivatives after τ₁, exactly
    for t in (tau_1 + 1e-6, tau_1 + 3.0):
        np.testing.assert_array_equal(b.jet(t)[:, 0], [target, 0.0, 0.0, 0.0, 0.0])


def test_notes10_eq19_takeoff_blend_from_the_wall() -> None:
    # take-off from the wall when the nominal re-enters Φ (its wall gap crosses 0 upwards)
    def gap_wall(t: float) -> float:
        return PHI.gap_jet(CIRCLE.jet(t, order=0))[0, WALL]

    t_d = crossing_time(gap_wall, 5.0, 15.0, 0.0, direction=+1)
    assert t_d is not None
    eps, a = 0.1, 2.0

    def nominal(t: float) -> np.ndarray:
        return PHI.gap_jet(CIRCLE.jet(t))[:, [WALL]]

    b = takeoff_blend(t_d, eps, nominal(t_d + eps), a)
    J = b.jet(t_d)[:, 0]
    np.testing.assert_array_equal(J[:2], 0.0)  # q_h*(t_d) = 0, q̇_h*(t_d) = 0
    assert J[2] == pytest.approx(a, rel=1e-14)  # q̈_h*(t_d⁺) = a
    assert abs(J[3]) <= 1e-14 * a / eps  # zero initial jerk (the chosen free condition)
    # C³ into the nominal at t_d + ε
    np.testing.assert_allclose(b.jet(t_d + eps)[:4], nominal(t_d + eps)[:4], rtol=1e-12, atol=1e-14)
    # these numbers leave the wall without re-entering it
    ts = np.linspace(t_d, t_d + eps, 501)
    assert min(b.jet(t, order=0)[0, 0] for t in ts) >= 0.0
    # and the profile's jet rows are derivatives (as in test_notes3_blend7_jet_rows...)
    h = 1e-4 * eps
    assert_rows_are_derivatives(b.jet, ts[5:-5], h, 1e-5, "take-off")


def test_takeoff_blend_vector_acceleration() -> None:
    end = np.array([[0.1, 0.2], [0.3, 0.1], [0.0, -0.1], [0.05, 0.0]])
    b = takeoff_blend(1.0, 0.2, end, [1.0, 3.0])
    np.testing.assert_allclose(b.jet(1.0)[2], [1.0, 3.0], rtol=1e-14)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((1.0, 1.0, np.zeros((4, 2)), np.zeros((4, 2))), "t1 > t0"),
        ((1.0, 0.5, np.zeros((4, 2)), np.zeros((4, 2))), "t1 > t0"),
        ((0.0, math.nan, np.zeros((4, 2)), np.zeros((4, 2))), "finite"),
        ((0.0, 1.0, np.zeros(4), np.zeros((4, 1))), "2-D"),
        ((0.0, 1.0, np.zeros((3, 2)), np.zeros((4, 2))), "at least 4 rows"),
        ((0.0, 1.0, np.zeros((4, 2)), np.zeros((4, 3))), "coordinate"),
        ((0.0, 1.0, np.zeros((4, 0)), np.zeros((4, 0))), "column"),
        ((0.0, 1.0, np.full((4, 1), np.inf), np.zeros((4, 1))), "finite"),
        ((0.0, 1.0, [["a"] * 2] * 4, np.zeros((4, 2))), "numeric"),
    ],
)
def test_blend7_bad_input(args, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Blend7(*args)


def test_blend_helpers_bad_input() -> None:
    end = np.zeros((4, 1))
    for a in (0.0, -1.0):
        with pytest.raises(ValueError, match="a must be > 0"):
            takeoff_blend(0.0, 0.1, end, a)
    with pytest.raises(ValueError, match="a must be > 0"):
        takeoff_blend(0.0, 0.1, np.zeros((4, 2)), [1.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        takeoff_blend(0.0, 0.1, end, [1.0, 2.0])
    for eps in (0.0, -0.1):
        with pytest.raises(ValueError, match="eps must be > 0"):
            takeoff_blend(0.0, eps, end, 1.0)
    with pytest.raises(ValueError, match="t1 > t0"):
        approach_blend(1.0, 1.0, end, -0.1)
    with pytest.raises(ValueError, match="target"):
        approach_blend(0.0, 1.0, np.zeros((4, 2)), [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="target"):
        approach_blend(0.0, 1.0, end, math.nan)
    b = Blend7(0.0, 1.0, end, end)
    with pytest.raises(ValueError, match="order"):
        b.jet(0.5, order=-1)
    with pytest.raises(ValueError, match="finite"):
        b.jet(math.nan)
    with pytest.raises(ValueError, match="p_jet"):
        as_jet(np.zeros((4, 3)), "p_jet", d=2)
