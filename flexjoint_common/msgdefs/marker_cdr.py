"""CDR of visualization_msgs/MarkerArray from :class:`flexjoint_common.arm_markers.Marker`.

XCDR1 little endian as in :mod:`.cdr` (encapsulation ``00 01 00 00``, each primitive aligned
to its size from the end of that header, strings as uint32 length with the NUL, sequences as
uint32 count). The fields we do not set are the message's defaults: action ADD, lifetime 0,
frame_locked false, no colors, texture, uv coordinates, text or mesh. No ROS import; the
bytes are checked against rclpy's serialisation and mcap_ros2's encoder (test_markers.py).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from ..arm_markers import Marker
from .cdr import ENCAPSULATION, split_stamp

__all__ = ["MARKER_ARRAY", "encode_marker_array"]

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    def align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += bytes(pad)

    def pack(self, fmt: str, size: int, *values: object) -> None:
        self.align(size)
        self.buf += struct.pack("<" + fmt, *values)

    def string(self, text: str) -> None:
        data = text.encode()
        self.pack("I", 4, len(data) + 1)
        self.buf += data + b"\0"


def _marker(w: _Writer, m: Marker) -> None:
    sec, nsec = split_stamp(m.stamp_ns)
    w.pack("iI", 4, sec, nsec)  # header.stamp
    w.string(m.frame_id)
    w.string(m.ns)
    w.pack("iii", 4, m.id, m.type, 0)  # id, type, action ADD
    w.pack("7d", 8, *m.position, *m.orientation)  # pose
    w.pack("3d", 8, *m.scale)
    w.pack("4f", 4, *m.color)
    w.pack("iI?", 4, 0, 0, False)  # lifetime, frame_locked
    w.pack("I", 4, len(m.points))
    if m.points:
        w.align(8)
        w.buf += struct.pack(f"<{3 * len(m.points)}d", *(c for p in m.points for c in p))
    w.pack("I", 4, 0)  # colors
    w.string("")  # texture_resource
    w.pack("iI", 4, 0, 0)  # texture.header.stamp
    w.string("")  # texture.header.frame_id
    w.string("")  # texture.format
    w.pack("I", 4, 0)  # texture.data
    w.pack("I", 4, 0)  # uv_coordinates
    w.string("")  # text
    w.string("")  # mesh_resource
    w.string("")  # mesh_file.filename
    w.pack("I", 4, 0)  # mesh_file.data
    w.pack("?", 1, False)  # mesh_use_embedded_materials


def encode_marker_array(markers: Sequence[Marker]) -> bytes:
    """The serialized MarkerArray of ``markers``, in order."""
    w = _Writer()
    w.pack("I", 4, len(markers))
    for m in markers:
        _marker(w, m)
    return bytes(w.buf)
