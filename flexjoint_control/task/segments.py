"""The desired motion of a phase as numbers, and its per-sample evaluation (compiled kernel).

:class:`~.supervisor.PhaseMachine` builds a segment at each phase change (a blend, a face, a
frame of special coordinates); every sample then evaluates the segment's task-space jets p_d
and, on an impact phase, p_d* (Section 3.3). :func:`segment_jets` is that evaluation on plain
arrays, so that the phase machine and the compiled closed loop (:mod:`.compiled_loop`) run the same
code: the nominal circle (:func:`~.geometry.circle_jet`), its projection on a face
(:func:`~.geometry.project_on_faces`), the degree-7 blends (:func:`~.blends.blend_jet`) and the
special coordinates X = T p + c of the set being reached (:func:`~.task.frame_to_p`).

Kinds, as in :mod:`.supervisor`: ``free`` (the nominal), ``face`` (a blend from the state at t_f
into the projected nominal, then the projected nominal on S), ``approach`` (the blend (7)–(9) in
the frame of S), ``impact`` (the approach blend with the gaps of the new set on the boundary
for q_d and at −ν V^{1/2}(τ₀) for q_d*), ``takeoff`` (the projected nominal on the remaining
set, the released gaps following the profile (19) until the blend's end).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.jit import njit
from flexjoint_control.task.blends import blend_jet
from flexjoint_control.task.geometry import circle_jet, project_on_faces
from flexjoint_control.task.plan import frame_to_p, frame_to_X

__all__ = ["KINDS", "Segment", "segment_jets"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Segment kinds, code = index.
KINDS = ("free", "face", "approach", "impact", "takeoff")
FREE, FACE, APPROACH, IMPACT, TAKEOFF = range(5)



class Segment(NamedTuple):
    """A segment as :func:`segment_jets` takes it (numba passes it as a named tuple);
    :class:`~.phase_machine.PhaseMachine` builds one per phase change."""

    kind: int  # index in KINDS
    blended: bool  # face: a blend from the state at t_f runs until ``blend_end``
    S: IntArray  # the set reached (face, approach, impact), or released + remaining (takeoff)
    n_released: int  # takeoff: how many leading constraints of the frame are released
    remaining: IntArray  # takeoff: the set that stays
    blend_end: float  # the end of the face or take-off blend
    depth: float  # impact: the approach target's depth ν V^{1/2}(τ₀) of (7)
    frame: Array  # :attr:`~.plan.FaceFrame.data` of S, (10,)
    blend: Array  # :attr:`~.blends.Blend7.data` (empty without a blend)


@njit
def segment_jets(
    circle: Array,
    poly: Array,
    kind: int,
    blended: bool,
    S: IntArray,
    n_released: int,
    remaining: IntArray,
    blend_end: float,
    depth: float,
    frame: Array,
    blend: Array,
    t: float,
    p_out: Array,
    star_out: Array,
) -> int:
    """Task jets of the segment at t: p_d into ``p_out`` and, on an impact segment, p_d* into
    ``star_out`` ((5, 2) each). Returns 1 if p_d* was written, 0 if not, −1 if a projection
    met parallel disjoint faces (the caller raises).

    ``circle`` is :attr:`~.geometry.Circle.data`, ``poly`` :attr:`~.geometry.Polygon.data`;
    ``kind`` … ``blend`` are the fields of a :class:`Segment` (``segment_jets(circle, poly,
    *segment, t, p_out, star_out)``: scalars and arrays, which numba's dispatcher types fastest).
    """
    rows = p_out.shape[0]
    if kind == FREE:
        circle_jet(circle, t, p_out)
        return 0
    if kind == FACE:
        if blended and t < blend_end:
            blend_jet(blend, t, p_out)
            return 0
        circle_jet(circle, t, star_out)  # scratch
        if project_on_faces(poly, S, star_out, p_out):
            return -1
        return 0
    if kind == APPROACH:
        X = np.empty((rows, 2))
        blend_jet(blend, t, X)
        frame_to_p(frame, X, p_out)
        return 0
    if kind == IMPACT:
        X = np.empty((rows, 2))
        blend_jet(blend, t, X)
        X_star = X.copy()
        for j in range(S.shape[0]):
            for k in range(rows):
                X[k, j] = 0.0  # q_d on the boundary after t₀ (Section 3.3)
                X_star[k, j] = 0.0
            X_star[0, j] = -depth  # q_d* keeps the target of (7)
        frame_to_p(frame, X, p_out)
        frame_to_p(frame, X_star, star_out)
        return 1
    # TAKEOFF: the projected nominal on the remaining set, in the frame of released + remaining
    nominal = np.empty((rows, 2))
    circle_jet(circle, t, nominal)
    projected = np.empty((rows, 2))
    if project_on_faces(poly, remaining, nominal, projected):
        return -1
    X = np.empty((rows, 2))
    frame_to_X(frame, projected, X)
    nr = n_released
    if t < blend_end:
        released = np.empty((rows, nr))
        blend_jet(blend, t, released)
        for k in range(rows):
            for j in range(nr):
                X[k, j] = released[k, j]
    frame_to_p(frame, X, p_out)
    return 0

