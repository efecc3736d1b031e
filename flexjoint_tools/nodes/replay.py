"""Replay node ``replay``: a bag's contract topics published again, with their recorded timing.

Operating manual (parameters, topics, states, logs): ``docs/NODES.md``, section ``replay``.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib
import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexjoint_bag import BagError, BagMessage, BagReader
from flexjoint_common import contract, msgdefs
from flexjoint_common.arm_markers import VIEW_TOPIC_TYPES
from flexjoint_common.ros.env import TOOL_DEFAULTS, apply_defaults
from flexjoint_common.ros.signals import bound_teardown

__all__ = [
    "NODE_NAME",
    "ReplayError",
    "ReplayPlan",
    "ReplayTopic",
    "add_arguments",
    "build_parser",
    "check_first_messages",
    "main",
    "make_plan",
    "run",
]

NODE_NAME = "replay"
_NS = 1_000_000_000
_POLL_NS = 50_000_000  # longest sleep between checks of the ROS context (signals)
_ACK_TIMEOUT_S = 5.0
_WARN_PERIOD_NS = 5 * _NS
#: CDR encapsulations rmw publishes (plain CDR, big / little endian), options 0.
_CDR_HEADERS = (b"\x00\x00", b"\x00\x01")
_MOTOR_COMMAND = "/" + contract.MOTOR_COMMAND
_JOINT_STATES = "/" + contract.JOINT_STATES


def _absolute(name: str) -> str:
    return name if name.startswith("/") else "/" + name


#: bag topic (absolute) -> the contract's name (relative to the namespace; /clock absolute)
_CONTRACT_BY_BAG_NAME = {_absolute(name): name for name in contract.TOPIC_TYPES}


class ReplayError(Exception):
    """A bag or a request that cannot be replayed; the message says why (exit status 2)."""


@dataclass(frozen=True, slots=True)
class ReplayTopic:
    """One replayed topic."""

    bag_name: str  # as stored in the bag ("/joint_states")
    publish_name: str  # the contract's name, relative to the namespace ("/clock" absolute)
    type: str  # pkg/msg/Type
    latched: bool  # task_phase: transient-local, depth 1
    count: int  # messages of the topic in the whole bag


@dataclass(frozen=True, slots=True)
class ReplayPlan:
    """What to replay, checked against the bag and the contract."""

    bag: Path
    topics: tuple[ReplayTopic, ...]
    rate: float  # > 0: log-time gaps are scaled by 1 / rate
    start_ns: int  # window start, log time [ns]
    end_ns: int | None  # window end (exclusive), log time [ns]; None: the bag's end
    loop: bool
    lockstep: bool

    @property
    def names(self) -> list[str]:
        return [t.bag_name for t in self.topics]


# --- checks (no ROS) ------------------------------------------------------------------------------
def make_plan(
    reader: BagReader,
    topics: Sequence[str] | None = None,
    rate: float = 1.0,
    start: float = 0.0,
    duration: float | None = None,
    *,
    loop: bool = False,
    lockstep: bool = False,
) -> ReplayPlan:
    """Check the request against the bag and the contract; ReplayError says what is wrong.

    ``topics`` default to every topic of the bag but the view's (``arm_markers``,
    ``robot_description``); each must be a contract topic recorded with the contract's type
    and the installed type hash.
    """
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ReplayError(f"--rate: must be a finite number > 0, got {rate!r}")
    if not (math.isfinite(start) and start >= 0):
        raise ReplayError(f"--start: must be >= 0 [s], got {start!r}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ReplayError(f"--duration: must be > 0 [s], got {duration!r}")
    where = f"bag {reader.directory}"
    available = ", ".join(reader.topics) or "none"
    if topics is None:  # the view's topics (a bring-up's markers, URDF) are not replayed
        wanted = [t for t in reader.topics if t.lstrip("/") not in VIEW_TOPIC_TYPES]
        if not wanted:
            raise ReplayError(f"{where} holds no topic")
    else:
        wanted = []
        for name in topics:
            if not isinstance(name, str) or not name.strip("/"):
                raise ReplayError(f"--topics: invalid topic name {name!r}")
            full = _absolute(name)
            if full not in wanted:
                wanted.append(full)
        missing = [t for t in wanted if t not in reader.topics]
        if missing:
            raise ReplayError(
                f"{where} has no topic {', '.join(missing)} (its topics: {available})"
            )
    selected = []
    for name in wanted:
        info = reader.topics[name]
        contract_name = _CONTRACT_BY_BAG_NAME.get(name)
        if contract_name is None:
            raise ReplayError(
                f"{where}: topic {name} is not a topic of the contract (CONTRACT.md: "
                f"{', '.join(sorted(_CONTRACT_BY_BAG_NAME))}); a foreign bag is not replayed"
                + ("" if topics is not None else " (choose topics with --topics)")
            )
        expected = contract.TOPIC_TYPES[contract_name]
        if info.type != expected:
            raise ReplayError(
                f"{where}: topic {name} has type {info.type or '(unknown)'}; the contract's is "
                f"{expected}"
            )
        installed = msgdefs.type_hash(expected)
        if info.type_hash != installed:
            raise ReplayError(
                f"{where}: topic {name} ({expected}) was recorded with type hash "
                f"{info.type_hash or '(none)'}, not the installed definition's {installed}: "
                "the message definition differs, its bytes would be garbage to subscribers"
            )
        selected.append(
            ReplayTopic(
                bag_name=name,
                publish_name=contract_name,
                type=expected,
                latched=contract_name == contract.TASK_PHASE,
                count=info.count,
            )
        )
    names = {t.bag_name for t in selected}
    if lockstep:
        if _MOTOR_COMMAND not in names:
            raise ReplayError("--lockstep paces motor_command: add it to --topics")
        if _JOINT_STATES in names:
            raise ReplayError(
                "--lockstep waits on the arm's joint_states: it cannot replay joint_states too"
            )
        if loop:
            raise ReplayError("--lockstep and --loop exclude each other (stamps would repeat)")
    begin = reader.start_time_ns
    start_ns = begin + round(start * _NS)
    if reader.message_count and start_ns > reader.end_time_ns:
        length = (reader.end_time_ns - begin) / _NS
        raise ReplayError(f"--start {start:g} s is past the end of {where} ({length:.3f} s long)")
    end_ns = None if duration is None else start_ns + max(1, round(duration * _NS))
    return ReplayPlan(Path(reader.directory), tuple(selected), float(rate), start_ns, end_ns,
                      loop, lockstep)  # fmt: skip


def _message_class(type_name: str) -> Any:
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _check_payload(topic: str, payload: bytes, index: int) -> None:
    if len(payload) < 4 or payload[:2] not in _CDR_HEADERS:
        raise ReplayError(
            f"message {index} of {topic} is not CDR (encapsulation {payload[:4].hex() or 'none'})"
            "; stopped before publishing it"
        )


def check_first_messages(reader: BagReader, plan: ReplayPlan) -> None:
    """The first message of each replayed topic must deserialize as its type (rclpy)."""
    from rclpy.serialization import deserialize_message

    for topic in plan.topics:
        first = next(iter(reader.messages([topic.bag_name], raw=True)), None)
        if first is None:
            continue
        _check_payload(topic.bag_name, first.msg, 0)
        try:
            deserialize_message(first.msg, _message_class(topic.type))
        except Exception as exc:  # rclpy raises plain exceptions on bad bytes
            raise ReplayError(
                f"bag {reader.directory}: the first message of {topic.bag_name} is not a "
                f"{topic.type}: {exc}"
            ) from None


def _window(reader: BagReader, plan: ReplayPlan) -> Iterator[BagMessage]:
    for m in reader.messages(plan.names, raw=True):
        if m.log_time_ns < plan.start_ns:
            continue
        if plan.end_ns is not None and m.log_time_ns >= plan.end_ns:
            break  # file order is log-time order for flexjoint's writers
        yield m


def _timer_slack(ns: int = 1000) -> None:
    """Lower this thread's timer slack (Linux; default 50 µs) so sleeps end on time."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


# --- the node -------------------------------------------------------------------------------------
class _ShutdownError(Exception):
    """The ROS context was shut down (SIGINT / SIGTERM)."""


class Replayer:
    """Publishes a :class:`ReplayPlan` from a bag with an rclpy node (composition, not a Node
    subclass, so that this module imports without ROS).

    Each message is published at its deadline ``base + (log_time - start) / rate`` on
    ``clock_ns`` (a monotonic clock [ns]); :meth:`_pause` waits on it. Both are attributes so
    that a test can drive the pacing with a clock of its own.
    """

    clock_ns = staticmethod(time.perf_counter_ns)

    def __init__(self, reader: BagReader, plan: ReplayPlan, context: Any, namespace: str = "",
                 reliability: str = contract.QOS_RELIABLE) -> None:  # fmt: skip
        import rclpy
        from rclpy.experimental import EventsExecutor

        from flexjoint_common.ros.events import drop_event_handlers
        from flexjoint_common.ros.io import contract_qos, task_phase_qos

        self.reader, self.plan, self.context = reader, plan, context
        if namespace:  # refused before rcl builds a node (which would warn)
            from rclpy.validate_namespace import validate_namespace

            validate_namespace(namespace if namespace.startswith("/") else "/" + namespace)
        self.node = rclpy.create_node(NODE_NAME, namespace=namespace, context=context)
        self.node.declare_parameter(contract.QOS_RELIABILITY_PARAM, reliability)
        reliability = self.node.get_parameter(contract.QOS_RELIABILITY_PARAM).value
        qos = contract_qos(reliability)  # ValueError on a bad value
        self.reliable = reliability == contract.QOS_RELIABLE
        self.publishers = {
            t.bag_name: self.node.create_publisher(
                _message_class(t.type), t.publish_name, task_phase_qos() if t.latched else qos
            )
            for t in plan.topics
        }
        self._arm_stamp_ns = -1
        self._arm_sub = None
        if plan.lockstep:
            from sensor_msgs.msg import JointState

            self._arm_sub = self.node.create_subscription(
                JointState, contract.JOINT_STATES, self._on_arm_sample, qos, raw=True
            )
        drop_event_handlers(self.node)  # no QoS event reaches the events executor (ros.events)
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        self.published = 0

    # -- callbacks -------------------------------------------------------------------------------
    def _on_arm_sample(self, data: bytes) -> None:
        from flexjoint_common.ros.io import command_from_cdr

        try:
            stamp_ns = command_from_cdr(data)[4]  # the header stamp of a JointState
        except ValueError:
            return
        if stamp_ns > self._arm_stamp_ns:
            self._arm_stamp_ns = stamp_ns

    # -- waiting ---------------------------------------------------------------------------------
    def _check_ok(self) -> None:
        if not self.context.ok():
            raise _ShutdownError

    def _pause(self, left_ns: int) -> None:
        """Sleep up to ``left_ns`` (and at most _POLL_NS); spin if callbacks are needed."""
        timeout = min(left_ns, _POLL_NS) / _NS
        if self._arm_sub is not None:
            self.executor.spin_once(timeout_sec=timeout)
        else:
            time.sleep(timeout)

    def _sleep_until(self, deadline_ns: int) -> None:
        while True:
            self._check_ok()
            left = deadline_ns - self.clock_ns()
            if left <= 0:
                return
            self._pause(left)

    def wait_for_peers(self, subscribers: bool) -> None:
        """Until every publisher is matched (``subscribers``), and in lockstep the arm is."""
        log = self.node.get_logger()
        pending = {name: pub for name, pub in self.publishers.items()
                   if subscribers or (self.plan.lockstep and name == _MOTOR_COMMAND)}  # fmt: skip
        warn_at = time.perf_counter_ns()
        while True:
            self._check_ok()
            missing = [n for n, p in pending.items() if p.get_subscription_count() == 0]
            if self._arm_sub is not None and self._arm_sub.get_publisher_count() == 0:
                missing.append(f"{_JOINT_STATES} (a publisher: the arm)")
            if not missing:
                return
            if time.perf_counter_ns() >= warn_at:
                log.info(f"waiting for subscribers on {', '.join(missing)}")
                warn_at += _WARN_PERIOD_NS
            self._pause(_POLL_NS // 2)

    def _wait_for_arm(self, stamp_ns: int) -> None:
        """Lockstep: until the arm has published the sample stamped ``stamp_ns``."""
        log = self.node.get_logger()
        warn_at = time.perf_counter_ns() + _WARN_PERIOD_NS
        while self._arm_stamp_ns < stamp_ns:
            self._check_ok()
            self.executor.spin_once(timeout_sec=_POLL_NS / _NS)
            if time.perf_counter_ns() >= warn_at:
                log.warn(
                    f"waiting for the arm's sample at t = {stamp_ns / _NS:.6f} s (latest seen: "
                    f"{max(self._arm_stamp_ns, 0) / _NS:.6f} s)"
                )
                warn_at += _WARN_PERIOD_NS

    # -- playing ---------------------------------------------------------------------------------
    def play(self) -> None:
        """Publish the window (again and again with ``loop``) at its deadlines."""
        from flexjoint_common.ros.io import command_from_cdr

        plan = self.plan
        _timer_slack()
        base = self.clock_ns()
        first_command = True
        while True:
            first_log = last_log = None
            n = 0
            for m in _window(self.reader, plan):
                if first_log is None:
                    first_log = m.log_time_ns
                last_log = m.log_time_ns
                self._sleep_until(base + round((m.log_time_ns - plan.start_ns) / plan.rate))
                payload = m.msg
                _check_payload(m.topic, payload, n)
                if plan.lockstep and m.topic == _MOTOR_COMMAND:
                    try:
                        stamp_ns = command_from_cdr(payload)[4]
                    except ValueError as exc:
                        raise ReplayError(f"message {n} of {m.topic}: {exc}") from None
                    if not first_command:
                        self._wait_for_arm(stamp_ns)
                    first_command = False
                self._check_ok()
                self.publishers[m.topic].publish(payload)
                self.published += 1
                n += 1
            if not plan.loop or first_log is None:
                return
            # next pass: after the window's length, the recording's mean gap repeated
            if plan.end_ns is not None:
                span = plan.end_ns - plan.start_ns
            else:
                gap = (last_log - first_log) / (n - 1) if n > 1 else _NS
                span = last_log - plan.start_ns + gap
            base += round(span / plan.rate)

    def finish(self) -> None:
        """Wait (bounded) for reliable deliveries, so that the last messages are not lost."""
        if not (self.reliable and self.context.ok()):
            return
        from rclpy.duration import Duration

        for pub in self.publishers.values():
            pub.wait_for_all_acked(Duration(seconds=_ACK_TIMEOUT_S))

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


# --- entry points ---------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The replay's arguments (shared by ``replay`` and ``flexjoint replay``)."""
    p.add_argument("bag", type=Path, help="bag directory (or its .mcap file); give it first")
    p.add_argument("--topics", nargs="+", metavar="T", default=None,
                   help="topics to replay, e.g. motor_command (default: every topic of the bag)")
    p.add_argument("--rate", type=float, default=1.0, metavar="R",
                   help="speed: recorded log-time gaps scaled by 1/R (R > 0; default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end of the window")
    p.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag (log time)")
    p.add_argument("--duration", type=float, default=None, metavar="D",
                   help="replay D seconds of log time (default: to the end)")
    p.add_argument("--lockstep", action="store_true",
                   help="publish each motor_command once the arm's joint_states has reached "
                   "its stamp (for the simulator's lockstep mode)")
    p.add_argument("--wait-for-subscribers", action="store_true",
                   help="start once every replayed topic has a subscriber")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="namespace the contract's topics are published in (default: none)")
    p.add_argument("--qos-reliability", choices=contract.QOS_RELIABILITY_CHOICES,
                   default=contract.QOS_RELIABLE, help="reliability of every topic (CONTRACT.md)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description="Replay a bag's contract topics (recorded bytes, recorded timing).",
        epilog="ROS arguments follow --ros-args (e.g. -r __ns:=/arm, -p qos_reliability:="
        "best_effort). Exit status 2 for a foreign or mismatched bag (nothing is published).",
    )
    add_arguments(parser)
    return parser


def _fail(message: str) -> int:
    print(f"{NODE_NAME}: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace, ros_args: Sequence[str] | None = None) -> int:
    """Check, then replay; the exit status (0 done or interrupted, 2 refused)."""
    try:
        reader = BagReader(args.bag)
        reader.require_complete()
        plan = make_plan(reader, args.topics, args.rate, args.start, args.duration,
                         loop=args.loop, lockstep=args.lockstep)  # fmt: skip
        check_first_messages(reader, plan)
    except (BagError, ReplayError) as exc:
        return _fail(str(exc))

    import rclpy
    from rclpy.exceptions import NameValidationException, ParameterException
    from rclpy.executors import ExternalShutdownException

    # this machine only unless the environment says otherwise (README, "Running across
    # machines": ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET or ROS_STATIC_PEERS open it), and
    # synchronous publication (flexjoint_common.ros.env)
    apply_defaults(TOOL_DEFAULTS)
    try:  # the default context: rclpy's SIGINT / SIGTERM handlers shut it down
        rclpy.init(args=list(ros_args) if ros_args is not None else [NODE_NAME])
    except Exception as exc:  # rcl rejects the ROS arguments
        return _fail(f"invalid ROS arguments: {exc}")
    context = rclpy.get_default_context()
    replayer = None
    status = 0
    try:
        try:
            replayer = Replayer(reader, plan, context, args.namespace, args.qos_reliability)
        except (ValueError, NameValidationException, ParameterException) as exc:
            return _fail(str(exc).splitlines()[0])  # bad namespace, qos_reliability
        log = replayer.node.get_logger()
        span = "" if plan.end_ns is None else f" for {(plan.end_ns - plan.start_ns) / _NS:g} s"
        log.info(
            f"replaying {', '.join(t.bag_name for t in plan.topics)} from {plan.bag} at rate "
            f"{plan.rate:g}, from {(plan.start_ns - reader.start_time_ns) / _NS:g} s{span}"
            + (", lockstep" if plan.lockstep else "") + (", looping" if plan.loop else "")
        )
        replayer.wait_for_peers(args.wait_for_subscribers)
        replayer.play()
        replayer.finish()
        if replayer.published == 0:
            return _fail(f"no message of {', '.join(plan.names)} in the window")
        log.info(f"replayed {replayer.published} messages")
    except ReplayError as exc:
        if replayer is not None:  # stopped midway (garbage in the bag): what went out arrives
            replayer.finish()
        status = _fail(str(exc))
    except (_ShutdownError, KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        bound_teardown()  # the middleware's teardown may not hang (ros.signals)
        if replayer is not None:
            replayer.destroy()
        rclpy.try_shutdown()
    return status


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run flexjoint replay BAG [...] [--ros-args ...]``; returns the exit status."""
    argv = list(sys.argv if args is None else args)
    from rclpy.utilities import remove_ros_args

    try:
        plain = remove_ros_args(args=argv)
    except Exception as exc:
        return _fail(f"invalid ROS arguments: {exc}")
    ns = build_parser().parse_args(plain[1:])
    return run(ns, ros_args=argv)


if __name__ == "__main__":
    sys.exit(main())
