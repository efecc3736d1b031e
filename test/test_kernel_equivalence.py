"""The plain-float two-link kernel equals the generic numpy Moreau–Jean step.

Both implement the same equations with different algebra (closed-form Schur complements and
LCP versus a 4 × 4 Cholesky and the enumeration solver), so they agree up to round-off
amplified by the conditioning of W and of the Delassus matrix: ~1e-14 for configurations away
from the arm's singularity (|sin q₂| ≥ 0.2 here), hence the 1e-12 relative tolerance. The
same holds for the fixed point of the Newton law (both stop when an iterate moves by ≤ 8u‖q‖,
so an extra iteration on one side changes the result by less than that) and for the direct
projection (closed-form mixed LCPs versus :func:`~flexjoint_sim.lcp.solve_mixed_lcp`; the
kernel's trigonometry-free skip only skips what the generic test would not trigger). The random
states carry a random contact memory, so the persistent-contact rule and the equality rows of
the projection are exercised too.

The kernel is one source run compiled by numba or interpreted (``FLEXJOINT_JIT=0``); the last
tests check that both give the same bits: the compiled functions against their Python originals
in process, and whole trajectories against a ``FLEXJOINT_JIT=0`` subprocess (so that a run in
the default mode covers both).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from plant_cases import variant

from flexjoint_common import jit
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_sim import step_two_link as kernel_module
from flexjoint_sim.plant import Plant
from flexjoint_sim.state import PlantState

RTOL = 1e-12
SEED = 31
NEAR = ("free", "floor", "wall", "corner")
compiled_only = pytest.mark.skipif(
    not jit.ENABLED, reason="numba not in use (not installed, or FLEXJOINT_JIT=0)"
)


def close(a: np.ndarray, b: np.ndarray, scale: float = 1.0) -> bool:
    """Norm-wise relative agreement, with ``scale`` as the floor of the reference norm."""
    return float(np.max(np.abs(a - b), initial=0.0)) <= RTOL * max(
        float(np.max(np.abs(b), initial=0.0)), scale
    )


def random_state(
    rng: np.random.Generator, plant: Plant, near: str
) -> tuple[PlantState, np.ndarray]:
    """A random state, the tip near ``near`` (free | floor | wall | corner), and a random U."""
    model = plant.model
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
            break
    dq = rng.uniform(-2.0, 2.0, 2)
    theta = q + rng.uniform(-0.01, 0.01, 2)
    dtheta = dq + rng.uniform(-1.0, 1.0, 2)
    U = rng.uniform(-50.0, 50.0, 2)
    m = plant.constraints.m
    contact = None if rng.uniform() < 0.3 else rng.uniform(size=m) < 0.6  # contact memory
    return PlantState(float(rng.uniform(0, 10)), q, dq, theta, dtheta, contact), U


def assert_same_step(fast: Plant, generic: Plant, state: PlantState, U: np.ndarray, brake: bool):
    a = fast.step(state, U, brake=brake)
    b = generic.step(state, U, brake=brake)
    assert a.state.t == b.state.t
    for name in ("q", "dq", "theta", "dtheta"):
        assert close(getattr(a.state, name), getattr(b.state, name)), name
    assert np.array_equal(a.U, b.U)
    assert np.array_equal(a.active, b.active)
    assert np.array_equal(a.state.contact, b.state.contact)
    assert np.array_equal(a.state.contact, a.impulse > 0.0)
    scale = max(float(np.abs(b.impulse).max(initial=0.0)), 1e-12)
    assert close(a.impulse, b.impulse, scale) and close(a.lambda_, b.lambda_, scale / fast.h)
    assert a.lcp.status == b.lcp.status == "solved" and a.lcp.m == b.lcp.m
    # the contract outputs (the kernel computes them in floats too)
    for sa, sb in ((fast.sample(a.state, a), generic.sample(b.state, b)),
                   (fast.sample(state), generic.sample(state))):  # fmt: skip
        for name in ("q", "dq", "theta", "dtheta", "U", "gap", "dgap"):
            assert close(getattr(sa, name), getattr(sb, name)), name
        # K(θ − q) cancels digits: compare relative to the operands, ‖K‖ |θ|
        tau_scale = float(np.abs(fast.model.K).max() * np.abs(sb.theta).max())
        assert close(sa.tau_spring, sb.tau_spring, tau_scale)
        assert close(sa.lambda_, sb.lambda_, scale / fast.h)
        assert close(sa.wrench, sb.wrench, scale / fast.h) and sa.t == sb.t
    return b


@pytest.mark.parametrize("brake", [False, True], ids=["running", "braked"])
@pytest.mark.parametrize("near", NEAR)
def test_kernel_equals_generic_paper_arm(near: str, brake: bool) -> None:
    fast, generic = variant(), variant(fast=False)
    assert fast.kernel is not None and generic.kernel is None
    rng = np.random.default_rng([SEED, NEAR.index(near), int(brake)])  # deterministic
    contacts = impulses = 0
    for _ in range(150):
        state, U = random_state(rng, fast, near)
        b = assert_same_step(fast, generic, state, U, brake)
        contacts += bool(b.active.any())
        impulses += bool(b.impulse.any())
    if near == "free":
        assert contacts == 0
    else:  # the sample really exercises the contact code (and its LCP)
        assert contacts >= 30 and impulses >= 20, (contacts, impulses)


def test_kernel_equals_generic_with_restitution_and_stiffness_coupling() -> None:
    """Restitution on both constraints and a full (non-diagonal) SPD stiffness."""
    fast = variant(restitution={"floor": 0.7, "wall": 0.3}, stiffness=(2000.0, 300.0, 300.0, 900.0))
    generic = Plant(fast.model, fast.constraints, fast.integrator, fast=False)
    rng = np.random.default_rng(SEED)
    for near in ("floor", "wall", "corner"):
        for _ in range(50):
            state, U = random_state(rng, fast, near)
            for brake in (False, True):
                assert_same_step(fast, generic, state, U, brake)


def test_kernel_equals_generic_more_and_redundant_constraints() -> None:
    """Four planes near the corner, one of them a duplicate of the floor: the kernel hands
    three or more active rows, and the singular 2 × 2 Delassus matrix of the duplicate, to the
    generic solver (same result)."""
    fast = four_planes(variant())
    generic = Plant(fast.model, fast.constraints, fast.integrator, fast=False)
    assert fast.kernel is not None
    rng = np.random.default_rng(SEED + 1)
    many = 0
    for near in ("floor", "corner"):
        for _ in range(60):
            state, U = random_state(rng, fast, near)
            b = assert_same_step(fast, generic, state, U, brake=False)
            many += int(b.active.sum()) >= 3
    assert many >= 10


def test_kernel_equals_generic_over_a_trajectory() -> None:
    """Chained steps through impacts and sliding: differences must not grow beyond round-off
    amplification (2 s with a tip pushed into the floor and wall)."""
    fast, generic = variant(), variant(fast=False)
    model, cons = fast.model, fast.constraints
    q = model.ik(np.array([0.6, 0.05]), -1.0)
    U = model.G(q) - cons.grad_gap(model, q).T @ np.array([15.0, 15.0])
    z = np.zeros(2)
    a = b = PlantState(0.0, q, z, q + model.K_inv @ U, z)
    for _ in range(500):
        ra, rb = fast.step(a, U), generic.step(b, U)
        a, b = ra.state, rb.state
        assert np.array_equal(ra.active, rb.active)
    # 500 steps of a non-chaotic contact motion: round-off growth stays far below 1e-9
    for name in ("q", "dq", "theta", "dtheta"):
        assert np.abs(getattr(a, name) - getattr(b, name)).max() <= 1e-9, name
    assert rb.active.any()


@pytest.mark.parametrize("projection", [True, False], ids=["projected", "plain"])
def test_kernel_equals_generic_sliding_on_the_wall(projection: bool) -> None:
    """Chained steps sliding up the wall under a Jᵀ-mapped push (the fixed point takes 4–6
    solves per step, the projection acts on most steps): same active sets, contact memory and
    states to round-off growth."""
    fast, generic = variant(projection=projection), variant(projection=projection, fast=False)
    model, cons = fast.model, fast.constraints
    q = model.ik(np.array([0.7, 0.3]), -1.0)
    dq = np.linalg.solve(model.jac_tip(q), np.array([0.0, 0.1]))
    f = np.array([10.0, 2.0])  # pushes the tip into the wall (+x) and up it

    def push(s: PlantState) -> np.ndarray:
        return model.G(s.q) + model.jac_tip(s.q).T @ f

    a = b = PlantState(0.0, q, dq, q + model.K_inv @ push(PlantState(0.0, q, dq, q, dq)), dq)
    for _ in range(400):
        ra, rb = fast.step(a, push(a)), generic.step(b, push(b))
        a, b = ra.state, rb.state
        assert np.array_equal(ra.active, rb.active) and ra.active[1]
        assert np.array_equal(a.contact, b.contact)
        assert ra.lcp.status == rb.lcp.status == "solved"
    for name in ("q", "dq", "theta", "dtheta"):
        assert np.abs(getattr(a, name) - getattr(b, name)).max() <= 1e-9, name
    assert abs(cons.gap(model, a.q)[1] - cons.gap(model, b.q)[1]) <= 1e-12


# -- one source, compiled and interpreted: the same bits ----------------------------------------


def four_planes(base: Plant) -> Plant:
    """The paper plant with four planes near the corner, one a duplicate of the floor (the
    generic solvers' cases: three or more active rows, a singular 2 × 2 Delassus matrix)."""
    s = 1.0 / math.sqrt(2.0)
    cons = HalfPlaneSet(
        names=("floor", "wall", "slant", "floor_b"),
        normals=np.array([[0.0, 1.0], [-1.0, 0.0], [-s, s], [0.0, 1.0]]),
        offsets=np.array([0.0, 0.7, 0.7 * s, 0.0]),
        restitution=np.array([0.0, 0.2, 0.0, 0.0]),
    )
    return Plant(base.model, cons, base.integrator)


def exact(values: object) -> object:
    """Numbers (nested in tuples, lists, arrays) with floats as their exact hex: equality is bit
    equality (−0.0 ≠ 0.0)."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if isinstance(values, (tuple, list)):
        return [exact(v) for v in values]
    if isinstance(values, float):  # numpy float64 too
        return float(values).hex()
    return values


@compiled_only
def test_compiled_kernel_equals_its_python_source_bit_for_bit() -> None:
    """``_step`` and ``_outputs`` compiled against their ``py_func`` (the Python originals; their
    inner calls are compiled, the FLEXJOINT_JIT=0 test below runs everything interpreted) on the
    states of the tests above."""
    paper = variant()
    coupled = variant(
        restitution={"floor": 0.7, "wall": 0.3}, stiffness=(2000.0, 300.0, 300.0, 900.0)
    )
    four = four_planes(paper)
    rng = np.random.default_rng(SEED + 7)
    step, outputs = kernel_module._step, kernel_module._outputs
    cases = unsupported = 0
    for plant in (paper, coupled, four):
        kernel = plant.kernel
        assert kernel is not None
        for near in NEAR:
            for _ in range(40):
                state, U = random_state(rng, plant, near)
                held = sum(1 << i for i, c in enumerate(state.contact.tolist()) if c) if (
                    state.contact is not None
                ) else 0  # fmt: skip
                x = (*state.q.tolist(), *state.dq.tolist(), *state.theta.tolist(),
                     *state.dtheta.tolist(), *U.tolist())  # fmt: skip
                for brake in (False, True):
                    args = (*x, brake, held, kernel._C, kernel._P)
                    compiled = step(*args)
                    assert exact(compiled) == exact(step.py_func(*args)), (near, brake)
                    cases += 1
                    unsupported += compiled[15] == kernel_module._UNSUPPORTED
                lam = rng.uniform(0.0, 30.0, plant.m)
                for lam_ in (lam, kernel._no_lambda):
                    args = (*x[:6], lam_, kernel._C, kernel._P)
                    assert exact(outputs(*args)) == exact(outputs.py_func(*args))
    assert cases == 3 * 4 * 40 * 2 and unsupported >= 10  # the flag is exercised too


def _trajectories(steps: int = 300) -> dict[str, object]:
    """Chained ``Plant.step`` and ``Plant.sample`` results, as exact numbers, of three motions:
    sliding up the wall (fixed point and projection on most steps), pushed into the corner
    (both constraints in the LCP), and into the corner of :func:`four_planes` (the generic
    solvers); also run by the FLEXJOINT_JIT=0 subprocess of the test below."""
    paper = variant()
    model = paper.model
    out: dict[str, object] = {"jit": jit.ENABLED}

    def run(plant: Plant, state: PlantState, push, n: int) -> list[object]:
        records = []
        for _ in range(n):
            r = plant.step(state, push(state))
            state = r.state
            smp = plant.sample(state, r)
            records.append(exact((
                state.q, state.dq, state.theta, state.dtheta, r.impulse, r.lambda_,
                r.active.tolist(), state.contact.tolist(), r.lcp.status, r.lcp.method,
                r.lcp.residual, r.lcp.m, smp.tau_spring, smp.gap, smp.dgap, smp.wrench,
            )))  # fmt: skip
        return records

    q = model.ik(np.array([0.7, 0.3]), -1.0)
    dq = np.linalg.solve(model.jac_tip(q), np.array([0.0, 0.1]))
    f = np.array([10.0, 2.0])

    def slide(s: PlantState) -> np.ndarray:
        return model.G(s.q) + model.jac_tip(s.q).T @ f

    start = PlantState(0.0, q, dq, q + model.K_inv @ slide(PlantState(0.0, q, dq, q, dq)), dq)
    out["sliding"] = run(paper, start, slide, steps)
    z = np.zeros(2)
    q = model.ik(np.array([0.68, 0.01]), -1.0)  # impacts on the floor and the wall, then pressed
    U = model.G(q) - paper.constraints.grad_gap(model, q).T @ np.array([15.0, 15.0])
    start = PlantState(0.0, q, z, q + model.K_inv @ U, z)
    out["corner"] = run(paper, start, lambda s: U, steps)
    q = model.ik(np.array([0.7, 0.0]), -1.0)  # at the corner, pressed: all four planes active
    U = model.G(q) - paper.constraints.grad_gap(model, q).T @ np.array([20.0, 20.0])
    start = PlantState(0.0, q, z, q + model.K_inv @ U, z)
    out["four planes"] = run(four_planes(paper), start, lambda s: U, steps // 3)
    return out


@compiled_only
def test_compiled_plant_equals_the_interpreted_one_in_a_subprocess() -> None:
    """Whole trajectories with numba (in process) and with ``FLEXJOINT_JIT=0`` (a subprocess, so
    that CI, which runs the default mode, covers both): the same bits, step after step."""
    here = Path(__file__).resolve().parent
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); "
        "import test_kernel_equivalence as t; print(json.dumps(t._trajectories()))"
    )
    env = {**os.environ, "FLEXJOINT_JIT": "0"}
    proc = subprocess.run(
        [sys.executable, "-c", code, str(here)], env=env, capture_output=True, text=True,
        timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    interpreted = json.loads(proc.stdout)
    compiled = json.loads(json.dumps(_trajectories()))
    assert compiled.pop("jit") is True and interpreted.pop("jit") is False
    for name, records in compiled.items():
        other = interpreted[name]
        assert len(records) == len(other), name
        for k, (a, b) in enumerate(zip(records, other, strict=True)):
            assert a == b, f"{name}: step {k} differs"
    # the closed forms, and the generic solver of more than two rows, were both exercised
    assert {r[9] for r in compiled["corner"]} == {"empty", "closed_form"}
    assert all(sum(r[6]) >= 3 and r[9] not in ("empty", "closed_form")
               for r in compiled["four planes"])  # fmt: skip
