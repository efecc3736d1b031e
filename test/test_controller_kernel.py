"""The plain-float two-link controller kernel equals the generic numpy controller.

Both evaluate the same expressions of (4)–(6), (15) in nearly the same order; they differ in
the 2 × 2 inverses (closed form versus LAPACK's LU for M⁻¹ and for the Delassus solve) and in
the summation order of a few dot products. Each of these is backward stable, so the results
agree to a few ulps times the conditioning: cond(M) ≤ ~30 on the workspace and cond(A) of the
floor/wall Delassus matrix ≤ ~1e2 away from the arm's singularity (|sin q₂| ≥ 0.2 here), and the
cancellations in K(q̃ − θ̃⁰) and U_r − (1 + K_f)P_d + K_fP_q, which lose digits relative to their
operands ‖K‖·|θ| and (1 + K_f)|P_d| rather than to the result. Observed over 6000 random cases
of these generators: ≤ 5e-14 norm-wise relative (λ_d, through cond(A)), ≤ 1.5e-14 for U_r, U,
V. Asserted: 1e-12 relative to the reference's norm, floored at 1 (N·m, rad, N, J) so that
results near zero are compared on the scale of their operands.
"""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flexjoint_common import jit
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import TwoLinkArm, build_model
from flexjoint_common.sample import Sample
from flexjoint_control.config import load_control_config
from flexjoint_control.headless.runner import load_run_config, trace
from flexjoint_control.law import law_two_link as kernel_two_link
from flexjoint_control.law.controllers import FlexibleController, RigidController
from flexjoint_control.law.law_two_link import TwoLinkControlKernel
from flexjoint_control.law.signals import Command, Law, Reference
from flexjoint_control.task.plan import TaskPlan

CONFIG = "config/paper.yaml"
RTOL = 1e-12
SEED = 47
CONTROLLERS = (FlexibleController, RigidController)
NEAR = ("free", "floor", "wall", "corner")
#: (law, force set): every branch of the Reference the kernel covers
CASES = (
    (Law.FREE, ()),
    (Law.CONSTRAINED, ()),
    (Law.CONSTRAINED, (0,)),
    (Law.CONSTRAINED, (1,)),
    (Law.CONSTRAINED, (0, 1)),
    (Law.CONSTRAINED, (1, 0)),
    (Law.TRANSITION, ()),
)


@pytest.fixture(scope="module")
def setup():
    cfg = load_control_config(CONFIG)
    model = build_model(cfg.arm)
    constraints = HalfPlaneSet.from_params(cfg.constraints)
    plan = TaskPlan(cfg.task, constraints, model, elbow=-1.0)
    return cfg, model, constraints, plan


def pair(cls, model, constraints, params):
    fast, generic = cls(model, constraints, params), cls(model, constraints, params, fast=False)
    assert fast.kernel is not None and generic.kernel is None
    return fast, generic


def close(a, b, scale: float = 1.0) -> bool:
    """Norm-wise relative agreement, with ``scale`` as the floor of the reference norm."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b), initial=0.0)) <= RTOL * max(
        float(np.max(np.abs(b), initial=0.0)), scale
    )


def assert_same(fast, generic, sample: Sample, ref: Reference) -> Command:
    """The kernel covers (sample, ref), and its Command equals the generic path's."""
    kernel = fast.kernel.rigid if isinstance(fast, RigidController) else fast.kernel.flexible
    direct = kernel(sample, ref)
    assert direct is not None, "the kernel fell back to the generic path"
    a = fast.compute(sample, ref)
    b = generic.compute(sample, ref)
    assert type(a) is Command
    for name in ("U", "U_r", "theta_d", "lambda_d"):
        x, y = getattr(a, name), getattr(b, name)
        assert type(x) is np.ndarray and x.dtype == y.dtype and x.shape == y.shape, name
        assert x.flags.writeable == y.flags.writeable, name
        assert close(x, y), (name, x, y)
        assert np.array_equal(getattr(direct, name), x), name
    assert a.U is not a.U_r and b.U is not b.U_r
    assert type(a.V) is float and close(a.V, b.V), (a.V, b.V)
    if jit.ENABLED:  # the compiled kernel gives the interpreted one's bits
        twin = interpreted_twin(fast)
        method = "rigid" if isinstance(fast, RigidController) else "flexible"
        with interpreted():
            c = getattr(twin, method)(sample, ref)
        assert bits(c) == bits(direct), (bits(c), bits(direct))
    return b


# -- compiled versus interpreted -------------------------------------------------------------------
#: the kernel module's @njit functions
NJIT = ("_delassus", "_solve", "_ur_rates", "_terms", "flexible_kernel", "rigid_kernel")
_twins: dict[int, tuple[FlexibleController, TwoLinkControlKernel]] = {}


@contextmanager
def interpreted() -> Iterator[None]:
    """The kernel module as with ``FLEXJOINT_JIT=0``, in this process: each compiled function
    replaced by its Python original (``py_func``, so that callers reach the originals of the
    inner ones too), lists of floats for the constants and jets."""
    saved = {name: getattr(kernel_two_link, name) for name in (*NJIT, "ENABLED")}
    try:
        for name in NJIT:
            setattr(kernel_two_link, name, saved[name].py_func)
        kernel_two_link.ENABLED = False
        yield
    finally:
        for name, value in saved.items():
            setattr(kernel_two_link, name, value)


def interpreted_twin(ctrl: FlexibleController) -> TwoLinkControlKernel:
    """The kernel of ``ctrl`` built as with ``FLEXJOINT_JIT=0`` (constants in lists)."""
    hit = _twins.get(id(ctrl))
    if hit is None or hit[0] is not ctrl:
        with interpreted():
            twin = TwoLinkControlKernel(ctrl.model, ctrl.constraints, ctrl.gains)
        assert type(twin._c) is list and type(ctrl.kernel._c) is np.ndarray
        hit = _twins[id(ctrl)] = (ctrl, twin)
    return hit[1]


def bits(cmd: Command | None) -> tuple | None:
    """A Command's floats as bytes (U, U_r, θ_d, λ_d) and hex (V): equal iff bit for bit."""
    if cmd is None:
        return None
    V = cmd.V
    assert type(V) is float
    return (cmd.U.tobytes(), V.hex(), cmd.U_r.tobytes(), cmd.theta_d.tobytes(),
            cmd.lambda_d.tobytes())  # fmt: skip


def random_q(rng, model, near: str) -> np.ndarray:
    """Joint angles with the tip near ``near`` (free | floor | wall | corner), off singularity."""
    while True:
        if near == "free":
            p = rng.uniform([0.2, 0.1], [0.65, 0.6])
        elif near == "floor":
            p = np.array([rng.uniform(0.2, 0.65), rng.uniform(-2e-4, 5e-4)])
        elif near == "wall":
            p = np.array([0.7 + rng.uniform(-5e-4, 2e-4), rng.uniform(0.1, 0.5)])
        else:
            p = np.array([0.7, 0.0]) + rng.uniform([-5e-4, -2e-4], [2e-4, 5e-4])
        q = model.ik(p, elbow=-1.0)
        if abs(math.sin(q[1])) >= 0.2:
            return q


def make_sample(model, constraints, q, dq, theta, dtheta, lambda_, t=0.0) -> Sample:
    """A Sample as the plant publishes it (spring torque, gaps and rates from the state)."""
    q, dq, theta, dtheta = (np.asarray(x, dtype=float) for x in (q, dq, theta, dtheta))
    lambda_ = np.asarray(lambda_, dtype=float)
    return Sample(
        t,
        q,
        dq,
        model.K @ (theta - q),
        theta,
        dtheta,
        np.zeros(model.n),
        constraints.gap(model, q),
        constraints.grad_gap(model, q) @ dq,
        lambda_,
        constraints.normals.T @ lambda_,
    )


def random_sample(rng, model, constraints, near: str, still: bool = False) -> Sample:
    q = random_q(rng, model, near)
    dq = np.zeros(2) if still else rng.uniform(-2.0, 2.0, 2)
    theta = q + rng.uniform(-0.05, 0.05, 2)
    dtheta = np.zeros(2) if still else dq + rng.uniform(-1.0, 1.0, 2)
    lam = rng.uniform(0.0, 30.0, constraints.m) * (rng.random(constraints.m) < 0.8)
    return make_sample(model, constraints, q, dq, theta, dtheta, lam, float(rng.uniform(0, 60)))


def random_jet(rng, q0: np.ndarray) -> np.ndarray:
    """A random smooth joint jet (q, q̇, q̈, q⁽³⁾, q⁽⁴⁾) near q0."""
    jet = rng.standard_normal((5, 2)) * np.array([[0.05], [1.0], [5.0], [30.0], [200.0]])
    jet[0] += q0
    return jet


def task_jet(rng, plan) -> np.ndarray:
    """q_d of the task: the nominal circle, or its projection onto a face (TaskPlan jets)."""
    t = float(rng.uniform(0.0, 5.0))  # the reachable half of the circle
    kind = rng.integers(3)
    if kind == 0:
        return plan.joint_jet(plan.nominal(t))
    S = ((0,), (1,), (0, 1))[int(rng.integers(3))]
    return plan.joint_jet(plan.projected(t, S))


def make_ref(rng, plan, sample: Sample, law: Law, S: tuple[int, ...], m: int) -> Reference:
    near_q = sample.q if rng.random() < 0.5 else sample.theta
    q_d = random_jet(rng, near_q) if rng.random() < 0.5 else task_jet(rng, plan)
    q_star = None
    if law is Law.TRANSITION and rng.random() < 0.8:
        q_star = random_jet(rng, near_q) if rng.random() < 0.5 else task_jet(rng, plan)
    target = rng.uniform(0.0, 20.0, m) if rng.random() < 0.8 else None
    rates = (None, None)
    if target is not None and rng.random() < 0.5:  # a prescribed force profile λ*(t)
        rates = (rng.uniform(-50.0, 50.0, m), rng.uniform(-500.0, 500.0, m))
    return Reference(sample.t, q_d, law, q_star, S, target, None, None, *rates)


@pytest.mark.parametrize("cls", CONTROLLERS, ids=["flexible", "rigid"])
@pytest.mark.parametrize("law, S", CASES, ids=[f"{law.value}-{S}" for law, S in CASES])
def test_kernel_equals_generic_random_states_and_references(setup, cls, law, S):
    cfg, model, constraints, plan = setup
    fast, generic = pair(cls, model, constraints, cfg.control)
    rng = np.random.default_rng([SEED, CASES.index((law, S)), CONTROLLERS.index(cls)])
    for k in range(120):
        sample = random_sample(rng, model, constraints, NEAR[k % 4], still=k % 10 == 0)
        ref = make_ref(rng, plan, sample, law, S, constraints.m)
        b = assert_same(fast, generic, sample, ref)
        if S and law is Law.CONSTRAINED:
            assert np.all(b.lambda_d[list(S)] != 0.0)  # the (15) branch really ran
        else:
            assert not b.lambda_d.any()


@pytest.mark.parametrize("cls", CONTROLLERS, ids=["flexible", "rigid"])
def test_kernel_equals_generic_degenerate_inputs(setup, cls):
    """Zero velocities, zero errors, zero forces, the tip exactly at the corner, no targets."""
    cfg, model, constraints, _ = setup
    fast, generic = pair(cls, model, constraints, cfg.control)
    z = np.zeros(2)
    corner = model.ik(np.array([0.7, 0.0]), elbow=-1.0)
    home = np.array(cfg.arm.initial.q)
    # static equilibrium at the corner with λ = ν_p: U = G − ∇gᵀλ, θ = q + K⁻¹U
    lam = np.array(cfg.control.nu_p)
    U_eq = model.G(corner) - constraints.grad_gap(model, corner).T @ lam
    pressed = make_sample(model, constraints, corner, z, corner + model.K_inv @ U_eq, z, lam)
    rest = make_sample(model, constraints, home, z, home, z, np.zeros(2))
    at_corner = make_sample(model, constraints, corner, z, corner, z, np.zeros(2))
    still_jet = lambda q: np.vstack([q, np.zeros((4, 2))])  # noqa: E731
    for sample in (pressed, rest, at_corner):
        for law, S in CASES:
            for q_d in (still_jet(sample.q), still_jet(sample.theta), still_jet(corner)):
                for target in (None, np.zeros(2), lam):
                    q_star = q_d if law is Law.TRANSITION else None
                    ref = Reference(0.0, q_d, law, q_star, S, target)
                    assert_same(fast, generic, sample, ref)
                    if law is Law.TRANSITION:  # q_star omitted: U_t on q_d itself
                        assert_same(fast, generic, sample, replace(ref, q_star=None))


def test_kernel_equals_generic_stiffness_coupling_and_gains(setup):
    """A full (non-diagonal) SPD stiffness, other motor inertias and gains: the kernel reads
    the model's K, K⁻¹, J and the controller's gains, nothing of the paper's values."""
    cfg, _, constraints, plan = setup
    arm = replace(cfg.arm, stiffness=(2000.0, 300.0, 300.0, 900.0), motor_inertias=(0.3, 0.05))
    model = build_model(arm)
    params = replace(cfg.control, gamma_1=4.0, gamma_2=2.5, K_f=1.5)
    rng = np.random.default_rng(SEED + 1)
    for cls in CONTROLLERS:
        fast, generic = pair(cls, model, constraints, params)
        for k in range(60):
            law, S = CASES[k % len(CASES)]
            sample = random_sample(rng, model, constraints, NEAR[k % 4])
            assert_same(fast, generic, sample, make_ref(rng, plan, sample, law, S, 2))


def _record(law: str, duration: float, every: int) -> list[tuple[Sample, Reference]]:
    """(sample, reference) pairs of the headless closed loop: every ``every``-th sample and
    each one where the phase changes."""
    seen = []
    for k, (s, ref, cmd, changed) in enumerate(trace(load_run_config(CONFIG), duration, law)):
        assert np.all(np.isfinite(cmd.U)), s.t
        if k % every == 0 or changed:
            seen.append((s, ref))
    return seen


@pytest.mark.parametrize("law", ["flexible", "rigid"])
def test_kernel_equals_generic_along_the_paper_run(setup, law):
    """The closed-loop inputs of one round of the paper task (free motion, approach, impacts,
    floor, corner, force ramps and take-offs of (18)–(19)): every law the supervisor emits."""
    cfg, model, constraints, _ = setup
    cls = {"flexible": FlexibleController, "rigid": RigidController}[law]
    fast, generic = pair(cls, model, constraints, cfg.control)
    seen = _record(law, 10.5, every=5)
    laws = set()
    for sample, ref in seen:
        assert_same(fast, generic, sample, ref)
        laws.add((ref.law, ref.force_set if ref.law is Law.CONSTRAINED else ()))
    if law == "flexible":  # the round reaches every branch
        assert laws >= {
            (Law.FREE, ()),
            (Law.CONSTRAINED, ()),
            (Law.CONSTRAINED, (0,)),
            (Law.CONSTRAINED, (0, 1)),
            (Law.CONSTRAINED, (1,)),
            (Law.TRANSITION, ()),
        }, laws


# -- dispatch --------------------------------------------------------------------------------------
def test_kernel_selected_automatically_and_forced_off(setup):
    cfg, model, constraints, _ = setup
    for cls in CONTROLLERS:
        assert isinstance(cls(model, constraints, cfg.control).kernel, TwoLinkControlKernel)
        assert cls(model, constraints, cfg.control, fast=True).kernel is not None
        assert cls(model, constraints, cfg.control, fast=False).kernel is None


def test_kernel_not_used_for_other_models_or_overridden_hooks(setup):
    cfg, model, constraints, _ = setup

    class OtherArm(TwoLinkArm):  # a subclass may change the dynamics: not the exact class
        pass

    class Custom(FlexibleController):
        def torque(self, rt, s2, ddtheta_r):
            return super().torque(rt, s2, ddtheta_r) + 1.0

    other = OtherArm(cfg.arm)
    assert not TwoLinkControlKernel.supports(other, constraints)
    for cls in CONTROLLERS:
        assert cls(other, constraints, cfg.control).kernel is None
        with pytest.raises(ValueError, match="fast=True"):
            cls(other, constraints, cfg.control, fast=True)
    custom = Custom(model, constraints, cfg.control)
    assert custom.kernel is None
    with pytest.raises(ValueError, match="fast=True"):
        Custom(model, constraints, cfg.control, fast=True)
    rng = np.random.default_rng(SEED + 2)
    sample = random_sample(rng, model, constraints, "free")
    ref = Reference(0.0, random_jet(rng, sample.q), Law.FREE)
    base = FlexibleController(model, constraints, cfg.control, fast=False).compute(sample, ref)
    assert np.array_equal(custom.compute(sample, ref).U, base.U + 1.0)


def test_rebound_gains_take_the_generic_path(setup):
    """The kernel holds the gains it was built with; new gains on the controller are honoured."""
    cfg, model, constraints, _ = setup
    rng = np.random.default_rng(SEED + 3)
    sample = random_sample(rng, model, constraints, "free")
    ref = Reference(0.0, random_jet(rng, sample.q), Law.FREE)
    for cls in CONTROLLERS:
        fast, generic = pair(cls, model, constraints, cfg.control)
        fast.gains = generic.gains = replace(cfg.control, gamma_1=3.0, gamma_2=0.5, K_f=1.0)
        a, b = fast.compute(sample, ref), generic.compute(sample, ref)
        assert np.array_equal(a.U, b.U) and a.V == b.V


def test_uncovered_inputs_fall_back_to_the_generic_path(setup):
    """More than two regulated constraints, a duplicated constraint (singular Delassus
    matrix) and list-valued samples: the kernel declines and the controller gives exactly
    the generic result (or the generic error)."""
    cfg, model, _, _ = setup
    s = 1.0 / math.sqrt(2.0)
    cons = HalfPlaneSet(
        names=("floor", "wall", "slant", "floor_b"),
        normals=np.array([[0.0, 1.0], [-1.0, 0.0], [-s, s], [0.0, 1.0]]),
        offsets=np.array([0.0, 0.7, 0.7 * s, 0.0]),
        restitution=np.zeros(4),
    )
    rng = np.random.default_rng(SEED + 4)
    for cls in CONTROLLERS:
        fast, generic = pair(cls, model, cons, cfg.control)
        kernel = fast.kernel.rigid if cls is RigidController else fast.kernel.flexible
        sample = random_sample(rng, model, cons, "corner")
        q_d = random_jet(rng, sample.q)
        for S in ((0, 1, 2), (0, 3), (0, 0)):
            ref = Reference(0.0, q_d, Law.CONSTRAINED, None, S, np.full(4, 10.0))
            assert kernel(sample, ref) is None
            try:
                b = generic.compute(sample, ref)
            except np.linalg.LinAlgError:
                with pytest.raises(np.linalg.LinAlgError):
                    fast.compute(sample, ref)
            else:
                a = fast.compute(sample, ref)
                assert np.array_equal(a.U, b.U, equal_nan=True) and (
                    a.V == b.V or (math.isnan(a.V) and math.isnan(b.V))
                )
        # covered sets on the four planes still run in the kernel
        for S in ((2,), (0, 2), (3, 1)):
            ref = Reference(0.0, q_d, Law.CONSTRAINED, None, S, np.full(4, 10.0))
            assert_same(fast, generic, sample, ref)
        # a Sample of lists (not what the plant publishes): the generic path decides
        listy = replace(sample, q=list(sample.q), theta=list(sample.theta))
        ref = Reference(0.0, q_d, Law.FREE)
        assert kernel(listy, ref) is None


# -- compiled versus interpreted (continued) ------------------------------------------------------
@pytest.mark.skipif(not jit.ENABLED, reason="numba not enabled (FLEXJOINT_JIT=0 or missing)")
def test_compiled_kernels_are_numba_and_warm_up_covers_the_run_time_types(setup):
    """Every kernel function compiles, and :func:`kernel_two_link._warm_up` compiles the
    signatures the controller uses: a run of every law adds none."""
    cfg, model, constraints, plan = setup
    kernel_two_link._warm_up()
    for name in NJIT:
        fn = getattr(kernel_two_link, name)
        assert fn is not fn.py_func, name
    tops = ("flexible_kernel", "rigid_kernel")  # the inner ones compile into these
    before = {name: getattr(kernel_two_link, name).signatures for name in tops}
    assert all(before.values()), before
    rng = np.random.default_rng(SEED + 5)
    for cls in CONTROLLERS:
        ctrl, generic = pair(cls, model, constraints, cfg.control)
        for k, (law, S) in enumerate(CASES):
            sample = random_sample(rng, model, constraints, NEAR[k % 4])
            # every case through the compiled kernel, equal to the generic path
            assert_same(ctrl, generic, sample, make_ref(rng, plan, sample, law, S, constraints.m))
    after = {name: getattr(kernel_two_link, name).signatures for name in tops}
    assert after == before


@pytest.mark.skipif(not jit.ENABLED, reason="numba not enabled (FLEXJOINT_JIT=0 or missing)")
def test_unsupported_flag_compiled_as_interpreted(setup):
    """A repeated regulated constraint (singular Delassus matrix: the kernel's ok flag), out of
    range or more than two: ``None`` both ways; a NaN state: NaN where the interpreted kernel
    has NaN (NaN payloads may differ), the same bits elsewhere."""
    cfg, model, constraints, _ = setup
    rng = np.random.default_rng(SEED + 6)
    for cls in CONTROLLERS:
        fast = cls(model, constraints, cfg.control)
        twin = interpreted_twin(fast)
        name = "rigid" if cls is RigidController else "flexible"
        sample = random_sample(rng, model, constraints, "corner")
        q_d = random_jet(rng, sample.q)
        for S in ((0, 0), (1, -1), (0, 2), (-3,), (0, 1, 0)):
            ref = Reference(0.0, q_d, Law.CONSTRAINED, None, S, np.full(2, 10.0))
            with interpreted():
                assert getattr(twin, name)(sample, ref) is None, S
            assert getattr(fast.kernel, name)(sample, ref) is None, S
        nan = replace(sample, dq=np.array([math.nan, 0.0]))
        for law, S in CASES:
            ref = Reference(0.0, q_d, law, None, S, np.full(2, 10.0))
            with interpreted():
                a = getattr(twin, name)(nan, ref)
            b = getattr(fast.kernel, name)(nan, ref)
            for field in ("U", "V", "U_r", "theta_d", "lambda_d"):
                x, y = np.atleast_1d(getattr(a, field)), np.atleast_1d(getattr(b, field))
                assert np.array_equal(np.isnan(x), np.isnan(y)), (law, S, field)
                assert x[~np.isnan(x)].tobytes() == y[~np.isnan(y)].tobytes(), (law, S, field)


_INTERPRETED_SCRIPT = """
import pickle, sys
import numpy as np
from flexjoint_common import jit
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_control.config import load_control_config
from flexjoint_control.law.controllers import FlexibleController, RigidController
assert not jit.ENABLED, "FLEXJOINT_JIT=0 must disable numba"
cfg = load_control_config(sys.argv[1])
model, constraints = build_model(cfg.arm), HalfPlaneSet.from_params(cfg.constraints)
kernels = {name: cls(model, constraints, cfg.control).kernel
           for name, cls in (("flexible", FlexibleController), ("rigid", RigidController))}
with open(sys.argv[2], "rb") as f:
    cases = pickle.load(f)
out = []
for name, sample, ref in cases:
    cmd = getattr(kernels[name], name)(sample, ref)
    out.append(None if cmd is None else
               (cmd.U, cmd.V.hex(), cmd.U_r, cmd.theta_d, cmd.lambda_d, type(cmd.V).__name__))
with open(sys.argv[3], "wb") as f:
    pickle.dump(out, f)
"""


@pytest.mark.skipif(not jit.ENABLED, reason="numba not enabled (FLEXJOINT_JIT=0 or missing)")
def test_compiled_equals_a_fully_interpreted_process(setup, tmp_path: Path):
    """Every law, flexible and rigid, and unsupported inputs: the kernels of a process with
    ``FLEXJOINT_JIT=0`` (numba never imported) give this process's compiled bits."""
    cfg, model, constraints, plan = setup
    rng = np.random.default_rng(SEED + 7)
    cases = []
    for name in ("flexible", "rigid"):
        for law, S in (*CASES, (Law.CONSTRAINED, (0, 0))):
            for k in range(12):
                sample = random_sample(rng, model, constraints, NEAR[k % 4], still=k == 0)
                cases.append((name, sample, make_ref(rng, plan, sample, law, S, constraints.m)))
    (tmp_path / "cases.pkl").write_bytes(pickle.dumps(cases))
    env = {**os.environ, "FLEXJOINT_JIT": "0"}
    subprocess.run(
        [sys.executable, "-c", _INTERPRETED_SCRIPT, str(Path(CONFIG).resolve()),
         str(tmp_path / "cases.pkl"), str(tmp_path / "out.pkl")],
        env=env, check=True, timeout=120,
    )  # fmt: skip
    theirs = pickle.loads((tmp_path / "out.pkl").read_bytes())
    kernels = {"flexible": FlexibleController(model, constraints, cfg.control).kernel,
               "rigid": RigidController(model, constraints, cfg.control).kernel}  # fmt: skip
    assert len(theirs) == len(cases)
    for (name, sample, ref), other in zip(cases, theirs, strict=True):
        mine = bits(getattr(kernels[name], name)(sample, ref))
        if other is None:
            assert mine is None and ref.force_set == (0, 0), (name, ref.law, ref.force_set)
            continue
        U, V, U_r, theta_d, lambda_d, v_type = other
        assert v_type == "float"
        theirs_bits = (U.tobytes(), V, U_r.tobytes(), theta_d.tobytes(), lambda_d.tobytes())
        assert mine == theirs_bits, (name, ref.law, ref.force_set)
