"""What the controller and supervisor nodes share: configuration from ROS parameters, the entry
point (exit status 2 on an invalid configuration), the spin loop, sample assembly.

Configuration follows the simulator node (``flexjoint_sim/nodes/simulator.py``, whose helpers
this module mirrors because the nodes here may not import flexjoint_sim): the sections ``arm``,
``constraints``, ``control`` and ``task`` of a ROS parameter file, validated by the core
(:data:`flexjoint_control.config.CONTROL_SECTIONS`, :meth:`ControlConfig.validate` and the task's
feasibility, :meth:`TaskPlan.from_config`). Sources, later ones winning: the file named by the
``config_file`` parameter, then every ``--params-file`` and ``-p`` override ROS hands the node.
Without ``config_file`` and without any ``arm.*`` parameter the base is the shipped
``config/paper.yaml``. Sections of other packages are allowed and ignored.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from flexjoint_common import contract
from flexjoint_common.config import build_sections
from flexjoint_common.ros.events import drop_event_handlers
from flexjoint_common.ros.io import JointStateDecoder, JointStateFields
from flexjoint_common.ros.params import (
    check_ros_types as _check_ros_types,
)
from flexjoint_common.ros.params import (
    file_and_overrides,
    non_ros_args,
    params_files,
)
from flexjoint_common.ros.signals import STOP, bound_teardown, init_ros
from flexjoint_common.schema import ConfigError, read_param_file, section_to_dict
from flexjoint_control.config import CONTROL_SECTIONS, ControlConfig
from flexjoint_control.task.plan import TaskPlan

__all__ = [
    "EXECUTORS",
    "SampleAssembler",
    "configure",
    "node_main",
    "params_files",
    "spin_until_shutdown",
]

_ROS_INTERNAL = frozenset({"use_sim_time", "start_type_description_service"})
EXECUTORS = ("events", "single")
NS = 1_000_000_000


# --- configuration ------------------------------------------------------------------------------
def _flatten(obj: Any, prefix: str) -> Iterator[tuple[str, Any]]:
    """(dotted name, ROS value) of a plain section (nothing for None or empty lists)."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield from _flatten(value, f"{prefix}.{key}" if prefix else str(key))
    elif obj is None or (isinstance(obj, list) and not obj):
        return
    else:
        yield prefix, obj


@dataclass(frozen=True, slots=True)
class NodeParam:
    """A node-level parameter: name, default, description, check (raises ConfigError)."""

    name: str
    default: Any
    doc: str
    check: Callable[[Any], Any] | None = None


def choice(name: str, choices: Sequence[str]) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if value not in choices:
            raise ConfigError(name, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    return check


def number(name: str, ge: float | None = None, gt: float | None = None) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(name, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(name, f"must be finite, got {value}")
        if ge is not None and value < ge:
            raise ConfigError(name, f"must be >= {ge:g}, got {value:g}")
        if gt is not None and value <= gt:
            raise ConfigError(name, f"must be > {gt:g}, got {value:g}")
        return value

    return check


def integer(name: str, ge: int) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, int) or value < ge:
            raise ConfigError(name, f"expected an integer >= {ge}, got {value!r}")
        return value

    return check


def string(name: str) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if not isinstance(value, str):
            raise ConfigError(name, f"expected a string, got {value!r}")
        return value

    return check


def boolean(name: str) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if not isinstance(value, bool):
            raise ConfigError(name, f"expected true or false, got {value!r}")
        return value

    return check


def common_params() -> list[NodeParam]:
    return [
        NodeParam(
            "config_file", "", "parameter file read first (core loader)", string("config_file")
        ),
        NodeParam(
            contract.QOS_RELIABILITY_PARAM,
            contract.QOS_RELIABLE,
            "reliability of every contract topic: reliable | best_effort",
            choice(contract.QOS_RELIABILITY_PARAM, contract.QOS_RELIABILITY_CHOICES),
        ),
    ]


def configure(
    node: Node, node_name: str, node_params: Sequence[NodeParam]
) -> tuple[ControlConfig, dict[str, Any], dict[str, Any]]:
    """(validated ControlConfig, node-level values, the merged raw parameters) of ``node``.

    ``node`` must be created with ``automatically_declare_parameters_from_overrides=True``.
    Raises ConfigError naming the key. The parameters are re-declared read-only with the
    validated values (schema defaults included).
    """
    given = {
        name: p.value
        for name, p in node.get_parameters_by_prefix("").items()
        if name not in _ROS_INTERNAL
    }
    known = {p.name for p in node_params}
    node_values = {k: given.pop(k) for k in list(given) if k in known}
    params = file_and_overrides(node_values.get("config_file", ""), node_name, given)
    cfg = ControlConfig(**build_sections(params, CONTROL_SECTIONS))
    cfg.validate()
    TaskPlan.from_config(cfg)  # the task is feasible (ConfigError naming the key otherwise)
    values = {}
    for p in node_params:
        value = node_values.get(p.name, p.default)
        values[p.name] = p.check(value) if p.check is not None else value

    for name in list(given) + list(node_values):
        node.undeclare_parameter(name)
    declared: list[tuple[str, Any, str]] = []
    for section in CONTROL_SECTIONS:
        for name, value in _flatten(section_to_dict(getattr(cfg, section)), section):
            declared.append((name, value, ""))
    declared += [(p.name, values[p.name], p.doc) for p in node_params]
    for name, value, doc in declared:
        node.declare_parameter(
            name, value, ParameterDescriptor(description=doc, read_only=True),
            ignore_override=True,
        )  # fmt: skip
    return cfg, values, params


# --- sample assembly ----------------------------------------------------------------------------
class SampleAssembler:
    """joint_states + motor_states + constraint_states of one stamp -> one complete sample.

    ``offer(slot, data)`` takes a raw message (slot 0, 1, 2 in that order of topics) and returns
    the three decoded :class:`JointStateFields` when the sample of its stamp is complete (and
    None otherwise). Incomplete samples older than a completed one are dropped and counted.
    ValueError for bytes that are not a JointState.
    """

    def __init__(self) -> None:
        self._decoders = (JointStateDecoder(), JointStateDecoder(), JointStateDecoder())
        self._pending: dict[int, list[JointStateFields | None]] = {}
        self.completed = 0
        self.dropped_incomplete = 0

    def offer(
        self, slot: int, data: bytes
    ) -> tuple[JointStateFields, JointStateFields, JointStateFields] | None:
        fields = self._decoders[slot](data)
        stamp = fields.stamp_ns
        pending = self._pending
        entry = pending.get(stamp)
        if entry is None:
            entry = pending[stamp] = [None, None, None]
            if len(pending) > 64:  # a topic stopped: keep the memory bounded
                oldest = min(pending)
                del pending[oldest]
                self.dropped_incomplete += 1
        entry[slot] = fields
        if entry[0] is None or entry[1] is None or entry[2] is None:
            return None
        del pending[stamp]
        if pending:
            for s in [s for s in pending if s < stamp]:
                del pending[s]
                self.dropped_incomplete += 1
        self.completed += 1
        return entry[0], entry[1], entry[2]

    def clear(self) -> None:
        self.dropped_incomplete += len(self._pending)
        self._pending.clear()


# --- executor and entry point -------------------------------------------------------------------
def make_executor(kind: str, context: Any = None) -> Any:
    """``events``: rclpy.experimental.EventsExecutor; ``single``: SingleThreadedExecutor."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def spin_until_shutdown(
    node: Node, executor: Any, tick: Callable[[int], bool] | None = None, period: float = 0.01
) -> None:
    """``spin_once`` in a loop (EventsExecutor's ``spin()`` was seen to hang on shutdown) until
    the context shuts down or ``tick(now_ns)`` (called between events, at least every
    ``period`` s) returns False."""
    ok = node.context.ok
    perf = time.perf_counter_ns
    next_tick = 0
    period_ns = int(period * NS)
    while ok() and not STOP:  # SIGINT/SIGTERM: end between callbacks (ros_signals)
        executor.spin_once(timeout_sec=period)
        if tick is not None:
            now = perf()
            if now >= next_tick:
                next_tick = now + period_ns
                if not tick(now):
                    break


def run_node(node: Node, executor_kind: str, tick: Callable[[int], bool], period: float) -> int:
    """A node's ``run()``: its own executor (the node's QoS event handlers dropped first:
    :mod:`flexjoint_common.ros.events`), :func:`spin_until_shutdown`, shut down; 0."""
    drop_event_handlers(node)
    executor = make_executor(executor_kind, node.context)
    executor.add_node(node)
    try:
        spin_until_shutdown(node, executor, tick, period=period)
    finally:
        executor.shutdown()
    return 0


def _fail(prog: str, message: str) -> int:
    print(f"{prog}: {message}", file=sys.stderr)
    return 2


def node_main(
    prog: str,
    description: str,
    make_node: Callable[[], Node],
    args: Sequence[str] | None = None,
) -> int:
    """init, build the node (ConfigError: exit 2), ``node.run()``; clean exit on SIGINT/SIGTERM.

    The exit status is what ``run()`` returns, else the node's ``exit_status`` attribute once
    ``close()`` ran (0 if it has none)."""
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description,
        epilog="ROS arguments follow --ros-args, e.g. --ros-args --params-file "
        "config/paper.yaml -p control.law:=rigid. Exit status 2 on an invalid configuration.",
    )
    parser.parse_args(non_ros_args(argv)[1:])
    for path in params_files(argv):
        try:
            _check_ros_types(read_param_file(Path(path), prog), "")
        except ConfigError as exc:
            return _fail(prog, f"invalid configuration: {path}: {exc}")
    try:
        init_ros(argv)
    except Exception as exc:  # rcl rejects the arguments or a parameter file
        return _fail(prog, f"invalid ROS arguments: {exc}")
    node = None
    status = 0
    try:
        try:
            with STOP.interrupting():  # a stop during the start-up: at once (ros.signals)
                node = make_node()
        except ConfigError as exc:
            return _fail(prog, f"invalid configuration: {exc}")
        status = int(node.run() or 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.close()
            finally:
                bound_teardown()  # closed: the middleware's teardown may not hang (ros.signals)
                node.destroy_node()
        rclpy.try_shutdown()
    if node is not None:  # e.g. the supervisor's bag could not be written: 1, after close()
        status = status or int(getattr(node, "exit_status", 0) or 0)
    return status


# --- the task: origin, phase machine, task_phase messages -------------------------------------
def phase_message(
    state: Any, stamp_ns: int, origin_ns: int, task_id: int
) -> dict[str, Any]:
    """task_phase JSON: the contract's ``cycle``, ``phase``, ``active``, ``stamp`` (the sample's
    stamp [s], the time base of the state topics) and the extra keys ``stamp_ns``, ``origin``
    (t₀ [s]), ``origin_ns`` (t₀ exactly), ``task`` (which task since the supervisor started:
    a new one after the arm restarted), ``task_time`` (t − t₀ [s]) and ``round``."""
    d = state.as_json_dict()
    d["task_time"] = d["stamp"]
    d["stamp"] = stamp_ns / NS
    d["stamp_ns"] = int(stamp_ns)
    d["origin"] = origin_ns / NS
    d["origin_ns"] = int(origin_ns)
    d["task"] = int(task_id)
    return d


def origin_of(data: Mapping[str, Any]) -> tuple[int, int] | None:
    """(task id, origin [ns]) of a task_phase message, or None if it carries none."""
    task, origin_ns = data.get("task"), data.get("origin_ns")
    if isinstance(origin_ns, bool) or not isinstance(origin_ns, int):
        origin = data.get("origin")
        if isinstance(origin, bool) or not isinstance(origin, (int, float)):
            return None
        origin_ns = round(float(origin) * NS)
    if isinstance(task, bool) or not isinstance(task, int):
        task = 0
    return task, origin_ns
