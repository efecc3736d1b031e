"""Controller node ``controller``: the switching controller (4)–(5) (or the rigid baseline) on
the arm's topics of CONTRACT.md, one ``motor_command`` per sample.

Operating manual (parameters, topics, states, logs): ``docs/NODES.md``, section ``controller``.
"""

from __future__ import annotations

import gc
import json
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from flexjoint_common import contract
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.ros.io import (
    DiagnosticsMessage,
    JointStateFields,
    command_to_cdr,
    contract_qos,
    lyapunov_cdr,
    sample_from_fields,
    task_phase_from_msg,
    task_phase_qos,
)
from flexjoint_common.ros.qos_match import MismatchReport
from flexjoint_common.ros.throttled_log import ThrottledLog
from flexjoint_common.sample import Sample
from flexjoint_control.law.controllers import LAWS
from flexjoint_control.law.v_guard import VRiseGuard
from flexjoint_control.nodes.common import (
    EXECUTORS,
    NS,
    NodeParam,
    SampleAssembler,
    choice,
    common_params,
    configure,
    integer,
    node_main,
    number,
    origin_of,
    run_node,
)
from flexjoint_control.task.phase_machine import PhaseMachine
from flexjoint_control.task.phase_sync import Announcement, Replica
from flexjoint_control.task.plan import TaskPlan

__all__ = ["NODE_NAME", "ControllerNode", "main"]

NODE_NAME = "controller"
STARTING = "starting"
WAITING_FOR_ORIGIN = "waiting_for_origin"
RUNNING = "running"
STALE = "stale"
ARM_FAULT = "arm_fault"  # the arm reports a fault: nothing is commanded until a new task
V_LIMIT = "V_rise_limit"  # V rose by control.V_rise_limit (action stop): task not commanded


def _params() -> list[NodeParam]:
    return [
        *common_params(),
        NodeParam(
            "executor", "events", "events (EventsExecutor) | single (SingleThreadedExecutor)",
            choice("executor", EXECUTORS),
        ),
        NodeParam(
            "stale_timeout", 0.01, "no sample for this long while commanding: stale states [s]",
            number("stale_timeout", gt=0.0),
        ),
        NodeParam(
            "diagnostics_period", 1.0, "period of the controller's diagnostics [s]",
            number("diagnostics_period", gt=0.0),
        ),
        NodeParam(
            "state_depth", 1, "keep-last depth of the state subscriptions (1: newest sample)",
            integer("state_depth", ge=1),
        ),
        NodeParam(
            "start_delay", 0.3, "settling time after start-up before the controller is ready [s]",
            number("start_delay", ge=0.0),
        ),
        NodeParam(
            "restart_gap", 0.5, "samples stamped further apart end the task (arm restarted) [s]",
            number("restart_gap", gt=0.0),
        ),
    ]  # fmt: skip


class ControllerNode(Node):
    """Sample (three state topics) -> PhaseMachine replica + LAWS[law] -> motor_command, lyapunov.

    Construction validates the configuration (raises ConfigError); :meth:`run` spins.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        self._tlog = ThrottledLog(self.get_logger())  # error paths (throttled_log)
        self.config, self.settings, _ = configure(self, NODE_NAME, _params())
        cc = self.config
        model = build_model(cc.arm)  # the controller's own model
        constraints = HalfPlaneSet.from_params(cc.constraints)
        self.law_name = cc.control.law
        self.law = LAWS[self.law_name](model, constraints, cc.control)
        self.plan = TaskPlan.from_config(cc, model)
        self.joints = tuple(cc.arm.joints)
        self._joint_list = list(self.joints)
        self._constraint_list = list(cc.constraints.names)

        self._assembler = SampleAssembler()
        self._replica: Replica | None = None
        self._arm_fault = False  # the arm's latest status says fault
        self._V_stopped = False  # V_rise_limit reached (action stop): this task not commanded
        self._V_guard = VRiseGuard(cc.control.V_rise_limit)
        self._V_stop = cc.control.V_rise_action == "stop"
        self._origin_ns: int | None = None
        self._task: int | None = None
        self._abandoned_task: int | None = None  # its announcements are ignored after a reset
        self._held: tuple[JointStateFields, ...] | None = None  # latest sample before the origin
        self._last_stamp = -1
        self._last_out: tuple[bytes, bytes] | None = None
        self._cmd_matched = False
        self._unsent = False
        self._agreed = 0  # phase agreements of the tasks before the current one
        self._last_sample_wall = 0
        self._stale = False
        self.counters: dict[str, int] = dict.fromkeys(
            (
                "samples", "commands_published", "lyapunov_published", "commands_resent",
                "samples_before_origin", "malformed", "bad_samples", "core_errors",
                "non_finite", "phase_agreements", "phase_disagreements", "phase_resyncs",
                "stale_events", "resets", "tasks", "arm_faults", "V_rise_events",
            ),
            0,
        )  # fmt: skip
        self.last_command_stamp_ns = -1
        self._times = np.zeros(1 << 14, dtype=np.int64)  # per-sample processing [ns], window
        np.percentile(self._times[:2], (50, 99))  # its first call takes ~8 ms: not at 1 kHz
        self._n_times = 0
        self._timing: dict[str, float] = {}

        qos = contract_qos(self.settings[contract.QOS_RELIABILITY_PARAM])
        self._pub_cmd = self.create_publisher(JointState, contract.MOTOR_COMMAND, qos)
        self._pub_lyap = self.create_publisher(Float64, contract.LYAPUNOV, qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, qos)
        self._diag_msg = DiagnosticsMessage(name=NODE_NAME, hardware_id="flexjoint_control")
        offer = self._assembler.offer
        state_qos = contract_qos(self.settings[contract.QOS_RELIABILITY_PARAM])
        state_qos.depth = self.settings["state_depth"]
        for slot, topic in enumerate(
            (contract.JOINT_STATES, contract.MOTOR_STATES, contract.CONSTRAINT_STATES)
        ):
            self.create_subscription(
                JointState, topic, self._state_callback(slot, offer), state_qos, raw=True
            )
        self.create_subscription(String, contract.TASK_PHASE, self._on_task_phase,
                                 task_phase_qos())  # fmt: skip
        self.create_subscription(DiagnosticArray, contract.DIAGNOSTICS, self._on_diagnostics,
                                 contract_qos(self.settings[contract.QOS_RELIABILITY_PARAM]))
        # an arm whose QoS never matches ours stays silent: say which (no QoS event handlers)
        self._qos_report = MismatchReport(
            [(t, state_qos, False) for t in (contract.JOINT_STATES, contract.MOTOR_STATES,
                                             contract.CONSTRAINT_STATES)]
            + [(contract.MOTOR_COMMAND, qos, True)],
            self.get_logger().warn,
        )  # fmt: skip
        self._diag_period_ns = round(self.settings["diagnostics_period"] * NS)
        self._stale_ns = round(self.settings["stale_timeout"] * NS)
        self._restart_gap_ns = round(self.settings["restart_gap"] * NS)
        self._next_diag = 0
        self._warm_up()
        gc.collect()
        gc.freeze()  # start-up objects out of the collector's way (shorter pauses at 1 kHz)
        self._armed = False
        self._ready_at = time.perf_counter_ns() + round(self.settings["start_delay"] * NS)
        self._last_state = ""
        self.get_logger().info(
            f"law {self.law_name}, joints {list(self.joints)}, constraints "
            f"{self._constraint_list}; waiting for the task origin on {contract.TASK_PHASE}"
        )

    # -- state topics (executor thread) -------------------------------------------------------
    def _state_callback(self, slot: int, offer: Any) -> Any:
        def callback(data: bytes) -> None:
            try:
                complete = offer(slot, data)
            except ValueError as exc:
                self.counters["malformed"] += 1
                self._tlog("warn", "undecodable", f"undecodable state message ignored: {exc}")
                return
            if complete is not None:
                self._on_sample(complete)

        return callback

    def _on_sample(self, fields: tuple[JointStateFields, ...]) -> None:
        self.counters["samples"] += 1
        now = time.perf_counter_ns()
        if self._stale:
            self._stale = False
            self.get_logger().info(
                f"states resumed after {(now - self._last_sample_wall) / 1e6:.1f} ms"
            )
        self._last_sample_wall = now
        if self._origin_ns is None or not self._armed:
            self._held = fields
            self.counters["samples_before_origin"] += 1
            return
        self._process(fields)
        i = self._n_times
        if i < len(self._times):
            self._times[i] = time.perf_counter_ns() - now
            self._n_times = i + 1

    def _process(self, fields: tuple[JointStateFields, ...]) -> None:
        js, ms, cs = fields
        stamp = js.stamp_ns
        if stamp <= self._last_stamp:
            if stamp == self._last_stamp:  # re-published (lockstep, waiting): same answer
                if self._last_out is not None:
                    self._publish(*self._last_out)
                    self.counters["commands_resent"] += 1
                return
            self._reset(f"sample stamps went backwards ({stamp} ns after {self._last_stamp} ns)")
            self._held = fields
            return
        if self._last_stamp >= 0 and stamp - self._last_stamp > self._restart_gap_ns:
            jump = f"sample stamps jumped {(stamp - self._last_stamp) / 1e6:.0f} ms forward"
            if not ms.effort.any():
                # braked (motor_states.effort = 0): a restarted arm, waiting; commanding it
                # with the old task's reference at the new time would be unsafe
                self._reset(f"{jump} (> restart_gap) and the arm is braked: it restarted")
                self._held = fields
                return
            # still commanded: the arm or this node stalled, samples are missing; go on
            self._tlog(
                "warn", "stall",
                f"{jump}, the arm still running: the arm or this node stalled; the task goes on"
            )
        if stamp < self._origin_ns:
            self.counters["samples_before_origin"] += 1
            return
        self._last_stamp = stamp
        self._last_out = None
        replica = self._replica
        law = self.law
        try:
            sample = sample_from_fields(
                js, ms, cs, self._joint_list, self._constraint_list,
                (stamp - self._origin_ns) / NS,
            )  # fmt: skip
        except ValueError as exc:
            self.counters["bad_samples"] += 1
            self._tlog("error", "bad_sample", f"sample ignored: {exc}")
            return
        try:
            ref = replica.update(sample, stamp, lambda r: law.compute(sample, r).V)
            cmd = law.compute(sample, ref)
            U = cmd.U.tolist()
            V = float(cmd.V)
        except Exception as exc:  # the core must not stop the node: nothing is published
            self.counters["core_errors"] += 1
            self._tlog(
                "error", "core_error",
                f"control law failed at t = {sample.t:.4f} s: {type(exc).__name__}: {exc}"
            )
            return
        if not (math.isfinite(V) and all(map(math.isfinite, U))):
            self.counters["non_finite"] += 1
            self._tlog(
                "error", "non_finite",
                f"non-finite command at t = {sample.t:.4f} s (U = {U}, V = {V}): not published"
            )
            return
        if self._V_guard.check(V):
            self.counters["V_rise_events"] += 1
            g = self._V_guard
            what = (f"V = {V:.3g} rose by more than control.V_rise_limit = {g.limit:g} above "
                    f"its start {g.V_start:.3g} (t = {sample.t:.3f} s, task {self._task})")
            if self._V_stop:
                self._V_stopped = True
                self.get_logger().error(
                    f"{what}: commanding stopped; the arm brakes after max_missed_commands "
                    "periods, its fault ends the task"
                )
                self._reset("V_rise_limit reached")
                return
            self._tlog("error", "V_rise_limit", f"{what} (V_rise_action report)")
        out = (command_to_cdr(U, stamp, self.joints), lyapunov_cdr(V))
        self._publish(*out)
        self._last_out = out
        self.last_command_stamp_ns = stamp
        if not self._cmd_matched:
            self._cmd_matched = self._pub_cmd.get_subscription_count() > 0
            self._unsent = not self._cmd_matched  # resent once the arm is matched (tick)

    def _publish(self, command: bytes, lyapunov: bytes) -> None:
        self._pub_cmd.publish(command)
        self.counters["commands_published"] += 1
        self._pub_lyap.publish(lyapunov)
        self.counters["lyapunov_published"] += 1

    # -- the task (origin, phases) -----------------------------------------------------------------
    def _on_task_phase(self, msg: String) -> None:
        try:
            data = task_phase_from_msg(msg)
            origin = origin_of(data)
            if origin is None:
                raise ValueError(f"no origin in {msg.data!r}")
            entry = Announcement.from_message(data)
        except (ValueError, TypeError, KeyError) as exc:
            self._tlog("warn", "task_phase", f"{contract.TASK_PHASE} ignored: {exc}")
            return
        task, origin_ns = origin
        if task == self._abandoned_task:
            return  # the task the arm's restart or fault ended
        if data.get("event") == "end":  # the supervisor ended the task (arm fault, restart)
            if task == self._task and self._origin_ns is not None:
                self._reset(f"the supervisor ended task {task} ({data.get('reason', '')})")
            self._abandoned_task = task
            return
        if task != self._task or self._origin_ns is None:
            self._start_task(task, origin_ns, entry)
            return
        self._replica.announce(entry)

    def _start_task(self, task: int, origin_ns: int, first: Announcement) -> None:
        if self._replica is not None:
            self._reset(f"the supervisor started task {task}")
        cc = self.config
        self._task, self._origin_ns = task, origin_ns
        self._abandoned_task = None
        self._arm_fault = self._V_stopped = False  # a new task starts on an arm out of fault
        self._V_guard.reset()
        self._replica = Replica(self.plan, cc.task, cc.control, origin_ns, self._disagree)
        self._last_stamp = -1
        self._last_out = None
        if self._replica.join(first):  # joined after the task's start
            took = "took the supervisor's state" if self._replica.resyncs else (
                "the replica starts free; disagreements will be reported")  # fmt: skip
            self.get_logger().warn(f"joined task {task} after its start (phase {first.key[1]}): "
                                   f"{took}")  # fmt: skip
        self.counters["tasks"] += 1
        self.get_logger().info(f"task {task}: origin t0 = {origin_ns} ns; commanding")
        if self._armed:
            self._process_held()

    def _process_held(self) -> None:
        held, self._held = self._held, None
        if held is not None and held[0].stamp_ns >= self._origin_ns:
            self._process(held)

    def _reset(self, why: str) -> None:
        self.counters["resets"] += 1
        self.get_logger().warn(f"{why}: phase replica reset; waiting for a new task origin")
        if self._replica is not None:
            self._agreed += self._replica.agreements
            self.counters["phase_resyncs"] += self._replica.resyncs
        self._abandoned_task = self._task
        self._task = None
        self._origin_ns = None
        self._replica = None
        self._last_stamp = -1
        self._last_out = None
        self._assembler.clear()

    def _disagree(self, what: str) -> None:
        self.counters["phase_disagreements"] += 1
        self._tlog("warn", "disagreement", f"task phase disagreement: {what}")

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """The arm's fault stops the commands of the running task (a fault reported with a
        stamp not after the task's origin is from before it); a new task starts on the
        supervisor's word once the arm is reset."""
        for st in msg.status:
            if not contract.is_arm_status(st.name):
                continue
            state = next((kv.value for kv in st.values if kv.key == "state"), "")
            fault = state == contract.FAULT
            if fault and not self._arm_fault:
                self.counters["arm_faults"] += 1
            self._arm_fault = fault
            stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
            if fault and self._origin_ns is not None and stamp > self._origin_ns:
                reason = next((kv.value for kv in st.values if kv.key == "fault_reason"), "")
                self._reset(f"the arm is in fault ({reason}): commanding stopped")

    # -- housekeeping (between events) ------------------------------------------------------------
    def state(self) -> str:
        if not self._armed:
            return STARTING
        if self._origin_ns is None:
            if self._V_stopped:
                return V_LIMIT
            return ARM_FAULT if self._arm_fault else WAITING_FOR_ORIGIN
        return STALE if self._stale else RUNNING

    def status(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "state": self.state(),
            "law": self.law_name,
            "task": -1 if self._task is None else self._task,
            "origin_ns": -1 if self._origin_ns is None else self._origin_ns,
            "phase": "" if self._replica is None else self._replica.machine.phase.value,
            "last_command_stamp_ns": self.last_command_stamp_ns,
            "incomplete_samples_dropped": self._assembler.dropped_incomplete,
        }
        out.update(self.counters)
        if self._replica is not None:
            out["phase_agreements"] = self._agreed + self._replica.agreements
            out["phase_resyncs"] += self._replica.resyncs
        else:
            out["phase_agreements"] = self._agreed
        out.update(self._timing)
        return out

    def _warm_up(self) -> None:
        """One pass of the per-sample path on the initial state, on throwaway objects: the
        first-call costs (imports, caches) are paid before the first real sample."""
        cc = self.config
        ini = cc.arm.initial
        n, m = len(self.joints), len(self._constraint_list)
        q = np.array(ini.q, dtype=float)
        theta = np.array(ini.theta, dtype=float)
        zn, zm = np.zeros(n), np.zeros(m)
        sample = Sample(0.0, q, zn, zn, theta, zn, zn, zm + 1.0, zm, zm, np.zeros(2))
        machine = PhaseMachine(self.plan, cc.task, cc.control)
        law = self.law
        try:
            ref = machine.update(sample, lambda r: law.compute(sample, r).V)
            cmd = law.compute(sample, ref)
            command_to_cdr(cmd.U.tolist(), 0, self.joints)
            lyapunov_cdr(float(cmd.V))
        except Exception as exc:  # reported, and again on the first real sample if it persists
            self.get_logger().warn(f"warm-up of the control law failed: {exc}")

    def _tick(self, now: int) -> bool:
        if not self._armed or not self._last_sample_wall:  # waiting for the arm
            self._qos_report.check(self, now)
        if not self._armed and now >= self._ready_at and self._pub_cmd.get_subscription_count():
            self._armed = True  # the arm's motor_command subscription is matched: ready
            self.get_logger().info("ready: the arm is matched")
            if self._origin_ns is not None:
                self._process_held()
        state = self.state()
        if state != self._last_state:  # a change of state is reported at once
            self._last_state = state
            self._next_diag = 0
        if (
            not self._stale
            and self._last_out is not None
            and now - self._last_sample_wall > self._stale_ns
        ):
            self._stale = True
            self.counters["stale_events"] += 1
            self._tlog(
                "warn", "stale",
                f"no complete sample for {(now - self._last_sample_wall) / 1e6:.1f} ms: "
                "stale states, publishing nothing until they resume"
            )
        if self._unsent and self._pub_cmd.get_subscription_count() > 0:
            self._unsent = False
            self._cmd_matched = True
            if self._last_out is not None:  # the first command went out before the arm matched
                self._publish(*self._last_out)
                self.counters["commands_resent"] += 1
        if now >= self._next_diag:
            period = self._diag_period_ns
            if state in (WAITING_FOR_ORIGIN, ARM_FAULT, V_LIMIT):  # the supervisor waits for it
                period = min(period, NS // 10)
            self._next_diag = now + period
            if self._n_times:
                p50, p99 = np.percentile(self._times[: self._n_times], (50, 99)) / 1e3
                self._timing = {"sample_p50_us": float(p50), "sample_p99_us": float(p99),
                                "sample_max_us": float(self._times[: self._n_times].max() / 1e3)}
                self._n_times = 0
            stamp = max(self._last_stamp, 0)
            self._pub_diag.publish(self._diag_msg.fill(self.status(), stamp))
        return True

    def run(self) -> int:
        return run_node(self, self.settings["executor"], self._tick, period=0.002)

    def close(self) -> None:
        """Log the final counters (one JSON line)."""
        print(f"{NODE_NAME}: final {json.dumps(self.status())}", file=sys.stderr, flush=True)


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run flexjoint controller [--ros-args ...]``; returns the exit status."""
    return node_main(
        NODE_NAME,
        "The flexjoint controller node: switching controller (4)-(5) or the rigid baseline, "
        "with a replica of the supervisor's phase logic.",
        ControllerNode,
        args,
    )


if __name__ == "__main__":
    sys.exit(main())
