"""Leaving I_k (issue 12): the bound on the transition, its fallbacks and how a run reports
them; and a plant that is not the controller's model (plant-only overrides, sensor section).

With e = 0.7 the Moreau–Jean plant chatters on the floor for ever (a micro-bounce every three
steps: the contact never settles), so t_f never comes by the guard: the bound on I_k
(task.transition_timeout) must end the impact phase, by a plastic closure into the constrained
law (run status ``timeout``) or by stopping the task (``stuck``), and say so in the run's status,
the exit code of ``flexjoint run``, the task_phase reason and summary.json.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.overrides import apply_overrides
from flexjoint_common.schema import ConfigError
from flexjoint_control.headless.plant_overrides import plant_overrides
from flexjoint_control.headless.runner import load_run_config, simulate
from flexjoint_tools.report import RunArrays, summarize

CONFIG = "config/paper.yaml"
BOUND = 0.8  # s: τ₀ (floor) = 2.18 s, first impact at 2.44 s, never settled with e = 0.7
DURATION = 3.2


def _cfg(*task: str, plant: tuple[str, ...] = ("constraints.floor.restitution=0.7",)):
    path = apply_overrides(CONFIG, [f"task.transition_timeout={BOUND}", *task])
    return plant_overrides(load_run_config(path), list(plant))


def _summary(res, cfg):
    hp = HalfPlaneSet.from_params(cfg.control.constraints)
    ra = RunArrays.from_result(res, hp.names, hp.normals, hp.offsets, 10.0)
    return summarize(ra, np.asarray(cfg.control.control.nu_p))


@pytest.fixture(scope="module")
def timeout_run():
    cfg = _cfg()
    return simulate(cfg, DURATION), cfg


def test_restitution_07_leaves_impact_by_the_bound_and_says_so(timeout_run):
    res, cfg = timeout_run
    floor = res.cycles[0]
    assert floor.t_0 is not None and floor.timed_out
    # t_f forced at the first sample at or after τ₀ + bound, onto the constrained law
    assert floor.tau_0 + BOUND <= floor.t_f < floor.tau_0 + BOUND + 1e-3
    tr = next(s for s in res.transitions if s.stamp == floor.t_f)
    assert (tr.phase.value, tr.active, tr.reason) == ("constrained", ("floor",), "timeout")
    assert tr.as_json_dict()["reason"] == "timeout"
    assert res.status == "timeout" and "did not settle" in res.message
    k0, kf = round(floor.t_0 / 1e-3), round(floor.t_f / 1e-3)
    assert np.any(res.dgap[k0 + 1 : kf, 0] > 1e-4)  # it was still bouncing: the guard could not
    s = _summary(res, cfg)
    assert s["status"] == "timeout" and s["cycles"][0]["timed_out"], s["problems"]


def test_timeout_fallback_is_bit_identical_compiled_and_interpreted(timeout_run):
    res, cfg = timeout_run
    slow = simulate(cfg, DURATION, compiled=False)
    for key in ("q", "theta", "U_cmd", "V", "lambda_", "phase"):
        assert np.array_equal(getattr(res, key), getattr(slow, key)), key
    assert res.transitions == slow.transitions and res.status == slow.status


def test_abort_fallback_stops_the_task():
    cfg = _cfg("task.transition_fallback=abort")
    res = simulate(cfg, DURATION)
    floor = res.cycles[0]
    assert res.status == "stuck" and "did not settle" in res.message
    assert floor.t_f is None and math.isclose(res.t[-1], floor.tau_0 + BOUND, abs_tol=1e-3)
    assert res.transitions[-1].reason == "abort" and res.transitions[-1].phase.value == "impact"
    s = _summary(res, cfg)
    assert s["status"] == "stuck" and "stopped in impact" in s["problems"][0]


def test_flexjoint_run_exit_code_of_a_stuck_task(capsys):
    from flexjoint_tools.cli import main

    code = main(["run", "--no-bag", "--quiet", "--duration", str(DURATION),
                 "--set", f"task.transition_timeout={BOUND}",
                 "--set", "task.transition_fallback=abort",
                 "--plant-set", "constraints.floor.restitution=0.7"])  # fmt: skip
    assert code == 1
    assert capsys.readouterr().out.startswith("status: stuck cycle 1 (floor)")


def test_plant_overrides_change_the_plant_only():
    base = load_run_config(CONFIG)
    cfg = plant_overrides(base, {"arm.link_masses": [1.1, 1.1], "sensor.delay_samples": 1})
    assert cfg.sim.arm.link_masses == (1.1, 1.1) and cfg.sim.sensor.delay_samples == 1
    assert cfg.control is base.control and cfg.plan is base.plan  # the controller's model
    assert cfg.sim.integrator == base.sim.integrator
    again = plant_overrides(cfg, ["arm.stiffness=[1800, 1800]"])  # earlier overrides kept
    assert again.sim.arm.link_masses == (1.1, 1.1) and again.sim.arm.stiffness == (1800, 1800)
    with pytest.raises(ConfigError, match="not a plant key"):
        plant_overrides(base, ["control.gamma_1=3"])
    with pytest.raises(ConfigError, match=r"sensor\.encoder_bits: must be >= 0"):
        plant_overrides(base, ["sensor.encoder_bits=-1"])
    with pytest.raises(ConfigError, match="unknown key"):
        plant_overrides(base, ["sensor.jitter=1"])


def test_sensor_delay_quantisation_and_noise():
    base = load_run_config(CONFIG)
    exact = simulate(base, 0.05)
    late = simulate(plant_overrides(base, ["sensor.delay_samples=1"]), 0.05)
    assert np.all(late.U[1] == 0.0)  # brakes until the first command arrives
    # applied over the step ending at sample j: the command of sample j − 2 (j − 1 without)
    assert np.array_equal(late.U[2:], late.U_cmd[:-2])
    assert np.array_equal(exact.U[1:], exact.U_cmd[:-1])
    bits = simulate(plant_overrides(base, ["sensor.encoder_bits=12"]), 0.05)
    step = 2 * math.pi / 2**12
    for a in (bits.q, bits.theta):
        assert np.allclose(a / step, np.round(a / step), rtol=0, atol=1e-6)
    noisy = [simulate(plant_overrides(base, ["sensor.torque_noise=0.5", f"sensor.noise_seed={s}"]),
                      0.2) for s in (1, 1, 2)]  # fmt: skip
    assert np.array_equal(noisy[0].U, noisy[1].U) and not np.array_equal(noisy[0].U, noisy[2].U)
    d = noisy[0].U[1:] - noisy[0].U_cmd[:-1]
    assert 0.4 < d.std() < 0.6 and abs(d.mean()) < 0.1


@pytest.mark.parametrize(
    ("plant", "free_bound", "lambda_bound"),
    [
        # bounds from bench/robustness.py (60 s runs, README): free max from round 2 on 9.3e-3,
        # 1.1e-4, 6.7e-5 m; λ error on settled constrained phases 8.3 %, 2.4 %, 22 %
        (("arm.link_masses=[1.1, 1.1]",), 1.2e-2, 0.12),
        (("arm.stiffness=[1800, 1800]",), 1.5e-4, 0.05),
        (("constraints.floor.restitution=0.3", "constraints.wall.restitution=0.3"), 1e-4, 0.3),
    ],
    ids=["masses+10%", "stiffness-10%", "e=0.3"],
)
def test_robustness_rows_complete_every_round(plant, free_bound, lambda_bound):
    """Two rounds (20 s): every transition leaves I_k by its guard (no t_f forced), every
    detachment due takes off, and round 2's free-phase tip error and λ error stay within the
    study's bounds. (With heavier links the measured λ is not released by t_d: the model's
    gravity is short by 10 %; the take-off then starts after ramp_duration, as designed.)"""
    base = load_run_config(CONFIG)
    cfg = plant_overrides(base, list(plant))
    res = simulate(cfg, 20.0)
    assert res.status == "ok", res.message
    assert len(res.cycles) == 4 and all(c.t_f is not None and not c.timed_out for c in res.cycles)
    assert len(res.detaches) == 4 and all(d.t_d is not None for d in res.detaches[:3])
    r2 = _summary(res, cfg)["rounds"][1]
    assert r2["tip_error"]["free"]["max"] <= free_bound
    assert r2["lambda_vs_nu_p"]
    for lam in r2["lambda_vs_nu_p"].values():
        assert lam["max_rel_error"] <= lambda_bound
