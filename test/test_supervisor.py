"""Phase sequence and switching instants of the task of §7 on a short headless run.

The instants that the designer fixes follow from the circle analytically (NOTES 1): with
ω = 2π/10 and φ = π/2 + ωt, the nominal's floor gap 0.5 sin φ falls to ν₁ = 0.1 at
φ = π − asin(0.2); its projection on the floor reaches a wall gap ν₁ at x = 0.6, i.e.
cos φ = −0.2 with φ ∈ (π, 3π/2); it leaves the corner at φ = 2π (t = 7.5 s) and re-enters Φ at
t = 10 s. The state-driven instants (t₀, t_f, t_d) must come after them, in order.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexjoint_control.headless.runner import load_run_config, simulate

OMEGA = 2 * math.pi / 10.0
TAU0_FLOOR = (math.pi - math.asin(0.2) - math.pi / 2) / OMEGA
TAU0_CORNER = (math.pi + math.acos(0.2) - math.pi / 2) / OMEGA


@pytest.fixture(scope="module")
def run():
    return simulate(load_run_config("config/paper.yaml"), 10.6)


def test_phase_sequence_of_one_round(run):
    seq = [(s.phase.value, s.active) for s in run.transitions]
    assert seq == [
        ("approach", ()),
        ("impact", ()),
        ("constrained", ("floor",)),
        ("approach", ("floor",)),
        ("impact", ("floor",)),
        ("constrained", ("floor", "wall")),
        ("detach", ("floor", "wall")),  # force ramp (18)
        ("detach", ("wall",)),  # take-off (19) from the floor at t_d
        ("constrained", ("wall",)),
        ("detach", ("wall",)),
        ("detach", ()),  # take-off from the wall
        ("free", ()),
    ]
    assert [c.added for c in run.cycles] == [("floor",), ("wall",)]


def test_switching_instants(run):
    h = 1e-3
    floor, corner = run.cycles
    # τ₀ by (10) to within a sample (the guard fires on the first sample at or after it)
    assert TAU0_FLOOR <= floor.tau_0 < TAU0_FLOOR + h + 1e-9
    assert TAU0_CORNER <= corner.tau_0 < TAU0_CORNER + h + 1e-9
    for c in (floor, corner):
        assert c.tau_0 < c.t_0 <= c.tau_1  # first impact during the approach blend
        assert c.t_f - c.t_0 >= 0.02 - 1e-9  # the settle dwell (NOTES 9)
        assert c.V_tau_0 > 0.0
    d_floor, d_wall = run.detaches
    assert d_floor.removed == ("floor",) and d_wall.removed == ("wall",)
    assert d_floor.t_release == pytest.approx(7.5, abs=1e-9)
    assert d_wall.t_release == pytest.approx(10.0, abs=1e-9)
    for d in (d_floor, d_wall):
        assert d.t_ramp == pytest.approx(d.t_release - 0.3, abs=h + 1e-9)
        assert d.t_release <= d.t_d < d.t_release + 0.01  # force released, not a timeout
        assert not d.timed_out


def test_first_impact_and_settling_seen_in_the_plant_outputs(run):
    floor = run.cycles[0]
    k0 = round(floor.t_0 / 1e-3)
    kf = round(floor.t_f / 1e-3)
    assert run.lambda_[k0, 0] > 0.0 or run.gap[k0, 0] <= 1e-6
    assert np.all(run.lambda_[k0 - 5 : k0 - 1, 0] == 0.0)  # no contact force before t₀
    assert np.all(np.abs(run.dgap[kf - 10 : kf, 0]) <= 1e-4)  # settled over the dwell


def test_another_circle_and_constraints_run_from_yaml_alone(tmp_path):
    """Section 3.2 is data, not code: another circle and other half-planes run unchanged."""
    from flexjoint_common.overrides import apply_overrides

    cfg_path = apply_overrides(
        "config/paper.yaml",
        [
            "task.circle.center=[0.65, 0.05]",
            "task.circle.radius=0.4",
            "task.circle.period=8.0",
            "constraints.floor.offset=-0.05",  # floor at y = 0.05
            "constraints.wall.offset=0.65",  # wall at x = 0.65
        ],
    )
    res = simulate(load_run_config(cfg_path), 8.5)
    assert res.status == "ok"
    phases = [s.phase.value for s in res.transitions]
    assert phases[:3] == ["approach", "impact", "constrained"]
    assert phases.count("impact") == 2 and phases[-1] == "free"
    assert [d.removed for d in res.detaches] == [("floor",), ("wall",)]
    assert res.gap.min() >= -1e-9  # the new half-planes are the ones enforced
