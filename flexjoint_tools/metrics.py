"""A run's metrics from its arrays: one implementation for `flexjoint report` and `flexjoint sweep`.

:class:`RunArrays` holds a run on the sample grid of joint_states, built from a bag
(:mod:`flexjoint_tools.run_arrays`) or from a headless ``RunResult`` (no bag). The functions
below derive the §7 figures of merit from it: rounds [rT, (r + 1)T), the transition cycles
(τ₀ᵏ, t₀ᵏ, t_fᵏ, V(τ₀ᵏ), impacts), detachments, tip errors per phase kind, λ against ν_p (12)
on settled constrained phases, penetration, saturated commands, non-finite samples.
:func:`run_metrics` flattens them into the one row per run of a sweep; ``summary.json`` carries
the same row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_common.contract import PHASES

__all__ = [
    "METRIC_FAMILIES",
    "RunArrays",
    "Transition",
    "cycle_events",
    "detachments",
    "error_stats",
    "lambda_settled",
    "non_finite",
    "penetration",
    "round_slack",
    "rounds",
    "run_metrics",
    "saturations",
    "tip_error",
]

Array = NDArray[np.float64]

PHASE_KINDS = PHASES  # the task phases of the contract, in their order


@dataclass(frozen=True, slots=True)
class Transition:
    """One `task_phase` message."""

    t: float
    phase: str
    cycle: int
    active: tuple[str, ...]
    reason: str = ""  # "timeout" (t_f forced at the bound on I_k), "abort" (task stopped)


@dataclass
class RunArrays:
    """A run on the sample grid of joint_states (other topics aligned by stamp)."""

    t: Array
    q: Array
    theta: Array
    U: Array  # applied (motor_states.effort)
    U_cmd: Array  # motor_command, aligned to the sample it was computed from (NaN if missing)
    V: Array  # lyapunov, aligned likewise
    gap: Array
    lambda_: Array
    tip: Array
    p_d: Array
    p_nc: Array
    constraint_names: tuple[str, ...]
    transitions: list[Transition] = field(default_factory=list)
    normals: Array | None = None
    offsets: Array | None = None
    period: float | None = None  # of the nominal, for the rounds of §7

    @classmethod
    def from_result(
        cls,
        res: Any,
        names: tuple[str, ...],
        normals: Array,
        offsets: Array,
        period: float | None = None,
    ) -> RunArrays:
        """From a headless ``RunResult`` (no bag)."""
        trs = [Transition(s.stamp, s.phase.value, s.cycle, s.active, s.reason)
               for s in res.transitions]
        return cls(
            res.t,
            res.q,
            res.theta,
            res.U,
            res.U_cmd,
            res.V,
            res.gap,
            res.lambda_,
            res.tip,
            res.p_d,
            res.p_nc,
            names,
            trs,
            normals,
            offsets,
            period,
        )

    def _last_transition(self) -> NDArray[np.intp]:
        """Per sample, 1 + the index of the last transition at or before it (0: none yet)."""
        stamps = np.array([tr.t for tr in self.transitions], dtype=float)
        return np.searchsorted(stamps, self.t + 1e-12, side="right")

    def phase_at(self) -> NDArray[np.str_]:
        """Phase label per sample: that of the last transition at or before it (free first)."""
        labels = np.array(["free", *(tr.phase for tr in self.transitions)], dtype=np.str_)
        return labels[self._last_transition()]

    def phase_codes(self) -> NDArray[np.int8]:
        """:meth:`phase_at` as indices in PHASE_KINDS (−1: another phase name); ~10x faster."""
        kinds = {k: i for i, k in enumerate(PHASE_KINDS)}
        codes = np.array([0, *(kinds.get(tr.phase, -1) for tr in self.transitions)], np.int8)
        return codes[self._last_transition()]


def rounds(ra: RunArrays) -> list[tuple[float, float]]:
    """Rounds of §7: [rT, (r + 1)T) with T the nominal's period (the last may be partial)."""
    T = ra.period
    t0, t1 = float(ra.t[0]), float(ra.t[-1])
    if not T or T <= 0:
        return [(t0, t1 + 1e-9)]
    out = []
    r = int(t0 // T)
    while r * T <= t1 + 1e-9:
        a, b = max(r * T, t0), min((r + 1) * T, t1 + 1e-9)
        if b - a > 1e-6:
            out.append((a, b))
        r += 1
    return out


def round_slack(ra: RunArrays) -> float:
    """A round ending within this of T is complete: two sample periods (1 kHz, 500 Hz, ... arms),
    at least 2 ms."""
    return max(2e-3, 2.0 * float(np.median(np.diff(ra.t)))) if len(ra.t) > 1 else 2e-3


def _round_of(ra: RunArrays, t: float) -> int:
    return int((t + 1e-9) // ra.period) if ra.period and ra.period > 0 else 0


def cycle_events(ra: RunArrays) -> list[dict[str, Any]]:
    """Per transition cycle: τ₀ (approach), t₀ (impact), t_f (constrained), V(τ₀), impacts, its
    round and its kind (the constraints it adds: those active at t_f and not at τ₀; for a cycle
    that never settles, the inactive constraint nearest at its last instant)."""
    cycles: list[dict[str, Any]] = []
    trs = ra.transitions
    for i, tr in enumerate(trs):
        if tr.phase != "approach":
            continue
        c: dict[str, Any] = {"cycle": tr.cycle, "tau_0": tr.t, "t_0": None, "t_f": None}
        for nxt in trs[i + 1 :]:
            if nxt.phase == "impact" and c["t_0"] is None:
                c["t_0"] = nxt.t
            elif nxt.reason == "abort":
                c["aborted"] = nxt.t
                break
            elif nxt.phase == "constrained" and c["t_0"] is not None:
                c["t_f"] = nxt.t
                c["active"] = list(nxt.active)
                c["timed_out"] = nxt.reason == "timeout"
                break
            elif nxt.phase == "approach":
                break
        k = int(np.searchsorted(ra.t, tr.t - 1e-12))
        if k < len(ra.V) and math.isfinite(ra.V[k]):
            c["V_tau_0"] = float(ra.V[k])
        if c["t_0"] is not None:
            end = c["t_f"] if c["t_f"] is not None else ra.t[-1]
            # the samples with t₀ − 1e-9 <= t <= end + 1e-9 (t is increasing)
            i0 = int(np.searchsorted(ra.t, c["t_0"] - 1e-9, side="left"))
            i1 = int(np.searchsorted(ra.t, end + 1e-9, side="right"))
            # impacts: samples where a constraint's force starts (λ from 0 to > 0)
            lam = ra.lambda_[i0:i1] > 0.0
            starts = lam[1:] & ~lam[:-1]
            c["impacts"] = int(starts.sum() + lam[0].sum())
        c["round"] = _round_of(ra, tr.t)
        c["kind"] = _cycle_kind(ra, tr, c)
        cycles.append(c)
    return cycles


def _cycle_kind(ra: RunArrays, approach: Transition, c: dict[str, Any]) -> str:
    before = set(approach.active)
    if c.get("active") is not None:
        added = [n for n in ra.constraint_names if n in c["active"] and n not in before]
        if added:
            return "+".join(added)
    t = c["t_0"] if c["t_0"] is not None else approach.t
    k = min(int(np.searchsorted(ra.t, t - 1e-12)), len(ra.t) - 1)
    free = [i for i, n in enumerate(ra.constraint_names) if n not in before]
    if not free or not np.all(np.isfinite(ra.gap[k, free])):
        return "unknown"
    return ra.constraint_names[free[int(np.argmin(ra.gap[k, free]))]]


def detachments(ra: RunArrays) -> list[dict[str, Any]]:
    out = []
    prev_active: tuple[str, ...] = ()
    for tr in ra.transitions:
        if tr.phase == "detach" and len(tr.active) < len(prev_active):
            out.append({"t_d": tr.t, "released": sorted(set(prev_active) - set(tr.active))})
        prev_active = tr.active
    return out


def tip_error(ra: RunArrays) -> Array:
    """|p − p_d| per sample: the tip against the desired one (the sum of squares in column
    order, as ``np.linalg.norm(axis=1)`` but column by column: the same bits, ~10x faster)."""
    d = ra.tip - ra.p_d
    s = d[:, 0] * d[:, 0]
    for j in range(1, d.shape[1]):
        s += d[:, j] * d[:, j]
    return np.sqrt(s)


def error_stats(err: Array, sel: NDArray[np.bool_]) -> dict[str, float] | None:
    """Max and RMS of ``err`` over the selected samples (None if none is)."""
    if not sel.any():
        return None
    e = err[sel]
    return {"max": float(e.max()), "rms": float(np.sqrt(np.mean(e**2)))}


def penetration(ra: RunArrays, sel: NDArray[np.bool_]) -> dict[str, float]:
    """Largest penetration max(0, −gap) per constraint over the selected samples."""
    return {
        name: float(max(0.0, -ra.gap[:, i][sel].min())) if sel.any() else 0.0
        for i, name in enumerate(ra.constraint_names)
    }


def _all_columns(b: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``b.all(axis=1)`` column by column (numpy's reduction over a short last axis is ~20x
    slower on a run's (n, 2) arrays)."""
    out = np.ones(b.shape[0], dtype=bool)
    for j in range(b.shape[1]):
        out &= b[:, j]
    return out


def non_finite(ra: RunArrays, sel: NDArray[np.bool_]) -> int:
    """Selected samples with a non-finite position q or applied torque U."""
    ok = _all_columns(np.isfinite(ra.q)) & _all_columns(np.isfinite(ra.U))
    return int((sel & ~ok).sum())


def saturations(ra: RunArrays) -> int:
    """Commands the arm saturated: samples k whose command differs from the torque applied over
    the next step (U_{k+1} = sat(U_cmd,k), zero-order hold); unrecorded commands not counted."""
    cmd, applied = ra.U_cmd[:-1], ra.U[1:]
    known = _all_columns(np.isfinite(cmd)) & _all_columns(np.isfinite(applied))
    return int((known & ~_all_columns(cmd == applied)).sum())


def lambda_settled(ra: RunArrays, con: NDArray[np.bool_], nu_p: Array) -> dict[str, Any]:
    """λ on settled constrained phases (the last 80 % of each run of samples selected by
    ``con``, the constrained ones), relative to ν_p."""
    out: dict[str, Any] = {}
    idx = np.flatnonzero(con)
    if idx.size == 0:
        return out
    # split into contiguous segments, keep the settled tail of each
    cuts = np.flatnonzero(np.diff(idx) > 1) + 1
    for seg in np.split(idx, cuts):
        tail = seg[int(0.2 * len(seg)) :]
        for i, name in enumerate(ra.constraint_names):
            lam = ra.lambda_[tail, i]
            on = lam > 0.0
            if on.mean() < 0.5:
                continue
            rel = np.abs(lam[on] - nu_p[i]) / nu_p[i]
            d = out.setdefault(name, {"max_rel_error": 0.0, "mean": []})
            d["max_rel_error"] = max(d["max_rel_error"], float(rel.max()))
            d["mean"].append(float(lam[on].mean()))
    return out


#: The metric families of :func:`run_metrics` (a sweep spec's ``metrics`` names them).
METRIC_FAMILIES: dict[str, str] = {
    "tip_error_free": "tip_error_free_max, _rms [m]: free phases from the second round on (t ≥ T)",
    "lambda_error": "lambda_error_max, lambda_error_<constraint>: max |λ − ν_p| / ν_p, settled",
    "V_tau0": "V_tau0_r<round>_<kind>: V (6) at τ₀ of each transition (round from 0)",
    "impacts": "impacts_r<round>_<kind>, impacts_max: impacts of each transition",
    "rounds_completed": "rounds_completed: rounds of period T fully simulated",
    "saturations": "saturations: commands the arm saturated",
    "penetration": "penetration_max, penetration_<constraint> [m]: max(0, −gap)",
    "non_finite": "non_finite: samples with a non-finite q or U",
}


def run_metrics(ra: RunArrays, nu_p: Array | None) -> dict[str, float | int]:
    """The flat metrics of one run (a sweep's row; ``summary.json``'s ``metrics``).

    NaN where a metric has no sample (e.g. no free phase after the first round, no settled
    constrained phase)."""
    phases = ra.phase_codes()
    err = tip_error(ra)
    T = ra.period if ra.period and ra.period > 0 else 0.0
    out: dict[str, float | int] = {}
    late = error_stats(err, (phases == PHASE_KINDS.index("free")) & (ra.t >= T - 1e-9))
    out["tip_error_free_max"] = late["max"] if late else math.nan
    out["tip_error_free_rms"] = late["rms"] if late else math.nan
    all_ = np.ones(len(ra.t), dtype=bool)
    con = phases == PHASE_KINDS.index("constrained")
    lam = lambda_settled(ra, con, nu_p) if nu_p is not None else {}
    per = {n: lam[n]["max_rel_error"] if n in lam else math.nan for n in ra.constraint_names}
    out["lambda_error_max"] = max((v for v in per.values() if not math.isnan(v)),
                                  default=math.nan)  # fmt: skip
    out.update({f"lambda_error_{n}": v for n, v in per.items()})
    impacts = []
    for c in cycle_events(ra):
        tag = f"r{c['round']}_{c['kind']}"
        if f"V_tau0_{tag}" in out:  # a second cycle of the same kind in a round: numbered
            tag = f"{tag}_{c['cycle']}"
        out[f"V_tau0_{tag}"] = c.get("V_tau_0", math.nan)
        out[f"impacts_{tag}"] = c.get("impacts", 0)
        impacts.append(c.get("impacts", 0))
    out["impacts_max"] = max(impacts, default=0)
    slack = round_slack(ra)
    out["rounds_completed"] = sum(1 for a, b in rounds(ra) if T and b - a >= T - slack)
    out["saturations"] = saturations(ra)
    pen = penetration(ra, all_)
    out["penetration_max"] = max(pen.values(), default=0.0)
    out.update({f"penetration_{n}": v for n, v in pen.items()})
    out["non_finite"] = non_finite(ra, all_)
    return out


def metric_family(column: str) -> str | None:
    """The family of a :func:`run_metrics` column (None if it is none of them)."""
    for fam in METRIC_FAMILIES:
        if column == fam or column.startswith(fam + "_"):
            return fam
    return None
