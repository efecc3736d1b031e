"""Reliability (issue 5): killed and interrupted nodes, invalid configurations, bag destinations.

- The supervisor (recorder) killed with SIGKILL mid-run leaves a bag that ``rosbags`` and
  BagReader read up to its last complete chunk; ``flexjoint bag-repair`` restores its summary
  and metadata.yaml. SIGINT / SIGTERM always finalize the bag.
- The controller killed mid-run: the arm counts the missed commands and latches its fault, the
  recorder goes on recording (the fault is in the bag's diagnostics), and a restarted
  controller plus ``reset_fault`` bring the arm back to running.
- Invalid configurations (missing / wrongly typed / out-of-range / unknown key): every node and
  ``flexjoint run`` / ``flexjoint bringup`` exit with status 2, name the key, no traceback.
- ``flexjoint run --bag`` onto an existing or unwritable destination: a clear error, files
  untouched.
- Malformed commands at full rate: the realtime arm answered at 1 kHz with a mix of valid,
  non-finite, wrongly sized, unknown / duplicated / missing names, stale and undecodable
  commands, and huge ones: each counted under its rejection reason (or saturated), nothing
  rejected ever applied, the last valid command held, the step rate that of valid commands.
- The simulator killed (SIGKILL) and restarted under the controller and the supervisor
  (realtime): both report stale states, nothing is published meanwhile, the restarted arm (its
  stamps jump forward) gets no command of the old task: a new task starts on it, recorded.
- Disk full while recording (BagWriter with a full "disk"; ``flexjoint run --bag`` and the
  supervisor on a small tmpfs, or under a file size limit where mounting is not allowed):
  a clear error, exit status 1, the bag finalized with what reached the disk (or readable and
  repairable); the arm and the controller go on without the recorder.

Each ROS test has its own domain (conftest ``ros_domain_id``) on localhost; timing only in
liveness timeouts (and in the generous bound on what a killed recorder may lose).
"""

from __future__ import annotations

import errno
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
import yaml
from bag_status import arm_statuses

from flexjoint_bag import DEFAULT_CHUNK_DURATION_NS, BagReader, repair
from flexjoint_common.arm_markers import VIEW_TOPIC_TYPES
from flexjoint_control.headless.recording import TOPIC_TYPES

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
LIVENESS = 60.0  # s: generous start-up / state-change timeouts (loaded 2-core CI)
MODULES = {
    "supervisor": "flexjoint_control.nodes.supervisor",
    "simulator": "flexjoint_sim.nodes.simulator",
    "controller": "flexjoint_control.nodes.controller",
}
TOPICS = {"/" + t.lstrip("/") for t in {**TOPIC_TYPES, **VIEW_TOPIC_TYPES}}  # the recorder's
#: a deadline budget no loaded machine exhausts, for tests that do not look at faults (a
#: faulted arm gets no more commands: the controller holds off) ...
NO_FAULT = "simulator.max_missed_commands:=1000000000"
#: ... and no reaction to a V that diverges (late commands on a loaded machine): the controller
#: would stop commanding
NO_V_LIMIT = "control.V_rise_limit:=0.0"


# -- processes -----------------------------------------------------------------------------------
class Proc:
    """One node process, its output in a log file."""

    def __init__(
        self,
        name: str,
        log_dir: Path,
        *params: str,
        config: Path = PAPER,
        preexec: Callable[[], None] | None = None,
    ) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "w")  # closed in stop / wait
        cmd = [sys.executable, "-m", MODULES[name], "--ros-args", "--params-file", str(config)]
        for p in params:
            cmd += ["-p", p]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                     preexec_fn=preexec)  # fmt: skip

    def text(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def wait(self, timeout: float = 30.0) -> int:
        rc = self.proc.wait(timeout=timeout)
        self._log.close()
        return rc

    def stop(self) -> None:
        """SIGINT, then SIGKILL if it does not end (cleanup only)."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()


def _wait_for(
    pred: Callable[[], Any],
    what: str,
    procs: list[Proc],
    timeout: float = LIVENESS,
    idle: Callable[[], Any] = lambda: time.sleep(0.05),
    detail: Callable[[], str | None] = lambda: None,
):
    """pred()'s first truthy value; fails on a dead process or after ``timeout`` seconds,
    calling ``idle()`` between tries (e.g. spinning an executor)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        for p in procs:
            if not p.alive():
                pytest.fail(f"{p.name} exited ({p.proc.returncode}) waiting for {what}:\n"
                            f"{p.text()[-3000:]}")  # fmt: skip
        idle()
    text = detail()
    if text is None:
        text = "\n".join(f"--- {p.name}\n{p.text()[-2000:]}" for p in procs)
    pytest.fail(f"timed out waiting for {what}\n{text}")


def _start_supervisor(
    tmp_path: Path, bag: Path, *params: str, preexec: Callable[[], None] | None = None
) -> Proc:
    ready = tmp_path / f"ready_{bag.name}.json"
    sup = Proc("supervisor", tmp_path, f"bag:={bag}", f"ready_file:={ready}", *params,
               preexec=preexec)  # fmt: skip
    _wait_for(ready.exists, "the supervisor's ready file", [sup])
    return sup


def _on_disk(bag: Path, topic: str) -> int:
    """Messages of ``topic`` in the complete chunks of a bag being written."""
    try:
        return BagReader(bag).topics[topic].count
    except Exception:  # not created yet, or caught in the middle of its first write
        return 0


def _rosbags_counts(bag: Path) -> tuple[dict[str, int], dict[str, int]]:
    """(messages deserialized per topic, metadata msgcount per topic) as rosbags sees the bag."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    seen: dict[str, int] = {}
    with Reader(bag) as rb:
        for conn, _, raw in rb.messages():
            typestore.deserialize_cdr(raw, conn.msgtype)
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
        meta = {c.topic: c.msgcount for c in rb.connections}
    return seen, meta


def _metadata_counts(bag: Path) -> dict[str, int]:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {
        e["topic_metadata"]["name"]: int(e["message_count"])
        for e in info["topics_with_message_count"]
    }


def _reader_counts(reader: BagReader) -> dict[str, int]:
    counts: dict[str, int] = {}
    for m in reader.messages(raw=True):
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


# -- 1. the recorder killed or interrupted ---------------------------------------------------------
def test_supervisor_sigkill_bag_readable_and_repaired(tmp_path, ros_domain_id):
    bag = tmp_path / "killed"
    # the graph of a bring-up: supervisor first (ready file), then the arm and the controller
    sup = _start_supervisor(tmp_path, bag)
    # (a loaded machine's late commands must not fault the arm: the controller would stop
    # commanding it, and this test needs commands to record)
    sim = Proc("simulator", tmp_path, "simulator.mode:=realtime",
               "simulator.diagnostics_period:=0.1", NO_FAULT)  # fmt: skip
    ctl = Proc("controller", tmp_path, NO_V_LIMIT)
    procs = [sup, sim, ctl]
    try:
        _wait_for(lambda: "origin t0" in sup.text(), "the task's origin", procs)
        _wait_for(lambda: _on_disk(bag, "/motor_command") >= 2000, "2 s of commands on disk",
                  procs)  # fmt: skip
        kill_ns = time.time_ns()
        sup.signal(signal.SIGKILL)
        assert sup.wait() == -signal.SIGKILL
        assert sim.alive() and ctl.alive()  # the others do not depend on the recorder
    finally:
        sim.stop()
        ctl.stop()
        sup.stop()
    assert "Traceback" not in sim.text() and "Traceback" not in ctl.text()

    # BagReader: incomplete, readable up to its last complete chunk
    reader = BagReader(bag)
    assert not reader.complete and reader.problem
    assert set(reader.topics) == TOPICS
    before = _reader_counts(reader)
    assert before["/joint_states"] > 0 and before["/diagnostics"] > 0
    assert before["/motor_command"] > 0 and before["/task_phase"] > 0
    js = reader.arrays("joint_states")
    # lost: at most the open chunk (<= chunk_duration of log time), generous margin for load
    assert kill_ns - int(js["log_time_ns"].max()) < DEFAULT_CHUNK_DURATION_NS + 3e9
    # (rosbags' (0.11) MCAP reader needs the summary and footer: "File end magic is invalid"
    # until the bag is repaired; metadata.yaml is already there, rewritten after each chunk)
    assert _metadata_counts(bag)["/joint_states"] > 0

    # bag-repair, through the CLI: summary + metadata.yaml rewritten, every message readable
    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_tools.cli", "bag-repair", str(bag)],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    reader = BagReader(bag)
    assert reader.complete, reader.problem
    after = _reader_counts(reader)
    assert all(after.get(t, 0) >= n for t, n in before.items()), (after, before)
    seen, meta = _rosbags_counts(bag)
    assert seen == {t: n for t, n in after.items() if n}
    assert meta == {t: after.get(t, 0) for t in TOPICS}
    assert _metadata_counts(bag) == meta
    # a second repair finds it complete and changes nothing
    report = repair(bag)
    assert report.was_complete and report.messages == sum(after.values())


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_supervisor_signal_finalizes_the_bag(tmp_path, ros_domain_id, sig):
    bag = tmp_path / "bag"
    sup = _start_supervisor(tmp_path, bag)
    sim = Proc("simulator", tmp_path, "simulator.mode:=realtime", NO_FAULT)
    ctl = Proc("controller", tmp_path, NO_V_LIMIT)
    procs = [sup, sim, ctl]
    try:
        _wait_for(lambda: "origin t0" in sup.text(), "the task's origin", procs)
        _wait_for(lambda: _on_disk(bag, "/motor_command") >= 1000, "1 s of commands on disk",
                  procs)  # fmt: skip
        sup.signal(sig)  # mid-run: the arm and the controller keep publishing
        rc = sup.wait()
    finally:
        sim.stop()
        ctl.stop()
        sup.stop()
    out = sup.text()
    assert rc == 0 and "Traceback" not in out, out[-3000:]
    reader = BagReader(bag)
    assert reader.complete, reader.problem
    counts = _reader_counts(reader)
    assert counts["/joint_states"] > 0 and counts["/motor_command"] > 0
    full = {t: counts.get(t, 0) for t in TOPICS}
    assert {t: i.count for t, i in reader.topics.items()} == full
    assert _metadata_counts(bag) == full
    seen, meta = _rosbags_counts(bag)
    assert meta == full and seen == {t: n for t, n in full.items() if n}
    summary = json.loads((bag / "supervisor.json").read_text())
    assert {"/" + t: n for t, n in summary["recorded"].items()} == full


# -- a node of this process watching the graph -----------------------------------------------------
class _Watch:
    """Its own rclpy context, node and executor; ``spin_until`` fails the test on a dead
    process or after LIVENESS seconds."""

    spin_period = 0.02

    def __init__(self, name: str, events: bool) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        executor = EventsExecutor if events else SingleThreadedExecutor
        self.executor = executor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, pred: Callable[[], Any], what: str, procs: list[Proc]) -> Any:
        return _wait_for(
            pred, what, procs, idle=lambda: self.executor.spin_once(timeout_sec=self.spin_period),
            detail=self.detail,
        )

    def detail(self) -> str | None:
        return None  # the processes' logs

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)


# -- 2. the controller killed ----------------------------------------------------------------------
class ArmWatch(_Watch):
    """The arm's diagnostics and its reset_fault service, seen from this process."""

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import Trigger

        from flexjoint_common.ros.io import status_from_diagnostics

        super().__init__("reliability_watch", events=False)
        self.arm: list[dict[str, str]] = []

        def on_diag(msg: Any) -> None:
            st = status_from_diagnostics(msg, "arm")
            if st is not None:
                self.arm.append(st)

        self.node.create_subscription(DiagnosticArray, "diagnostics", on_diag, 100)
        self.reset = self.node.create_client(Trigger, "reset_fault")
        self._trigger = Trigger

    def detail(self) -> str | None:
        return f"last arm status: {self.arm[-1:]}"

    def state(self, pred: Callable[[dict[str, str]], bool], what: str, procs: list[Proc]):
        start = len(self.arm)
        return self.spin_until(
            lambda: next((d for d in self.arm[start:] if pred(d)), None), what, procs
        )

    def call_reset(self, procs: list[Proc]) -> Any:
        self.spin_until(self.reset.service_is_ready, "reset_fault service", procs)
        future = self.reset.call_async(self._trigger.Request())
        self.spin_until(future.done, "reset_fault response", procs)
        return future.result()


def test_controller_sigkill_faults_the_arm_recorder_goes_on_reset_recovers(tmp_path, ros_domain_id):
    bag = tmp_path / "ctl_killed"
    max_missed = 50
    arm_params = ("simulator.mode:=realtime", "simulator.diagnostics_period:=0.1",
                  f"simulator.max_missed_commands:={max_missed}")  # fmt: skip
    watch = ArmWatch()
    sup = _start_supervisor(tmp_path, bag)
    sim = Proc("simulator", tmp_path, *arm_params)
    ctl = Proc("controller", tmp_path)
    ctl2: Proc | None = None
    try:
        procs = [sup, sim, ctl]
        running = watch.state(lambda d: d["state"] == "running", "arm running", procs)
        assert int(running["commands_received"]) > 0
        ctl.signal(signal.SIGKILL)
        assert ctl.wait() == -signal.SIGKILL
        procs = [sup, sim]
        fault = watch.state(lambda d: d["state"] == "fault", "arm fault", procs)
        assert "missed" in fault["fault_reason"], fault
        assert int(fault["commands_missed"]) >= max_missed
        assert int(fault["consecutive_missed"]) >= max_missed
        # the fault is latched: still fault a while later (brakes), with no controller
        latched = watch.state(lambda d: True, "another arm status", procs)
        assert latched["state"] == "fault", latched

        ctl2 = Proc("controller", tmp_path)  # a restarted controller ...
        procs = [sup, sim, ctl2]
        _wait_for(lambda: "ready: " in ctl2.text(), "the restarted controller ready", procs)
        response = watch.call_reset(procs)  # ... plus reset_fault
        assert response.success, response.message
        back = watch.state(lambda d: d["state"] in ("waiting", "running"), "arm reset", procs)
        assert back["fault_reason"] == "", back
        watch.state(lambda d: d["state"] == "running", "arm running again", procs)
        # let the recorder (which may lag behind on a loaded machine) catch up with it
        seen = len(watch.arm)
        watch.spin_until(lambda: len(watch.arm) >= seen + 20, "2 s more of arm status", procs)
        sup.signal(signal.SIGINT)
        assert sup.wait() == 0, sup.text()[-3000:]
    finally:
        for p in (sim, ctl2, ctl, sup):
            if p is not None:
                p.stop()
        watch.close()
    assert "Traceback" not in sim.text() and "Traceback" not in sup.text()

    # the recorder kept recording through the fault: the bag shows running -> fault (with its
    # reason) -> waiting/running, and samples stamped after the fault
    reader = BagReader(bag)
    assert reader.complete, reader.problem
    states = [(t, v["state"], v["fault_reason"]) for t, v in arm_statuses(reader)]
    names = [s for _, s, _ in states]
    first_fault = names.index("fault")
    assert "running" in names[:first_fault]
    assert "missed" in states[first_fault][2], states[first_fault]
    after = names[first_fault:]
    assert "running" in after, (after.count("fault"), after[-20:])
    js = reader.arrays("joint_states")["stamp_ns"]
    assert int((js > states[first_fault][0]).sum()) > 0


# -- 3. invalid configuration ----------------------------------------------------------------------
def _bad_configs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """case -> (parameter file, the key the message must name)."""
    text = PAPER.read_text()
    edits = {
        "missing": ("      stiffness: [2000.0, 2000.0]", "", "arm.stiffness"),
        "wrong_type": ("      gravity: 9.8", '      gravity: "down"', "arm.gravity"),
        "out_of_range": ("motor_inertias: [0.1, 0.1]", "motor_inertias: [-0.1, 0.1]",
                         "arm.motor_inertias"),
        "unknown": ("      gravity: 9.8", "      gravity: 9.8\n      bogus_key: 1.0",
                    "arm.bogus_key"),
    }  # fmt: skip
    out = {}
    for case, (old, new, key) in edits.items():
        assert text.count(old) == 1, old
        path = tmp_path / f"{case}.yaml"
        path.write_text(text.replace(old, new))
        out[case] = (path, key)
    return out


def _commands(cfg: Path, tmp: Path) -> dict[str, list[str]]:
    py = [sys.executable, "-m"]
    ros = ["--ros-args", "--params-file", str(cfg)]
    return {
        "simulator": [*py, MODULES["simulator"], *ros],
        "controller": [*py, MODULES["controller"], *ros],
        "supervisor": [*py, MODULES["supervisor"], *ros, "-p", f"bag:={tmp / 'sup_bag'}"],
        "run": [*py, "flexjoint_tools.cli", "run", "--config", str(cfg), "--duration", "0.1",
                "--bag", str(tmp / "run_bag")],
        "bringup": [*py, "flexjoint_tools.cli", "bringup", "--config", str(cfg),
                    "--duration", "1", "--bag", str(tmp / "bringup_bag")],
    }  # fmt: skip


def test_invalid_configuration_exits_2_naming_the_key(tmp_path, ros_domain_id):
    jobs = []
    for case, (cfg, key) in _bad_configs(tmp_path).items():
        for exe, cmd in _commands(cfg, tmp_path / case).items():
            (tmp_path / case).mkdir(exist_ok=True)
            jobs.append((case, exe, key, cmd))

    def run(job: tuple[str, str, str, list[str]]) -> tuple[str, str, str, Any]:
        case, exe, key, cmd = job
        return (
            case,
            exe,
            key,
            subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120),
        )

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(run, jobs))
    failures = []
    for case, exe, key, proc in results:
        ok = proc.returncode == 2 and key in proc.stderr and "Traceback" not in proc.stderr
        if not ok:
            failures.append(f"{exe} / {case}: exit {proc.returncode}, expected 2 naming {key}:\n"
                            f"{proc.stderr[-1500:]}")  # fmt: skip
    assert not failures, "\n".join(failures)
    for case in _bad_configs(tmp_path):  # no bag started for a configuration refused
        for name in ("sup_bag", "run_bag", "bringup_bag"):
            assert not (tmp_path / case / name / "metadata.yaml").exists(), (case, name)


# -- 4. bag destinations ------------------------------------------------------------------------
def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "flexjoint_tools.cli", "run", "--duration", "0.1", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def _snapshot(directory: Path) -> dict[str, tuple[bytes, int]]:
    return {
        str(p.relative_to(directory)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


def test_run_bag_existing_directory_is_refused_untouched(tmp_path):
    bag = tmp_path / "existing"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("precious: true\n")
    (bag / "existing_0.mcap").write_bytes(b"\x89MCAP0\r\n not really")
    (bag / "notes.txt").write_text("keep me\n")
    before = _snapshot(bag)
    proc = _run_cli("--bag", str(bag))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert str(bag) in proc.stderr and "already exists" in proc.stderr, proc.stderr
    assert _snapshot(bag) == before
    assert sorted(p.name for p in bag.iterdir()) == sorted(before)

    empty = tmp_path / "empty"  # an existing, empty directory: refused too, left empty
    empty.mkdir()
    proc = _run_cli("--bag", str(empty))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "--bag" in proc.stderr and str(empty) in proc.stderr, proc.stderr
    assert not any(empty.iterdir())


def test_run_bag_unwritable_destination_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"  # a regular file where a directory should be
    blocker.write_text("not a directory\n")
    proc = _run_cli("--bag", str(blocker / "bag"))
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and str(blocker) in proc.stderr, proc.stderr
    assert blocker.read_text() == "not a directory\n"

    if os.geteuid() == 0:  # root writes through file modes: only the case above applies
        return
    locked = tmp_path / "locked"
    locked.mkdir()
    (locked / "keep.txt").write_text("keep\n")
    locked.chmod(0o555)
    try:
        proc = _run_cli("--bag", str(locked / "bag"))
    finally:
        locked.chmod(0o755)
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and str(locked) in proc.stderr, proc.stderr
    assert sorted(p.name for p in locked.iterdir()) == ["keep.txt"]


# -- 5. malformed commands at full rate ------------------------------------------------------------
JOINTS = ("joint1", "joint2")
POISON = 123.0  # torque carried by every rejected command: visible on motor_states if applied
#: one storm cycle, one command per joint_states sample: 9 valid, 1 saturated, 8 rejected
STORM = ("valid", "nan", "valid", "inf", "valid", "short", "valid", "unknown", "valid",
         "duplicate", "valid", "stale", "huge", "valid", "missing", "valid", "garbage", "valid")
#: the gate's rejection reason for each rejected kind (CONTRACT.md "Command semantics")
STORM_REASON = {
    "nan": "non_finite", "inf": "non_finite", "short": "size_mismatch",
    "unknown": "unknown_joint", "duplicate": "duplicate_joint", "missing": "missing_joint",
    "stale": "stale_stamp", "garbage": "malformed",
}  # fmt: skip


def _storm_command(kind: str, stamp: int, j: int, limit: float) -> tuple[bytes, tuple | None]:
    """(CDR bytes, the torque the arm applies if it accepts them, or None if it must reject)."""
    from flexjoint_common.msgdefs.cdr import encode_joint_state

    def cmd(names: tuple[str, ...], effort: list[float], s: int = stamp) -> bytes:
        return encode_joint_state(s, "", names, (), (), effort)

    p = POISON
    if kind == "valid":  # small torques, distinct from one another
        U = (round(0.5 + 1e-3 * (j % 500), 6), round(-0.5 - 1e-3 * (j % 300), 6))
        return cmd(JOINTS, list(U)), U
    if kind == "huge":  # accepted, saturated to the limit (alternating sign: no net push)
        sign = 1.0 if (j // len(STORM)) % 2 else -1.0
        return cmd(JOINTS, [sign * 1e9, -sign * 1e9]), (sign * limit, -sign * limit)
    bad = {
        "nan": lambda: cmd(JOINTS, [float("nan"), p]),
        "inf": lambda: cmd(JOINTS, [p, float("-inf")]),
        "short": lambda: cmd(JOINTS, [p, p, p]),  # 2 names, 3 efforts
        "unknown": lambda: cmd(("joint1", "elbow"), [p, p]),
        "duplicate": lambda: cmd(("joint2", "joint2"), [p, p]),
        "missing": lambda: cmd(("joint2",), [p]),
        "stale": lambda: cmd(JOINTS, [p, p], stamp - 100_000_000),  # 100 ms older
        "garbage": lambda: b"\x00\x01\x00\x00" + b"\xff" * 12,  # no JointState at all
    }
    return bad[kind](), None


class StormClient:
    """Answers each joint_states sample (1 kHz) with one command: valid ones only, the STORM
    mix, or the kinds queued in ``tail`` (raw CDR both ways, cheap enough for 1 kHz)."""

    def __init__(self, limit: float) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.experimental import EventsExecutor
        from sensor_msgs.msg import JointState

        from flexjoint_common.ros.io import (
            contract_qos,
            stamp_ns_from_cdr,
            stamp_ns_of,
            status_from_diagnostics,
        )

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("reliability_storm", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.limit = limit
        self.joint: list[int] = []  # stamp of each joint_states received
        self.motor: list[bytes] = []
        self.diag: list[tuple[int, dict[str, str]]] = []  # (stamp, the arm's status)
        self.sent: dict[str, int] = dict.fromkeys(("valid", "huge", *STORM_REASON), 0)
        self.valid_U: set[tuple] = {(0.0, 0.0)}  # braked while waiting
        self.last_valid: tuple | None = None
        self.answer = ""  # "" (none) | "valid" | "storm"
        self.tail: list[str] = []  # sent first, one kind per sample
        self.j = 0
        self._stamp = stamp_ns_from_cdr
        deep = contract_qos()
        deep.depth = 10_000  # this process keeps every sample even when it lags
        qos = contract_qos()
        qos.depth = 1000  # the writer never replaces what the test sends
        self.pub = self.node.create_publisher(JointState, "motor_command", qos)
        self.node.create_subscription(JointState, "joint_states", self._on_joint, deep, raw=True)
        self.node.create_subscription(JointState, "motor_states", self.motor.append, deep,
                                      raw=True)  # fmt: skip

        def on_diag(msg: Any) -> None:
            st = status_from_diagnostics(msg, "arm")
            if st is not None:
                self.diag.append((stamp_ns_of(msg), st))

        self.node.create_subscription(DiagnosticArray, "diagnostics", on_diag, deep)

    def send(self, kind: str, stamp: int) -> None:
        data, U = _storm_command(kind, stamp, self.j, self.limit)
        self.j += 1
        if U is not None:
            self.valid_U.add(U)
            if kind == "valid":
                self.last_valid = U
        self.sent[kind] += 1
        self.pub.publish(data)

    def _on_joint(self, data: bytes) -> None:
        stamp = self._stamp(data)
        self.joint.append(stamp)
        if self.tail:
            self.send(self.tail.pop(0), stamp)
        elif self.answer == "storm":
            self.send(STORM[self.j % len(STORM)], stamp)
        elif self.answer == "valid":
            self.send("valid", stamp)

    def spin_until(self, pred: Callable[[], Any], what: str, sim: Proc) -> Any:
        end = time.monotonic() + LIVENESS
        while time.monotonic() < end:
            value = pred()
            if value:
                return value
            if not sim.alive():
                pytest.fail(f"simulator exited ({sim.proc.returncode}) waiting for {what}:\n"
                            f"{sim.text()[-3000:]}")  # fmt: skip
            self.executor.spin_once(timeout_sec=0.01)
        pytest.fail(f"timed out waiting for {what}; last arm status {self.diag[-1:]}")

    def phase(self, answer: str, seconds: float, sim: Proc) -> float:
        """Answer ``answer`` for ``seconds``; the arm's step rate meanwhile, in units of 1/h
        (steps per sample period of its own clock, from its diagnostics: 1.0 = no step lost)."""
        self.answer = answer
        i0 = len(self.diag)
        end = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() >= end, f"{seconds} s of {answer}", sim)
        self.answer = ""
        window = self.diag[i0:]
        assert len(window) >= 2, f"no diagnostics during {answer}"
        (s0, d0), (s1, d1) = window[0], window[-1]
        return (int(d1["steps"]) - int(d0["steps"])) / ((s1 - s0) / H_NS)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)


H_NS = 1_000_000  # the paper configuration's step h [ns] (checked in the test)
NS_PER_S = 1_000_000_000


def test_malformed_commands_at_full_rate_rejected_counted_rate_kept(tmp_path, ros_domain_id):
    """1 kHz of commands, half of them malformed: each one is judged as CONTRACT.md says."""
    from flexjoint_common.ros.io import joint_state_from_cdr
    from flexjoint_sim.config import load_sim_config

    cfg = load_sim_config(PAPER)
    assert round(cfg.integrator.h * 1e9) == H_NS
    limit = float(cfg.arm.torque_limit[0])
    # no deadline fault: a command this process sends late (loaded machine) counts as missed,
    # and every command must reach the gate as offered (ignored once the fault is latched)
    sim = Proc("simulator", tmp_path, "simulator.mode:=realtime",
               "simulator.diagnostics_period:=0.05",
               "simulator.max_missed_commands:=1000000000")  # fmt: skip
    c = StormClient(limit)
    try:
        c.spin_until(lambda: len(c.joint) >= 50 and c.diag, "samples and diagnostics", sim)
        c.spin_until(lambda: c.pub.get_subscription_count() > 0, "the arm's subscription", sim)
        c.send("valid", c.joint[-1])  # the first valid command: waiting -> running
        c.spin_until(lambda: c.diag[-1][1]["state"] == "running", "the arm running", sim)
        rate_before = c.phase("valid", 1.0, sim)  # a controller's load: one valid per sample
        before = c.diag[-1][1]
        n0 = len(c.joint)
        rate_storm = c.phase("storm", 3.0, sim)
        storm = c.joint[n0:]
        rate_after = c.phase("valid", 1.0, sim)
        c.phase("", 0.1, sim)  # quiet: whatever the arm still had queued is judged
        c.tail = ["valid", *STORM_REASON]  # the last valid command, then every rejected kind
        c.spin_until(lambda: not c.tail, "the last commands sent", sim)
        n_sent = sum(c.sent.values())
        n_motor = len(c.motor)
        c.spin_until(lambda: len(c.motor) >= n_motor + 100, "100 more motor samples", sim)
        d = c.diag[-1][1]
        sim.signal(signal.SIGINT)
        rc = sim.wait()
    finally:
        sim.stop()
        c.close()
    out = sim.text()
    assert rc == 0 and "Traceback" not in out, out[-3000:]
    lost = n_sent - int(d["commands_received"])
    print(f"\nstorm: {len(storm)} samples, sent {c.sent}; arm: lost {lost}, step rate "
          f"{rate_before:.3f} / storm {rate_storm:.3f} / {rate_after:.3f}, overruns "
          f"{int(d['overruns']) - int(before['overruns'])}, missed "
          f"{int(d['commands_missed']) - int(before['commands_missed'])}")  # fmt: skip

    # every command the arm received is counted: each rejected kind under its reason, the huge
    # ones saturated. (The arm's subscription is keep-last 10, as CONTRACT's QoS: if its
    # executor fell 10 commands behind on a starved machine, DDS replaced the oldest; each such
    # command is missing from every count, and shows as `lost`.)
    assert 0 <= lost <= 0.5 * n_sent, (lost, n_sent, d)
    assert c.sent["valid"] >= 1000 and min(c.sent.values()) >= 50, c.sent  # not vacuous
    expected = dict.fromkeys(STORM_REASON.values(), 0)
    for kind, reason in STORM_REASON.items():
        expected[reason] += c.sent[kind]
    counted = {r: int(d[f"rejected.{r}"]) for r in expected}
    for reason, n in expected.items():
        assert max(1, n - lost) <= counted[reason] <= n, (reason, counted, expected, lost)
    assert int(d["commands_rejected"]) == sum(counted.values())
    assert max(1, c.sent["huge"] - lost) <= int(d["commands_saturated"]) <= c.sent["huge"]
    if lost == 0:  # the usual case: exact
        assert counted == expected and int(d["commands_saturated"]) == c.sent["huge"]
    assert int(d["commands_ignored"]) == 0 and d["state"] == "running", d
    assert "Traceback" not in out and "rejected (" in out  # refusals logged (throttled)

    # nothing rejected was ever applied: every applied torque is a valid (saturated) command's;
    # the last valid one is held through the rejected ones sent after it
    efforts = [tuple(joint_state_from_cdr(m).effort) for m in c.motor]
    applied = set(efforts)
    assert applied <= c.valid_U, sorted(applied - c.valid_U)[:5]
    assert any(abs(u[0]) == limit for u in applied)  # saturated torques were applied
    assert all(u == c.last_valid for u in efforts[-50:]), efforts[-50:]

    # the arm's loop went on through the storm: strictly increasing stamps throughout. (Its step
    # rate under the storm is a timing figure, printed above and measured by
    # bench/simulator_node.py, never a pass/fail statement here.)
    assert len(storm) > 0
    assert all(b > a for a, b in itertools.pairwise(storm))


# -- 6. the simulator killed and restarted ---------------------------------------------------------
class GraphWatch(_Watch):
    """Every node's diagnostics, the commands (stamp, receive time) and the task origins."""

    spin_period = 0.01

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from flexjoint_common.ros.io import contract_qos, stamp_ns_from_cdr, task_phase_qos

        super().__init__("reliability_graph", events=True)
        self.status: list[tuple[int, str, dict[str, str]]] = []  # (receive time, name, values)
        self.commands: list[tuple[int, int]] = []  # (stamp, receive time)
        self.origins: dict[int, int] = {}  # task -> origin [ns]
        deep = contract_qos()
        deep.depth = 10_000

        def on_diag(msg: Any) -> None:
            now = time.monotonic_ns()
            for st in msg.status:
                self.status.append((now, st.name, {kv.key: kv.value for kv in st.values}))

        def on_phase(msg: Any) -> None:
            d = json.loads(msg.data)
            self.origins.setdefault(int(d["task"]), int(d["origin_ns"]))

        self.node.create_subscription(DiagnosticArray, "diagnostics", on_diag, deep)
        self.node.create_subscription(
            JointState, "motor_command",
            lambda data: self.commands.append((stamp_ns_from_cdr(data), time.monotonic_ns())),
            deep, raw=True,
        )  # fmt: skip
        self.node.create_subscription(String, "task_phase", on_phase, task_phase_qos())

    def latest(self, name: str, since: int = 0) -> dict[str, str] | None:
        for t, n, values in reversed(self.status):
            if t < since:
                return None
            if n == name:
                return values
        return None

    def seen(self, name: str, pred: Callable[[dict[str, str]], bool], since: int) -> Any:
        return next((v for t, n, v in self.status if t >= since and n == name and pred(v)), None)

    def spin_for(self, seconds: float, procs: list[Proc]) -> None:
        end = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() >= end, f"{seconds} s", procs)


def test_simulator_sigkill_and_restart_detected_nothing_unsafe_new_task(tmp_path, ros_domain_id):
    """Realtime: the arm stalled (SIGSTOP) resumes its task; killed mid-task, the controller
    and the supervisor report stale states within a few periods and publish nothing; a
    restarted arm (stamps jump forward, motors braked) is not commanded with the old task: a new
    task starts on it and the run goes on, recorded."""
    bag = tmp_path / "sim_restart"
    # (a generous deadline budget: a loaded machine's late commands must not fault the arm,
    # which this test does not look at, nor the 1 s stall, whose skipped periods count)
    arm = ("simulator.mode:=realtime", "simulator.diagnostics_period:=0.1",
           "simulator.max_missed_commands:=5000")  # fmt: skip
    w = GraphWatch()
    sup = _start_supervisor(tmp_path, bag, "diagnostics_period:=0.1")
    sim = Proc("simulator", tmp_path, *arm)
    ctl = Proc("controller", tmp_path, "diagnostics_period:=0.1")
    sim2: Proc | None = None
    procs = [sup, sim, ctl]
    try:
        w.spin_until(lambda: 1 in w.origins, "task 1", procs)
        w.spin_until(lambda: (w.latest("arm") or {}).get("state") == "running", "arm running",
                     procs)  # fmt: skip
        n = len(w.commands)
        w.spin_until(lambda: len(w.commands) >= n + 500, "0.5 s of commands", procs)
        # first a stall, not a restart: the arm frozen for 1 s (> restart_gap) resumes running
        # (its motors not braked), and the task goes on
        sim.signal(signal.SIGSTOP)
        time.sleep(1.0)
        sim.signal(signal.SIGCONT)
        n = len(w.commands)
        w.spin_until(lambda: len(w.commands) >= n + 500, "0.5 s of commands after the stall",
                     procs)  # fmt: skip
        assert sorted(w.origins) == [1] and "task goes on" in ctl.text() + sup.text()
        kill_ns, kill_t = time.time_ns(), time.monotonic_ns()  # stamps: the system clock
        sim.signal(signal.SIGKILL)
        assert sim.wait() == -signal.SIGKILL
        procs = [sup, ctl]
        stale_ctl = w.spin_until(lambda: w.seen("controller", lambda v: v["state"] == "stale",
                                                kill_t), "the controller's stale report", procs)
        stale_sup = w.spin_until(lambda: w.seen("supervisor", lambda v: v["state"] == "arm_stale",
                                                kill_t), "the supervisor's stale report", procs)
        w.spin_for(0.3, procs)  # commands in flight arrive
        n_outage = len(w.commands)
        w.spin_for(0.5, procs)
        assert len(w.commands) == n_outage  # no sample, no command: nothing during the outage

        old_last = max(s for s, _ in w.commands)  # the old arm's last sample answered
        restart_t = time.monotonic_ns()
        sim2 = Proc("simulator", tmp_path, *arm)
        procs = [sup, ctl, sim2]
        w.spin_until(lambda: 2 in w.origins, "task 2 on the restarted arm", procs)
        w.spin_until(lambda: w.seen("arm", lambda v: v["state"] == "running", restart_t),
                     "the restarted arm running", procs)  # fmt: skip
        origin2 = w.origins[2]
        w.spin_until(lambda: sum(s >= origin2 for s, _ in w.commands) >= 500,
                     "0.5 s of task 2's commands", procs)  # fmt: skip
        w.spin_until(lambda: (w.latest("controller", restart_t) or {}).get("task") == "2",
                     "the controller on task 2", procs)  # fmt: skip
        ctl_status = w.latest("controller")
        sup_status = w.spin_until(lambda: w.latest("supervisor", restart_t), "supervisor", procs)
        arm_status = w.latest("arm")
        sup.signal(signal.SIGINT)
        assert sup.wait() == 0, sup.text()[-3000:]
    finally:
        for p in (sim2, ctl, sim, sup):
            if p is not None:
                p.stop()
        w.close()
    ctl_log, sup_log = ctl.text(), sup.text()
    assert "Traceback" not in ctl_log + sup_log + (sim2.text() if sim2 else "")

    # reported: stale states (both), then the restart (stamps jumped forward: the old task ends)
    assert int(stale_ctl["stale_events"]) >= 1 and int(stale_sup["stale_events"]) >= 1
    # (the controller resets on the jump, or, if task 2's announcement overtakes the restarted
    # arm's first sample, on the new task: either way before answering a sample of the new arm)
    assert "phase replica reset" in ctl_log and "stale states" in ctl_log
    assert "restart_gap) and the arm is braked" in sup_log and "task 1 ends" in sup_log
    assert "states are stale" in sup_log
    assert int(ctl_status["resets"]) == 1 and ctl_status["state"] == "running", ctl_status
    assert int(sup_status["arm_restarts"]) == 1 and int(sup_status["tasks"]) == 2, sup_status
    assert sup_status["state"] == "recording"
    # nothing unsafe: no command answers a restarted arm's sample with the old task; the first
    # ones it gets are task 2's, from its origin (the restarted arm's samples) on
    assert origin2 > old_last > kill_ns - NS_PER_S  # (its samples ended with the kill)
    late = [s for s, _ in w.commands if old_last < s < origin2]
    assert late == [], late[:5]
    assert arm_status["state"] == "running" and arm_status["fault_reason"] == "", arm_status
    assert int(arm_status["commands_rejected"]) == 0, arm_status

    # recorded: both tasks, the stale report, every command of both arms
    reader = BagReader(bag)
    assert reader.complete, reader.problem
    tasks = {json.loads(m.msg.data)["task"] for m in reader.messages(["task_phase"])}
    assert tasks == {1, 2}
    sup_states = {
        {kv.key: kv.value for kv in st.values}["state"]
        for m in reader.messages(["diagnostics"])
        for st in m.msg.status
        if st.name == "supervisor"
    }
    assert {"recording", "arm_stale"} <= sup_states, sup_states
    cmd = reader.arrays("motor_command")["stamp_ns"]
    assert int((cmd <= old_last).sum()) > 0 and int((cmd >= origin2).sum()) > 0
    assert int(((cmd > old_last) & (cmd < origin2)).sum()) == 0
    def reported_ms(name: str, state: str) -> float:  # SIGKILL -> its status received here
        t = next(t for t, n, v in w.status if t >= kill_t and n == name and v["state"] == state)
        return (t - kill_t) / 1e6

    print(f"\nrestart: stale states reported {reported_ms('controller', 'stale'):.0f} ms "
          f"(controller), {reported_ms('supervisor', 'arm_stale'):.0f} ms (supervisor) after the "
          f"SIGKILL; task 2 origin {(origin2 - kill_ns) / 1e9:.2f} s after it")


# -- 7. disk full while recording ---------------------------------------------------------------
class _SmallDisk:
    """Stands in for a bag file's handle: its disk holds ``room`` bytes (ENOSPC past them).
    ``sticky``: once full, nothing fits any more, truncated or not (metadata.yaml included)."""

    def __init__(self, fh: Any, room: int, sticky: bool) -> None:
        self.fh, self.room, self.sticky, self.full = fh, room, sticky, False

    def check(self) -> None:
        if self.full and self.sticky:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def write(self, data: Any) -> int:
        self.check()
        left = self.room - self.fh.tell()
        if left <= 0:
            self.full = True
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.fh.write(memoryview(data)[:left])  # a partial write first, as a disk does

    def __getattr__(self, name: str) -> Any:
        return getattr(self.fh, name)


@pytest.mark.parametrize("sticky", [False, True], ids=["finalized", "left_for_repair"])
def test_bag_writer_disk_full_stops_cleanly_keeps_what_is_on_disk(tmp_path, monkeypatch, sticky):
    from flexjoint_bag import writer as bagmod
    path = tmp_path / "full"
    w = bagmod.BagWriter(path, chunk_size=4096)
    w.create_topic("/lyapunov", "std_msgs/msg/Float64")
    disk = _SmallDisk(w._file._fh, room=1 << 40, sticky=sticky)
    w._file._fh = disk
    write_yaml = bagmod._write_metadata_yaml

    def metadata_yaml(directory: Path, info: Any) -> None:
        disk.check()
        write_yaml(directory, info)

    monkeypatch.setattr(bagmod, "_write_metadata_yaml", metadata_yaml)
    payload = b"\x00\x01\x00\x00" + bytes(8)
    k = 0
    while len(w._file.chunks) < 3:  # three complete chunks on disk ...
        w.write("/lyapunov", payload, k, k)
        k += 1
    disk.room = w._file.offset + 3000  # ... then less room than a chunk (more than a summary)
    with pytest.raises(bagmod.BagError) as info:
        for _ in range(10_000):
            w.write("/lyapunov", payload, k, k)
            k += 1
    on_disk = w.on_disk["/lyapunov"]
    message = str(info.value)
    assert "No space left on device (ENOSPC)" in message and str(path) in message, message
    assert f"recording stopped with {on_disk} messages on disk" in message, message
    # lost: the chunk being written, whose last message is the one of the write that raised
    assert w.failure is not None and w.lost_messages == k + 1 - on_disk > 0
    size_at_failure = w._file.offset
    assert (path / f"{path.name}_0.mcap").stat().st_size == size_at_failure  # cut back
    with pytest.raises(bagmod.BagError, match="No space left"):  # later writes: the same
        w.write("/lyapunov", payload, k, k)

    if not sticky:
        w.close()
        assert w.finalized
        reader = BagReader(path)
        assert reader.complete, reader.problem
        assert reader.topics["/lyapunov"].count == on_disk
        assert _metadata_counts(path) == {"/lyapunov": on_disk}
        stamps = [m.log_time_ns for m in reader.messages(raw=True)]
        assert stamps == list(range(on_disk))  # every message up to the failed chunk, in order
        return
    with pytest.raises(bagmod.BagError) as info:
        w.close()
    message = str(info.value)
    assert "could not be finalized" in message and "bag-repair" in message, message
    assert not w.finalized
    assert (path / f"{path.name}_0.mcap").stat().st_size == size_at_failure
    reader = BagReader(path)  # incomplete, every complete chunk readable
    assert not reader.complete
    assert sum(1 for _ in reader.messages(raw=True)) == on_disk
    disk.full = False  # once there is space again
    report = repair(path)
    assert report.messages == on_disk and report.salvaged == 0
    assert BagReader(path).complete
    assert _metadata_counts(path) == {"/lyapunov": on_disk}


def _limit_file_size(limit: int) -> Callable[[], None]:
    """preexec_fn: files this process writes cannot grow past ``limit`` bytes (EFBIG; Python
    ignores SIGXFSZ)."""
    import resource

    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


def _mount_tmpfs(directory: Path, size: str) -> bool:
    """A tmpfs of ``size`` at ``directory`` (a really full disk); False where not allowed."""
    directory.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)],
                          capture_output=True, text=True)  # fmt: skip
    return proc.returncode == 0


def _umount(directory: Path) -> None:
    subprocess.run(["umount", "-l", str(directory)], capture_output=True)


def _check_bag_after_failure(bag: Path, output: str, tmp_path: Path) -> dict[str, int]:
    """The bag holds what reached the disk: finalized, or else readable and repairable (a copy
    off the full disk). Returns its messages per topic."""
    import shutil

    reader = BagReader(bag)
    if "finalized with what reached the disk" in output:
        assert reader.complete, reader.problem
        counts = {t: i.count for t, i in reader.topics.items()}
        assert _metadata_counts(bag) == counts
        seen, meta = _rosbags_counts(bag)
        assert meta == counts and seen == {t: n for t, n in counts.items() if n}
    else:  # not even the summary fitted: readable up to its last complete chunk
        assert "bag-repair" in output and not reader.complete, output[-2000:]
        copy = tmp_path / "copy" / bag.name
        shutil.copytree(bag, copy)
        before = _reader_counts(BagReader(copy))
        assert repair(copy).messages == sum(before.values())
        counts = {t: i.count for t, i in BagReader(copy).topics.items()}
        assert {t: n for t, n in counts.items() if n} == before
    assert counts["/joint_states"] > 0
    return counts


@pytest.mark.parametrize("disk", ["tmpfs", "file_size_limit"])
def test_run_bag_disk_full_exits_1_bag_kept(tmp_path, disk):
    full = tmp_path / "disk"
    preexec = None
    if disk == "tmpfs":
        if not _mount_tmpfs(full, "1m"):
            pytest.skip("cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN)")
        errname = "No space left on device (ENOSPC)"
    else:
        full.mkdir()
        preexec = _limit_file_size(1_000_000)
        errname = "File too large (EFBIG)"
    bag = full / "bag"
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "flexjoint_tools.cli", "run", "--duration", "5", "--quiet",
             "--bag", str(bag)],
            cwd=ROOT, capture_output=True, text=True, timeout=120, preexec_fn=preexec,
        )  # fmt: skip
        err = proc.stderr
        assert proc.returncode == 1, proc.stdout + err
        assert "Traceback" not in err and "recording failed" in err and errname in err, err
        assert str(bag) in err and "the run is stopped" in err, err
        counts = _check_bag_after_failure(bag, err, tmp_path)
    finally:
        if disk == "tmpfs":
            _umount(full)
    n = sum(counts.values())
    assert counts["/motor_command"] > 0 and counts["/task_phase"] > 0
    assert f": {n} messages, up to t = " in err, err
    assert n < 5 * 1000 * 9  # stopped early: far from the 5 s the run asked for


def test_supervisor_disk_full_exits_1_bag_kept_arm_goes_on(tmp_path, ros_domain_id):
    full = tmp_path / "disk"
    preexec = None
    if _mount_tmpfs(full, "1500k"):  # a really full disk where it can be had ...
        errname = "No space left on device (ENOSPC)"
    else:  # ... else a file size limit on the supervisor
        preexec = _limit_file_size(1_500_000)
        errname = "File too large (EFBIG)"
    bag = full / "bag"
    try:
        sup = _start_supervisor(tmp_path, bag, preexec=preexec)
        sim = Proc("simulator", tmp_path, "simulator.mode:=realtime",
                   "simulator.max_missed_commands:=1000")  # fmt: skip
        ctl = Proc("controller", tmp_path)
        try:
            _wait_for(lambda: not sup.alive(), "the supervisor to stop on the full disk",
                      [sim, ctl])  # fmt: skip
            rc = sup.wait()
            assert sim.alive() and ctl.alive()  # the arm and the controller go on without it
        finally:
            sim.stop()
            ctl.stop()
            sup.stop()
        out = sup.text()
        assert rc == 1, out[-3000:]
        assert "Traceback" not in out and "recording stopped" in out and errname in out, out
        assert "exits with status 1" in out and "recording failed" in out, out[-3000:]
        counts = _check_bag_after_failure(bag, out, tmp_path)
        summary_file = bag / "supervisor.json"
        if summary_file.exists():  # written when there was room for it
            summary = json.loads(summary_file.read_text())
            assert errname in summary["recording_error"] and summary["complete"] is False
            assert {"/" + t: n for t, n in summary["on_disk"].items()} == counts
    finally:
        if preexec is None:
            _umount(full)
    assert "Traceback" not in sim.text() + ctl.text()
