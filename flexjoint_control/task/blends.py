"""C³ blends of the desired trajectory: degree-7 polynomials matching jets at both ends.

θ_d = q_d + K⁻¹U_r (4) makes θ̇_d depend on q_d⁽³⁾ and θ̈_d on q_d⁽⁴⁾, so every blend of the
desired trajectory (approach (7)–(9), detachment (19)) must match position, velocity,
acceleration and jerk at both ends (NOTES 3); a degree-7 polynomial has exactly these eight
coefficients per coordinate. q_d⁽⁴⁾ still jumps at the blend ends, which only makes θ̈_d jump.

A *jet* is a value and its first time derivatives, an array of shape (r+1, d): rows p, ṗ, p̈,
p⁽³⁾, p⁽⁴⁾, ...; columns the coordinates (d = 2 in task space, d = 1 for a normal coordinate).

Reference: C.-I. Morărescu, B. Brogliato, "Passivity-based switching control of flexible-joint
complementarity mechanical systems" (Sections 3.2–3.3, 5).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_common.jit import njit

__all__ = ["Blend7", "Jet", "approach_blend", "as_jet", "takeoff_blend"]

Jet = NDArray[np.float64]  # (r+1, d): rows p, ṗ, p̈, p⁽³⁾, p⁽⁴⁾, ...

#: Inverse of A[k, j-4] = j!/(j-k)! (k = 0..3, j = 4..7): the degree-7 Hermite coefficients
#: c_4..c_7 from the end residuals in normalised time s = (t - t0)/T (entries exact in binary
#: except ±1/6).
_HERMITE7_INV = (
    (35.0, -15.0, 2.5, -1.0 / 6.0),
    (-84.0, 39.0, -7.0, 0.5),
    (70.0, -34.0, 6.5, -0.5),
    (-20.0, 10.0, -2.0, 1.0 / 6.0),
)
_N_COEF = 8  # degree 7
_MATCHED = 4  # rows 0..3 (p, ṗ, p̈, p⁽³⁾) are matched at both ends


def as_jet(jet: ArrayLike, name: str, *, min_rows: int = 1, d: int | None = None) -> Jet:
    """Validate and return a jet as a float array of shape (r+1, d).

    Raises
    ------
    ValueError
        If ``jet`` is not 2-D, has fewer than ``min_rows`` rows, not ``d`` columns (when given),
        or non-finite entries. The message names ``name``.
    """
    try:
        a = np.asarray(jet, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if a.ndim != 2:
        raise ValueError(
            f"{name}: a jet must be 2-D (rows p, ṗ, p̈, ...; columns coordinates), "
            f"got shape {a.shape}; for a scalar coordinate use shape (r+1, 1)"
        )
    if a.shape[0] < min_rows:
        raise ValueError(f"{name}: needs at least {min_rows} rows, got shape {a.shape}")
    if a.shape[1] < 1 or (d is not None and a.shape[1] != d):
        want = f"{d}" if d is not None else "at least 1"
        raise ValueError(f"{name}: needs {want} column(s), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: entries must be finite, got {a.tolist()}")
    return a


def _check_time(value: float, name: str) -> float:
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a real number, got {value!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"{name}: must be finite, got {t}")
    return t


def _taylor3(j: Jet, T: float) -> NDArray[np.float64]:
    """Cubic Taylor coefficients c_k = T^k p⁽ᵏ⁾/k! (k ≤ 3, zero above) in s = Δt/T; (8, d)."""
    c = np.zeros((_N_COEF, j.shape[1]))
    for k in range(_MATCHED):
        c[k] = j[k] * (T**k / math.factorial(k))
    return c


def _hermite7(j0: Jet, j1: Jet, T: float) -> NDArray[np.float64]:
    """Coefficients c_j (8, d) of Σ_j c_j s^j, s = (t − t0)/T, matching rows 0..3 of j0, j1."""
    fact = [math.factorial(k) for k in range(_N_COEF)]
    c = _taylor3(j0, T)
    r = np.zeros((_MATCHED, j0.shape[1]))
    for k in range(_MATCHED):  # end residuals T^k p⁽ᵏ⁾(t1) − d^k/ds^k (Σ_{j<4} c_j s^j)|_{s=1}
        r[k] = j1[k] * T**k
        for j in range(k, _MATCHED):
            r[k] -= c[j] * (fact[j] / fact[j - k])
    for i, row in enumerate(_HERMITE7_INV):
        c[_MATCHED + i] = row[0] * r[0] + row[1] * r[1] + row[2] * r[2] + row[3] * r[3]
    return c


def _derivative_tensor(c: NDArray[np.float64], T: float) -> NDArray[np.float64]:
    """A[k, :, i] with Σ_i A[k, :, i] s^i = d^k/dt^k Σ_j c_j s^j, s = (t - t_ref)/T; (8, d, 8)."""
    d = c.shape[1]
    A = np.zeros((_N_COEF, d, _N_COEF))
    for k in range(_N_COEF):
        scale = T**-k
        for j in range(k, _N_COEF):
            A[k, :, j - k] = c[j] * (math.factorial(j) / math.factorial(j - k) * scale)
    return A


class Blend7:
    """Degree-7 polynomial on [t0, t1] matching p, ṗ, p̈, p⁽³⁾ of two jets (NOTES 3).

    Parameters
    ----------
    t0, t1 : float
        Blend interval [s], t1 > t0.
    start_jet, end_jet : (≥4, d) array
        Jets at t0 and t1; only rows 0..3 are used (rows beyond, e.g. p⁽⁴⁾, are ignored).

    Notes
    -----
    Outside [t0, t1] :meth:`jet` returns the *Taylor continuation* of the end jets, the cubic
    p(tᵢ) + ṗ(tᵢ)Δ + p̈(tᵢ)Δ²/2 + p⁽³⁾(tᵢ)Δ³/6 (Δ = t - tᵢ, fourth and higher derivatives 0).
    The blend is therefore C³ on all of ℝ (only p⁽⁴⁾ jumps at t0 and t1). After an approach
    blend, whose end jet is at rest, this is exactly the constant −νV^{1/2}(τ₀) of (7)'s second
    branch. For other blends the caller is expected to switch to the next piece at t1.
    """

    __slots__ = (
        "_A_hi",
        "_A_left",
        "_A_lo",
        "_A_right",
        "_inv_T",
        "_t_mid",
        "d",
        "data",
        "end_jet",
        "start_jet",
        "t0",
        "t1",
    )

    def __init__(self, t0: float, t1: float, start_jet: ArrayLike, end_jet: ArrayLike) -> None:
        t0 = _check_time(t0, "t0")
        t1 = _check_time(t1, "t1")
        if not t1 > t0:
            raise ValueError(f"Blend7: need t1 > t0, got t0 = {t0}, t1 = {t1}")
        j0 = as_jet(start_jet, "start_jet", min_rows=_MATCHED)[:_MATCHED].copy()
        j1 = as_jet(end_jet, "end_jet", min_rows=_MATCHED)[:_MATCHED].copy()
        if j0.shape[1] != j1.shape[1]:
            raise ValueError(
                f"Blend7: start_jet has {j0.shape[1]} coordinate(s), end_jet {j1.shape[1]}"
            )
        T = t1 - t0
        d = j0.shape[1]
        # The same polynomial twice, expanded about t0 (used for s ≤ ½) and about t1 (s > ½):
        # each expansion holds its own end jet as exact Taylor coefficients, so both end
        # conditions hold to rounding of one product, not of a cancelling 8-term sum.
        flip = np.array([1.0, -1.0, 1.0, -1.0])[:, None]  # d^k/du^k = (−1)^k d^k/ds^k, u = 1 − s
        sign = np.array([(-1.0) ** k for k in range(_N_COEF)])[:, None, None]
        self._A_lo = _derivative_tensor(_hermite7(j0, j1, T), T)
        self._A_hi = sign * _derivative_tensor(_hermite7(flip * j1, flip * j0, T), T)
        self._A_left = _derivative_tensor(_taylor3(j0, T), T)[:, :, :_MATCHED].copy()
        self._A_right = _derivative_tensor(_taylor3(j1, T), T)[:, :, :_MATCHED].copy()
        self.t0, self.t1, self.d = t0, t1, d
        self._inv_T = 1.0 / T
        self._t_mid = t0 + 0.5 * T
        self.data = np.concatenate(
            ([t0, t1, self._t_mid, self._inv_T, float(d)], self._A_lo.ravel(), self._A_hi.ravel(),
             self._A_left.ravel(), self._A_right.ravel())
        )  # fmt: skip
        for a in (j0, j1, self._A_lo, self._A_hi, self._A_left, self._A_right, self.data):
            a.setflags(write=False)
        self.start_jet, self.end_jet = j0, j1

    def jet(self, t: float, order: int = 4) -> Jet:
        """Jet of the blend at t, shape (order+1, d): rows p, ṗ, ..., p⁽ᵒʳᵈᵉʳ⁾.

        Inside [t0, t1] the degree-7 polynomial; outside, the cubic Taylor continuation of the
        nearer end jet (class Notes).
        """
        if order < 0:
            raise ValueError(f"Blend7.jet: order must be >= 0, got {order}")
        if not math.isfinite(t):
            raise ValueError(f"Blend7.jet: t must be finite, got {t}")
        out = np.empty((order + 1, self.d))
        blend_jet(self.data, t, out)
        return out

    def __repr__(self) -> str:
        return f"Blend7(t0={self.t0!r}, t1={self.t1!r}, d={self.d})"


_HEAD = 5  # Blend7.data: t0, t1, t_mid, 1/T, d, then A_lo, A_hi (8·d·8), A_left, A_right (8·d·4)


@njit
def blend_jet(data: NDArray[np.float64], t: float, out: Jet) -> None:
    """:meth:`Blend7.jet` at t into ``out`` (rows = order + 1, d columns), from :attr:`Blend7.data`.

    Row k, column c is Σ_i A[k, c, i] sᶦ over the piece's tensor A (summed in order of i).
    """
    t0, t1, t_mid, inv_T = data[0], data[1], data[2], data[3]
    d = out.shape[1]
    if t < t0:
        base, s, n = _HEAD + 2 * 64 * d, (t - t0) * inv_T, _MATCHED
    elif t > t1:
        base, s, n = _HEAD + 2 * 64 * d + 32 * d, (t - t1) * inv_T, _MATCHED
    elif t <= t_mid:
        base, s, n = _HEAD, (t - t0) * inv_T, _N_COEF
    else:
        base, s, n = _HEAD + 64 * d, (t1 - t) * inv_T, _N_COEF
    rows = out.shape[0]
    for k in range(rows):
        for c in range(d):
            if k >= _N_COEF:
                out[k, c] = 0.0
                continue
            at = base + (k * d + c) * n
            acc = data[at]
            pw = 1.0
            for i in range(1, n):
                pw *= s
                acc += data[at + i] * pw
            out[k, c] = acc


def takeoff_blend(t_d: float, eps: float, end_jet: ArrayLike, a: ArrayLike) -> Blend7:
    """Detachment profile q_h*(t) on [t_d, t_d + ε], Proposition 3 (ii), eq. (19), C³ (NOTES 10).

    Conditions: q_h*(t_d) = 0, q̇_h*(t_d) = 0, q̈_h*(t_d⁺) = a > 0, q_h*⁽³⁾(t_d) = 0, and
    q_h*, q̇_h*, q̈_h*, q_h*⁽³⁾ equal to the nominal's at t_d + ε (C³ into the nominal, NOTES 3).
    These are 4 + 4 conditions, so a degree-7 polynomial is needed and unique. The initial jerk
    is fixed at 0 rather than left free (a degree-6 polynomial would then suffice): the start
    jet (0, 0, a, 0) no longer depends on ε or the nominal, and the take-off acceleration stays
    a + O((t − t_d)²), so Proposition 3's bound a > max(0, −A₁λ_d,h(t_d⁻)) holds on a
    neighbourhood of t_d⁺, not only at the instant.

    Parameters
    ----------
    t_d : float
        Desired detachment instant [s].
    eps : float
        Blend length ε > 0 [s].
    end_jet : (≥4, d) array
        The nominal's jet q_h^nc at t_d + ε (rows 0..3 used); d = h constraints to leave.
    a : float or (d,) array
        Initial normal acceleration(s) a > 0 [m/s²] (or [rad/s²] in joint coordinates).

    Returns
    -------
    Blend7
        Continued after t_d + ε by the nominal's cubic Taylor polynomial (switch at t_d + ε).
        The profile is not guaranteed to stay ≥ 0 if a is small against the nominal's end
        state; check with the caller's numbers.
    """
    t_d = _check_time(t_d, "t_d")
    eps = _check_time(eps, "eps")
    if not eps > 0.0:
        raise ValueError(f"takeoff_blend: eps must be > 0, got {eps}")
    j1 = as_jet(end_jet, "end_jet", min_rows=_MATCHED)
    d = j1.shape[1]
    a_arr = _broadcast_row(a, d, "a")
    if not np.all(a_arr > 0.0):
        raise ValueError(f"takeoff_blend: a must be > 0 (Proposition 3), got {a_arr.tolist()}")
    j0 = np.zeros((_MATCHED, d))
    j0[2] = a_arr
    return Blend7(t_d, t_d + eps, j0, j1)


def approach_blend(tau_0: float, tau_1: float, start_jet: ArrayLike, target: ArrayLike) -> Blend7:
    """Approach (7)–(8) of the normal component(s), C³ (NOTES 2, 3, 4).

    From the nominal's jet at τ₀ (p, ṗ, p̈, p⁽³⁾, NOTES 4) to ``target`` at rest (zero
    velocity, acceleration and jerk) at τ₁. The caller passes target = −νV^{1/2}(τ₀)
    (exponent ½, NOTES 2). This replaces the C¹ cubic (8) by the degree-7 polynomial with the
    same end values. After τ₁ the blend holds ``target`` exactly (Blend7's Taylor continuation
    of a rest state), i.e. (7)'s second branch. The tangential components (9) are not handled.

    Parameters
    ----------
    tau_0, tau_1 : float
        Start of the transition phase τ₀ and the designer's τ₁ > τ₀ [s].
    start_jet : (≥4, d) array
        Nominal jet of the normal coordinate(s) at τ₀ (rows 0..3 used).
    target : float or (d,) array
        Value reached at rest at τ₁.
    """
    j0 = as_jet(start_jet, "start_jet", min_rows=_MATCHED)
    d = j0.shape[1]
    j1 = np.zeros((_MATCHED, d))
    j1[0] = _broadcast_row(target, d, "target")
    return Blend7(tau_0, tau_1, j0, j1)


def _broadcast_row(value: ArrayLike, d: int, name: str) -> NDArray[np.float64]:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number or a ({d},) array, got {value!r}") from None
    if v.ndim == 0:
        v = np.full(d, float(v))
    elif v.shape != (d,):
        raise ValueError(f"{name}: expected a number or shape ({d},), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: must be finite, got {v.tolist()}")
    return v
