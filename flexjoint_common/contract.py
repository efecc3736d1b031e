"""Names fixed by the topic contract (CONTRACT.md, version 1): constants (and the test of the
arm's status name), no ROS import.

Topic and service names are relative to the nodes' namespace, as the contract states, except
``CLOCK``: ROS time sources (``use_sim_time``) subscribe to the absolute ``/clock``.
"""

from __future__ import annotations

__all__ = [
    "ARM_DIAGNOSTIC_NAME",
    "ARM_STATES",
    "ARM_TOPICS",
    "CLOCK",
    "CONSTRAINT_STATES",
    "CONTACT_WRENCH",
    "CONTRACT_VERSION",
    "DIAGNOSTICS",
    "DIAGNOSTIC_KEYS",
    "EE_NOMINAL",
    "EE_REFERENCE",
    "EFFORT_COMMANDS",
    "FAULT",
    "JOINT_STATES",
    "LYAPUNOV",
    "MOTOR_COMMAND",
    "MOTOR_STATES",
    "PHASES",
    "QOS_BEST_EFFORT",
    "QOS_DEPTH",
    "QOS_RELIABILITY_CHOICES",
    "QOS_RELIABILITY_PARAM",
    "QOS_RELIABLE",
    "QOS_TRANSIENT_LOCAL",
    "QOS_VOLATILE",
    "RESET_FAULT",
    "RUNNING",
    "TASK_PHASE",
    "TASK_PHASE_DEPTH",
    "TOPIC_QOS",
    "TOPIC_TYPES",
    "WAITING",
    "WORLD_FRAME",
    "is_arm_status",
    "status_key",
    "topic_qos",
]

CONTRACT_VERSION = 1

# --- published by the arm ---------------------------------------------------------------------
JOINT_STATES = "joint_states"
MOTOR_STATES = "motor_states"
CONSTRAINT_STATES = "constraint_states"
CONTACT_WRENCH = "contact_wrench"
CLOCK = "/clock"
DIAGNOSTICS = "diagnostics"

# --- subscribed by the arm --------------------------------------------------------------------
MOTOR_COMMAND = "motor_command"
EFFORT_COMMANDS = "effort_controller/commands"
RESET_FAULT = "reset_fault"  # std_srvs/Trigger, in the arm's namespace (not node-private)

# --- published by the controller and the supervisor -------------------------------------------
LYAPUNOV = "lyapunov"
EE_REFERENCE = "ee_reference"
EE_NOMINAL = "ee_nominal"
TASK_PHASE = "task_phase"

#: Frame of contact_wrench, ee_reference, ee_nominal.
WORLD_FRAME = "world"

# --- message types (the one topic -> type table) ---------------------------------------------
_JOINT_STATE = "sensor_msgs/msg/JointState"
#: Every contract topic and its ROS 2 message type (rosbag2's ``pkg/msg/Name`` spelling).
TOPIC_TYPES: dict[str, str] = {
    JOINT_STATES: _JOINT_STATE,
    MOTOR_STATES: _JOINT_STATE,
    CONSTRAINT_STATES: _JOINT_STATE,
    CONTACT_WRENCH: "geometry_msgs/msg/WrenchStamped",
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    MOTOR_COMMAND: _JOINT_STATE,
    LYAPUNOV: "std_msgs/msg/Float64",
    EE_REFERENCE: "geometry_msgs/msg/PointStamped",
    EE_NOMINAL: "geometry_msgs/msg/PointStamped",
    TASK_PHASE: "std_msgs/msg/String",
}
#: What the arm publishes at each step, and the command it takes (a torque replay's topics).
ARM_TOPICS: tuple[str, ...] = (
    JOINT_STATES, MOTOR_STATES, CONSTRAINT_STATES, CONTACT_WRENCH, CLOCK, MOTOR_COMMAND
)

# --- QoS ---------------------------------------------------------------------------------------
QOS_RELIABILITY_PARAM = "qos_reliability"
QOS_RELIABLE = "reliable"
QOS_BEST_EFFORT = "best_effort"
QOS_RELIABILITY_CHOICES = (QOS_RELIABLE, QOS_BEST_EFFORT)
QOS_DEPTH = 10  # keep-last depth of every topic but task_phase (ROS system default)
TASK_PHASE_DEPTH = 1  # task_phase: transient-local, reliable, keep-last 1
QOS_VOLATILE, QOS_TRANSIENT_LOCAL = "volatile", "transient_local"
#: The contract's QoS of each topic: (durability, keep-last depth). The reliability is the nodes'
#: ``qos_reliability`` parameter (task_phase: always reliable). rclpy's profiles
#: (:mod:`flexjoint_common.ros.io`) and the bag's offered profiles (:mod:`flexjoint_bag.qos`) are
#: built from this table (:func:`topic_qos`).
TOPIC_QOS: dict[str, tuple[str, int]] = {
    **{topic: (QOS_VOLATILE, QOS_DEPTH) for topic in TOPIC_TYPES},
    TASK_PHASE: (QOS_TRANSIENT_LOCAL, TASK_PHASE_DEPTH),
}


def topic_qos(topic: str) -> tuple[str, int]:
    """(durability, depth) of :data:`TOPIC_QOS` for a topic, namespaced or not (by its last
    name); volatile, keep-last :data:`QOS_DEPTH` for a topic outside the contract."""
    name = topic.rstrip("/").rpartition("/")[2]
    return TOPIC_QOS.get(name, (QOS_VOLATILE, QOS_DEPTH))


# --- arm states (diagnostics key "state") ------------------------------------------------------
WAITING = "waiting"
RUNNING = "running"
FAULT = "fault"
ARM_STATES = (WAITING, RUNNING, FAULT)

# --- task phases (task_phase "phase") -----------------------------------------------------------
PHASES = ("free", "approach", "impact", "constrained", "detach")

# --- diagnostics ------------------------------------------------------------------------------
#: Name of the arm's DiagnosticStatus; diagnostic_updater's form ``<node name>: arm`` is valid too.
ARM_DIAGNOSTIC_NAME = "arm"


def is_arm_status(name: str) -> bool:
    """True for the arm's status name: ``arm`` or ``<node name>: arm`` (CONTRACT.md)."""
    return name == ARM_DIAGNOSTIC_NAME or name.endswith(f": {ARM_DIAGNOSTIC_NAME}")


def status_key(name: str) -> str:
    """The name a status is filed under by consumers: ``arm`` for either form of the arm's."""
    return ARM_DIAGNOSTIC_NAME if is_arm_status(name) else name

#: Keys every arm's status carries (more may follow).
DIAGNOSTIC_KEYS = (
    "state",
    "fault_reason",
    "rate_hz",
    "overruns",
    "commands_received",
    "commands_rejected",
    "commands_saturated",
    "commands_missed",
    "consecutive_missed",
)
