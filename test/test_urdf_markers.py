"""The arm's URDF (flexjoint_common/urdf.py) and markers (flexjoint_common/arm_markers.py and
msgdefs/marker_cdr.py), no DDS: the URDF parsed with xml.etree carries the configuration's
joints, axes, limits and inertias and its chain's forward kinematics is the model's; the marker
geometry is the forward kinematics and the constraints' lines; the MarkerArray bytes are the
message rclpy builds (rclpy deserializes them to it; its serialisation has the same length and,
but for its uninitialised padding, the bytes mcap_ros2's encoder gives, which ours equal). (The
markers a bring-up records are checked against the recorded states in test_nodes_bringup.py.)"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from flexjoint_common import msgdefs
from flexjoint_common.arm_markers import ARROW, CUBE, LINE_STRIP, arm_markers, chain_points
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.msgdefs import cdr
from flexjoint_common.msgdefs._source import read_share_hash
from flexjoint_common.msgdefs.marker_cdr import MARKER_ARRAY, encode_marker_array
from flexjoint_common.overrides import apply_overrides
from flexjoint_common.urdf import VELOCITY_LIMIT, arm_urdf
from flexjoint_control.config import load_control_config

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
OTHER_ARM = [  # another arm: every value the URDF carries differs from Section 7's
    "arm.joints=[shoulder,elbow]", "arm.link_lengths=[0.7,0.4]", "arm.link_masses=[2.0,1.5]",
    "arm.link_inertias=[0.3,0.2]", "arm.link_com=[0.3,0.1]", "arm.torque_limit=[150.0,80.0]",
    "task.circle.center=[0.6,0.3]", "task.circle.radius=0.2",
]  # fmt: skip


@pytest.fixture(params=["paper", "other"])
def cfg(request):
    path = PAPER if request.param == "paper" else apply_overrides(PAPER, OTHER_ARM)
    return load_control_config(path)


def _vec(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def _transform(origin: ET.Element | None, angle: float = 0.0) -> np.ndarray:
    """4x4 of a URDF origin (xyz, rpy) followed by a rotation ``angle`` about z."""
    xyz = _vec(origin.get("xyz", "0 0 0")) if origin is not None else np.zeros(3)
    r, p, y = _vec(origin.get("rpy", "0 0 0")) if origin is not None else np.zeros(3)
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    t[:3, :3] = rz @ ry @ rx @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    t[:3, 3] = xyz
    return t


def test_urdf_carries_the_configuration(cfg) -> None:
    arm = cfg.arm
    robot = ET.fromstring(arm_urdf(arm))
    joints = {j.get("name"): j for j in robot.findall("joint")}
    links = {link.get("name"): link for link in robot.findall("link")}
    movable = [j for j in robot.findall("joint") if j.get("type") != "fixed"]
    assert [j.get("name") for j in movable] == list(arm.joints)
    assert set(links) == {"world", "link1", "link2", "tip"}
    for i, j in enumerate(movable):
        assert j.get("type") == "continuous"
        assert np.array_equal(_vec(j.find("axis").get("xyz")), [0, 0, 1])
        limit = j.find("limit")
        assert float(limit.get("effort")) == arm.torque_limit[i]
        assert float(limit.get("velocity")) == VELOCITY_LIMIT
        link = links[j.find("child").get("link")]
        inertial = link.find("inertial")
        assert float(inertial.find("mass").get("value")) == arm.link_masses[i]
        assert np.array_equal(_vec(inertial.find("origin").get("xyz")), [arm.link_com[i], 0, 0])
        inertia = inertial.find("inertia").attrib
        assert float(inertia["izz"]) == float(inertia["iyy"]) == arm.link_inertias[i]
        cyl = link.find("visual/geometry/cylinder")
        assert float(cyl.get("length")) == arm.link_lengths[i]
    assert joints["tip_joint"].find("child").get("link") == "tip"


def test_urdf_chain_forward_kinematics_is_the_models(cfg) -> None:
    arm = cfg.arm
    model = build_model(arm)
    robot = ET.fromstring(arm_urdf(arm))
    child_of = {j.find("parent").get("link"): j for j in robot.findall("joint")}
    rng = np.random.default_rng(7)
    for q in rng.uniform(-math.pi, math.pi, size=(50, 2)):
        t, link, k = np.eye(4), "world", 0
        while link in child_of:  # walk world -> tip
            j = child_of[link]
            angle = 0.0
            if j.get("type") != "fixed":
                angle, k = q[k], k + 1
            t = t @ _transform(j.find("origin"), angle)
            link = j.find("child").get("link")
        assert link == "tip" and k == 2
        np.testing.assert_allclose(t[:3, 3], [*model.tip(q), 0.0], atol=1e-12)
        np.testing.assert_allclose(chain_points(arm, q)[-1], t[:3, 3], atol=1e-12)


def test_marker_geometry(cfg) -> None:
    arm = cfg.arm
    planes = HalfPlaneSet.from_params(cfg.constraints)
    q = (0.3, 1.1)
    force = (3.0, -4.0, 0.0)
    ms = arm_markers(arm, planes, q, 5, p_d=((0.1, 0.2, 0.0), 6), p_nc=((0.3, 0.4, 0.0), 7),
                     force=(force, 8), force_scale=0.02)  # fmt: skip
    by = {(m.ns, m.id): m for m in ms}
    tip = [*build_model(arm).tip(q), 0.0]
    links = by["links", 0]
    assert links.type == LINE_STRIP and links.stamp_ns == 5
    np.testing.assert_allclose(links.points[1], [arm.link_lengths[0] * math.cos(q[0]),
                                                 arm.link_lengths[0] * math.sin(q[0]), 0.0])
    np.testing.assert_allclose(links.points[2], tip, atol=1e-15)
    assert by["desired_tip", 0].position == (0.1, 0.2, 0.0) and by["desired_tip", 0].stamp_ns == 6
    assert by["nominal_tip", 0].position == (0.3, 0.4, 0.0) and by["nominal_tip", 0].stamp_ns == 7
    arrow = by["contact_force", 0]
    assert arrow.type == ARROW and arrow.stamp_ns == 8
    np.testing.assert_allclose(np.subtract(arrow.points[1], arrow.points[0]), [0.06, -0.08, 0])
    for i in range(planes.m):
        box = by["constraints", i]
        assert box.type == CUBE and box.scale[0] < box.scale[1] == box.scale[2]
        assert abs(planes.normals[i] @ box.position[:2] + planes.offsets[i]) < 1e-15
        angle = 2 * math.atan2(box.orientation[2], box.orientation[3])
        np.testing.assert_allclose([math.cos(angle), math.sin(angle)], planes.normals[i],
                                   atol=1e-15)  # fmt: skip
    assert len(arm_markers(arm, planes, q, 5)) == 3 + planes.m  # no p_d, p_nc, force given


def test_marker_array_bytes_are_rclpys() -> None:
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Point
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    cfg = load_control_config(PAPER)
    ms = arm_markers(cfg.arm, HalfPlaneSet.from_params(cfg.constraints), (1.5, -0.9),
                     3_000_000_123, p_d=((0.7, 0.5, 0.0), 2_999_000_000),
                     p_nc=((0.7, 0.5, 0.0), 2_999_000_000), force=((0.0, 10.0, 0.0), 17))
    data = encode_marker_array(ms)
    expected = MarkerArray()
    for m in ms:
        r = Marker()
        r.header.stamp = Time(sec=m.stamp_ns // 10**9, nanosec=m.stamp_ns % 10**9)
        r.header.frame_id = m.frame_id
        r.ns, r.id, r.type = m.ns, m.id, m.type
        r.pose.position.x, r.pose.position.y, r.pose.position.z = m.position
        o = r.pose.orientation
        o.x, o.y, o.z, o.w = m.orientation
        r.scale.x, r.scale.y, r.scale.z = m.scale
        r.color.r, r.color.g, r.color.b, r.color.a = (float(np.float32(c)) for c in m.color)
        r.points = [Point(x=p[0], y=p[1], z=p[2]) for p in m.points]
        expected.markers.append(r)
    assert deserialize_message(data, MarkerArray) == expected  # rclpy reads what we meant
    # rclpy's serialisation of it, byte for byte but the padding, which rclpy leaves
    # uninitialised: mcap_ros2's encoder (from the vendored definition) zeroes it
    assert len(serialize_message(expected)) == len(data)
    assert cdr.encode_message(MARKER_ARRAY, expected) == data
    assert encode_marker_array([]) == serialize_message(MarkerArray())


def test_visualization_msgs_are_vendored() -> None:
    assert "visualization_msgs" in msgdefs._vendored.PACKAGES
    assert msgdefs.type_hash(MARKER_ARRAY) == read_share_hash(MARKER_ARRAY)
    schema = msgdefs.schema_text(MARKER_ARRAY)
    assert "MSG: visualization_msgs/Marker" in schema
    assert "MSG: sensor_msgs/CompressedImage" in schema


@pytest.mark.parametrize(
    ("args", "key"),
    [(["-p", "arm.link_lengths:=[0.5, -1.0]"], "arm.link_lengths"), (["-p", "rate:=0.0"], "rate")],
)
def test_markers_node_invalid_configuration_exits_2(args, key, ros_domain_id) -> None:
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_tools.nodes.markers", "--ros-args", "--params-file",
         str(PAPER), *args], cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert key in proc.stderr and "invalid configuration" in proc.stderr
    assert "Traceback" not in proc.stderr
