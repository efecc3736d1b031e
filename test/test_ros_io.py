"""Contract message conversions (flexjoint_common.ros.io): no DDS, real message classes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flexjoint_common import contract
from flexjoint_common.ros.io import (
    ClockMessage,
    CommandMessage,
    DiagnosticsMessage,
    SampleMessages,
    SampleSerializer,
    command_from_cdr,
    command_from_msg,
    contract_qos,
    ns_to_time,
    point_msg,
    sample_from_msgs,
    stamp_ns_of,
    status_from_diagnostics,
    task_phase_from_msg,
    task_phase_msg,
    task_phase_qos,
    time_to_ns,
)
from flexjoint_common.sample import Sample
from flexjoint_sim.command_gate import CommandGate

JOINTS = ("joint1", "joint2")
CONS = ("floor", "wall")


def a(*v: float) -> np.ndarray:
    x = np.array(v, dtype=float)
    x.setflags(write=False)
    return x


def sample(t: float = 1.25) -> Sample:
    return Sample(
        t=t,
        q=a(1.5, -0.9),
        dq=a(0.1, -0.2),
        tau_spring=a(3.0, 4.0),
        theta=a(1.6, -0.8),
        dtheta=a(0.3, 0.4),
        U=a(10.0, -20.0),
        gap=a(0.25, 0.0),
        dgap=a(-0.5, 0.0),
        lambda_=a(0.0, 12.5),
        wrench=a(-12.5, 0.0),
    )


def test_stamps_round_trip_exactly():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_797_162_839_094_064_032):
        assert time_to_ns(ns_to_time(ns)) == ns
    t = ns_to_time(2_500_000_001)
    assert (t.sec, t.nanosec) == (2, 500_000_001)


def test_sample_messages_fill_the_four_topics_with_one_stamp_and_round_trip():
    out = SampleMessages(JOINTS, CONS)
    s = sample()
    js, ms, cs, w = out.fill(s, 1_250_000_000)
    assert {stamp_ns_of(m) for m in (js, ms, cs, w)} == {1_250_000_000}
    assert list(js.name) == list(JOINTS) and list(cs.name) == list(CONS)
    assert list(js.position) == [1.5, -0.9] and list(js.effort) == [3.0, 4.0]
    assert list(ms.position) == [1.6, -0.8] and list(ms.effort) == [10.0, -20.0]
    assert list(cs.position) == [0.25, 0.0] and list(cs.effort) == [0.0, 12.5]
    assert w.header.frame_id == contract.WORLD_FRAME
    assert (w.wrench.force.x, w.wrench.force.y, w.wrench.force.z) == (-12.5, 0.0, 0.0)
    assert (w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z) == (0.0, 0.0, 0.0)
    back = sample_from_msgs(js, ms, cs, w, JOINTS, CONS)
    for field in ("q", "dq", "tau_spring", "theta", "dtheta", "U", "gap", "dgap", "lambda_"):
        np.testing.assert_array_equal(getattr(back, field), getattr(s, field), err_msg=field)
    np.testing.assert_array_equal(back.wrench, [-12.5, 0.0])
    assert back.t == 1.25
    # refilled in place: the next fill reuses the same objects with the new stamp
    js2, *_ = out.fill(sample(2.0), 2_000_000_000)
    assert js2 is js and stamp_ns_of(js) == 2_000_000_000


def test_serialized_sample_deserializes_to_the_filled_messages():
    s = sample()
    msgs = SampleMessages(JOINTS, CONS).fill(s, 1_797_162_839_094_064_032)
    raw = SampleSerializer(JOINTS, CONS).serialize(s, 1_797_162_839_094_064_032)
    for m, b in zip(msgs, raw, strict=True):
        assert isinstance(b, bytes)
        assert deserialize_message(b, type(m)) == m
    clock = deserialize_message(SampleSerializer.clock(1_000_000_001), Clock)
    assert (clock.clock.sec, clock.clock.nanosec) == (1, 1)
    with pytest.raises(ValueError, match="do not match"):
        SampleSerializer(JOINTS, ("floor",)).serialize(s, 0)


def test_sample_messages_override_U_and_refuse_wrong_sizes():
    out = SampleMessages(JOINTS, CONS)
    _, ms, _, _ = out.fill(sample(), 5, U=np.zeros(2))
    assert list(ms.effort) == [0.0, 0.0]
    with pytest.raises(ValueError, match="do not match"):
        SampleMessages(("a", "b", "c"), CONS).fill(sample(), 5)


def test_sample_from_msgs_matches_by_name_and_reports_missing():
    js = JointState(name=["joint2", "joint1"], position=[2.0, 1.0], velocity=[0.2, 0.1])
    js.effort = [20.0, 10.0]
    ms = JointState(name=["joint1", "joint2"], position=[1.0, 2.0], velocity=[0.0, 0.0])
    ms.effort = [0.0, 0.0]
    cs = JointState(name=["wall", "floor"], position=[0.3, 0.4], velocity=[0.0, 0.0])
    cs.effort = [1.0, 0.0]
    s = sample_from_msgs(js, ms, cs, None, JOINTS, CONS)
    np.testing.assert_array_equal(s.q, [1.0, 2.0])
    np.testing.assert_array_equal(s.tau_spring, [10.0, 20.0])
    np.testing.assert_array_equal(s.gap, [0.4, 0.3])
    np.testing.assert_array_equal(s.lambda_, [0.0, 1.0])
    np.testing.assert_array_equal(s.wrench, [0.0, 0.0])
    cs.name = ["wall", "ceiling"]
    with pytest.raises(ValueError, match="floor"):
        sample_from_msgs(js, ms, cs, None, JOINTS, CONS)
    js.velocity = [0.2]
    with pytest.raises(ValueError, match="velocity"):
        sample_from_msgs(js, ms, cs, None, JOINTS, CONS)


def test_command_message_round_trip_into_the_gate():
    msg = CommandMessage(JOINTS).fill([1.0, -2.0], 3_000_000_007)
    names, effort, npos, nvel, stamp = command_from_msg(msg)
    assert (list(names), list(effort), npos, nvel, stamp) == (
        list(JOINTS),
        [1.0, -2.0],
        0,
        0,
        3_000_000_007,
    )
    gate = CommandGate(JOINTS, (200.0, 200.0))
    assert gate.offer(*command_from_msg(msg)).accepted
    np.testing.assert_array_equal(gate.tick(3_000_000_007).U, [1.0, -2.0])
    with pytest.raises(ValueError, match="shape"):
        CommandMessage(JOINTS).fill([1.0], 0)


@pytest.mark.parametrize("seed", range(5))
def test_command_from_cdr_equals_rclpy_deserialisation(seed):
    rng = np.random.default_rng(seed)
    for _ in range(50):
        n = int(rng.integers(0, 5))
        m = JointState()
        m.header.stamp.sec = int(rng.integers(0, 2**31 - 1))
        m.header.stamp.nanosec = int(rng.integers(0, 10**9))
        m.header.frame_id = "f" * int(rng.integers(0, 6))
        m.name = ["j" * int(rng.integers(1, 9)) + str(i) for i in range(int(rng.integers(0, 4)))]
        m.position = rng.normal(size=int(rng.integers(0, 3))).tolist()
        m.velocity = rng.normal(size=int(rng.integers(0, 3))).tolist()
        m.effort = [*rng.normal(size=n).tolist(), math.inf, math.nan][: n + int(rng.integers(0, 3))]
        got = command_from_cdr(serialize_message(m))
        want = command_from_msg(m)
        assert got[0] == list(want[0])
        np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(want[1]))
        assert got[2:] == want[2:]


def test_command_from_cdr_refuses_malformed_bytes_with_value_error():
    good = serialize_message(CommandMessage(JOINTS).fill([1.0, 2.0], 5))
    for bad in (b"", good[:3], good[:20], good[:-12], good[:4] + b"\xff" * 40):
        with pytest.raises(ValueError):
            command_from_cdr(bad)
    big_endian = b"\x00\x00" + good[2:]  # not little-endian: the rclpy fallback decides
    with pytest.raises(ValueError):
        command_from_cdr(big_endian)


def test_clock_message():
    m = ClockMessage().fill(1_000_000_001)
    assert (m.clock.sec, m.clock.nanosec) == (1, 1)


def test_diagnostics_from_gate_status_and_back():
    gate = CommandGate(JOINTS, (200.0, 200.0))
    dm = DiagnosticsMessage()
    arr = dm.fill(gate.status(rate_hz=1000.0), 42)
    assert stamp_ns_of(arr) == 42 and len(arr.status) == 1
    st = arr.status[0]
    assert st.name == contract.ARM_DIAGNOSTIC_NAME and st.level == DiagnosticStatus.WARN
    values = status_from_diagnostics(arr)
    assert values is not None
    assert set(contract.DIAGNOSTIC_KEYS) <= set(values)
    assert values["state"] == "waiting" and values["rate_hz"] == "1000"
    assert values["commands_received"] == "0" and values["fault_reason"] == ""
    gate.offer(list(JOINTS), [0.0, 0.0], stamp_ns=0)
    assert dm.fill(gate.status(), 43).status[0].level == DiagnosticStatus.OK
    gate.latch_fault("test")
    st = dm.fill(gate.status(), 44).status[0]
    assert st.level == DiagnosticStatus.ERROR and "test" in st.message
    assert status_from_diagnostics(arr, name="other") is None
    assert status_from_diagnostics(dm.fill({"rate_hz": math.nan}, 0))["rate_hz"] == "nan"


def test_qos_profiles_follow_the_contract():
    q = contract_qos()
    assert q.reliability == ReliabilityPolicy.RELIABLE and q.depth == 10
    assert q.durability == DurabilityPolicy.VOLATILE and q.history == HistoryPolicy.KEEP_LAST
    assert contract_qos("best_effort").reliability == ReliabilityPolicy.BEST_EFFORT
    with pytest.raises(ValueError, match="qos_reliability"):
        contract_qos("sometimes")
    tp = task_phase_qos()
    assert tp.durability == DurabilityPolicy.TRANSIENT_LOCAL and tp.depth == 1
    assert tp.reliability == ReliabilityPolicy.RELIABLE


def test_task_phase_and_point_messages():
    m = task_phase_msg(3, "impact", ["wall"], 12.5)
    assert json.loads(m.data) == {"cycle": 3, "phase": "impact", "active": ["wall"], "stamp": 12.5}
    assert task_phase_from_msg(m)["phase"] == "impact"
    with pytest.raises(ValueError, match="JSON"):
        task_phase_from_msg(String(data="{not json"))
    with pytest.raises(ValueError, match="expected"):
        task_phase_from_msg(String(data='{"cycle": 1}'))
    p = point_msg([0.7, 0.5], 5)
    assert (p.point.x, p.point.y, p.header.frame_id) == (0.7, 0.5, "world")
