"""Tracking against arms that are not ours: sample rate, transport delay and jitter.

The simulator behaves like other hardware with ``simulator.publish_every``, ``transport_delay``
and ``jitter`` (:mod:`flexjoint_sim.publication`). Per scenario this prints:

- free-phase tip error |p_tip − p_d|, max over the rounds after the first (round 0 starts from
  rest) and over all rounds;
- λ error on the settled constrained phases, max |λ − ν_p| / ν_p per constraint;
- V(τ₀) of each transition cycle (the table: the largest over rounds ≥ 1 of the cycles onto
  each constrained set), and t₀ − τ₀ (approach to first impact), max over rounds ≥ 1;
- faults: missed commands, and for the bring-ups the arm's final state, the controller's stale
  events and the bring-up's exit status.

Lockstep scenarios (``1kHz``, ``500Hz``, ``1kHz+1ms``, ``500Hz+1ms``, ``1kHz±0.3ms``,
``1kHz+0.7±0.3ms``: published 0.7–1.3 ms late, half of them after the next tick) run
headless, in this process: the runner's plant, controller and phase machine
(:class:`flexjoint_control.headless.runner.Loop`) with the simulator node's lockstep rule
(the same :class:`~flexjoint_sim.publication.PublicationQueue`: the tick at τ releases what
is due before τ + T and applies the command of the newest sample released, the controller
answering every released sample at once), a few seconds per minute of task. Without delay
and decimation this is ``flexjoint run`` bit for bit (checked here), and a lockstep bring-up
over DDS is too.
Realtime scenarios (``rt_1kHz``, ``rt_1kHz±0.3ms``, ``rt_500Hz``, ``rt_500Hz±0.3ms``) run
``flexjoint bringup --mode realtime`` (supervisor + simulator + controller over DDS on
localhost, a domain no test run holds): wall-clock delays, noisy on a loaded machine.

    .venv/bin/python bench/driver_timing.py [--seconds 60] [--only 1kHz 500Hz ...]
        [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _domains import claim_domain  # bench/ is on sys.path when run as a script

from flexjoint_common.config import default_config_path
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_control.headless.runner import Loop, load_run_config, simulate
from flexjoint_sim.publication import PublicationQueue, PublicationTiming
from flexjoint_tools.report import RunArrays, Transition, summarize
from flexjoint_tools.run_arrays import read_run_arrays

#: name -> (mode, publish_every, transport_delay [s], jitter [s])
SCENARIOS: dict[str, tuple[str, int, float, float]] = {
    "1kHz": ("lockstep", 1, 0.0, 0.0),
    "500Hz": ("lockstep", 2, 0.0, 0.0),
    "1kHz+1ms": ("lockstep", 1, 0.001, 0.0),
    "500Hz+1ms": ("lockstep", 2, 0.001, 0.0),
    "1kHz±0.3ms": ("lockstep", 1, 0.0, 0.0003),
    "1kHz+0.7±0.3ms": ("lockstep", 1, 0.0007, 0.0003),  # half the samples one period late
    "rt_1kHz": ("realtime", 1, 0.0, 0.0),
    "rt_1kHz±0.3ms": ("realtime", 1, 0.0, 0.0003),
    "rt_500Hz": ("realtime", 2, 0.0, 0.0),
    "rt_500Hz±0.3ms": ("realtime", 2, 0.0, 0.0003),
}


def headless_lockstep(cfg: Any, seconds: float, every: int, delay: float,
                      jitter: float) -> tuple[RunArrays, np.ndarray, dict[str, int]]:  # fmt: skip
    """The lockstep bring-up's loop in process (see the module docstring): RunArrays of the
    samples the controller received, ν_p, counters."""
    loop = Loop(cfg)
    h_ns = loop.plant.h_ns
    timing = PublicationTiming(h_ns, every, round(delay * 1e9), round(jitter * 1e9))
    queue: PublicationQueue[Any] = PublicationQueue(timing)
    T = timing.period_ns
    queue.push(0, 0, loop.sample)
    due = queue.flush()  # the arm waits for its first command: time stands
    rows: dict[str, list] = {k: [] for k in ("t", "q", "theta", "U", "U_cmd", "V", "gap",
                                             "lambda_", "p_d", "p_nc")}  # fmt: skip
    U = np.zeros(loop.plant.model.n)
    answered: dict[int, np.ndarray] = {}
    counters = {"ticks": 0, "unjudged_ticks": 0, "samples_answered": 0}
    n = math.floor(seconds * 1e9 / T + 1e-9)
    for k in range(n + 1):
        if k:
            due = queue.due_before_tick(k * T)
        for s in due:  # the controller answers every sample released, in order
            ref, cmd = loop.command(s)
            answered[s.stamp_ns] = cmd.U
            for key, v in (("t", s.t), ("q", s.q), ("theta", s.theta), ("U", s.U),
                           ("U_cmd", cmd.U), ("V", cmd.V), ("gap", s.gap),
                           ("lambda_", s.lambda_), ("p_d", ref.p_d), ("p_nc", ref.p_nc)):
                rows[key].append(v)  # fmt: skip
            counters["samples_answered"] += 1
        if k == n:
            break
        required = queue.judge()
        counters["ticks"] += 1
        if required is None:
            counters["unjudged_ticks"] += 1
        else:
            U = answered.pop(required)
            answered = {st: u for st, u in answered.items() if st > required}
        for _ in range(every):
            loop.advance(U)
        queue.push((k + 1) * T, (k + 1) * T, loop.sample)
    a = {key: np.array(v) for key, v in rows.items()}
    cc = cfg.control
    hp = HalfPlaneSet.from_params(cc.constraints)
    trs = [Transition(p.stamp, p.phase.value, p.cycle, p.active)
           for p in loop.machine.transitions]  # fmt: skip
    ra = RunArrays(a["t"], a["q"], a["theta"], a["U"], a["U_cmd"], a["V"], a["gap"],
                   a["lambda_"], loop.plant.model.tips(a["q"]), a["p_d"], a["p_nc"], hp.names,
                   trs, hp.normals, hp.offsets, cc.task.circle.period)  # fmt: skip
    return ra, np.asarray(cc.control.nu_p, dtype=float), counters


def _max(values: list[float | None]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return max(finite) if finite else math.nan


def figures(ra: RunArrays, nu_p: np.ndarray) -> dict[str, Any]:
    """The table's figures of one run (task time from 0)."""
    s = summarize(ra, nu_p)
    free = [r["tip_error"].get("free", {}).get("max") for r in s["rounds"]]
    lam: dict[str, float] = {}
    for r in s["rounds"]:
        for name, d in r.get("lambda_vs_nu_p", {}).items():
            lam[name] = max(lam.get(name, 0.0), d["max_rel_error"])
    cyc = s["cycles"]
    by_round: dict[int, float] = {}
    by_set: dict[str, float] = {}  # rounds >= 1, per constrained set reached (floor, floor+wall)
    for c in cyc:
        if c.get("V_tau_0") is not None:
            r = int(c["tau_0"] // ra.period)
            by_round[r] = max(by_round.get(r, 0.0), c["V_tau_0"])
            key = "+".join(c.get("active", ["?"]))
            if r >= 1:
                by_set[key] = max(by_set.get(key, 0.0), c["V_tau_0"])
    return {
        "free_tip_error_after_round0_m": _max(free[1:]),
        "free_tip_error_all_m": _max(free),
        "lambda_rel_error": lam,
        "V_tau_0": s["V_tau_0"],
        "V_tau_0_max_by_round": [by_round.get(r) for r in range(max(by_round, default=-1) + 1)],
        "V_tau_0_max_by_set": by_set,
        "t0_minus_tau0_max_s": _max([c["t_0"] - c["tau_0"] for c in cyc if c["t_0"] is not None
                                     and c["tau_0"] >= ra.period]),
        "cycles_settled": sum(1 for c in cyc if c["t_f"] is not None),
        "cycles": len(cyc),
    }


def _task_time(ra: RunArrays, origin_s: float) -> RunArrays:
    """A bring-up's arrays from its origin on, in task time (the bag's are stamps)."""
    keep = ra.t >= origin_s - 1e-9
    cut = {f: getattr(ra, f)[keep] for f in ("q", "theta", "U", "U_cmd", "V", "gap",
                                              "lambda_", "tip", "p_d", "p_nc")}  # fmt: skip
    trs = [Transition(tr.t - origin_s, tr.phase, tr.cycle, tr.active) for tr in ra.transitions]
    return RunArrays(ra.t[keep] - origin_s, constraint_names=ra.constraint_names,
                     transitions=trs, normals=ra.normals, offsets=ra.offsets, period=ra.period,
                     **cut)  # fmt: skip


def _row(name: str, f: dict[str, Any]) -> str:
    lam = ", ".join(f"{k} {100 * v:.2g} %" for k, v in f["lambda_rel_error"].items()) or "-"
    v_txt = ", ".join(f"{k} {v:.2g}" for k, v in f["V_tau_0_max_by_set"].items()) or "-"
    return (f"| {name} | {f['free_tip_error_after_round0_m']:.2g} "
            f"({f['free_tip_error_all_m']:.2g}) | {lam} | {v_txt} | "
            f"{f['t0_minus_tau0_max_s']:.3g} | {_faults(f)} |")  # fmt: skip


def _faults(f: dict[str, Any]) -> str:
    if "bringup_status" not in f:
        return f"none (lockstep: no deadline), {f['unjudged_ticks']} ticks without a new sample"
    return (f"{f['arm_state']}, {f['commands_missed']} missed, {f['overruns']} overruns, "
            f"{f['stale_events']} stale, exit {f['bringup_status']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="task time per run [s] (60)")
    ap.add_argument("--only", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS),
                    help="scenarios to run (default: all)")
    ap.add_argument("--out", type=Path, default=None, help="where the bags go (a temp dir)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    cfg = load_run_config(default_config_path())
    print(f"load average {os.getloadavg()}")
    table: dict[str, Any] = {}
    domain = out = None
    for name in args.only:
        mode, every, delay, jitter = SCENARIOS[name]
        t = time.monotonic()
        if mode == "lockstep":
            ra, nu_p, counters = headless_lockstep(cfg, args.seconds, every, delay, jitter)
            f = figures(ra, nu_p)
            f.update(counters, commands_missed=0)
            if (every, delay, jitter) == (1, 0.0, 0.0):  # the loop is flexjoint run's
                ref = simulate(cfg, args.seconds, compiled=False)
                f["equals_flexjoint_run"] = bool(np.array_equal(ref.U_cmd, ra.U_cmd)
                                                 and np.array_equal(ref.q, ra.q))  # fmt: skip
        else:
            from flexjoint_tools.bringup import bringup

            if domain is None:
                domain, _lock = claim_domain()
                out = args.out or Path(tempfile.mkdtemp(prefix="flexjoint_drivers_"))
                print(f"ROS_DOMAIN_ID {domain}, bags in {out}")
            params = [f"simulator.publish_every:={every}",
                      f"simulator.transport_delay:={delay}", f"simulator.jitter:={jitter}"]
            res = bringup(None, duration=args.seconds, bag=out / name.replace("±", "pm"),
                          mode=mode, domain_id=domain, extra_params={"simulator": params},
                          timeout=120 + 4 * args.seconds)  # fmt: skip
            if not res.summary:
                print(f"{name}: bring-up failed ({res.status}): {res.message}")
                continue
            ra, nu_p = read_run_arrays(res.bag)
            f = figures(_task_time(ra, res.summary["origin_ns"] * 1e-9), nu_p)
            arm = res.summary.get("last_diagnostics", {}).get("arm", {})
            f.update(arm_state=arm.get("state", "?"),
                     commands_missed=int(arm.get("commands_missed", -1)),
                     overruns=int(arm.get("overruns", -1)),
                     stale_events=res.controller_final.get("stale_events"),
                     bringup_status=res.status)  # fmt: skip
        f["wall_s"] = time.monotonic() - t
        table[name] = f
        print(f"{name} ({mode}, {f['wall_s']:.0f} s wall): {json.dumps(f)}", flush=True)
    print(f"load average after: {os.getloadavg()}")
    print("\n| scenario | free-phase tip error, rounds ≥ 1 (all) [m] | λ error (max, % of ν_p) "
          "| V(τ₀) max, rounds ≥ 1 | t₀ − τ₀ max [s] | faults |\n|---|---|---|---|---|---|")
    for name, f in table.items():
        print(_row(name, f))
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
