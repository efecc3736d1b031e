"""The phase machine's pieces on a configuration other than the paper's, without a plant.

One slanted half-plane ("ramp", not the paper's floor and wall), another circle and ν_p, built
from a YAML file through the schema. :class:`PhaseMachine` is driven by samples made up here
(gaps and forces chosen per test), so each guard of (3) is reached on purpose: τ₀ of (10), the
first impact t₀ (:func:`impact_detected`), the settle dwell to t_f, the force ramp (18) and the
detachment — released by the force, or at the timeout ``ramp_duration`` after t_d when the force
never falls (the branch the closed-loop runs do not reach). :func:`lambda_targets` is checked
against its definition: ν_p steady, the C³ blend from λ(t_f) and the ramp to 0 with C₂ kept.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from flexjoint_common.sample import Sample
from flexjoint_control.config import load_control_config
from flexjoint_control.law.signals import Law, Phase
from flexjoint_control.task.phase_machine import (
    LAMBDA_BLEND,
    LAMBDA_RAMP,
    LAMBDA_STEADY,
    PhaseMachine,
    impact_detected,
    lambda_targets,
)
from flexjoint_control.task.plan import TaskPlan

ROOT = Path(__file__).resolve().parents[1]
H = 1e-3
NU_P = 6.0
#: a half-plane tilted by asin(0.28): 0.28 x + 0.96 y − 0.12 ≥ 0 (unit normal)
RAMP = {"normal": [0.28, 0.96], "offset": -0.12, "restitution": 0.0}


@pytest.fixture(scope="module")
def cfg_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    doc = yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())
    p = doc["/**"]["ros__parameters"]
    p["constraints"] = {"names": ["ramp"], "ramp": RAMP}
    p["control"]["nu_p"] = [NU_P]
    p["task"]["circle"] = {"center": [0.55, 0.2], "radius": 0.3, "period": 6.0,
                           "phase0": math.pi / 2, "ccw": True}  # fmt: skip
    p["task"]["ramp_duration"] = 0.2
    path = tmp_path_factory.mktemp("phase_machine") / "ramp.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture
def machine(cfg_path: Path) -> PhaseMachine:
    cc = load_control_config(cfg_path)
    return PhaseMachine(TaskPlan.from_config(cc), cc.task, cc.control)


def sample(t: float, gap: float, lam: float, dgap: float = 0.0) -> Sample:
    z = np.zeros(2)
    return Sample(t, z, z, z, z, z, z, np.array([gap]), np.array([dgap]), np.array([lam]), z)


def run_until(pm: PhaseMachine, t: float, t_end: float, gap: float, lam: float,
              stop: Phase | None = None) -> float:  # fmt: skip
    """Samples every H from t while t < t_end (or until the phase becomes ``stop``)."""
    while t < t_end - 1e-12:
        pm.update(sample(t, gap, lam), lambda ref: 1e-3)
        if stop is not None and pm.phase is stop:
            return t
        t = round(t + H, 9)
    return t


def test_the_plan_of_this_configuration(machine: PhaseMachine) -> None:
    """One contact per period: an increase with τ₀ before it, a decrease with t_ramp before."""
    plan = machine.plan
    inc, dec = plan.event_at(0), plan.event_at(1)
    assert inc.increase and inc.added == (0,) and inc.tau_0 < inc.t
    assert not dec.increase and dec.removed == (0,) and dec.after == ()
    assert dec.t_ramp == pytest.approx(dec.t - 0.2)
    assert inc.t < dec.t < plan.period == 6.0


def test_cycle_with_detach_released_by_the_force(machine: PhaseMachine) -> None:
    pm = machine
    inc, dec = pm.plan.event_at(0), pm.plan.event_at(1)
    t = run_until(pm, 0.0, inc.tau_0 + 0.1, gap=0.05, lam=0.0, stop=Phase.APPROACH)
    assert pm.phase is Phase.APPROACH and t >= inc.tau_0 > t - H
    # no impact while the gap is open and λ = 0
    t = run_until(pm, t + H, t + 0.05, gap=1e-3, lam=0.0)
    assert pm.phase is Phase.APPROACH
    # first impact: a force on the new constraint
    pm.update(sample(t, 1e-3, 1.0), lambda ref: 1e-3)
    assert pm.phase is Phase.IMPACT and pm.cycles[-1].t_0 == t and pm.law is Law.TRANSITION
    # settled from the next sample: armed there, t_f after the dwell
    det = pm.task.detection
    t0 = round(t + H, 9)
    t = run_until(pm, t0, t0 + 1.0, gap=0.0, lam=NU_P, stop=Phase.CONSTRAINED)
    assert pm.phase is Phase.CONSTRAINED and pm.active == (0,)
    assert pm.cycles[-1].t_f == t
    assert t - (t0 + H) == pytest.approx(det.settle_dwell, abs=1e-9)
    # the force ramp (18) at t_ramp, then t_d at the event once λ is released
    t = run_until(pm, t + H, dec.t_ramp + 0.01, gap=0.0, lam=NU_P, stop=Phase.DETACH)
    assert pm.phase is Phase.DETACH and dec.t_ramp <= t < dec.t_ramp + H + 1e-9
    t = run_until(pm, t + H, dec.t + 0.1, gap=0.0, lam=NU_P / 2, stop=None)
    rec = pm.detaches[-1]
    assert rec.t_d is None  # the force never fell below release_force, timeout not reached
    pm.update(sample(t, 0.0, 0.0), lambda ref: 1e-3)
    assert rec.t_d == t and not rec.timed_out and pm.active == ()
    # the take-off blend, then free
    t = run_until(pm, t + H, t + 1.0, gap=0.01, lam=0.0, stop=Phase.FREE)
    assert pm.phase is Phase.FREE
    assert [s.phase for s in pm.transitions] == [
        Phase.APPROACH, Phase.IMPACT, Phase.CONSTRAINED, Phase.DETACH, Phase.DETACH, Phase.FREE,
    ]  # fmt: skip


def test_detach_at_the_timeout_when_the_force_stays(machine: PhaseMachine) -> None:
    """λ never released: t_d at the first sample ≥ t_d + ramp_duration, marked timed out."""
    pm = machine
    dec = pm.plan.event_at(1)
    t = run_until(pm, 0.0, 10.0, gap=0.0, lam=NU_P, stop=Phase.CONSTRAINED)
    assert pm.phase is Phase.CONSTRAINED
    t = run_until(pm, t + H, dec.t + 0.2 + 0.01, gap=0.0, lam=NU_P, stop=None)
    rec = pm.detaches[-1]
    assert rec.timed_out and rec.removed == ("ramp",)
    assert dec.t + 0.2 <= rec.t_d < dec.t + 0.2 + H + 1e-9
    assert pm.transitions[-1].phase is Phase.DETACH and pm.active == ()


def test_impact_detected_on_the_new_constraints_only() -> None:
    new = np.array([1], dtype=np.int64)
    lam, gap, dgap = np.array([5.0, 0.0, 0.0]), np.array([-1.0, 0.3, 0.3]), np.zeros(3)

    def hit(new, lam, gap, dgap=dgap):
        return impact_detected(new, lam, gap, dgap, 1e-6, 1e-6, 1e-3)

    assert not hit(new, lam, gap)  # force and gap of row 0: not new
    assert hit(new, lam * 0 + np.array([0, 2e-6, 0]), gap)
    assert not hit(new, np.array([0, 1e-6, 0]), gap)  # strictly >
    assert hit(new, lam * 0, np.array([0.3, 1e-6, 0.3]))  # g ≤ gap, at rest
    assert hit(new, lam * 0, np.array([0.3, 0.0, 0.3]), np.array([0, 0.2, 0]))  # bounced off
    assert hit(new, lam * 0, np.array([0.3, 0.0, 0.3]), np.array([0, -1e-3, 0]))  # ġ ≥ −v
    # on the boundary, still approaching and no λ yet: t₀⁻, the percussion comes at the next step
    assert not hit(new, lam * 0, np.array([0.3, 0.0, 0.3]), np.array([0, -0.08, 0]))
    assert hit(new, np.array([0, 3.0, 0]), np.array([0.3, 0.0, 0.3]), np.array([0, -0.08, 0]))
    assert not hit(np.zeros(0, dtype=np.int64), lam, gap)
    assert hit(np.array([2, 0], dtype=np.int64), lam, gap)


def _targets(mode, active, t, t0=0.0, t1=0.0, lam0=None, removed=(), C_2=math.nan):
    nu_p = np.array([3.0, 7.0, 11.0])
    lam0 = np.zeros(3) if lam0 is None else np.asarray(lam0, dtype=float)
    out = [np.full(3, 99.0) for _ in range(3)]  # zeroed by lambda_targets
    lambda_targets(mode, np.array(active, dtype=np.int64), nu_p, t, t0, t1, lam0,
                   np.array(removed, dtype=np.int64), C_2, *out)  # fmt: skip
    return out


def test_lambda_targets_steady_blend_and_ramp() -> None:
    lam, dlam, ddlam = _targets(LAMBDA_STEADY, (0, 2), 1.0)
    assert lam.tolist() == [3.0, 0.0, 11.0] and not dlam.any() and not ddlam.any()
    # blend from λ(t_f) = lam0 at t0 = 2 to ν_p at t1 = 2.5, C³: rates 0 at both ends
    lam0 = [1.0, 0.0, 20.0]
    for t, want in ((2.0, [1.0, 0.0, 20.0]), (2.5, [3.0, 0.0, 11.0]), (3.0, [3.0, 0.0, 11.0])):
        lam, dlam, ddlam = _targets(LAMBDA_BLEND, (0, 2), t, 2.0, 2.5, lam0)
        assert lam.tolist() == want and not dlam.any() and not ddlam.any()
    lam, dlam, ddlam = _targets(LAMBDA_BLEND, (0, 2), 2.25, 2.0, 2.5, lam0)
    assert lam == pytest.approx([2.0, 0.0, 15.5])  # the step is 1/2 at mid-time
    e = 1e-6  # the rates are the derivatives of λ*
    lp, dp, _ = _targets(LAMBDA_BLEND, (0, 2), 2.3 + e, 2.0, 2.5, lam0)
    lm, dm, _ = _targets(LAMBDA_BLEND, (0, 2), 2.3 - e, 2.0, 2.5, lam0)
    _, d, dd = _targets(LAMBDA_BLEND, (0, 2), 2.3, 2.0, 2.5, lam0)
    assert d == pytest.approx((lp - lm) / (2 * e), rel=1e-6)
    assert dd == pytest.approx((dp - dm) / (2 * e), rel=1e-5)
    # ramp (18): row 1 from ν_p at t0 to 0 at t1; the others keep C₂, or ν_p without it
    for C_2, other in ((4.0, 4.0), (math.nan, 3.0)):
        lam, dlam, _ = _targets(LAMBDA_RAMP, (0, 1), 5.0, 5.0, 5.3, removed=(1,), C_2=C_2)
        assert lam.tolist() == [other, 7.0, 0.0] and dlam[1] == 0.0
        lam, dlam, _ = _targets(LAMBDA_RAMP, (0, 1), 5.15, 5.0, 5.3, removed=(1,), C_2=C_2)
        assert lam[1] == pytest.approx(3.5) and dlam[1] < 0.0 and lam[0] == other
        lam, _, _ = _targets(LAMBDA_RAMP, (0, 1), 5.3, 5.0, 5.3, removed=(1,), C_2=C_2)
        assert lam.tolist() == [other, 0.0, 0.0]
    # a ramp of zero length releases at once
    lam, dlam, ddlam = _targets(LAMBDA_RAMP, (1,), 5.0, 5.0, 5.0, removed=(1,))
    assert lam.tolist() == [0.0, 0.0, 0.0] and not dlam.any() and not ddlam.any()
