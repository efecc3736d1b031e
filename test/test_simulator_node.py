"""The simulator node over real DDS: a subprocess talked to with rclpy, as a controller would.

Each test gets its own ROS domain (conftest ``ros_domain_id``) on localhost. Timing is only in
liveness timeouts; what is asserted is what CONTRACT.md says the arm does.
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.experimental import EventsExecutor
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from flexjoint_common.ros.io import (
    CommandMessage,
    contract_qos,
    stamp_ns_of,
    status_from_diagnostics,
    time_to_ns,
)
from flexjoint_sim.config import load_sim_config
from flexjoint_sim.plant import Plant

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
JOINTS = ["joint1", "joint2"]
LIVENESS = 20.0  # s: generous, never a timing assertion


def sim_command(*params: str, params_file: Path | str | None = PAPER) -> list[str]:
    cmd = [sys.executable, "-m", "flexjoint_sim.nodes.simulator", "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    for p in params:
        cmd += ["-p", p]
    return cmd


class Sim:
    """The simulator subprocess; stopping it checks the clean-shutdown exit status."""

    def __init__(self, *params: str, params_file: Path | str | None = PAPER) -> None:
        self.proc = subprocess.Popen(
            sim_command(*params, params_file=params_file),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )

        self.result: tuple[int, str] | None = None

    def stop(self, sig: int = signal.SIGINT) -> tuple[int, str]:
        """Send ``sig`` (once) and return (exit status, output)."""
        if self.result is not None:
            return self.result
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            out, _ = self.proc.communicate(timeout=LIVENESS)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
            pytest.fail(f"simulator ignored signal {sig}:\n{out}")
        self.result = (self.proc.returncode, out)
        return self.result


class Client:
    """What a controller sees of the arm: the four state topics, clock, diagnostics, commands."""

    def __init__(self, reliability: str = "reliable", sim: Sim | None = None) -> None:
        self.sim = sim
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_client", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = contract_qos(reliability)
        deep = contract_qos(reliability)
        deep.depth = 10_000  # the reader keeps every sample even if this process lags
        self.joint: list[JointState] = []
        self.motor: list[JointState] = []
        self.constraint: list[JointState] = []
        self.wrench: list[WrenchStamped] = []
        self.clock: list[int] = []
        self.diag: list[dict[str, str]] = []
        self.on_joint: Callable[[JointState], None] | None = None
        n = self.node

        def joint_cb(m: JointState) -> None:
            self.joint.append(m)
            if self.on_joint is not None:
                self.on_joint(m)

        n.create_subscription(JointState, "joint_states", joint_cb, deep)
        n.create_subscription(JointState, "motor_states", self.motor.append, deep)
        n.create_subscription(JointState, "constraint_states", self.constraint.append, deep)
        n.create_subscription(WrenchStamped, "contact_wrench", self.wrench.append, deep)
        n.create_subscription(
            Clock, "/clock", lambda m: self.clock.append(time_to_ns(m.clock)), deep
        )
        n.create_subscription(DiagnosticArray, "diagnostics", self._diag_cb, deep)
        self.cmd_pub = n.create_publisher(JointState, "motor_command", qos)
        self.array_pub = n.create_publisher(Float64MultiArray, "effort_controller/commands", qos)
        self.reset = n.create_client(Trigger, "reset_fault")
        self.cmd = CommandMessage(JOINTS)

    def _diag_cb(self, msg: DiagnosticArray) -> None:
        status = status_from_diagnostics(msg)
        assert status is not None, "diagnostics without the arm's status"
        self.diag.append(status)

    def spin_until(self, pred: Callable[[], Any], what: str, timeout: float = LIVENESS) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            value = pred()
            if value:
                return value
            if self.sim is not None and self.sim.proc.poll() is not None:
                rc, out = self.sim.stop()
                pytest.fail(f"simulator exited ({rc}) while waiting for {what}:\n{out}")
            self.executor.spin_once(timeout_sec=0.01)
        pytest.fail(f"timed out waiting for {what}")

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def status(self, pred: Callable[[dict[str, str]], bool], what: str) -> dict[str, str]:
        """The first diagnostics (from now on) satisfying ``pred``."""
        start = len(self.diag)
        return self.spin_until(
            lambda: next((d for d in self.diag[start:] if pred(d)), None), f"diagnostics {what}"
        )

    def send(self, U: list[float], stamp_ns: int, names: list[str] | None = None) -> None:
        if names is None:
            self.cmd_pub.publish(self.cmd.fill(U, stamp_ns))
            return
        msg = JointState(name=names, effort=U)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        self.cmd_pub.publish(msg)

    def latest_stamp(self) -> int:
        return stamp_ns_of(self.joint[-1])

    def call_reset(self) -> Trigger.Response:
        self.spin_until(lambda: self.reset.service_is_ready(), "reset_fault service")
        future = self.reset.call_async(Trigger.Request())
        self.spin_until(future.done, "reset_fault response")
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def arm(ros_domain_id: int) -> Iterator[Callable[..., tuple[Sim, Client]]]:
    """Start ``Sim(*params)`` and a Client in this test's domain; check a clean stop after."""
    started: list[tuple[Sim, Client]] = []

    def start(*params: str, reliability: str = "reliable", **kw: Any) -> tuple[Sim, Client]:
        sim = Sim(*params, **kw)
        client = Client(reliability, sim)
        started.append((sim, client))
        return sim, client

    yield start
    for sim, client in started:
        client.close()
        rc, out = sim.stop(signal.SIGTERM)
        assert rc == 0, out
        assert "Traceback" not in out, out


def wait_connected(client: Client, n: int = 5) -> None:
    start = len(client.joint)
    client.spin_until(lambda: len(client.joint) >= start + n, "joint_states samples")
    client.spin_until(lambda: client.diag, "diagnostics")


def by_stamp(msgs: list[Any]) -> dict[int, Any]:
    return {stamp_ns_of(m): m for m in msgs}


FAST_DIAG = "simulator.diagnostics_period:=0.05"
NO_FAULT = "simulator.max_missed_commands:=1000000000"


# --- realtime ----------------------------------------------------------------------------------
def test_waiting_brakes_then_first_valid_command_runs(arm):
    _sim, c = arm(FAST_DIAG, NO_FAULT)
    wait_connected(c, 50)
    assert c.diag[-1]["state"] == "waiting"
    # brakes: θ held, θ̇ = 0, motor_states.effort = 0; the four topics share each stamp
    motors = by_stamp(c.motor)
    cons, wrenches = by_stamp(c.constraint), by_stamp(c.wrench)
    common = sorted(set(by_stamp(c.joint)) & set(motors) & set(cons) & set(wrenches))
    assert len(common) >= 20
    theta0 = list(motors[common[0]].position)
    for s in common:
        m = motors[s]
        assert list(m.name) == JOINTS and list(m.effort) == [0.0, 0.0]
        assert list(m.velocity) == [0.0, 0.0] and list(m.position) == theta0
        assert list(cons[s].name) == ["floor", "wall"]
        assert wrenches[s].header.frame_id == "world"
    stamps = [stamp_ns_of(m) for m in c.joint]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert int(c.diag[-1]["commands_missed"]) == 0

    # one valid command (names in another order) -> running, brakes off, U applied
    c.send([2.0, 1.0], c.latest_stamp(), names=["joint2", "joint1"])
    c.status(lambda d: d["state"] == "running", "state running")
    c.spin_until(
        lambda: any(list(m.effort) == [1.0, 2.0] for m in c.motor[-50:]), "U applied on motors"
    )
    d = c.status(lambda d: True, "after running")
    assert int(d["commands_received"]) == 1 and int(d["commands_rejected"]) == 0
    assert int(d["command_latency_count"]) == 1  # state -> command latency, realtime
    assert float(d["command_latency_p50_us"]) > 0 and int(d["samples_published"]) >= 50
    # zero-order hold: nothing more is sent, the arm keeps applying U (misses counted, no fault)
    c.spin_for(0.1)
    assert list(c.motor[-1].effort) == [1.0, 2.0]
    assert int(c.status(lambda d: True, "misses")["commands_missed"]) > 0


def test_malformed_commands_rejected_saturation_counted(arm):
    _sim, c = arm(FAST_DIAG, NO_FAULT)
    wait_connected(c)
    s = c.latest_stamp()
    c.send([1.0, -1.0], s)  # valid: running, held
    c.status(lambda d: d["state"] == "running", "running")
    s = c.latest_stamp()
    bad = [
        JointState(name=["joint1", "joint2"], effort=[math.nan, 0.0]),
        JointState(name=["joint1", "jointX"], effort=[0.0, 0.0]),
        JointState(name=["joint1", "joint1"], effort=[0.0, 0.0]),
        JointState(name=["joint1"], effort=[0.0]),
        JointState(name=["joint1", "joint2"], effort=[0.0]),
        JointState(name=["joint1", "joint2"], effort=[0.0, 0.0], position=[0.0, 0.0]),
        JointState(name=["joint1", "joint2"], effort=[0.0, 0.0], velocity=[0.0, 0.0]),
    ]
    for m in bad:
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(s, 1_000_000_000)
        c.cmd_pub.publish(m)
    c.send([5.0, 5.0], 0)  # stamp older than the applied command
    c.array_pub.publish(Float64MultiArray(data=[1.0]))  # wrong size
    c.cmd_pub.publish(b"\x00\x01\x00\x00" + b"\xff" * 12)  # bytes that are no JointState
    d = c.status(lambda d: int(d["commands_rejected"]) == 10, "10 rejections")
    for reason in (
        "malformed",
        "non_finite",
        "unknown_joint",
        "duplicate_joint",
        "missing_joint",
        "size_mismatch",
        "position_not_empty",
        "velocity_not_empty",
        "stale_stamp",
    ):
        expected = 2 if reason == "size_mismatch" else 1
        assert int(d[f"rejected.{reason}"]) == expected, (reason, d)
    assert d["state"] == "running"
    assert list(c.motor[-1].effort) == [1.0, -1.0]  # still the last valid command

    # saturation: counted per command, torques clipped to torque_limit (200 N m)
    c.send([1e4, -1e4], c.latest_stamp())
    c.array_pub.publish(Float64MultiArray(data=[300.0, 0.0]))
    d = c.status(lambda d: int(d["commands_saturated"]) == 2, "2 saturated commands")
    assert int(d["commands_received"]) == 13
    c.spin_until(
        lambda: list(c.motor[-1].effort) == [200.0, 0.0], "array command applied, saturated"
    )


@pytest.mark.parametrize("loop", ["thread", "spin"])
def test_missed_deadlines_fault_then_reset_fault_to_waiting(arm, loop):
    _sim, c = arm(FAST_DIAG, f"realtime_loop:={loop}")  # max_missed_commands = 20 (paper.yaml)
    wait_connected(c)
    c.send([3.0, -3.0], c.latest_stamp())  # one command, then silence
    d = c.status(lambda d: d["state"] == "fault", "fault")
    # 20 misses; more only if the last tick was late and counted its skipped periods (overrun)
    missed = int(d["commands_missed"])
    assert missed == int(d["consecutive_missed"]), d
    assert missed == 20 or (missed > 20 and int(d["overruns"]) > 0), d
    assert f"{missed} consecutive" in d["fault_reason"], d

    # U applied until the fault, brakes (effort 0) from the step after it
    def braked_after_running() -> bool:
        efforts = [tuple(m.effort) for m in c.motor]
        return (3.0, -3.0) in efforts and efforts[-1] == (0.0, 0.0)

    c.spin_until(braked_after_running, "brakes after the fault")
    c.spin_for(0.05)
    efforts = [tuple(m.effort) for m in c.motor]
    first = efforts.index((3.0, -3.0))
    applied = efforts[first:]
    n_applied = applied.index((0.0, 0.0))
    # the 20th miss still applies U: 20 samples with U (21 if the command was on time); fewer
    # only if a late tick counted skipped periods as misses (they have no sample: an overrun)
    assert n_applied in (20, 21) or (n_applied < 20 and int(d["overruns"]) > 0), (n_applied, d)
    assert set(applied[:n_applied]) == {(3.0, -3.0)}
    assert set(applied[n_applied:]) == {(0.0, 0.0)}
    # commands are ignored while the fault is latched
    c.send([1.0, 1.0], c.latest_stamp())
    d = c.status(lambda d: int(d["commands_ignored"]) == 1, "ignored command")
    assert d["state"] == "fault" and int(d["commands_rejected"]) == 0

    r = c.call_reset()
    assert r.success, r.message
    d = c.status(lambda d: d["state"] == "waiting", "waiting after reset")
    assert d["fault_reason"] == "" and int(d["consecutive_missed"]) == 0
    c.send([1.0, 1.0], c.latest_stamp())
    c.status(lambda d: d["state"] == "running", "running again")


def test_parameters_are_declared_read_only(arm):
    # no --params-file: the shipped config/paper.yaml, with the -p overrides on top
    _sim, c = arm(
        "simulator.diagnostics_period:=0.5",
        "qos_reliability:=best_effort",
        params_file=None,
        reliability="best_effort",
    )
    wait_connected(c)
    for info in c.node.get_publishers_info_by_topic("/joint_states"):
        assert info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    get = c.node.create_client(GetParameters, "/simulator/get_parameters")
    c.spin_until(get.service_is_ready, "get_parameters")
    names = ["arm.stiffness", "simulator.mode", "constraints.wall.offset", "integrator.h"]
    names += ["simulator.diagnostics_period", "config_file", "qos_reliability", "joints"]
    fut = get.call_async(GetParameters.Request(names=names))
    c.spin_until(fut.done, "get_parameters response")
    values = fut.result().values
    assert list(values[0].double_array_value) == [2000.0, 2000.0]
    assert values[1].string_value == "realtime"
    assert values[2].double_value == 0.7 and values[3].double_value == 0.001
    assert values[4].double_value == 0.5 and values[5].string_value == ""
    assert values[6].string_value == "best_effort"
    assert list(values[7].string_array_value) == JOINTS
    setp = c.node.create_client(SetParameters, "/simulator/set_parameters")
    c.spin_until(setp.service_is_ready, "set_parameters")
    p = ParameterMsg(name="arm.stiffness")
    p.value.type = 8  # PARAMETER_DOUBLE_ARRAY
    p.value.double_array_value = [1.0, 1.0]
    fut = setp.call_async(SetParameters.Request(parameters=[p]))
    c.spin_until(fut.done, "set_parameters response")
    assert not fut.result().results[0].successful


# --- lockstep ----------------------------------------------------------------------------------
def test_lockstep_each_command_advances_exactly_one_step_clock_follows(arm):
    sim, c = arm("simulator.mode:=lockstep", "simulator.lockstep_timeout:=0.5", FAST_DIAG)
    h_ns = 1_000_000
    # before any command the arm holds sample 0 and re-publishes it every timeout (waiting):
    # a client that joins late still sees it, and the run starts exactly at sample 0
    c.spin_until(lambda: len(c.joint) >= 2 and len(c.clock) >= 2, "re-published sample 0")
    assert {stamp_ns_of(m) for m in c.joint} == {0} and set(c.clock) == {0}
    assert len({tuple(m.position) for m in c.joint}) == 1  # the same sample
    d = c.status(lambda d: True, "diagnostics while held")
    assert d["state"] == "waiting" and d["steps"] == "0"
    assert int(d["samples_published"]) >= 2 and int(d["commands_missed"]) == 0
    n_cmd = 300
    U = [[5.0 * math.sin(0.05 * i), -3.0 + 0.01 * i] for i in range(n_cmd)]
    sent: list[int] = []

    def respond(m: JointState) -> None:
        sent.append(stamp_ns_of(m))
        c.send(U[len(sent) - 1] if len(sent) <= n_cmd else [0.0, 0.0], sent[-1])

    c.on_joint = respond
    k0 = len(c.joint) - 1  # the held sample 0 the first command answers
    respond(c.joint[-1])
    c.spin_until(lambda: len(sent) > n_cmd, f"{n_cmd} lockstep steps")
    stamps = [stamp_ns_of(m) for m in c.joint]
    # one sample per command, each one step h after the sample the command answered
    assert stamps[k0 : k0 + n_cmd + 1] == [sent[0] + i * h_ns for i in range(n_cmd + 1)]
    assert sent[:n_cmd] == stamps[k0 : k0 + n_cmd]
    assert all(s % h_ns == 0 for s in stamps)  # sim time t = k h
    assert set(stamps) <= set(c.clock)  # /clock published with each sample

    # deterministic: the samples equal the core Plant stepped with the same inputs
    assert sent[0] == 0  # no step was taken while waiting
    cfg = load_sim_config(PAPER)
    plant = Plant.from_config(cfg)
    state = plant.initial_state(cfg.arm.initial)
    c.spin_until(lambda: sent[n_cmd - 1] + h_ns in by_stamp(c.motor), "motor_states")
    motors = by_stamp(c.motor)
    for i in range(n_cmd):
        state = plant.step(state, np.array(U[i])).state
        js, ms = c.joint[k0 + i + 1], motors[sent[i] + h_ns]
        assert list(js.position) == state.q.tolist()
        assert list(js.velocity) == state.dq.tolist()
        assert list(ms.position) == state.theta.tolist()
        assert list(ms.effort) == U[i]
    d = c.status(lambda d: int(d["commands_received"]) > n_cmd, "diagnostics in lockstep")
    assert d["state"] == "running" and int(d["commands_missed"]) == 0

    # silence: lockstep advances after the timeout and counts the step as missed
    c.on_joint = None
    last = c.latest_stamp()
    c.spin_until(lambda: c.latest_stamp() >= last + 2 * h_ns, "timeout steps")
    d = c.status(lambda d: int(d["commands_missed"]) >= 2, "missed by timeout")
    assert d["state"] == "running"
    stamps = [stamp_ns_of(m) for m in c.joint]
    assert all(b - a == h_ns for a, b in itertools.pairwise(stamps[k0:]))
    rc, out = sim.stop(signal.SIGINT)  # Ctrl-C: clean exit
    assert rc == 0 and "Traceback" not in out, out


# --- configuration errors (no DDS needed) ------------------------------------------------------
def _run_bad(*params: str, params_file: Path | str = PAPER) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    return subprocess.run(
        sim_command(*params, params_file=params_file),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )


@pytest.mark.parametrize(
    ("edit", "params", "key"),
    [
        (("stiffness: [2000.0, 2000.0]", "stiffness: [2000.0, -2000.0]"), (), "arm.stiffness[1]"),
        (("h: 0.001", "h: 0.5"), (), "integrator.h"),
        (("stiffness: [2000.0, 2000.0]", "stiffness: [2000, 2000.0]"), (), "arm.stiffness"),
        (("model: two_link", "model: two_link\n      stifness: 1.0"), (), "arm.stifness"),
        (None, ("simulator.mode:=fast",), "simulator.mode"),
        (None, ("simulator.max_missed_commands:=0",), "simulator.max_missed_commands"),
        (None, ("qos_reliability:=sometimes",), "qos_reliability"),
        (None, ("joints:=[joint1, joint9]",), "joints"),
        (None, ("realtime_priority:=150",), "realtime_priority"),
        (None, ("realtime_loop:=busy",), "realtime_loop"),
        (None, ("config_file:=/nonexistent/x.yaml",), "/nonexistent/x.yaml"),
    ],
)
def test_invalid_config_exits_2_naming_the_key(tmp_path, ros_domain_id, edit, params, key):
    path: Path | str = PAPER
    if edit is not None:
        text = PAPER.read_text()
        assert edit[0] in text
        path = tmp_path / "bad.yaml"
        path.write_text(text.replace(edit[0], edit[1], 1))
    proc = _run_bad(*params, params_file=path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert key in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


def test_missing_params_file_exits_2(tmp_path, ros_domain_id):
    proc = _run_bad(params_file=tmp_path / "absent.yaml")
    assert proc.returncode == 2
    assert "absent.yaml" in proc.stderr and "Traceback" not in proc.stderr
