"""The controller and supervisor nodes: their fast paths without ROS, the controller alone over
real DDS against a separately started simulator (as against a hardware driver), and their
configuration errors.

Each DDS test gets its own ROS domain (conftest ``ros_domain_id``) on localhost; timing is only
in liveness timeouts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.experimental import EventsExecutor
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flexjoint_common.ros.io import (
    JointStateDecoder,
    SampleSerializer,
    contract_qos,
    joint_state_from_cdr,
    sample_from_fields,
    stamp_ns_from_cdr,
    status_from_diagnostics,
    task_phase_qos,
)
from flexjoint_common.sample import Sample
from flexjoint_control.nodes.common import SampleAssembler, origin_of, phase_message
from flexjoint_control.task.phase_machine import PhaseState

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
JOINTS = ["joint1", "joint2"]
CONSTRAINTS = ["floor", "wall"]
LIVENESS = 30.0  # s: generous, never a timing assertion


def _sample(seed: int, t: float = 0.0) -> Sample:
    rng = np.random.default_rng(seed)
    v = [rng.normal(size=2) for _ in range(9)]
    return Sample(t, *v, np.zeros(2))


# --- without ROS middleware -----------------------------------------------------------------------
def test_joint_state_from_cdr_equals_rclpy_deserialisation():
    ser = SampleSerializer(JOINTS, CONSTRAINTS)
    decoder = JointStateDecoder()
    for seed in range(4):
        for data in ser.serialize(_sample(seed), 1_234_567_890 + seed)[:3]:
            msg = deserialize_message(data, JointState)
            for fields in (joint_state_from_cdr(data), decoder(data), decoder(data)):
                assert fields.stamp_ns == 1_234_567_890 + seed == stamp_ns_from_cdr(data)
                assert fields.name == list(msg.name)
                assert fields.position.tolist() == list(msg.position)
                assert fields.velocity.tolist() == list(msg.velocity)
                assert fields.effort.tolist() == list(msg.effort)
    with pytest.raises(ValueError):
        joint_state_from_cdr(b"\x00\x01\x00\x00" + b"\xff" * 12)


def test_sample_from_fields_matches_names_and_refuses_bad_sizes():
    s = _sample(7)
    js, ms, cs, _ = SampleSerializer(JOINTS, CONSTRAINTS).serialize(s, 5)
    f = [joint_state_from_cdr(b) for b in (js, ms, cs)]
    out = sample_from_fields(*f, JOINTS, CONSTRAINTS, 0.25)
    assert out.t == 0.25
    for name in ("q", "dq", "tau_spring", "theta", "dtheta", "U", "gap", "dgap", "lambda_"):
        assert np.array_equal(getattr(out, name), getattr(s, name)), name
    swapped = sample_from_fields(*f, ["joint2", "joint1"], ["wall", "floor"], 0.0)
    assert swapped.q.tolist() == s.q[::-1].tolist()
    assert swapped.lambda_.tolist() == s.lambda_[::-1].tolist()
    with pytest.raises(ValueError, match="joint3"):
        sample_from_fields(*f, ["joint1", "joint3"], CONSTRAINTS, 0.0)
    short = joint_state_from_cdr(
        SampleSerializer(["joint1"], CONSTRAINTS).serialize(
            Sample(0.0, *[np.zeros(1)] * 6, *[np.zeros(2)] * 3, np.zeros(2)), 5
        )[0]
    )
    with pytest.raises(ValueError):
        sample_from_fields(short, f[1], f[2], JOINTS, CONSTRAINTS, 0.0)


def test_sample_assembler_completes_by_stamp_and_counts_dropped():
    ser = SampleSerializer(JOINTS, CONSTRAINTS)
    a = SampleAssembler()
    m1 = ser.serialize(_sample(1), 1000)
    m2 = ser.serialize(_sample(2), 2000)
    assert a.offer(0, m1[0]) is None and a.offer(1, m1[1]) is None  # sample 1000 incomplete
    assert a.offer(1, m2[1]) is None and a.offer(2, m2[2]) is None
    done = a.offer(0, m2[0])  # sample 2000 complete (topics in any order)
    assert done is not None and [x.stamp_ns for x in done] == [2000] * 3
    assert a.completed == 1 and a.dropped_incomplete == 1  # 1000 dropped as older
    assert a.offer(2, m1[2]) is None  # a late piece of a dropped sample starts a new entry


def test_task_phase_message_carries_the_origin():
    state = PhaseState(phase=_phase("free"), cycle=0, round=0, active=(), stamp=0.0)
    d = phase_message(state, 1_500_000_000, 1_000_000_000, 3)
    assert {"cycle", "phase", "active", "stamp"} <= d.keys()
    assert d["stamp"] == 1.5 and d["task_time"] == 0.0 and d["origin"] == 1.0
    assert origin_of(json.loads(json.dumps(d))) == (3, 1_000_000_000)
    assert origin_of({"origin": 2.5}) == (0, 2_500_000_000)
    assert origin_of({"cycle": 0}) is None


def _phase(name: str) -> Any:
    from flexjoint_control.law.signals import Phase

    return Phase(name)


# --- the controller alone, over DDS ---------------------------------------------------------------
def _start(module: str, *params: str, log: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", module, "--ros-args", "--params-file", str(PAPER)]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(
        cmd, cwd=ROOT, stdout=open(log, "w"), stderr=subprocess.STDOUT, text=True
    )


def _stop(proc: subprocess.Popen, log: Path) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=LIVENESS)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"{proc.args[2]} ignored SIGINT:\n{log.read_text()}")
    out = log.read_text()
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
    return out


class Probe:
    """A test node: sees the arm's samples, the commands, the diagnostics; plays supervisor."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("probe", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        deep = contract_qos()
        deep.depth = 10_000
        self.samples: list[int] = []
        self.commands: list[int] = []
        self.status: dict[str, dict[str, str]] = {}
        n = self.node
        n.create_subscription(JointState, "joint_states",
                              lambda d: self.samples.append(stamp_ns_from_cdr(d)), deep, raw=True)
        n.create_subscription(JointState, "motor_command",
                              lambda d: self.commands.append(stamp_ns_from_cdr(d)), deep, raw=True)
        n.create_subscription(DiagnosticArray, "diagnostics", self._diag, deep)
        self.phase = n.create_publisher(String, "task_phase", task_phase_qos())  # fmt: skip

    def _diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.status[st.name] = status_from_diagnostics(msg, st.name) or {}

    def spin_until(self, pred: Callable[[], Any], what: str) -> Any:
        end = time.monotonic() + LIVENESS
        while time.monotonic() < end:
            value = pred()
            if value:
                return value
            self.executor.spin_once(timeout_sec=0.01)
        pytest.fail(f"timed out waiting for {what}")

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def controller(self, key: str) -> str:
        return self.status.get("controller", {}).get(key, "")

    def announce(self, task: int, origin_ns: int, **fields: Any) -> None:
        d = {"cycle": 0, "phase": "free", "active": [], "stamp": origin_ns / 1e9,
             "stamp_ns": origin_ns, "origin": origin_ns / 1e9, "origin_ns": origin_ns,
             "task": task}  # fmt: skip
        d.update(fields)
        self.phase.publish(String(data=json.dumps(d)))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def test_controller_alone_against_separately_started_arm(ros_domain_id, tmp_path):
    """No command before an origin; one command per sample, stamped with it; a wrong phase
    announcement is reported; an arm restart (stamps backwards) resets the replica, which
    waits for the next task."""
    lockstep = ("simulator.mode:=lockstep", "simulator.lockstep_timeout:=0.2",
                "simulator.diagnostics_period:=0.1")  # fmt: skip
    sim_log, ctl_log = tmp_path / "sim.log", tmp_path / "ctl.log"
    sim = _start("flexjoint_sim.nodes.simulator", *lockstep, log=sim_log)
    ctl = _start("flexjoint_control.nodes.controller", "diagnostics_period:=0.1", log=ctl_log)
    probe = Probe()
    try:
        probe.spin_until(lambda: probe.controller("state") == "waiting_for_origin",
                         "controller ready")  # fmt: skip
        probe.spin_until(lambda: len(probe.samples) >= 3, "re-published samples")
        assert set(probe.samples) == {0}  # the arm holds sample 0 (waiting)
        probe.spin_for(0.5)
        assert probe.commands == []  # nothing before the origin
        assert int(probe.controller("samples_before_origin")) >= 1

        probe.announce(1, 0)
        probe.spin_until(lambda: len(probe.commands) >= 500, "500 commands")
        assert probe.commands[:500] == [k * 1_000_000 for k in range(500)]  # stamp = sample's
        seen = set(probe.samples)
        assert all(s in seen for s in probe.commands)
        # a phase the replica never entered: reported as a disagreement, nothing else changes
        probe.announce(1, 0, cycle=7, phase="impact", stamp=0.001, stamp_ns=1_000_000)
        probe.spin_until(lambda: int(probe.controller("phase_disagreements") or 0) >= 1,
                         "disagreement reported")  # fmt: skip
        assert probe.controller("state") == "running"

        # the arm restarts: stamps go back to 0; the replica resets and waits for a new task
        _stop(sim, sim_log)
        probe.spin_until(lambda: probe.controller("state") == "stale", "stale states reported")
        probe.spin_for(0.3)  # the last commands in flight
        n_cmd = len(probe.commands)
        sim = _start("flexjoint_sim.nodes.simulator", *lockstep, log=sim_log)
        n_samples = len(probe.samples)
        probe.spin_until(lambda: int(probe.controller("resets") or 0) >= 1, "replica reset")
        probe.spin_until(lambda: len(probe.samples) >= n_samples + 3, "new arm's samples")
        assert probe.controller("state") == "waiting_for_origin"
        assert len(probe.commands) == n_cmd, probe.commands[n_cmd - 3 :]  # no origin: nothing
        probe.announce(1, 0)  # the abandoned task again: ignored
        probe.spin_for(0.5)
        assert len(probe.commands) == n_cmd
        probe.announce(2, 0)
        probe.spin_until(lambda: len(probe.commands) >= n_cmd + 100, "commands for task 2")
        assert probe.commands[n_cmd : n_cmd + 100] == [k * 1_000_000 for k in range(100)]
        assert probe.controller("task") == "2"
        assert int(probe.controller("non_finite")) == 0
    finally:
        probe.close()
        out = _stop(ctl, ctl_log)
        _stop(sim, sim_log)
    final = json.loads(out.rsplit("controller: final ", 1)[1].splitlines()[0])
    assert final["commands_published"] == final["lyapunov_published"]
    assert final["tasks"] == 2 and final["resets"] >= 1


def test_an_arm_whose_qos_never_matches_is_named(ros_domain_id, tmp_path):
    """A driver publishing best-effort (the sensor-data profile) against this reliable
    controller: its states never arrive, and the controller's log says which endpoints and why
    (no QoS event handlers: the graph API), each once. The commands do match (a reliable writer
    serves a best-effort reader)."""
    sim_log, ctl_log = tmp_path / "sim.log", tmp_path / "ctl.log"
    sim = _start("flexjoint_sim.nodes.simulator", "qos_reliability:=best_effort", log=sim_log)
    ctl = _start("flexjoint_control.nodes.controller", log=ctl_log)
    try:
        deadline = time.monotonic() + LIVENESS
        while ctl_log.read_text().count("never matches") < 3:  # the 3 state topics
            assert time.monotonic() < deadline and ctl.poll() is None, ctl_log.read_text()
            time.sleep(0.2)
        time.sleep(4.5)  # two more checks: nothing said twice
    finally:
        out = _stop(ctl, ctl_log)
        _stop(sim, sim_log)
    lines = [ln for ln in out.splitlines() if "never matches" in ln]
    assert len(lines) == 3, lines
    for topic in ("/joint_states", "/motor_states", "/constraint_states"):
        (line,) = [ln for ln in lines if f"{topic}: the publisher of /simulator" in ln]
        assert "reliability best_effort offered, reliable requested" in line, line
        assert "qos_reliability" in line
    assert "ready: the arm is matched" in out  # motor_command: reliable to best-effort matches
    final = json.loads(out.rsplit("controller: final ", 1)[1].splitlines()[0])
    assert final["samples"] == 0


def test_qos_incompatibility_rules() -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from flexjoint_common.ros.qos_match import incompatibility

    def q(rel, dur=DurabilityPolicy.VOLATILE):
        return QoSProfile(depth=1, reliability=rel, durability=dur)

    R, B = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
    assert incompatibility(q(R), q(R)) == incompatibility(q(R), q(B)) == ""
    assert incompatibility(q(B), q(B)) == ""
    assert incompatibility(q(B), q(R)) == "reliability best_effort offered, reliable requested"
    latched = q(R, DurabilityPolicy.TRANSIENT_LOCAL)
    assert incompatibility(latched, q(R)) == ""
    assert incompatibility(q(R), latched) == (
        "durability volatile offered, transient_local requested")


# --- configuration errors (no DDS needed) ---------------------------------------------------------
NODES = ("flexjoint_control.nodes.controller", "flexjoint_control.nodes.supervisor")


@pytest.mark.parametrize("module", NODES)
@pytest.mark.parametrize(
    ("edit", "params", "key"),
    [
        (("gamma_1: 10.0", "gamma_1: -10.0"), (), "control.gamma_1"),
        (("nu_p: [10.0, 10.0]", "nu_p: [10.0]"), (), "control.nu_p"),
        (("nu_1: 0.1", "nu_1: 0.1\n      nu_2: 0.1"), (), "task.nu_2"),
        (("radius: 0.5", "radius: 5.0"), (), "task.circle"),
        (None, ("control.law:=fast",), "control.law"),
        (None, ("qos_reliability:=sometimes",), "qos_reliability"),
        (None, ("config_file:=/nonexistent/x.yaml",), "/nonexistent/x.yaml"),
    ],
)
def test_invalid_config_exits_2_naming_the_key(module, tmp_path, ros_domain_id, edit, params, key):
    path = PAPER
    if edit is not None:
        text = PAPER.read_text()
        assert edit[0] in text
        path = tmp_path / "bad.yaml"
        path.write_text(text.replace(edit[0], edit[1], 1))
    cmd = [sys.executable, "-m", module, "--ros-args", "--params-file", str(path)]
    for p in params:
        cmd += ["-p", p]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert key in proc.stderr and "invalid configuration" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


@pytest.mark.parametrize(
    ("module", "param", "key"),
    [
        (NODES[0], "executor:=busy", "executor"),
        (NODES[0], "stale_timeout:=-1.0", "stale_timeout"),
        (NODES[1], "duration:=-3.0", "duration"),
        (NODES[1], "clock:=moon", "clock"),
    ],
)
def test_invalid_node_parameter_exits_2(module, param, key, tmp_path, ros_domain_id):
    cmd = [sys.executable, "-m", module, "--ros-args", "--params-file", str(PAPER), "-p", param]
    if module == NODES[1]:
        cmd += ["-p", f"bag:={tmp_path / 'bag'}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"invalid configuration: {key}" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not (tmp_path / "bag").exists()


def test_supervisor_refuses_an_existing_bag(tmp_path, ros_domain_id):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "notes.txt").write_text("mine")
    cmd = [sys.executable, "-m", NODES[1], "--ros-args", "--params-file", str(PAPER),
           "-p", f"bag:={tmp_path / 'bag'}"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "invalid configuration: bag" in proc.stderr, proc.stderr
    assert (tmp_path / "bag" / "notes.txt").read_text() == "mine"
