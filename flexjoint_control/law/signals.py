"""The law's signals: what the task logic hands the controller each sample (desired jets, law,
force targets: :class:`Reference`) and what the controller returns (:class:`Command`).

The controller stays a pure function of (Sample, Reference) (STYLE.md); the same Reference can
be built headless or carried over the ROS graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.contract import PHASES

__all__ = ["PHASE_INDEX", "Command", "Law", "Phase", "Reference"]

Array = NDArray[np.float64]


class Phase(StrEnum):
    """Task phases, spelled as CONTRACT.md `task_phase`."""

    FREE = "free"  # Ω_2k with B_k = ∅
    APPROACH = "approach"  # I_k before the first impact t₀
    IMPACT = "impact"  # I_k after t₀, until t_f
    CONSTRAINED = "constrained"  # Ω_{2k+1}
    DETACH = "detach"  # force ramp (18) and take-off (19)


#: Index of each phase in :data:`flexjoint_common.contract.PHASES`: the runs' phase column.
PHASE_INDEX = {p: PHASES.index(p.value) for p in Phase}


class Law(StrEnum):
    """Which U_r of (5) is applied."""

    FREE = "U_nc"
    CONSTRAINED = "U_c"  # also I_k before the first impact
    TRANSITION = "U_t"  # I_k after the first impact


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired motion at one sample, in joint space (jets: rows q, q̇, q̈, q⁽³⁾, q⁽⁴⁾).

    ``q_d`` enters V (6) and q̇_r; ``q_star`` is q_d* of (7)–(9), used by U_t through s̄₁;
    ``force_set`` are the constraints under force regulation (P_q, P_d of (5)), with the
    physical force targets ``lambda_target`` (ν_p of (12), or the ramp and C₂ of (18)).
    """

    t: float
    q_d: Array  # (5, n)
    law: Law
    q_star: Array | None = None  # (5, n), only with Law.TRANSITION
    force_set: tuple[int, ...] = ()
    lambda_target: Array | None = None  # (m,) [N]
    p_d: Array | None = None  # desired tip position (ee_reference) [m]
    p_nc: Array | None = None  # nominal circle point (ee_nominal) [m]
    dlambda_target: Array | None = None  # λ̇* [N/s]
    ddlambda_target: Array | None = None  # λ̈* [N/s²]


@dataclass(frozen=True, slots=True)
class Command:
    """The controller's output for one sample."""

    U: Array  # motor torque [N m] (before the arm's saturation)
    V: float  # Lyapunov function (6)
    U_r: Array
    theta_d: Array
    lambda_d: Array  # (m,) [N]
