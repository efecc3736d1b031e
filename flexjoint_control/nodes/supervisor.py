"""Supervisor node ``supervisor``: the task-phase logic of the run and its recorder.

Operating manual (parameters, topics, states, logs): ``docs/NODES.md``, section ``supervisor``.
"""

from __future__ import annotations

import gc
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

import flexjoint_bag as bagmod
from flexjoint_common import contract
from flexjoint_common.arm_markers import ARM_MARKERS, ROBOT_DESCRIPTION, VIEW_TOPIC_TYPES
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.ros.events import EventPoller, sub_events
from flexjoint_common.ros.io import (
    DiagnosticsMessage,
    JointStateFields,
    contract_qos,
    point_cdr,
    sample_from_fields,
    stamp_ns_from_cdr,
    task_phase_cdr,
    task_phase_qos,
)
from flexjoint_common.ros.qos_match import MismatchReport
from flexjoint_common.ros.signals import STOP
from flexjoint_common.ros.throttled_log import ThrottledLog
from flexjoint_common.schema import ConfigError
from flexjoint_control.law.controllers import LAWS
from flexjoint_control.nodes.common import (
    EXECUTORS,
    NS,
    NodeParam,
    SampleAssembler,
    boolean,
    choice,
    common_params,
    configure,
    integer,
    node_main,
    number,
    phase_message,
    run_node,
    string,
)
from flexjoint_control.task.phase_machine import PhaseMachine
from flexjoint_control.task.phase_sync import snapshot
from flexjoint_control.task.plan import TaskPlan

__all__ = ["NODE_NAME", "SupervisorNode", "main"]

NODE_NAME = "supervisor"
SUMMARY_FILE = "supervisor.json"
CONTROLLER_STATUS = "controller"  # the controller's DiagnosticStatus name
_MSG_TYPES: dict[str, type] = {
    "sensor_msgs/msg/JointState": JointState,
    "geometry_msgs/msg/WrenchStamped": WrenchStamped,
    "rosgraph_msgs/msg/Clock": Clock,
    "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
    "std_msgs/msg/Float64": Float64,
    "geometry_msgs/msg/PointStamped": PointStamped,
    "std_msgs/msg/String": String,
    "visualization_msgs/msg/MarkerArray": MarkerArray,
}
_RECORDED = {**contract.TOPIC_TYPES, **VIEW_TOPIC_TYPES}
_MARKER_ARRAY = VIEW_TOPIC_TYPES[ARM_MARKERS]
_LATCHED = (contract.TASK_PHASE, ROBOT_DESCRIPTION)  # transient local, keep-last 1
_STAMPED = frozenset(
    {
        "sensor_msgs/msg/JointState",
        "geometry_msgs/msg/WrenchStamped",
        "geometry_msgs/msg/PointStamped",
        "diagnostic_msgs/msg/DiagnosticArray",
    }
)
_STATE_SLOTS = {contract.JOINT_STATES: 0, contract.MOTOR_STATES: 1, contract.CONSTRAINT_STATES: 2}
_OWN = (contract.EE_REFERENCE, contract.EE_NOMINAL, contract.TASK_PHASE)
_CLOCKS = ("auto", "system", "sim")
#: ns between two polls of the message-lost events (a poll of the 11 costs ~0.3 ms on the
#: loaded 2-core dev VM: 0.3 % of a core at this period)
_LOST_POLL_NS = 100_000_000


def _params() -> list[NodeParam]:
    return [
        *common_params(),
        NodeParam("bag", "", "bag directory (default runs/bringup_<time>)", string("bag")),
        NodeParam("duration", 0.0, "task time to run after the origin, 0: unlimited [s]",
                  number("duration", ge=0.0)),
        NodeParam("clock", "auto", "log-time base: auto | system | sim", choice("clock", _CLOCKS)),
        NodeParam("wait_for_controller", True, "choose the origin once a controller is present",
                  boolean("wait_for_controller")),
        NodeParam("ready_file", "", "file written once recording", string("ready_file")),
        NodeParam("executor", "events", "events | single", choice("executor", EXECUTORS)),
        NodeParam("diagnostics_period", 1.0, "period of the supervisor's diagnostics [s]",
                  number("diagnostics_period", gt=0.0)),
        NodeParam("recorder_depth", 1000, "keep-last depth of the recorder's subscriptions",
                  integer("recorder_depth", ge=1)),
        NodeParam("drain_timeout", 0.5, "wait for the run's last messages at most [s]",
                  number("drain_timeout", ge=0.0)),
        NodeParam("stale_timeout", 0.1, "no arm sample for this long while recording: stale [s]",
                  number("stale_timeout", gt=0.0)),
        NodeParam("restart_gap", 0.5, "samples stamped further apart start a new task [s]",
                  number("restart_gap", gt=0.0)),
        NodeParam("bag_compression", "none", "chunk compression of the bag: none | zstd",
                  choice("bag_compression", ("none", "zstd"))),
        NodeParam("max_bag_size", 0, "split the bag into files of this size, 0: one file [B]",
                  integer("max_bag_size", ge=0)),
        NodeParam("max_bag_duration", 0.0, "split the bag into files of this span, 0: one [s]",
                  number("max_bag_duration", ge=0.0)),
        NodeParam("auto_reset", 0, "arm faults this node resets itself (reset_fault), at most",
                  integer("auto_reset", ge=0)),
        NodeParam("auto_reset_delay", 0.5, "time in fault before an automatic reset [s]",
                  number("auto_reset_delay", ge=0.0)),
        NodeParam("end_on_fault", False, "an arm fault that no automatic reset is left for ends "
                  "the run (as the duration would) instead of waiting for an operator's reset",
                  boolean("end_on_fault")),
    ]  # fmt: skip


def _default_bag() -> Path:
    return Path("runs") / f"bringup_{time.strftime('%Y%m%d_%H%M%S')}"


class SupervisorNode(Node):
    """Recorder of every contract topic + PhaseMachine -> task_phase, ee_reference, ee_nominal.

    Construction validates the configuration (ConfigError) and opens the bag; :meth:`run`
    spins until the duration is reached or the context shuts down; :meth:`close` finalizes.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        self._tlog = ThrottledLog(self.get_logger())  # error paths (throttled_log)
        self.config, self.settings, raw_params = configure(self, NODE_NAME, _params())
        cc = self.config
        s = self.settings
        model = build_model(cc.arm)
        constraints = HalfPlaneSet.from_params(cc.constraints)
        self.law = LAWS[cc.control.law](model, constraints, cc.control)
        self.plan = TaskPlan.from_config(cc, model)
        self._joint_list = list(cc.arm.joints)
        self._constraint_list = list(cc.constraints.names)
        clock = s["clock"]
        if clock == "auto":
            mode = (raw_params.get("simulator") or {}).get("mode")
            clock = "sim" if mode == "lockstep" else "system"
        self.clock_kind = clock
        self._sim_now = 0
        self.duration_ns = round(s["duration"] * NS)

        self.bag_path = Path(s["bag"]) if s["bag"] else _default_bag()
        custom = {
            "flexjoint.contract_version": str(contract.CONTRACT_VERSION),
            "flexjoint.config": yaml.safe_dump({"/**": {"ros__parameters": raw_params}},
                                               sort_keys=False),
            "flexjoint.recorder": NODE_NAME,
            "flexjoint.log_clock": clock,
        }  # fmt: skip
        STOP.defer()  # the bag exists from here on: a stop must reach close() (ros.signals)
        try:
            self.writer = bagmod.BagWriter(
                self.bag_path, custom_data=custom,
                compression="" if s["bag_compression"] == "none" else s["bag_compression"],
                max_bag_size=s["max_bag_size"],
                max_bag_duration_ns=round(s["max_bag_duration"] * NS),
            )  # fmt: skip
        except bagmod.BagError as exc:
            raise ConfigError("bag", str(exc)) from None
        self.bag_path = self.writer.path
        reliability = s[contract.QOS_RELIABILITY_PARAM]
        for topic, type_name in _RECORDED.items():
            qos = bagmod.offered_qos(contract.TASK_PHASE if topic in _LATCHED else topic,
                                      reliability)  # fmt: skip
            self.writer.create_topic(topic, type_name, qos=qos)

        self._assembler = SampleAssembler()
        self._machine: PhaseMachine | None = None
        self._origin_ns: int | None = None
        self._ended_origin_ns: int | None = None  # the origin of the last task that ended
        self._task = 0
        self._latest: tuple[JointStateFields, ...] | None = None
        self._last_stamp = -1
        self._end_stamp: int | None = None
        self._drain_deadline = 0
        self._finished = False
        self.recorded = dict.fromkeys(_RECORDED, 0)
        self.skipped_after_end = dict.fromkeys(_RECORDED, 0)
        # the middleware's message-lost events, and those before the task started
        self.lost = dict.fromkeys(_RECORDED, 0)
        self.lost_before_origin = dict.fromkeys(_RECORDED, 0)
        self.published = dict.fromkeys(_OWN, 0)
        self.counters = dict.fromkeys(
            ("samples", "samples_processed", "malformed", "bad_samples", "core_errors",
             "tasks", "write_errors", "stale_events", "arm_restarts", "arm_faults",
             "auto_resets"), 0,
        )  # fmt: skip
        self._last_fields: tuple[JointStateFields, ...] | None = None  # latest complete sample
        self._arm_state = ""  # the arm's latest diagnostics state ("" before any)
        self._arm_stamp = -1  # ... and that message's stamp
        self._jump_at: int | None = None  # a braked jump ended it: fault or restart, as the
        #                                   arm's next status (stamped >= this) tells
        self._fault_wall = 0  # perf_counter_ns when the arm's fault was first seen
        self._reset_pending = False
        self._past_cycles: list[tuple[int, Any]] = []  # (task, CycleRecord) of ended tasks
        self._stale_ns = round(s["stale_timeout"] * NS)
        self._restart_gap_ns = round(s["restart_gap"] * NS)
        self._last_sample_wall = 0  # perf_counter_ns of the latest complete sample
        self._stale = False
        self.transitions: list[dict[str, Any]] = []
        self.last_status: dict[str, dict[str, str]] = {}
        self.exit_status = 0  # 1 once the bag could not be written (node_main returns it)
        self._last_cmd_stamp = -1

        qos = contract_qos(reliability)
        self._pub_ref = self.create_publisher(PointStamped, contract.EE_REFERENCE, qos)
        self._pub_nom = self.create_publisher(PointStamped, contract.EE_NOMINAL, qos)
        self._pub_phase = self.create_publisher(String, contract.TASK_PHASE, task_phase_qos())
        self._pub_diag = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, qos)
        self._diag_msg = DiagnosticsMessage(name=NODE_NAME, hardware_id="flexjoint_control")
        self._reset_client = (
            self.create_client(Trigger, contract.RESET_FAULT) if s["auto_reset"] else None
        )
        depth = s["recorder_depth"]
        self._subs: dict[str, Any] = {}
        arm_qos = []
        for topic, type_name in _RECORDED.items():
            if topic in _LATCHED:
                rqos = task_phase_qos()
                rqos.depth = depth
            else:
                rqos = QoSProfile(
                    history=qos.history, depth=depth, reliability=qos.reliability,
                    durability=qos.durability,
                )  # fmt: skip
            self._subs[topic] = self.create_subscription(
                _MSG_TYPES[type_name], topic, self._recorder(topic, type_name), rqos, raw=True,
                event_callbacks=sub_events(message_lost=self._lost_cb(topic)),
            )
            if topic in contract.ARM_TOPICS:
                arm_qos.append((topic, rqos, False))
        # an arm whose QoS never matches the recorder's stays silent: say which (ros.qos_match)
        self._qos_report = MismatchReport(arm_qos, self.get_logger().warn)
        # message-lost events polled in _tick, never armed in the events executor (ros.events)
        self._lost_events = EventPoller(self, self._subs.values())
        self._next_lost_poll = 0
        self._diag_period_ns = round(s["diagnostics_period"] * NS)
        self._next_diag = 0
        duration = f"{s['duration']:g} s" if self.duration_ns else "unlimited"
        self.get_logger().info(
            f"ready: recording {len(_RECORDED)} topics to {self.bag_path} "
            f"(log time: {clock}); "
            f"duration {duration}"
        )
        if s["ready_file"]:
            tmp = Path(s["ready_file"] + ".tmp")
            tmp.write_text(json.dumps({"bag": str(self.bag_path), "pid": os.getpid()}))
            os.replace(tmp, s["ready_file"])

    # -- recording (executor thread) ----------------------------------------------------------
    def _now(self) -> int:
        return self._sim_now if self.clock_kind == "sim" else time.time_ns()

    def _recorder(self, topic: str, type_name: str) -> Callable[[bytes], None]:
        write = self.writer.write
        recorded = self.recorded
        stamped = type_name in _STAMPED
        markers = type_name == _MARKER_ARRAY  # stamped by its first marker's header
        slot = _STATE_SLOTS.get(topic)
        is_clock = topic == contract.CLOCK
        after = self._after_end
        sim = self.clock_kind == "sim"

        def callback(data: bytes) -> None:
            stamp = -1  # header stamp (clock: its time), -1 for types without one
            if is_clock or stamped or markers:
                try:
                    stamp = stamp_ns_from_cdr(data[:4] + data[8:] if markers else data)
                except ValueError:
                    stamp = -1
                if is_clock and sim and stamp > self._sim_now:
                    self._sim_now = stamp
            log = self._sim_now if sim else time.time_ns()
            pub = stamp if (stamped or markers) and stamp >= 0 else log
            if self._end_stamp is not None and after(topic, stamp):
                self.skipped_after_end[topic] += 1
                return
            try:
                write(topic, data, log, pub)
            except bagmod.BagError as exc:
                self.counters["write_errors"] += 1
                if self.writer.failure is not None:  # disk full, I/O error: recording stopped
                    self._recording_failed()
                else:
                    self._tlog("error", "bag_write", f"bag write failed: {exc}")
                return
            recorded[topic] += 1
            if slot is not None:
                self._on_state(slot, data)
            elif topic == contract.MOTOR_COMMAND:
                self._last_cmd_stamp = max(self._last_cmd_stamp, stamp)
            elif topic == contract.DIAGNOSTICS:
                self._on_diagnostics(data)

        return callback

    def _recording_failed(self) -> None:
        """The bag cannot be written any more: say so once; the node stops (exit status 1) and
        :meth:`close` finalizes the bag with what is on disk."""
        if self.exit_status:
            return
        self.exit_status = 1
        self.get_logger().error(
            f"{self.writer.failure}. The supervisor finalizes the bag with "
            "what is on disk and exits with status 1 (the arm and the controller are not "
            "stopped by it)"
        )

    def _lost_cb(self, topic: str) -> Callable[[Any], None]:
        def callback(status: Any) -> None:
            n = int(status.total_count_change)
            if self._origin_ns is None:  # e.g. while a writer and the recorder match
                self.lost_before_origin[topic] += n
                self._tlog(
                    "warn", "lost_before_task",
                    f"{topic}: {n} message(s) lost by the middleware before the task started"
                )
                return
            self.lost[topic] += n
            self._tlog(
                "error", "lost",
                f"{topic}: {n} message(s) lost by the middleware before the recorder got them "
                f"({self.lost[topic]} in all)"
            )

        return callback

    def _after_end(self, topic: str, stamp: int) -> bool:
        """Messages past the end of the run are not written."""
        if self._finished:
            return True
        if topic == contract.LYAPUNOV:  # no stamp: it pairs with the recorded commands
            return self.recorded[topic] >= self.recorded[contract.MOTOR_COMMAND]
        if topic == contract.TASK_PHASE or stamp < 0:
            return False
        return stamp > self._end_stamp

    def _on_diagnostics(self, data: bytes) -> None:
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception:
            return
        for st in msg.status:  # the arm's under "arm", whichever of its names it uses
            key = contract.status_key(st.name)
            values = {kv.key: kv.value for kv in st.values}
            if (key == contract.ARM_DIAGNOSTIC_NAME and values.get("state") == contract.FAULT
                    and self.last_status.get(key, {}).get("state") != contract.FAULT):
                self.counters["arm_faults"] += 1  # bring-up's exit status says so
            self.last_status[key] = values
            if key == contract.ARM_DIAGNOSTIC_NAME:
                self._on_arm_status(values, msg.header.stamp.sec * NS + msg.header.stamp.nanosec)

    def _on_arm_status(self, values: dict[str, str], stamp: int) -> None:
        """The arm's state: a fault ends the running task (a new one starts once the arm is
        reset); after a braked stamp jump, the arm's next status says fault or restart."""
        state = values.get("state", "")
        if state == contract.FAULT and self._arm_state != contract.FAULT:
            self._fault_wall = time.perf_counter_ns()
        self._arm_state, self._arm_stamp = state, stamp
        if self._jump_at is not None and stamp >= self._jump_at:
            self._jump_at = None
            if state == contract.FAULT:
                self.get_logger().warn(
                    f"the stamp jump was an arm fault ({values.get('fault_reason', '')}), not a "
                    f"restart: task {self._task + 1} starts once the arm is reset"
                )
            else:
                self.counters["arm_restarts"] += 1
                self.get_logger().warn(f"the arm restarted ({state}): a new task starts")
            self._next_diag = 0
        elif state == contract.FAULT and self._origin_ns is not None and self._end_stamp is None:
            self._end_task(f"arm fault: {values.get('fault_reason', '')}")
            if (self.settings["end_on_fault"]
                    and self.counters["auto_resets"] >= self.settings["auto_reset"]):
                self._end_stamp = max(self._last_stamp, 0)  # the run ends here: drain, finalize
                self._drain_deadline = time.perf_counter_ns() + round(
                    self.settings["drain_timeout"] * NS
                )
                self.get_logger().warn("end_on_fault: no automatic reset left, the run ends")

    # -- the task -----------------------------------------------------------------------------
    def _on_state(self, slot: int, data: bytes) -> None:
        try:
            fields = self._assembler.offer(slot, data)
        except ValueError as exc:
            self.counters["malformed"] += 1
            self._tlog("warn", "undecodable", f"undecodable state message: {exc}")
            return
        if fields is None:
            return
        self.counters["samples"] += 1
        now = time.perf_counter_ns()
        if self._stale:
            self._stale = False
            self._next_diag = 0  # the change is reported at once
            self._tlog(
                "info", "resumed",
                f"arm states resumed after {(now - self._last_sample_wall) / 1e6:.1f} ms"
            )
        self._last_sample_wall = now
        stamp = fields[0].stamp_ns
        if stamp <= self._last_stamp:
            if stamp == self._last_stamp:
                return  # re-published (lockstep, the arm waiting): recorded, not processed
            self.counters["arm_restarts"] += 1
            self._end_task(f"sample stamps went backwards ({stamp} ns after "
                           f"{self._last_stamp} ns): the arm restarted")  # fmt: skip
        elif (
            self._origin_ns is not None
            and self._end_stamp is None
            and stamp - self._last_stamp > self._restart_gap_ns
        ):  # realtime stamps are the system clock: a restarted arm's jump forward ...
            jump = f"sample stamps jumped {(stamp - self._last_stamp) / 1e6:.0f} ms forward"
            if not fields[1].effort.any():  # ... onto a braked arm (motor effort 0): waiting
                # (restarted, or faulted by the stall: the arm's next status tells which)
                self._jump_at = stamp
                self._end_task(f"{jump} (> restart_gap) and the arm is braked: it restarted "
                               "or faulted")  # fmt: skip
            else:  # still commanded: the arm or this node stalled, samples are missing
                self._tlog(
                    "warn", "stall",
                    f"{jump}, the arm still running: the arm or this node "
                    "stalled; the task goes on"
                )
        self._last_stamp = stamp
        self._last_fields = fields
        if self._origin_ns is None:
            if self._latest is None:
                self.get_logger().info(
                    f"first arm sample (stamp {stamp} ns); "
                    + ("waiting for a controller" if not self._can_start() else "starting")
                )
            self._latest = fields
            if self._can_start():
                self._start(fields)
            return
        if self._end_stamp is None:
            self._process(fields)

    def _end_task(self, why: str) -> None:
        """The task ends (the arm faulted or restarted): a ``task_phase`` message says so
        (``"event": "end"``, ``reason``); a new task, with a new origin, starts from the arm's
        latest sample once the arm is out of fault and a controller is ready."""
        if self._origin_ns is None:
            return
        self.get_logger().warn(f"{why}: task {self._task} ends; a new task starts once the arm "
                               "is ready")  # fmt: skip
        machine = self._machine
        if machine is not None:
            end = machine.state((self._last_stamp - self._origin_ns) / NS)
            d = phase_message(end, max(self._last_stamp, self._origin_ns), self._origin_ns,
                              self._task)  # fmt: skip
            d["event"], d["reason"] = "end", why
            self.transitions.append(d)
            self._pub_phase.publish(task_phase_cdr(d))
            self.published[contract.TASK_PHASE] += 1
            self._past_cycles += [(self._task, c) for c in machine.cycles]
        self._machine = None
        self._ended_origin_ns = self._origin_ns
        self._origin_ns = None
        self._latest = self._last_fields  # where the arm is: the next task's origin
        self._assembler.clear()  # incomplete samples of the old run
        self._next_diag = 0

    def _arm_ready(self) -> bool:
        """The arm may start a task: not in fault, and after a braked stamp jump its next
        status has told a fault from a restart."""
        return self._arm_state != contract.FAULT and self._jump_at is None

    def _can_start(self) -> bool:
        """The arm is not in fault (:meth:`_arm_ready`) and a controller is ready: it said so
        in its diagnostics (``controller`` status no longer ``starting``) and its
        motor_command publisher is matched."""
        if not self._arm_ready():
            return False
        if not self.settings["wait_for_controller"]:
            return True
        state = self.last_status.get(CONTROLLER_STATUS, {}).get("state", "starting")
        return state != "starting" and (
            self._subs[contract.MOTOR_COMMAND].get_publisher_count() > 0
        )

    def _start(self, fields: tuple[JointStateFields, ...]) -> None:
        cc = self.config
        self._task += 1
        self.counters["tasks"] += 1
        origin = fields[0].stamp_ns
        self._origin_ns = origin
        self._latest = None
        self._machine = PhaseMachine(self.plan, cc.task, cc.control)
        self.get_logger().info(f"task {self._task}: origin t0 = {origin} ns")
        self._publish_phase(self._machine.state(0.0), origin)
        self._process(fields)

    def _publish_phase(self, state: Any, stamp_ns: int) -> None:
        d = phase_message(state, stamp_ns, self._origin_ns, self._task)
        self.transitions.append(d)
        # with the machine's whole state: the controller's replica takes it when they part
        self._pub_phase.publish(task_phase_cdr(dict(d, machine=snapshot(self._machine))))
        self.published[contract.TASK_PHASE] += 1

    def _process(self, fields: tuple[JointStateFields, ...]) -> None:
        js, ms, cs = fields
        stamp = js.stamp_ns
        t = (stamp - self._origin_ns) / NS
        machine = self._machine
        try:
            sample = sample_from_fields(js, ms, cs, self._joint_list, self._constraint_list, t)
        except ValueError as exc:
            self.counters["bad_samples"] += 1
            self._tlog("error", "bad_sample", f"sample ignored: {exc}")
            return
        law = self.law
        n = len(machine.transitions)
        try:
            machine.advance(sample, lambda r: law.compute(sample, r).V)
            p_d, p_nc = machine.task_points(t)
        except Exception as exc:  # the core must not stop the recorder
            self.counters["core_errors"] += 1
            self._tlog(
                "error", "phase_error",
                f"phase logic failed at t = {t:.4f} s: {type(exc).__name__}: {exc}"
            )
            return
        self.counters["samples_processed"] += 1
        for ps in machine.transitions[n:]:
            self._publish_phase(ps, stamp)
            self.get_logger().info(
                f"t = {t:.3f} s: {ps.phase.value} (cycle {ps.cycle}, active {list(ps.active)})"
            )
        self._pub_ref.publish(point_cdr(p_d, stamp))
        self._pub_nom.publish(point_cdr(p_nc, stamp))
        self.published[contract.EE_REFERENCE] += 1
        self.published[contract.EE_NOMINAL] += 1
        if self.duration_ns and stamp - self._origin_ns >= self.duration_ns - 1000:
            self._end_stamp = stamp
            self._drain_deadline = time.perf_counter_ns() + round(
                self.settings["drain_timeout"] * NS
            )
            self.get_logger().info(
                f"duration reached at t = {t:.3f} s: waiting for the run's last messages"
            )

    # -- housekeeping ---------------------------------------------------------------------------
    def _drained(self) -> bool:
        rec = self.recorded
        own = all(rec[t] >= self.published[t] for t in _OWN)
        controller = self._subs[contract.MOTOR_COMMAND].get_publisher_count() > 0
        commanded = not controller or (
            self._last_cmd_stamp >= self._end_stamp
            and rec[contract.LYAPUNOV] >= rec[contract.MOTOR_COMMAND]
        )
        return own and commanded

    def state(self) -> str:
        if self._finished:
            return "finished"
        if self._end_stamp is not None:
            return "draining"
        if self._origin_ns is not None:
            return "arm_stale" if self._stale else "recording"
        if not self._arm_ready():
            return "arm_fault"
        return "waiting_for_controller" if self._latest is not None else "waiting_for_arm"

    def status(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "state": self.state(),
            "task": self._task,
            "origin_ns": -1 if self._origin_ns is None else self._origin_ns,
            "phase": "" if self._machine is None else self._machine.phase.value,
            "arm_state": self._arm_state,
            "task_time": (
                (self._last_stamp - self._origin_ns) / NS if self._origin_ns is not None else 0.0
            ),
            "incomplete_samples_dropped": self._assembler.dropped_incomplete,
        }
        out.update(self.counters)
        for topic, n in self.recorded.items():
            out[f"recorded.{topic.lstrip('/')}"] = n
        out["lost"] = sum(self.lost.values())
        return out

    def _tick(self, now: int) -> bool:
        if self.exit_status:
            return False  # recording failed: stop, close() finalizes the bag
        if now >= self._next_lost_poll:  # -> _lost_cb
            self._next_lost_poll = now + _LOST_POLL_NS
            self._lost_events.poll()
        if self._origin_ns is None and self._latest is None:  # waiting for the arm
            self._qos_report.check(self, now)
        if self._origin_ns is None and self._latest is not None and self._can_start():
            self._start(self._latest)
        if self._reset_client is not None and self._arm_state == contract.FAULT:
            self._auto_reset(now)
        if self._end_stamp is not None and (self._drained() or now >= self._drain_deadline):
            self._finished = True
            return False
        if (
            not self._stale
            and self._origin_ns is not None
            and self._end_stamp is None
            and now - self._last_sample_wall > self._stale_ns
        ):
            self._stale = True
            self.counters["stale_events"] += 1
            self._next_diag = 0
            self._tlog(
                "warn", "stale",
                f"no arm sample for {(now - self._last_sample_wall) / 1e6:.1f} ms: the arm's "
                "states are stale (simulator or driver stopped?); recording goes on"
            )
        if now >= self._next_diag:
            self._next_diag = now + self._diag_period_ns
            self._pub_diag.publish(self._diag_msg.fill(self.status(), max(self._last_stamp, 0)))
        return True

    def _auto_reset(self, now: int) -> None:
        """``auto_reset``: call reset_fault (at most that many times in all) once the arm has
        been in fault ``auto_reset_delay`` and the controller no longer commands a task."""
        if self._reset_pending or self.counters["auto_resets"] >= self.settings["auto_reset"]:
            return
        if now - self._fault_wall < round(self.settings["auto_reset_delay"] * NS):
            return
        ctl = self.last_status.get(CONTROLLER_STATUS, {}).get("state", "")
        if ctl == "running" or not self._reset_client.service_is_ready():
            return  # the controller has not let go of the faulted task yet
        self._reset_pending = True
        self.counters["auto_resets"] += 1
        n, limit = self.counters["auto_resets"], self.settings["auto_reset"]
        self.get_logger().warn(f"arm in fault: calling {contract.RESET_FAULT} (automatic reset "
                               f"{n} of at most {limit})")  # fmt: skip

        def done(future: Any) -> None:
            self._reset_pending = False
            try:
                res = future.result()
            except Exception as exc:  # the service went away
                self.get_logger().error(f"{contract.RESET_FAULT} failed: {exc}")
                return
            log = self.get_logger().info if res.success else self.get_logger().error
            log(f"{contract.RESET_FAULT}: {res.message}")

        self._reset_client.call_async(Trigger.Request()).add_done_callback(done)

    def run(self) -> int:
        gc.collect()
        gc.freeze()  # start-up objects out of the collector's way (as the other nodes)
        return run_node(self, self.settings["executor"], self._tick, period=0.01)

    def summary(self) -> dict[str, Any]:
        return {
            "bag": str(self.bag_path),
            "complete": self._finished and self.writer.finalized and self.writer.failure is None,
            "end_stamp_ns": self._end_stamp,
            # the running task's origin, else the last one's (a fault ended it)
            "origin_ns": self._origin_ns if self._origin_ns is not None else self._ended_origin_ns,
            "task": self._task,
            "log_clock": self.clock_kind,
            "law": self.config.control.law,
            "recorded": {t.lstrip("/"): n for t, n in self.recorded.items()},
            "published": dict(self.published),
            "skipped_after_end": {t.lstrip("/"): n for t, n in self.skipped_after_end.items()},
            "lost": {t.lstrip("/"): n for t, n in self.lost.items()},
            "lost_before_origin": {t.lstrip("/"): n for t, n in self.lost_before_origin.items()},
            "counters": dict(self.counters),
            "incomplete_samples_dropped": self._assembler.dropped_incomplete,
            "transitions": self.transitions,
            "cycles": [  # of every task (the ended ones too), task time
                {"task": task, "k": c.k, "added": list(c.added), "tau_0": c.tau_0, "t_0": c.t_0,
                 "t_f": c.t_f, "V_tau_0": c.V_tau_0, "timed_out": c.timed_out}
                for task, c in self._past_cycles + [
                    (self._task, c) for c in (self._machine.cycles if self._machine else [])]
            ],
            "task_failure": "" if self._machine is None else self._machine.failure,
            "last_diagnostics": self.last_status,
            "recording_error": "" if self.writer.failure is None else str(self.writer.failure),
            "on_disk": {t.lstrip("/"): n for t, n in self.writer.on_disk.items()},
        }

    def close(self) -> None:
        """Finalize the bag (idempotent) and write ``supervisor.json`` next to its files."""
        self._finished = True
        self._lost_events.poll()  # the last counts, then the events go
        self._lost_events.destroy()
        close_error = ""
        try:
            self.writer.close()
        except bagmod.BagError as exc:  # the last chunk, or even the summary, did not fit
            close_error = str(exc)
        finally:
            summary = self.summary()
            text = json.dumps(summary, indent=1, default=_json_default)
            try:
                (self.bag_path / SUMMARY_FILE).write_text(text)
            except OSError as exc:
                print(f"{NODE_NAME}: cannot write {SUMMARY_FILE}: {exc}", file=sys.stderr)
            if self.writer.failure is None and not close_error:
                counts = ", ".join(f"{t.lstrip('/')} {n}" for t, n in self.recorded.items())
                print(f"{NODE_NAME}: bag {self.bag_path} finalized: {counts}", file=sys.stderr,
                      flush=True)  # fmt: skip
            else:
                self.exit_status = 1
                kept = ", ".join(f"{t.lstrip('/')} {n}" for t, n in self.writer.on_disk.items())
                state = (f"bag {self.bag_path} finalized with what reached the disk"
                         if self.writer.finalized else close_error)  # fmt: skip
                print(f"{NODE_NAME}: recording failed: {self.writer.failure or close_error}\n"
                      f"{NODE_NAME}: {state}: {kept}", file=sys.stderr, flush=True)  # fmt: skip


def _json_default(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return str(value)


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run flexjoint supervisor [--ros-args ...]``; returns the exit status."""
    return node_main(
        NODE_NAME,
        "The flexjoint supervisor node: task-phase logic (task_phase, ee_reference, "
        "ee_nominal) and the recorder of every contract topic.",
        SupervisorNode,
        args,
    )


if __name__ == "__main__":
    sys.exit(main())
