"""The replay node over real DDS: recorded bytes, recorded timing, and refusals of foreign bags.

Each DDS test has its own ROS domain (conftest ``ros_domain_id``) on localhost; timing appears
only in liveness timeouts. The pacing (each message at its recorded log time / rate) is checked
on a clock the test drives, not on the wall clock.
"""

from __future__ import annotations

import itertools
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.experimental import EventsExecutor
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flexjoint_bag import BagReader, BagWriter
from flexjoint_common import msgdefs
from flexjoint_common.msgdefs import cdr
from flexjoint_common.ros.io import contract_qos, stamp_ns_of, task_phase_qos
from flexjoint_tools import cli
from flexjoint_tools.nodes import replay

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
LIVENESS = 30.0  # s: generous, never a timing assertion
H_NS = 1_000_000
JOINTS = ("joint1", "joint2")
JS = "sensor_msgs/msg/JointState"


@pytest.fixture(scope="module")
def ref_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2 s lockstep reference: ``flexjoint run --duration 2 --bag REF``."""
    bag = tmp_path_factory.mktemp("ref") / "REF"
    assert cli.main(["run", "--duration", "2", "--bag", str(bag), "--quiet"]) == 0
    return bag


def start(cmd: Sequence[str]) -> subprocess.Popen:
    return subprocess.Popen(list(cmd), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip


def replay_cmd(*args: Any) -> list[str]:
    return [sys.executable, "-m", "flexjoint_tools.nodes.replay", *map(str, args)]


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=LIVENESS)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"process ignored signal {sig}:\n{out}")
    return proc.returncode, out


class Listener:
    """A test node in its own context: subscriptions that keep everything they receive."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("replay_test", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)

    def subscribe(self, topic: str, msg_type: Any, *, raw: bool = False, qos: Any = None) -> list:
        got: list = []
        if qos is None:
            qos = contract_qos()
            qos.depth = 10_000
        self.node.create_subscription(msg_type, topic, got.append, qos, raw=raw)
        return got

    def spin_until(self, pred: Callable[[], Any], what: str,
                   procs: Sequence[subprocess.Popen] = ()) -> Any:  # fmt: skip
        end = time.monotonic() + LIVENESS
        while time.monotonic() < end:
            value = pred()
            if value:
                return value
            for p in procs:
                if p.poll() is not None and p.returncode != 0:
                    pytest.fail(f"process exited ({p.returncode}) waiting for {what}:\n"
                                f"{p.communicate()[0]}")  # fmt: skip
            self.executor.spin_once(timeout_sec=0.01)
        pytest.fail(f"timed out waiting for {what}")

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def listener(ros_domain_id: int) -> Iterator[Listener]:
    lis = Listener()
    yield lis
    lis.close()


def raw_stamp(data: bytes) -> int:
    sec, nanosec = struct.unpack_from("<iI", data, 4)  # header.stamp after the encapsulation
    return sec * 1_000_000_000 + nanosec


# --- torques into the simulator ------------------------------------------------------------------
def test_replayed_torques_reproduce_recorded_states_in_lockstep(listener, ref_bag):
    # lockstep, a long timeout: the simulator holds sample 0 until the first command
    sim = start([sys.executable, "-m", "flexjoint_sim.nodes.simulator", "--ros-args",
                 "--params-file", str(PAPER), "-p", "simulator.mode:=lockstep",
                 "-p", "simulator.lockstep_timeout:=30.0",
                 "-p", "simulator.diagnostics_period:=0.2"])  # fmt: skip
    rep = None
    try:
        joint = listener.subscribe("joint_states", JointState)
        motor = listener.subscribe("motor_states", JointState)
        diag = listener.subscribe("diagnostics", DiagnosticArray)
        listener.spin_until(lambda: diag, "the simulator's diagnostics", [sim])
        rep = start(replay_cmd(ref_bag, "--topics", "motor_command", "--lockstep",
                               "--rate", "1000"))  # fmt: skip
        last = 2001 * H_NS  # the command stamped 2.000 s makes the step to 2.001 s
        listener.spin_until(
            lambda: rep.poll() is not None and any(stamp_ns_of(m) == last for m in motor[-5:]),
            "the replay and the last sample", [sim, rep],
        )
        rc, out = stop(rep)
        assert rc == 0 and "replayed 2001 messages" in out, out
    finally:
        if rep is not None:
            stop(rep)
        rc, out = stop(sim)
    assert rc == 0 and "Traceback" not in out, out

    ref = BagReader(ref_bag)
    for topic, got, fields in (("joint_states", joint, ("position", "velocity", "effort")),
                               ("motor_states", motor, ("position", "velocity", "effort"))):
        cols = ref.arrays(topic)
        by_stamp = {stamp_ns_of(m): m for m in got}
        common = [i for i, s in enumerate(cols["stamp_ns"]) if int(s) in by_stamp]
        # every recorded sample but possibly sample 0 (published before this node joined)
        assert len(common) >= len(cols["stamp_ns"]) - 1, (topic, len(common))
        for f in fields:
            sim_values = np.array([list(getattr(by_stamp[int(cols["stamp_ns"][i])], f))
                                   for i in common])  # fmt: skip
            # the same plant and the same commands: bit-identical
            assert np.array_equal(sim_values, cols[f][common]), (topic, f)
        stamps = [stamp_ns_of(m) for m in got]
        assert all(b >= a for a, b in itertools.pairwise(stamps))


# --- bytes, order, window, pacing, QoS, loop, signals --------------------------------------------
def test_window_is_replayed_as_recorded_bytes_in_order(listener, ref_bag):
    joint = listener.subscribe("joint_states", JointState, raw=True)
    command = listener.subscribe("motor_command", JointState, raw=True)
    rep = start(replay_cmd(ref_bag, "--topics", "joint_states", "motor_command", "--start", "0.5",
                           "--duration", "0.5", "--wait-for-subscribers"))  # fmt: skip
    listener.spin_until(lambda: rep.poll() is not None, "the end of the replay")
    rc, out = stop(rep)
    assert rc == 0, out
    listener.spin_until(lambda: len(joint) >= 500 and len(command) >= 500, "500 + 500 messages")
    listener.spin_for(0.1)
    expected = {
        t: [m.msg for m in BagReader(ref_bag).messages([t], raw=True)
            if 500 * H_NS <= m.log_time_ns < 1000 * H_NS]
        for t in ("joint_states", "motor_command")
    }  # fmt: skip
    assert [bytes(b) for b in joint] == expected["joint_states"]  # the recorded bytes, in order
    assert [bytes(b) for b in command] == expected["motor_command"]
    assert [raw_stamp(b) for b in joint] == [k * H_NS for k in range(500, 1000)]


class _DrivenClock:
    """The replayer's clock, moved only by its waits: a wait of ``left`` ns ends ``left`` ns
    later (and never earlier), like a sleep on an idle machine."""

    def __init__(self) -> None:
        self.now = 5_000_000_000
        self.waits = 0

    def __call__(self) -> int:
        return self.now

    def pause(self, left_ns: int) -> None:
        self.waits += 1
        self.now += min(left_ns, replay._POLL_NS)


class _Publisher:
    def __init__(self, clock: _DrivenClock, log: list[tuple[int, str, bytes]], topic: str) -> None:
        self.clock, self.log, self.topic = clock, log, topic

    def publish(self, payload: bytes) -> None:
        self.log.append((self.clock.now, self.topic, bytes(payload)))


@pytest.mark.parametrize(("rate", "loop"), [(1.0, False), (4.0, False), (0.5, True)])
def test_each_message_is_published_at_its_recorded_log_time_over_rate(ref_bag, rate, loop):
    reader = BagReader(ref_bag)
    plan = replay.make_plan(reader, ["joint_states", "motor_command"], rate, 0.5, 0.05, loop=loop)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        rep = replay.Replayer(reader, plan, context)
        clock, sent = _DrivenClock(), []
        rep.clock_ns, rep._pause = clock, clock.pause
        rep.publishers = {t: _Publisher(clock, sent, t) for t in rep.publishers}
        if loop:  # stop during the third pass: the context shuts down as SIGINT would
            limit = 2 * 2 * 50 + 10

            joint = rep.publishers["/joint_states"]

            def publish_and_stop(payload: bytes, record=joint.publish) -> None:
                record(payload)
                if len(sent) >= limit:
                    rclpy.shutdown(context=context)

            joint.publish = publish_and_stop  # type: ignore[method-assign]
            with pytest.raises(replay._ShutdownError):
                rep.play()
        else:
            rep.play()
        rep.destroy()
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
    window = [m for m in reader.messages(["joint_states", "motor_command"], raw=True)
              if 500 * H_NS <= m.log_time_ns < 550 * H_NS]  # fmt: skip
    span = 50 * H_NS  # the window's length: each pass of a loop starts that much later
    passes = (len(sent) + len(window) - 1) // len(window)
    expected = [
        (5_000_000_000 + round((p * span + m.log_time_ns - 500 * H_NS) / rate), m.topic, m.msg)
        for p in range(passes) for m in window
    ][: len(sent)]
    assert passes == (3 if loop else 1)
    assert sent == expected  # every message, in order, at exactly its deadline on that clock


def test_task_phase_is_latched_for_late_subscribers(listener, ref_bag):
    joint = listener.subscribe("joint_states", JointState, raw=True)
    # task_phase at t = 0, then joint_states for 0.2 s of log time, slowed 50x (10 s: time
    # enough for discovery on a loaded machine; stopped once the late subscriber got the phase)
    rep = start(replay_cmd(ref_bag, "--topics", "task_phase", "joint_states", "--duration", "0.2",
                           "--rate", "0.02"))  # fmt: skip
    listener.spin_until(lambda: len(joint) >= 5, "joint_states", [rep])
    infos = listener.node.get_publishers_info_by_topic("/task_phase")
    assert [i.qos_profile.durability for i in infos] == [DurabilityPolicy.TRANSIENT_LOCAL]
    infos = listener.node.get_publishers_info_by_topic("/joint_states")
    assert [i.qos_profile.durability for i in infos] == [DurabilityPolicy.VOLATILE]
    assert [i.qos_profile.reliability for i in infos] == [ReliabilityPolicy.RELIABLE]
    late = listener.subscribe("task_phase", String, raw=True, qos=task_phase_qos())
    listener.spin_until(lambda: late, "the latched task_phase", [rep])
    (recorded,) = [m.msg for m in BagReader(ref_bag).messages(["task_phase"], raw=True)]
    got = bytes(late[0])  # the middleware pads the payload to 4 bytes (CDR options say so)
    assert got[:2] == recorded[:2] and got[4 : len(recorded)] == recorded[4:]
    assert len(got) - len(recorded) < 4 and not any(got[len(recorded) :])
    rc, out = stop(rep)
    assert rc == 0 and "Traceback" not in out, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_loop_restarts_the_window_and_signals_stop_cleanly(listener, ref_bag, sig):
    joint = listener.subscribe("joint_states", JointState, raw=True)
    rep = start(replay_cmd(ref_bag, "--topics", "joint_states", "--duration", "0.1", "--loop",
                           "--namespace", "/arm"))  # fmt: skip
    ns_joint = listener.subscribe("/arm/joint_states", JointState, raw=True)

    def passes() -> int:
        stamps = [raw_stamp(b) for b in ns_joint]
        return sum(1 for a, b in itertools.pairwise(stamps) if b < a)

    listener.spin_until(lambda: passes() >= 2, "three passes of the window", [rep])
    stamps = [raw_stamp(b) for b in ns_joint]
    assert max(stamps) == 99 * H_NS and all(s < 100 * H_NS for s in stamps)
    rc, out = stop(rep, sig)
    assert rc == 0 and "Traceback" not in out, out
    assert not joint  # namespaced: nothing on /joint_states


def test_garbage_in_the_bag_stops_the_replay_before_it_reaches_the_wire(listener, tmp_path):
    bag = tmp_path / "torn"
    good = [cdr.encode_joint_state(k * H_NS, "", JOINTS, [0.1, 0.2], [0.0, 0.0], [1.0, 2.0])
            for k in range(6)]  # fmt: skip
    with BagWriter(bag) as w:
        w.create_topic("joint_states", JS)
        for k, data in enumerate(good[:3]):
            w.write("joint_states", data, k * H_NS)
        w.write("joint_states", b"\x13\x37 this is not CDR", 3 * H_NS)
        for k, data in enumerate(good[3:], start=4):
            w.write("joint_states", data, k * H_NS)
    joint = listener.subscribe("joint_states", JointState, raw=True)
    rep = start(replay_cmd(bag, "--wait-for-subscribers"))
    listener.spin_until(lambda: rep.poll() is not None, "the replay to stop")
    rc, out = stop(rep)
    assert rc == 2 and "message 3 of /joint_states is not CDR" in out, out
    listener.spin_for(0.3)
    assert [bytes(b) for b in joint] == good[:3]


# --- refusals (before ROS starts: nothing is published) -------------------------------------------
def _bag(path: Path, topics: dict[str, str], messages: Sequence[tuple[str, bytes]]) -> Path:
    with BagWriter(path) as w:
        for name, type_name in topics.items():
            w.create_topic(name, type_name)
        for k, (name, data) in enumerate(messages):
            w.write(name, data, k * H_NS)
    return path


def _js(k: int = 0) -> bytes:
    return cdr.encode_joint_state(k * H_NS, "", JOINTS, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])


def _foreign_topic(tmp: Path) -> Path:
    return _bag(tmp / "b", {"joint_states": JS, "chatter": "std_msgs/msg/String"},
                [("joint_states", _js()), ("chatter", cdr.encode_string("hi"))])  # fmt: skip


def _wrong_type(tmp: Path) -> Path:
    return _bag(tmp / "b", {"joint_states": "std_msgs/msg/String"},
                [("joint_states", cdr.encode_string("q = 1.5"))])  # fmt: skip


def _undecodable(tmp: Path) -> Path:
    return _bag(tmp / "b", {"joint_states": JS}, [("joint_states", b"\x00\x01\x00\x00\xff\xff")])


def _not_cdr(tmp: Path) -> Path:
    return _bag(tmp / "b", {"joint_states": JS}, [("joint_states", b"{'q': [1.5, -0.9]}")])


def _empty_dir(tmp: Path) -> Path:
    (tmp / "b").mkdir()
    return tmp / "b"


REFUSALS = {
    "missing topic": (None, ["--topics", "motor_command", "ee_velocity"],
                      "has no topic /ee_velocity"),
    "foreign topic": (_foreign_topic, [], "topic /chatter is not a topic of the contract"),
    "wrong type": (_wrong_type, ["--topics", "joint_states"],
                   "has type std_msgs/msg/String; the contract's is sensor_msgs/msg/JointState"),
    "undecodable": (_undecodable, [], "first message of /joint_states is not a sensor_msgs"),
    "not CDR": (_not_cdr, [], "message 0 of /joint_states is not CDR"),
    "not a bag": (_empty_dir, [], "holds no .mcap file"),
    "rate 0": (None, ["--rate", "0"], "--rate: must be a finite number > 0"),
    "rate nan": (None, ["--rate", "nan"], "--rate: must be a finite number > 0"),
    "negative start": (None, ["--start", "-1"], "--start: must be >= 0"),
    "start past the end": (None, ["--start", "5"], "past the end"),
    "zero duration": (None, ["--duration", "0"], "--duration: must be > 0"),
    "lockstep without commands": (None, ["--topics", "joint_states", "motor_command",
                                         "--lockstep"], "cannot replay joint_states too"),
    "lockstep needs commands": (None, ["--topics", "motor_states", "--lockstep"],
                                "add it to --topics"),
    "lockstep and loop": (None, ["--topics", "motor_command", "--lockstep", "--loop"],
                          "exclude each other"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(REFUSALS))
def test_refuses_foreign_or_mismatched_bags_with_status_2(case, ref_bag, tmp_path, capsys):
    make, args, message = REFUSALS[case]
    bag = ref_bag if make is None else make(tmp_path)
    assert replay.main(["replay", str(bag), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("replay: ") and "Traceback" not in err, err


def test_refuses_a_type_hash_other_than_the_installed_one(tmp_path, monkeypatch, capsys):
    installed = msgdefs.type_hash(JS)
    fake = "RIHS01_" + "0" * 64
    with monkeypatch.context() as m:  # a bag recorded with another JointState definition
        m.setattr(msgdefs, "type_hash", lambda _type: fake)
        bag = _bag(tmp_path / "b", {"joint_states": JS}, [("joint_states", _js())])
    assert BagReader(bag).topics["/joint_states"].type_hash == fake
    assert replay.main(["replay", str(bag)]) == 2
    err = capsys.readouterr().err
    assert f"recorded with type hash {fake}, not the installed definition's {installed}" in err


def test_flexjoint_replay_subcommand(ref_bag, capsys):
    assert cli.main(["replay", str(ref_bag), "--rate", "-2"]) == 2
    assert "--rate" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for option in ("--topics", "--rate", "--loop", "--start", "--duration", "--lockstep"):
        assert option in out
