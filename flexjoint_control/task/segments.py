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

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.jit import njit
from flexjoint_control.task.blends import blend_jet
from flexjoint_control.task.geometry import circle_jet, project_on_faces
from flexjoint_control.task.plan import frame_to_p, frame_to_X

__all__ = ["KINDS", "segment_jets"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Segment kinds, code = index.
KINDS = ("free", "face", "approach", "impact", "takeoff")
FREE, FACE, APPROACH, IMPACT, TAKEOFF = range(5)

#: Layout of a segment's integer record ``seg_i``.
I_KIND, I_BLEND, I_NS, I_S, I_NR, I_NREM, I_REM = 0, 1, 2, 3, 5, 6, 7
SEG_I_SIZE = 9
#: Layout of its float record ``seg_f``: the blend's end, the approach depth, the frame of S.
F_BLEND_END, F_DEPTH, F_FRAME = 0, 1, 2
SEG_F_SIZE = 12


@njit
def segment_jets(
    circle: Array,
    poly: Array,
    seg_i: IntArray,
    seg_f: Array,
    blend: Array,
    t: float,
    p_out: Array,
    star_out: Array,
) -> int:
    """Task jets of the segment at t: p_d into ``p_out`` and, on an impact segment, p_d* into
    ``star_out`` ((5, 2) each). Returns 1 if p_d* was written, 0 if not, −1 if a projection
    met parallel disjoint faces (the caller raises).

    ``circle`` is :attr:`~.geometry.Circle.data`, ``poly`` :attr:`~.geometry.Polygon.data`,
    ``blend`` :attr:`~.blends.Blend7.data` (empty without a blend), ``seg_i`` / ``seg_f`` the
    records laid out above (:meth:`~.supervisor.PhaseMachine` builds them).
    """
    kind = seg_i[I_KIND]
    rows = p_out.shape[0]
    if kind == FREE:
        circle_jet(circle, t, p_out)
        return 0
    if kind == FACE:
        if seg_i[I_BLEND] and t < seg_f[F_BLEND_END]:
            blend_jet(blend, t, p_out)
            return 0
        circle_jet(circle, t, star_out)  # scratch
        if project_on_faces(poly, seg_i[I_S:I_S + seg_i[I_NS]], star_out, p_out):
            return -1
        return 0
    frame = seg_f[F_FRAME:F_FRAME + 10]
    if kind == APPROACH:
        X = np.empty((rows, 2))
        blend_jet(blend, t, X)
        frame_to_p(frame, X, p_out)
        return 0
    if kind == IMPACT:
        X = np.empty((rows, 2))
        blend_jet(blend, t, X)
        X_star = X.copy()
        for j in range(seg_i[I_NS]):
            for k in range(rows):
                X[k, j] = 0.0  # q_d on the boundary after t₀ (Section 3.3)
                X_star[k, j] = 0.0
            X_star[0, j] = -seg_f[F_DEPTH]  # q_d* keeps the target of (7)
        frame_to_p(frame, X, p_out)
        frame_to_p(frame, X_star, star_out)
        return 1
    # TAKEOFF: the projected nominal on the remaining set, in the frame of released + remaining
    nominal = np.empty((rows, 2))
    circle_jet(circle, t, nominal)
    projected = np.empty((rows, 2))
    if project_on_faces(poly, seg_i[I_REM:I_REM + seg_i[I_NREM]], nominal, projected):
        return -1
    X = np.empty((rows, 2))
    frame_to_X(frame, projected, X)
    nr = seg_i[I_NR]
    if t < seg_f[F_BLEND_END]:
        released = np.empty((rows, nr))
        blend_jet(blend, t, released)
        for k in range(rows):
            for j in range(nr):
                X[k, j] = released[k, j]
    frame_to_p(frame, X, p_out)
    return 0

