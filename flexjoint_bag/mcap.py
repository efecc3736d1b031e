"""MCAP records (https://mcap.dev/spec): opcodes, record layouts, the low-level file writer."""

from __future__ import annotations

import errno
import os
import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

#: The MCAP header's library field.
LIBRARY = "flexjoint.bag 1"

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


#: Chunk compressions the writer offers ("" none); the reader also reads lz4.
COMPRESSIONS = ("", "zstd")
DEFAULT_ZSTD_LEVEL = 1  # zstd's fast end: ~1/4 of the size for ~1.5 % of one core at 1 MB/s


def _zstd_compressor(level: int) -> Any:
    try:
        import zstandard
    except ImportError:  # pragma: no cover (a dependency of mcap and of this package)
        raise OSError(errno.ENOSYS, "zstd compression needs the zstandard package") from None
    return zstandard.ZstdCompressor(level=level, write_content_size=True)


class _McapFile:
    """Append-only MCAP writer of records; the summary at :meth:`finish`. ``compression``
    ("" or "zstd", :data:`COMPRESSIONS`) compresses each chunk's records (the message indexes
    keep their offsets into the uncompressed records, as the specification has them)."""

    def __init__(
        self, path: Path, header_body: bytes | None = None, *, compression: str = "",
        level: int = DEFAULT_ZSTD_LEVEL,
    ) -> None:  # fmt: skip
        if compression not in COMPRESSIONS:
            raise ValueError(f"chunk compression must be one of {COMPRESSIONS}, got "
                             f"{compression!r}")  # fmt: skip
        self.compression = compression
        self._compressor = _zstd_compressor(level) if compression == "zstd" else None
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
            packed = self._compressor.compress(records) if self._compressor else None
        if packed is not None:
            self._write_packed_chunk(packed, size, crc, start, end, indexes)
            return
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

    def _write_packed_chunk(
        self, packed: bytes, size: int, crc: int, start: int, end: int,
        indexes: Mapping[int, bytes | bytearray | memoryview],
    ) -> None:  # fmt: skip
        """A compressed chunk (``packed``: its ``size`` bytes of records, compressed) and its
        message indexes, in one :meth:`write`."""
        opening = (_CHUNK_HEAD.pack(start, end, size, crc) + _string(self.compression)
                   + _U64.pack(len(packed)))  # fmt: skip
        chunk_length = 9 + len(opening) + len(packed)
        parts: list[Any] = [_RECORD.pack(OP_CHUNK, chunk_length - 9), opening, packed]
        at = self.offset
        index_offsets, counts, pos = {}, {}, at + chunk_length
        for cid, pairs in indexes.items():
            view = _bytes_view(pairs)
            n = view.nbytes
            parts += (_INDEX_HEAD.pack(OP_MESSAGE_INDEX, 6 + n, cid, n), view.tobytes())
            index_offsets[cid] = pos
            counts[cid] = n // 16
            pos += 15 + n
        self.write(b"".join(parts))
        self.chunks.append(_ChunkInfo(start, end, at, chunk_length, index_offsets,
                                      pos - at - chunk_length, self.compression, len(packed),
                                      size, counts))  # fmt: skip
        for cid, n in counts.items():
            self.counts[cid] = self.counts.get(cid, 0) + n
        self.start, self.end = min(self.start, start), max(self.end, end)

    def copy_definitions(self, other: _McapFile) -> None:
        """The schema and channel records of ``other`` (a split bag's previous file)."""
        self.write(b"".join(other.schemas + other.channels))
        self.schemas += other.schemas
        self.channels += other.channels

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
