"""What ``arm_markers`` shows (visualization_msgs/MarkerArray), as plain data, no ROS.

One instant of the run, in frame ``world`` with absolute poses (no tf): the links (a line
strip through the joints and the tip, from the planar chain's forward kinematics, the same as
the model's ``tip``), the joints, the tip, each constraint as a plane (a thin box through the
line n·p + o = 0, its x axis along the normal n), the desired tip p_d (``ee_reference``), the
nominal tip p_nc (``ee_nominal``) and the contact force F (the force of ``contact_wrench``) as
an arrow from the tip to p_tip + ``force_scale`` F. Each marker carries the stamp of the
message it was drawn from. :func:`arm_markers` gives the list, :mod:`.msgdefs.marker_cdr`
encodes it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .config import ArmParams
from .constraints import HalfPlaneSet
from .contract import WORLD_FRAME

__all__ = [
    "ARM_MARKERS", "ARROW", "CUBE", "FORCE_SCALE", "LINE_STRIP", "MARKER_RATE",
    "ROBOT_DESCRIPTION", "SPHERE", "SPHERE_LIST", "VIEW_TOPIC_TYPES", "Marker", "arm_markers",
    "chain_points",
]  # fmt: skip

# the view's topics (relative to the nodes' namespace, as the contract's), recorded in the bag
ARM_MARKERS = "arm_markers"
ROBOT_DESCRIPTION = "robot_description"
VIEW_TOPIC_TYPES: dict[str, str] = {
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    ARM_MARKERS: "visualization_msgs/msg/MarkerArray",
}
#: Hz of wall time: arm_markers' default rate (Foxglove and RViz draw at display rates)
MARKER_RATE = 50.0

# visualization_msgs/Marker types
ARROW, CUBE, SPHERE, LINE_STRIP, SPHERE_LIST = 0, 1, 2, 4, 7
#: m/N: length of the contact force arrow per newton (10 N of Section 7's ν_p -> 0.1 m)
FORCE_SCALE = 0.01
#: display sizes as fractions of the arm's reach Σ l_i
_LINE_WIDTH, _JOINT, _POINT, _PLANE_THICKNESS = 0.03, 0.06, 0.05, 0.004
_PLANE_EXTENT = 2.5  # the planes' side, in reaches
_ARROW = (0.015, 0.035, 0.04)  # shaft diameter, head diameter, head length (in reaches)
Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class Marker:
    """The fields of one visualization_msgs/Marker that we set (action ADD, no lifetime)."""

    ns: str
    id: int
    type: int
    stamp_ns: int
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w
    scale: Vec3 = (1.0, 1.0, 1.0)
    color: RGBA = (1.0, 1.0, 1.0, 1.0)
    points: tuple[Vec3, ...] = ()
    frame_id: str = WORLD_FRAME


def chain_points(arm: ArmParams, q: Sequence[float]) -> list[Vec3]:
    """The base, every joint after it and the tip: p_k = Σ_{i<k} l_i (cos φ_i, sin φ_i, 0) with
    φ_i = Σ_{j≤i} q_j."""
    x = y = phi = 0.0
    out = [(0.0, 0.0, 0.0)]
    for qi, length in zip(q, arm.link_lengths, strict=True):
        phi += float(qi)
        x += length * math.cos(phi)
        y += length * math.sin(phi)
        out.append((x, y, 0.0))
    return out


def _xy(p: Sequence[float]) -> Vec3:
    return (float(p[0]), float(p[1]), 0.0)


def arm_markers(
    arm: ArmParams,
    constraints: HalfPlaneSet,
    q: Sequence[float],
    stamp_ns: int,
    *,
    p_d: tuple[Sequence[float], int] | None = None,
    p_nc: tuple[Sequence[float], int] | None = None,
    force: tuple[Sequence[float], int] | None = None,
    force_scale: float = FORCE_SCALE,
) -> list[Marker]:
    """The markers of one instant: links, joints and tip at the joint angles ``q`` (stamp
    ``stamp_ns``), the planes, and, when given as (value, stamp), p_d, p_nc and the force."""
    reach = float(sum(arm.link_lengths))
    pts = chain_points(arm, q)
    tip = pts[-1]
    out = [
        Marker("links", 0, LINE_STRIP, stamp_ns, scale=(_LINE_WIDTH * reach, 0.0, 0.0),
               color=(0.2, 0.4, 0.8, 1.0), points=tuple(pts)),
        Marker("joints", 0, SPHERE_LIST, stamp_ns, scale=(_JOINT * reach,) * 3,
               color=(0.1, 0.1, 0.1, 1.0), points=tuple(pts[:-1])),
        Marker("tip", 0, SPHERE, stamp_ns, position=tip, scale=(_POINT * reach,) * 3,
               color=(0.9, 0.6, 0.0, 1.0)),
    ]  # fmt: skip
    side = _PLANE_EXTENT * reach
    for i in range(constraints.m):
        n = constraints.normals[i]
        o = float(constraints.offsets[i])
        centre = _xy(-o * n)  # the foot of the origin on the line n·p + o = 0
        half = 0.5 * math.atan2(float(n[1]), float(n[0]))  # rotation about z: x -> n
        out.append(Marker("constraints", i, CUBE, stamp_ns, position=centre,
                          orientation=(0.0, 0.0, math.sin(half), math.cos(half)),
                          scale=(_PLANE_THICKNESS * reach, side, side),
                          color=(0.5, 0.5, 0.5, 0.4)))  # fmt: skip
    for ns, given, color in (("desired_tip", p_d, (0.0, 0.7, 0.0, 1.0)),
                             ("nominal_tip", p_nc, (0.6, 0.6, 0.6, 0.8))):  # fmt: skip
        if given is not None:
            out.append(Marker(ns, 0, SPHERE, int(given[1]), position=_xy(given[0]),
                              scale=(_POINT * reach,) * 3, color=color))  # fmt: skip
    if force is not None:
        f = np.asarray(force[0], dtype=float)
        end = (tip[0] + force_scale * f[0], tip[1] + force_scale * f[1], 0.0)
        out.append(Marker("contact_force", 0, ARROW, int(force[1]),
                          scale=tuple(s * reach for s in _ARROW), color=(0.9, 0.1, 0.1, 1.0),
                          points=(tip, end)))  # fmt: skip
    return out
