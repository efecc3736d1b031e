"""Contract messages <-> core values (CONTRACT.md): the one place that converts them.

Imports message packages (and ``rclpy.qos``), so only nodes import this module. Both sides of the
contract use it: the arm (:class:`SampleSerializer` / :class:`SampleMessages`,
:func:`command_from_cdr` / :func:`command_from_msg`, :class:`DiagnosticsMessage`) and its
consumers (:func:`sample_from_msgs`, :class:`CommandMessage`, :func:`status_from_diagnostics`,
:func:`task_phase_msg`, ...).

The ``*Message`` classes preallocate one message each and refill it on every call (they run at
1 kHz): a returned message is valid until the next call on the same object, which is what
``publish`` needs (rclpy serialises synchronously). The hot paths of the simulator skip message
objects: :class:`SampleSerializer` writes CDR bytes (``publish(bytes)``, via
:mod:`flexjoint_common.msgdefs.cdr`) and :func:`command_from_cdr` reads a ``raw=True``
subscription's bytes. Measured on the 2-core dev VM, hot loop, the four state topics of one
step: ``SampleMessages.fill`` 3.9 µs + 4 message publishes × 4.8 µs = 23 µs, against
``SampleSerializer.serialize`` 5.8 µs + 4 raw publishes × 1.3 µs = 11 µs; one command:
``command_from_cdr`` 3.2 µs against 11.7 µs through rclpy's deserialisation. Stamps are
integer ns at this boundary.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, WrenchStamped
from numpy.typing import NDArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from flexjoint_common.contract import (
    ARM_DIAGNOSTIC_NAME,
    FAULT,
    JOINT_STATES,
    QOS_BEST_EFFORT,
    QOS_RELIABILITY_CHOICES,
    QOS_RELIABLE,
    QOS_TRANSIENT_LOCAL,
    RUNNING,
    TASK_PHASE,
    WORLD_FRAME,
    is_arm_status,
    topic_qos,
)
from flexjoint_common.msgdefs.cdr import (
    encode_clock,
    encode_float64,
    encode_joint_state,
    encode_point_stamped,
    encode_string,
    encode_wrench_stamped,
)
from flexjoint_common.sample import Sample

__all__ = [
    "ClockMessage",
    "CommandMessage",
    "DiagnosticsMessage",
    "JointStateDecoder",
    "JointStateFields",
    "SampleMessages",
    "SampleSerializer",
    "command_from_cdr",
    "command_from_msg",
    "command_to_cdr",
    "contract_qos",
    "float64_from_cdr",
    "joint_state_from_cdr",
    "lyapunov_cdr",
    "lyapunov_msg",
    "ns_to_time",
    "point_cdr",
    "point_msg",
    "sample_from_fields",
    "sample_from_msgs",
    "stamp_ns_from_cdr",
    "stamp_ns_of",
    "status_from_diagnostics",
    "string_from_cdr",
    "task_phase_cdr",
    "task_phase_from_msg",
    "task_phase_msg",
    "task_phase_qos",
    "time_to_ns",
]

Array = NDArray[np.float64]
_NS = 1_000_000_000


# --- QoS ----------------------------------------------------------------------------------------
def _rclpy_qos(topic: str, reliability: str) -> QoSProfile:
    """The rclpy profile of ``topic`` in the contract's table (:func:`contract.topic_qos`)."""
    durability, depth = topic_qos(topic)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=(
            ReliabilityPolicy.BEST_EFFORT
            if reliability == QOS_BEST_EFFORT
            else ReliabilityPolicy.RELIABLE
        ),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL
            if durability == QOS_TRANSIENT_LOCAL
            else DurabilityPolicy.VOLATILE
        ),
    )


def contract_qos(reliability: str = QOS_RELIABLE) -> QoSProfile:
    """The contract's topic QoS: keep-last 10, volatile, ``reliable`` or ``best_effort``."""
    if reliability not in QOS_RELIABILITY_CHOICES:
        raise ValueError(
            f"qos_reliability: must be one of {', '.join(QOS_RELIABILITY_CHOICES)}; "
            f"got {reliability!r}"
        )
    return _rclpy_qos(JOINT_STATES, reliability)


def task_phase_qos() -> QoSProfile:
    """``task_phase``: reliable, transient-local, keep-last 1 (late joiners get the phase)."""
    return _rclpy_qos(TASK_PHASE, QOS_RELIABLE)


# --- stamps -------------------------------------------------------------------------------------
def ns_to_time(stamp_ns: int) -> Time:
    """builtin_interfaces/Time of an integer ns stamp (≥ 0)."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return Time(sec=sec, nanosec=nanosec)


def time_to_ns(t: Time) -> int:
    """Integer ns of a builtin_interfaces/Time."""
    return t.sec * _NS + t.nanosec


def stamp_ns_of(msg: Any) -> int:
    """Integer ns of ``msg.header.stamp``."""
    s = msg.header.stamp
    return s.sec * _NS + s.nanosec


def _set_stamp(header: Any, stamp_ns: int) -> None:
    sec, nanosec = divmod(stamp_ns, _NS)
    header.stamp.sec = sec
    header.stamp.nanosec = nanosec


# --- the arm's state topics ---------------------------------------------------------------------
class SampleMessages:
    """joint_states, motor_states, constraint_states, contact_wrench of one Sample, one stamp.

    Parameters
    ----------
    joint_names, constraint_names
        The configuration's names, in the order of the Sample's arrays.
    frame_id
        Frame of contact_wrench (the contract's ``world``).
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        constraint_names: Sequence[str],
        frame_id: str = WORLD_FRAME,
    ) -> None:
        self.joint_names = tuple(joint_names)
        self.constraint_names = tuple(constraint_names)
        self.joint_states = JointState()
        self.motor_states = JointState()
        self.constraint_states = JointState()
        self.contact_wrench = WrenchStamped()
        self.joint_states.name = list(self.joint_names)
        self.motor_states.name = list(self.joint_names)
        self.constraint_states.name = list(self.constraint_names)
        self.contact_wrench.header.frame_id = frame_id
        self._n = len(self.joint_names)
        self._m = len(self.constraint_names)
        self._stamps = [
            m.header.stamp for m in (self.joint_states, self.motor_states, self.constraint_states)
        ] + [self.contact_wrench.header.stamp]
        self._force = self.contact_wrench.wrench.force

    def fill(
        self, sample: Sample, stamp_ns: int, U: Array | None = None
    ) -> tuple[JointState, JointState, JointState, WrenchStamped]:
        """Fill the four messages from ``sample`` with header stamp ``stamp_ns``.

        ``U`` overrides ``motor_states.effort`` (default ``sample.U``). Raises ValueError if an
        array's size does not match the names.
        """
        U = sample.U if U is None else U
        if len(sample.q) != self._n or len(U) != self._n or len(sample.gap) != self._m:
            raise ValueError(
                f"Sample sizes (q {len(sample.q)}, U {len(U)}, gap {len(sample.gap)}) do not "
                f"match {self._n} joints and {self._m} constraints"
            )
        sec, nanosec = divmod(int(stamp_ns), _NS)
        js, ms = self.joint_states, self.motor_states
        cs, w = self.constraint_states, self.contact_wrench
        for stamp in self._stamps:
            stamp.sec = sec
            stamp.nanosec = nanosec
        js.position = sample.q.tolist()
        js.velocity = sample.dq.tolist()
        js.effort = sample.tau_spring.tolist()
        ms.position = sample.theta.tolist()
        ms.velocity = sample.dtheta.tolist()
        ms.effort = U.tolist() if isinstance(U, np.ndarray) else [float(u) for u in U]
        cs.position = sample.gap.tolist()
        cs.velocity = sample.dgap.tolist()
        cs.effort = sample.lambda_.tolist()
        force = self._force
        force.x, force.y = sample.wrench.tolist()[:2]
        return js, ms, cs, w


class SampleSerializer:
    """The same four messages as :class:`SampleMessages`, as CDR bytes (``publish(bytes)``).

    Publishing serialized bytes skips rclpy's message conversion: about half the cost of the
    four publishes at 1 kHz. The bytes deserialize to exactly what :meth:`SampleMessages.fill`
    builds (``test/test_ros_io.py``).
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        constraint_names: Sequence[str],
        frame_id: str = WORLD_FRAME,
    ) -> None:
        self.joint_names = tuple(joint_names)
        self.constraint_names = tuple(constraint_names)
        self.frame_id = frame_id
        self._n = len(self.joint_names)
        self._m = len(self.constraint_names)

    def serialize(
        self, sample: Sample, stamp_ns: int, U: Array | None = None
    ) -> tuple[bytes, bytes, bytes, bytes]:
        """CDR of (joint_states, motor_states, constraint_states, contact_wrench)."""
        U = sample.U if U is None else U
        if len(sample.q) != self._n or len(U) != self._n or len(sample.gap) != self._m:
            raise ValueError(
                f"Sample sizes (q {len(sample.q)}, U {len(U)}, gap {len(sample.gap)}) do not "
                f"match {self._n} joints and {self._m} constraints"
            )
        stamp_ns = int(stamp_ns)
        joints, cons = self.joint_names, self.constraint_names
        u = U.tolist() if isinstance(U, np.ndarray) else [float(x) for x in U]
        fx, fy = sample.wrench.tolist()[:2]
        return (
            encode_joint_state(
                stamp_ns, "", joints, sample.q.tolist(), sample.dq.tolist(),
                sample.tau_spring.tolist(),
            ),
            encode_joint_state(
                stamp_ns, "", joints, sample.theta.tolist(), sample.dtheta.tolist(), u
            ),
            encode_joint_state(
                stamp_ns, "", cons, sample.gap.tolist(), sample.dgap.tolist(),
                sample.lambda_.tolist(),
            ),
            encode_wrench_stamped(stamp_ns, self.frame_id, (fx, fy, 0.0)),
        )  # fmt: skip

    @staticmethod
    def clock(stamp_ns: int) -> bytes:
        """CDR of rosgraph_msgs/Clock."""
        return encode_clock(int(stamp_ns))


def _by_name(msg: JointState, names: Sequence[str], field: str) -> Array:
    values = getattr(msg, field)
    if list(msg.name) == list(names):
        if len(values) != len(names):
            raise ValueError(f"{field}: {len(values)} values for {len(names)} names")
        return np.array(values, dtype=float)
    index = {s: i for i, s in enumerate(msg.name)}
    try:
        return np.array([values[index[s]] for s in names], dtype=float)
    except (KeyError, IndexError) as exc:
        raise ValueError(f"{field}: no value for {exc} (names {list(msg.name)})") from None


def sample_from_msgs(
    joint_states: JointState,
    motor_states: JointState,
    constraint_states: JointState,
    contact_wrench: WrenchStamped | None,
    joint_names: Sequence[str],
    constraint_names: Sequence[str],
) -> Sample:
    """The Sample a consumer sees, matched by name into the configuration's order.

    Raises ValueError if a name is missing or a size is wrong. ``t`` is the joint_states stamp.
    """
    q = _by_name(joint_states, joint_names, "position")
    dq = _by_name(joint_states, joint_names, "velocity")
    tau = _by_name(joint_states, joint_names, "effort")
    theta = _by_name(motor_states, joint_names, "position")
    dtheta = _by_name(motor_states, joint_names, "velocity")
    U = _by_name(motor_states, joint_names, "effort")
    gap = _by_name(constraint_states, constraint_names, "position")
    dgap = _by_name(constraint_states, constraint_names, "velocity")
    lambda_ = _by_name(constraint_states, constraint_names, "effort")
    if contact_wrench is None:
        wrench = np.zeros(2)
    else:
        f = contact_wrench.wrench.force
        wrench = np.array([f.x, f.y])
    t = stamp_ns_of(joint_states) / _NS
    return Sample(t, q, dq, tau, theta, dtheta, U, gap, dgap, lambda_, wrench)


# --- motor_command --------------------------------------------------------------------------------
def command_from_msg(msg: JointState) -> tuple[list[str], Any, int, int, int]:
    """(names, effort, position_len, velocity_len, stamp_ns): what CommandGate.offer takes."""
    return msg.name, msg.effort, len(msg.position), len(msg.velocity), stamp_ns_of(msg)


_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_CDR_LE = b"\x00\x01"  # encapsulation of little-endian plain CDR (what ROS 2 rmw's publish)


def _cdr_string(buf: memoryview, off: int) -> tuple[str, int]:
    off = (off + 3) & ~3
    (n,) = _U32.unpack_from(buf, off)
    start = off + 4
    end = start + n
    if n == 0 or end > len(buf) or buf[end - 1] != 0:
        raise ValueError("malformed CDR string")
    return str(buf[start : end - 1], "utf-8"), end


def _cdr_doubles(buf: memoryview, off: int) -> tuple[Any, int]:
    off = (off + 3) & ~3
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if n == 0:
        return (), off
    off = (off + 7) & ~7
    end = off + 8 * n
    if end > len(buf):
        raise ValueError(f"malformed CDR: {n} doubles past the end")
    return np.frombuffer(buf, dtype="<f8", count=n, offset=off), end


def command_from_cdr(data: bytes) -> tuple[list[str], Any, int, int, int]:
    """:func:`command_from_msg` of a serialized JointState (a ``raw=True`` subscription).

    Parses little-endian CDR directly (no message object, ~5x cheaper than rclpy's
    deserialisation); anything else goes through ``rclpy.serialization``. Raises ValueError if
    the bytes are not a JointState.
    """
    if data[:2] != _CDR_LE:
        try:
            msg = deserialize_message(data, JointState)
        except Exception as exc:
            raise ValueError(f"not a serialized sensor_msgs/JointState: {exc}") from None
        return command_from_msg(msg)
    stamp_ns, names, position, velocity, effort = _parse_joint_state_cdr(data)
    return names, effort, len(position), len(velocity), stamp_ns


def _parse_joint_state_cdr(data: bytes) -> tuple[int, list[str], Array, Array, Array]:
    """(stamp_ns, names, position, velocity, effort) of little-endian CDR JointState bytes."""
    buf = memoryview(data)[4:]  # CDR alignment counts from after the encapsulation
    try:
        sec, nanosec = _TIME.unpack_from(buf, 0)
        _, off = _cdr_string(buf, 8)  # frame_id
        off = (off + 3) & ~3
        (count,) = _U32.unpack_from(buf, off)
        off += 4
        if count > len(buf):
            raise ValueError(f"malformed CDR: {count} names")
        names = []
        for _ in range(count):
            name, off = _cdr_string(buf, off)
            names.append(name)
        position, off = _cdr_doubles(buf, off)
        velocity, off = _cdr_doubles(buf, off)
        effort, off = _cdr_doubles(buf, off)
    except (struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"malformed CDR JointState: {exc}") from None
    return sec * _NS + nanosec, names, position, velocity, effort


class CommandMessage:
    """motor_command (JointState) for fixed joint names; ``fill(U, stamp_ns)`` refills it."""

    def __init__(self, joint_names: Sequence[str]) -> None:
        self.joint_names = tuple(joint_names)
        self.msg = JointState()
        self.msg.name = list(self.joint_names)

    def fill(self, U: Array | Sequence[float], stamp_ns: int) -> JointState:
        values = np.asarray(U, dtype=float)
        if values.shape != (len(self.joint_names),):
            raise ValueError(f"U has shape {values.shape}, expected ({len(self.joint_names)},)")
        _set_stamp(self.msg.header, int(stamp_ns))
        self.msg.effort = values.tolist()
        return self.msg


# --- clock and diagnostics ----------------------------------------------------------------------
class ClockMessage:
    """rosgraph_msgs/Clock, refilled per step."""

    def __init__(self) -> None:
        self.msg = Clock()

    def fill(self, stamp_ns: int) -> Clock:
        sec, nanosec = divmod(int(stamp_ns), _NS)
        self.msg.clock.sec = sec
        self.msg.clock.nanosec = nanosec
        return self.msg


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


class DiagnosticsMessage:
    """diagnostic_msgs/DiagnosticArray with one status for the arm, from ``CommandGate.status()``.

    Level: OK when running, WARN when waiting, ERROR when in fault; ``message`` is the state (and
    the fault reason). Every value is a string (floats with 6 significant digits).
    """

    def __init__(self, name: str = ARM_DIAGNOSTIC_NAME, hardware_id: str = "flexjoint_sim") -> None:
        self.name = name
        self.hardware_id = hardware_id

    def fill(self, status: Mapping[str, Any], stamp_ns: int) -> DiagnosticArray:
        state = str(status.get("state", ""))
        reason = str(status.get("fault_reason", ""))
        st = DiagnosticStatus()
        st.name = self.name
        st.hardware_id = self.hardware_id
        if state == RUNNING:
            st.level = DiagnosticStatus.OK
        elif state == FAULT:
            st.level = DiagnosticStatus.ERROR
        else:
            st.level = DiagnosticStatus.WARN
        st.message = f"{state}: {reason}" if reason else state
        st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in status.items()]
        arr = DiagnosticArray()
        _set_stamp(arr.header, int(stamp_ns))
        arr.status = [st]
        return arr


def status_from_diagnostics(
    msg: DiagnosticArray, name: str = ARM_DIAGNOSTIC_NAME
) -> dict[str, str] | None:
    """The key/value pairs of the status called ``name`` (strings), or None if absent.

    The arm's status (``name`` = ``arm``) is found under either of its contract names, ``arm``
    or diagnostic_updater's ``<node name>: arm``.
    """
    arm = name == ARM_DIAGNOSTIC_NAME
    for st in msg.status:
        if st.name == name or (arm and is_arm_status(st.name)):
            return {kv.key: kv.value for kv in st.values}
    return None


# --- controller and supervisor topics -----------------------------------------------------------
def lyapunov_msg(V: float) -> Float64:
    """std_msgs/Float64 holding V of eq. (6)."""
    return Float64(data=float(V))


def point_msg(
    p: Sequence[float] | Array, stamp_ns: int, frame_id: str = WORLD_FRAME
) -> PointStamped:
    """geometry_msgs/PointStamped of a planar point (x, y) [m] (ee_reference, ee_nominal)."""
    msg = PointStamped()
    _set_stamp(msg.header, int(stamp_ns))
    msg.header.frame_id = frame_id
    msg.point.x = float(p[0])
    msg.point.y = float(p[1])
    return msg


def task_phase_msg(cycle: int, phase: str, active: Sequence[str], t: float) -> String:
    """std_msgs/String with the contract's JSON ``{"cycle", "phase", "active", "stamp"}``."""
    return String(
        data=json.dumps(
            {"cycle": int(cycle), "phase": str(phase), "active": list(active), "stamp": float(t)}
        )
    )


def task_phase_from_msg(msg: String) -> dict[str, Any]:
    """Parse a task_phase message; ValueError if it is not the contract's JSON object."""
    try:
        data = json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise ValueError(f"task_phase: invalid JSON: {exc}") from None
    if not isinstance(data, dict) or not {"cycle", "phase", "active", "stamp"} <= data.keys():
        raise ValueError(f"task_phase: expected cycle, phase, active, stamp; got {msg.data!r}")
    return data


# --- consumers' fast paths: raw (``raw=True``) subscriptions and ``publish(bytes)`` ---------------
# The controller and the supervisor read the arm's samples at 1 kHz; like command_from_cdr for
# the arm, these parse little-endian CDR directly (a few µs per message, against ~14 µs through
# rclpy's deserialisation plus ~10 µs for sample_from_msgs) and fall back to rclpy otherwise.


class JointStateFields(NamedTuple):
    """The fields of a serialized JointState: stamp [ns], names, and the three arrays."""

    stamp_ns: int
    name: list[str]
    position: Array
    velocity: Array
    effort: Array


def _as_array(values: Any) -> Array:
    return values if isinstance(values, np.ndarray) else np.asarray(values, dtype=float)


def joint_state_from_cdr(data: bytes) -> JointStateFields:
    """The fields of a serialized sensor_msgs/JointState (a ``raw=True`` subscription's bytes).

    The arrays are read-only views of ``data``. Raises ValueError if the bytes are not a
    JointState.
    """
    if data[:2] != _CDR_LE:
        try:
            msg = deserialize_message(data, JointState)
        except Exception as exc:
            raise ValueError(f"not a serialized sensor_msgs/JointState: {exc}") from None
        return JointStateFields(
            stamp_ns_of(msg), list(msg.name), _as_array(msg.position),
            _as_array(msg.velocity), _as_array(msg.effort),
        )  # fmt: skip
    stamp_ns, names, position, velocity, effort = _parse_joint_state_cdr(data)
    empty = np.empty(0)
    return JointStateFields(
        stamp_ns,
        names,
        position if len(position) else empty,
        velocity if len(velocity) else empty,
        effort if len(effort) else empty,
    )


class JointStateDecoder:
    """:func:`joint_state_from_cdr` with a one-entry layout cache, for one topic at 1 kHz.

    A message of the previous one's layout (same size, frame, names and array sizes: the bytes
    between the stamp and the doubles are compared) is read at fixed offsets, ~5x faster;
    anything else takes the full parse, which refreshes the cache.
    """

    def __init__(self) -> None:
        self._size = -1
        self._prefix = b""
        self._checks: tuple[tuple[int, bytes], ...] = ()
        self._arrays: tuple[tuple[int, int], ...] = ()
        self._names: list[str] = []

    def __call__(self, data: bytes) -> JointStateFields:
        if len(data) == self._size and data[12 : 12 + len(self._prefix)] == self._prefix:
            for off, raw in self._checks:
                if data[off : off + 4] != raw:
                    break
            else:
                sec, nanosec = _TIME.unpack_from(data, 4)
                (p, np_), (v, nv), (e, ne) = self._arrays
                f = np.frombuffer
                return JointStateFields(
                    sec * _NS + nanosec, self._names,
                    f(data, "<f8", np_, p) if np_ else _EMPTY,
                    f(data, "<f8", nv, v) if nv else _EMPTY,
                    f(data, "<f8", ne, e) if ne else _EMPTY,
                )  # fmt: skip
        fields = joint_state_from_cdr(data)
        self._learn(data, fields)
        return fields

    def _learn(self, data: bytes, fields: JointStateFields) -> None:
        self._size = -1
        if data[:2] != _CDR_LE:
            return
        buf = memoryview(data)[4:]
        _, off = _cdr_string(buf, 8)
        off = (off + 3) & ~3
        off += 4
        for _ in fields.name:
            _, off = _cdr_string(buf, off)
        arrays, checks = [], []
        for values in (fields.position, fields.velocity, fields.effort):
            off = (off + 3) & ~3
            checks.append(off + 4)  # the array's count, as a file offset
            off += 4
            n = len(values)
            if n:
                off = (off + 7) & ~7
            arrays.append((off + 4, n))
            off += 8 * n
        first = checks[0]
        self._prefix = bytes(data[12 : first + 4])  # frame, names and the first count
        self._checks = tuple((c, bytes(data[c : c + 4])) for c in checks[1:])
        self._arrays = tuple(arrays)
        self._names = list(fields.name)
        self._size = len(data)


_EMPTY = np.empty(0)
_EMPTY.setflags(write=False)


def _fields_by_name(f: JointStateFields, names: Sequence[str], topic: str) -> tuple[Array, ...]:
    n = len(names)
    if f.name == names:
        for field in ("position", "velocity", "effort"):
            if len(getattr(f, field)) != n:
                raise ValueError(
                    f"{topic}.{field}: {len(getattr(f, field))} values for {n} names"
                )
        return f.position, f.velocity, f.effort
    index = {s: i for i, s in enumerate(f.name)}
    if len(index) != len(f.name):
        raise ValueError(f"{topic}: duplicated names {f.name}")
    try:
        idx = [index[s] for s in names]
        return tuple(np.array([getattr(f, field)[i] for i in idx], dtype=float)
                     for field in ("position", "velocity", "effort"))  # fmt: skip
    except KeyError as exc:
        raise ValueError(f"{topic}: no entry for {exc} (names {f.name})") from None
    except IndexError:
        raise ValueError(f"{topic}: fewer values than names {f.name}") from None


def sample_from_fields(
    joint_states: JointStateFields,
    motor_states: JointStateFields,
    constraint_states: JointStateFields,
    joint_names: list[str],
    constraint_names: list[str],
    t: float,
    wrench: Array | None = None,
) -> Sample:
    """The Sample of three decoded state messages, matched by name into the configuration's order.

    ``t`` is the sample time the caller uses (e.g. relative to a task origin); ``wrench``
    defaults to zeros (contact_wrench is not needed by the controller). Raises ValueError if a
    name is missing or a size is wrong. The arrays may be read-only views of the messages.
    """
    q, dq, tau = _fields_by_name(joint_states, joint_names, "joint_states")
    theta, dtheta, U = _fields_by_name(motor_states, joint_names, "motor_states")
    gap, dgap, lambda_ = _fields_by_name(constraint_states, constraint_names, "constraint_states")
    return Sample(
        t, q, dq, tau, theta, dtheta, U, gap, dgap, lambda_,
        np.zeros(2) if wrench is None else wrench,
    )  # fmt: skip


def stamp_ns_from_cdr(data: bytes) -> int:
    """The first builtin_interfaces/Time of a serialized message [ns]: ``header.stamp`` of a
    stamped type, ``clock`` of rosgraph_msgs/Clock. ValueError if too short."""
    if len(data) < 12:
        raise ValueError(f"{len(data)} bytes: too short for a stamped message")
    fmt = "<iI" if data[1] == 1 else ">iI"  # encapsulation 0x0001: little endian
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return sec * _NS + nanosec


def float64_from_cdr(data: bytes) -> float:
    """std_msgs/Float64 from its CDR bytes (little endian; else rclpy)."""
    if data[:2] == _CDR_LE and len(data) >= 12:
        return struct.unpack_from("<d", data, 4)[0]
    try:
        return float(deserialize_message(data, Float64).data)
    except Exception as exc:
        raise ValueError(f"not a serialized std_msgs/Float64: {exc}") from None


def string_from_cdr(data: bytes) -> str:
    """std_msgs/String from its CDR bytes (little endian; else rclpy)."""
    if data[:2] == _CDR_LE:
        try:
            return _cdr_string(memoryview(data)[4:], 0)[0]
        except (struct.error, UnicodeDecodeError, ValueError) as exc:
            raise ValueError(f"malformed CDR String: {exc}") from None
    try:
        return str(deserialize_message(data, String).data)
    except Exception as exc:
        raise ValueError(f"not a serialized std_msgs/String: {exc}") from None


def command_to_cdr(U: Sequence[float], stamp_ns: int, joint_names: tuple[str, ...]) -> bytes:
    """CDR of motor_command: names, ``effort`` = U, empty position/velocity, the sample's stamp.

    ``joint_names`` must be a tuple (the encoder caches its layout by it).
    """
    return encode_joint_state(int(stamp_ns), "", joint_names, (), (), U)


def lyapunov_cdr(V: float) -> bytes:
    """CDR of std_msgs/Float64 holding V of eq. (6)."""
    return encode_float64(float(V))


def point_cdr(p: Sequence[float], stamp_ns: int, frame_id: str = WORLD_FRAME) -> bytes:
    """CDR of geometry_msgs/PointStamped of a planar point (ee_reference, ee_nominal)."""
    return encode_point_stamped(int(stamp_ns), frame_id, (float(p[0]), float(p[1]), 0.0))


def task_phase_cdr(data: Mapping[str, Any]) -> bytes:
    """CDR of std_msgs/String with task_phase's JSON object (the contract's keys, and more)."""
    missing = {"cycle", "phase", "active", "stamp"} - set(data)
    if missing:
        raise ValueError(f"task_phase: missing {sorted(missing)}")
    return encode_string(json.dumps(dict(data)))
