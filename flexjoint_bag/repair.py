"""repair(): the summary and metadata.yaml of a bag whose writer died, rewritten."""

from __future__ import annotations

import contextlib
import os
import struct
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from flexjoint_bag.errors import BagError
from flexjoint_bag.mcap import (
    _CHUNK_HEAD,
    _MAX_TIME,
    _MSG_FIELDS,
    _RECORD,
    OP_MESSAGE,
    _Cursor,
    _McapFile,
)
from flexjoint_bag.metadata import TopicInfo, _bag_metadata, _write_metadata_yaml, _yaml_text
from flexjoint_bag.reader import (
    _bag_files,
    _channel_info,
    _chunk_records,
    _iter_records,
    _open_mcap,
    _Scan,
    _scan_mcap,
)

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

    Everything readable is kept: every complete chunk (byte for byte if uncompressed; a
    compressed one is stored decompressed), and the complete messages of a torn final chunk. The
    repaired file is written beside the original and renamed over it only once complete, so an
    interrupted repair loses nothing. A complete file only gets its metadata.yaml entry
    regenerated; of a split bag (``NAME_0.mcap``, ``NAME_1.mcap``, ...), each incomplete file is
    repaired (usually the last one: the others were closed when the next one began).
    """
    directory, files, meta = _bag_files(Path(path).absolute())
    custom = (meta or {}).get("custom_data") or None
    entries: list[tuple[str, int, int, int]] = []
    topics: dict[str, TopicInfo] = {}
    reports = []
    for file in files:
        entry, file_topics, report = _repair_file(directory, file, custom)
        entries.append(entry)
        reports.append(report)
        for topic, info in file_topics:
            prev = topics.get(topic)
            topics[topic] = info if prev is None else TopicInfo(
                prev.type, prev.count + info.count, prev.qos, prev.type_hash)
    _write_metadata_yaml(directory, _bag_metadata(entries, list(topics.items()), custom))
    if len(reports) == 1:
        return reports[0]
    problems = "; ".join(f"{f.name}: {r.problem}" for f, r in zip(files, reports, strict=True)
                         if r.problem)  # fmt: skip
    return RepairReport(directory, all(r.was_complete for r in reports), problems,
                        sum(r.chunks for r in reports), sum(r.messages for r in reports),
                        sum(r.salvaged for r in reports), sum(r.dropped_bytes for r in reports))


def _repair_file(
    directory: Path, file: Path, custom: dict[str, str] | None
) -> tuple[tuple[str, int, int, int], list[tuple[str, TopicInfo]], RepairReport]:
    """Repair one MCAP file of the bag if incomplete: (its metadata.yaml file entry, its topics
    with their counts, the report)."""
    with _open_mcap(file) as fh:
        scan = _scan_mcap(file, fh)
        if scan.complete:
            n = scan.message_count
            report = RepairReport(directory, True, "", len(scan.chunks), n, 0, 0)
            return (file.name, n, scan.start, scan.end), _scan_topics(scan), report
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
            file_topics = _scan_topics(counted)
            info = _bag_metadata([(file.name, n, start, end)], file_topics, custom)
            out.add_metadata("rosbag2", {"serialized_metadata": _yaml_text(info)})
            out.finish()
        except BaseException:
            out.close()
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
    os.replace(tmp, file)
    dropped = size - scan.data_end - salvaged_bytes
    report = RepairReport(directory, False, scan.problem, len(scan.chunks), n, salvaged, dropped)
    return (file.name, n, start, end), file_topics, report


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
