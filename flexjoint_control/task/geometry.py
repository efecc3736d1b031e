"""Task-space geometry of the desired trajectory: the nominal circle q^nc, Φ and projections.

The nominal q^nc of Section 7 is a circle run at constant speed (NOTES 1: radius 0.5 m, centre
(0.7, 0), period 10 s, counter-clockwise, at (0.7, 0.5) at t = 0). Its outer part is projected on
the boundary of the admissible polygon Φ = {p : n_i·p + o_i ≥ 0} (condition (ii) of
Section 3.2); :func:`crossing_time` finds the event times the phase logic needs (τ₀ by (10),
leaving a face, re-entering Φ). Half-planes follow ``flexjoint_common.constraints``: unit
normals n_i pointing into Φ, gaps g_i(p) = n_i·p + o_i [m]. Jets are (r+1, 2) arrays, rows p,
ṗ, p̈, ... (``flexjoint_control.task.blends``).

Reference: C.-I. Morărescu, B. Brogliato, "Passivity-based switching control of flexible-joint
complementarity mechanical systems" (Sections 3.2, 7).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.jit import njit
from flexjoint_control.task.blends import Jet, as_jet

__all__ = ["Circle", "Polygon", "crossing_time", "project"]

_UNIT_TOL = 1e-9  # |‖n_i‖ − 1| allowed for a "unit" normal
_PARALLEL_TOL = 1e-12  # |n_i × n_j| below which two normals count as parallel


def _finite(value: float, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {x}")
    return x


@dataclass(frozen=True, slots=True)
class Circle:
    """Nominal circle q^nc(t) = c + r (cos φ(t), sin φ(t)), φ(t) = φ₀ ± 2πt/period (NOTES 1).

    Parameters
    ----------
    center : (2,) [m]
    radius : float [m], > 0
    period : float [s], > 0
    phase0 : float [rad]
        Angle φ(0) from +x. The paper's circle starts at (0.7, 0.5): phase0 = π/2.
    ccw : bool
        Counter-clockwise (φ increasing) if True.
    """

    center: tuple[float, float]
    radius: float
    period: float
    phase0: float
    ccw: bool = True

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"Circle: center must be 2 finite numbers, got {self.center!r}")
        radius = _finite(self.radius, "Circle.radius")
        period = _finite(self.period, "Circle.period")
        if radius <= 0.0:
            raise ValueError(f"Circle.radius: must be > 0, got {radius}")
        if period <= 0.0:
            raise ValueError(f"Circle.period: must be > 0, got {period}")
        object.__setattr__(self, "center", (float(c[0]), float(c[1])))
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "period", period)
        object.__setattr__(self, "phase0", _finite(self.phase0, "Circle.phase0"))
        object.__setattr__(self, "ccw", bool(self.ccw))

    @property
    def omega(self) -> float:
        """Signed angular rate φ̇ = ±2π/period [rad/s] (+ counter-clockwise)."""
        w = 2.0 * math.pi / self.period
        return w if self.ccw else -w

    def phase(self, t: float) -> float:
        """φ(t) [rad], not wrapped."""
        return self.phase0 + self.omega * t

    def jet(self, t: float, order: int = 4) -> Jet:
        """Exact jet (order+1, 2) of q^nc at t: row k = r φ̇ᵏ (cos(φ + kπ/2), sin(φ + kπ/2))."""
        if order < 0:
            raise ValueError(f"Circle.jet: order must be >= 0, got {order}")
        if not math.isfinite(t):
            raise ValueError(f"Circle.jet: t must be finite, got {t}")
        out = np.empty((order + 1, 2))
        circle_jet(self.data, t, out)
        return out

    @property
    def data(self) -> NDArray[np.float64]:
        """(c_x, c_y, r, φ̇, φ₀): the circle for the compiled kernels (:func:`circle_jet`)."""
        return np.array([self.center[0], self.center[1], self.radius, self.omega, self.phase0])


@njit
def circle_jet(circle: NDArray[np.float64], t: float, out: NDArray[np.float64]) -> None:
    """:meth:`Circle.jet` into ``out`` (rows = order + 1), ``circle`` = :attr:`Circle.data`."""
    w = circle[3]
    phi = circle[4] + w * t
    cx, cy = math.cos(phi), math.sin(phi)
    scale = circle[2]
    for k in range(out.shape[0]):
        out[k, 0] = scale * cx
        out[k, 1] = scale * cy
        cx, cy = -cy, cx  # rotate by +π/2 per derivative
        scale *= w
    out[0, 0] += circle[0]
    out[0, 1] += circle[1]


class Polygon:
    """Admissible domain Φ = {p ∈ ℝ² : N p + o ≥ 0}, half-planes with unit normals n_i (rows of N).

    The convention of ``flexjoint_common.constraints.HalfPlaneSet``: n_i points into Φ and the
    gap g_i(p) = n_i·p + o_i [m] is the signed distance to the line Σ_i. Build it once and call
    :meth:`project` per step; the module function :func:`project` also accepts raw arrays.

    Parameters
    ----------
    normals : (m, 2) array
        Unit normals (‖n_i‖ = 1 within 1e-9; not normalised silently, since o_i is in metres
        only for unit n_i).
    offsets : (m,) array [m]
    """

    __slots__ = ("_n", "_o", "data", "m", "normals", "offsets")

    def __init__(self, normals: ArrayLike, offsets: ArrayLike) -> None:
        N = np.asarray(normals, dtype=float)
        o = np.asarray(offsets, dtype=float)
        if N.ndim != 2 or N.shape[1] != 2:
            raise ValueError(f"Polygon: normals must have shape (m, 2), got {N.shape}")
        if o.shape != (N.shape[0],):
            raise ValueError(
                f"Polygon: offsets must have shape ({N.shape[0]},) to match normals, got {o.shape}"
            )
        if not (np.all(np.isfinite(N)) and np.all(np.isfinite(o))):
            raise ValueError("Polygon: normals and offsets must be finite")
        norms = np.hypot(N[:, 0], N[:, 1])
        bad = np.flatnonzero(np.abs(norms - 1.0) > _UNIT_TOL)
        if bad.size:
            raise ValueError(
                f"Polygon: normals must be unit vectors; rows {bad.tolist()} have norms "
                f"{norms[bad].tolist()}"
            )
        self.normals, self.offsets = N.copy(), o.copy()
        self.normals.setflags(write=False)
        self.offsets.setflags(write=False)
        self.m = N.shape[0]
        # plain floats for the per-step projection (numpy scalar overhead dominates for m = 2)
        self._n = tuple((float(a), float(b)) for a, b in N)
        self._o = tuple(float(x) for x in o)
        # per face: n, o, the projector I − n nᵀ on Σ_i's direction (row-major) and −n o, for
        # the compiled projection (:func:`project_on_faces`)
        P = [np.eye(2) - np.outer(ni, ni) for ni in N]
        rows = [[*ni, oi, *Pi.ravel(), *(-ni * oi)] for ni, oi, Pi in zip(N, o, P, strict=True)]
        self.data = np.array(rows, dtype=float).reshape(self.m, POLY_COLS)
        self.data.setflags(write=False)

    @classmethod
    def of(
        cls, normals: Polygon | HalfPlaneSet | ArrayLike, offsets: ArrayLike | None = None
    ) -> Polygon:
        """A Polygon from a Polygon, a ``HalfPlaneSet`` (offsets omitted) or (normals, offsets)."""
        if isinstance(normals, Polygon | HalfPlaneSet):
            if offsets is not None:
                raise ValueError(
                    f"Polygon.of: offsets must be omitted with a {type(normals).__name__}"
                )
            if isinstance(normals, Polygon):
                return normals
            return cls(normals.normals, normals.offsets)
        if offsets is None:
            raise ValueError("Polygon.of: offsets are required with a normals array")
        return cls(normals, offsets)

    def gap(self, p: ArrayLike) -> NDArray[np.float64]:
        """g(p) = N p + o, (m,) [m]."""
        return self.normals @ np.asarray(p, dtype=float) + self.offsets

    def gap_jet(self, p_jet: ArrayLike) -> Jet:
        """Jet of the gaps along a point's jet, (r+1, m): row 0 N p + o, row k N p⁽ᵏ⁾.

        Column i is the normal coordinate q¹_i (NOTES 5) whose jet the approach blend starts from.
        """
        J = as_jet(p_jet, "p_jet", d=2)
        G = J @ self.normals.T
        G[0] += self.offsets
        return G

    def project_on(self, p_jet: ArrayLike, faces: tuple[int, ...]) -> Jet:
        """Jet of the orthogonal projection on the intersection of the lines Σ_i, i ∈ faces.

        One line (or several coincident ones): the affine map p ↦ p − n(n·p + o), applied to
        the derivatives linearly, ṗ ↦ ṗ − n(n·ṗ). Two non-parallel lines: their intersection,
        with derivatives 0. No faces: the jet itself. This is the map a phase with active set
        ``faces`` uses; :meth:`project` chooses the set.

        Raises
        ------
        ValueError
            On an index out of range or lines without a common point.
        """
        J = as_jet(p_jet, "p_jet", d=2)
        for i in faces:
            if not 0 <= i < self.m:
                raise ValueError(f"Polygon.project_on: face {i} out of range 0..{self.m - 1}")
        return self._project_on(J, tuple(faces))

    def project_on_valid(self, J: Jet, faces: tuple[int, ...]) -> Jet:
        """:meth:`project_on` for a jet already validated (finite float (r+1, 2) array) and
        faces in range: the per-step path, without re-checking its input."""
        return self._project_on(J, faces)

    def project(self, p_jet: ArrayLike, tol: float = 1e-12) -> tuple[Jet, tuple[int, ...]]:
        """Euclidean projection of the jet's point on Φ, with its jet, and the tight set.

        The projection x = argmin_{y ∈ Φ} ‖y − p‖ solves the KKT system x − p = Σ μ_i n_i,
        μ ≥ 0, μ_i g_i(x) = 0; in 2-D it is p itself, a face projection or a vertex. The jet is
        the jet of the affine piece of the tight set at x (:meth:`project_on`): identity inside
        Φ, p − n(n·p + o) on one face (derivatives projected the same way), constant at a
        vertex. At a boundary between pieces (p exactly on Σ_i, or on the ray where a face
        projection reaches a vertex) the tight set is the larger one, so the jet is the limit
        from the more-constrained side.

        Parameters
        ----------
        p_jet : (r+1, 2) array
            Point and derivatives, e.g. ``Circle.jet(t)``.
        tol : float
            Gap [m] within which a constraint counts as tight (and a point as admissible).

        Returns
        -------
        (projected_jet, active)
            (r+1, 2) array, and the sorted indices i with |g_i(x)| ≤ tol.

        Raises
        ------
        ValueError
            On a bad jet or tol, or if Φ is empty.
        """
        J = as_jet(p_jet, "p_jet", d=2)
        active = self.tight_set(float(J[0, 0]), float(J[0, 1]), tol)
        return self._project_on(J, active), active

    def tight_set(self, px: float, py: float, tol: float = 1e-12) -> tuple[int, ...]:
        """The tight set of :meth:`project` at the point (px, py), without the jet."""
        if not (tol >= 0.0 and math.isfinite(tol)):
            raise ValueError(f"project: tol must be finite and >= 0, got {tol}")
        x = self._closest_point(px, py, tol)
        if x is None:
            raise ValueError(
                f"project: the admissible set is empty (normals {self.normals.tolist()}, "
                f"offsets {self.offsets.tolist()})"
            )
        xx, xy = x
        return tuple(
            i
            for i, ((a, b), o) in enumerate(zip(self._n, self._o, strict=True))
            if abs(a * xx + b * xy + o) <= tol
        )

    # -- internals -------------------------------------------------------------------------

    def _closest_point(self, px: float, py: float, tol: float) -> tuple[float, float] | None:
        """x by enumeration of KKT candidates: p, face projections, vertices (2-D, m small)."""
        n, o, m = self._n, self._o, self.m
        g = [a * px + b * py + c for (a, b), c in zip(n, o, strict=True)]
        if all(gi >= -tol for gi in g):
            return px, py
        for i in range(m):  # one face: x = p − n_i g_i(p), μ_i = −g_i(p) ≥ 0
            if g[i] >= 0.0:
                continue
            xx, xy = px - n[i][0] * g[i], py - n[i][1] * g[i]
            if self._admissible(xx, xy, tol):
                return xx, xy
        for i in range(m):  # vertex of faces i, j: x on both lines, μ_i, μ_j ≥ 0
            ai, bi = n[i]
            for j in range(i + 1, m):
                aj, bj = n[j]
                det = ai * bj - bi * aj
                if abs(det) < _PARALLEL_TOL:
                    continue
                xx = (-o[i] * bj + o[j] * bi) / det
                xy = (-ai * o[j] + aj * o[i]) / det
                dx, dy = xx - px, xy - py  # = μ_i n_i + μ_j n_j
                mu_i = (dx * bj - dy * aj) / det
                mu_j = (ai * dy - bi * dx) / det
                if mu_i >= -tol and mu_j >= -tol and self._admissible(xx, xy, tol):
                    return xx, xy
        return None

    def _admissible(self, x: float, y: float, tol: float) -> bool:
        return all(a * x + b * y + c >= -tol for (a, b), c in zip(self._n, self._o, strict=True))

    def _project_on(self, J: Jet, faces: tuple[int, ...]) -> Jet:
        out = np.empty(J.shape)
        if project_on_faces(self.data, np.array(faces, dtype=np.int64), J, out):
            i, j = faces[0], faces[1]
            raise ValueError(f"Polygon.project_on: faces {i} and {j} are parallel, disjoint")
        return out

    def __repr__(self) -> str:
        return f"Polygon(normals={self.normals.tolist()}, offsets={self.offsets.tolist()})"


#: Columns of :attr:`Polygon.data`: n_x, n_y, o, (I − n nᵀ) row-major, −n o.
POLY_COLS = 9


@njit
def project_on_faces(
    poly: NDArray[np.float64], faces: NDArray[np.int64], J: Jet, out: Jet
) -> int:
    """:meth:`Polygon.project_on` of the jet J into ``out``; 1 if two faces are parallel and
    disjoint (``out`` undefined), else 0. ``poly`` is :attr:`Polygon.data`."""
    rows = J.shape[0]
    if faces.shape[0] == 0:
        for k in range(rows):
            out[k, 0], out[k, 1] = J[k, 0], J[k, 1]
        return 0
    i = faces[0]
    nix, niy, oi = poly[i, 0], poly[i, 1], poly[i, 2]
    for a in range(1, faces.shape[0]):
        j = faces[a]
        njx, njy, oj = poly[j, 0], poly[j, 1], poly[j, 2]
        det = nix * njy - niy * njx
        if abs(det) >= _PARALLEL_TOL:  # vertex: the constant intersection point
            for k in range(rows):
                out[k, 0] = out[k, 1] = 0.0
            out[0, 0] = (-oi * njy + oj * niy) / det + 0.0  # + 0.0: no −0.0
            out[0, 1] = (-nix * oj + njx * oi) / det + 0.0
            return 0
    P00, P01, P10, P11 = poly[i, 3], poly[i, 4], poly[i, 5], poly[i, 6]
    for k in range(rows):  # (I − n nᵀ) p⁽ᵏ⁾, P symmetric
        x, y = J[k, 0], J[k, 1]
        out[k, 0] = x * P00 + y * P10
        out[k, 1] = x * P01 + y * P11
    out[0, 0] += poly[i, 7]  # − n o
    out[0, 1] += poly[i, 8]
    for a in range(1, faces.shape[0]):  # parallel: the lines must coincide
        j = faces[a]
        if abs(poly[j, 0] * out[0, 0] + poly[j, 1] * out[0, 1] + poly[j, 2]) > 1e-9:
            return 1
    return 0


def project(
    p_jet: ArrayLike,
    normals: Polygon | HalfPlaneSet | ArrayLike,
    offsets: ArrayLike | None = None,
    tol: float = 1e-12,
) -> tuple[Jet, tuple[int, ...]]:
    """Euclidean projection of a jet on Φ = {p : N p + o ≥ 0}; see :meth:`Polygon.project`.

    ``normals`` is a ``Polygon``, a ``HalfPlaneSet`` (offsets omitted) or an (m, 2) array with
    ``offsets`` (m,). Building the Polygon validates it on every call; at 1 kHz build it once.
    """
    return Polygon.of(normals, offsets).project(p_jet, tol)


def _bisect(f: Callable[[float], float], a: float, fa: float, b: float, xtol: float) -> float:
    """Root of f in [a, b] (sign change, f(b) ≠ 0) by bisection to xtol (no scipy at start-up)."""
    while b - a > xtol:
        mid = 0.5 * (a + b)
        if mid in (a, b):
            break
        fm = f(mid)
        if fm == 0.0:
            return mid
        if (fm < 0.0) == (fa < 0.0):
            a, fa = mid, fm
        else:
            b = mid
    return 0.5 * (a + b)


def crossing_time(
    fn: Callable[[float], float],
    t_start: float,
    t_end: float,
    level: float,
    direction: int = 0,
    step: float = 1e-2,
    xtol: float = 1e-12,
) -> float | None:
    """First time in [t_start, t_end] at which fn(t) crosses ``level`` in ``direction``.

    A crossing upwards (direction = +1) is a grid interval with fn − level < 0 at its left end
    and ≥ 0 at its right end; downwards (−1) the mirror; 0 accepts both. The grid is uniform,
    with spacing ≤ ``step`` and both ends on it; the root is refined by Brent's method to
    ``xtol``. So a start exactly on the level is not a crossing (useful to search for the next
    one from the last), and two crossings closer than ``step`` or a tangential touch may be
    missed: choose step well below the shortest feature (on the paper's circle, period 10 s,
    successive crossings of one level by a coordinate or gap are seconds apart; the default
    10 ms is ample). Used for τ₀ of (10)
    (the nominal's gap falls to ν₁), for leaving a face and for re-entering Φ.

    Returns
    -------
    float or None
        The crossing time [s], or None if there is none.
    """
    t_start = _finite(t_start, "crossing_time: t_start")
    t_end = _finite(t_end, "crossing_time: t_end")
    level = _finite(level, "crossing_time: level")
    step = _finite(step, "crossing_time: step")
    if t_end < t_start:
        raise ValueError(f"crossing_time: need t_end >= t_start, got {t_start} .. {t_end}")
    if step <= 0.0:
        raise ValueError(f"crossing_time: step must be > 0, got {step}")
    if direction not in (-1, 0, 1):
        raise ValueError(f"crossing_time: direction must be -1, 0 or +1, got {direction!r}")
    if not xtol > 0.0:
        raise ValueError(f"crossing_time: xtol must be > 0, got {xtol}")

    def f(t: float) -> float:
        v = float(fn(t)) - level
        if not math.isfinite(v):
            raise ValueError(f"crossing_time: fn({t}) is not finite")
        return v

    n = max(1, math.ceil((t_end - t_start) / step))
    t_prev, f_prev = t_start, f(t_start)
    for k in range(1, n + 1):
        t = t_end if k == n else t_start + (t_end - t_start) * k / n
        f_t = f(t)
        up = f_prev < 0.0 <= f_t and direction >= 0
        down = f_prev > 0.0 >= f_t and direction <= 0
        if up or down:
            if f_t == 0.0:
                return t
            return _bisect(f, t_prev, f_prev, t, xtol)
        t_prev, f_prev = t, f_t
    return None
