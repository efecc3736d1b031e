"""``metadata.yaml`` (rosbag2_bagfile_information, version 9), block style as rosbag2 writes it."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexjoint_bag.qos import QosProfile
from flexjoint_bag.yaml_block import yaml_lines

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"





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
    return "\n".join(yaml_lines(info, 0))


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
