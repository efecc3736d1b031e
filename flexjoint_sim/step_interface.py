"""The plant's compiled step as a loop compiled around it calls it (one documented interface).

:mod:`.step_two_link` keeps its kernels private; a caller that compiles its own loop around them
(:mod:`flexjoint_control.headless.compiled_loop`) uses these names, with the constants and planes
of :attr:`.step_two_link.TwoLinkKernel.compiled_arguments`:

- :func:`step` ``(q1, q2, v1, v2, θ1, θ2, ω1, ω2, U1, U2, brake, held, consts, planes)`` → the
  state at k + 1 (q, v, θ, ω), the impulse (``kind``, row ``ia`` with ``za``, row ``ib`` with
  ``zb``; ``ib < 0``: one row), the active mask, the contact memory, ``status``
  (:data:`UNSUPPORTED`: the step needs the generic solvers of :class:`~.plant.Plant`), the LCP
  method, residual and size;
- :func:`outputs` ``(q1, q2, v1, v2, θ1, θ2, λ, consts, planes)`` → (τ1, τ2, f_x, f_y, gaps and
  gap rates); an empty λ gives no wrench.
"""

from flexjoint_sim.step_two_link import _IMP_NONE, _IMP_ROWS, _UNSUPPORTED, _outputs, _step

__all__ = ["IMPULSE_NONE", "IMPULSE_ROWS", "UNSUPPORTED", "outputs", "step"]

step = _step
outputs = _outputs
#: the impulse of a step: no active row; rows ``ia`` (and ``ib``) with za (zb), zeros elsewhere
IMPULSE_NONE, IMPULSE_ROWS = _IMP_NONE, _IMP_ROWS
#: status of a step the compiled kernel does not cover
UNSUPPORTED = _UNSUPPORTED
