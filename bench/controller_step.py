"""Controller cost: µs per ``compute(sample, reference)`` (median of repeats), generic vs kernel.

The inputs are the closed-loop ones of one round of the paper task (recorded from a headless
run of ``config/paper.yaml``), grouped by the law of the Reference: U_nc (free), U_c with force
sets of size 0 (approach before the first impact), 1 (floor or wall) and 2 (the corner), and
U_t (impacts). Each group is timed for the flexible controller (4)–(6) and for the rigid
Slotine–Li baseline, on the generic numpy path (``fast=False``) and on the plain-float kernel
:mod:`flexjoint_control.law.law_two_link` both ways: compiled by numba (this process) and
interpreted (the same inputs, timed by this script re-run in a subprocess with
``FLEXJOINT_JIT=0``). The kernel's first call, which compiles it or loads it from numba's disk
cache, is timed apart, before anything else runs it. Times are the thread's CPU time, so that
other processes on a shared machine inflate them less.

Usage: ``.venv/bin/python bench/controller_step.py [--per-case N] [--repeats R] [--config F]``
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flexjoint_common import jit
from flexjoint_common.config import default_config_path
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.sample import Sample
from flexjoint_control.headless.runner import load_run_config, trace
from flexjoint_control.law import law_two_link as kernel_two_link
from flexjoint_control.law.controllers import FlexibleController, RigidController
from flexjoint_control.law.signals import Law, Reference

clock = time.thread_time
CASES = ("U_nc", "U_c |S|=0", "U_c |S|=1", "U_c |S|=2", "U_t")
CONTROLLERS = (("flexible", FlexibleController), ("rigid", RigidController))


def case_of(ref: Reference) -> str:
    if ref.law is Law.FREE:
        return "U_nc"
    if ref.law is Law.TRANSITION:
        return "U_t"
    return f"U_c |S|={len(ref.force_set)}"


def record(cfg, per_case: int) -> dict[str, list[tuple[Sample, Reference]]]:
    """Up to ``per_case`` (sample, reference) pairs of each case, spread over one round."""
    seen: dict[str, list[tuple[Sample, Reference]]] = {c: [] for c in CASES}

    for sample, ref, _, _ in trace(cfg, 10.5):
        seen[case_of(ref)].append((sample, ref))
    out = {}
    for c, pairs in seen.items():
        stride = max(1, len(pairs) // per_case)
        out[c] = pairs[::stride][:per_case]
    return out


def time_calls(ctrl, pairs, repeats: int) -> float:
    """Median over repeats of the mean µs per ``compute`` over ``pairs``."""
    compute = ctrl.compute
    per = []
    for _ in range(repeats):
        t0 = clock()
        for sample, ref in pairs:
            compute(sample, ref)
        per.append((clock() - t0) / len(pairs) * 1e6)
    return statistics.median(per)


def first_calls(cfg) -> dict[str, tuple[float, str]]:
    """Wall time [ms] of each controller's first kernel call, and what numba did in it."""
    cc = cfg.control
    model = build_model(cc.arm)
    constraints = HalfPlaneSet.from_params(cc.constraints)
    q = np.array(cc.arm.initial.q, dtype=float)
    z = np.zeros(2)
    m = constraints.m
    sample = Sample(0.0, q, z, z, q, z, z, np.ones(m), np.zeros(m), np.zeros(m), z)
    ref = Reference(0.0, np.vstack([q, np.zeros((4, 2))]), Law.FREE)
    out = {}
    for name, cls in CONTROLLERS:
        ctrl = cls(model, constraints, cc.control)
        kernel = getattr(kernel_two_link, f"_{name}_kernel")
        t0 = time.perf_counter()
        cmd = ctrl.compute(sample, ref)
        dt = (time.perf_counter() - t0) * 1e3
        assert cmd is not None
        how = "interpreted"
        if jit.ENABLED:
            stats = kernel.stats
            how = "already loaded"
            if sum(stats.cache_misses.values()):
                how = "compiled"
            elif sum(stats.cache_hits.values()):
                how = "cache load"
        out[name] = (dt, how)
    return out


def time_kernels(model, constraints, params, groups, repeats: int) -> dict[str, float]:
    """µs per call of each (controller, case) on the kernel of this process's mode."""
    out = {}
    for name, cls in CONTROLLERS:
        ctrl = cls(model, constraints, params)
        assert ctrl.kernel is not None, "no plain-float kernel for this configuration"
        for case in CASES:
            if groups[case]:
                out[f"{name} {case}"] = time_calls(ctrl, groups[case], repeats)
    return out


def child(args) -> None:
    """The interpreted half (FLEXJOINT_JIT=0): the parent's inputs, timings as JSON."""
    assert not jit.ENABLED, "the interpreted run needs FLEXJOINT_JIT=0"
    first = first_calls(load_run_config(args.config))
    with open(args.child, "rb") as f:
        arm, cons, params, groups = pickle.load(f)
    times = time_kernels(build_model(arm), HalfPlaneSet.from_params(cons), params, groups,
                         args.repeats)  # fmt: skip
    json.dump({"first": first, "times": times}, sys.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-case", type=int, default=200, help="inputs per case")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--config", default=str(default_config_path()))
    ap.add_argument("--child", help=argparse.SUPPRESS)  # internal: the interpreted re-run
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    cfg = load_run_config(args.config)
    first = first_calls(cfg)  # before anything else calls the kernels
    cc = cfg.control
    model = build_model(cc.arm)
    constraints = HalfPlaneSet.from_params(cc.constraints)
    groups = record(cfg, args.per_case)
    compiled = time_kernels(model, constraints, cc.control, groups, args.repeats)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "inputs.pkl"
        path.write_bytes(pickle.dumps((cc.arm, cc.constraints, cc.control, groups)))
        proc = subprocess.run(
            [sys.executable, __file__, "--child", str(path), "--repeats", str(args.repeats),
             "--config", args.config],
            env={**os.environ, "FLEXJOINT_JIT": "0"}, capture_output=True, text=True,
            check=True,
        )  # fmt: skip
    theirs = json.loads(proc.stdout)
    interp = theirs["times"]
    mode = "compiled" if jit.ENABLED else f"interpreted (numba off: FLEXJOINT_JIT={jit.MODE})"
    print(f"kernel in this process: {mode}; µs per call, median of {args.repeats} repeats")
    print(f"{'controller':<10} {'case':<10} {'inputs':>6} {'generic':>8} {'compiled':>9} "
          f"{'interp.':>8} {'interp./compiled':>17} {'generic/compiled':>17}")  # fmt: skip
    for name, cls in CONTROLLERS:
        generic = cls(model, constraints, cc.control, fast=False)
        for case in CASES:
            pairs = groups[case]
            if not pairs:
                print(f"{name:<10} {case:<10} {0:>6}  (not reached in one round)")
                continue
            tg = time_calls(generic, pairs, args.repeats)
            tc, ti = compiled[f"{name} {case}"], interp[f"{name} {case}"]
            print(f"{name:<10} {case:<10} {len(pairs):>6} {tg:>8.1f} {tc:>9.2f} {ti:>8.2f} "
                  f"{ti / tc:>17.1f} {tg / tc:>17.1f}")  # fmt: skip
    print("first call (compile, or load from numba's cache), ms:")
    for label, calls in (("this process", first), ("interpreted", theirs["first"])):
        print(f"  {label:<13}" + "".join(
            f"  {name} {dt:.1f} ({how})" for name, (dt, how) in calls.items()
        ))  # fmt: skip


if __name__ == "__main__":
    main()
