"""Robustness of the laws to a plant that is not the controller's model (issue 12).

Each row is one headless run (default 60 s, six rounds of §7) where only the plant differs
(:func:`flexjoint_control.headless.plant_overrides.plant_overrides`): link masses, link
inertias, stiffness and motor inertias ±10 %, restitution e on both constraints, encoder
quantisation, one sample of delay. Laws: flexible (K = 2000, the paper run) and the rigid
baseline at K = 200 and 2000 (``--set arm.stiffness``: both sides). Prints a Markdown table
(the README's), ``--json FILE`` writes the figures.

Columns: free-phase tip error from round 2 on (max, RMS); λ error on settled constrained phases
(max |λ − ν_p| / ν_p from round 2 on, both constraints); V(τ₀) of the last round per transition
(floor, corner); impacts per transition in the last round (floor, corner); completed rounds
(both transitions of the round reached t_f, both detachments t_d); fallbacks taken (t_f forced
at the bound on I_k / take-off without the measured λ released, after ramp_duration); saturated
commands and the run's status (timeout: a t_f forced at the bound on I_k).

    .venv/bin/python bench/robustness.py [--duration 60] [--rows mass+,e0.7] [--laws flexible]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flexjoint_common.constraints import HalfPlaneSet  # noqa: E402
from flexjoint_common.overrides import apply_overrides  # noqa: E402
from flexjoint_control.headless.plant_overrides import plant_overrides  # noqa: E402
from flexjoint_control.headless.runner import load_run_config, simulate  # noqa: E402
from flexjoint_tools.report import RunArrays, summarize  # noqa: E402

CONFIG = ROOT / "config" / "paper.yaml"


#: name -> plant-only overrides (the paper's values: m = 1, I = 0.5, K = 2000 or 200, J = 0.1)
def rows(K: float) -> dict[str, dict[str, object]]:
    def both(v: float) -> list[float]:
        return [v, v]

    def e(v: float) -> dict[str, object]:
        return {"constraints.floor.restitution": v, "constraints.wall.restitution": v}

    return {
        "nominal (e = 0)": {},
        "link masses +10 %": {"arm.link_masses": both(1.1)},
        "link masses -10 %": {"arm.link_masses": both(0.9)},
        "link inertias +10 %": {"arm.link_inertias": both(0.55)},
        "link inertias -10 %": {"arm.link_inertias": both(0.45)},
        "stiffness +10 %": {"arm.stiffness": both(1.1 * K)},
        "stiffness -10 %": {"arm.stiffness": both(0.9 * K)},
        "motor inertias +10 %": {"arm.motor_inertias": both(0.11)},
        "motor inertias -10 %": {"arm.motor_inertias": both(0.09)},
        "restitution e = 0.3": e(0.3),
        "restitution e = 0.7": e(0.7),
        "encoder 20 bits/turn": {"sensor.encoder_bits": 20},
        "delay 1 sample": {"sensor.delay_samples": 1},
    }


LAWS = {"flexible K=2000": ("flexible", 2000.0), "rigid K=200": ("rigid", 200.0),
        "rigid K=2000": ("rigid", 2000.0)}  # fmt: skip


def figures(res, cfg) -> dict[str, object]:
    """The table's columns from one run."""
    hp = HalfPlaneSet.from_params(cfg.control.constraints)
    period = cfg.control.task.circle.period
    ra = RunArrays.from_result(res, hp.names, hp.normals, hp.offsets, period)
    s = summarize(ra, np.asarray(cfg.control.control.nu_p))
    late = [r for r in s["rounds"][1:] if r["complete"]]
    free = [r["tip_error"]["free"] for r in late if "free" in r["tip_error"]]
    lam = [v["max_rel_error"] for r in late for v in r.get("lambda_vs_nu_p", {}).values()]
    n_rounds = int(res.t[-1] // period + 1e-9)
    done = 0
    for r in range(n_rounds):
        cyc = [c for c in res.cycles if c.round == r]
        # a detachment due after the run's end (the last round's, at t = 60 s) is not asked
        due = [d for d in res.detaches if int(d.t_ramp // period) == r
               and d.t_release < res.t[-1]]  # fmt: skip
        if (len(cyc) == 2 and all(c.t_f is not None for c in cyc)
                and all(d.t_d is not None for d in due)):
            done += 1
    last = n_rounds - 1
    by_kind: dict[str, dict] = {}
    for c in res.cycles:
        if c.round == last:
            by_kind[c.added[0]] = c
    impacts = {int(c["cycle"]): c.get("impacts") for c in s["cycles"]}
    return {
        "status": res.status,
        "free_max": max((f["max"] for f in free), default=math.nan),
        "free_rms": math.sqrt(np.mean([f["rms"] ** 2 for f in free])) if free else math.nan,
        "lambda_err": max(lam, default=math.nan),
        "V_tau0": {k: c.V_tau_0 for k, c in by_kind.items()},
        "impacts": {k: impacts.get(c.k) for k, c in by_kind.items()},
        "rounds": f"{done}/{n_rounds}",
        "saturated": res.counters.get("saturated_commands", 0),
        "finite": bool(np.all(np.isfinite(res.q))),
        "fallbacks": f"{sum(c.timed_out for c in res.cycles)}/"
                     f"{sum(d.timed_out for d in res.detaches)}",
    }


def run_row(law: str, K: float, plant: dict, duration: float) -> dict[str, object]:
    path = CONFIG if K == 2000.0 else apply_overrides(CONFIG, [f"arm.stiffness=[{K},{K}]"])
    cfg = plant_overrides(load_run_config(path), plant)
    t = time.perf_counter()
    res = simulate(cfg, duration, law=law)
    out = figures(res, cfg)
    out["wall"] = time.perf_counter() - t
    return out


def fmt(x: object, spec: str = ".2e") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return format(x, spec)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--laws", default=",".join(LAWS),
                    help="comma-separated, of: " + ", ".join(LAWS))
    ap.add_argument("--rows", default="", help="comma-separated substrings of row names")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = []
    print("| law | plant | free max [m] | free RMS [m] | λ err | V(τ₀) floor | V(τ₀) corner "
          "| impacts floor/corner | rounds | fallbacks I_k/detach | saturated | status |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for law_name in args.laws.split(","):
        law, K = LAWS[law_name]
        for name, plant in rows(K).items():
            if args.rows and not any(p in name for p in args.rows.split(",")):
                continue
            r = run_row(law, K, plant, args.duration)
            results.append({"law": law_name, "row": name, **r})
            imp = "/".join(str(r["impacts"].get(k, "–")) for k in ("floor", "wall"))
            print(f"| {law_name} | {name} | {fmt(r['free_max'])} | {fmt(r['free_rms'])} "
                  f"| {fmt(r['lambda_err'], '.2%')} | {fmt(r['V_tau0'].get('floor'))} "
                  f"| {fmt(r['V_tau0'].get('wall'))} | {imp} | {r['rounds']} | {r['fallbacks']} "
                  f"| {r['saturated']} | {r['status']} |", flush=True)
            print(f"  ({r['wall']:.1f} s wall)", file=sys.stderr, flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
