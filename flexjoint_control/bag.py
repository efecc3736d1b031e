"""rosbag2 bags (MCAP storage, metadata version 9) written, read and repaired without ROS.

A bag is a directory ``NAME/`` holding ``NAME_0.mcap`` and ``metadata.yaml``, as ``ros2 bag
record -s mcap`` (Jazzy) writes it: MCAP profile ``ros2``, ``cdr`` messages, ``ros2msg`` schemas
with their dependencies (:mod:`flexjoint_common.msgdefs`), channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, and a ``rosbag2`` metadata record at close.
``log_time`` is the receive time, ``publish_time`` the header stamp where there is one.

Crash safety. Messages accumulate in an in-memory chunk; a chunk is written (one ``write`` of
the chunk and its message indexes) once it holds ``chunk_size`` bytes or spans
``chunk_duration_ns`` of log time. ``metadata.yaml`` is written at open, atomically rewritten
after a chunk (at most once a second) and at close. Schemas and channels go to the data section,
outside chunks, as soon as a topic is created. A writer killed with SIGKILL therefore loses at
most its open chunk: :class:`BagReader` reads such a bag up to its last complete chunk, and
:func:`repair` rewrites its summary and metadata (salvaging the complete messages of a torn final
chunk). The default chunk of 512 KiB holds ~0.55 s of the contract's nine 1 kHz topics
(~1 MB/s), and ``chunk_duration_ns`` (1 s) bounds the loss for slower recordings.

The verbs are rosbag2's (``create_topic``, ``write``); the MCAP records follow the MCAP
specification (https://mcap.dev/spec) and are written here rather than by ``mcap.writer`` so that
a block of samples can be laid out with numpy in one pass (:meth:`BagWriter.write_block`), or
filled in place (:meth:`BagWriter.block_layout`, :meth:`BagWriter.write_rows`: the messages'
fields set column by column in the rows of MCAP records, no per-message work). The open chunk
lives in one buffer reused from chunk to chunk, with room for the chunk's opening before its
records and its message indexes after them, so a chunk is one ``write`` without a copy.
"""

from __future__ import annotations

import bisect
import contextlib
import errno
import functools
import json
import os
import re
import struct
import time
import zlib
from array import array
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from flexjoint_common import contract, msgdefs
from flexjoint_common.msgdefs import cdr

__all__ = [
    "CHUNK_OPENING",
    "CONTRACT_TOPICS",
    "DEFAULT_CHUNK_DURATION_NS",
    "DEFAULT_CHUNK_SIZE",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "BlockLayout",
    "QosProfile",
    "RepairReport",
    "TopicInfo",
    "contract_qos",
    "repair",
]

DEFAULT_CHUNK_SIZE = 512 * 1024  # bytes: ~0.6 s of the contract's 1 kHz topics
DEFAULT_CHUNK_DURATION_NS = 1_000_000_000  # a chunk never spans more log time than this
METADATA_INTERVAL_S = 1.0  # metadata.yaml is rewritten after a chunk at most this often
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
LIBRARY = "flexjoint.bag 1"

#: The contract's topics (CONTRACT.md; names from flexjoint_common.contract) and their types.
CONTRACT_TOPICS: Mapping[str, str] = {
    contract.JOINT_STATES: "sensor_msgs/msg/JointState",
    contract.MOTOR_STATES: "sensor_msgs/msg/JointState",
    contract.CONSTRAINT_STATES: "sensor_msgs/msg/JointState",
    contract.CONTACT_WRENCH: "geometry_msgs/msg/WrenchStamped",
    contract.CLOCK: "rosgraph_msgs/msg/Clock",
    contract.DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    contract.MOTOR_COMMAND: "sensor_msgs/msg/JointState",
    contract.LYAPUNOV: "std_msgs/msg/Float64",
    contract.EE_REFERENCE: "geometry_msgs/msg/PointStamped",
    contract.EE_NOMINAL: "geometry_msgs/msg/PointStamped",
    contract.TASK_PHASE: "std_msgs/msg/String",
}


class BagError(Exception):
    """A bag that cannot be created, written, read or repaired; the message says why."""


# ---- QoS ----------------------------------------------------------------------------------------

# rmw enum values (what metadata version <= 8 stored) and their version-9 names
_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE as rosbag2 writes it


@dataclass(frozen=True, slots=True)
class QosProfile:
    """An offered QoS profile, in rosbag2's metadata form (deadline, lifespan, liveliness lease
    infinite, liveliness automatic: what the contract's publishers offer)."""

    reliability: str = "reliable"  # reliable | best_effort
    durability: str = "volatile"  # volatile | transient_local
    history: str = "keep_last"  # keep_last | keep_all
    depth: int = 10

    def __post_init__(self) -> None:
        for name, allowed in (
            ("reliability", _RELIABILITY),
            ("durability", _DURABILITY),
            ("history", _HISTORY),
        ):
            if getattr(self, name) not in allowed:
                raise BagError(
                    f"QoS {name}: {getattr(self, name)!r} is not one of {', '.join(allowed)}"
                )
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            raise BagError(f"QoS depth: must be an int >= 0, got {self.depth!r}")
        if self.history == "keep_last" and self.depth == 0:
            raise BagError("QoS depth: keep_last needs a depth >= 1")

    def to_dict(self) -> dict[str, Any]:
        """The rosbag2 version-9 mapping (one entry of ``offered_qos_profiles``)."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": dict(_INFINITE),
            "lifespan": dict(_INFINITE),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(_INFINITE),
            "avoid_ros_namespace_conventions": False,
        }

    @classmethod
    def from_dict(cls, entry: Mapping[str, Any]) -> QosProfile:
        """Parse one ``offered_qos_profiles`` entry (version-9 names or version-8 integers)."""

        def pick(key: str, names: tuple[str, ...]) -> str:
            value = entry.get(key)
            if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(names):
                return names[value]
            if isinstance(value, str) and value.lower() in names:
                return value.lower()
            raise BagError(f"offered_qos_profiles: invalid {key} {value!r}")

        if not isinstance(entry, Mapping):
            raise BagError(f"offered_qos_profiles: expected a mapping, got {entry!r}")
        depth = entry.get("depth", 0)
        if isinstance(depth, bool) or not isinstance(depth, int):
            raise BagError(f"offered_qos_profiles: invalid depth {depth!r}")
        return cls(
            reliability=pick("reliability", _RELIABILITY),
            durability=pick("durability", _DURABILITY),
            history=pick("history", _HISTORY),
            depth=max(depth, 1) if pick("history", _HISTORY) == "keep_last" else depth,
        )

    @staticmethod
    def dump_list(profiles: Sequence[QosProfile]) -> str:
        """The YAML string rosbag2 stores in the MCAP channel metadata ``offered_qos_profiles``."""
        return "\n".join(_yaml_lines([p.to_dict() for p in profiles], 0)) if profiles else ""

    @staticmethod
    def parse_list(value: str | Sequence[Mapping[str, Any]] | None) -> tuple[QosProfile, ...]:
        """Profiles from a channel-metadata string or a metadata.yaml list."""
        if value is None or value == "":
            return ()
        if isinstance(value, str):
            try:
                value = yaml.safe_load(value)
            except yaml.YAMLError as exc:
                raise BagError(f"offered_qos_profiles: invalid YAML: {exc}") from None
        if not isinstance(value, list):
            raise BagError(f"offered_qos_profiles: expected a list, got {type(value).__name__}")
        return tuple(QosProfile.from_dict(entry) for entry in value)


QOS_DEFAULT = QosProfile(depth=contract.QOS_DEPTH)
QOS_LATCHED = QosProfile(durability="transient_local", depth=contract.TASK_PHASE_DEPTH)


def contract_qos(topic: str, reliability: str = contract.QOS_RELIABLE) -> QosProfile:
    """The contract's QoS for ``topic``: keep-last 10, volatile; ``task_phase`` transient-local,
    depth 1. ``reliability`` follows the nodes' ``qos_reliability`` parameter."""
    latched = topic.rstrip("/").rpartition("/")[2] == contract.TASK_PHASE
    base = QOS_LATCHED if latched else QOS_DEFAULT
    return QosProfile(reliability, base.durability, base.history, base.depth)


# ---- a small YAML emitter (rosbag2/yaml-cpp block style) ----------------------------------------

_PLAIN = re.compile(r"^[A-Za-z_/][A-Za-z0-9_./-]*$")
_RESERVED = {"true", "false", "yes", "no", "on", "off", "null", "y", "n"}


def _scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if _PLAIN.match(text) and text.lower() not in _RESERVED:
        return text
    return json.dumps(text)  # a JSON string is a valid YAML double-quoted scalar


def _yaml_lines(obj: Any, indent: int) -> list[str]:
    pad = " " * indent
    if isinstance(obj, Mapping):
        if not obj:
            return [pad + "{}"]
        lines: list[str] = []
        for key, value in obj.items():
            if isinstance(value, (Mapping, list)) and value:
                lines.append(f"{pad}{key}:")
                lines += _yaml_lines(value, indent + 2)
            elif isinstance(value, list):
                lines.append(f"{pad}{key}: []")
            elif isinstance(value, Mapping):
                lines.append(f"{pad}{key}: {{}}")
            else:
                lines.append(f"{pad}{key}: {_scalar(value)}")
        return lines
    if isinstance(obj, list):
        lines = []
        for item in obj:
            sub = _yaml_lines(item, indent + 2)
            sub[0] = f"{pad}- {sub[0][indent + 2 :]}"
            lines += sub
        return lines
    return [pad + _scalar(obj)]


# ---- MCAP records -------------------------------------------------------------------------------

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x05, 0x06, 0x07, 0x08
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET = 0x0B, 0x0C, 0x0D, 0x0E
OP_DATA_END = 0x0F

_MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_MSG_FIELDS = struct.Struct("<HIQQ")
_RECORD = struct.Struct("<BQ")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_INDEX_HEAD = struct.Struct("<BQHI")  # message index: opcode, length, channel, bytes of pairs
_EMPTY_STRING = _U32.pack(0)  # an MCAP string "" (the chunk's compression: none)
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_FOOTER = struct.Struct("<BQQQI")
_FOOTER_SIZE = _FOOTER.size + len(MAGIC)  # 37
#: Bytes of an uncompressed chunk record before its records: record header (9), start, end,
#: uncompressed size, CRC (28), compression "" (4), records length (8).
CHUNK_OPENING = 9 + _CHUNK_HEAD.size + 4 + 8
_MAX_TIME = 2**64 - 1


def _bytes_view(data: Any) -> memoryview:
    """``data`` (bytes-like, e.g. a C-contiguous numpy array) as a flat memoryview of bytes."""
    view = memoryview(data)
    return view if view.ndim == 1 and view.itemsize == 1 else view.cast("B")


def _record(op: int, body: bytes) -> bytes:
    return _RECORD.pack(op, len(body)) + body


def _string(text: str) -> bytes:
    data = text.encode("utf-8")
    return _U32.pack(len(data)) + data


def _string_map(items: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return _U32.pack(len(body)) + body


def _id_map(items: Mapping[int, int]) -> bytes:
    body = b"".join(struct.pack("<HQ", k, v) for k, v in sorted(items.items()))
    return _U32.pack(len(body)) + body


class _Cursor:
    """Reads MCAP primitive fields from a buffer; IndexError/struct.error past its end."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes | memoryview, pos: int = 0) -> None:
        self.data, self.pos = data, pos

    def u16(self) -> int:
        (v,) = _U16.unpack_from(self.data, self.pos)
        self.pos += 2
        return v

    def u32(self) -> int:
        (v,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return v

    def u64(self) -> int:
        (v,) = _U64.unpack_from(self.data, self.pos)
        self.pos += 8
        return v

    def raw(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise struct.error("field runs past the end of its record")
        v = bytes(self.data[self.pos : self.pos + n])
        self.pos += n
        return v

    def string(self) -> str:
        return self.raw(self.u32()).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        end = self.pos + 4 + self.u32()
        out = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        return out


@dataclass(slots=True)
class _ChunkInfo:
    start: int  # message start / end time
    end: int
    offset: int  # file offset of the chunk record
    length: int  # bytes of the chunk record
    index_offsets: dict[int, int]  # channel -> file offset of its message index record
    index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    counts: dict[int, int] = field(default_factory=dict)  # channel -> messages


class _McapFile:
    """Append-only MCAP writer of records; the summary at :meth:`finish`."""

    def __init__(self, path: Path, header_body: bytes | None = None) -> None:
        self.path = path
        self._fh: BinaryIO | None = open(path, "xb", buffering=0)
        self.offset = 0
        self.schemas: list[bytes] = []
        self.channels: list[bytes] = []
        self.chunks: list[_ChunkInfo] = []
        self.metadata_index: list[bytes] = []
        self.counts: dict[int, int] = {}
        self.start, self.end = _MAX_TIME, 0
        header = _string("ros2") + _string(LIBRARY) if header_body is None else header_body
        self.write(MAGIC + _record(OP_HEADER, header))

    def write(self, data: bytes | bytearray | memoryview) -> None:
        """Append ``data`` whole, or raise OSError with the file cut back to where it was
        (disk full, file size limit: a partly written record is never left behind; also when
        e.g. KeyboardInterrupt stops a write that the system cut short)."""
        fh = self._fh
        if fh is None:
            raise OSError(errno.EBADF, "the bag file is already closed")
        view = _bytes_view(data)
        size = view.nbytes
        try:
            while view:
                n = fh.write(view)
                if n is None or n <= 0:
                    raise OSError(errno.EIO, "short write")
                view = view[n:]
        except BaseException:
            self.truncate(self.offset)
            raise
        finally:
            view.release()  # no view of the caller's buffer left behind (it may be resized)
        self.offset += size

    def truncate(self, offset: int) -> None:
        """Cut the file back to ``offset`` (a record boundary) and write on from there; if even
        that fails, close it (what is before the partial record stays readable)."""
        fh = self._fh
        if fh is None:
            return
        try:
            fh.truncate(offset)
            fh.seek(offset)
        except OSError:
            self.close()
        else:
            self.offset = offset

    def add_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        body = _U16.pack(schema_id) + _string(name) + _string(encoding) + _U32.pack(len(data))
        rec = _record(OP_SCHEMA, body + data)
        self.schemas.append(rec)
        self.write(rec)

    def add_channel(
        self, channel_id: int, schema_id: int, topic: str, encoding: str, meta: Mapping[str, str]
    ) -> None:
        body = _U16.pack(channel_id) + _U16.pack(schema_id) + _string(topic) + _string(encoding)
        rec = _record(OP_CHANNEL, body + _string_map(meta))
        self.channels.append(rec)
        self.write(rec)

    def write_chunk(
        self,
        records: bytes | bytearray | memoryview,
        start: int,
        end: int,
        indexes: Mapping[int, bytes | bytearray | memoryview],
    ) -> None:
        """One uncompressed chunk and its message index records (``indexes``: channel -> the
        (log_time, offset) uint64 pairs, as bytes), in one all-or-nothing :meth:`write`."""
        buf = bytearray(CHUNK_OPENING)
        buf += records
        self.write_chunk_buffer(buf, len(buf) - CHUNK_OPENING, start, end, indexes)

    def write_chunk_buffer(
        self,
        buf: bytearray,
        size: int,
        start: int,
        end: int,
        indexes: Mapping[int, bytes | bytearray | memoryview],
    ) -> None:
        """:meth:`write_chunk` of the ``size`` bytes of records at ``buf[CHUNK_OPENING:]``:
        the chunk's opening is put in the bytes before them and its message indexes after
        them, so that the chunk goes to the file in a single write (one system call, as a
        chunk is never half on disk but when the write itself is cut short) without copying
        the records."""
        with memoryview(buf) as view, view[CHUNK_OPENING : CHUNK_OPENING + size] as records:
            crc = zlib.crc32(records)
        chunk_length = CHUNK_OPENING + size
        index_offsets, parts, pos = {}, [], self.offset + chunk_length
        counts = {}
        for cid, pairs in indexes.items():
            view = _bytes_view(pairs)
            n = view.nbytes
            parts.append(_INDEX_HEAD.pack(OP_MESSAGE_INDEX, 6 + n, cid, n))
            parts.append(view)
            index_offsets[cid] = pos
            counts[cid] = n // 16
            pos += 15 + n
        info = _ChunkInfo(
            start, end, self.offset, chunk_length, index_offsets,
            pos - self.offset - chunk_length, "", size, size, counts,
        )  # fmt: skip
        buf[:CHUNK_OPENING] = (
            _RECORD.pack(OP_CHUNK, chunk_length - 9)
            + _CHUNK_HEAD.pack(start, end, size, crc)
            + _EMPTY_STRING  # compression: none
            + _U64.pack(size)
        )
        buf[chunk_length : pos - self.offset] = b"".join(parts)
        with memoryview(buf) as view, view[: pos - self.offset] as chunk:
            self.write(chunk)  # (no view of buf outlives this: buf is reused and grows)
        self.chunks.append(info)
        for cid, n in counts.items():
            self.counts[cid] = self.counts.get(cid, 0) + n
        self.start, self.end = min(self.start, start), max(self.end, end)

    def add_metadata(self, name: str, items: Mapping[str, str]) -> None:
        rec = _record(OP_METADATA, _string(name) + _string_map(items))
        self.metadata_index.append(
            _record(OP_METADATA_INDEX, struct.pack("<QQ", self.offset, len(rec)) + _string(name))
        )
        self.write(rec)

    def finish(self) -> None:
        """Data end, summary (schemas, channels, statistics, chunk indexes, metadata index),
        summary offsets, footer; fsync and close."""
        data_end = _record(OP_DATA_END, _U32.pack(0))  # no data CRC, as rosbag2's default
        summary_start = self.offset + len(data_end)
        groups: list[tuple[int, list[bytes]]] = [
            (OP_SCHEMA, self.schemas),
            (OP_CHANNEL, self.channels),
            (OP_STATISTICS, [self._statistics()]),
            (OP_CHUNK_INDEX, [self._chunk_index(c) for c in self.chunks]),
            (OP_METADATA_INDEX, self.metadata_index),
        ]
        summary, offsets, pos = [], [], summary_start
        for op, recs in groups:
            if not recs:
                continue
            size = sum(len(r) for r in recs)
            offsets.append(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, pos, size)))
            summary += recs
            pos += size
        summary_offset_start = pos
        body = b"".join(summary + offsets)
        footer_head = _FOOTER.pack(OP_FOOTER, 20, summary_start, summary_offset_start, 0)[:-4]
        crc = zlib.crc32(footer_head, zlib.crc32(body))
        self.write(data_end + body + footer_head + _U32.pack(crc) + MAGIC)  # all or nothing
        self.close(fsync=True)

    def _statistics(self) -> bytes:
        n = sum(self.counts.values())
        start, end = (self.start, self.end) if n else (0, 0)
        body = struct.pack(
            "<QHIIIIQQ", n, len(self.schemas), len(self.channels), 0,
            len(self.metadata_index), len(self.chunks), start, end,
        )  # fmt: skip
        return _record(OP_STATISTICS, body + _id_map(self.counts))

    @staticmethod
    def _chunk_index(c: _ChunkInfo) -> bytes:
        body = struct.pack("<QQQQ", c.start, c.end, c.offset, c.length) + _id_map(c.index_offsets)
        body += _U64.pack(c.index_length) + _string(c.compression)
        body += struct.pack("<QQ", c.compressed_size, c.uncompressed_size)
        return _record(OP_CHUNK_INDEX, body)

    @property
    def closed(self) -> bool:
        return self._fh is None

    def close(self, fsync: bool = False) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                if fsync:
                    os.fsync(fh.fileno())
            finally:
                fh.close()


# ---- metadata.yaml ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a bag: message type, message count, offered QoS (None if not recorded),
    RIHS01 type hash ('' if not recorded)."""

    type: str
    count: int
    qos: QosProfile | None
    type_hash: str = ""


def _bag_metadata(
    files: Sequence[tuple[str, int, int, int]],
    topics: Sequence[tuple[str, TopicInfo]],
    custom_data: Mapping[str, str] | None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping; ``files``: (name, count, start, end)."""
    counted = [f for f in files if f[1]]
    start = min((f[2] for f in counted), default=0)
    end = max((f[3] for f in counted), default=0)
    total = sum(f[1] for f in files)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": name,
                    "type": info.type,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": [info.qos.to_dict()] if info.qos else [],
                    "type_description_hash": info.type_hash,
                },
                "message_count": info.count,
            }
            for name, info in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f[0] for f in files],
        "files": [
            {
                "path": f[0],
                "starting_time": {"nanoseconds_since_epoch": f[2] if f[1] else 0},
                "duration": {"nanoseconds": f[3] - f[2] if f[1] else 0},
                "message_count": f[1],
            }
            for f in files
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }


def _yaml_text(info: Mapping[str, Any]) -> str:
    """The bag metadata as rosbag2 serializes it (the MCAP ``rosbag2`` metadata record)."""
    return "\n".join(_yaml_lines(info, 0))


def _write_metadata_yaml(directory: Path, info: Mapping[str, Any]) -> None:
    """Atomically replace ``directory/metadata.yaml``."""
    text = _yaml_text({"rosbag2_bagfile_information": info}) + "\n"
    tmp = directory / "metadata.yaml.tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError:
        with contextlib.suppress(OSError):  # disk full: no partial file left behind
            tmp.unlink()
        raise
    os.replace(tmp, directory / "metadata.yaml")


# ---- writer -------------------------------------------------------------------------------------

_TOPIC_NAME = re.compile(r"^/?(?:[A-Za-z_~][A-Za-z0-9_]*)(?:/[A-Za-z_][A-Za-z0-9_]*)*$")
_BAG_FILES = re.compile(r"^(metadata\.yaml(\.tmp)?|.*\.mcap(\.repair)?)$")


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


class _Channel:
    __slots__ = ("count", "id", "info", "seq", "topic")

    def __init__(self, channel_id: int, topic: str, info: TopicInfo) -> None:
        self.id = channel_id
        self.topic = topic
        self.info = info
        self.seq = 0
        self.count = 0  # messages in written chunks


class BlockLayout:
    """Rows of messages laid out as MCAP message records, for :meth:`BagWriter.write_rows`:
    row k holds one message of each topic, each record ``opcode, length, channel, sequence,
    log_time, publish_time, payload``.

    :meth:`new` gives N rows as a numpy structured array with the constant bytes in place
    (record headers, the payloads' constants); its field ``topic`` (as passed to
    :meth:`BagWriter.block_layout`) is that topic's payload: a
    :class:`~flexjoint_common.msgdefs.cdr.MessageLayout`'s fields (``rows[topic]["position"]``)
    or, for a topic given a byte size, the raw (N, size) bytes. Get one from
    :meth:`BagWriter.block_layout`.
    """

    __slots__ = ("_triples", "channels", "cids", "dtype", "ends", "headers", "lengths",
                 "rec_ends", "rec_starts", "size", "template", "topics", "writer")  # fmt: skip

    def __init__(
        self, writer: BagWriter | None, channels: Sequence[_Channel], topics: Sequence[str],
        payloads: Sequence[int | cdr.MessageLayout],
    ) -> None:  # fmt: skip
        names: list[str] = []
        formats: list[Any] = []
        offsets: list[int] = []
        template = bytearray()
        headers = []
        for i, (ch, topic, payload) in enumerate(zip(channels, topics, payloads, strict=True)):
            size = payload if isinstance(payload, int) else payload.size
            pos = len(template)
            template += _MSG_HEADER.pack(OP_MESSAGE, 22 + size, ch.id, 0, 0, 0)
            template += bytes(size) if isinstance(payload, int) else payload.template.tobytes()
            for name, fmt, at in (("seq", "<u4", 11), ("log", "<u8", 15), ("pub", "<u8", 23)):
                names.append(f"#{name}{i}")  # (a topic name cannot start with '#')
                formats.append(fmt)
                offsets.append(pos + at)
            if size:
                names.append(topic)
                formats.append(("u1", (size,)) if isinstance(payload, int) else payload.dtype)
                offsets.append(pos + 31)
            headers.append((f"#seq{i}", f"#log{i}", f"#pub{i}"))
        self.writer = writer
        self.channels = tuple(channels)
        self.topics = tuple(topics)
        self.size = len(template)
        self.dtype = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": self.size}
        )
        self.template = np.frombuffer(bytes(template), dtype=np.uint8)
        self.headers = tuple(headers)
        self.cids = np.array([ch.id for ch in channels], dtype=np.uint64)
        self.lengths = np.array(
            [31 + (p if isinstance(p, int) else p.size) for p in payloads], dtype=np.int64
        )
        self.ends = np.cumsum(self.lengths)
        self.rec_ends = self.ends.tolist()  # byte end and start of each record in a row
        self.rec_starts = (self.ends - self.lengths).tolist()
        self._triples = np.empty((0, len(channels), 3), dtype=np.uint64)

    def new(self, n_rows: int) -> np.ndarray:
        """N rows holding the constants (header fields and payloads still to be set)."""
        rows = np.empty(n_rows, dtype=self.dtype)
        rows.view(np.uint8).reshape(n_rows, self.size)[...] = self.template
        return rows

    def triples(self, log: NDArray[np.uint64]) -> NDArray[np.uint64]:
        """(channel, log time, byte offset in the rows) of each message of N rows, in file
        order: (N * T, 3)."""
        n_rows = log.shape[0]
        if self._triples.shape[0] < n_rows:  # the constant columns, kept for up to 8192 rows
            t = np.empty((max(n_rows, min(2 * self._triples.shape[0], 8192)),
                          len(self.channels), 3), dtype=np.uint64)  # fmt: skip
            t[:, :, 0] = self.cids
            t[:, :, 1] = 0
            t[:, :, 2] = np.arange(t.shape[0], dtype=np.uint64)[:, None] * np.uint64(self.size)
            t[:, :, 2] += np.array(self.rec_starts, dtype=np.uint64)
            if n_rows > 8192:
                t[:, :, 1] = log[:, None]
                return t.reshape(-1, 3)
            self._triples = t
        triples = self._triples[:n_rows].copy()
        triples[:, :, 1] = log[:, None]
        return triples.reshape(-1, 3)

    def _set_headers(
        self, rows: np.ndarray, log: NDArray[np.uint64], pubs: Sequence[np.ndarray]
    ) -> None:
        """Sequence numbers (counted on from each channel's), log and publish times."""
        n_rows = log.shape[0]
        seqs: dict[int, np.ndarray] = {}
        for ch, (f_seq, f_log, f_pub), pub in zip(self.channels, self.headers, pubs, strict=True):
            seq = seqs.get(ch.seq)
            if seq is None:
                seq = seqs[ch.seq] = (ch.seq + np.arange(n_rows, dtype=np.uint64)) & 0xFFFFFFFF
            rows[f_seq] = seq
            rows[f_log] = log
            rows[f_pub] = pub


class BagWriter:
    """Writes a rosbag2 MCAP bag: ``create_topic`` then ``write`` / ``write_msg`` /
    ``write_block``, then ``close`` (or use it as a context manager).

    Parameters
    ----------
    path
        The bag directory ``NAME``; ``NAME/NAME_0.mcap`` and ``NAME/metadata.yaml`` are created.
        Parent directories are created.
    chunk_size
        A chunk is written once it holds this many bytes [B].
    chunk_duration_ns
        ... or once it spans this much log time [ns], so slow topics are on disk within it.
    overwrite
        Replace an existing bag directory (only one that holds nothing but bag files).
    custom_data
        rosbag2 ``custom_data`` (str -> str) stored in metadata.yaml.

    Messages are stored in call order; ``close`` writes the MCAP summary and the final
    metadata.yaml and may be called any number of times (also from a signal handler that
    interrupted a ``write``: the interrupted message is dropped, nothing else).

    A failed write (disk full, file size limit, I/O error) stops the writer: the chunk being
    written is cut off the file (its messages are lost, counted in ``lost_messages``), the
    BagError raised says so, is kept as ``failure`` and is raised again by every later write.
    ``close`` then finalizes the bag with everything already on disk (truncating the failed
    chunk made room for the small summary, ``finalized`` is True); if even that fails it
    raises BagError and leaves the file ending after its last complete chunk, which
    :class:`BagReader` reads and :func:`repair` (``flexjoint bag-repair``) completes once there
    is space.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        chunk_duration_ns: int = DEFAULT_CHUNK_DURATION_NS,
        overwrite: bool = False,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise BagError(f"chunk_size: must be an int >= 1 [bytes], got {chunk_size!r}")
        if not isinstance(chunk_duration_ns, int) or chunk_duration_ns < 1:
            raise BagError(f"chunk_duration_ns: must be an int >= 1, got {chunk_duration_ns!r}")
        if custom_data is not None and not all(
            isinstance(k, str) and isinstance(v, str) for k, v in custom_data.items()
        ):
            raise BagError("custom_data: keys and values must be str")
        self.path = Path(path).absolute()
        name = self.path.name
        if not name:
            raise BagError(f"{path}: not a bag directory name")
        self._prepare_directory(overwrite)
        self.mcap_path = self.path / f"{name}_0.mcap"
        try:
            self._file = _McapFile(self.mcap_path)
        except OSError as exc:
            raise BagError(f"cannot create {self.mcap_path}: {exc.strerror or exc}") from None
        self._chunk_size = chunk_size
        self._chunk_duration = chunk_duration_ns
        self._custom_data = dict(custom_data) if custom_data else None
        self._channels: list[_Channel] = []
        self._by_name: dict[str, _Channel] = {}  # both "/name" and "name"
        self._schemas: dict[str, int] = {}
        # the open chunk's records: _committed bytes from CHUNK_OPENING on (the chunk's opening
        # goes before them, its indexes after); once rows are written, the buffer is reused from
        # chunk to chunk (no fresh memory for each chunk), past _committed it is then garbage
        self._buf = bytearray(CHUNK_OPENING)
        self._reuse_buf = False
        self._idx = array("Q")  # its (channel, log_time, offset) triples
        self._block_layouts: dict[tuple[tuple[int, int], ...], BlockLayout] = {}
        self._committed = 0  # bytes of _buf holding complete, indexed messages
        self._chunk_start, self._chunk_end = _MAX_TIME, 0
        self._closed = False
        self._flushing = False
        self._close_pending = False
        self.failure: BagError | None = None  # the write error that stopped the writer
        self.lost_messages = 0  # messages of the chunk whose write failed (never on disk)
        self.finalized = False  # close() wrote the MCAP summary
        try:
            self._write_metadata()
        except BagError:
            self._file.close()
            raise

    def _prepare_directory(self, overwrite: bool) -> None:
        path = self.path
        try:
            if path.exists() or path.is_symlink():
                if not overwrite:
                    raise BagError(
                        f"bag {path} already exists (choose another name, or pass "
                        "overwrite=True to replace it)"
                    )
                if not path.is_dir():
                    raise BagError(f"cannot overwrite {path}: it is not a directory")
                strays = [p.name for p in path.iterdir() if not _BAG_FILES.match(p.name)]
                if strays or any(p.is_dir() for p in path.iterdir()):
                    raise BagError(
                        f"refusing to overwrite {path}: it holds files that are not a bag's "
                        f"({', '.join(sorted(strays)[:5]) or 'subdirectories'})"
                    )
                for p in path.iterdir():
                    p.unlink()
            else:
                path.mkdir(parents=True)
            probe = path / ".flexjoint-write-probe"
            probe.touch()
            probe.unlink()
        except OSError as exc:
            raise BagError(
                f"cannot create bag directory {path}: {exc.strerror or exc}"
                + (f" ({exc.filename})" if exc.filename and str(exc.filename) != str(path) else "")
            ) from None

    # -- topics --

    def create_topic(self, name: str, type_name: str, *, qos: QosProfile | None = None) -> None:
        """Add a topic (``name`` relative or absolute; stored absolute, as rosbag2 does).

        ``type_name`` is ``pkg/msg/Type``; ``qos`` defaults to :func:`contract_qos`. Creating an
        existing topic again with the same type and QoS does nothing.
        """
        if self._create_topic(name, type_name, qos):
            self._write_metadata()

    def create_topics(self, topics: Mapping[str, str], *, qos: QosProfile | None = None) -> None:
        """:meth:`create_topic` for each ``name: type_name`` of ``topics``, metadata.yaml written
        once for all of them."""
        created = False
        try:
            for name, type_name in topics.items():
                created = self._create_topic(name, type_name, qos) or created
        except BaseException:
            if created:
                with contextlib.suppress(BagError):
                    self._write_metadata()
            raise
        if created:
            self._write_metadata()

    def _create_topic(self, name: str, type_name: str, qos: QosProfile | None) -> bool:
        """Add the topic's schema and channel records; False if it exists already."""
        self._check_open()
        if not isinstance(name, str) or not _TOPIC_NAME.match(name):
            raise BagError(f"invalid topic name {name!r} (ROS names: letters, digits, _ and /)")
        topic = _absolute(name)
        try:
            full_type = msgdefs.normalize_type(type_name)
            schema = msgdefs.schema_text(full_type)
            type_hash = msgdefs.type_hash(full_type)
        except (ValueError, msgdefs.MsgDefError) as exc:
            raise BagError(f"topic {topic}: {exc}") from None
        qos = contract_qos(topic) if qos is None else qos
        if not isinstance(qos, QosProfile):
            raise BagError(f"topic {topic}: qos must be a QosProfile, got {type(qos).__name__}")
        existing = self._by_name.get(topic)
        if existing is not None:
            if existing.info.type == full_type and existing.info.qos == qos:
                return False
            raise BagError(
                f"topic {topic} already exists with type {existing.info.type} and "
                f"{existing.info.qos}"
            )
        if len(self._channels) >= 0xFFFF:
            raise BagError(f"topic {topic}: an MCAP file holds at most 65535 channels")
        self._flush_chunk()  # schema and channel records go outside chunks
        try:
            schema_id = self._schemas.get(full_type)
            if schema_id is None:
                schema_id = self._schemas[full_type] = len(self._schemas) + 1
                self._file.add_schema(schema_id, full_type, "ros2msg", schema.encode("utf-8"))
            info = TopicInfo(full_type, 0, qos, type_hash)
            channel = _Channel(len(self._channels) + 1, topic, info)
            meta = {
                "offered_qos_profiles": QosProfile.dump_list([qos]),
                "topic_type_hash": type_hash,
            }
            self._file.add_channel(channel.id, schema_id, topic, "cdr", meta)
        except OSError as exc:
            raise self._io_error(exc) from None
        self._channels.append(channel)
        self._by_name[topic] = self._by_name[topic[1:]] = channel
        return True

    # -- messages --

    def write(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Write one serialized (CDR) message; ``publish_time_ns`` defaults to the log time."""
        ch = self._by_name.get(topic)
        if ch is None:
            raise self._unknown(topic)
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        if type(data) is not bytes:
            data = self._as_bytes(topic, data)
        try:
            rec = _MSG_HEADER.pack(5, 22 + len(data), ch.id, ch.seq, log_time_ns, publish_time_ns)
        except (struct.error, TypeError):
            raise self._bad_times(topic, log_time_ns, publish_time_ns) from None
        offset = self._committed
        buf = self._buf
        at = CHUNK_OPENING + offset
        # each step below is one C call, so a signal handler calling close() between two of them
        # finds either a committed message or bytes / an index entry past _committed (dropped)
        if len(buf) == at:  # nothing past the committed bytes (so no interrupted write either)
            buf += rec + data
        else:  # a reused buffer, or an interrupted write to forget
            if self._idx and self._idx[-1] >= offset:
                self._drop_uncommitted()
            buf[at : at + 31 + len(data)] = rec + data
        self._idx.extend((ch.id, log_time_ns, offset))
        self._committed = offset + 31 + len(data)
        ch.seq = (ch.seq + 1) & 0xFFFFFFFF
        if log_time_ns < self._chunk_start:
            self._chunk_start = log_time_ns
        if log_time_ns > self._chunk_end:
            self._chunk_end = log_time_ns
        if self._committed >= self._chunk_size or (
            log_time_ns - self._chunk_start >= self._chunk_duration
        ):
            self._flush_chunk()

    def _drop_uncommitted(self) -> None:
        """Forget a message a signal handler interrupted before its commit (its index entry;
        the bytes of _buf past _committed mean nothing)."""
        idx = self._idx
        while idx and idx[-1] >= self._committed:
            del idx[-3:]

    def write_msg(
        self, topic: str, msg: Mapping[str, Any] | object, log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:  # fmt: skip
        """Encode ``msg`` (a mapping or an object with the type's fields) to CDR and write it.

        The contract's fixed types use the fast encoders of :mod:`flexjoint_common.msgdefs.cdr`,
        others mcap_ros2's dynamic encoder. ``publish_time_ns`` defaults to the header stamp
        where the type has one, else to the log time.
        """
        ch = self._by_name.get(topic)
        if ch is None:
            raise self._unknown(topic)
        try:
            data = cdr.encode_message(ch.info.type, msg)
        except (cdr.CdrError, msgdefs.MsgDefError) as exc:
            raise BagError(f"topic {ch.topic} ({ch.info.type}): {exc}") from None
        if publish_time_ns is None:
            publish_time_ns = _header_stamp_ns(ch.info.type, data, log_time_ns)
        self.write(topic, data, log_time_ns, publish_time_ns)

    def write_block(
        self,
        log_time_ns: ArrayLike,
        messages: Mapping[str, NDArray[np.uint8] | tuple[NDArray[np.uint8], ArrayLike]],
    ) -> None:
        """Write N rows of messages, row k holding one message per topic at log time
        ``log_time_ns[k]`` (non-decreasing), in ``messages``' order.

        ``messages`` maps a topic to an (N, size) uint8 array of CDR messages (the ``cdr.*_block``
        encoders' output), or to ``(payloads, publish_time_ns)``; the publish time defaults to
        the log time. The file is byte for byte what the same messages written one by one with
        :meth:`write` give, in a fraction of the time.
        """
        self._check_open()
        log = self._log_times(log_time_ns, "write_block")
        n_rows = log.shape[0]
        specs = []
        for topic, value in messages.items():
            ch = self._by_name.get(topic)
            if ch is None:
                raise self._unknown(topic)
            payload, pub = value if isinstance(value, tuple) else (value, None)
            payload = np.asarray(payload)
            if payload.dtype != np.uint8 or payload.ndim != 2 or payload.shape[0] != n_rows:
                raise BagError(
                    f"write_block: {ch.topic}: expected a ({n_rows}, size) uint8 array, got "
                    f"{payload.dtype} {payload.shape}"
                )
            if pub is None or pub is log_time_ns:
                pub_arr = log
            else:
                pub_arr = self._publish_times(pub, log, f"write_block: {ch.topic}")
            specs.append((ch, payload, pub_arr))
        if n_rows == 0 or not specs:
            return
        key = tuple((ch.id, payload.shape[1]) for ch, payload, _ in specs)
        layout = self._block_layouts.get(key)
        if layout is None:
            if len(self._block_layouts) >= 64:
                self._block_layouts.clear()
            channels = [ch for ch, _, _ in specs]
            layout = self._block_layouts[key] = BlockLayout(
                None, channels, [f"#data{i}" for i in range(len(specs))], [k[1] for k in key]
            )
        rows = layout.new(n_rows)
        for topic, (_, payload, _) in zip(layout.topics, specs, strict=True):
            if payload.shape[1]:
                rows[topic] = payload
        layout._set_headers(rows, log, [pub for _, _, pub in specs])
        self._append_rows(layout, rows, log, layout.triples(log), 0, n_rows)

    def block_layout(
        self, topics: Mapping[str, int | cdr.MessageLayout] | Sequence[tuple[str, Any]]
    ) -> BlockLayout:
        """The layout of rows holding one message of each of ``topics`` (in this order), given
        its payload's :func:`~flexjoint_common.msgdefs.cdr.message_layout` or byte size: fill
        ``layout.new(n)`` and hand it to :meth:`write_rows`. Keep it for the next rows."""
        self._check_open()
        items = list(topics.items() if isinstance(topics, Mapping) else topics)
        channels, names, payloads = [], [], []
        for topic, payload in items:
            ch = self._by_name.get(topic)
            if ch is None:
                raise self._unknown(topic)
            if ch in channels:
                raise BagError(f"block_layout: topic {ch.topic} given twice")
            if isinstance(payload, bool) or not (
                (isinstance(payload, int) and payload >= 0)
                or isinstance(payload, cdr.MessageLayout)
            ):
                raise BagError(f"block_layout: {ch.topic}: expected a byte size or a "
                               f"cdr.MessageLayout, got {payload!r}")  # fmt: skip
            channels.append(ch)
            names.append(topic)
            payloads.append(payload)
        return BlockLayout(self, channels, names, payloads)

    def write_rows(
        self,
        layout: BlockLayout,
        rows: np.ndarray,
        log_time_ns: ArrayLike,
        publish_time_ns: Mapping[str, ArrayLike] | None = None,
        *,
        events: Sequence[tuple[int, str, bytes, int, int]] = (),
    ) -> None:
        """Write N rows of ``layout.new(N)`` whose payload fields are set, row k at log time
        ``log_time_ns[k]`` (non-decreasing). ``publish_time_ns`` maps a topic (as named in the
        layout) to its (N,) publish times; the others' default to the log time. The header
        fields are set here (the rows are modified).

        ``events``: single messages ``(i, topic, data, log_time_ns, publish_time_ns)`` of
        topics not in the layout, written (as by :meth:`write`) before row i (after the last
        row for i = N), in this order (i non-decreasing).

        The file is byte for byte what :meth:`write_block` and :meth:`write` (or :meth:`write`,
        message by message) give for the same messages in the same order.
        """
        self._check_open()
        if not isinstance(layout, BlockLayout) or layout.writer is not self:
            raise BagError("write_rows: layout must come from this writer's block_layout()")
        log = self._log_times(log_time_ns, "write_rows")
        n_rows = log.shape[0]
        if not isinstance(rows, np.ndarray) or rows.dtype != layout.dtype or rows.shape != (
            n_rows,
        ):
            raise BagError(f"write_rows: expected ({n_rows},) rows of layout.new()")
        pubs = []
        extra = set(publish_time_ns or ()) - set(layout.topics)
        if extra:
            raise BagError(f"write_rows: publish times of topics not in the layout: {extra}")
        for topic in layout.topics:
            pub = None if publish_time_ns is None else publish_time_ns.get(topic)
            pubs.append(log if pub is None or pub is log_time_ns
                        else self._publish_times(pub, log, f"write_rows: {topic}"))
        at = 0
        for event in events:
            i, topic = event[0], event[1]
            ch = self._by_name.get(topic)
            if ch is None:
                raise self._unknown(topic)
            if ch in layout.channels:
                raise BagError(f"write_rows: event topic {ch.topic} is one of the layout's")
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not (
                at <= i <= n_rows
            ):
                raise BagError(f"write_rows: event rows must be non-decreasing in 0..{n_rows}, "
                               f"got {i!r}")  # fmt: skip
            at = int(i)
        if not layout.topics or n_rows == 0:
            for _, topic, data, log_e, pub_e in events:
                self.write(topic, data, log_e, pub_e)
            return
        layout._set_headers(rows, log, pubs)
        rows = np.ascontiguousarray(rows)
        triples = layout.triples(log)
        r0 = 0
        for i, topic, data, log_e, pub_e in events:
            if i > r0:
                self._append_rows(layout, rows, log, triples, r0, int(i))
                r0 = int(i)
            self.write(topic, data, log_e, pub_e)
        if r0 < n_rows:
            self._append_rows(layout, rows, log, triples, r0, n_rows)

    @staticmethod
    def _log_times(log_time_ns: ArrayLike, what: str) -> NDArray[np.uint64]:
        log = np.asarray(log_time_ns)
        if log.ndim != 1 or not (np.issubdtype(log.dtype, np.integer) or log.size == 0):
            raise BagError(f"{what}: log_time_ns must be a 1-D array of integer nanoseconds")
        if log.size and log.min() < 0:
            raise BagError(f"{what}: log_time_ns must be >= 0")
        if log.shape[0] > 1 and np.any(log[1:] < log[:-1]):
            raise BagError(f"{what}: log_time_ns must be non-decreasing")
        return log.astype(np.uint64)

    @staticmethod
    def _publish_times(pub: ArrayLike, log: NDArray[np.uint64], what: str) -> np.ndarray:
        pub_arr = np.asarray(pub)
        n_rows = log.shape[0]
        if pub_arr.shape != (n_rows,) or not np.issubdtype(pub_arr.dtype, np.integer):
            raise BagError(f"{what}: publish times must be a ({n_rows},) int array")
        if n_rows and pub_arr.min() < 0:
            raise BagError(f"{what}: publish times must be >= 0")
        return pub_arr

    def _append_rows(
        self, layout: BlockLayout, rows: np.ndarray, log: NDArray[np.uint64],
        triples: NDArray[np.uint64], r0: int, r1: int,
    ) -> None:  # fmt: skip
        """Append the messages of rows r0 .. r1-1 (``triples``: ``layout.triples(log)``, whose
        offsets are changed into the chunk's), cutting chunks exactly where :meth:`write` would.

        Message m is topic t = m % T of row r = m // T; it spans bytes [r R + S[t], r R + E[t])
        of the rows (R the row size, E the ends of the records in a row, S their starts), so
        the cuts by size and by duration are found with a bisection in one row."""
        channels = layout.channels
        n_topics, row_size = len(channels), layout.size
        rec_ends, rec_starts = layout.rec_ends, layout.rec_starts
        flat = rows.view(np.uint8).reshape(-1)
        n_msgs = r1 * n_topics
        j = r0 * n_topics
        last_log = int(log[r1 - 1])
        while j < n_msgs and not self._closed:
            if self._idx and self._idx[-1] >= self._committed:
                self._drop_uncommitted()
            base = self._committed
            r, t = divmod(j, n_topics)
            first = r * row_size + rec_starts[t]
            chunk_start = min(self._chunk_start, int(log[r]))
            # the first message after which write() would flush: by size (its end reaches
            # first + the room left in the chunk), by duration (its log time reaches limit)
            reach = first + self._chunk_size - base
            r_size = max(reach - 1, 0) // row_size
            j_size = r_size * n_topics + bisect.bisect_left(rec_ends, reach - r_size * row_size)
            limit = chunk_start + self._chunk_duration
            if limit <= last_log:  # (the rows' log times are non-decreasing)
                j_time = int(log.searchsorted(np.uint64(limit))) * n_topics
            else:
                j_time = n_msgs
            cut = max(j, min(j_size, j_time))
            last = min(cut, n_msgs - 1)
            r_last, t_last = divmod(last, n_topics)
            end = r_last * row_size + rec_ends[t_last]
            piece = triples[j : last + 1]  # now the chunk index entries of j .. last
            piece[:, 2] -= first
            piece[:, 2] += base
            at = CHUNK_OPENING + base
            self._buf[at : at + end - first] = memoryview(flat[first:end])
            self._reuse_buf = True
            self._idx.frombytes(memoryview(piece).cast("B"))
            self._committed = base + end - first
            for t, ch in enumerate(channels):  # messages of topic t among j..last
                n_t = (last - t) // n_topics - (j - 1 - t) // n_topics
                ch.seq = (ch.seq + n_t) & 0xFFFFFFFF
            self._chunk_start = chunk_start
            self._chunk_end = max(self._chunk_end, int(log[r_last]))
            if cut <= last:
                self._flush_chunk()
            j = last + 1

    # -- chunks, metadata, close --

    def flush(self) -> None:
        """Write the open chunk now (e.g. from a timer, when the recorded topics go quiet)."""
        self._check_open()
        self._flush_chunk()

    def _flush_chunk(self) -> None:
        if self._flushing:  # re-entered from a signal handler's close(): that close waits
            return
        self._flushing = True
        try:
            if self._file.closed:  # a signal handler's close() ran just before the flag was set
                return
            if self._idx and self._idx[-1] >= self._committed:
                self._drop_uncommitted()
            if self._committed == 0:
                return
            triples = np.frombuffer(self._idx, dtype=np.uint64).reshape(-1, 3)
            cids = triples[:, 0].astype(np.uint16)  # channel ids are 1..65535
            per_channel = np.bincount(cids)
            order = np.argsort(cids, kind="stable")  # by channel, in file order
            # the (log time, offset) pairs of triples, as 16-byte items, in that order
            pairs = np.take(
                np.ndarray(cids.shape, dtype="V16", buffer=self._idx, offset=8, strides=(24,)),
                order,
            ).view(np.uint64).reshape(-1, 2)  # fmt: skip
            del triples  # (a view of _idx)
            indexes: dict[int, np.ndarray] = {}
            counts: list[tuple[_Channel, int]] = []
            pos = 0
            for cid in np.flatnonzero(per_channel).tolist():
                n = int(per_channel[cid])
                indexes[cid] = pairs[pos : pos + n]
                counts.append((self._channels[cid - 1], n))
                pos += n
            self._file.write_chunk_buffer(
                self._buf, self._committed, self._chunk_start, self._chunk_end, indexes
            )
            for ch, n in counts:  # on disk now
                ch.count += n
            if not self._reuse_buf or len(self._buf) > 2 * self._chunk_size + 65536:
                self._buf = bytearray(CHUNK_OPENING)  # (message by message: grown by appends)
            self._idx = array("Q")
            self._committed = 0
            self._chunk_start, self._chunk_end = _MAX_TIME, 0
            if time.monotonic() >= self._metadata_due:
                self._write_metadata(raw=True)
        except OSError as exc:
            raise self._fail(exc) from None
        finally:
            self._flushing = False
        if self._close_pending:
            self.close()

    def _write_metadata(self, *, to_disk: bool = True, raw: bool = False) -> None:
        f = self._file
        n = sum(f.counts.values())
        files = [(self.mcap_path.name, n, f.start, f.end)]
        topics = [
            (ch.topic, TopicInfo(ch.info.type, ch.count, ch.info.qos, ch.info.type_hash))
            for ch in self._channels
        ]
        self._metadata = _bag_metadata(files, topics, self._custom_data)
        if not to_disk:
            return
        self._metadata_due = time.monotonic() + METADATA_INTERVAL_S
        try:
            _write_metadata_yaml(self.path, self._metadata)
        except OSError as exc:
            if raw:
                raise
            raise self._io_error(exc) from None

    def close(self) -> None:
        """Write the open chunk, the MCAP summary and the final metadata.yaml. Idempotent.

        BagError if the open chunk cannot be written (the bag is then finalized without it) or
        the bag cannot be finalized (see the class docstring)."""
        if self._closed:
            return
        if self._flushing:  # called from a signal handler during a chunk write: finish after it
            self._close_pending = True
            return
        self._closed = True
        failed_now = False  # the last chunk's write failed: the caller learns it here
        try:
            if self.failure is None:
                try:
                    self._flush_chunk()
                except BagError:
                    failed_now = True
            self._finalize()
        finally:
            self._file.close()
            self._by_name.clear()
        if failed_now:
            raise BagError(f"{self.failure}; the bag is finalized with what reached the disk")

    def _finalize(self) -> None:
        """The MCAP summary and the final metadata.yaml (after a failure too: the bag then holds
        what reached the disk)."""
        f = self._file
        data_end = f.offset  # after the last complete chunk
        try:
            if f.closed:
                raise OSError(errno.EBADF, "the file could not be cut back after a failed write")
            self._write_metadata(to_disk=False)
            f.add_metadata("rosbag2", {"serialized_metadata": _yaml_text(self._metadata)})
            f.finish()
        except OSError as exc:
            f.truncate(data_end)
            f.close()
            with contextlib.suppress(BagError):
                self._write_metadata()  # what the complete chunks hold, if there is room
            n = sum(ch.count for ch in self._channels)
            cause = f"after {self.failure}" if self.failure is not None else "on close"
            raise BagError(
                f"bag {self.path} could not be finalized ({exc.strerror or exc}) {cause}; it is "
                f"left incomplete: the {n} messages of its complete chunks are readable, and "
                f"`flexjoint bag-repair {self.path}` completes it once there is space"
            ) from None
        self.finalized = True
        try:
            self._write_metadata()
        except BagError as exc:
            raise BagError(
                f"{exc}: the MCAP file is complete but metadata.yaml is out of date; "
                f"`flexjoint bag-repair {self.path}` rewrites it"
            ) from None

    def _fail(self, exc: OSError) -> BagError:
        """A write failed: the writer stops. The open chunk (already cut off the file) is
        dropped; every later write raises the returned error again."""
        lost = len(self._idx) // 3
        self.lost_messages += lost
        self._buf = bytearray(CHUNK_OPENING)
        self._idx = array("Q")
        self._committed = 0
        self._chunk_start, self._chunk_end = _MAX_TIME, 0
        self._by_name.clear()  # write() -> _unknown() -> _check_open(): raises the failure
        name = errno.errorcode.get(exc.errno or 0, "")
        on_disk = sum(ch.count for ch in self._channels)
        self.failure = BagError(
            f"writing bag {self.path} failed: {exc.strerror or exc}"
            + (f" ({name})" if name else "")
            + f"; recording stopped with {on_disk} messages on disk"
            + (f", the {lost} of the chunk being written lost" if lost else "")
        )
        return self.failure

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far (on disk or in the open chunk)."""
        return sum(ch.count for ch in self._channels) + len(self._idx) // 3

    @property
    def on_disk(self) -> dict[str, int]:
        """Messages per topic in the chunks written to the file."""
        return {ch.topic: ch.count for ch in self._channels}

    @property
    def end_time_ns(self) -> int:
        """The latest log time in the chunks written to the file (0 if none)."""
        return self._file.end

    # -- errors --

    def _check_open(self) -> None:
        if self.failure is not None:
            raise BagError(str(self.failure))
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    def _unknown(self, topic: Any) -> BagError:
        self._check_open()
        known = ", ".join(ch.topic for ch in self._channels) or "none yet"
        return BagError(f"topic {topic!r} was not created in bag {self.path} (topics: {known})")

    @staticmethod
    def _as_bytes(topic: str, data: Any) -> bytes:
        try:
            return bytes(memoryview(data).cast("B"))
        except TypeError:
            raise BagError(
                f"topic {topic}: data must be bytes-like (serialized CDR), got "
                f"{type(data).__name__}"
            ) from None

    def _bad_times(self, topic: str, log: Any, pub: Any) -> BagError:
        for what, value in (("log_time_ns", log), ("publish_time_ns", pub)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                return BagError(f"topic {topic}: {what} must be integer nanoseconds, got {value!r}")
            if not 0 <= value < 2**64:
                return BagError(f"topic {topic}: {what} must be in [0, 2**64), got {value}")
        return BagError(f"topic {topic}: cannot write this message")

    def _io_error(self, exc: OSError) -> BagError:
        return BagError(f"writing bag {self.path} failed: {exc.strerror or exc}")


_STAMPED_TYPES = {
    "sensor_msgs/msg/JointState",
    "geometry_msgs/msg/WrenchStamped",
    "geometry_msgs/msg/PointStamped",
    "diagnostic_msgs/msg/DiagnosticArray",
}


@functools.cache
def _starts_with_header(type_name: str) -> bool:
    """Whether the type's first field is ``std_msgs/Header header``."""
    if type_name in _STAMPED_TYPES:
        return True
    for line in msgdefs.definition(type_name).splitlines():
        words = line.partition("#")[0].split()
        if words:
            return words[:2] in (["std_msgs/Header", "header"], ["Header", "header"])
    return False


def _header_stamp_ns(type_name: str, data: bytes, default: int) -> int:
    """The header stamp of a CDR message whose first field is std_msgs/Header, else default."""
    if not _starts_with_header(type_name) or len(data) < 12:
        return default
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    stamp = sec * cdr.NS_PER_S + nanosec
    return stamp if stamp >= 0 else default


# ---- reading ------------------------------------------------------------------------------------


class BagMessage(NamedTuple):
    """One message: topic, log time [ns], publish time [ns], decoded message or raw CDR."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    msg: Any


@dataclass(slots=True)
class _Scan:
    """What an MCAP file holds: from its summary, or from a sequential scan of its data."""

    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)  # name, enc, data
    channels: dict[int, tuple[int, str, str, dict[str, str]]] = field(default_factory=dict)
    chunks: list[_ChunkInfo] = field(default_factory=list)
    loose: list[tuple[int, int]] = field(default_factory=list)  # messages outside chunks
    counts: dict[int, int] = field(default_factory=dict)  # channel -> messages
    start: int = 0  # log time of the first / last message (0, 0 if none)
    end: int = 0
    complete: bool = False  # a valid summary and footer
    data_end: int = len(MAGIC)  # where the readable data ends
    problem: str = ""  # why the scan stopped early
    header: bytes = b""  # the header record's body
    torn_chunk: tuple[int, bytes] | None = None  # (offset, the bytes present) of a torn chunk

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def _open_mcap(path: Path) -> BinaryIO:
    try:
        return open(path, "rb")
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None


def _scan_mcap(path: Path, fh: BinaryIO) -> _Scan:
    size = os.fstat(fh.fileno()).st_size
    fh.seek(0)
    if fh.read(len(MAGIC)) != MAGIC:
        raise BagError(f"{path} is not an MCAP file (bad magic)" if size else f"{path} is empty")
    scan = _read_summary(fh, size)
    if scan is not None and scan.complete:
        return scan
    return _sequential_scan(path, fh, size, summary_ok=scan is not None)


def _read_summary(fh: BinaryIO, size: int) -> _Scan | None:
    """The file's summary; None if it has none (a writer that did not close); a scan with
    ``complete`` False if the summary is valid but does not index every message."""
    if size < len(MAGIC) * 2 + _FOOTER_SIZE:
        return None
    fh.seek(size - _FOOTER_SIZE)
    tail = fh.read(_FOOTER_SIZE)
    if tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
        return None
    _, _, summary_start, _, crc = _FOOTER.unpack_from(tail)
    if not len(MAGIC) < summary_start <= size - _FOOTER_SIZE:
        return None
    fh.seek(summary_start)
    data = fh.read(size - _FOOTER_SIZE - summary_start)
    if crc and zlib.crc32(tail[: _FOOTER.size - 4], zlib.crc32(data)) != crc:
        return None
    scan = _Scan(complete=True, data_end=summary_start)
    pos, stats = 0, None
    try:
        while pos < len(data):
            op, length = _RECORD.unpack_from(data, pos)
            body = memoryview(data)[pos + 9 : pos + 9 + length]
            if len(body) != length:
                return None
            if op == OP_SCHEMA:
                _add_schema(scan, body)
            elif op == OP_CHANNEL:
                _add_channel(scan, body)
            elif op == OP_CHUNK_INDEX:
                scan.chunks.append(_parse_chunk_index(body))
            elif op == OP_STATISTICS:
                stats = struct.unpack_from("<QHIIIIQQ", body)
                c = _Cursor(body, 42)
                stop = c.pos + 4 + c.u32()
                while c.pos < stop:
                    cid = c.u16()
                    scan.counts[cid] = c.u64()
            pos += 9 + length
    except (struct.error, UnicodeDecodeError):
        return None
    indexed = sum(sum(c.counts.values()) for c in scan.chunks)
    if stats is None:
        for chunk in scan.chunks:
            for cid, n in chunk.counts.items():
                scan.counts[cid] = scan.counts.get(cid, 0) + n
        starts = [c.start for c in scan.chunks if c.counts]
        if starts:
            scan.start, scan.end = min(starts), max(c.end for c in scan.chunks if c.counts)
    else:
        scan.start, scan.end = (stats[6], stats[7]) if stats[0] else (0, 0)
        if stats[0] != indexed:  # messages outside chunks (another writer): scan for them
            scan.complete = False
    fh.seek(len(MAGIC))
    op, length = _RECORD.unpack(fh.read(9))
    scan.header = fh.read(length) if op == OP_HEADER else b""
    return scan


def _parse_chunk_index(body: memoryview) -> _ChunkInfo:
    c = _Cursor(body)
    start, end, offset, length = c.u64(), c.u64(), c.u64(), c.u64()
    stop = c.pos + 4 + c.u32()
    offsets = {}
    while c.pos < stop:
        cid = c.u16()
        offsets[cid] = c.u64()
    index_length = c.u64()
    compression = c.string()
    compressed, uncompressed = c.u64(), c.u64()
    info = _ChunkInfo(start, end, offset, length, offsets, index_length, compression,
                      compressed, uncompressed)  # fmt: skip
    # a message index record is 15 bytes + 16 per message; they follow the chunk back to back
    bounds = sorted(offsets.items(), key=lambda kv: kv[1])
    for k, (cid, off) in enumerate(bounds):
        nxt = bounds[k + 1][1] if k + 1 < len(bounds) else offset + length + index_length
        info.counts[cid] = (nxt - off - 15) // 16
    return info


def _add_schema(scan: _Scan, body: memoryview) -> None:
    c = _Cursor(body)
    sid = c.u16()
    name, encoding = c.string(), c.string()
    scan.schemas[sid] = (name, encoding, c.raw(c.u32()))


def _add_channel(scan: _Scan, body: memoryview) -> None:
    c = _Cursor(body)
    cid, sid = c.u16(), c.u16()
    topic, encoding = c.string(), c.string()
    scan.channels[cid] = (sid, topic, encoding, c.string_map())


def _chunk_records(path: Path, body: memoryview | bytes) -> memoryview:
    """The uncompressed records of a chunk record's body (struct.error if torn or corrupt)."""
    c = _Cursor(body)
    _, _, usize, crc = c.u64(), c.u64(), c.u64(), c.u32()
    compression = c.string()
    n = c.u64()
    if c.pos + n > len(body):
        raise struct.error("chunk records run past the end of the chunk")
    data: memoryview | bytes = memoryview(body)[c.pos : c.pos + n]
    if compression == "zstd":
        data = _decompress_zstd(path, bytes(data), usize)
    elif compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise BagError(f"{path}: lz4-compressed chunks need the lz4 package") from None
        data = lz4.frame.decompress(bytes(data))
    elif compression:
        raise BagError(f"{path}: unsupported chunk compression {compression!r}")
    if len(data) != usize:
        raise struct.error("chunk size does not match its header")
    if crc and zlib.crc32(data) != crc:
        raise struct.error("chunk CRC mismatch")
    return memoryview(data)


def _decompress_zstd(path: Path, data: bytes, size: int) -> bytes:
    for module in ("compression.zstd", "backports.zstd", "zstandard"):
        try:
            mod = __import__(module, fromlist=["decompress"])
        except ImportError:
            continue
        if module == "zstandard":
            return mod.ZstdDecompressor().decompress(data, max_output_size=size)
        return mod.decompress(data)
    raise BagError(f"{path}: zstd-compressed chunks need the zstandard package")


def _sequential_scan(path: Path, fh: BinaryIO, size: int, *, summary_ok: bool) -> _Scan:
    """Walk the data section record by record, stopping at the first incomplete or corrupt one."""
    scan = _Scan()
    pos = len(MAGIC)
    fh.seek(pos)
    last_chunk: _ChunkInfo | None = None
    times: list[int] = []
    while True:
        if pos == size:
            scan.problem = "the file ends without a summary (its writer did not close it)"
            break
        head = fh.read(9)
        if len(head) < 9:
            scan.problem = f"torn record header at byte {pos}"
            break
        op, length = _RECORD.unpack(head)
        if pos + 9 + length > size:
            scan.problem = f"record (opcode 0x{op:02x}) at byte {pos} is cut off by the end of file"
            if op == OP_CHUNK:
                scan.torn_chunk = (pos, head + fh.read())
            break
        body = memoryview(fh.read(length))
        end = pos + 9 + length
        try:
            if op == OP_HEADER:
                scan.header = bytes(body)
            elif op == OP_SCHEMA:
                _add_schema(scan, body)
            elif op == OP_CHANNEL:
                _add_channel(scan, body)
            elif op == OP_CHUNK:
                start, stop = struct.unpack_from("<QQ", body)
                records = _chunk_records(path, body)
                counts = _count_messages(records, scan)
                last_chunk = _ChunkInfo(start, stop, pos, end - pos, {}, 0, "", length,
                                        len(records), counts)  # fmt: skip
                scan.chunks.append(last_chunk)
                if counts:
                    times += (start, stop)
            elif op == OP_MESSAGE_INDEX and last_chunk is not None:
                (cid,) = _U16.unpack_from(body)
                last_chunk.index_offsets[cid] = pos
                last_chunk.index_length += end - pos
            elif op == OP_MESSAGE:
                cid, _, log, _ = _MSG_FIELDS.unpack_from(body)
                scan.counts[cid] = scan.counts.get(cid, 0) + 1
                scan.loose.append((pos, end - pos))
                times.append(log)
            elif op in (OP_DATA_END, OP_FOOTER):
                scan.complete = summary_ok
                scan.problem = "" if summary_ok else "the summary is missing or unreadable"
                break
        except (struct.error, UnicodeDecodeError, ValueError) as exc:
            scan.problem = f"record (opcode 0x{op:02x}) at byte {pos} is corrupt: {exc}"
            break
        if op not in (OP_CHUNK, OP_MESSAGE_INDEX):
            last_chunk = None
        pos = end
        scan.data_end = pos
    for chunk in scan.chunks:
        for cid, n in chunk.counts.items():
            scan.counts[cid] = scan.counts.get(cid, 0) + n
    if times:
        scan.start, scan.end = min(times), max(times)
    return scan


def _count_messages(records: memoryview, scan: _Scan) -> dict[int, int]:
    counts: dict[int, int] = {}
    for _, op, body in _iter_records(records):
        if op == OP_MESSAGE:
            (cid,) = _U16.unpack_from(body)
            counts[cid] = counts.get(cid, 0) + 1
        elif op == OP_SCHEMA:
            _add_schema(scan, body)
        elif op == OP_CHANNEL:
            _add_channel(scan, body)
    return counts


def _iter_records(data: memoryview) -> Iterator[tuple[int, int, memoryview]]:
    """(offset, opcode, body) of the records in ``data``; struct.error on a torn record."""
    pos, size = 0, len(data)
    while pos < size:
        op, length = _RECORD.unpack_from(data, pos)
        end = pos + 9 + length
        if end > size:
            raise struct.error(f"record at {pos} runs past the end")
        yield pos, op, data[pos + 9 : end]
        pos = end


def _bag_files(path: Path) -> tuple[Path, list[Path], dict[str, Any] | None]:
    """(bag directory, its MCAP files, its parsed metadata.yaml or None)."""
    if path.is_file():
        directory, files = path.parent, [path]
    elif path.is_dir():
        directory, files = path, []
    else:
        raise BagError(f"no bag at {path} (neither a bag directory nor an .mcap file)")
    meta = None
    meta_path = directory / "metadata.yaml"
    if meta_path.is_file():
        try:
            doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
            meta = doc["rosbag2_bagfile_information"]
            if not isinstance(meta, dict):
                raise TypeError("rosbag2_bagfile_information is not a mapping")
        except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
            if not files:
                raise BagError(f"{meta_path} is unreadable: {exc}") from None
            meta = None
    if not files:
        listed = (meta or {}).get("relative_file_paths") or []
        files = [directory / Path(p).name for p in listed] or sorted(directory.glob("*.mcap"))
        missing = [str(p) for p in files if not p.is_file()]
        if missing:
            raise BagError(f"bag {directory}: metadata.yaml lists missing files {missing}")
        if not files:
            raise BagError(f"bag {directory} holds no .mcap file")
    if meta is not None and meta.get("storage_identifier", "mcap") != "mcap":
        raise BagError(f"bag {directory}: storage {meta.get('storage_identifier')!r} is not mcap")
    return directory, files, meta


def _channel_info(
    scan: _Scan, cid: int, from_meta: Mapping[str, Mapping[str, Any]]
) -> tuple[str, TopicInfo]:
    """A channel's topic and info; metadata.yaml fills what the MCAP file does not record."""
    sid, topic, _, meta = scan.channels[cid]
    tm = from_meta.get(topic, {})
    type_name = scan.schemas.get(sid, ("",))[0] or tm.get("type", "")
    profiles: tuple[QosProfile, ...] = ()
    for source in (meta.get("offered_qos_profiles"), tm.get("offered_qos_profiles")):
        with contextlib.suppress(BagError):
            profiles = profiles or QosProfile.parse_list(source)
    digest = meta.get("topic_type_hash") or tm.get("type_description_hash") or ""
    if not digest and type_name:
        with contextlib.suppress(msgdefs.MsgDefError):
            digest = msgdefs.type_hash(type_name)
    qos = profiles[0] if profiles else None
    return topic, TopicInfo(type_name, scan.counts.get(cid, 0), qos, digest)


def _fixed_size_messages(
    file: Path, scan: _Scan, cids: set[int], topic: str
) -> Iterator[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.uint8]]]:
    """(log times, publish times, (n, size) payloads) of the channels ``cids``, chunk by chunk in
    file order, gathered with numpy from the message offsets (from the chunk's message index
    records when it has them). BagError if the messages of a chunk differ in size."""
    spans = [(c.offset, c.length, c) for c in scan.chunks if not c.counts or cids & set(c.counts)]
    spans += [(offset, length, None) for offset, length in scan.loose]
    spans.sort(key=lambda s: s[0])
    with _open_mcap(file) as fh:
        for offset, length, chunk in spans:
            fh.seek(offset)
            blob = memoryview(fh.read(length))
            try:
                records = _chunk_records(file, blob[9:]) if chunk is not None else blob
                starts = _message_offsets(fh, chunk, cids) if chunk is not None else None
                if starts is None:
                    starts = np.array([pos for pos, op, body in _iter_records(records)
                                       if op == OP_MESSAGE and _U16.unpack_from(body)[0] in cids],
                                      dtype=np.int64)  # fmt: skip
            except struct.error as exc:
                raise BagError(f"{file}: record at byte {offset} is corrupt: {exc}") from None
            if not starts.size:
                continue
            data = np.frombuffer(records, dtype=np.uint8)
            lengths = _gather(data, starts, 1, 8, "<u8")
            if np.any(lengths != lengths[0]):
                raise BagError(f"topic {topic}: message sizes vary, so they do not share one "
                               "layout; read them with messages()")
            size = int(lengths[0]) - 22
            logs = _gather(data, starts, 15, 8, "<u8").astype(np.int64)
            pubs = _gather(data, starts, 23, 8, "<u8").astype(np.int64)
            yield logs, pubs, data[starts[:, None] + np.arange(31, 31 + size)]


def _gather(data: NDArray[np.uint8], starts: np.ndarray, at: int, n: int, dtype: str) -> np.ndarray:
    """The ``n``-byte field at ``at`` of each record starting at ``starts``, as ``dtype``."""
    cols = np.ascontiguousarray(data[starts[:, None] + np.arange(at, at + n)])
    return cols.view(dtype)[:, 0]


def _message_offsets(fh: BinaryIO, chunk: _ChunkInfo, cids: set[int]) -> np.ndarray | None:
    """Offsets (within the chunk's records) of the messages of ``cids``, in file order, from the
    chunk's message index records; None if it has none for one of them."""
    parts = []
    for cid in cids:
        if chunk.counts and cid not in chunk.counts:
            continue
        at = chunk.index_offsets.get(cid)
        if at is None:
            return None
        fh.seek(at)
        head = fh.read(15)
        op, length, _, n = struct.unpack("<BQHI", head)
        if op != OP_MESSAGE_INDEX or n % 16 or 6 + n != length:
            return None
        pairs = np.frombuffer(fh.read(n), dtype="<u8").reshape(-1, 2)
        parts.append(pairs[:, 1].astype(np.int64))
    return np.sort(np.concatenate(parts)) if parts else np.empty(0, np.int64)


class BagReader:
    """Reads a rosbag2 MCAP bag (a bag directory or one ``.mcap`` file) without ROS.

    A file without a summary (its writer died) is scanned sequentially and read up to its last
    complete chunk; ``complete`` says which case it is and ``problem`` what was wrong.
    Messages come in file order, which is the order they were written.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path).absolute()
        self.directory, self.files, self.metadata = _bag_files(self.path)
        self._scans: list[tuple[Path, _Scan]] = []
        for file in self.files:
            with _open_mcap(file) as fh:
                self._scans.append((file, _scan_mcap(file, fh)))
        self._decoders: dict[tuple[int, int], Any] = {}
        from_meta = {}
        for entry in (self.metadata or {}).get("topics_with_message_count") or []:
            tm = entry.get("topic_metadata") or {}
            from_meta[tm.get("name", "")] = tm
        self.topics: dict[str, TopicInfo] = {}
        for _, scan in self._scans:
            for cid in scan.channels:
                topic, info = _channel_info(scan, cid, from_meta)
                prev = self.topics.get(topic)
                if prev is not None:
                    info = TopicInfo(info.type, info.count + prev.count, info.qos, info.type_hash)
                self.topics[topic] = info

    @property
    def complete(self) -> bool:
        """Every file has its summary (was closed by its writer)."""
        return all(scan.complete for _, scan in self._scans)

    @property
    def problem(self) -> str:
        """Why a file is incomplete ('' when the bag is complete)."""
        return "; ".join(f"{f.name}: {s.problem}" for f, s in self._scans if s.problem)

    @property
    def message_count(self) -> int:
        return sum(info.count for info in self.topics.values())

    @property
    def start_time_ns(self) -> int:
        """Log time of the earliest message (0 for an empty bag)."""
        starts = [s.start for _, s in self._scans if s.message_count]
        return min(starts, default=0)

    @property
    def end_time_ns(self) -> int:
        """Log time of the latest message (0 for an empty bag)."""
        return max((s.end for _, s in self._scans if s.message_count), default=0)

    def messages(
        self, topics: Sequence[str] | str | None = None, *, raw: bool = False
    ) -> Iterator[BagMessage]:
        """Iterate ``(topic, log_time_ns, publish_time_ns, msg)``: ``msg`` decoded (an object
        with the message's fields, by mcap_ros2) or, with ``raw``, the CDR bytes."""
        wanted = None
        if topics is not None:
            names = [topics] if isinstance(topics, str) else list(topics)
            wanted = {_absolute(t) for t in names}
            unknown = wanted - set(self.topics)
            if unknown:
                raise BagError(
                    f"bag {self.directory} has no topic {', '.join(sorted(unknown))} "
                    f"(topics: {', '.join(self.topics)})"
                )
        for file, scan in self._scans:
            selected = {cid: ch[1] for cid, ch in scan.channels.items()
                        if wanted is None or ch[1] in wanted}  # fmt: skip
            if selected:
                yield from self._file_messages(file, scan, selected, raw)

    def arrays(self, topic: str) -> dict[str, Any]:
        """All messages of a fixed-layout topic as columns (fast; no per-message decoding).

        ``log_time_ns``, ``publish_time_ns`` (N,) int64 and the fields of
        :func:`flexjoint_common.msgdefs.cdr.decode_block` (JointState, WrenchStamped,
        PointStamped, Float64, Clock). BagError if the messages change layout (joint names,
        array sizes) within the bag: read those with :meth:`messages`.
        """
        name = _absolute(topic)
        info = self.topics.get(name)
        if info is None:
            raise BagError(f"bag {self.directory} has no topic {name} (topics: "
                           f"{', '.join(self.topics)})")  # fmt: skip
        logs, pubs, blocks = [], [], []
        for file, scan in self._scans:
            cids = [cid for cid, ch in scan.channels.items() if ch[1] == name]
            if cids:
                for log, pub, block in _fixed_size_messages(file, scan, set(cids), name):
                    logs.append(log)
                    pubs.append(pub)
                    blocks.append(block)
        sizes = {b.shape[1] for b in blocks if b.shape[0]}
        if len(sizes) > 1:
            raise BagError(f"topic {name}: message sizes vary ({min(sizes)}..{max(sizes)} bytes),"
                           " so they do not share one layout; read them with messages()")
        width = sizes.pop() if sizes else 0
        empty = np.empty((0, width), np.uint8)
        block = np.concatenate([b.reshape(-1, width) for b in blocks] or [empty])
        try:
            columns = cdr.decode_block(info.type, block)
        except cdr.CdrError as exc:
            raise BagError(f"topic {name}: {exc}") from None
        columns["log_time_ns"] = np.concatenate(logs or [np.empty(0, np.int64)])
        columns["publish_time_ns"] = np.concatenate(pubs or [np.empty(0, np.int64)])
        return columns

    def _file_messages(
        self, file: Path, scan: _Scan, selected: dict[int, str], raw: bool
    ) -> Iterator[BagMessage]:
        spans = [(c.offset, c.length, c.counts) for c in scan.chunks]
        spans += [(offset, length, None) for offset, length in scan.loose]
        spans.sort(key=lambda s: s[0])
        with _open_mcap(file) as fh:
            for offset, length, counts in spans:
                if counts is not None and counts and not any(cid in selected for cid in counts):
                    continue
                fh.seek(offset)
                blob = memoryview(fh.read(length))
                try:
                    records = _chunk_records(file, blob[9:]) if counts is not None else blob
                    for _, op, body in _iter_records(records):
                        if op != OP_MESSAGE:
                            continue
                        cid, _, log, pub = _MSG_FIELDS.unpack_from(body)
                        topic = selected.get(cid)
                        if topic is not None:
                            payload = bytes(body[22:])
                            msg = payload if raw else self._decode(file, scan, cid, payload)
                            yield BagMessage(topic, log, pub, msg)
                except struct.error as exc:
                    raise BagError(f"{file}: record at byte {offset} is corrupt: {exc}") from None

    def _decode(self, file: Path, scan: _Scan, cid: int, payload: bytes) -> Any:
        key = (id(scan), cid)
        decoder = self._decoders.get(key)
        if decoder is None:
            from mcap.records import Schema
            from mcap_ros2.decoder import DecoderFactory

            sid, topic, encoding, _ = scan.channels[cid]
            name, schema_encoding, data = scan.schemas.get(sid, ("", "", b""))
            decoder = DecoderFactory().decoder_for(
                encoding, Schema(id=sid, name=name, encoding=schema_encoding, data=data)
            )
            if decoder is None:
                raise BagError(
                    f"{file}: cannot decode topic {topic} (message encoding {encoding!r}, schema "
                    f"encoding {schema_encoding!r}); read it with raw=True"
                )
            self._decoders[key] = decoder
        try:
            return decoder(payload)
        except Exception as exc:  # mcap_ros2 raises plain exceptions on malformed CDR
            topic = scan.channels[cid][1]
            raise BagError(f"{file}: cannot decode a message of {topic}: {exc}") from None

    def close(self) -> None:
        """Nothing stays open between calls; kept for symmetry with BagWriter."""

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- repair -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RepairReport:
    """What :func:`repair` did to a bag."""

    path: Path
    was_complete: bool  # the MCAP file already had its summary: only metadata.yaml rewritten
    problem: str  # what was wrong ('' if nothing)
    chunks: int  # complete chunks kept
    messages: int  # messages in the repaired bag
    salvaged: int  # of which recovered from a torn final chunk
    dropped_bytes: int  # bytes at the end of the file that held no complete message

    def __str__(self) -> str:
        if self.was_complete:
            return f"{self.path}: complete ({self.messages} messages); metadata.yaml rewritten"
        return (
            f"{self.path}: repaired ({self.problem}); kept {self.chunks} chunks, "
            f"{self.messages} messages ({self.salvaged} salvaged from the torn last chunk), "
            f"dropped {self.dropped_bytes} bytes"
        )


def repair(path: str | os.PathLike[str]) -> RepairReport:
    """Rewrite the MCAP summary and metadata.yaml of a bag whose writer died.

    Everything readable is kept: every complete chunk, byte for byte, and the complete messages
    of a torn final chunk. The repaired file is written beside the original and renamed over it
    only once complete, so an interrupted repair loses nothing. A complete bag only gets its
    metadata.yaml regenerated from the MCAP file.
    """
    directory, files, meta = _bag_files(Path(path).absolute())
    if len(files) != 1:
        raise BagError(f"bag {directory}: repair handles single-file bags, found {len(files)}")
    file = files[0]
    custom = (meta or {}).get("custom_data") or None
    with _open_mcap(file) as fh:
        scan = _scan_mcap(file, fh)
        if scan.complete:
            n = scan.message_count
            info = _bag_metadata([(file.name, n, scan.start, scan.end)], _scan_topics(scan), custom)
            _write_metadata_yaml(directory, info)
            return RepairReport(directory, True, "", len(scan.chunks), n, 0, 0)
        if not scan.header:
            raise BagError(f"{file}: no MCAP header record; nothing to repair")
        size = os.fstat(fh.fileno()).st_size
        tmp = file.with_name(file.name + ".repair")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        try:
            out = _McapFile(tmp, header_body=scan.header)
        except OSError as exc:
            raise BagError(f"cannot write {tmp}: {exc.strerror or exc}") from None
        try:
            salvaged, salvaged_bytes = _rewrite(file, fh, scan, out)
            n = sum(out.counts.values())
            start, end = (out.start, out.end) if n else (0, 0)
            counted = _Scan(schemas=scan.schemas, channels=scan.channels, counts=out.counts)
            info = _bag_metadata([(file.name, n, start, end)], _scan_topics(counted), custom)
            out.add_metadata("rosbag2", {"serialized_metadata": _yaml_text(info)})
            out.finish()
        except BaseException:
            out.close()
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
    os.replace(tmp, file)
    _write_metadata_yaml(directory, info)
    dropped = size - scan.data_end - salvaged_bytes
    return RepairReport(directory, False, scan.problem, len(scan.chunks), n, salvaged, dropped)


def _rewrite(file: Path, fh: BinaryIO, scan: _Scan, out: _McapFile) -> tuple[int, int]:
    """Copy the readable content of ``scan`` into ``out``; (messages, bytes) salvaged from a
    torn final chunk."""
    for sid, (name, encoding, data) in sorted(scan.schemas.items()):
        out.add_schema(sid, name, encoding, data)
    for cid, (sid, topic, encoding, meta) in sorted(scan.channels.items()):
        out.add_channel(cid, sid, topic, encoding, meta)
    spans = [(c.offset, c.length, True) for c in scan.chunks]
    spans += [(offset, length, False) for offset, length in scan.loose]
    loose: list[memoryview] = []
    for offset, length, is_chunk in sorted(spans):
        fh.seek(offset)
        blob = memoryview(fh.read(length))
        if not is_chunk:
            loose.append(blob)
            continue
        if loose:
            _write_as_chunk(out, loose)
            loose = []
        _write_as_chunk(out, [_chunk_records(file, blob[9:])])
    salvaged = []
    if scan.torn_chunk is not None:
        salvaged = _torn_messages(memoryview(scan.torn_chunk[1]))
        loose += salvaged
    if loose:
        _write_as_chunk(out, loose)
    return len(salvaged), sum(len(m) for m in salvaged)


def _torn_messages(torn: memoryview) -> list[memoryview]:
    """The complete message records at the start of a torn, uncompressed chunk record."""
    try:
        c = _Cursor(torn, 9 + _CHUNK_HEAD.size)
        if c.string() != "":
            return []
        c.u64()
    except (struct.error, UnicodeDecodeError):
        return []
    out = []
    pos = c.pos
    while pos + 9 <= len(torn):
        op, length = _RECORD.unpack_from(torn, pos)
        if pos + 9 + length > len(torn) or op != OP_MESSAGE or length < 22:
            break
        out.append(torn[pos : pos + 9 + length])
        pos += 9 + length
    return out


def _write_as_chunk(out: _McapFile, parts: list[memoryview]) -> None:
    """Write records (messages, possibly schemas and channels) as one chunk."""
    records = b"".join(parts)
    pairs: dict[int, array] = {}
    start, end = _MAX_TIME, 0
    for offset, op, body in _iter_records(memoryview(records)):
        if op != OP_MESSAGE:
            continue
        cid, _, log, _ = _MSG_FIELDS.unpack_from(body)
        idx = pairs.setdefault(cid, array("Q"))
        idx.append(log)
        idx.append(offset)
        start, end = min(start, log), max(end, log)
    if pairs:
        out.write_chunk(records, start, end, {cid: pairs[cid].tobytes() for cid in sorted(pairs)})


def _scan_topics(scan: _Scan) -> list[tuple[str, TopicInfo]]:
    return [_channel_info(scan, cid, {}) for cid in sorted(scan.channels)]
