"""Step cost of the plant: µs per ``Plant.step`` (median of repeats), generic vs fast path, the
fast path both compiled (numba) and interpreted.

Cases: free motion at rest (no active constraint; the step's fixed point stops after its first
solve), free flight in motion (the motors servoed along a 1 Hz swing of ±0.2 rad, ~1.3 rad/s:
the fixed point on M(q*) and the smooth forces takes 4 solves per step), contact on both
constraints (the tip pressed into the corner (0.7, 0) at static equilibrium, so both
constraints enter every step's LCP), and sliding up the wall at 0.1 m/s pressed with 10 N (the
Newton law's fixed point takes 4–5 solves per step there, and the projection acts on most
steps). The torques of the moving cases are recorded once and replayed, so that only the plant
is timed.
Also prints the kernel alone (plain floats, no array wrapping) to show where the time goes, and
the cost of ``Plant.sample`` (the contract outputs the simulator publishes after every step).
Times are the thread's CPU time, so that other processes on a shared machine inflate them less.

The fast path is one source (:mod:`flexjoint_sim.step_two_link`, :mod:`flexjoint_common.jit`):
this process times it compiled, then runs itself again with ``FLEXJOINT_JIT=0`` (``--child``)
for the interpreted figures; the first ``Plant.step`` and ``Plant.sample`` of each process are
timed apart (numba compiles there, or loads the compiled code from its cache). Without numba
(or with ``FLEXJOINT_JIT=0``) only the interpreted figures are printed.

Usage: ``.venv/bin/python bench/plant_step.py [--steps N] [--repeats R]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from flexjoint_common import jit
from flexjoint_common.config import default_config_path
from flexjoint_sim.config import load_sim_config
from flexjoint_sim.plant import Plant
from flexjoint_sim.state import PlantState

#: CPU time of this thread: a busy machine (other processes on the 2 cores) preempts the
#: benchmark, which inflates wall-clock figures but not the thread's own time.
clock = time.thread_time


def corner_equilibrium(plant: Plant, force: float = 20.0) -> tuple[PlantState, np.ndarray]:
    """Tip at the corner pressed with λ = (force, force): U = G − ∇gᵀλ, θ = q + K⁻¹U."""
    model, cons = plant.model, plant.constraints
    q = model.ik(np.array([0.7, 0.0]), elbow=-1.0)
    lam = np.full(cons.m, force)
    U = model.G(q) - cons.grad_gap(model, q).T @ lam
    theta = q + model.K_inv @ U
    z = np.zeros(model.n)
    return PlantState(0.0, q, z, theta, z.copy()), U


def free_motion(plant: Plant) -> tuple[PlantState, np.ndarray]:
    """The paper's initial state (tip well inside Φ), gravity-compensating torque."""
    q = np.array([1.5, -0.9])
    z = np.zeros(2)
    U = plant.model.G(q)
    return PlantState(0.0, q, z, q + plant.model.K_inv @ U, z.copy()), U


def free_flight(plant: Plant, steps: int) -> tuple[PlantState, list[np.ndarray]]:
    """From the paper's initial state, the motors servoed (PD, gravity compensated) along
    θ_d = θ₀ + 0.2 sin(2πt) (1, −1) [rad] (link 2 keeps its direction, the tip stays well
    inside Φ): the start state and the torques of ``steps`` steps."""
    model = plant.model
    q0 = np.array([1.5, -0.9])
    z = np.zeros(2)
    start = PlantState(0.0, q0, z, q0 + model.K_inv @ model.G(q0), z.copy())
    s, torques = start, []
    for k in range(steps):
        theta_d = start.theta + 0.2 * np.sin(2.0 * np.pi * k * plant.h) * np.array([1.0, -1.0])
        torques.append(model.G(s.q) + 200.0 * (theta_d - s.theta) - 20.0 * s.dtheta)
        r = plant.step(s, torques[-1])
        if r.active.any():
            raise SystemExit("free flight: a constraint became active")
        s = r.state
    return start, torques


def sliding_on_wall(plant: Plant, steps: int) -> tuple[PlantState, list[np.ndarray]]:
    """Tip at (0.7, 0.25) sliding up the wall at 0.1 m/s, pushed with f = (10 N, 0) mapped by
    J_tipᵀ at every step (plus gravity): the start state and the torques of ``steps`` steps."""
    model = plant.model
    q = model.ik(np.array([0.7, 0.25]), elbow=-1.0)
    dq = np.linalg.solve(model.jac_tip(q), np.array([0.0, 0.1]))

    def push(q: np.ndarray) -> np.ndarray:
        return model.G(q) + model.jac_tip(q).T @ np.array([10.0, 0.0])

    memory = np.array([False, True])
    start = PlantState(0.0, q, dq, q + model.K_inv @ push(q), dq.copy(), memory)
    s, torques = start, []
    for _ in range(steps):
        torques.append(push(s.q))
        r = plant.step(s, torques[-1])
        if not r.active[1]:
            raise SystemExit("sliding on the wall: contact lost")
        s = r.state
    return start, torques


def time_plant(plant: Plant, state: PlantState, U, steps: int, repeats: int) -> float:
    """Median over repeats of the mean µs per step over ``steps`` chained steps (U: one torque,
    or a list of per-step torques)."""
    per = []
    torques = U if isinstance(U, list) else [U] * steps
    for _ in range(repeats):
        s = state
        t0 = clock()
        for k in range(steps):
            s = plant.step(s, torques[k]).state
        per.append((clock() - t0) / steps * 1e6)
    return statistics.median(per)


def time_kernel(plant: Plant, state: PlantState, U: np.ndarray, steps: int, repeats: int) -> float:
    """The plain-float kernel alone, chained on its own tuples (no arrays, no validation)."""
    kernel = plant.kernel
    assert kernel is not None
    u1, u2 = U.tolist()
    per = []
    for _ in range(repeats):
        x = (*state.q.tolist(), *state.dq.tolist(), *state.theta.tolist(), *state.dtheta.tolist())
        t0 = clock()
        for _ in range(steps):
            x = kernel.step(*x[:8], u1, u2, False)
        per.append((clock() - t0) / steps * 1e6)
    return statistics.median(per)


def time_sample(plant: Plant, state: PlantState, U: np.ndarray, repeats: int, n: int) -> float:
    """``Plant.sample(state, result)``: the contract outputs the simulator publishes per step."""
    result = plant.step(state, U)
    per = []
    for _ in range(repeats):
        t0 = clock()
        for _ in range(n):
            plant.sample(result.state, result)
        per.append((clock() - t0) / n * 1e6)
    return statistics.median(per)


def first_calls(fast: Plant) -> dict[str, float | str]:
    """Seconds of this process's first ``Plant.step`` and ``Plant.sample`` (numba compiles the
    kernel there, or loads it from its cache), and which of the two it did."""
    from flexjoint_sim import step_two_link as kernel_two_link
    state, U = corner_equilibrium(fast)
    t0 = time.perf_counter()
    result = fast.step(state, U)
    t1 = time.perf_counter()
    fast.sample(result.state, result)
    t2 = time.perf_counter()
    how = "interpreted"
    if jit.ENABLED:
        stats = kernel_two_link._step.stats
        how = "compiled" if stats.cache_misses else "cache load" if stats.cache_hits else "?"
    return {"step": t1 - t0, "sample": t2 - t1, "how": how}


def measure(steps: int, repeats: int, generic_too: bool) -> dict[str, object]:
    """This process's figures [µs]: per case (plant, kernel only, and the generic path if
    ``generic_too``), ``sample()``, and the first calls [s]."""
    cfg = load_sim_config(default_config_path())
    fast = Plant.from_config(cfg)
    out: dict[str, object] = {"jit": jit.ENABLED, "first": first_calls(fast)}
    generic = Plant.from_config(cfg, fast=False) if generic_too else None
    few = max(steps // 10, 50)
    cases = (("free motion, at rest", free_motion),
             ("contact, both constraints", corner_equilibrium))  # fmt: skip
    for name, make in cases:
        state, U = make(fast)
        expect = 0 if make is free_motion else fast.m
        if int(fast.step(state, U).active.sum()) != expect:
            raise SystemExit(f"{name}: expected {expect} active constraints")
        out[name] = {
            "plant": time_plant(fast, state, U, steps, repeats),
            "kernel": time_kernel(fast, state, U, steps, repeats),
            "generic": time_plant(generic, state, U, few, repeats) if generic else None,
        }
    for name, record in (("free flight, moving", free_flight),
                         ("sliding on the wall", sliding_on_wall)):  # fmt: skip
        state, torques = record(fast, steps)
        out[name] = {
            "plant": time_plant(fast, state, torques, steps, repeats),
            "kernel": None,
            "generic": time_plant(generic, state, torques, few, repeats) if generic else None,
        }
    state, U = corner_equilibrium(fast)
    few = max(steps // 4, 50)
    out["sample() (contact)"] = {
        "plant": time_sample(fast, state, U, repeats, steps),
        "kernel": None,
        "generic": time_sample(generic, state, U, repeats, few) if generic else None,
    }
    return out


def interpreted(steps: int, repeats: int) -> dict[str, object]:
    """:func:`measure` in a ``FLEXJOINT_JIT=0`` run of this script."""
    env = {**os.environ, "FLEXJOINT_JIT": "0"}
    cmd = [sys.executable, __file__, "--child", "--steps", str(steps), "--repeats", str(repeats)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"interpreted run failed:\n{proc.stderr}")
    return json.loads(proc.stdout)  # type: ignore[no-any-return]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--child", action="store_true", help="(internal) print figures as JSON")
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.steps, args.repeats, generic_too=False)))
        return 0
    here = measure(args.steps, args.repeats, generic_too=True)
    comp = here if jit.ENABLED else None
    interp = interpreted(args.steps, args.repeats) if jit.ENABLED else here

    def f(x: object, width: int = 10, digits: int = 2) -> str:
        return f"{x:>{width}.{digits}f}" if isinstance(x, float) else f"{'-':>{width}}"

    print(
        f"plant step cost, median of {args.repeats} x {args.steps} steps [µs/step, thread CPU time]"
        f"; fast path interpreted (FLEXJOINT_JIT=0) and compiled (numba)"
        + ("" if comp else f": numba not in use (FLEXJOINT_JIT={jit.MODE})")
    )
    print(f"{'case':<26}{'generic':>10}{'interp.':>10}{'compiled':>10}{'ratio':>8}"
          f"{'kernel only: interp.':>22}{'compiled':>10}")  # fmt: skip
    for name in ("free motion, at rest", "free flight, moving", "contact, both constraints",
                 "sliding on the wall", "sample() (contact)"):  # fmt: skip
        g = here[name]["generic"]  # type: ignore[index]
        i = interp[name]  # type: ignore[index]
        c = comp[name] if comp else {"plant": None, "kernel": None}  # type: ignore[index]
        ratio = i["plant"] / c["plant"] if c["plant"] else None
        print(f"{name:<26}{f(g, digits=1)}{f(i['plant'])}{f(c['plant'])}{f(ratio, 8)}"
              f"{f(i['kernel'], 22)}{f(c['kernel'])}")  # fmt: skip
    for label, run in (("interpreted", interp), ("compiled", comp)):
        if run:
            first = run["first"]  # type: ignore[index]
            print(f"first call, {label:<12} Plant.step {first['step'] * 1e3:8.2f} ms, "
                  f"Plant.sample {first['sample'] * 1e3:8.2f} ms  ({first['how']})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
