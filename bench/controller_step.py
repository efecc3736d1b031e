"""Controller cost: µs per ``compute(sample, reference)`` (median of repeats), generic vs fast.

The inputs are the closed-loop ones of one round of the paper task (recorded from a headless
run of ``config/paper.yaml``), grouped by the law of the Reference: U_nc (free), U_c with force
sets of size 0 (approach before the first impact), 1 (floor or wall) and 2 (the corner), and
U_t (impacts). Each group is timed for the flexible controller (4)–(6) and for the rigid
Slotine–Li baseline, on the generic numpy path (``fast=False``) and on the plain-float kernel.
Times are the thread's CPU time, so that other processes on a shared machine inflate them less.

Usage: ``.venv/bin/python bench/controller_step.py [--per-case N] [--repeats R] [--config F]``
"""

from __future__ import annotations

import argparse
import statistics
import time

from flexjoint_common.config import default_config_path
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.sample import Sample
from flexjoint_control.controller import FlexibleController, RigidController
from flexjoint_control.reference import Law, Reference
from flexjoint_control.runner import load_run_config, trace

clock = time.thread_time
CASES = ("U_nc", "U_c |S|=0", "U_c |S|=1", "U_c |S|=2", "U_t")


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-case", type=int, default=200, help="inputs per case")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--config", default=str(default_config_path()))
    args = ap.parse_args()
    cfg = load_run_config(args.config)
    cc = cfg.control
    model = build_model(cc.arm)
    constraints = HalfPlaneSet.from_params(cc.constraints)
    groups = record(cfg, args.per_case)
    print(f"{'controller':<10} {'case':<10} {'inputs':>6} {'generic µs':>11} {'fast µs':>8} "
          f"{'ratio':>6}")  # fmt: skip
    for name, cls in (("flexible", FlexibleController), ("rigid", RigidController)):
        generic = cls(model, constraints, cc.control, fast=False)
        fast = cls(model, constraints, cc.control)
        assert fast.kernel is not None, "no plain-float kernel for this configuration"
        for case in CASES:
            pairs = groups[case]
            if not pairs:
                print(f"{name:<10} {case:<10} {0:>6}  (not reached in one round)")
                continue
            tg = time_calls(generic, pairs, args.repeats)
            tf = time_calls(fast, pairs, args.repeats)
            print(f"{name:<10} {case:<10} {len(pairs):>6} {tg:>11.1f} {tf:>8.1f} {tg / tf:>6.1f}")


if __name__ == "__main__":
    main()
