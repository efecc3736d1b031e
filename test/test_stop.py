"""Stopping, whatever the state: ``flexjoint bringup`` and the recorder, as real processes.

What is asserted: SIGTERM to ``flexjoint bringup`` while the task runs ends it with status 143,
every node it started is gone when it returns and the bag is finalized (MCAP magic at the end,
readable by BagReader); an arm that never publishes ends the run with the start-timeout status
(5); a node killed during the run gives the node-died status (4), and the others are stopped;
an arm fault during the run (the controller stalled) gives status 3.
The recorder, its subscriptions losing messages under a flood (best effort, the recorder
stopped and continued so that its shared-memory ports overflow: the conditions of the
rmw_fastrtps message-lost deadlock), ends on SIGTERM with a finalized bag and has counted the
losses. Stop times are printed (figures on a loaded machine are noisy; not asserted).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from flexjoint_bag import BagReader
from flexjoint_bag.mcap import MAGIC

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
EXIT_TIMEOUT = 60.0  # s: liveness only


def _bringup(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, list[str], dict[str, int]]:
    """``flexjoint bringup ARGS`` started, once its controller is: (process, output lines so
    far, pid of each node)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_tools.cli", "bringup", "--bag", str(tmp_path / "b"),
         "--priority", "0", *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: list[str] = []
    _wait_for_line(proc, r"controller started", lines)
    return proc, lines, _pids(lines)


def _ended(proc: subprocess.Popen, lines: list[str], pids: dict[str, int], status: int) -> str:
    """Bring-up's whole output, once it exited with ``status`` and every node it started is
    gone."""
    out, _ = proc.communicate(timeout=EXIT_TIMEOUT)
    out = "".join(lines) + out
    assert proc.returncode == status, out
    assert all(_gone(p) for p in pids.values()), (pids, out)
    assert "Traceback" not in out, out
    return out


def _wait_for_line(proc: subprocess.Popen, pattern: str, lines: list[str]) -> re.Match:
    """Read the output until a line matches ``pattern`` (kept in ``lines``)."""
    deadline = time.monotonic() + EXIT_TIMEOUT
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no line matching {pattern!r}:\n{''.join(lines)}")


def _wait_for_origin(tmp_path: Path) -> None:
    """Until the supervisor has chosen the task's origin (its log says so)."""
    log = tmp_path / "b.log" / "supervisor.log"
    deadline = time.monotonic() + EXIT_TIMEOUT
    while "origin t0" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)


def _pids(lines: list[str]) -> dict[str, int]:
    return {m[1]: int(m[2]) for line in lines
            if (m := re.match(r"(\w+) (?:ready|started) \(pid (\d+)", line))}  # fmt: skip


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _finalized(bag: Path) -> BagReader:
    (mcap,) = bag.glob("*.mcap")
    assert mcap.read_bytes()[-len(MAGIC):] == MAGIC, "the MCAP file has no footer"
    reader = BagReader(bag)
    assert reader.complete, reader.problem
    return reader


def test_sigterm_to_a_running_bringup_stops_every_node_and_finalizes_the_bag(
    tmp_path, ros_domain_id
):
    # the stop path is under test, not this machine's timing: a stall of the (normal-priority)
    # arm does not latch its deadline fault here (a fault now ends the run: end_on_fault)
    proc, lines, pids = _bringup(tmp_path, "--mode", "realtime", "--duration", "30",
                                 "--set", "simulator.max_missed_commands=1000000000")
    assert set(pids) == {"supervisor", "simulator", "controller"}, lines
    _wait_for_origin(tmp_path)
    time.sleep(0.5)  # running: commands flow
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out = _ended(proc, lines, pids, 143)
    print(f"\nSIGTERM while running: bring-up returned after {time.monotonic() - t0:.2f} s")
    assert "status: stopped by SIGTERM" in out, out
    reader = _finalized(tmp_path / "b")
    assert reader.topics["/motor_command"].count > 0
    summary = json.loads((tmp_path / "b" / "supervisor.json").read_text())
    assert summary["complete"] and summary["origin_ns"] is not None


def test_an_arm_that_never_publishes_is_a_start_timeout(tmp_path, ros_domain_id):
    proc, lines, pids = _bringup(tmp_path, "--arm", "external", "--start-timeout", "2",
                                 "--duration", "5")  # fmt: skip
    out = _ended(proc, lines, pids, 5)
    assert "start timeout" in out and "the arm never published" in out, out
    _finalized(tmp_path / "b")


def test_an_arm_whose_qos_never_matches_is_a_start_timeout_that_says_so(tmp_path, ros_domain_id):
    """A driver publishing best-effort against the reliable graph (the sensor-data profile of
    much hardware): the recorder names the endpoints, bring-up's message points to them."""
    arm = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_sim.nodes.simulator", "--ros-args", "--params-file",
         str(PAPER), "-p", "qos_reliability:=best_effort"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        proc, lines, pids = _bringup(tmp_path, "--arm", "external", "--start-timeout", "4",
                                     "--duration", "5")  # fmt: skip
        out = _ended(proc, lines, pids, 5)
    finally:
        arm.send_signal(signal.SIGINT)
        arm.wait(timeout=EXIT_TIMEOUT)
    assert "the QoS of its topics never matches the recorder's" in out, out
    log = (tmp_path / "b.log" / "supervisor.log").read_text()
    assert "/joint_states: the publisher of /simulator never matches" in log, log
    assert "reliability best_effort offered, reliable requested" in log, log
    _finalized(tmp_path / "b")


def test_a_node_killed_during_the_run_is_reported_and_the_others_stopped(
    tmp_path, ros_domain_id
):
    proc, lines, pids = _bringup(tmp_path, "--arm", "external", "--duration", "5")
    time.sleep(1.0)
    os.kill(pids["controller"], signal.SIGKILL)
    out = _ended(proc, lines, pids, 4)
    assert "controller exited (-9) during the run" in out, out
    _finalized(tmp_path / "b")


def test_an_arm_fault_during_the_run_is_a_failed_run(tmp_path, ros_domain_id):
    """The controller stalls (SIGSTOP) for more than max_missed_commands periods: the arm
    latches its fault; the run goes on to its duration and bring-up exits with status 3."""
    proc, lines, pids = _bringup(tmp_path, "--mode", "realtime", "--duration", "2")
    _wait_for_origin(tmp_path)
    os.kill(pids["controller"], signal.SIGSTOP)
    time.sleep(0.3)  # 300 missed command deadlines
    os.kill(pids["controller"], signal.SIGCONT)
    out = _ended(proc, lines, pids, 3)
    assert "the arm latched a fault during the run" in out, out
    summary = json.loads((tmp_path / "b" / "supervisor.json").read_text())
    assert summary["complete"] and summary["counters"]["arm_faults"] >= 1, summary["counters"]


_FLOOD = """
import signal, sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from sensor_msgs.msg import JointState
rclpy.init()
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
node = rclpy.create_node("flood")
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                 reliability=ReliabilityPolicy.BEST_EFFORT)
pub = node.create_publisher(JointState, "joint_states", qos)
msg = JointState(name=["j1", "j2"], position=[0.0, 0.0], velocity=[0.0, 0.0],
                 effort=[0.0, 0.0])
import time
while pub.get_subscription_count() == 0:  # the recorder matched: every sample can reach it
    time.sleep(0.01)
print("flooding", flush=True)
k = 0
while True:
    k += 1
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k, 1000)
    pub.publish(msg)
"""


def test_the_recorder_stops_on_sigterm_after_message_lost_events_under_load(
    tmp_path, ros_domain_id
):
    ready = tmp_path / "ready.json"
    sup = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_control.nodes.supervisor", "--ros-args",
         "--params-file", str(PAPER), "-p", f"bag:={tmp_path / 'b'}", "-p", f"ready_file:={ready}",
         "-p", "qos_reliability:=best_effort", "-p", "recorder_depth:=1"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    flood = None
    try:
        deadline = time.monotonic() + EXIT_TIMEOUT
        while not ready.exists() and sup.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists(), sup.stdout.read() if sup.poll() is not None else "not ready"
        flood = subprocess.Popen([sys.executable, "-c", _FLOOD], stdout=subprocess.PIPE,
                                 text=True)  # fmt: skip
        assert flood.stdout.readline().strip() == "flooding"
        time.sleep(0.5)
        for _ in range(8):  # the recorder stalls: its ports overflow, samples are lost
            sup.send_signal(signal.SIGSTOP)
            time.sleep(0.1)
            sup.send_signal(signal.SIGCONT)
            time.sleep(0.1)
        t0 = time.monotonic()
        sup.send_signal(signal.SIGTERM)  # while the flood and its losses go on
        out, _ = sup.communicate(timeout=EXIT_TIMEOUT)
        print(f"\nrecorder under message loss: exit {time.monotonic() - t0:.2f} s after SIGTERM")
    finally:
        if sup.poll() is None:
            sup.kill()
            sup.wait()
        if flood is not None:
            flood.terminate()
            flood.wait(timeout=EXIT_TIMEOUT)
    assert sup.returncode == 0 and "Traceback" not in out, out
    reader = _finalized(tmp_path / "b")
    summary = json.loads((tmp_path / "b" / "supervisor.json").read_text())
    assert summary["recorded"]["joint_states"] == reader.topics["/joint_states"].count > 0
    lost = sum(summary["lost_before_origin"].values()) + sum(summary["lost"].values())
    print(f"recorded {summary['recorded']['joint_states']} joint_states, {lost} reported lost")
    assert lost > 0, summary  # the message-lost events happened and were counted
