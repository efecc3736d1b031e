"""Section 7 on config/paper.yaml: six rounds of the headless run against the acceptance figures.

Tolerances and why:
- tip error on free phases ≤ 1e-4 m from round 2 on (the issue's figure);
- λ within 5 % of ν_p on the settled part of constrained phases (consequence (16) of (12));
- V (6) non-increasing on free and constrained phases up to the time-discretisation floor: the
  plant is stepped by Moreau–Jean (second order in free flight, first order through impacts
  and contacts) under a zero-order-hold command (first order), so V does not
  reach 0 on moving phases but settles at ~1e-7 (h = 1 ms), a floor that shrinks ~15× when h is
  halved. Increments above 1e-9 per sample (1 % of that floor) would be real increases. On
  constrained phases this holds once the force target is steady. During the C³ force blend
  that follows t_f (task.slide_duration) the law is exactly passive in continuous time
  (test_controller.py: V̇ ≤ 0 along DOP853 with λ̇, λ̈ of the persistent contact), but the
  zero-order hold over the fast motor–spring mode (√(K/J) h ≈ 0.14) lets V rise by ~1e-6 at
  h = 1 ms; that window is checked separately: its rise must shrink at least as a first-order
  error (×2, the hold's) when h is halved (measured ×3.7), i.e. it is discretisation, not the
  law;
- V(τ₀ᵏ) bounded and not increasing: at h = 1 ms every cycle's V(τ₀) ≤ its first-round value,
  the mean of rounds 4–6 within 10 % of that of rounds 2–3 (no growth), spread ≤ 30 % (bounded
  regime): from round 2 on, V(τ₀) takes two values ~5–9 % apart, as the first impact falls on
  one sample or the next (t₀ on the 1 ms grid). From round 1 on V(τ₀) is a discretisation
  residue (floor ~2e-8, wall ~2e-6 at h = 0.5 ms, against 4e-2 and 5e-4 in round 0), and that
  grid effect remains at any h: at 0.5 ms rounds 2–6 are equal and 3.6 % (floor) / 8 % (wall)
  above round 1, at 0.25 ms they alternate by ±2 % (with the first-order plant as well: +5 % /
  +3 % at 0.25 ms, where at 0.5 ms it happened to decrease). So at h = 0.5 ms V(τ₀ᵏ) is checked
  non-increasing up to its own discretisation error, bounded per round by the difference
  |V_h − V_h/2| with the 1 ms run (an error of order p ≥ 1 at h/2 is |V_h − V_h/2| / (2ᵖ − 1),
  at most that): measured rises 6e-10 and 1.4e-7 against bounds 7e-8 and 2.8e-6.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_control.headless.runner import PHASES, load_run_config, simulate
from flexjoint_tools.report import RunArrays, summarize

CONFIG = "config/paper.yaml"
FLOOR_V_STEP = 1e-9


@pytest.fixture(scope="module")
def paper_run():
    cfg = load_run_config(CONFIG)
    res = simulate(cfg, 60.0)
    hp = HalfPlaneSet.from_params(cfg.control.constraints)
    ra = RunArrays.from_result(res, hp.names, hp.normals, hp.offsets,
                               cfg.control.task.circle.period)
    return res, summarize(ra, np.asarray(cfg.control.control.nu_p)), cfg


def test_six_rounds_every_phase_finite(paper_run):
    res, summary, _ = paper_run
    assert res.status == "ok"
    rounds = summary["rounds"]
    assert len([r for r in rounds if r["complete"]]) == 6
    for r in rounds[:6]:
        assert set(r["phases"]) == set(PHASES), r["round"]
        assert r["finite"]
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.U_cmd))
    assert len(res.cycles) == 12 and all(c.t_f is not None for c in res.cycles)
    assert len(res.detaches) == 12 and not any(d.timed_out for d in res.detaches)


def test_tracking_and_force_from_round_two(paper_run):
    _, summary, _ = paper_run
    for r in summary["rounds"][1:6]:
        assert r["tip_error"]["free"]["max"] <= 1e-4, r["round"]
        for name, lam in r["lambda_vs_nu_p"].items():
            assert lam["max_rel_error"] <= 0.05, (r["round"], name)
        for name, pen in r["max_penetration"].items():
            assert pen <= 1e-9, (r["round"], name)  # projected Moreau–Jean: no penetration


def test_V_nonincreasing_on_free_and_constrained_phases(paper_run):
    res, _, cfg = paper_run
    ph = res.phase
    cuts = np.flatnonzero(np.diff(ph)) + 1
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(ph)], strict=True):
        name = PHASES[ph[a]]
        if res.t[a] < 10.0 or name not in ("free", "constrained"):
            continue
        # the first sample of a phase carries the switch itself (a jump at t_f is the paper's)
        start = a + 1
        if name == "constrained":
            start = a + 1 + round(cfg.control.task.slide_duration / cfg.sim.integrator.h)
        dV = np.diff(res.V[start:b])
        assert dV.max(initial=0.0) <= FLOOR_V_STEP, (name, res.t[a], dV.max())


def test_no_V_jump_on_free_or_constrained_phases_in_any_round(paper_run):
    """Round 0 included (issue 12): t_f is the end of the impact accumulation, so no impact
    lands on the constrained law and V never rises within a free or constrained phase by more
    than 1e-7 + 1e-3 V (the switch at a phase's first sample is the paper's jump). Before t_f
    required a force band over the dwell, round 0 had 47 such samples (V 0.034 -> 0.61 on the
    floor: a re-impact 40 ms after a t_f declared on a contact force falling to zero)."""
    res, _, _ = paper_run
    ph, V = res.phase, res.V
    keep = np.isin(ph[1:], [PHASES.index("free"), PHASES.index("constrained")])
    same = ph[1:] == ph[:-1]
    rise = V[1:] - V[:-1] - (1e-7 + 1e-3 * V[:-1])
    bad = np.flatnonzero(keep & same & (rise > 0.0)) + 1
    assert bad.size == 0, [(float(res.t[k]), PHASES[ph[k]], float(V[k - 1]), float(V[k]))
                           for k in bad[:5]]


def test_t_f_on_a_held_force(paper_run):
    """Over the dwell before each t_f the tip is at rest on B' with every λ_i within
    settle_force_ratio of its maximum, none of it the sample that closed the contact."""
    res, _, cfg = paper_run
    det = cfg.control.task.detection
    h = cfg.sim.integrator.h
    n = round(det.settle_dwell / h)
    names = cfg.control.constraints.names
    for c in res.cycles:
        kf = round(c.t_f / h)
        assert not c.timed_out
        active = next(s.active for s in res.transitions
                      if s.stamp == c.t_f and s.phase.value == "constrained")
        for i in (names.index(a) for a in active):
            lam = res.lambda_[kf - n : kf + 1, i]
            assert lam.min() > 0.0 and lam.min() >= det.settle_force_ratio * lam.max(), (c.k, lam)
            assert np.all(np.abs(res.dgap[kf - n - 1 : kf + 1, i]) <= det.settle_velocity)


def test_theorem1_V_tau0_bounded_not_increasing(paper_run):
    res, _, _ = paper_run
    for added in (("floor",), ("wall",)):
        V = np.array([c.V_tau_0 for c in res.cycles if c.added == added])
        assert len(V) == 6
        assert np.all(V[1:] <= V[0])  # bounded by the first round's
        # no growth: the number of impacts per transition varies (2–4), so V(τ₀) alternates
        # within ~±15 % from one cycle to the next; its late mean stays at the early one's
        assert V[3:].mean() <= 1.1 * V[1:3].mean(), V
        assert V[1:].max() <= 1.3 * V[1:].min(), V  # a stationary, bounded regime


def _blend_rise(res, cfg, t_lo, t_hi):
    """Total increase of V over the force-blend windows after t_f starting in [t_lo, t_hi)."""
    ph, t = res.phase, res.t
    ic = PHASES.index("constrained")
    n_blend = round(cfg.control.task.slide_duration / cfg.sim.integrator.h)
    total = 0.0
    for a in np.flatnonzero((ph[1:] == ic) & (ph[:-1] != ic)) + 1:
        if t_lo <= t[a] < t_hi:
            dV = np.diff(res.V[a + 1 : a + 1 + n_blend])
            total += dV[dV > 0].sum()
    return total


@pytest.fixture(scope="module")
def half_step_run(tmp_path_factory):
    """The paper run at h = 0.5 ms (everything else unchanged)."""
    text = Path(CONFIG).read_text().replace("h: 0.001", "h: 0.0005")
    assert text != Path(CONFIG).read_text()
    path = tmp_path_factory.mktemp("half") / "half.yaml"
    path.write_text(text)
    cfg = load_run_config(path)
    return simulate(cfg, 60.0), cfg


def test_V_rise_in_force_blends_is_discretisation(paper_run, half_step_run):
    res, _, cfg = paper_run
    res2, cfg2 = half_step_run
    rise_h = _blend_rise(res, cfg, 10.0, 17.3)  # round 2: floor and corner blends
    rise_h2 = _blend_rise(res2, cfg2, 10.0, 17.3)
    assert 0.0 < rise_h <= 3e-6, rise_h
    assert rise_h2 <= rise_h / 2.0, (rise_h, rise_h2)


def test_theorem1_V_tau0_nonincreasing_up_to_its_discretisation_error(paper_run, half_step_run):
    res, _ = half_step_run
    coarse = paper_run[0]
    assert res.status == "ok" and len(res.cycles) == 12
    for added in (("floor",), ("wall",)):
        V = np.array([c.V_tau_0 for c in res.cycles if c.added == added])
        V_h = np.array([c.V_tau_0 for c in coarse.cycles if c.added == added])
        error = np.abs(V_h - V)  # bounds the discretisation error of V at h/2 (docstring)
        assert np.all(V[1:] <= V[:-1] + error[1:]), (V, error)
        assert V[0] - V[1] >= 100.0 * error[1]  # round 0's decrease is far beyond it
