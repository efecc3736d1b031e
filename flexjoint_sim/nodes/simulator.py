"""Simulator node ``simulator``: the arm of CONTRACT.md, a Moreau–Jean Plant behind a CommandGate.

Operating manual (parameters, topics, states, logs): ``docs/NODES.md``, section ``simulator``.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import gc
import math
import os
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from flexjoint_common import contract
from flexjoint_common.config import (
    ConstraintSetParams,
    build_sections,
)
from flexjoint_common.ros.io import (
    DiagnosticsMessage,
    JointStateDecoder,
    SampleSerializer,
    contract_qos,
)
from flexjoint_common.ros.params import (
    check_ros_types as _check_ros_types,
)
from flexjoint_common.ros.params import (
    file_and_overrides,
    params_files,
)
from flexjoint_common.ros.params import (
    non_ros_args as _non_ros_args,
)
from flexjoint_common.ros.signals import STOP, bound_teardown, init_ros
from flexjoint_common.ros.throttled_log import ThrottledLog
from flexjoint_common.schema import ConfigError, read_param_file
from flexjoint_sim.command_gate import CommandGate, Verdict
from flexjoint_sim.config import SIM_SECTIONS, SimConfig
from flexjoint_sim.plant import Plant
from flexjoint_sim.publication import PublicationQueue, PublicationTiming

__all__ = ["NODE_NAME", "SimulatorNode", "main", "params_files"]

NODE_NAME = "simulator"
_ROS_INTERNAL = frozenset({"use_sim_time", "start_type_description_service"})
_NODE_PARAMS = (
    "config_file",
    contract.QOS_RELIABILITY_PARAM,
    "joints",
    "realtime_loop",
    "realtime_priority",
)
_LOOPS = ("thread", "spin")
_NS = 1_000_000_000
_LATENCY_BIN_NS = 10_000  # command latency histogram: 10 µs bins ...
_LATENCY_BINS = 2000  # ... up to 20 ms (the last bin holds everything later)


# --- configuration ------------------------------------------------------------------------------
def _schema_params(obj: Any, prefix: str) -> Iterator[tuple[str, Any, str]]:
    """(dotted name, ROS value, description) of every set field of a validated section."""
    if isinstance(obj, ConstraintSetParams):
        yield f"{prefix}.names", list(obj.names), "unilateral constraints on the tip, in order"
        for c in obj.items:
            for name, value, doc in _schema_params(c, f"{prefix}.{c.name}"):
                if not name.endswith(".name"):
                    yield name, value, doc
        return
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}.{f.name}"
        if dataclasses.is_dataclass(value):
            yield from _schema_params(value, key)
            continue
        if value is None or (isinstance(value, tuple) and not value):
            continue  # unset optional (ROS has no typed "empty"): the schema default applies
        doc = f.metadata.get("doc", "")
        unit = f.metadata.get("unit", "")
        yield (
            key,
            list(value) if isinstance(value, tuple) else value,
            (f"{doc} [{unit}]" if unit else doc),
        )


@dataclasses.dataclass(frozen=True, slots=True)
class NodeSettings:
    """The node-level parameters (not physics)."""

    config_file: str
    qos_reliability: str
    joints: tuple[str, ...]
    realtime_loop: str
    realtime_priority: int


def _timer_slack(ns: int = 1000) -> None:
    """Lower this thread's timer slack (Linux; default 50 µs) so sleeps end on time."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


# --- the node -----------------------------------------------------------------------------------
class SimulatorNode(Node):
    """The simulated arm: ROS parameters -> SimConfig -> Plant + CommandGate; topics of CONTRACT.md.

    Construction validates the configuration (raises ConfigError). :meth:`run` steps the arm
    until the context shuts down; it spins ``executor`` itself.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        self.config, self.settings = self._configure()
        cfg = self.config
        self.plant = Plant.from_config(cfg)
        self._initial = cfg.arm.initial
        self._state = self.plant.initial_state(cfg.arm.initial)
        try:
            self.gate = CommandGate(
                cfg.arm.joints,
                cfg.arm.torque_limit,
                cfg.simulator.max_missed_commands,
                array_joints=self.settings.joints,
            )
        except ValueError as exc:
            raise ConfigError("joints", str(exc)) from None
        self.h_ns = round(cfg.integrator.h * _NS)
        sim = cfg.simulator
        self.timing = PublicationTiming(
            self.h_ns, sim.publish_every, round(sim.transport_delay * _NS),
            round(sim.jitter * _NS), sim.jitter_seed,
        )  # fmt: skip
        self.period_ns = self.timing.period_ns  # the sample period T = N h
        self._queue: PublicationQueue[tuple[bytes, ...]] = PublicationQueue(self.timing)
        self.mode = cfg.simulator.mode
        self._lock = threading.Lock()
        self._k = 0  # index of the latest sample taken
        self._stamp_ns = -1  # its stamp (the samples released are in self._queue)
        self._plant_failed = False
        self._lcp_failures = 0
        self._last_state = self.gate.state

        qos = contract_qos(self.settings.qos_reliability)
        self._cdr = SampleSerializer(cfg.arm.joints, cfg.constraints.names)
        self._diag_msg = DiagnosticsMessage(
            name=cfg.simulator.diagnostic_name, hardware_id=f"flexjoint_sim/{self.get_name()}"
        )
        self._pub_joint = self.create_publisher(JointState, contract.JOINT_STATES, qos)
        self._pub_motor = self.create_publisher(JointState, contract.MOTOR_STATES, qos)
        self._pub_constraint = self.create_publisher(JointState, contract.CONSTRAINT_STATES, qos)
        self._pub_wrench = self.create_publisher(WrenchStamped, contract.CONTACT_WRENCH, qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, qos)
        self._pub_clock = (
            self.create_publisher(ClockMsg, contract.CLOCK, qos)
            if self.mode == "lockstep"
            else None
        )
        # raw: the command is parsed from its CDR bytes (ros_io.JointStateDecoder: the layout of
        # the last one is cached), 8x cheaper than rclpy's deserialisation
        self._cmd_decoder = JointStateDecoder()
        self.create_subscription(
            JointState, contract.MOTOR_COMMAND, self._on_command, qos, raw=True
        )
        self.create_subscription(
            Float64MultiArray, contract.EFFORT_COMMANDS, self._on_array_command, qos
        )
        self.create_service(Trigger, contract.RESET_FAULT, self._on_reset_fault)
        if self.get_parameter("use_sim_time").value:
            self.get_logger().warn(
                "use_sim_time is ignored: stamps are sim time in lockstep and the system clock "
                "in realtime"
            )
        # rate measurement for diagnostics
        self._diag_period_ns = round(cfg.simulator.diagnostics_period * _NS)
        self._diag_wall_ns = 0
        self._diag_steps = 0
        self._steps = 0
        self._rate_hz = math.nan
        # realtime tick statistics over the diagnostics window [ns]
        self._periods = np.zeros(1 << 14, dtype=np.int64)
        np.percentile(self._periods[:2], (50, 99))  # its first call takes ~8 ms: not at 1 kHz
        self._n_periods = 0
        self._late_max = 0
        self._prev_start = 0
        self._timing: dict[str, float] = {}
        self._samples_published = 0
        self._last_publication: tuple[bytes, ...] = ()  # re-published while held (lockstep)
        # state -> command latency (realtime): histogram of 10 µs bins, the last one open
        self._latency_hist = [0] * (_LATENCY_BINS + 1)
        self._latency_max = 0
        self._tlog = ThrottledLog(self.get_logger())  # refused commands (throttled_log)
        self.get_logger().info(
            f"{self.mode} arm {list(cfg.arm.joints)}, constraints {list(cfg.constraints.names)}, "
            f"h = {cfg.integrator.h:g} s, samples every {self.period_ns / 1e6:g} ms"
            + (f" released {sim.transport_delay * 1e3:g} ms + ({sim.jitter * 1e3:g} ± "
               f"{sim.jitter * 1e3:g}) ms late" if not self.timing.immediate else "")
            + f", qos {self.settings.qos_reliability}; waiting for {contract.MOTOR_COMMAND}"
        )

    # -- parameters --------------------------------------------------------------------------------
    def _configure(self) -> tuple[SimConfig, NodeSettings]:
        given = {
            name: p.value
            for name, p in self.get_parameters_by_prefix("").items()
            if name not in _ROS_INTERNAL
        }
        node_values = {k: given.pop(k) for k in _NODE_PARAMS if k in given}
        config_file = node_values.get("config_file", "")
        params = file_and_overrides(config_file, NODE_NAME, given)
        cfg = SimConfig(**build_sections(params, SIM_SECTIONS))
        if not cfg.sensor.ideal:
            self.get_logger().warning(
                "sensor.* (encoder quantisation, torque noise, delay) is applied by the headless "
                "runner only: this node publishes the exact states"
            )

        reliability = node_values.get(contract.QOS_RELIABILITY_PARAM, contract.QOS_RELIABLE)
        if reliability not in contract.QOS_RELIABILITY_CHOICES:
            raise ConfigError(
                contract.QOS_RELIABILITY_PARAM,
                f"must be one of {', '.join(contract.QOS_RELIABILITY_CHOICES)}; "
                f"got {reliability!r}",
            )
        joints = node_values.get("joints", list(cfg.arm.joints))
        if not isinstance(joints, list) or not all(isinstance(s, str) for s in joints):
            raise ConfigError("joints", f"expected a list of joint names, got {joints!r}")
        loop = node_values.get("realtime_loop", "thread")
        if loop not in _LOOPS:
            raise ConfigError("realtime_loop", f"must be one of {', '.join(_LOOPS)}; got {loop!r}")
        prio = node_values.get("realtime_priority", 0)
        if isinstance(prio, bool) or not isinstance(prio, int) or not 0 <= prio <= 99:
            raise ConfigError("realtime_priority", f"must be an integer in 0..99, got {prio!r}")
        settings = NodeSettings(config_file, reliability, tuple(joints), loop, prio)

        # re-declare: the validated values (schema defaults included), read-only, described
        for name in list(given) + list(node_values):
            self.undeclare_parameter(name)
        declared = []
        for section in SIM_SECTIONS:
            for name, value, doc in _schema_params(getattr(cfg, section), section):
                declared.append((name, value, doc))
        declared += [
            ("config_file", config_file, "parameter file read first (core loader)"),
            (
                contract.QOS_RELIABILITY_PARAM,
                reliability,
                "reliability of every contract topic: reliable | best_effort",
            ),
            ("joints", list(joints), "order of effort_controller/commands values"),
            ("realtime_loop", loop, "realtime pacing: thread | spin"),
            (
                "realtime_priority",
                prio,
                "SCHED_FIFO priority of the realtime loop, 1..99 (0: normal scheduling)",
            ),
        ]
        for name, value, doc in declared:
            self.declare_parameter(
                name,
                value,
                ParameterDescriptor(description=doc, read_only=True),
                ignore_override=True,
            )
        return cfg, settings

    # -- callbacks (executor thread): convert, one core call, log ----------------------------------
    def _on_command(self, data: bytes) -> None:
        try:
            cmd = self._cmd_decoder(data)
            names, effort, stamp_ns = cmd.name, cmd.effort, cmd.stamp_ns
            npos, nvel = len(cmd.position), len(cmd.velocity)
        except ValueError as exc:
            with self._lock:
                verdict = self.gate.offer_malformed(str(exc))
        else:
            with self._lock:
                verdict = self.gate.offer(names, effort, npos, nvel, stamp_ns)
            if verdict.accepted and self.mode == "realtime":
                latency = time.time_ns() - stamp_ns  # stamps are the system clock
                if latency >= 0:
                    self._latency_hist[min(latency // _LATENCY_BIN_NS, _LATENCY_BINS)] += 1
                    if latency > self._latency_max:
                        self._latency_max = latency
        if not verdict.accepted:
            self._log_refusal(contract.MOTOR_COMMAND, verdict)

    def _on_array_command(self, msg: Float64MultiArray) -> None:
        with self._lock:
            verdict = self.gate.offer_array(msg.data)
        if not verdict.accepted:
            self._log_refusal(contract.EFFORT_COMMANDS, verdict)

    def _log_refusal(self, topic: str, verdict: Verdict) -> None:
        # throttled by ThrottledLog, not by rclpy (whose throttle costs ~0.2 ms per call even
        # when it prints nothing: a fifth of the period at 1 kHz of bad commands)
        if verdict.reason == "ignored_in_fault":
            self._tlog("info", "ignored",
                       f"{topic}: ignored, fault latched (call {contract.RESET_FAULT})",
                       period=5.0)  # fmt: skip
        else:
            self._tlog("warn", "rejected",
                       f"{topic} rejected ({verdict.reason}): {verdict.detail}")  # fmt: skip

    def _on_reset_fault(
        self, request: Trigger.Request, response: Trigger.Response
    ) -> Trigger.Response:
        with self._lock:
            ok, message = self.gate.reset()
            if ok and self._plant_failed:
                self._state = self.plant.initial_state(self._initial, t=self._state.t)
                self._plant_failed = False
                message += "; plant restarted from arm.initial"
        response.success = ok
        response.message = message
        self.get_logger().info(f"{contract.RESET_FAULT}: {message}")
        self._publish_diagnostics_if_changed(force=ok)
        return response

    # -- the step ----------------------------------------------------------------------------------
    def _take_sample(self, sample: Any, stamp_ns: int, taken_ns: int) -> None:
        """Serialize sample k (CDR: half the publish cost) and put it in transit."""
        self._queue.push(stamp_ns, taken_ns, self._cdr.serialize(sample, stamp_ns))

    def release(self, now_ns: int | None = None) -> None:
        """Publish the samples due by ``now_ns`` (every one in transit if None)."""
        self._publish_due(self._queue.flush() if now_ns is None else self._queue.pop_due(now_ns))

    def _publish_due(self, due: list[tuple[bytes, ...]]) -> None:
        for js, ms, cs, w in due:
            # /clock = the arm's time now (the newest sample taken), then the released sample
            clock = self._cdr.clock(self._stamp_ns) if self._pub_clock is not None else b""
            self._last_publication = (clock, js, ms, cs, w)
            self._publish_bytes(self._last_publication)

    def _publish_bytes(self, publication: tuple[bytes, ...]) -> None:
        clock, js, ms, cs, w = publication
        if self._pub_clock is not None:
            self._pub_clock.publish(clock)
        self._pub_joint.publish(js)
        self._pub_motor.publish(ms)
        self._pub_constraint.publish(cs)
        self._pub_wrench.publish(w)
        self._samples_published += 1

    def republish(self) -> None:
        """Publish the latest sample again, same bytes and stamp (lockstep, while held)."""
        if self._last_publication and not self._plant_failed:
            self._publish_bytes(self._last_publication)

    def _next_stamp(self) -> int:
        if self.mode == "lockstep":
            return self._k * self.period_ns
        return max(time.time_ns(), self._stamp_ns + 1)  # the system clock = ROS clock

    def publish_initial(self) -> None:
        """Take sample 0 (the initial state), stamp t = 0 in lockstep, now in realtime."""
        self._stamp_ns = self._next_stamp()
        self._take_sample(self.plant.sample(self._state), self._stamp_ns, self._clock_ns())
        if self.mode == "realtime":
            self.release(time.perf_counter_ns())
        self._diag_wall_ns = time.perf_counter_ns()
        self._publish_diagnostics()

    def _clock_ns(self) -> int:
        """The release clock: sim time in lockstep, the loop's monotonic clock in realtime."""
        return self._stamp_ns if self.mode == "lockstep" else time.perf_counter_ns()

    def step(self, skipped: int = 0) -> None:
        """One tick: gate decision, ``publish_every`` plant steps, take sample k + 1.

        The tick requires the command of the newest sample released (``publication``); with
        none released since the previous judged tick the held command goes on, not a miss.
        ``skipped``: whole periods this tick started late (realtime), missed deadlines for the
        gate.
        """
        with self._lock:
            required = self._queue.judge()
            applied = (self.gate.hold() if required is None
                       else self.gate.tick(required, skipped))  # fmt: skip
            if self._plant_failed:
                return
            state = self._state
        try:
            for _ in range(self.timing.publish_every):
                result = self.plant.step(state, applied.U, brake=applied.brake)
                if not result.lcp.success:
                    self._lcp_failures += 1
                state = result.state
            sample = self.plant.sample(state, result)
        except (ValueError, ArithmeticError) as exc:
            with self._lock:
                self._plant_failed = True
                self.gate.latch_fault(f"plant error at t = {state.t:.6f} s: {exc}")
            self._queue.clear()
            self.get_logger().error(f"plant step failed, fault latched: {exc}")
            self._publish_diagnostics()
            return
        self._k += 1
        stamp_ns = self._next_stamp()
        with self._lock:
            self._state = state
            self._stamp_ns = stamp_ns
        self._take_sample(sample, stamp_ns, self._clock_ns())
        if self.mode == "realtime":
            self.release(time.perf_counter_ns())
        else:  # what is due before the next tick (at this sample's time): at once
            self._publish_due(self._queue.due_before_tick(stamp_ns))
        self._steps += 1
        if applied.state != self._last_state:
            self._publish_diagnostics_if_changed()

    # -- diagnostics -------------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        with self._lock:
            status = self.gate.status(rate_hz=self._rate_hz)
            stamp_ns = max(self._queue.released_stamp_ns, 0)  # the newest sample published
        status["mode"] = self.mode
        status["publish_every"] = self.timing.publish_every
        status["steps"] = self._steps
        status["samples_published"] = self._samples_published
        status["sim_time"] = self._state.t
        status["lcp_failures"] = self._lcp_failures
        status.update(self._timing)
        if self.mode == "realtime":
            status.update(self._latency_status())
        self._last_state = status["state"]
        self._pub_diag.publish(self._diag_msg.fill(status, stamp_ns))

    def _latency_status(self) -> dict[str, float | int]:
        """Command latency p50/p99/max [µs] from the start (upper bin edges, 10 µs bins)."""
        hist = np.asarray(self._latency_hist)
        n = int(hist.sum())
        if n == 0:
            return {"command_latency_count": 0}
        cum = np.cumsum(hist)
        p50, p99 = (
            (int(np.searchsorted(cum, q * n)) + 1) * _LATENCY_BIN_NS / 1e3 for q in (0.5, 0.99)
        )
        return {
            "command_latency_p50_us": float(p50),
            "command_latency_p99_us": float(p99),
            "command_latency_max_us": self._latency_max / 1e3,
            "command_latency_count": n,
        }

    def _publish_diagnostics_if_changed(self, force: bool = False) -> None:
        if force or self.gate.state != self._last_state:
            self._publish_diagnostics()

    def maybe_publish_diagnostics(self, now_ns: int) -> None:
        """Periodic diagnostics, with the step rate measured over the period (wall clock)."""
        elapsed = now_ns - self._diag_wall_ns
        if elapsed >= self._diag_period_ns:
            self._rate_hz = (self._steps - self._diag_steps) * _NS / elapsed
            self._diag_steps = self._steps
            if self._n_periods:
                p50, p99 = np.percentile(self._periods[: self._n_periods], (50, 99)) / 1e3
                self._timing = {
                    "period_p50_us": float(p50),
                    "period_p99_us": float(p99),
                    "late_max_us": self._late_max / 1e3,
                }
                self._n_periods = 0
                self._late_max = 0
            self._diag_wall_ns = now_ns
            self._publish_diagnostics()

    # -- loops -------------------------------------------------------------------------------------
    def run(self, executor: Any) -> None:
        """Step the arm until the context shuts down; ``executor`` must hold this node."""
        self.publish_initial()
        # start-up objects out of the collector's way: a full collection of them took ~15 ms
        # (15 ticks at 1 kHz) and a young one ~1 ms, the overruns of bench/realtime_loop.py
        gc.collect()
        gc.freeze()
        if self.mode == "lockstep":
            self._run_lockstep(executor)
        elif self.settings.realtime_loop == "spin":
            self._run_realtime_spin(executor)
        else:
            self._run_realtime_thread(executor)

    def _ok(self) -> bool:
        return self.context.ok() and not STOP  # SIGINT/SIGTERM: stop between steps

    def _run_lockstep(self, executor: Any) -> None:
        timeout_ns = round(self.config.simulator.lockstep_timeout * _NS)
        perf = time.perf_counter_ns
        while self._ok():
            # release before the tick at sim time τ (the newest sample's) what is due before
            # τ + T, the tick's wall-clock equivalent; held (waiting, fault), time stands: all
            with self._lock:
                held = self.gate.state != contract.RUNNING
            if held:
                self.release()
            else:
                self._publish_due(self._queue.due_before_tick(self._stamp_ns))
            required = self._queue.required()
            deadline = perf() + timeout_ns
            while required is not None and self._ok():  # None: nothing new to answer
                with self._lock:
                    ready = self.gate.command_ready(required)
                    held = self.gate.state != contract.RUNNING
                if ready:
                    break
                now = perf()
                left = deadline - now
                if left <= 0:
                    if not held:
                        break  # running: a missed step
                    self.release()  # waiting / fault: keep sample k, show it to late joiners
                    self.republish()
                    required = self._queue.required()
                    deadline = now + timeout_ns
                    continue
                self.maybe_publish_diagnostics(now)  # >= 1 Hz even while waiting
                executor.spin_once(timeout_sec=min(left, _NS // 10) / _NS)
            if not self._ok():
                break
            self.step()
            self.maybe_publish_diagnostics(perf())

    def _skipped(self, t_next: int, now: int) -> int:
        """Whole periods skipped by a tick that started more than one period late."""
        late = now - t_next
        return late // self.period_ns if late > self.period_ns else 0

    def _pace(self, t_next: int, now: int) -> int:
        """Deadline after the tick that started at ``now`` (scheduled ``t_next``); statistics."""
        if self._prev_start:
            i = self._n_periods
            if i < len(self._periods):
                self._periods[i] = now - self._prev_start
                self._n_periods = i + 1
        self._prev_start = now
        late = now - t_next
        if late > self._late_max:
            self._late_max = late
        if late > self.period_ns:  # started more than one period late: overrun
            with self._lock:
                self.gate.note_overrun()
            return now + self.period_ns
        return t_next + self.period_ns

    def _wake_ns(self, t_next: int) -> int:
        """When the realtime loop must act next: the tick, or an earlier release."""
        release = self._queue.next_release_ns
        return t_next if release is None else min(t_next, release)

    def _set_priority(self) -> None:
        """SCHED_FIFO for the calling thread if ``realtime_priority`` > 0 (warn if refused)."""
        prio = self.settings.realtime_priority
        if prio <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (OSError, AttributeError) as exc:
            self.get_logger().warn(
                f"realtime_priority {prio}: SCHED_FIFO refused ({exc}); normal scheduling"
            )
        else:
            self.get_logger().info(f"realtime loop at SCHED_FIFO priority {prio}")

    def _run_realtime_spin(self, executor: Any) -> None:
        _timer_slack()
        self._set_priority()
        perf = time.perf_counter_ns
        t_next = perf() + self.period_ns
        while self._ok():
            now = perf()
            left = self._wake_ns(t_next) - now
            if left > 0:
                executor.spin_once(timeout_sec=left / _NS)
                continue
            self.release(now)  # what is due goes out before the tick judges it
            if t_next > now:
                continue
            self.step(self._skipped(t_next, now))
            t_next = self._pace(t_next, now)
            self.maybe_publish_diagnostics(now)

    def _run_realtime_thread(self, executor: Any) -> None:
        stop = threading.Event()
        errors: list[BaseException] = []

        def loop() -> None:
            _timer_slack()
            self._set_priority()
            perf = time.perf_counter_ns
            sleep = time.sleep
            t_next = perf() + self.period_ns
            try:
                while not stop.is_set():
                    now = perf()
                    left = self._wake_ns(t_next) - now
                    if left > 0:
                        sleep(left / _NS)
                        continue
                    self.release(now)  # what is due goes out before the tick judges it
                    if t_next > now:
                        continue
                    self.step(self._skipped(t_next, now))
                    t_next = self._pace(t_next, now)
                    self.maybe_publish_diagnostics(now)
            except BaseException as exc:  # reported by the main thread
                errors.append(exc)
                stop.set()

        worker = threading.Thread(target=loop, name="simulator-loop", daemon=True)
        worker.start()
        try:
            while self._ok() and not stop.is_set():
                executor.spin_once(timeout_sec=0.1)
        finally:
            stop.set()
            worker.join(timeout=2.0)
        if errors:
            raise errors[0]


# --- entry point ----------------------------------------------------------------------------------
def _fail(message: str) -> int:
    print(f"{NODE_NAME}: {message}", file=sys.stderr)
    return 2


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run flexjoint simulator [--ros-args ...]``; returns the exit status."""
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description="The flexjoint arm simulator node (CONTRACT.md): Moreau-Jean plant, "
        "command gate, realtime or lockstep.",
        epilog="ROS arguments follow --ros-args, e.g. --ros-args --params-file "
        "config/paper.yaml -p simulator.mode:=lockstep. Parameters: arm.*, constraints.*, "
        "integrator.*, simulator.*, config_file, qos_reliability, joints, realtime_loop, "
        "realtime_priority (read-only). Exit status 2 on an invalid configuration.",
    )
    parser.parse_args(_non_ros_args(argv)[1:])  # --help; refuses unknown non-ROS arguments
    for path in params_files(argv):  # the core loader names the problem better than rcl
        try:
            _check_ros_types(read_param_file(Path(path), NODE_NAME), "")
        except ConfigError as exc:
            return _fail(f"invalid configuration: {path}: {exc}")
    try:
        init_ros(argv)  # our SIGINT/SIGTERM handlers (flexjoint_common.ros.signals)
    except Exception as exc:  # rcl rejects the arguments or a parameter file
        return _fail(f"invalid ROS arguments: {exc}")
    node = None
    try:
        from rclpy.experimental import EventsExecutor

        from flexjoint_common.ros.events import drop_event_handlers

        try:
            with STOP.interrupting():  # a stop during the start-up: at once (ros.signals)
                node = SimulatorNode()
        except ConfigError as exc:
            return _fail(f"invalid configuration: {exc}")
        drop_event_handlers(node)  # no QoS event reaches the events executor (ros.events)
        executor = EventsExecutor()
        executor.add_node(node)
        node.run(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT / SIGTERM shut the context down while a step was publishing: a clean stop
    finally:
        bound_teardown()  # the middleware's teardown may not hang (ros.signals)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
