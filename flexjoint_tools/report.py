"""The paper's figures and a per-round summary from any run's bag (headless or live).

Everything is derived from the contract topics, so a bag recorded from the ROS nodes or from a
hardware driver gives the same report: link and motor states, constraint states, the command,
V (lyapunov), the references and `task_phase` (whose transitions give τ₀ᵏ, t₀ᵏ, t_fᵏ, t_dᵏ).

Figures (Section 7): Fig. 1 left (tip path over all rounds with the circle and the constraints),
Fig. 1 right (V over the first round, phases shaded), Fig. 2 (V(τ₀ᵏ) per cycle), Figs. 3/8 (U on
θ₁ over the first round), Figs. 5/7 (tip x and y against the desired ones).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_tools.metrics import (
    PHASE_KINDS,
    RunArrays,
    Transition,
    cycle_events,
    detachments,
    error_stats,
    lambda_settled,
    non_finite,
    penetration,
    round_slack,
    rounds,
    run_metrics,
    tip_error,
)

__all__ = ["RunArrays", "Transition", "figures", "summarize", "write_report"]

Array = NDArray[np.float64]


def summarize(ra: RunArrays, nu_p: Array | None = None) -> dict[str, Any]:
    """`summary.json`: per round penetration, tip errors per phase kind, λ vs ν_p, events, and
    the run's flat metrics (those of a sweep's row, :func:`flexjoint_tools.metrics.run_metrics`)."""
    phases = ra.phase_at()
    err = tip_error(ra)
    slack = round_slack(ra)
    entries = []
    for r, (a, b) in enumerate(rounds(ra)):
        sel = (ra.t >= a) & (ra.t < b)
        entry: dict[str, Any] = {"round": r, "t_start": a, "t_end": b}
        entry["max_penetration"] = penetration(ra, sel)
        tip_err = {}
        for kind in PHASE_KINDS:
            stats = error_stats(err, sel & (phases == kind))
            if stats is not None:
                tip_err[kind] = stats
        entry["tip_error"] = tip_err
        if nu_p is not None:
            entry["lambda_vs_nu_p"] = lambda_settled(ra, sel & (phases == "constrained"), nu_p)
        entry["finite"] = non_finite(ra, sel) == 0
        entry["complete"] = bool(ra.period is not None and b - a >= ra.period - slack)
        entry["phases"] = sorted(set(phases[sel].tolist()))
        entries.append(entry)
    cycles = cycle_events(ra)
    status, problems = _status(ra, cycles)
    return {
        "status": status,
        "problems": problems,
        "duration": float(ra.t[-1] - ra.t[0]),
        "samples": len(ra.t),
        "rounds": entries,
        "cycles": cycles,
        "detachments": detachments(ra),
        "V_tau_0": [c.get("V_tau_0") for c in cycles],
        "phases_visited": sorted(set(phases.tolist())),
        "metrics": run_metrics(ra, nu_p),
    }


def _status(ra: RunArrays, cycles: list[dict[str, Any]]) -> tuple[str, list[str]]:
    """The run's status as the phase logic told it: ``stuck`` if the task stopped in a phase it
    could not leave (a transition with reason ``abort``), ``timeout`` if a t_f was forced at the
    bound on I_k (reason ``timeout``), else ``ok``; and one line per such event."""
    problems, status = [], "ok"
    for c in cycles:
        if c.get("timed_out"):
            status = "timeout"
            problems.append(f"cycle {c['cycle']}: t_f forced at {c['t_f']:.3f} s (the impact "
                            f"phase did not settle within the bound on I_k)")
    for c in cycles:
        if "aborted" in c:
            status = "stuck"
            phase = "impact" if c["t_0"] is not None else "approach"
            problems.append(f"cycle {c['cycle']}: task stopped in {phase} at "
                            f"{c['aborted']:.3f} s (tau_0 = {c['tau_0']:.3f} s)")
    return status, problems


def figures(ra: RunArrays, out_dir: Path, circle: dict[str, Any] | None = None) -> list[Path]:
    """Draw the paper's figures as PNG files into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    first = rounds(ra)[0]
    f_sel = (ra.t >= first[0]) & (ra.t < first[1])
    phases = ra.phase_at()

    def save(fig, name):
        p = out_dir / name
        fig.tight_layout()
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)

    # Fig. 1 left: tip path, circle, constraints
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot(ra.tip[:, 0], ra.tip[:, 1], lw=0.8, label="tip")
    ax.plot(ra.p_nc[:, 0], ra.p_nc[:, 1], "k--", lw=0.6, label="nominal $q^{nc}$")
    ax.plot(ra.p_d[:, 0], ra.p_d[:, 1], "g:", lw=0.8, label="desired $q_d$")
    _draw_constraints(ax, ra)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Fig. 1 (left): tip trajectory, all rounds")
    ax.legend(loc="upper right", fontsize=8)
    save(fig, "fig1_left_tip_path.png")

    # Fig. 1 right: V over the first round with phases shaded
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.semilogy(ra.t[f_sel], np.maximum(ra.V[f_sel], 1e-16), lw=0.8)
    _shade_phases(ax, ra.t[f_sel], phases[f_sel])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V (6)")
    ax.set_title("Fig. 1 (right): Lyapunov function, first round")
    save(fig, "fig1_right_V_first_round.png")

    # Fig. 2: V(τ₀ᵏ) per cycle
    cycles = cycle_events(ra)
    vt = [(c["cycle"], c["V_tau_0"]) for c in cycles if c.get("V_tau_0") is not None]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if vt:
        k, v = zip(*vt, strict=True)
        ax.semilogy(k, v, "o-")
    ax.set_xlabel("cycle k")
    ax.set_ylabel(r"$V(\tau_0^k)$")
    ax.set_title("Fig. 2: V at the start of each transition")
    save(fig, "fig2_V_tau0.png")

    # Figs. 3/8: U on θ₁ over the first round
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(ra.t[f_sel], ra.U[f_sel, 0], lw=0.8)
    _shade_phases(ax, ra.t[f_sel], phases[f_sel])
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$U_1$ [N m]")
    ax.set_title("Figs. 3/8: control applied to θ₁, first round")
    save(fig, "fig3_U1_first_round.png")

    # Figs. 5/7: tip x, y against the desired ones
    fig, axs = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for i, lab in enumerate("xy"):
        axs[i].plot(ra.t, ra.tip[:, i], lw=0.8, label=f"{lab}")
        axs[i].plot(ra.t, ra.p_d[:, i], "--", lw=0.8, label=f"{lab}$_d$")
        axs[i].set_ylabel(f"{lab} [m]")
        axs[i].legend(loc="upper right", fontsize=8)
    axs[1].set_xlabel("t [s]")
    axs[0].set_title("Figs. 5/7: end-effector coordinates vs desired")
    save(fig, "fig5_7_tip_xy.png")
    return paths


_PHASE_COLORS = {
    "approach": "#ffd27f",
    "impact": "#ff7f7f",
    "constrained": "#9fd39f",
    "detach": "#9fbfff",
}


def _shade_phases(ax, t: Array, phases: Array) -> None:
    if len(t) == 0:
        return
    start = 0
    seen = set()
    for k in range(1, len(t) + 1):
        if k == len(t) or phases[k] != phases[start]:
            ph = phases[start]
            if ph in _PHASE_COLORS:
                ax.axvspan(
                    t[start],
                    t[k - 1],
                    color=_PHASE_COLORS[ph],
                    alpha=0.4,
                    lw=0,
                    label=None if ph in seen else ph,
                )
                seen.add(ph)
            start = k
    if seen:
        ax.legend(loc="upper right", fontsize=7)


def _draw_constraints(ax, ra: RunArrays) -> None:
    if ra.normals is None or ra.offsets is None:
        return
    xs = np.concatenate([ra.tip[:, 0], ra.p_nc[:, 0]])
    ys = np.concatenate([ra.tip[:, 1], ra.p_nc[:, 1]])
    lo = np.array([np.nanmin(xs), np.nanmin(ys)]) - 0.1
    hi = np.array([np.nanmax(xs), np.nanmax(ys)]) + 0.1
    for name, n, o in zip(ra.constraint_names, ra.normals, ra.offsets, strict=True):
        # points p with n·p + o = 0 across the box
        d = np.array([-n[1], n[0]])
        p0 = -o * n
        s = np.linspace(-3, 3, 2)
        pts = p0[None, :] + s[:, None] * d[None, :]
        ax.plot(pts[:, 0], pts[:, 1], color="0.3", lw=1.5)
        mid = np.clip(p0, lo, hi)
        ax.annotate(name, mid, fontsize=8, color="0.3")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def write_report(ra: RunArrays, out_dir: Path, nu_p: Array | None = None) -> tuple[Path, list]:
    """Write `summary.json` and the figures; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarize(ra, nu_p)
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2))
    return path, figures(ra, out_dir)
