"""Values passed between the plant and its users: the state at t_k and the outcome of one step.

Both are frozen and hold read-only numpy arrays in the configuration's joint order (model–data
split, STYLE "State and per-step outputs"): a step never mutates its input and the same input
gives the same output.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_sim.lcp import LCPResult

__all__ = ["PlantState", "StepResult"]

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PlantState:
    """State of eq. (1) at time ``t`` [s]: link q [rad], q̇ [rad/s], motor θ [rad], θ̇ [rad/s].

    ``contact`` is the time-stepping scheme's memory (Siconos keeps it in the Interaction):
    the constraints that carried a percussion P > 0 in the step that ended at this state, (m,)
    bool, read-only. A step keeps them in its LCP while their gap stays within the integrator's
    ``contact_tolerance`` (persistent contact), so round-off can never drop a held contact for
    a step. ``None`` (a state not produced by a step, e.g. the initial one) means no memory:
    the active set then follows from the predicted gaps alone.
    """

    t: float
    q: Array
    dq: Array
    theta: Array
    dtheta: Array
    contact: NDArray[np.bool_] | None = None


@dataclass(frozen=True, slots=True)
class StepResult:
    """One Moreau–Jean step from t_k to t_k + h.

    ``state`` at t_k + h; ``U`` the torque applied over the step [N m] (zeros when braked);
    ``impulse`` the percussions P over the step [N s] and ``lambda_ = impulse / h`` the contact
    force multipliers [N] (NOTES 8), both (m,) and zero off the active set; ``active`` the
    constraints that entered the step's LCP; ``lcp`` the solver's report.
    """

    state: PlantState
    U: Array
    impulse: Array
    lambda_: Array
    active: NDArray[np.bool_]
    lcp: LCPResult


# -- fast construction for the plant's hot path --------------------------------------------------
# The frozen dataclass __init__ costs ~0.3 µs more per object than setting the slots directly; the
# plant builds two of these per step (bench/plant_step.py). The objects are identical.
_new = object.__new__
_PS = {k: PlantState.__dict__[k].__set__ for k in ("t", "q", "dq", "theta", "dtheta", "contact")}
_SR = {
    k: StepResult.__dict__[k].__set__ for k in ("state", "U", "impulse", "lambda_", "active", "lcp")
}
_ps_t, _ps_q, _ps_dq, _ps_theta, _ps_dtheta, _ps_contact = _PS.values()
_sr_state, _sr_U, _sr_impulse, _sr_lambda, _sr_active, _sr_lcp = _SR.values()


def make_state(
    t: float,
    q: Array,
    dq: Array,
    theta: Array,
    dtheta: Array,
    contact: NDArray[np.bool_] | None = None,
) -> PlantState:
    """``PlantState(t, q, dq, theta, dtheta, contact)`` without the frozen ``__init__``."""
    s: Any = _new(PlantState)
    _ps_t(s, t)
    _ps_q(s, q)
    _ps_dq(s, dq)
    _ps_theta(s, theta)
    _ps_dtheta(s, dtheta)
    _ps_contact(s, contact)
    return s


def make_step_result(
    state: PlantState,
    U: Array,
    impulse: Array,
    lambda_: Array,
    active: NDArray[np.bool_],
    lcp: LCPResult,
) -> StepResult:
    """``StepResult(...)`` without the frozen ``__init__`` overhead."""
    r: Any = _new(StepResult)
    _sr_state(r, state)
    _sr_U(r, U)
    _sr_impulse(r, impulse)
    _sr_lambda(r, lambda_)
    _sr_active(r, active)
    _sr_lcp(r, lcp)
    return r


def frozen_array(values: Any) -> Array:
    """A read-only float copy of ``values``."""
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a
