"""Headless paper run: wall time, steps per second and real-time factor.

Runs `flexjoint run --duration 60` (plant + controller + phase logic, with and without the bag) in
fresh interpreters, so the figures include interpreter start-up, imports and numba's cache load,
and prints medians over repeats: with the compiled loop (the default when numba is installed)
and fully interpreted (FLEXJOINT_JIT=0), with their ratio. Also times the in-process loop alone
(no bag, no start-up), compiled and interpreted (``simulate(compiled=False)``: the interpreted
body calling the compiled kernels), and the start-up alone (a run of one step). The goal of the
performance issue: 60 s in at most 1.5 s wall from the command line, half the ~3 s of the Siconos
C++ reference for the same example and step.

    .venv/bin/python bench/headless_run.py [--duration 60] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_WALL = 1.5  # s, the performance issue's goal for the 60 s run


def _command(args: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "flexjoint_tools.cli", "run", "--quiet", *args],
                   check=True, stdout=subprocess.DEVNULL, env=env)  # fmt: skip
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    d = str(args.duration)
    compiled_env = dict(os.environ)
    interpreted_env = {**os.environ, "FLEXJOINT_JIT": "0"}
    subprocess.run([sys.executable, "-m", "flexjoint_common.jit"], check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip  # the cache, as after `make venv`
    walls: dict[str, list[float]] = {k: [] for k in
                                     ("bag", "no_bag", "startup", "interp_bag", "interp_no_bag")}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            walls["bag"].append(_command(["--duration", d, "--bag", f"{tmp}/c{i}"],
                                         compiled_env))  # fmt: skip
            walls["no_bag"].append(_command(["--duration", d, "--no-bag"], compiled_env))
            walls["startup"].append(_command(["--duration", "0.001", "--no-bag"], compiled_env))
        for i in range(max(1, args.repeats // 2)):
            walls["interp_bag"].append(_command(["--duration", d, "--bag", f"{tmp}/i{i}"],
                                                interpreted_env))  # fmt: skip
            walls["interp_no_bag"].append(_command(["--duration", d, "--no-bag"],
                                                   interpreted_env))  # fmt: skip
    from flexjoint_control.headless.runner import load_run_config, simulate

    cfg = load_run_config(Path(__file__).resolve().parents[1] / "config" / "paper.yaml")
    simulate(cfg, 1.0)  # first calls (cache loads) out of the timing
    loops = [simulate(cfg, args.duration).wall_time for _ in range(args.repeats)]
    slow = [simulate(cfg, args.duration, compiled=False).wall_time
            for _ in range(max(1, args.repeats // 2))]  # fmt: skip
    steps = round(args.duration / cfg.sim.integrator.h)
    med = {k: statistics.median(v) for k, v in walls.items()}
    lp, ls = statistics.median(loops), statistics.median(slow)
    print(f"headless paper run, {args.duration:g} s simulated, {steps} steps of "
          f"{cfg.sim.integrator.h * 1e3:g} ms, medians of {args.repeats} (interpreted: "
          f"{max(1, args.repeats // 2)}), load average {os.getloadavg()[0]:.2f}")

    def line(label: str, w: float) -> None:
        print(f"  {label:44s} {w:6.2f} s wall, {steps / w:9.0f} steps/s, "
              f"real-time factor {args.duration / w:6.1f}x")

    line("command line, compiled, with bag:", med["bag"])
    line("command line, compiled, no bag:", med["no_bag"])
    line("command line, FLEXJOINT_JIT=0, with bag:", med["interp_bag"])
    line("command line, FLEXJOINT_JIT=0, no bag:", med["interp_no_bag"])
    print(f"  start-up (a 1-step run, compiled, no bag):   {med['startup']:6.2f} s")
    line("loop only, compiled (in process):", lp)
    line("loop only, interpreted body (compiled=False):", ls)
    print(f"  per step: {lp / steps * 1e6:.2f} us compiled loop, {ls / steps * 1e6:.1f} us "
          f"interpreted body")
    ratio = med["interp_bag"] / med["bag"]
    print(f"  ratios: command line FLEXJOINT_JIT=0 / compiled {ratio:.1f}x (with bag), loop "
          f"{ls / lp:.1f}x; goal {GOAL_WALL:g} s: compiled with bag {med['bag'] / GOAL_WALL:.2f} "
          "of it")


if __name__ == "__main__":
    main()
