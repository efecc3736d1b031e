"""The ROS graph's loop figures: realtime paper run with recording, lockstep real-time factor.

Runs ``flexjoint bringup`` (supervisor + simulator + controller, three Python processes, real
DDS on localhost, a domain no test run holds) and prints, from its bag and the nodes' own
diagnostics:

- realtime (``--seconds``, default 60, the paper run recorded): fraction of the 1 kHz samples
  delivered (distinct joint_states stamps in the bag over the task window / expected), sample
  period p50/p99/max (from the stamps), state -> command latency p50/p99 (the simulator's own
  receive time minus the command's stamp, from its diagnostics; and the recorder's receive
  time minus the stamp, from the bag's log times), missed commands, overruns, the arm's final
  state, CPU per node over the task window (utime + stime from /proc);
- lockstep (``--lockstep-seconds``, default 20): real-time factor = task time / wall time
  from the origin to the end, CPU per node.

``--compare-executors`` repeats both (shorter) with the controller and supervisor on
rclpy's SingleThreadedExecutor instead of the EventsExecutor.

    .venv/bin/python bench/realtime_loop.py [--seconds 60] [--lockstep-seconds 20]
        [--priority 50] [--compare-executors]

The numbers depend on the machine and its load (2 cores, 3 Python processes).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from _domains import claim_domain  # bench/ is on sys.path when run as a script

from flexjoint_bag import BagReader
from flexjoint_tools.bringup import BringupResult, bringup

ROOT = Path(__file__).resolve().parents[1]
H_NS = 1_000_000


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def realtime_figures(res: BringupResult, seconds: float) -> dict[str, Any]:
    s = res.summary
    reader = BagReader(res.bag)
    js = reader.arrays("joint_states")
    origin = s["origin_ns"]
    end = origin + round(seconds * 1e9)
    st = np.unique(js["stamp_ns"])
    window = st[(st >= origin) & (st <= end)]
    expected = round(seconds * 1e9 / H_NS) + 1
    period = np.diff(window) / 1e3
    mc = reader.arrays("motor_command")
    in_run = (mc["stamp_ns"] >= origin) & (mc["stamp_ns"] <= end)
    rec_latency = (mc["log_time_ns"][in_run] - mc["stamp_ns"][in_run]) / 1e3
    arm = s.get("last_diagnostics", {}).get("arm", {})
    ctl = res.controller_final
    return {
        "samples_delivered": len(window) / expected,
        "samples": len(window),
        "expected": expected,
        "period_p50_us": _pct(period, 50),
        "period_p99_us": _pct(period, 99),
        "period_max_us": float(period.max()) if len(period) else float("nan"),
        "latency_sim_p50_us": float(arm.get("command_latency_p50_us", "nan")),
        "latency_sim_p99_us": float(arm.get("command_latency_p99_us", "nan")),
        "latency_sim_max_us": float(arm.get("command_latency_max_us", "nan")),
        "latency_recorder_p50_us": _pct(rec_latency, 50),
        "latency_recorder_p99_us": _pct(rec_latency, 99),
        "commands_missed": int(arm.get("commands_missed", -1)),
        "overruns": int(arm.get("overruns", -1)),
        "arm_state": arm.get("state", "?"),
        "fault_reason": arm.get("fault_reason", ""),
        "controller_sample_p50_us": ctl.get("sample_p50_us"),
        "controller_sample_p99_us": ctl.get("sample_p99_us"),
        "phase_disagreements": ctl.get("phase_disagreements"),
        "incomplete_samples_dropped": ctl.get("incomplete_samples_dropped"),
        "lost_by_middleware": sum(s.get("lost", {}).values()),
        "cpu_percent": {n: 100.0 * v / seconds for n, v in res.cpu_run_seconds.items()},
        "phases": [(t["phase"], round(t["task_time"], 3)) for t in s.get("transitions", [])],
    }


def lockstep_figures(res: BringupResult, seconds: float) -> dict[str, Any]:
    wall = res.run_wall_time
    return {
        "real_time_factor": seconds / wall if wall else float("nan"),
        "wall_s": wall,
        "cpu_percent": {n: 100.0 * v / wall for n, v in res.cpu_run_seconds.items()} if wall
        else {},
        "phases": [(t["phase"], round(t["task_time"], 3)) for t in res.summary.get(
            "transitions", [])],
    }  # fmt: skip


def _run(out: Path, name: str, mode: str, seconds: float, domain: int, priority: int | None,
         executor: str) -> BringupResult:  # fmt: skip
    extra = {"controller": [f"executor:={executor}"], "supervisor": [f"executor:={executor}"]}
    res = bringup(None, duration=seconds, bag=out / name, mode=mode, domain_id=domain,
                  priority=priority, extra_params=extra, timeout=120 + 4 * seconds)  # fmt: skip
    if res.status != 0:
        print(f"  {name}: bring-up failed ({res.status}): {res.message}")
    return res


def _print(title: str, fig: dict[str, Any]) -> None:
    print(f"== {title}")
    for k, v in fig.items():
        if isinstance(v, float):
            print(f"  {k:28s} {v:.4g}")
        elif isinstance(v, dict):
            print(f"  {k:28s} " + ", ".join(f"{n} {x:.1f}" for n, x in v.items()))
        else:
            print(f"  {k:28s} {v}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="realtime run [s] (60)")
    ap.add_argument("--lockstep-seconds", type=float, default=20.0, help="lockstep run [s]")
    ap.add_argument("--priority", type=int, default=None,
                    help="SCHED_FIFO priority of simulator + controller in realtime "
                    "(default: bring-up's, 50 if allowed; 0: normal scheduling)")
    ap.add_argument("--compare-executors", action="store_true",
                    help="also run both modes (10 s each) with SingleThreadedExecutor")
    ap.add_argument("--out", type=Path, default=None, help="where the bags go (a temp dir)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    domain, _lock = claim_domain()
    out = args.out or Path(tempfile.mkdtemp(prefix="flexjoint_bench_"))
    print(f"ROS_DOMAIN_ID {domain}, bags in {out}, load average {os.getloadavg()}")
    figures: dict[str, Any] = {}
    runs = [("events", args.seconds, args.lockstep_seconds)]
    if args.compare_executors:
        runs += [("single", 10.0, 10.0), ("events", 10.0, 10.0)]
    for i, (executor, rt_s, ls_s) in enumerate(runs):
        tag = f"{executor}{'' if i == 0 else f'_{i}'}"
        if rt_s > 0:
            res = _run(out, f"rt_{tag}", "realtime", rt_s, domain, args.priority, executor)
            if res.summary:
                fig = realtime_figures(res, rt_s)
                _print(f"realtime {rt_s:g} s, {executor} executor", fig)
                figures[f"realtime_{tag}"] = fig
        if ls_s > 0:
            res = _run(out, f"ls_{tag}", "lockstep", ls_s, domain, 0, executor)
            if res.summary:
                fig = lockstep_figures(res, ls_s)
                _print(f"lockstep {ls_s:g} s, {executor} executor", fig)
                figures[f"lockstep_{tag}"] = fig
    print(f"load average after: {os.getloadavg()}")
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
