"""BagWriter: a rosbag2 MCAP bag written chunk by chunk, crash safe (see the package docstring)."""

from __future__ import annotations

import bisect
import contextlib
import errno
import functools
import os
import re
import struct
import time
from array import array
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_bag.errors import BagError
from flexjoint_bag.mcap import (
    _MAX_TIME,
    _MSG_HEADER,
    CHUNK_OPENING,
    COMPRESSIONS,
    DEFAULT_ZSTD_LEVEL,
    OP_MESSAGE,
    _McapFile,
)
from flexjoint_bag.metadata import TopicInfo, _bag_metadata, _write_metadata_yaml, _yaml_text
from flexjoint_bag.qos import QosProfile, offered_qos
from flexjoint_bag.topics import TOPIC_NAME, absolute_topic
from flexjoint_common import msgdefs
from flexjoint_common.msgdefs import cdr

DEFAULT_CHUNK_SIZE = 512 * 1024  # bytes: ~0.6 s of the contract's 1 kHz topics
DEFAULT_CHUNK_DURATION_NS = 1_000_000_000  # a chunk never spans more log time than this
METADATA_INTERVAL_S = 1.0  # metadata.yaml is rewritten after a chunk at most this often


_BAG_FILES = re.compile(r"^(metadata\.yaml(\.tmp)?|.*\.mcap(\.repair)?)$")


# ---- writer -------------------------------------------------------------------------------------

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
    compression, compression_level
        Chunk compression, "" (none) or "zstd" (the choice of rosbag2's MCAP presets
        ``zstd_fast`` / ``zstd_small``), and the zstd level. The records inside a chunk are the
        same bytes either way.
    max_bag_size, max_bag_duration_ns
        Split the recording into ``NAME_0.mcap``, ``NAME_1.mcap``, ... (0: never), as ``ros2 bag
        record --max-bag-size / --max-bag-duration`` does: a file is closed (its summary
        written) after the chunk that takes it to ``max_bag_size`` bytes (so it is at most one
        chunk larger), or once it spans ``max_bag_duration_ns`` of log time (the chunk is cut
        there: it ends with the first message at or past the limit). Every file is a complete
        MCAP file with all the schemas and channels; metadata.yaml lists them all. The MCAP
        indexes that a file's summary needs stay in memory until the file is closed, so
        splitting bounds them.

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
        compression: str = "",
        compression_level: int = DEFAULT_ZSTD_LEVEL,
        max_bag_size: int = 0,
        max_bag_duration_ns: int = 0,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise BagError(f"compression: must be one of {', '.join(map(repr, COMPRESSIONS))}, "
                           f"got {compression!r}")  # fmt: skip
        for what, value in (("compression_level", compression_level),
                            ("max_bag_size", max_bag_size),
                            ("max_bag_duration_ns", max_bag_duration_ns)):  # fmt: skip
            if isinstance(value, bool) or not isinstance(value, int):
                raise BagError(f"{what}: must be an int, got {value!r}")
        if not -7 <= compression_level <= 22:
            raise BagError(f"compression_level: zstd levels are -7..22, got {compression_level}")
        if max_bag_size < 0 or max_bag_duration_ns < 0:
            raise BagError("max_bag_size, max_bag_duration_ns: must be >= 0 (0: no split)")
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
        self._compression = (compression, compression_level)
        self._max_size, self._max_duration = max_bag_size, max_bag_duration_ns
        self.mcap_path = self.path / f"{name}_0.mcap"  # the file being written
        try:
            self._file = self._new_file(self.mcap_path)
        except OSError as exc:
            raise BagError(f"cannot create {self.mcap_path}: {exc.strerror or exc}") from None
        self._done_files: list[tuple[str, int, int, int]] = []  # closed: name, count, start, end
        # the current file ends at log time _deadline (set by its first message when splitting
        # by duration: _deadline_pending)
        self._deadline, self._deadline_pending = _MAX_TIME, max_bag_duration_ns > 0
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

        ``type_name`` is ``pkg/msg/Type``; ``qos`` defaults to :func:`offered_qos`. Creating an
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
        if not isinstance(name, str) or not TOPIC_NAME.match(name):
            raise BagError(f"invalid topic name {name!r} (ROS names: letters, digits, _ and /)")
        topic = absolute_topic(name)
        try:
            full_type = msgdefs.normalize_type(type_name)
            schema = msgdefs.schema_text(full_type)
            type_hash = msgdefs.type_hash(full_type)
        except (ValueError, msgdefs.MsgDefError) as exc:
            raise BagError(f"topic {topic}: {exc}") from None
        qos = offered_qos(topic) if qos is None else qos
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
            if self._deadline_pending:
                self._start_deadline(log_time_ns)
        if log_time_ns > self._chunk_end:
            self._chunk_end = log_time_ns
        if self._committed >= self._chunk_size or (
            log_time_ns - self._chunk_start >= self._chunk_duration
            or log_time_ns >= self._deadline
        ):
            self._flush_chunk()

    def _start_deadline(self, first_log_ns: int) -> None:
        self._deadline = first_log_ns + self._max_duration
        self._deadline_pending = False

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
            if self._deadline_pending:
                self._start_deadline(chunk_start)
            # the first message after which write() would flush: by size (its end reaches
            # first + the room left in the chunk), by duration (its log time reaches limit)
            reach = first + self._chunk_size - base
            r_size = max(reach - 1, 0) // row_size
            j_size = r_size * n_topics + bisect.bisect_left(rec_ends, reach - r_size * row_size)
            limit = min(chunk_start + self._chunk_duration, self._deadline)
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
            split = (self._max_size and self._file.offset >= self._max_size) or (
                self._chunk_end >= self._deadline
            )
            if not self._reuse_buf or len(self._buf) > 2 * self._chunk_size + 65536:
                self._buf = bytearray(CHUNK_OPENING)  # (message by message: grown by appends)
            self._idx = array("Q")
            self._committed = 0
            self._chunk_start, self._chunk_end = _MAX_TIME, 0
            if split:
                self._next_file()
            elif time.monotonic() >= self._metadata_due:
                self._write_metadata(raw=True)
        except OSError as exc:
            raise self._fail(exc) from None
        finally:
            self._flushing = False
        if self._close_pending:
            self.close()

    def _new_file(self, path: Path) -> _McapFile:
        compression, level = self._compression
        return _McapFile(path, compression=compression, level=level)

    def _next_file(self) -> None:
        """Close the current file (summary, as at :meth:`close`) and go on in the next one,
        which gets every schema and channel first. The next file is created before the current
        one is finished, so a failure (OSError) leaves the current one open to finalize."""
        old = self._file
        k = len(self._done_files) + 1
        path = self.path / f"{self.path.name}_{k}.mcap"
        new = self._new_file(path)
        try:
            new.copy_definitions(old)
            self._write_metadata(to_disk=False)
            old.add_metadata("rosbag2", {"serialized_metadata": _yaml_text(self._metadata)})
            old.finish()
        except BaseException:
            new.close()
            with contextlib.suppress(OSError):
                path.unlink()
            raise
        self._done_files.append(self._file_entry())
        self._file, self.mcap_path = new, path
        self._deadline, self._deadline_pending = _MAX_TIME, self._max_duration > 0
        self._write_metadata(raw=True)

    def _file_entry(self) -> tuple[str, int, int, int]:
        f = self._file
        return (self.mcap_path.name, sum(f.counts.values()), f.start, f.end)

    def _write_metadata(self, *, to_disk: bool = True, raw: bool = False) -> None:
        files = [*self._done_files, self._file_entry()]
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
        """The latest log time in the chunks written to the files (0 if none)."""
        return max([self._file.end] + [f[3] for f in self._done_files])

    @property
    def files(self) -> list[Path]:
        """The bag's MCAP files so far (``NAME_0.mcap``, ... : more than one when split)."""
        return [self.path / f[0] for f in self._done_files] + [self.mcap_path]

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
