"""Nominal circle (NOTES 1), projection on Φ (Section 3.2 (ii)), event times ((10), re-entry)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from fd import assert_fd_close, central_difference

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_control.task.geometry import Circle, Polygon, crossing_time, project

# NOTES 1: radius 0.5 m, centre (0.7, 0), period 10 s, counter-clockwise from (0.7, 0.5).
CIRCLE = Circle(center=(0.7, 0.0), radius=0.5, period=10.0, phase0=math.pi / 2)
OMEGA = 2 * math.pi / 10.0
# Section 7: Φ = {y ≥ 0, 0.7 − x ≥ 0}, in the configuration's order (floor, wall)
CONSTRAINTS = HalfPlaneSet(
    names=("floor", "wall"),
    normals=np.array([[0.0, 1.0], [-1.0, 0.0]]),
    offsets=np.array([0.0, 0.7]),
    restitution=np.zeros(2),
)
FLOOR, WALL = 0, 1
PHI = Polygon.of(CONSTRAINTS)


def assert_rows_are_derivatives(jet_fn, ts, h: float, rtol: float, what: str) -> None:
    """Row k of jet_fn(t) vs the central difference of row k − 1, norm-wise over the times ts."""
    J = np.array([jet_fn(t) for t in ts])  # (nt, r+1, d)
    FD = np.array([central_difference(lambda s: jet_fn(s)[:-1], t, h) for t in ts])
    for k in range(1, J.shape[1]):
        assert_fd_close(FD[:, k - 1], J[:, k], rtol, f"{what}, row {k}")


def quarter_times(quarter: int, n: int = 25) -> np.ndarray:
    """Times strictly inside quarter 0..3 of the first period (ωt ∈ (qπ/2, (q+1)π/2))."""
    margin = 0.02  # rad, away from the quarter ends where the piece changes
    return np.linspace(quarter * math.pi / 2 + margin, (quarter + 1) * math.pi / 2 - margin, n) / (
        OMEGA
    )


# -- circle ---------------------------------------------------------------------------------


@pytest.mark.parametrize("ccw", [True, False])
def test_circle_jet_rows_are_derivatives(ccw: bool) -> None:
    c = Circle(center=(-0.2, 1.3), radius=0.8, period=3.0, phase0=0.4, ccw=ccw)
    # h = 1e-4 s: truncation h²/6·rω⁵/(rω⁴)... ≈ (hω)²/6 ≈ 7e-9 relative (ω = 2.1 rad/s);
    # rounding 1e-16·|p|/h ≈ 1e-12 relative to the row scale rω^k.
    ts = np.linspace(-1.0, 4.0, 31)
    assert_rows_are_derivatives(lambda t: c.jet(t, order=5), ts, 1e-4, 1e-5, f"circle ccw={ccw}")
    # the analytic rows: constant radius and speed, acceleration −ω²(p − c)
    for t in np.linspace(0.0, 3.0, 7):
        J = c.jet(t)
        r = J[0] - np.array([-0.2, 1.3])
        assert np.hypot(*r) == pytest.approx(0.8, rel=1e-14)
        assert np.hypot(*J[1]) == pytest.approx(0.8 * 2 * math.pi / 3.0, rel=1e-14)
        np.testing.assert_allclose(J[2], -((2 * math.pi / 3.0) ** 2) * r, rtol=1e-13, atol=1e-15)
        assert np.sign(r[0] * J[1, 1] - r[1] * J[1, 0]) == (1 if ccw else -1)


def test_notes1_paper_circle_start_point_and_direction() -> None:
    J = CIRCLE.jet(0.0)
    np.testing.assert_allclose(J[0], [0.7, 0.5], rtol=0, atol=1e-15)
    # counter-clockwise from the top: moving towards −x at speed rω
    np.testing.assert_allclose(J[1], [-0.5 * OMEGA, 0.0], rtol=0, atol=1e-15)
    # a quarter later at the left-most point, half a period later at the bottom
    np.testing.assert_allclose(CIRCLE.jet(2.5, order=0)[0], [0.2, 0.0], atol=1e-15)
    np.testing.assert_allclose(CIRCLE.jet(5.0, order=0)[0], [0.7, -0.5], atol=1e-15)
    np.testing.assert_allclose(CIRCLE.jet(10.0)[:2], J[:2], atol=1e-14)  # period 10 s
    assert CIRCLE.omega == pytest.approx(OMEGA, rel=1e-15)


def test_circle_bad_input() -> None:
    for kwargs, match in (
        ({"radius": 0.0}, "radius"),
        ({"radius": -1.0}, "radius"),
        ({"period": 0.0}, "period"),
        ({"center": (0.0, 0.0, 1.0)}, "center"),
        ({"center": (0.0, math.nan)}, "center"),
        ({"phase0": math.inf}, "phase0"),
    ):
        args = {"center": (0.7, 0.0), "radius": 0.5, "period": 10.0, "phase0": 0.0} | kwargs
        with pytest.raises(ValueError, match=match):
            Circle(**args)
    with pytest.raises(ValueError, match="order"):
        CIRCLE.jet(0.0, order=-1)


# -- projection on Φ ------------------------------------------------------------------------


def test_section7_projection_of_the_paper_circle_over_a_period() -> None:
    # upper-left quarter: inside Φ, the jet unchanged, no active constraint
    for t in quarter_times(0):
        J = CIRCLE.jet(t)
        P, active = PHI.project(J)
        assert active == ()
        np.testing.assert_array_equal(P, J)
    # lower-left: onto the floor y = 0, x and its derivatives kept, y-rows 0
    for t in quarter_times(1):
        J = CIRCLE.jet(t)
        P, active = project(J, CONSTRAINTS)
        assert active == (FLOOR,)
        np.testing.assert_allclose(P[:, 0], J[:, 0], rtol=1e-15, atol=0)
        np.testing.assert_array_equal(P[:, 1], 0.0)
    # lower-right: onto the corner (0.7, 0), at rest
    for t in quarter_times(2):
        P, active = project(CIRCLE.jet(t), CONSTRAINTS.normals, CONSTRAINTS.offsets)
        assert active == (FLOOR, WALL)
        np.testing.assert_array_equal(P, [[0.7, 0.0], [0, 0], [0, 0], [0, 0], [0, 0]])
    # upper-right: onto the wall x = 0.7, y and its derivatives kept
    for t in quarter_times(3):
        J = CIRCLE.jet(t)
        P, active = PHI.project(J)
        assert active == (WALL,)
        np.testing.assert_array_equal(P[:, 0], [0.7, 0, 0, 0, 0])
        np.testing.assert_allclose(P[:, 1], J[:, 1], rtol=1e-15, atol=0)


@pytest.mark.parametrize("quarter", [1, 3])
def test_projected_jet_rows_are_derivatives_of_projected_positions(quarter: int) -> None:
    # FD of project(q^nc(t ± h)) rows against the projected rows on the floor and the wall; the
    # projection is affine there, so the error is that of the circle's FD (≈ (hω)²/6 ≈ 7e-10
    # relative for h = 1e-4 s); sampled points stay 0.02 rad ≫ hω inside the quarter.
    def projected(t: float) -> np.ndarray:
        return PHI.project(CIRCLE.jet(t))[0]

    assert_rows_are_derivatives(projected, quarter_times(quarter), 1e-4, 1e-5, "projected")


def test_projection_of_a_tilted_face_projects_the_derivatives() -> None:
    n = np.array([math.cos(0.3), math.sin(0.3)])
    poly = Polygon([n], [-0.2])
    J = np.array([[-1.0, 0.5], [0.3, -0.7], [1.1, 0.2]])
    P, active = poly.project(J)
    assert active == (0,)
    assert n @ P[0] - 0.2 == pytest.approx(0.0, abs=1e-15)  # on the line
    np.testing.assert_allclose(P[1:] @ n, 0.0, atol=1e-15)  # derivatives along the line
    np.testing.assert_allclose(P[1:], J[1:] - np.outer(J[1:] @ n, n), rtol=1e-14, atol=1e-15)


def brute_force_projection(N: np.ndarray, o: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Closest admissible point among p, all face feet and all vertices (independent check)."""
    cands = [p] + [p - n * (n @ p + oi) for n, oi in zip(N, o, strict=True)]
    for i, j in itertools.combinations(range(len(o)), 2):
        A = np.array([N[i], N[j]])
        if abs(np.linalg.det(A)) > 1e-9:
            cands.append(np.linalg.solve(A, -np.array([o[i], o[j]])))
    feasible = [x for x in cands if np.all(N @ x + o >= -1e-12)]
    return min(feasible, key=lambda x: np.linalg.norm(x - p))


@pytest.mark.parametrize("m", [1, 2, 3, 5, 8])
def test_projection_is_the_euclidean_projection_on_random_polygons(m: int) -> None:
    rng = np.random.default_rng(m)
    for _ in range(20):
        # tangent lines of a circle of radius R around a random centre: Φ ∋ centre, convex
        angles = rng.uniform(0, 2 * math.pi, m)
        N = -np.column_stack([np.cos(angles), np.sin(angles)])
        centre, R = rng.normal(size=2), rng.uniform(0.2, 1.0)
        o = R - N @ centre
        poly = Polygon(N, o)
        for p in centre + 2.0 * rng.normal(size=(30, 2)):
            J = np.vstack([p, rng.normal(size=(3, 2))])
            P, active = poly.project(J)
            x = P[0]
            np.testing.assert_allclose(x, brute_force_projection(N, o, p), atol=1e-12)
            g = N @ x + o
            assert np.all(g >= -1e-12)
            assert active == tuple(np.flatnonzero(np.abs(g) <= 1e-12))
            # variational inequality (p − x)·(y − x) ≤ 0 for an admissible y: the centre
            assert (p - x) @ (centre - x) <= 1e-12
            if len(active) == 0:
                np.testing.assert_array_equal(P, J)
            elif len(active) == 1:
                n = N[active[0]]
                np.testing.assert_allclose(P[1:] @ n, 0.0, atol=1e-12)
            else:
                np.testing.assert_array_equal(P[1:], 0.0)


def test_projection_boundary_convention_takes_the_more_constrained_piece() -> None:
    J = np.array([[0.4, 0.0], [0.1, -0.2], [0.0, 0.3]])  # exactly on the floor, moving out
    P, active = PHI.project(J)
    assert active == (FLOOR,)
    np.testing.assert_array_equal(P, [[0.4, 0.0], [0.1, 0.0], [0.0, 0.0]])
    J = np.array([[0.7, -0.3], [0.1, 0.2]])  # on the ray where the floor foot is the corner
    P, active = PHI.project(J)
    assert active == (FLOOR, WALL)
    np.testing.assert_array_equal(P, [[0.7, 0.0], [0.0, 0.0]])
    J = np.array([[0.7 - 1e-13, 0.2], [0.1, 0.2]])  # inside, 1e-13 m from the wall
    P, active = PHI.project(J)
    assert active == (WALL,)  # within the default tol = 1e-12: tight, the wall's map
    np.testing.assert_array_equal(P, [[0.7, 0.2], [0.0, 0.2]])
    assert PHI.project(J, tol=1e-14)[1] == ()


def test_project_on_given_faces_and_gap_jet() -> None:
    J = CIRCLE.jet(1.0)  # inside Φ: project_on applies a phase's map regardless
    P = PHI.project_on(J, (FLOOR,))
    np.testing.assert_array_equal(P[:, 1], 0.0)
    np.testing.assert_array_equal(P[:, 0], J[:, 0])
    np.testing.assert_array_equal(PHI.project_on(J, ()), J)
    np.testing.assert_array_equal(PHI.project_on(J, (WALL, FLOOR))[0], [0.7, 0.0])
    G = PHI.gap_jet(J)
    np.testing.assert_allclose(G[0], [J[0, 1], 0.7 - J[0, 0]], rtol=1e-15)
    np.testing.assert_allclose(G[1:], np.column_stack([J[1:, 1], -J[1:, 0]]), rtol=1e-15)
    with pytest.raises(ValueError, match="out of range"):
        PHI.project_on(J, (2,))
    strip = Polygon([[0.0, 1.0], [0.0, -1.0]], [0.0, 1.0])  # 0 ≤ y ≤ 1
    with pytest.raises(ValueError, match="parallel"):
        strip.project_on(J, (0, 1))


def test_projection_bad_input() -> None:
    J = CIRCLE.jet(0.0)
    with pytest.raises(ValueError, match="unit"):
        project(J, [[0.0, 2.0]], [0.0])
    with pytest.raises(ValueError, match="offsets must have shape"):
        project(J, [[0.0, 1.0]], [0.0, 1.0])
    with pytest.raises(ValueError, match=r"shape \(m, 2\)"):
        project(J, [0.0, 1.0], [0.0])
    with pytest.raises(ValueError, match="offsets are required"):
        project(J, [[0.0, 1.0]])
    with pytest.raises(ValueError, match="omitted"):
        project(J, CONSTRAINTS, [0.0, 0.7])
    with pytest.raises(ValueError, match="p_jet"):
        PHI.project(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="p_jet"):
        PHI.project(np.array([0.7, 0.5]))
    with pytest.raises(ValueError, match="p_jet"):
        PHI.project(np.array([[math.nan, 0.5]]))
    with pytest.raises(ValueError, match="tol"):
        PHI.project(J, tol=-1.0)
    empty = Polygon([[0.0, 1.0], [0.0, -1.0]], [-1.0, 0.0])  # y ≥ 1 and y ≤ 0
    with pytest.raises(ValueError, match="empty"):
        empty.project(np.array([[0.0, 0.5]]))


# -- crossing times -------------------------------------------------------------------------


def _y(t: float) -> float:
    return CIRCLE.jet(t, order=0)[0, 1]


def _gap_wall(t: float) -> float:
    return PHI.gap_jet(CIRCLE.jet(t, order=0))[0, WALL]


@pytest.mark.parametrize(
    ("fn", "t_start", "level", "direction", "omega_t"),
    [
        # y = 0.5 cos ωt: τ₀ of (10) for the floor, y falls to ν₁ = 0.1
        (_y, 0.0, 0.1, -1, math.acos(0.2)),
        (_y, 0.0, 0.1, +1, 2 * math.pi - math.acos(0.2)),  # skips the downward crossing
        (_y, 0.0, 0.1, 0, math.acos(0.2)),
        (_y, 0.0, 0.0, -1, math.pi / 2),  # the nominal leaves Φ through the floor
        (_y, 0.0, 0.0, +1, 3 * math.pi / 2),  # ... and leaves the floor face
        # wall gap 0.5 sin ωt: the floor-projected nominal reaches ν₁ from the corner
        (_gap_wall, 0.0, 0.1, -1, math.pi - math.asin(0.2)),
        (_gap_wall, 5.0, 0.0, +1, 2 * math.pi),  # re-enters Φ: take-off from the wall
        (_gap_wall, 12.0, 0.1, -1, 3 * math.pi - math.asin(0.2)),  # next round
    ],
)
def test_crossing_times_of_the_paper_circle(fn, t_start, level, direction, omega_t) -> None:
    t = crossing_time(fn, t_start, t_start + 10.0, level, direction=direction)
    assert t is not None
    # brentq's xtol = 1e-12 s plus its rtol 4·eps·t ≈ 1e-14 s
    assert abs(t - omega_t / OMEGA) <= 1e-10


def test_crossing_time_edge_cases() -> None:
    assert crossing_time(_y, 0.0, 10.0, 0.6) is None  # above the circle
    assert crossing_time(_y, 0.0, 1.0, 0.1, direction=-1) is None  # too early
    # a start exactly on the level is not a crossing; a grid point exactly on it is returned
    assert crossing_time(lambda t: t, 1.0, 2.0, 1.0, direction=+1) is None
    assert crossing_time(lambda t: t, 1.0, 2.0, 1.5, direction=+1, step=0.5) == 1.5
    assert crossing_time(lambda t: -t, 1.0, 2.0, -1.25, direction=-1, step=0.5) == 1.25
    assert crossing_time(lambda t: t, 1.0, 1.0, 1.0) is None  # empty window
    # the result honours xtol regardless of the grid
    t = crossing_time(lambda t: t**3, -1.0, 1.0, 0.125, step=0.3)
    assert t == pytest.approx(0.5, abs=1e-12)


def test_crossing_time_bad_input() -> None:
    with pytest.raises(ValueError, match="t_end >= t_start"):
        crossing_time(_y, 2.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="step"):
        crossing_time(_y, 0.0, 1.0, 0.0, step=0.0)
    with pytest.raises(ValueError, match="direction"):
        crossing_time(_y, 0.0, 1.0, 0.0, direction=2)
    with pytest.raises(ValueError, match="level"):
        crossing_time(_y, 0.0, 1.0, math.nan)
    with pytest.raises(ValueError, match="not finite"):
        crossing_time(lambda t: math.nan, 0.0, 1.0, 0.0)
