"""The simulated arm as one block: state in, torque in, next state and contract outputs out."""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_common.config import InitialState
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import ArmModel, build_model
from flexjoint_common.sample import Sample
from flexjoint_common.schema import ConfigError
from flexjoint_sim.config import IntegratorParams
from flexjoint_sim.moreau_jean import MoreauJean
from flexjoint_sim.state import PlantState, StepResult, frozen_array, make_state, make_step_result
from flexjoint_sim.step_two_link import TwoLinkKernel

if TYPE_CHECKING:
    from flexjoint_sim.config import SimConfig

__all__ = ["Plant"]

Array = NDArray[np.float64]

_STATE_FIELDS = ("q", "dq", "theta", "dtheta")
_F64 = np.dtype(np.float64)
_frombuffer = np.frombuffer
_pack2 = struct.Struct("2d").pack
_SAMPLE_SET = tuple(Sample.__dict__[f.name].__set__ for f in dataclasses.fields(Sample))


def make_sample(*values: Any) -> Sample:
    """``Sample(*values)`` (positional, in field order) without the frozen ``__init__``."""
    s: Any = object.__new__(Sample)
    for setter, value in zip(_SAMPLE_SET, values, strict=True):
        setter(s, value)
    return s


class Plant:
    """Flexible-joint arm with frictionless unilateral constraints, eq. (1), stepped by Moreau–Jean.

    ::

        M(q) q̈ + C(q, q̇) q̇ + G(q) + K(q − θ) = ∇g(q)ᵀ λ        (links)
        J θ̈ + K(θ − q) = U                                        (motors)
        0 ≤ g(q) ⊥ λ ≥ 0,   ġ(t⁺) = −e ġ(t⁻) at impacts           (Newton)

    Discretised by the Moreau–Jean θ-scheme of :mod:`flexjoint_sim.moreau_jean` with step h:
    Newton's law with the constraint Jacobian at the end of the step, and (``integrator.
    projection``) the direct projection of q onto the admissible set, so that the gaps it
    reports are ≥ −1e-12 m and, in persistent contact, within ±1e-12 m.

    ======== ================================================================================
    state    :class:`PlantState` (t, q, q̇, θ, θ̇, contact memory), a value: the plant holds none
    input    ``U`` [N m], (n,), finite, held over the step (not saturated here: the simulator's
             command gate does that); ``brake``: motor brakes engaged (θ held, θ̇ = 0, U unused)
    output   :class:`StepResult`: next state, applied U, ``impulse`` [N s], ``lambda_`` [N],
             ``active`` set and the LCP report; :meth:`sample`: the CONTRACT's four topics
    ======== ================================================================================

    For :class:`~flexjoint_common.model.TwoLinkArm` with half-planes the step runs in the
    plain-float :class:`~flexjoint_sim.step_two_link.TwoLinkKernel` (``fast=None`` selects it
    automatically, ``fast=False`` forces the generic numpy path); both give the same result
    (``test/test_kernel_equivalence.py``).
    """

    def __init__(
        self,
        model: ArmModel,
        constraints: HalfPlaneSet,
        integrator: IntegratorParams,
        *,
        fast: bool | None = None,
    ) -> None:
        self.model = model
        self.constraints = constraints
        self.integrator = integrator
        self.h = integrator.h
        self.h_ns = round(integrator.h * 1e9)
        self.n = model.n
        self.m = constraints.m
        self.moreau_jean = MoreauJean(model, constraints, integrator)
        supported = TwoLinkKernel.supports(model, constraints)
        if fast and not supported:
            raise ValueError(
                f"fast=True: no plain-float kernel for {type(model).__name__} with "
                f"{type(constraints).__name__}"
            )
        self.kernel: TwoLinkKernel | None = (
            TwoLinkKernel(model, constraints, integrator)  # type: ignore[arg-type]
            if supported and fast is not False
            else None
        )
        self._zero_n = frozen_array(np.zeros(self.n))
        self._zero_m = frozen_array(np.zeros(self.m))
        self._masks: list[NDArray[np.bool_]] = []
        if self.m <= 8:  # cached active-set masks (2^m)
            for bits in range(1 << self.m):
                mask = np.array([(bits >> i) & 1 == 1 for i in range(self.m)], dtype=bool)
                mask.setflags(write=False)
                self._masks.append(mask)
        self._mask_bits = {id(mask): bits for bits, mask in enumerate(self._masks)}
        # read-only arrays straight from packed floats (np.frombuffer of bytes is read-only)
        self._pack_n: Callable[..., bytes] = struct.Struct(f"{self.n}d").pack
        self._pack_m: Callable[..., bytes] = struct.Struct(f"{self.m}d").pack
        self._shape_n = (self.n,)
        self._inv_h = self.inv_h = 1.0 / self.h  # λ = P / h as P · inv_h

    def next_time(self, t: float) -> float:
        """t_{k+1} = (k + 1)·h on the integer-nanosecond grid, as the nodes stamp samples.

        Computed from the index k, not by accumulating t + h, so that a headless run and a
        lockstep run over DDS (stamps k·h_ns, t = stamp / 1e9) see bit-identical times.
        """
        k = round(t * 1e9 / self.h_ns)
        return (k + 1) * self.h_ns / 1e9

    @classmethod
    def from_config(cls, cfg: SimConfig, *, fast: bool | None = None) -> Plant:
        """The plant of a validated :class:`~flexjoint_sim.config.SimConfig`."""
        return cls(
            build_model(cfg.arm),
            HalfPlaneSet.from_params(cfg.constraints),
            cfg.integrator,
            fast=fast,
        )

    # -- state -----------------------------------------------------------------------------------
    def initial_state(self, initial: InitialState, t: float = 0.0) -> PlantState:
        """The state of ``arm.initial``; checks sizes, finiteness and admissibility g(q) ≥ −tol.

        Raises :class:`~flexjoint_common.schema.ConfigError` (a ValueError) naming the key.
        """
        if not isinstance(initial, InitialState):
            raise ConfigError(
                "arm.initial", f"expected an InitialState, got {type(initial).__name__}"
            )
        if not (isinstance(t, (int, float)) and math.isfinite(t)):
            raise ValueError(f"t: must be a finite number, got {t!r}")
        values = {}
        for name in _STATE_FIELDS:
            raw = getattr(initial, name)
            key = f"arm.initial.{name}"
            if raw is None:
                if name in ("q", "theta"):
                    raise ConfigError(key, "missing required key")
                raw = (0.0,) * self.n
            values[name] = self._vector(raw, key, ConfigError)
        self._check_admissible(values["q"], "arm.initial.q", ConfigError)
        return PlantState(float(t), *(frozen_array(values[k]) for k in _STATE_FIELDS))

    def check_state(self, state: PlantState) -> None:
        """Raise ValueError naming the field if ``state`` has wrong sizes or non-finite values."""
        if not isinstance(state, PlantState):
            raise ValueError(f"state: expected a PlantState, got {type(state).__name__}")
        if not (isinstance(state.t, (int, float)) and math.isfinite(state.t)):
            raise ValueError(f"state.t: must be a finite number, got {state.t!r}")
        for name in _STATE_FIELDS:
            self._vector(getattr(state, name), f"state.{name}", ValueError)

    def energy(self, state: PlantState) -> float:
        """Total mechanical energy: kinetic + gravity + spring [J] (for tests and diagnostics)."""
        return self.model.energy(state.q, state.dq, state.theta, state.dtheta)

    # -- the step --------------------------------------------------------------------------------
    def step(self, state: PlantState, U: ArrayLike, *, brake: bool = False) -> StepResult:
        """Advance ``state`` by h under the torque U [N m] (or with the motor brakes engaged).

        U must be n finite numbers (it is validated even when braked, where it is not applied);
        a bad U or state raises ValueError naming the problem, and so does a step whose result
        overflows. A failed LCP does not raise: it is reported in ``result.lcp.status``.
        """
        kernel = self.kernel
        if kernel is None:
            return self._step_generic(state, self._torque(U), bool(brake))
        # hot path (bench/plant_step.py): cheap checks first, the detailed ones only on failure
        if type(U) is np.ndarray and U.dtype == _F64 and U.shape == self._shape_n:
            u1, u2 = U.tolist()
            if not math.isfinite(u1 + u2):
                self._torque(U)  # raises naming the entry
        else:
            u1, u2 = self._torque(U)
        try:
            q1, q2 = state.q.tolist()
            v1, v2 = state.dq.tolist()
            t1, t2 = state.theta.tolist()
            w1, w2 = state.dtheta.tolist()
            t = state.t
            finite = math.isfinite(q1 + q2 + v1 + v2 + t1 + t2 + w1 + w2 + t)
        except (AttributeError, TypeError, ValueError):
            finite = False
        if not finite:
            self.check_state(state)  # raises with the field's name
            q1, q2 = np.asarray(state.q, dtype=float).tolist()  # e.g. lists or tuples
            v1, v2 = np.asarray(state.dq, dtype=float).tolist()
            t1, t2 = np.asarray(state.theta, dtype=float).tolist()
            w1, w2 = np.asarray(state.dtheta, dtype=float).tolist()
            t = float(state.t)
        memory = state.contact
        held = 0 if memory is None else self.contact_bits(memory)
        (nq1, nq2, nv1, nv2, nt1, nt2, nw1, nw2, impulse, mask, lcp, contact) = kernel.step(
            q1, q2, v1, v2, t1, t2, w1, w2, u1, u2, brake, held
        )
        # the percussions are ≥ 0 by construction (kernel, LCP) and finite when the state is:
        # v⁺ = v_free + S⁻¹∇gᵀP with ∇g ≠ 0 on every active row (A > 0 or the LCP fails to 0)
        if not math.isfinite(nq1 + nq2 + nv1 + nv2 + nt1 + nt2 + nw1 + nw2):
            raise _overflow(t, (u1, u2))
        fb, pk = _frombuffer, self._pack_n
        if impulse is None:
            P = lam = self._zero_m
        else:
            pm, inv_h = self._pack_m, self._inv_h
            P = fb(pm(*impulse))
            lam = fb(pm(*[p * inv_h for p in impulse]))
        masks = self._masks
        new = make_state(
            self.next_time(t),
            fb(pk(nq1, nq2)),
            fb(pk(nv1, nv2)),
            fb(pk(nt1, nt2)),
            fb(pk(nw1, nw2)),
            masks[contact] if masks else self._mask(contact),
        )
        active = masks[mask] if masks else self._mask(mask)
        U_applied = self._zero_n if brake else fb(pk(u1, u2))
        return make_step_result(new, U_applied, P, lam, active, lcp)

    def _step_generic(self, state: PlantState, u: tuple[float, ...], brake: bool) -> StepResult:
        self.check_state(state)
        state = PlantState(
            float(state.t),
            *(np.asarray(getattr(state, k), dtype=float) for k in _STATE_FIELDS),
            self._contact_mask(state.contact),
        )
        result = self.moreau_jean.step(state, np.array(u), brake)
        result = dataclasses.replace(
            result, state=dataclasses.replace(result.state, t=self.next_time(state.t))
        )
        new = result.state
        if not (
            all(np.all(np.isfinite(getattr(new, k))) for k in _STATE_FIELDS)
            and np.all(np.isfinite(result.impulse))
        ):
            raise _overflow(state.t, u)
        return result

    # -- outputs ---------------------------------------------------------------------------------
    def sample(self, state: PlantState, result: StepResult | None = None) -> Sample:
        """The CONTRACT outputs at ``state``: joint, motor and constraint states, contact wrench.

        ``U`` and ``lambda_`` come from the step that ended at ``state`` (zeros without one, and
        U is zero when that step was braked).
        """
        if result is None:
            U, lambda_ = self._zero_n, self._zero_m
        else:
            U, lambda_ = result.U, result.lambda_
        kernel = self.kernel
        if kernel is not None:
            try:
                q1, q2 = state.q.tolist()
                v1, v2 = state.dq.tolist()
                t1, t2 = state.theta.tolist()
                lam = lambda_ if lambda_ is not self._zero_m else None
            except (AttributeError, TypeError, ValueError):
                pass  # not arrays of the right size: the generic path says what is wrong
            else:
                tau1, tau2, gaps, rates, fx, fy = kernel.outputs(q1, q2, v1, v2, t1, t2, lam)
                fb, pk, pm = _frombuffer, self._pack_n, self._pack_m
                return make_sample(
                    float(state.t), state.q, state.dq, fb(pk(tau1, tau2)), state.theta,
                    state.dtheta, U, fb(pm(*gaps)), fb(pm(*rates)), lambda_, fb(_pack2(fx, fy)),
                )  # fmt: skip
        model, cons = self.model, self.constraints
        q, dq = np.asarray(state.q, dtype=float), np.asarray(state.dq, dtype=float)
        theta = np.asarray(state.theta, dtype=float)
        return Sample(
            t=float(state.t),
            q=q,
            dq=dq,
            tau_spring=frozen_array(model.K @ (theta - q)),
            theta=theta,
            dtheta=np.asarray(state.dtheta, dtype=float),
            U=U,
            gap=frozen_array(cons.gap(model, q)),
            dgap=frozen_array(cons.grad_gap(model, q) @ dq),
            lambda_=lambda_,
            wrench=frozen_array(cons.wrench(lambda_)),
        )

    # -- validation helpers ----------------------------------------------------------------------
    def _torque(self, U: Any) -> tuple[float, ...]:
        """U as n finite floats, or ValueError saying what is wrong."""
        n = self.n
        if isinstance(U, np.ndarray):
            if U.shape != (n,):
                raise ValueError(f"U: expected shape ({n},) (one torque per joint), got {U.shape}")
            if U.dtype.kind not in "fiu":
                raise ValueError(f"U: expected real numbers, got dtype {U.dtype}")
            values = U.tolist()
        elif isinstance(U, (list, tuple)):
            if len(U) != n:
                raise ValueError(f"U: expected {n} torques (one per joint), got {len(U)}")
            values = list(U)
        else:
            raise ValueError(f"U: expected {n} torques (a sequence or array), got {U!r}")
        out = []
        for i, x in enumerate(values):
            if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
                raise ValueError(f"U[{i}]: expected a real number, got {x!r}")
            x = float(x)
            if not math.isfinite(x):
                raise ValueError(f"U[{i}]: must be finite, got {x}")
            out.append(x)
        return tuple(out)

    def _vector(self, raw: Any, key: str, error: type[ValueError]) -> Array:
        try:
            v = np.asarray(raw, dtype=float)
        except (TypeError, ValueError):
            raise _make(error, key, f"expected {self.n} numbers, got {raw!r}") from None
        if v.shape != (self.n,):
            raise _make(
                error, key, f"expected {self.n} entries (one per joint), got shape {v.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise _make(error, f"{key}[{bad[0]}]", f"must be finite, got {v[bad[0]]}")
        return v

    def _check_admissible(self, q: Array, key: str, error: type[ValueError]) -> None:
        tol = self.integrator.activation_tolerance
        gap = self.constraints.gap(self.model, q)
        for name, g in zip(self.constraints.names, gap, strict=True):
            if g < -tol:
                p = self.model.tip(q)
                raise _make(
                    error,
                    key,
                    f"inadmissible: tip at ({p[0]:.6g}, {p[1]:.6g}) m violates constraint "
                    f"'{name}' (gap {g:.6g} m < -{tol:g} m)",
                )

    def _contact_mask(self, contact: Any) -> NDArray[np.bool_] | None:
        """``PlantState.contact`` as an (m,) bool array, or None (no memory)."""
        if contact is None:
            return None
        c = np.asarray(contact, dtype=bool)
        if c.shape != (self.m,):
            raise ValueError(f"state.contact: expected {self.m} flags, got shape {c.shape}")
        return c

    def _bits_of(self, contact: Any) -> int:
        """The bit mask of ``PlantState.contact`` (validated)."""
        c = self._contact_mask(contact)
        return 0 if c is None else sum(1 << i for i, flag in enumerate(c.tolist()) if flag)

    def _mask(self, bits: int) -> NDArray[np.bool_]:
        mask = np.array([(bits >> i) & 1 == 1 for i in range(self.m)], dtype=bool)
        mask.setflags(write=False)
        return mask

    # -- contact memory as the kernel's bit mask (callers that run the kernel themselves) ------
    def contact_bits(self, contact: Any) -> int:
        """``PlantState.contact`` as the kernel's bit mask (bit i: constraint i held); the
        plant's own cached masks map straight to their bits."""
        bits = self._mask_bits.get(id(contact))
        return self._bits_of(contact) if bits is None else bits

    def contact_memory(self, bits: int) -> NDArray[np.bool_]:
        """The read-only ``PlantState.contact`` of a bit mask (the plant's cached one)."""
        return self._masks[bits] if self._masks else self._mask(bits)


def _overflow(t: float, u: tuple[float, ...]) -> ValueError:
    return ValueError(
        f"step from t = {t:.6f} s produced a non-finite state (overflow: U = {list(u)} or the "
        "state is far outside the physical range)"
    )


def _make(error: type[ValueError], key: str, reason: str) -> ValueError:
    if error is ConfigError:
        return ConfigError(key, reason)
    return error(f"{key}: {reason}")
