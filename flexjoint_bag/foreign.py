"""Bags in a storage that :mod:`.reader`'s own MCAP parser does not read, through ``rosbags``.

rosbag2's sqlite3 storage (``NAME_0.db3``, the format of many existing recordings) and rosbag2's
file or message compression (``NAME_0.mcap.zstd``, ``compression_mode: file | message``) are
read with ``rosbags.rosbag2.Reader`` (already a dependency). :class:`~.reader.BagReader` keeps
one interface over both: topics from metadata.yaml, messages as raw CDR with their log time;
the storages keep no publish time, so it is the log time.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from flexjoint_bag.errors import BagError
from flexjoint_bag.metadata import TopicInfo
from flexjoint_bag.qos import QosProfile
from flexjoint_common import msgdefs

__all__ = ["ForeignStorage", "is_foreign"]


def is_foreign(meta: Mapping[str, Any] | None, files: list[Path]) -> bool:
    """Whether the bag needs :class:`ForeignStorage`: a storage other than mcap, or rosbag2's
    own compression of files or messages."""
    if meta is None:
        return False
    mode = str(meta.get("compression_mode") or "").lower()
    return meta.get("storage_identifier", "mcap") != "mcap" or mode not in ("", "none")


class ForeignStorage:
    """A rosbag2 bag directory read by ``rosbags``; BagError (one line) for whatever it refuses."""

    def __init__(self, directory: Path, meta: Mapping[str, Any]) -> None:
        from rosbags.rosbag2 import Reader

        self.directory = directory
        self.storage = str(meta.get("storage_identifier", ""))
        try:
            self._reader = Reader(directory)
            self._reader.open()
        except Exception as exc:  # rosbags and apsw raise what they like
            raise BagError(f"bag {directory} ({self.storage} storage): "
                           f"{_one_line(exc)}") from None  # fmt: skip
        self.connections = {c.topic: c for c in self._reader.connections}
        self.topics: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            tm = _topic_metadata(meta, conn.topic)
            profiles: tuple[QosProfile, ...] = ()
            with contextlib.suppress(BagError):
                profiles = QosProfile.parse_list(tm.get("offered_qos_profiles"))
            digest = conn.digest or ""
            if not digest:
                with contextlib.suppress(msgdefs.MsgDefError, ValueError):
                    digest = msgdefs.type_hash(conn.msgtype)
            self.topics[conn.topic] = TopicInfo(conn.msgtype, conn.msgcount,
                                                profiles[0] if profiles else None, digest)
        count = self._reader.message_count
        self.start_time_ns = self._reader.start_time if count else 0
        self.end_time_ns = self._reader.end_time - 1 if count else 0

    def raw(self, topics: set[str] | None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time [ns], CDR bytes) of the messages of ``topics`` (None: all)."""
        conns = [c for t, c in self.connections.items() if topics is None or t in topics]
        if not conns:
            return
        try:
            for conn, log, data in self._reader.messages(conns):
                yield conn.topic, log, bytes(data)
        except Exception as exc:  # a corrupt database, a bad zstd frame
            raise BagError(f"bag {self.directory} ({self.storage} storage): "
                           f"{_one_line(exc)}") from None  # fmt: skip

    def schema(self, topic: str) -> tuple[str, str, bytes]:
        """(type, schema encoding, definition) of a topic: the installed definition of the
        type where there is one, else the one the bag stores (ros2msg)."""
        conn = self.connections[topic]
        try:
            return conn.msgtype, "ros2msg", msgdefs.schema_text(conn.msgtype).encode()
        except (msgdefs.MsgDefError, ValueError):
            data = getattr(conn.msgdef, "data", "") or ""
            return conn.msgtype, "ros2msg" if data else "", data.encode()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._reader.close()


def _topic_metadata(meta: Mapping[str, Any], topic: str) -> Mapping[str, Any]:
    for entry in meta.get("topics_with_message_count") or []:
        tm = (entry or {}).get("topic_metadata") or {}
        if tm.get("name") == topic:
            return tm
    return {}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return " ".join(text.split())
