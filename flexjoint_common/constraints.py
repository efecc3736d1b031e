"""Frictionless unilateral constraints on the tip: half-planes g_i(q) = n_i·p(q) + o_i ≥ 0.

Gaps g(q) (m,), their gradient ∇g(q) = N J_tip(q) (m, n) and its time derivative; a constraint
is active when g_i = 0 (Section 1). Newton's impact law with restitution e_i applies at impacts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.config import ConstraintSetParams
from flexjoint_common.model import ArmModel

__all__ = ["HalfPlaneSet"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class HalfPlaneSet:
    """The arm's constraint set, in the configuration's order (the contract's order)."""

    names: tuple[str, ...]
    normals: Array  # (m, 2) unit normals n_i, pointing into the admissible side
    offsets: Array  # (m,) [m]
    restitution: Array  # (m,) Newton coefficients e_i in [0, 1]

    @classmethod
    def from_params(cls, params: ConstraintSetParams) -> HalfPlaneSet:
        m = len(params.items)
        normals = np.zeros((m, 2))
        for i, c in enumerate(params.items):
            n = np.asarray(c.normal, dtype=float)
            normals[i] = n / np.linalg.norm(n)
        offsets = np.array([c.offset for c in params.items], dtype=float)
        e = np.array([c.restitution for c in params.items], dtype=float)
        for a in (normals, offsets, e):
            a.setflags(write=False)
        return cls(params.names, normals, offsets, e)

    @property
    def m(self) -> int:
        return len(self.names)

    def gap_of_point(self, p: Array) -> Array:
        """g_i at the task-space point p."""
        return self.normals @ p + self.offsets

    def gap(self, model: ArmModel, q: Array) -> Array:
        """g(q) = N p(q) + o, (m,) [m]."""
        return self.normals @ model.tip(q) + self.offsets

    def grad_gap(self, model: ArmModel, q: Array) -> Array:
        """∇g(q) = N J_tip(q), (m, n)."""
        return self.normals @ model.jac_tip(q)

    def dgrad_gap(self, model: ArmModel, q: Array, dq: Array) -> Array:
        """d/dt ∇g(q) along q̇, (m, n)."""
        return self.normals @ model.djac_tip(q, dq)

    def ddgrad_gap(self, model: ArmModel, q: Array, dq: Array, ddq: Array) -> Array:
        """d²/dt² ∇g(q) along (q̇, q̈), (m, n)."""
        return self.normals @ model.ddjac_tip(q, dq, ddq)

    def d3grad_gap(self, model: ArmModel, q: Array, dq: Array, ddq: Array, d3q: Array) -> Array:
        """d³/dt³ ∇g(q) along (q̇, q̈, q⁽³⁾), (m, n)."""
        return self.normals @ model.d3jac_tip(q, dq, ddq, d3q)

    def wrench(self, lambda_: Array) -> Array:
        """Total contact force on the tip Σ λ_i n_i, (2,) [N]."""
        return self.normals.T @ lambda_
