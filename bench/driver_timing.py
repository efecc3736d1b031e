"""Tracking against arms that are not ours: sample rate, transport delay and jitter.

Runs ``flexjoint bringup`` (supervisor + simulator + controller over DDS on localhost, a domain
no test run holds) with the simulator behaving like other hardware (``simulator.publish_every``,
``transport_delay``, ``jitter``: :mod:`flexjoint_sim.publication`) and prints per scenario,
from the bag's report (``flexjoint report``'s summary) and the nodes' last diagnostics:

- free-phase tip error |p_tip − p_d|, max over the rounds after the first (round 0 starts from
  rest) and over all rounds;
- λ error on the settled constrained phases, max |λ − ν_p| / ν_p per constraint;
- V(τ₀) of each transition cycle, and t₀ − τ₀ (approach to first impact), max;
- faults: the arm's final state, missed commands, the controller's stale events, and the
  bring-up's exit status.

Scenarios (``--only NAME ...`` to pick): ``1kHz``, ``500Hz``, ``1kHz+1ms``, ``500Hz+1ms`` in
lockstep (deterministic; a delay acts in sim time there, jitter below a period would change
nothing), and ``rt_1kHz``, ``rt_1kHz±0.3ms``, ``rt_500Hz``, ``rt_500Hz±0.3ms`` in realtime
(wall-clock delays; noisy on a loaded machine).

    .venv/bin/python bench/driver_timing.py [--seconds 30] [--only 1kHz 500Hz ...]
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

from _domains import claim_domain  # bench/ is on sys.path when run as a script

from flexjoint_control.bag_arrays import read_run_arrays
from flexjoint_control.bringup import bringup
from flexjoint_control.report import summarize

#: name -> (mode, publish_every, transport_delay [s], jitter [s])
SCENARIOS: dict[str, tuple[str, int, float, float]] = {
    "1kHz": ("lockstep", 1, 0.0, 0.0),
    "500Hz": ("lockstep", 2, 0.0, 0.0),
    "1kHz+1ms": ("lockstep", 1, 0.001, 0.0),
    "500Hz+1ms": ("lockstep", 2, 0.001, 0.0),
    "rt_1kHz": ("realtime", 1, 0.0, 0.0),
    "rt_1kHz±0.3ms": ("realtime", 1, 0.0, 0.0003),
    "rt_500Hz": ("realtime", 2, 0.0, 0.0),
    "rt_500Hz±0.3ms": ("realtime", 2, 0.0, 0.0003),
}


def _max(values: list[float]) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return max(values) if values else math.nan


def figures(res: Any) -> dict[str, Any]:
    """The table's figures of one bring-up."""
    ra, nu_p = read_run_arrays(res.bag)
    s = summarize(ra, nu_p)
    free = [r["tip_error"].get("free", {}).get("max") for r in s["rounds"]]
    lam: dict[str, float] = {}
    for r in s["rounds"]:
        for name, d in r.get("lambda_vs_nu_p", {}).items():
            lam[name] = max(lam.get(name, 0.0), d["max_rel_error"])
    cyc = s["cycles"]
    arm = res.summary.get("last_diagnostics", {}).get("arm", {})
    ctl = res.controller_final
    return {
        "free_tip_error_after_round0_m": _max(free[1:]),
        "free_tip_error_all_m": _max(free),
        "lambda_rel_error": lam,
        "V_tau_0": s["V_tau_0"],
        "t0_minus_tau0_max_s": _max([c["t_0"] - c["tau_0"] for c in cyc if c["t_0"] is not None]),
        "cycles_settled": sum(1 for c in cyc if c["t_f"] is not None),
        "cycles": len(cyc),
        "arm_state": arm.get("state", "?"),
        "commands_missed": int(arm.get("commands_missed", -1)),
        "overruns": int(arm.get("overruns", -1)),
        "stale_events": ctl.get("stale_events"),
        "bringup_status": res.status,
    }


def _row(name: str, f: dict[str, Any]) -> str:
    lam = ", ".join(f"{k} {100 * v:.2g} %" for k, v in f["lambda_rel_error"].items()) or "-"
    V = [v for v in f["V_tau_0"] if v is not None]
    v_txt = f"{min(V):.2g}–{max(V):.2g}" if V else "-"
    return (f"| {name} | {f['free_tip_error_after_round0_m']:.2g} "
            f"({f['free_tip_error_all_m']:.2g}) | {lam} | {v_txt} | "
            f"{f['t0_minus_tau0_max_s']:.3g} | {f['arm_state']}, {f['commands_missed']} missed, "
            f"{f['stale_events']} stale, exit {f['bringup_status']} |")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="task time per run [s] (30)")
    ap.add_argument("--only", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS),
                    help="scenarios to run (default: all)")
    ap.add_argument("--out", type=Path, default=None, help="where the bags go (a temp dir)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    domain, _lock = claim_domain()
    out = args.out or Path(tempfile.mkdtemp(prefix="flexjoint_drivers_"))
    print(f"ROS_DOMAIN_ID {domain}, bags in {out}, load average {os.getloadavg()}")
    table: dict[str, Any] = {}
    for name in args.only:
        mode, every, delay, jitter = SCENARIOS[name]
        params = [f"simulator.publish_every:={every}", f"simulator.transport_delay:={delay}",
                  f"simulator.jitter:={jitter}"]  # fmt: skip
        t = time.monotonic()
        res = bringup(None, duration=args.seconds, bag=out / name.replace("±", "pm"), mode=mode,
                      domain_id=domain, priority=0 if mode == "lockstep" else None,
                      extra_params={"simulator": params}, timeout=120 + 4 * args.seconds)  # fmt: skip
        if not res.summary:
            print(f"{name}: bring-up failed ({res.status}): {res.message}")
            continue
        f = figures(res)
        f["wall_s"] = time.monotonic() - t
        table[name] = f
        print(f"{name} ({mode}, {f['wall_s']:.0f} s wall): {json.dumps(f)}", flush=True)
    print(f"load average after: {os.getloadavg()}")
    print("\n| scenario | free-phase tip error, rounds ≥ 1 (all) [m] | λ error | V(τ₀) | "
          "t₀ − τ₀ max [s] | faults |\n|---|---|---|---|---|---|")
    for name, f in table.items():
        print(_row(name, f))
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
