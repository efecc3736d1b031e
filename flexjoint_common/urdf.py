"""The arm as a URDF (what ``robot_description`` carries), built from the parameter file.

A planar serial chain in the x-y plane of ``world``: joint i (``arm.joints[i]``) turns about z,
link i of length l_i follows along its x axis, the next joint sits at (l_i, 0, 0) of link i, a
fixed joint puts the frame ``tip`` at the end of the last link. So the URDF's forward kinematics
is the model's: p_tip = Σ l_i (cos Σ_{j≤i} q_j, sin Σ_{j≤i} q_j) (Section 7's two-link arm).
Each link's inertial: mass m_i at the centre of mass (c_i, 0, 0), izz = iyy = I_i (a thin rod
along x: ixx = 0). The joints are ``continuous`` (the configuration bounds no angle) with the
effort limit ``arm.torque_limit`` (applied at the motors, which drive the joints through the
springs K); URDF requires a velocity limit, which the configuration does not have:
:data:`VELOCITY_LIMIT`. No ROS import.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from .config import ArmParams

__all__ = ["BASE_FRAME", "LINK_RADIUS", "TIP_FRAME", "VELOCITY_LIMIT", "arm_urdf", "link_names"]

BASE_FRAME = "world"  # the contract's frame (contact_wrench, ee_reference, ee_nominal)
TIP_FRAME = "tip"
#: rad/s written as each joint's velocity limit: none is configured, URDF requires one.
VELOCITY_LIMIT = 100.0
#: m, radius of the links' visual cylinders (display only).
LINK_RADIUS = 0.02
_HALF_PI = 1.5707963267948966


def link_names(arm: ArmParams) -> list[str]:
    """``link1`` … ``linkN``: link i follows joint i."""
    return [f"link{i + 1}" for i in range(arm.n)]


def _f(x: float) -> str:
    return repr(float(x))


def _origin(parent: ET.Element, xyz: tuple[float, float, float],
            rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    ET.SubElement(parent, "origin", xyz=" ".join(map(_f, xyz)), rpy=" ".join(map(_f, rpy)))


def arm_urdf(arm: ArmParams, name: str = "flexjoint_arm") -> str:
    """The URDF text of ``arm`` (see the module docstring)."""
    robot = ET.Element("robot", name=name)
    ET.SubElement(ET.SubElement(robot, "material", name="link"), "color", rgba="0.2 0.4 0.8 1")
    ET.SubElement(robot, "link", name=BASE_FRAME)
    links = link_names(arm)
    parent = BASE_FRAME
    offset = 0.0  # x of joint i in its parent's frame
    for i, link in enumerate(links):
        length = arm.link_lengths[i]
        el = ET.SubElement(robot, "link", name=link)
        inertial = ET.SubElement(el, "inertial")
        _origin(inertial, (arm.link_com[i], 0.0, 0.0))
        ET.SubElement(inertial, "mass", value=_f(arm.link_masses[i]))
        inertia = arm.link_inertias[i]
        ET.SubElement(inertial, "inertia", ixx="0.0", ixy="0.0", ixz="0.0", iyy=_f(inertia),
                      iyz="0.0", izz=_f(inertia))  # fmt: skip
        visual = ET.SubElement(el, "visual")
        _origin(visual, (length / 2.0, 0.0, 0.0), (0.0, _HALF_PI, 0.0))  # cylinder axis: x
        geometry = ET.SubElement(visual, "geometry")
        ET.SubElement(geometry, "cylinder", radius=_f(LINK_RADIUS), length=_f(length))
        ET.SubElement(visual, "material", name="link")
        joint = ET.SubElement(robot, "joint", name=arm.joints[i], type="continuous")
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=link)
        _origin(joint, (offset, 0.0, 0.0))
        ET.SubElement(joint, "axis", xyz="0 0 1")
        ET.SubElement(joint, "limit", effort=_f(arm.torque_limit[i]), velocity=_f(VELOCITY_LIMIT))
        parent, offset = link, length
    ET.SubElement(robot, "link", name=TIP_FRAME)
    tip = ET.SubElement(robot, "joint", name=f"{TIP_FRAME}_joint", type="fixed")
    ET.SubElement(tip, "parent", link=parent)
    ET.SubElement(tip, "child", link=TIP_FRAME)
    _origin(tip, (offset, 0.0, 0.0))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
