"""Markers node ``markers``: the arm for RViz and Foxglove, from the contract's topics.

Run::

    ros2 run flexjoint markers --ros-args --params-file config/paper.yaml

Publishes ``robot_description`` (std_msgs/String, the URDF of :func:`flexjoint_common.urdf
.arm_urdf`, reliable, transient local, keep-last 1: what robot_state_publisher offers) once
at start, and ``arm_markers`` (visualization_msgs/MarkerArray, :func:`flexjoint_common
.arm_markers.arm_markers`, frame ``world``, absolute poses: no tf) at ``rate`` Hz of wall time
(default 50), from the newest ``joint_states``, ``ee_reference``, ``ee_nominal`` and
``contact_wrench``; nothing while no new ``joint_states`` arrived (an arm waiting or gone).

The four inputs are read at the marker rate, not at the arm's 1 kHz: their subscriptions
(keep-last 1, best effort) belong to a hidden node (``_markers_inputs``, in the same namespace,
without the command line's remappings) that no executor spins; each tick takes their newest.
Configuration: the sections of the parameter file as the controller (an invalid one exits with
status 2); node parameters ``rate`` (Hz), ``force_scale`` (m/N), ``qos_reliability``.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import PointStamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from flexjoint_common import contract
from flexjoint_common.arm_markers import (
    ARM_MARKERS,
    FORCE_SCALE,
    MARKER_RATE,
    ROBOT_DESCRIPTION,
    arm_markers,
)
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.msgdefs.cdr import encode_string
from flexjoint_common.msgdefs.marker_cdr import encode_marker_array
from flexjoint_common.ros.io import (
    JointStateDecoder,
    contract_qos,
    stamp_ns_from_cdr,
    task_phase_qos,
)
from flexjoint_common.urdf import arm_urdf
from flexjoint_control.nodes.common import (
    NodeParam,
    common_params,
    configure,
    node_main,
    number,
    run_node,
)

__all__ = ["NODE_NAME", "MarkersNode", "main"]

NODE_NAME = "markers"


def _params() -> list[NodeParam]:
    return [
        *common_params(),
        NodeParam("rate", MARKER_RATE, "arm_markers per second of wall time [Hz]",
                  number("rate", gt=0.0)),
        NodeParam("force_scale", FORCE_SCALE, "contact force arrow length per newton [m/N]",
                  number("force_scale", ge=0.0)),
    ]  # fmt: skip


def _vector_after_header(data: bytes, n: int) -> tuple[tuple[float, ...], int]:
    """(first ``n`` doubles after the header, stamp) of a PointStamped / WrenchStamped."""
    (length,) = struct.unpack_from("<I", data, 12)
    off = 16 + length
    off += -(off - 4) % 8
    return struct.unpack_from(f"<{n}d", data, off), stamp_ns_from_cdr(data)


class MarkersNode(Node):
    """Newest inputs -> arm_markers at ``rate``; robot_description once (latched)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        self.config, self.settings, _ = configure(self, NODE_NAME, _params())
        cc = self.config
        self.arm = cc.arm
        self.constraints = HalfPlaneSet.from_params(cc.constraints)
        self._joints = list(cc.arm.joints)
        qos = contract_qos(self.settings[contract.QOS_RELIABILITY_PARAM])
        self._pub = self.create_publisher(MarkerArray, ARM_MARKERS, qos)
        self._pub_urdf = self.create_publisher(String, ROBOT_DESCRIPTION, task_phase_qos())
        self._pub_urdf.publish(encode_string(arm_urdf(cc.arm)))
        # best effort: only the newest matters, and a reader that falls behind costs the arm's
        # writers no retransmissions
        newest = QoSProfile(history=qos.history, depth=1,
                            reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=qos.durability)  # fmt: skip
        self._inputs = Node("_markers_inputs", namespace=self.get_namespace(),
                            context=self.context, use_global_arguments=False)  # fmt: skip
        self._subs = {
            topic: self._inputs.create_subscription(msg_type, topic, _ignore, newest, raw=True)
            for topic, msg_type in (
                (contract.JOINT_STATES, JointState), (contract.EE_REFERENCE, PointStamped),
                (contract.EE_NOMINAL, PointStamped), (contract.CONTACT_WRENCH, WrenchStamped),
            )
        }  # fmt: skip
        self._decode = JointStateDecoder()
        self._latest: dict[str, bytes] = {}
        self._last_stamp = -1
        self._period_ns = round(1e9 / self.settings["rate"])
        self._next = 0
        self.published = 0
        self.get_logger().info(
            f"{ROBOT_DESCRIPTION} published; {ARM_MARKERS} at {self.settings['rate']:g} Hz"
        )

    def _take(self, topic: str) -> bytes | None:
        sub = self._subs[topic]
        while True:  # keep-last 1: at most one, but drain anyway
            got = sub.handle.take_message(sub.msg_type, sub.raw)
            if got is None:
                return self._latest.get(topic)
            self._latest[topic] = got[0]

    def markers(self) -> bytes | None:
        """The MarkerArray of the newest inputs, None if no new joint_states."""
        js = self._take(contract.JOINT_STATES)
        if js is None:
            return None
        fields = self._decode(js)
        if fields.stamp_ns == self._last_stamp:
            return None
        names = list(fields.name)
        q = [fields.position[names.index(j)] for j in self._joints]
        extra: dict[str, tuple[Sequence[float], int]] = {}
        for key, topic, n in (("p_d", contract.EE_REFERENCE, 3), ("p_nc", contract.EE_NOMINAL, 3),
                              ("force", contract.CONTACT_WRENCH, 3)):  # fmt: skip
            data = self._take(topic)
            if data is not None:
                extra[key] = _vector_after_header(data, n)
        self._last_stamp = fields.stamp_ns
        return encode_marker_array(arm_markers(
            self.arm, self.constraints, q, fields.stamp_ns,
            force_scale=self.settings["force_scale"], **extra,
        ))  # fmt: skip

    def _tick(self, now: int) -> bool:
        if now < self._next:
            return True
        self._next = max(self._next + self._period_ns, now)
        try:
            data = self.markers()
        except (ValueError, struct.error) as exc:  # an input we cannot read: skip this tick
            self.get_logger().warn(f"markers skipped: {exc}", throttle_duration_sec=5.0)
            return True
        if data is not None:
            self._pub.publish(data)
            self.published += 1
        return True

    def run(self) -> int:
        return run_node(self, "single", self._tick, period=self._period_ns / 4e9)

    def close(self) -> None:
        self._inputs.destroy_node()
        print(f"{NODE_NAME}: {self.published} {ARM_MARKERS} published", file=sys.stderr,
              flush=True)  # fmt: skip


def _ignore(_: Any) -> None:  # never called: no executor spins the inputs' node
    pass


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run flexjoint markers [--ros-args ...]``; returns the exit status."""
    return node_main(
        NODE_NAME,
        "The flexjoint markers node: robot_description (URDF) and arm_markers "
        "(visualization_msgs/MarkerArray) for RViz and Foxglove.",
        MarkersNode,
        args,
    )


if __name__ == "__main__":
    sys.exit(main())
