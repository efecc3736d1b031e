"""Topic names as rosbag2 stores them: absolute (``/joint_states``), ROS name syntax."""

from __future__ import annotations

import re

#: A ROS topic name, relative or absolute (``~`` allowed as the first token).
TOPIC_NAME = re.compile(r"^/?(?:[A-Za-z_~][A-Za-z0-9_]*)(?:/[A-Za-z_][A-Za-z0-9_]*)*$")


def absolute_topic(topic: str) -> str:
    """``topic`` with a leading ``/`` (the name a bag records)."""
    return topic if topic.startswith("/") else "/" + topic
