"""Sweep throughput on Dask: runs per second with 1 and 2 workers, and the overhead per run.

A sweep of N runs (default 200) of the 60 s paper task without bags (control.K_f varied over a
range where every run completes its six rounds) goes through ``run_sweep`` on a LocalCluster of
1, then 2 worker processes started beforehand (their start-up and the kernels' warm-up are not
timed: a sweep of hundreds of runs pays them once). The plain compiled loop of
``bench/headless_run.py`` (``simulate(cfg, 60)`` in process, configuration loaded) is timed
before and after (the mean of 20 runs each, compared with the sweep's mean time per run).
Goals of the sweep issue: 2 workers >= 1.8x the runs per second of 1, and the
sweep's time per run on one worker <= 1.15x the loop's. CPU seconds (the workers', and this
process's: client and scheduler) are printed beside the wall times: on a loaded machine the
wall figures are noisy (the load average is printed), the CPU ones much less.

    .venv/bin/python bench/sweep.py [--runs 200] [--duration 60]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
GOAL_SPEEDUP = 1.8
GOAL_OVERHEAD = 0.15


def _loop_time(duration: float, repeats: int) -> tuple[float, float]:
    """Mean wall and CPU seconds of the plain compiled loop (the mean, as the sweep's time per
    run is one: this machine's occasional slow runs count in both)."""
    from flexjoint_control.headless.runner import load_run_config, simulate

    cfg = load_run_config(ROOT / "config" / "paper.yaml")
    simulate(cfg, 1.0)  # first calls (cache loads) out of the timing
    walls, cpus = [], []
    for _ in range(repeats):
        c0 = time.process_time()
        walls.append(simulate(cfg, duration).wall_time)
        cpus.append(time.process_time() - c0)
    return statistics.fmean(walls), statistics.fmean(cpus)


def _cpu(pids: list[int]) -> float:
    import psutil

    return sum(sum(psutil.Process(p).cpu_times()[:2]) for p in pids)


def _sweep(spec_path: Path, out: Path, workers: int) -> dict[str, float | list[float]]:
    """Wall time of the sweep, CPU seconds of its workers and of this process (the client and
    the LocalCluster's scheduler), the runs' own wall times."""
    from dask.distributed import Client

    from flexjoint_tools.sweep import WarmKernels, load_spec, local_cluster, run_sweep

    spec = load_spec(spec_path)
    with local_cluster(workers) as cluster:  # the one `flexjoint sweep` starts
        # warm the workers before the clock starts (run_sweep registers the plugin again: fast)
        with Client(cluster) as client:
            client.register_plugin(WarmKernels())
            pids = list(client.run(os.getpid).values())
        w0, c0 = _cpu(pids), time.process_time()
        t0 = time.perf_counter()
        res = run_sweep(spec, out, scheduler=cluster.scheduler_address, progress=False,
                        plots=False)
        wall = time.perf_counter() - t0
        worker_cpu, client_cpu = _cpu(pids) - w0, time.process_time() - c0
    table = pq.read_table(out / "table.parquet")
    assert res.counts["ok"] == table.num_rows, res.counts
    return {"wall": wall, "worker_cpu": worker_cpu, "client_cpu": client_cpu,
            "run_walls": table.column("wall_time").to_pylist()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=20, help="of the plain loop, before and after")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "bench.yaml"
        spec.write_text(f"""/**:
  ros__parameters:
    sweep:
      base: {ROOT / "config" / "paper.yaml"}
      duration: {args.duration}
      grid:
        control.K_f: {{linspace: [0.25, 1.0, {args.runs}]}}
""")
        load0 = os.getloadavg()[0]
        loop_before = _loop_time(args.duration, args.repeats)
        results = {w: _sweep(spec, Path(tmp) / f"w{w}", w) for w in (1, 2)}
        loop_after = _loop_time(args.duration, args.repeats)
    loop = (loop_before[0] + loop_after[0]) / 2
    loop_cpu = (loop_before[1] + loop_after[1]) / 2
    n = args.runs
    print(f"sweep of {n} runs of {args.duration:g} s (paper task, no bags), load average "
          f"{load0:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (shared: noisy)")
    print(f"  plain compiled loop (bench/headless_run.py's): {loop_before[0]:.3f} s before, "
          f"{loop_after[0]:.3f} s after (mean of {args.repeats} each); CPU {loop_cpu:.3f} s")
    rate = {}
    for w, r in results.items():
        rate[w] = n / r["wall"]
        print(f"  {w} worker{'s' if w > 1 else ' '}: {r['wall']:7.2f} s wall, {rate[w]:6.2f} "
              f"runs/s; a run on its worker {statistics.median(r['run_walls']):.3f} s median; "
              f"CPU per run: workers {r['worker_cpu'] / n:.3f} s, client + scheduler "
              f"{r['client_cpu'] / n:.3f} s")
    one = results[1]
    print(f"  speed-up 1 -> 2 workers (wall): {rate[2] / rate[1]:.2f}x (goal >= "
          f"{GOAL_SPEEDUP:g}x; on a loaded machine a session's processes share one CPU share "
          "(autogroup): only an idle machine shows it)")
    print(f"  overhead per run on 1 worker against the loop: wall {one['wall'] / n / loop - 1:+.1%}"
          f", CPU {(one['worker_cpu'] + one['client_cpu']) / n / loop_cpu - 1:+.1%} (workers "
          f"{one['worker_cpu'] / n / loop_cpu - 1:+.1%}, the rest client + scheduler); goal <= "
          f"{GOAL_OVERHEAD:.0%}")


if __name__ == "__main__":
    main()
