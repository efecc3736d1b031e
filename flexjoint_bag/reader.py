"""BagReader: rosbag2 MCAP bags read by summary or by a sequential scan (torn files included)."""

from __future__ import annotations

import contextlib
import os
import struct
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import numpy as np
import yaml
from numpy.typing import NDArray

from flexjoint_bag.errors import BagError
from flexjoint_bag.foreign import ForeignStorage, is_foreign
from flexjoint_bag.mcap import (
    _FOOTER,
    _FOOTER_SIZE,
    _MSG_FIELDS,
    _RECORD,
    _U16,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    _ChunkInfo,
    _Cursor,
)
from flexjoint_bag.metadata import TopicInfo
from flexjoint_bag.qos import QosProfile
from flexjoint_bag.topics import absolute_topic
from flexjoint_common import msgdefs
from flexjoint_common.msgdefs import cdr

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


def _bag_files(
    path: Path, *, foreign: bool = False
) -> tuple[Path, list[Path], dict[str, Any] | None]:
    """(bag directory, its MCAP files, its parsed metadata.yaml or None); with ``foreign``, the
    files of a bag in another storage (:mod:`.foreign`) too, else BagError for such a bag."""
    if not path.exists():
        raise BagError(f"no bag at {path}: no such file or directory")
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
    if is_foreign(meta, files):
        listed = meta.get("relative_file_paths") or []
        if not foreign:
            raise BagError(f"bag {directory}: storage {meta.get('storage_identifier')!r}"
                           f"{_compression(meta)} is not mcap")
        return directory, [directory / Path(p).name for p in listed], meta
    if not files:
        listed = (meta or {}).get("relative_file_paths") or []
        files = [directory / Path(p).name for p in listed] or sorted(directory.glob("*.mcap"))
        missing = [str(p) for p in files if not p.is_file()]
        if missing:
            raise BagError(f"bag {directory}: metadata.yaml lists missing files {missing}")
        if not files:
            if meta is None and any(directory.glob("*.db3")):
                raise BagError(f"bag {directory} holds a .db3 file but no metadata.yaml (a "
                               "rosbag2 sqlite3 bag is read through its metadata.yaml)")
            raise BagError(f"bag {directory} holds no .mcap file"
                           + ("" if any(directory.iterdir()) else " (the directory is empty)"))
    return directory, files, meta


def _compression(meta: Mapping[str, Any]) -> str:
    mode = str(meta.get("compression_mode") or "").lower()
    return f" with {meta.get('compression_format')} {mode} compression" if mode else ""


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
    Messages come in file order, which is the order they were written. A bag in another
    storage (sqlite3, rosbag2's file or message compression) is read through ``rosbags``
    (:mod:`.foreign`) behind the same interface; its publish times are its log times.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path).absolute()
        self.directory, self.files, self.metadata = _bag_files(self.path, foreign=True)
        self._scans: list[tuple[Path, _Scan]] = []
        self._decoders: dict[Any, Any] = {}
        self._foreign: ForeignStorage | None = None
        if is_foreign(self.metadata, self.files):
            assert self.metadata is not None
            self._foreign = ForeignStorage(self.directory, self.metadata)
            self.topics: dict[str, TopicInfo] = dict(self._foreign.topics)
            return
        for file in self.files:
            with _open_mcap(file) as fh:
                self._scans.append((file, _scan_mcap(file, fh)))
        from_meta = {}
        for entry in (self.metadata or {}).get("topics_with_message_count") or []:
            tm = entry.get("topic_metadata") or {}
            from_meta[tm.get("name", "")] = tm
        self.topics = {}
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

    def require_complete(self) -> None:
        """BagError, pointing to ``flexjoint bag-repair``, if a file has no summary (its writer
        died, or the file was cut): what a command that reads the whole run refuses."""
        if not self.complete:
            raise BagError(f"bag {self.directory} is incomplete or torn ({self.problem}); "
                           f"`flexjoint bag-repair {self.directory}` restores it")  # fmt: skip

    @property
    def start_time_ns(self) -> int:
        """Log time of the earliest message (0 for an empty bag)."""
        if self._foreign is not None:
            return self._foreign.start_time_ns
        starts = [s.start for _, s in self._scans if s.message_count]
        return min(starts, default=0)

    @property
    def end_time_ns(self) -> int:
        """Log time of the latest message (0 for an empty bag)."""
        if self._foreign is not None:
            return self._foreign.end_time_ns
        return max((s.end for _, s in self._scans if s.message_count), default=0)

    def messages(
        self, topics: Sequence[str] | str | None = None, *, raw: bool = False
    ) -> Iterator[BagMessage]:
        """Iterate ``(topic, log_time_ns, publish_time_ns, msg)``: ``msg`` decoded (an object
        with the message's fields, by mcap_ros2) or, with ``raw``, the CDR bytes."""
        wanted = None
        if topics is not None:
            names = [topics] if isinstance(topics, str) else list(topics)
            wanted = {absolute_topic(t) for t in names}
            unknown = wanted - set(self.topics)
            if unknown:
                raise BagError(
                    f"bag {self.directory} has no topic {', '.join(sorted(unknown))} "
                    f"(topics: {', '.join(self.topics)})"
                )
        if self._foreign is not None:
            for topic, log, payload in self._foreign.raw(wanted):
                yield BagMessage(topic, log, log, payload if raw else self._decode_foreign(topic,
                                                                                          payload))
            return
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
        name = absolute_topic(topic)
        info = self.topics.get(name)
        if info is None:
            raise BagError(f"bag {self.directory} has no topic {name} (topics: "
                           f"{', '.join(self.topics)})")  # fmt: skip
        logs, pubs, blocks = [], [], []
        if self._foreign is not None:
            logs, blocks = self._foreign_block(name)
            pubs = logs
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

    def _foreign_block(self, topic: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """([log times], [(n, size) payloads]) of a foreign bag's topic (:meth:`arrays`)."""
        assert self._foreign is not None
        times, payloads = [], []
        for _, log, payload in self._foreign.raw({topic}):
            times.append(log)
            payloads.append(payload)
        sizes = {len(p) for p in payloads}
        if len(sizes) > 1:
            raise BagError(f"topic {topic}: message sizes vary, so they do not share one "
                           "layout; read them with messages()")  # fmt: skip
        width = sizes.pop() if sizes else 0
        block = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), width)
        return [np.array(times, np.int64)], [block]

    def _decode_foreign(self, topic: str, payload: bytes) -> Any:
        assert self._foreign is not None
        name, schema_encoding, data = self._foreign.schema(topic)
        where = f"bag {self.directory}"
        return self._decode_with(("foreign", topic), where, topic, "cdr",
                                 (0, name, schema_encoding, data), payload)  # fmt: skip

    def _decode(self, file: Path, scan: _Scan, cid: int, payload: bytes) -> Any:
        sid, topic, encoding, _ = scan.channels[cid]
        name, schema_encoding, data = scan.schemas.get(sid, ("", "", b""))
        return self._decode_with((id(scan), cid), str(file), topic, encoding,
                                 (sid, name, schema_encoding, data), payload)  # fmt: skip

    def _decode_with(
        self, key: Any, where: str, topic: str, encoding: str,
        schema: tuple[int, str, str, bytes], payload: bytes,
    ) -> Any:  # fmt: skip
        decoder = self._decoders.get(key)
        if decoder is None:
            from mcap.records import Schema
            from mcap_ros2.decoder import DecoderFactory

            sid, name, schema_encoding, data = schema
            try:
                decoder = DecoderFactory().decoder_for(
                    encoding, Schema(id=sid, name=name, encoding=schema_encoding, data=data)
                )
            except Exception as exc:  # mcap_ros2 raises plain exceptions on a bad definition
                raise BagError(f"{where}: cannot decode topic {topic}: {exc}") from None
            if decoder is None:
                raise BagError(
                    f"{where}: cannot decode topic {topic} (message encoding {encoding!r}, "
                    f"schema encoding {schema_encoding!r}); read it with raw=True"
                )
            self._decoders[key] = decoder
        try:
            return decoder(payload)
        except Exception as exc:  # mcap_ros2 raises plain exceptions on malformed CDR
            raise BagError(f"{where}: cannot decode a message of {topic}: {exc}") from None

    def close(self) -> None:
        """Nothing stays open between calls (but a foreign bag's database)."""
        if self._foreign is not None:
            self._foreign.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
