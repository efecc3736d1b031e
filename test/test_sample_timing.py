"""Drivers that are not ours: the simulator's sample rate, transport delay and jitter
(flexjoint_sim.publication, the command gate's unjudged ticks, the schema), the arm's status
under diagnostic_updater's name, and the controller's time base (the stamps) at 500 Hz with
jittered stamps, without DDS (in-process node, no peer)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from flexjoint_common import contract
from flexjoint_common.ros.io import status_from_diagnostics
from flexjoint_common.schema import ConfigError, build_section
from flexjoint_sim.command_gate import CommandGate
from flexjoint_sim.config import SimulatorParams
from flexjoint_sim.publication import PublicationQueue, PublicationTiming

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
MS = 1_000_000


def _lockstep_ticks(timing: PublicationTiming, n: int) -> list[int | None]:
    """The stamp each of n lockstep ticks requires, as the simulator node's loop decides it:
    release what is due before τ + T, then the tick at τ, then the next sample is taken."""
    q: PublicationQueue[int] = PublicationQueue(timing)
    T = timing.period_ns
    q.push(0, 0, 0)
    q.flush()  # sample 0: the arm waits for its first command, time stands
    required = []
    for k in range(n):
        tau = k * T
        if k:
            q.due_before_tick(tau)
        required.append(q.judge())
        q.push((k + 1) * T, (k + 1) * T, k + 1)
    return required


def test_without_delay_every_tick_requires_the_sample_taken_just_before_it():
    for n in (1, 2, 5):
        timing = PublicationTiming(MS, publish_every=n)
        assert timing.period_ns == n * MS and timing.immediate
        assert _lockstep_ticks(timing, 6) == [k * n * MS for k in range(6)]


def test_a_delay_of_one_period_delays_the_loop_by_one_sample_and_skips_no_deadline():
    # 1 kHz, 1 ms: the tick at t_k applies the command of sample k - 1; the one tick with
    # nothing new to answer (just after the start) is not judged
    assert _lockstep_ticks(PublicationTiming(MS, 1, delay_ns=MS), 5) == [0, None, MS, 2 * MS,
                                                                         3 * MS]
    # 500 Hz, 1 ms: released before the next tick, answered in time: no loop delay
    assert _lockstep_ticks(PublicationTiming(MS, 2, delay_ns=MS), 4) == [0, 2 * MS, 4 * MS,
                                                                         6 * MS]
    # 500 Hz, 2.5 ms: one sample late
    assert _lockstep_ticks(PublicationTiming(MS, 2, delay_ns=2_500_000), 4) == [0, None, 2 * MS,
                                                                                4 * MS]


def test_jitter_is_seeded_bounded_and_keeps_the_samples_in_order():
    timing = PublicationTiming(MS, 1, delay_ns=200_000, jitter_ns=300_000, seed=7)
    a, b = PublicationQueue(timing), PublicationQueue(timing)
    da = np.array([a.delay() for _ in range(4000)])
    assert np.array_equal(da, [b.delay() for _ in range(4000)])  # same seed, same delays
    assert da.min() >= 200_000 and da.max() <= 800_000  # [D, D + 2J]
    assert abs(da.mean() - 500_000) < 20_000 and da.std() > 100_000  # ±J around D + J
    other = PublicationQueue(PublicationTiming(MS, 1, 200_000, 300_000, seed=8))
    assert not np.array_equal(da[:50], [other.delay() for _ in range(50)])
    # a jitter wider than the period would reorder samples: releases stay FIFO
    wide = PublicationQueue(PublicationTiming(MS, 1, 0, 2 * MS, seed=1))
    for k in range(200):
        wide.push(k * MS, k * MS, k)
    out, last = [], -1
    for now in range(0, 210 * MS, MS // 4):
        for k in wide.pop_due(now):
            assert k == last + 1
            last = k
            out.append(k)
    assert out == list(range(200)) and wide.released_stamp_ns == 199 * MS


def test_realtime_releases_by_wall_clock_and_a_tick_requires_only_what_was_released():
    q: PublicationQueue[str] = PublicationQueue(PublicationTiming(MS, 1, delay_ns=300_000))
    q.push(10 * MS, 50 * MS, "a")  # stamped 10 ms, taken at 50 ms on the loop's clock
    assert q.next_release_ns == 50 * MS + 300_000
    assert q.pop_due(50 * MS + 299_999) == [] and q.required() is None
    assert q.pop_due(50 * MS + 300_000) == ["a"] and q.required() == 10 * MS
    assert q.judge() == 10 * MS
    assert q.required() is None and q.judge() is None  # answered: no tick judged until "b"
    q.push(11 * MS, 51 * MS, "b")
    q.clear()
    assert len(q) == 0 and q.next_release_ns is None


def test_unjudged_ticks_hold_the_command_and_are_never_missed_deadlines():
    gate = CommandGate(["j1", "j2"], [5.0, 5.0], max_missed_commands=3)
    assert gate.offer(["j1", "j2"], [1.0, 2.0], stamp_ns=0).accepted
    assert not gate.tick(0).missed
    for _ in range(10):  # a delay: no new sample released, nothing to answer
        held = gate.hold()
        assert held.U.tolist() == [1.0, 2.0] and not held.missed and not held.brake
    assert gate.commands_missed == 0 and gate.state == contract.RUNNING
    # a command for sample 1 arrives during those ticks: still pending at the judged tick
    assert gate.offer(["j1", "j2"], [3.0, 4.0], stamp_ns=1).accepted
    gate.hold()
    applied = gate.tick(1)
    assert not applied.missed and applied.U.tolist() == [3.0, 4.0]
    for k in range(3):  # judged ticks without their command: misses, then the fault
        applied = gate.tick(2 + k)
        gate.hold()
    assert gate.commands_missed == 3 and gate.state == contract.FAULT
    assert gate.hold().brake


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("publish_every", 0, "must be >= 1"),
        ("transport_delay", -0.001, "must be >= 0"),
        ("jitter", 0.6, "must be <= 0.5"),
        ("jitter_seed", 1.5, "expected an integer"),
        ("diagnostic_name", "simulator/arm", "must be 'arm' or end in ': arm'"),
        ("diagnostic_name", "arm_status", "must be 'arm' or end in ': arm'"),
    ],
)
def test_simulator_timing_parameters_are_validated(key, value, message):
    with pytest.raises(ConfigError, match=message) as err:
        build_section(SimulatorParams, {key: value}, "simulator")
    assert err.value.key == f"simulator.{key}"


def test_valid_timing_parameters_and_names():
    p = build_section(SimulatorParams, {"publish_every": 2, "transport_delay": 0.001,
                                        "jitter": 0.0003, "diagnostic_name": "simulator: arm"},
                      "simulator")  # fmt: skip
    assert (p.publish_every, p.transport_delay, p.jitter, p.jitter_seed) == (2, 0.001, 0.0003, 0)
    assert p.diagnostic_name == "simulator: arm"
    assert build_section(SimulatorParams, {}, "simulator").diagnostic_name == "arm"


def _diag(*names: str) -> DiagnosticArray:
    arr = DiagnosticArray()
    arr.status = [DiagnosticStatus(name=n, values=[KeyValue(key="who", value=n)]) for n in names]
    return arr


def test_the_arm_status_is_found_under_both_contract_names():
    for name in ("arm", "simulator: arm", "/ur/driver_node: arm"):
        assert contract.is_arm_status(name) and contract.status_key(name) == "arm"
        assert status_from_diagnostics(_diag("controller", name)) == {"who": name}
        assert status_from_diagnostics(_diag(name), "arm") == {"who": name}
    for name in ("arm2", "arm: controller", "simulator:arm", "farm"):
        assert not contract.is_arm_status(name) and contract.status_key(name) == name
        assert status_from_diagnostics(_diag(name)) is None
    # other statuses are looked up by their exact name only
    assert status_from_diagnostics(_diag("simulator: arm", "controller"), "controller") == {
        "who": "controller"
    }
    assert status_from_diagnostics(_diag("x: controller"), "controller") is None


# --- the controller's time base ---------------------------------------------------------------
def test_controller_node_runs_its_phase_machine_and_law_at_the_stamps(ros_domain_id):
    """500 Hz, stamps jittered by up to ±0.3 ms: every command the node publishes is the law at
    t = stamp − t₀ with the phase machine advanced on those times (an assumed 1 ms period, or a
    sample count, would put the approach and the reference elsewhere)."""
    import rclpy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from flexjoint_common.constraints import HalfPlaneSet
    from flexjoint_common.model import build_model
    from flexjoint_common.ros.io import SampleSerializer, joint_state_from_cdr, sample_from_fields
    from flexjoint_control.config import load_control_config
    from flexjoint_control.law.controllers import LAWS
    from flexjoint_control.law.signals import Phase
    from flexjoint_control.nodes.controller import ControllerNode
    from flexjoint_control.task.phase_machine import PhaseMachine
    from flexjoint_control.task.plan import TaskPlan
    from flexjoint_sim.config import load_sim_config
    from flexjoint_sim.plant import Plant

    cc = load_control_config(PAPER)
    sim = load_sim_config(PAPER)
    model = build_model(cc.arm)
    law = LAWS[cc.control.law](model, HalfPlaneSet.from_params(cc.constraints), cc.control)
    machine = PhaseMachine(TaskPlan.from_config(cc, model), cc.task, cc.control)
    plant = Plant.from_config(sim)
    state = plant.initial_state(sim.arm.initial)
    ser = SampleSerializer(list(cc.arm.joints), list(cc.constraints.names))

    rclpy.init()  # no peer: the node's callbacks are called directly
    try:
        node = ControllerNode()
        sent: list[tuple[bytes, bytes]] = []
        node._publish = lambda cmd, lyap: sent.append((cmd, lyap))  # type: ignore[method-assign]
        node._armed = True
        t0_ns = 5_000_000_000
        node._on_task_phase(String(data=json.dumps(
            {"cycle": 0, "phase": "free", "active": [], "stamp": 5.0, "origin_ns": t0_ns,
             "task": 1})))  # fmt: skip
        rng = np.random.default_rng(3)
        tau_0 = machine.plan.event_at(0).tau_0
        U = np.zeros(2)
        n = int((tau_0 + 0.05) / 0.002)
        approach_at = None
        for k in range(n):
            stamp = t0_ns + k * 2 * MS + (0 if k == 0 else int(rng.integers(-300_000, 300_001)))
            js, ms, cs, _ = ser.serialize(plant.sample(state), stamp)
            fields = tuple(joint_state_from_cdr(b) for b in (js, ms, cs))
            node._on_sample(fields)
            cmd = deserialize_message(sent[-1][0], JointState)
            assert cmd.header.stamp.sec * 10**9 + cmd.header.stamp.nanosec == stamp
            # the same sample at t = stamp − t₀, through an independent replica
            s = sample_from_fields(*fields, list(cc.arm.joints), list(cc.constraints.names),
                                   (stamp - t0_ns) / 1e9)  # fmt: skip
            ref = machine.update(s, lambda r, s=s: law.compute(s, r).V)
            U = law.compute(s, ref).U
            assert np.array_equal(np.asarray(cmd.effort), U), k
            if approach_at is None and machine.phase is Phase.APPROACH:
                approach_at = s.t
            for _ in range(2):  # the plant at 1 kHz, the command held over the sample period
                state = plant.step(state, U).state
        assert approach_at is not None and tau_0 <= approach_at < tau_0 + 0.0025
        assert node._replica.machine.phase is Phase.APPROACH
        assert len(sent) == n and node.counters["samples"] == n
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
