"""Fast CDR encoders for the contract's fixed message types, without rclpy.

ROS 2 serializes with XCDR1 little endian (``00 01 00 00`` encapsulation header), each primitive
aligned to its size counted from the end of that header, strings as ``uint32`` length (with the
NUL) + bytes + NUL, sequences as ``uint32`` count + elements. The messages of one topic keep their
strings (``frame_id``, joint names) and array sizes from sample to sample, so each layout is built
once, cached, and packed with one precomputed ``struct.Struct`` per message; the ``*_block``
variants fill N messages at once through a numpy structured dtype of the same layout. Output is the
exact CDR (padding zeroed, no trailing bytes): mcap_ros2's encoding byte for byte, and what
``rclpy.serialization.serialize_message`` produces up to its uninitialised padding and trailing
bytes.

Types: sensor_msgs/JointState, geometry_msgs/WrenchStamped, geometry_msgs/PointStamped,
std_msgs/Float64, std_msgs/String, rosgraph_msgs/Clock, and diagnostic_msgs/DiagnosticArray
(variable, so not cached). :func:`encode_message` takes any type as
a mapping or an object with the message's fields, using these encoders where they apply and
mcap_ros2's dynamic encoder (from the vendored definitions) for the rest.
"""

from __future__ import annotations

import numbers
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ENCAPSULATION",
    "FAST_TYPES",
    "CdrError",
    "MessageLayout",
    "decode_block",
    "encode_clock",
    "encode_clock_block",
    "encode_diagnostic_array",
    "encode_float64",
    "encode_float64_block",
    "encode_joint_state",
    "encode_joint_state_block",
    "encode_message",
    "encode_point_stamped",
    "encode_point_stamped_block",
    "encode_string",
    "encode_wrench_stamped",
    "encode_wrench_stamped_block",
    "message_layout",
    "split_stamp",
    "split_stamps",
]

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE, options 0
NS_PER_S = 1_000_000_000
_INT32 = (-(2**31), 2**31 - 1)
_CACHE_LIMIT = 4096  # distinct layouts kept per type (names/frame/sizes rarely change)

JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
FLOAT64 = "std_msgs/msg/Float64"
STRING = "std_msgs/msg/String"
CLOCK = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
FAST_TYPES = frozenset(
    {JOINT_STATE, WRENCH_STAMPED, POINT_STAMPED, FLOAT64, STRING, CLOCK, DIAGNOSTIC_ARRAY}
)


class CdrError(ValueError):
    """A message that cannot be encoded; the message names the field and the problem."""


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time ``(sec, nanosec)`` of a time in integer nanoseconds."""
    return divmod(stamp_ns, NS_PER_S)


# ---- layouts ------------------------------------------------------------------------------------

_NP = {"i": "<i4", "I": "<u4", "d": "<f8"}
_SIZE = {"i": 4, "I": 4, "d": 8}


@dataclass(frozen=True, slots=True, eq=False)
class MessageLayout:
    """One message layout: the struct to pack it, the same layout as a numpy dtype, constants.

    ``dtype`` names the message's fields at their byte offsets (``sec``, ``nanosec`` of the
    header stamp; JointState ``position``, ``velocity``, ``effort`` (those not empty);
    WrenchStamped ``values`` (force then torque), PointStamped ``values`` (the point); Float64
    ``data``; Clock ``sec``, ``nanosec``), ``template`` is a message holding the constants (zero
    elsewhere): copying the template and then setting those fields gives the exact CDR, which
    is how the ``*_block`` encoders and :func:`message_layout`'s users fill many messages.
    """

    struct: struct.Struct
    dtype: np.dtype
    consts: tuple[tuple[str, Any], ...]  # fields that are the same in every message
    blobs: tuple[bytes, ...]  # the constant byte strings, in struct order
    padding: frozenset[int]  # byte offsets (in the message) of alignment padding inside blobs
    template: NDArray[np.uint8]  # one message: the constants, zero elsewhere (read-only)

    @property
    def size(self) -> int:
        return self.struct.size


class _Builder:
    """Accumulates fields at their CDR offsets (counted after the encapsulation header)."""

    def __init__(self) -> None:
        self.fmt = ["<4s"]
        self.names = ["encapsulation"]
        self.formats: list[Any] = ["V4"]
        self.offsets = [0]
        self.consts: list[tuple[str, Any]] = [("encapsulation", np.void(ENCAPSULATION))]
        self.blobs: list[bytes] = []
        self.padding: set[int] = set()
        self.offset = 0  # CDR offset; the file offset is offset + 4

    def _align(self, size: int) -> None:
        pad = -self.offset % size
        if pad:
            self.fmt.append(f"{pad}x")
            self.offset += pad

    def prim(
        self, name: str, code: str, count: int = 1, const: Any = None, array: bool = False
    ) -> None:
        """A primitive field, or ``count`` of them; ``array``: an (N, count) column even for a
        single element (the elements of a sequence)."""
        if count == 0:
            return
        self._align(_SIZE[code])
        self.fmt.append(f"{count}{code}" if count > 1 else code)
        self.names.append(name)
        self.formats.append((_NP[code], (count,)) if count > 1 or array else _NP[code])
        self.offsets.append(self.offset + 4)
        if const is not None:
            self.consts.append((name, const))
        self.offset += _SIZE[code] * count

    def raw(self, name: str, blob: tuple[bytes, list[int]]) -> None:
        """Constant bytes (strings and their counts) starting at the current offset, with the
        positions of the alignment padding inside them."""
        data, pads = blob
        if not data:
            return
        self.padding.update(self.offset + 4 + p for p in pads)
        self.fmt.append(f"{len(data)}s")
        self.names.append(name)
        self.formats.append(f"V{len(data)}")
        self.offsets.append(self.offset + 4)
        self.consts.append((name, np.void(bytes(data))))
        self.blobs.append(bytes(data))
        self.offset += len(data)

    def build(self) -> MessageLayout:
        st = struct.Struct("".join(self.fmt))
        dtype = np.dtype(
            {
                "names": self.names,
                "formats": self.formats,
                "offsets": self.offsets,
                "itemsize": st.size,
            }
        )
        row = np.zeros(1, dtype=dtype)
        for field, value in self.consts:
            row[field] = value
        template = row.view(np.uint8).copy()
        template.flags.writeable = False
        consts, blobs = tuple(self.consts), tuple(self.blobs)
        return MessageLayout(st, dtype, consts, blobs, frozenset(self.padding), template)


def _cdr_string(text: Any, what: str) -> bytes:
    if not isinstance(text, str):
        raise CdrError(f"{what}: expected a str, got {type(text).__name__}")
    if "\0" in text:
        raise CdrError(f"{what}: a ROS string cannot contain NUL characters")
    return text.encode("utf-8") + b"\0"


def _strings_blob(start: int, items: Sequence[tuple[bytes, bool]]) -> tuple[bytes, list[int]]:
    """Serialized strings / counts from CDR offset ``start``: (encoded, is_count) pairs; the
    bytes and the offsets of their alignment padding.

    A count is an already-packed uint32; a string is NUL-terminated bytes, prefixed by its
    length. Both align to 4.
    """
    out = bytearray()
    pads: list[int] = []
    for data, is_count in items:
        pad = -(start + len(out)) % 4
        pads += range(len(out), len(out) + pad)
        out += b"\0" * pad
        if is_count:
            out += data
        else:
            out += struct.pack("<I", len(data)) + data
    return bytes(out), pads


def _header(b: _Builder, frame_id: Any) -> None:
    """std_msgs/Header: stamp (sec, nanosec) then frame_id."""
    b.prim("sec", "i")
    b.prim("nanosec", "I")
    b.raw("frame_id", _strings_blob(b.offset, [(_cdr_string(frame_id, "header.frame_id"), False)]))


def _cached(cache: dict, key: tuple, make: Callable[..., MessageLayout]) -> MessageLayout:
    layout = cache.get(key)
    if layout is None:
        if len(cache) >= _CACHE_LIMIT:
            cache.clear()
        layout = cache[key] = make(*key)
    return layout


def _joint_state_layout(
    frame_id: str, name: tuple, n_pos: int, n_vel: int, n_eff: int
) -> MessageLayout:
    b = _Builder()
    _header(b, frame_id)
    items = [(struct.pack("<I", len(name)), True)]
    items += [(_cdr_string(n, f"name[{i}]"), False) for i, n in enumerate(name)]
    b.raw("name", _strings_blob(b.offset, items))
    for field, n in (("position", n_pos), ("velocity", n_vel), ("effort", n_eff)):
        b.prim(f"{field}_count", "I", const=n)
        b.prim(field, "d", n, array=True)
    return b.build()


def _stamped_vectors_layout(frame_id: str, n_doubles: int) -> MessageLayout:
    b = _Builder()
    _header(b, frame_id)
    b.prim("values", "d", n_doubles, array=True)
    return b.build()


_JOINT_STATE_LAYOUTS: dict[tuple, MessageLayout] = {}
_WRENCH_LAYOUTS: dict[tuple, MessageLayout] = {}
_POINT_LAYOUTS: dict[tuple, MessageLayout] = {}


def _scalar_layout(fields: tuple[tuple[str, str], ...]) -> MessageLayout:
    b = _Builder()
    for name, code in fields:
        b.prim(name, code)
    return b.build()


_FLOAT64_LAYOUT = _scalar_layout((("data", "d"),))
_CLOCK_LAYOUT = _scalar_layout((("sec", "i"), ("nanosec", "I")))


def message_layout(
    type_name: str,
    frame_id: str = "",
    name: Sequence[str] = (),
    n_position: int = 0,
    n_velocity: int = 0,
    n_effort: int = 0,
) -> MessageLayout:
    """The fixed layout of ``type_name``'s messages (JointState with this ``frame_id``,
    joint ``name`` and array sizes; WrenchStamped, PointStamped with this ``frame_id``;
    Float64; Clock): see :class:`MessageLayout`."""
    if type_name == JOINT_STATE:
        if isinstance(name, str):
            raise CdrError("name: expected a sequence of str, got a single str")
        key = (frame_id, tuple(name), n_position, n_velocity, n_effort)
        return _cached(_JOINT_STATE_LAYOUTS, key, _joint_state_layout)
    if type_name == WRENCH_STAMPED:
        return _cached(_WRENCH_LAYOUTS, (frame_id, 6), _stamped_vectors_layout)
    if type_name == POINT_STAMPED:
        return _cached(_POINT_LAYOUTS, (frame_id, 3), _stamped_vectors_layout)
    if type_name == FLOAT64:
        return _FLOAT64_LAYOUT
    if type_name == CLOCK:
        return _CLOCK_LAYOUT
    raise CdrError(f"{type_name} has no fixed layout")


_FLOAT64 = struct.Struct("<4sd")
_CLOCK = struct.Struct("<4siI")
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")


def _floats(values: Any, what: str) -> Sequence[float]:
    if type(values) is np.ndarray:
        if values.ndim != 1:
            raise CdrError(f"{what}: expected a 1-D sequence of numbers, got shape {values.shape}")
        return values.tolist()
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise CdrError(f"{what}: expected a sequence of numbers, got {type(values).__name__}")
    return values


def _pack_error(exc: Exception, what: str) -> CdrError:
    return CdrError(f"{what}: {exc}")


# ---- single messages ----------------------------------------------------------------------------


def encode_joint_state(
    stamp_ns: int,
    frame_id: str,
    name: Sequence[str],
    position: Sequence[float] | NDArray[np.float64] = (),
    velocity: Sequence[float] | NDArray[np.float64] = (),
    effort: Sequence[float] | NDArray[np.float64] = (),
) -> bytes:
    """CDR of sensor_msgs/JointState with ``header.stamp`` = ``stamp_ns`` [ns]."""
    pos = _floats(position, "position")
    vel = _floats(velocity, "velocity")
    eff = _floats(effort, "effort")
    if type(name) is not tuple:
        if isinstance(name, str):
            raise CdrError("name: expected a sequence of str, got a single str")
        name = tuple(name)
    key = (frame_id, name, len(pos), len(vel), len(eff))
    layout = _JOINT_STATE_LAYOUTS.get(key) or _cached(
        _JOINT_STATE_LAYOUTS, key, _joint_state_layout
    )
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    frame_blob, name_blob = layout.blobs
    try:
        return layout.struct.pack(
            ENCAPSULATION, sec, nanosec, frame_blob, name_blob,
            key[2], *pos, key[3], *vel, key[4], *eff,
        )  # fmt: skip
    except (struct.error, TypeError) as exc:
        raise _diagnose_joint_state(stamp_ns, pos, vel, eff, exc) from None


def _diagnose_joint_state(stamp_ns: Any, pos: Any, vel: Any, eff: Any, exc: Exception) -> CdrError:
    _check_stamp(stamp_ns, "header.stamp")
    for what, values in (("position", pos), ("velocity", vel), ("effort", eff)):
        for i, v in enumerate(values):
            if not isinstance(v, numbers.Real) or isinstance(v, bool):
                return CdrError(f"{what}[{i}]: expected a float, got {type(v).__name__} {v!r}")
    return _pack_error(exc, "sensor_msgs/msg/JointState")


def _check_stamp(stamp_ns: Any, what: str) -> None:
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
        raise CdrError(f"{what}: expected integer nanoseconds, got {type(stamp_ns).__name__}")
    sec = int(stamp_ns) // NS_PER_S
    if not _INT32[0] <= sec <= _INT32[1]:
        raise CdrError(f"{what}: {stamp_ns} ns is outside builtin_interfaces/Time (int32 seconds)")


def _encode_stamped(
    cache: dict, stamp_ns: int, frame_id: str, values: Sequence[float], n: int, what: str
) -> bytes:
    key = (frame_id, n)
    layout = cache.get(key) or _cached(cache, key, _stamped_vectors_layout)
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    try:
        return layout.struct.pack(ENCAPSULATION, sec, nanosec, layout.blobs[0], *values)
    except (struct.error, TypeError) as exc:
        _check_stamp(stamp_ns, "header.stamp")
        raise CdrError(f"{what}: expected {n} floats, got {values!r} ({exc})") from None


def encode_wrench_stamped(
    stamp_ns: int, frame_id: str, force: Sequence[float], torque: Sequence[float] = (0.0, 0.0, 0.0)
) -> bytes:
    """CDR of geometry_msgs/WrenchStamped; ``force``, ``torque`` are (x, y, z)."""
    f, t = _floats(force, "wrench.force"), _floats(torque, "wrench.torque")
    if len(f) != 3 or len(t) != 3:
        raise CdrError(f"wrench: force and torque need 3 components, got {len(f)} and {len(t)}")
    return _encode_stamped(_WRENCH_LAYOUTS, stamp_ns, frame_id, (*f, *t), 6, "wrench")


def encode_point_stamped(stamp_ns: int, frame_id: str, point: Sequence[float]) -> bytes:
    """CDR of geometry_msgs/PointStamped; ``point`` is (x, y, z)."""
    p = _floats(point, "point")
    if len(p) != 3:
        raise CdrError(f"point: expected 3 components (x, y, z), got {len(p)}")
    return _encode_stamped(_POINT_LAYOUTS, stamp_ns, frame_id, p, 3, "point")


def encode_float64(data: float) -> bytes:
    """CDR of std_msgs/Float64."""
    try:
        return _FLOAT64.pack(ENCAPSULATION, data)
    except struct.error:
        raise CdrError(f"data: expected a float, got {type(data).__name__} {data!r}") from None


def encode_string(data: str) -> bytes:
    """CDR of std_msgs/String."""
    encoded = _cdr_string(data, "data")
    return ENCAPSULATION + _U32.pack(len(encoded)) + encoded


def encode_clock(stamp_ns: int) -> bytes:
    """CDR of rosgraph_msgs/Clock with ``clock`` = ``stamp_ns`` [ns]."""
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    try:
        return _CLOCK.pack(ENCAPSULATION, sec, nanosec)
    except (struct.error, TypeError):
        _check_stamp(stamp_ns, "clock")
        raise


def encode_diagnostic_array(stamp_ns: int, frame_id: str, status: Sequence[Any]) -> bytes:
    """CDR of diagnostic_msgs/DiagnosticArray; ``status``: DiagnosticStatus as mappings or
    objects (``level`` an int or a 1-byte bytes, as rclpy gives it; ``values``: KeyValue)."""
    _check_stamp(stamp_ns, "header.stamp")
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    out = bytearray(ENCAPSULATION)
    out += _STAMP.pack(sec, nanosec)
    items: list[tuple[bytes, bool]] = [(_cdr_string(frame_id, "header.frame_id"), False)]
    items.append((_U32.pack(len(status)), True))
    blob = bytearray(_strings_blob(8, items)[0])
    for i, st in enumerate(status):
        level = _get(st, "level", 0)
        if isinstance(level, (bytes, bytearray)) and len(level) == 1:
            level = level[0]
        if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or not (
            0 <= level <= 255
        ):
            raise CdrError(f"status[{i}].level: expected a byte (0..255), got {level!r}")
        blob += bytes([level])  # uint8: no alignment
        values = _get(st, "values", ())
        parts = [
            (_cdr_string(_get(st, key, ""), f"status[{i}].{key}"), False)
            for key in ("name", "message", "hardware_id")
        ]
        parts.append((_U32.pack(len(values)), True))
        for j, kv in enumerate(values):
            parts.append((_cdr_string(_get(kv, "key", ""), f"status[{i}].values[{j}].key"), False))
            parts.append(
                (_cdr_string(_get(kv, "value", ""), f"status[{i}].values[{j}].value"), False)
            )
        blob += _strings_blob(8 + len(blob), parts)[0]
    return bytes(out + blob)


# ---- blocks of N messages -----------------------------------------------------------------------


def _stamps(stamp_ns: ArrayLike, what: str) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    stamps = np.asarray(stamp_ns)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise CdrError(f"{what}: expected a 1-D array of integer nanoseconds")
    sec, nanosec = np.divmod(stamps.astype(np.int64), NS_PER_S)
    if sec.size and (sec.min() < _INT32[0] or sec.max() > _INT32[1]):
        raise CdrError(f"{what}: outside the int32 seconds of builtin_interfaces/Time")
    return sec, nanosec


def split_stamps(stamp_ns: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """builtin_interfaces/Time ``(sec, nanosec)`` columns of (N,) integer nanoseconds (CdrError
    outside the int32 seconds), for filling a :class:`MessageLayout`'s ``sec``, ``nanosec``."""
    return _stamps(stamp_ns, "header.stamp")


def _column(values: ArrayLike, n_rows: int, width: int | None, what: str) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != n_rows or (width is not None and arr.shape[1] != width):
        want = f"({n_rows}, {width if width is not None else 'n'})"
        raise CdrError(f"{what}: expected shape {want}, got {arr.shape}")
    return arr


def _fill(layout: MessageLayout, n_rows: int) -> np.ndarray:
    """N messages holding the layout's constants (zero elsewhere): one broadcast copy."""
    rows = np.empty(n_rows, dtype=layout.dtype)
    _as_bytes(rows)[...] = layout.template
    return rows


def _as_bytes(rows: np.ndarray) -> NDArray[np.uint8]:
    return rows.view(np.uint8).reshape(rows.shape[0], rows.dtype.itemsize)


def encode_joint_state_block(
    stamp_ns: ArrayLike,
    frame_id: str,
    name: Sequence[str],
    position: ArrayLike | None = None,
    velocity: ArrayLike | None = None,
    effort: ArrayLike | None = None,
) -> NDArray[np.uint8]:
    """N sensor_msgs/JointState messages as an (N, size) uint8 array, one CDR message a row.

    ``position``, ``velocity``, ``effort``: (N, n) arrays (None: empty field).
    """
    sec, nanosec = _stamps(stamp_ns, "header.stamp")
    n_rows = sec.shape[0]
    cols = {}
    for field, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        cols[field] = (
            np.empty((n_rows, 0)) if values is None else _column(values, n_rows, None, field)
        )
    key = (frame_id, tuple(name), *(cols[f].shape[1] for f in ("position", "velocity", "effort")))
    layout = _cached(_JOINT_STATE_LAYOUTS, key, _joint_state_layout)
    rows = _fill(layout, n_rows)
    rows["sec"], rows["nanosec"] = sec, nanosec
    for field, values in cols.items():
        if values.shape[1]:
            rows[field] = values
    return _as_bytes(rows)


def _stamped_block(
    cache: dict, stamp_ns: ArrayLike, frame_id: str, values: NDArray[np.float64]
) -> NDArray[np.uint8]:
    sec, nanosec = _stamps(stamp_ns, "header.stamp")
    layout = _cached(cache, (frame_id, values.shape[1]), _stamped_vectors_layout)
    rows = _fill(layout, sec.shape[0])
    rows["sec"], rows["nanosec"], rows["values"] = sec, nanosec, values
    return _as_bytes(rows)


def encode_wrench_stamped_block(
    stamp_ns: ArrayLike, frame_id: str, force: ArrayLike, torque: ArrayLike | None = None
) -> NDArray[np.uint8]:
    """N geometry_msgs/WrenchStamped messages; ``force``, ``torque``: (N, 3) (None: zero)."""
    n_rows = np.shape(stamp_ns)[0] if np.ndim(stamp_ns) == 1 else -1
    f = _column(force, n_rows, 3, "wrench.force")
    t = np.zeros_like(f) if torque is None else _column(torque, n_rows, 3, "wrench.torque")
    return _stamped_block(_WRENCH_LAYOUTS, stamp_ns, frame_id, np.hstack([f, t]))


def encode_point_stamped_block(
    stamp_ns: ArrayLike, frame_id: str, point: ArrayLike
) -> NDArray[np.uint8]:
    """N geometry_msgs/PointStamped messages; ``point``: (N, 3)."""
    n_rows = np.shape(stamp_ns)[0] if np.ndim(stamp_ns) == 1 else -1
    return _stamped_block(_POINT_LAYOUTS, stamp_ns, frame_id, _column(point, n_rows, 3, "point"))


def encode_float64_block(data: ArrayLike) -> NDArray[np.uint8]:
    """N std_msgs/Float64 messages from a (N,) array."""
    values = np.asarray(data, dtype=np.float64)
    if values.ndim != 1:
        raise CdrError(f"data: expected a 1-D array, got shape {values.shape}")
    rows = np.zeros((values.shape[0], 12), dtype=np.uint8)
    rows[:, :4] = np.frombuffer(ENCAPSULATION, dtype=np.uint8)
    rows[:, 4:] = values.astype("<f8").view(np.uint8).reshape(-1, 8)
    return rows


def encode_clock_block(stamp_ns: ArrayLike) -> NDArray[np.uint8]:
    """N rosgraph_msgs/Clock messages from (N,) integer nanoseconds."""
    sec, nanosec = _stamps(stamp_ns, "clock")
    rows = np.zeros((sec.shape[0], 12), dtype=np.uint8)
    rows[:, :4] = np.frombuffer(ENCAPSULATION, dtype=np.uint8)
    rows[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(-1, 4)
    rows[:, 8:] = nanosec.astype("<u4").view(np.uint8).reshape(-1, 4)
    return rows


# ---- columns of N messages of one layout --------------------------------------------------------


def _read_string(buf: bytes, off: int) -> tuple[str, int]:
    """A CDR string at file offset ``off`` (aligned first); (text, offset after it)."""
    off += -(off - 4) % 4
    (n,) = _U32.unpack_from(buf, off)
    if n == 0 or off + 4 + n > len(buf):
        raise CdrError("malformed CDR string")
    return buf[off + 4 : off + 3 + n].decode("utf-8"), off + 4 + n


def _first_layout(type_name: str, first: bytes) -> tuple[MessageLayout, dict[str, Any]]:
    """The layout of ``first`` (one message) and its constant fields."""
    frame_id, off = ("", 0) if type_name in (FLOAT64, CLOCK) else _read_string(first, 12)
    if type_name == JOINT_STATE:
        off += -(off - 4) % 4
        (n_names,) = _U32.unpack_from(first, off)
        off += 4
        names = []
        for _ in range(n_names):
            name, off = _read_string(first, off)
            names.append(name)
        sizes = []
        for _ in range(3):
            off += -(off - 4) % 4
            (n,) = _U32.unpack_from(first, off)
            off += 4  # the doubles align to 8 counted from the end of the encapsulation
            off += (-(off - 4) % 8 + 8 * n) if n else 0
            sizes.append(n)
        key = (frame_id, tuple(names), *sizes)
        return _cached(_JOINT_STATE_LAYOUTS, key, _joint_state_layout), {
            "frame_id": frame_id, "name": tuple(names)}  # fmt: skip
    if type_name in (WRENCH_STAMPED, POINT_STAMPED):
        cache = _WRENCH_LAYOUTS if type_name == WRENCH_STAMPED else _POINT_LAYOUTS
        n = 6 if type_name == WRENCH_STAMPED else 3
        return _cached(cache, (frame_id, n), _stamped_vectors_layout), {"frame_id": frame_id}
    b = _Builder()
    if type_name == FLOAT64:
        b.prim("data", "d")
    elif type_name == CLOCK:
        b.prim("sec", "i")
        b.prim("nanosec", "I")
    else:
        raise CdrError(f"{type_name} has no fixed layout to decode as columns")
    return b.build(), {}


def decode_block(type_name: str, payloads: NDArray[np.uint8]) -> dict[str, Any]:
    """Columns of N messages sharing one layout, from an (N, size) uint8 array (the inverse of the
    ``*_block`` encoders): ``stamp_ns`` (N,) and the fields (JointState ``frame_id``, ``name``,
    ``position``/``velocity``/``effort`` (N, n); WrenchStamped ``force``/``torque`` (N, 3);
    PointStamped ``point`` (N, 3); Float64 ``data`` (N,); Clock ``stamp_ns``).

    Bytes past the layout (some serializers append a few) are ignored; CdrError if a message
    does not share the first one's strings and sizes.
    """
    if type_name not in (JOINT_STATE, WRENCH_STAMPED, POINT_STAMPED, FLOAT64, CLOCK):
        raise CdrError(f"{type_name} has no fixed layout to decode as columns")
    payloads = np.ascontiguousarray(payloads, dtype=np.uint8)
    if payloads.ndim != 2:
        raise CdrError(f"payloads: expected an (N, size) uint8 array, got shape {payloads.shape}")
    n_rows = payloads.shape[0]
    if n_rows == 0:
        return {"stamp_ns": np.empty(0, dtype=np.int64)}
    try:
        layout, out = _first_layout(type_name, payloads[0].tobytes())
    except (struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f"{type_name}: malformed first message: {exc}") from None
    if payloads.shape[1] < layout.size:
        raise CdrError(f"{type_name}: messages are shorter than their layout")
    body = np.ascontiguousarray(payloads[:, : layout.size])
    rows = body.view(layout.dtype)[:, 0]
    reference = _as_bytes(_fill(layout, 1))[0]
    for field, _ in layout.consts[1:]:  # the encapsulation options may differ; the rest may not
        dt, off = layout.dtype.fields[field][:2]
        cols = [i for i in range(off, off + dt.itemsize) if i not in layout.padding]
        if not np.array_equal(body[:, cols], np.broadcast_to(reference[cols], (n_rows, len(cols)))):
            raise CdrError(f"{type_name}: messages do not share one layout ({field} changes)")
    if "sec" in layout.dtype.names:
        out["stamp_ns"] = rows["sec"].astype(np.int64) * NS_PER_S + rows["nanosec"]
    if type_name == JOINT_STATE:
        for field in ("position", "velocity", "effort"):
            out[field] = (rows[field].reshape(n_rows, -1).copy() if field in layout.dtype.names
                          else np.empty((n_rows, 0)))  # fmt: skip
    elif type_name == WRENCH_STAMPED:
        out["force"], out["torque"] = rows["values"][:, :3].copy(), rows["values"][:, 3:].copy()
    elif type_name == POINT_STAMPED:
        out["point"] = rows["values"].copy()
    elif type_name == FLOAT64:
        out["data"] = rows["data"].copy()
    return out


# ---- any message given as a mapping or an object ------------------------------------------------

_MISSING = object()


def _get(obj: Any, field: str, default: Any) -> Any:
    if type(obj) is dict or isinstance(obj, Mapping):
        value = obj.get(field, _MISSING)
    else:
        value = getattr(obj, field, _MISSING)
    return default if value is _MISSING or value is None else value


def _time_ns(stamp: Any, what: str) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time given as a mapping or object."""
    if stamp is None:
        return 0
    sec, nanosec = _get(stamp, "sec", 0), _get(stamp, "nanosec", 0)
    if type(sec) is not int or type(nanosec) is not int:
        for part, value in (("sec", sec), ("nanosec", nanosec)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise CdrError(f"{what}.{part}: expected an int, got {type(value).__name__}")
        sec, nanosec = int(sec), int(nanosec)
    if not 0 <= nanosec < NS_PER_S:
        raise CdrError(f"{what}.nanosec: must be in [0, 1e9), got {nanosec}")
    return sec * NS_PER_S + nanosec


def _stamp_and_frame(msg: Any) -> tuple[int, str]:
    header = _get(msg, "header", None)
    if header is None:
        return 0, ""
    return _time_ns(_get(header, "stamp", None), "header.stamp"), _get(header, "frame_id", "")


def _vector(obj: Any) -> tuple[float, float, float]:
    if obj is None:
        return (0.0, 0.0, 0.0)
    return (_get(obj, "x", 0.0), _get(obj, "y", 0.0), _get(obj, "z", 0.0))


def _encode_joint_state_msg(msg: Any) -> bytes:
    return encode_joint_state(
        *_stamp_and_frame(msg),
        _get(msg, "name", ()),
        _get(msg, "position", ()),
        _get(msg, "velocity", ()),
        _get(msg, "effort", ()),
    )


def _encode_wrench_msg(msg: Any) -> bytes:
    wrench = _get(msg, "wrench", None)
    return encode_wrench_stamped(
        *_stamp_and_frame(msg),
        _vector(_get(wrench, "force", None) if wrench is not None else None),
        _vector(_get(wrench, "torque", None) if wrench is not None else None),
    )


def _encode_point_msg(msg: Any) -> bytes:
    return encode_point_stamped(*_stamp_and_frame(msg), _vector(_get(msg, "point", None)))


_FAST: dict[str, Callable[[Any], bytes]] = {
    JOINT_STATE: _encode_joint_state_msg,
    WRENCH_STAMPED: _encode_wrench_msg,
    POINT_STAMPED: _encode_point_msg,
    FLOAT64: lambda msg: encode_float64(_get(msg, "data", 0.0)),
    STRING: lambda msg: encode_string(_get(msg, "data", "")),
    CLOCK: lambda msg: encode_clock(_time_ns(_get(msg, "clock", None), "clock")),
    DIAGNOSTIC_ARRAY: lambda msg: encode_diagnostic_array(
        *_stamp_and_frame(msg), _get(msg, "status", ())
    ),
}
_DYNAMIC: dict[str, Callable[[Any], bytes]] = {}


def encoder_for(type_name: str) -> Callable[[Any], bytes]:
    """The encoder of ``type_name`` (``pkg/msg/Type``): a mapping/object -> CDR bytes."""
    fast = _FAST.get(type_name)
    if fast is not None:
        return fast
    encoder = _DYNAMIC.get(type_name)
    if encoder is None:
        from mcap_ros2._dynamic import serialize_dynamic  # pure Python, no ROS

        from flexjoint_common.msgdefs import MsgDefError, schema_text

        try:
            encoders = serialize_dynamic(type_name, schema_text(type_name))
        except MsgDefError:
            raise
        except Exception as exc:  # mcap_ros2 raises plain exceptions on bad definitions
            raise CdrError(f"cannot build a CDR encoder for {type_name}: {exc}") from None
        encoder = _DYNAMIC[type_name] = encoders[type_name]
    return encoder


def _plain(value: Any) -> Any:
    """A message tree as dicts and lists for mcap_ros2's encoder (rclpy messages included);
    1-byte ``bytes`` (rclpy's ``byte``/``char`` fields) become ints."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    fields = getattr(value, "get_fields_and_field_types", None)  # rclpy message classes
    if fields is not None:
        return {k: _plain(getattr(value, k)) for k in fields()}
    slots = getattr(type(value), "__slots__", None)
    if slots and not isinstance(value, (str, bytes)):  # mcap_ros2's decoded messages
        return {k.lstrip("_"): _plain(getattr(value, k)) for k in slots}
    if isinstance(value, (bytes, bytearray)) and len(value) == 1:
        return value[0]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def encode_message(type_name: str, msg: Any) -> bytes:
    """CDR of ``msg`` (a mapping or an object with the fields of ``type_name``).

    Missing fields take their defaults (zero, empty), as when a ROS message is constructed.
    """
    encoder = encoder_for(type_name)
    try:
        return encoder(msg if type_name in _FAST else _plain(msg))
    except CdrError:
        raise
    except Exception as exc:  # the dynamic encoder raises plain exceptions on bad values
        raise CdrError(f"{type_name}: {type(exc).__name__}: {exc}") from None
