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

    def pack(self, fmt: str, size: int, *values: object) -> int:
        """Append ``values`` aligned to ``size``; returns where they start."""
        self.align(size)
        at = len(self.buf)
        self.buf += struct.pack("<" + fmt, *values)
        return at

    def string(self, text: str) -> None:
        data = text.encode()
        self.pack("I", 4, len(data) + 1)
        self.buf += data + b"\0"


_STAMP, _ID_TYPE, _POSE_SCALE, _COLOR = (struct.Struct(f) for f in ("<iI", "<ii", "<10d", "<4f"))
_CACHE_LIMIT = 64  # layouts kept (one per set of markers: names, point counts)


def _marker(w: _Writer, m: Marker) -> tuple[int, int, int, int, int]:
    """Append ``m`` with zeros where its values go; returns their offsets (stamp, id and type,
    pose and scale, color, points)."""
    at_stamp = w.pack("iI", 4, 0, 0)  # header.stamp
    w.string(m.frame_id)
    w.string(m.ns)
    at_id = w.pack("iii", 4, 0, 0, 0)  # id, type, action ADD
    at_pose = w.pack("10d", 8, *([0.0] * 10))  # pose (position, orientation), then scale
    at_color = w.pack("4f", 4, 0.0, 0.0, 0.0, 0.0)
    w.pack("iI?", 4, 0, 0, False)  # lifetime, frame_locked
    w.pack("I", 4, len(m.points))
    at_points = len(w.buf)
    if m.points:
        w.align(8)
        at_points = len(w.buf)
        w.buf += bytes(24 * len(m.points))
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
    return at_stamp, at_id, at_pose, at_color, at_points


_LAYOUTS: dict[tuple, tuple[bytes, list[tuple[int, int, int, int, int]]]] = {}


def _layout(markers: Sequence[Marker]) -> tuple[bytes, list[tuple[int, int, int, int, int]]]:
    """The message with every value zero and where each marker's values go (cached by the
    markers' frames, names and point counts: all that moves the offsets)."""
    key = tuple((m.frame_id, m.ns, len(m.points)) for m in markers)
    layout = _LAYOUTS.get(key)
    if layout is None:
        w = _Writer()
        w.pack("I", 4, len(markers))
        offsets = [_marker(w, m) for m in markers]
        if len(_LAYOUTS) >= _CACHE_LIMIT:
            _LAYOUTS.clear()
        layout = _LAYOUTS[key] = (bytes(w.buf), offsets)
    return layout


def encode_marker_array(markers: Sequence[Marker]) -> bytes:
    """The serialized MarkerArray of ``markers``, in order."""
    template, offsets = _layout(markers)
    buf = bytearray(template)
    for m, (at_stamp, at_id, at_pose, at_color, at_points) in zip(markers, offsets, strict=True):
        _STAMP.pack_into(buf, at_stamp, *split_stamp(m.stamp_ns))
        _ID_TYPE.pack_into(buf, at_id, m.id, m.type)
        _POSE_SCALE.pack_into(buf, at_pose, *m.position, *m.orientation, *m.scale)
        _COLOR.pack_into(buf, at_color, *m.color)
        if m.points:
            struct.pack_into(f"<{3 * len(m.points)}d", buf, at_points,
                             *(c for p in m.points for c in p))  # fmt: skip
    return bytes(buf)
