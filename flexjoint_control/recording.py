"""Record a headless run as the ROS graph would: every contract topic, stamps = sim time.

Per sample k (time t_k): joint_states, motor_states, constraint_states, contact_wrench and clock
(the arm's), motor_command computed from sample k and lyapunov (the controller's), ee_reference
and ee_nominal (the supervisor's); task_phase at each change and diagnostics at 1 Hz. Samples are
buffered and written in blocks (:meth:`BagWriter.write_block`) so that recording stays cheap;
a block is flushed before each event message, keeping log times in order, and at least once per
simulated second, so a killed run loses at most about a second.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_common import contract
from flexjoint_common.msgdefs import cdr

from .bag import BagWriter

__all__ = ["TOPIC_TYPES", "BagSink", "diagnostic_status"]

JS = "sensor_msgs/msg/JointState"
TOPIC_TYPES: dict[str, str] = {
    contract.JOINT_STATES: JS,
    contract.MOTOR_STATES: JS,
    contract.CONSTRAINT_STATES: JS,
    contract.CONTACT_WRENCH: "geometry_msgs/msg/WrenchStamped",
    contract.CLOCK: "rosgraph_msgs/msg/Clock",
    contract.DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    contract.MOTOR_COMMAND: JS,
    contract.LYAPUNOV: "std_msgs/msg/Float64",
    contract.EE_REFERENCE: "geometry_msgs/msg/PointStamped",
    contract.EE_NOMINAL: "geometry_msgs/msg/PointStamped",
    contract.TASK_PHASE: "std_msgs/msg/String",
}
BLOCK = 1000  # samples per block: 1 s at 1 kHz


def diagnostic_status(values: dict[str, Any], level: int = 0, message: str = "") -> dict:
    """The arm's DiagnosticStatus as a mapping (CONTRACT `diagnostics`)."""
    return {
        "level": level,
        "name": contract.ARM_DIAGNOSTIC_NAME,
        "message": message,
        "hardware_id": "flexjoint_headless",
        "values": [{"key": k, "value": str(v)} for k, v in values.items()],
    }


@dataclass
class _Buffer:
    n: int
    m: int

    def __post_init__(self) -> None:
        n, m, B = self.n, self.m, BLOCK
        self.stamp = np.zeros(B, dtype=np.int64)
        self.q, self.dq, self.tau = (np.zeros((B, n)) for _ in range(3))
        self.theta, self.dtheta, self.U, self.U_cmd = (np.zeros((B, n)) for _ in range(4))
        self.gap, self.dgap, self.lam = (np.zeros((B, m)) for _ in range(3))
        self.wrench = np.zeros((B, 3))
        self.V = np.zeros(B)
        self.p_d, self.p_nc = np.zeros((B, 3)), np.zeros((B, 3))
        self.k = 0


class BagSink:
    """``simulate(..., sink=BagSink.open(path, cfg))``: writes the run as a rosbag2 bag."""

    def __init__(self, writer: BagWriter, joints: tuple[str, ...], constraints: tuple[str, ...],
                 rate_hz: float) -> None:
        self.writer = writer
        self.path = writer.path
        self.joints, self.constraints = joints, constraints
        self.rate_hz = rate_hz
        for topic, type_name in TOPIC_TYPES.items():
            writer.create_topic(topic, type_name)
        self.buf = _Buffer(len(joints), len(constraints))
        self.samples = 0
        self.saturated = 0
        self._next_diag_ns = 0
        self._closed = False

    @classmethod
    def open(cls, path: str | Path, cfg: Any) -> BagSink:
        """A new bag at ``path`` for the run configuration ``cfg`` (stored in custom_data)."""
        custom = {"flexjoint.contract_version": str(contract.CONTRACT_VERSION)}
        if getattr(cfg, "path", None) is not None:
            custom["flexjoint.config"] = Path(cfg.path).read_text()
        writer = BagWriter(path, custom_data=custom)
        arm = cfg.sim.arm
        return cls(writer, arm.joints, cfg.sim.constraints.names, 1.0 / cfg.sim.integrator.h)

    # -- per sample ----------------------------------------------------------------------------
    def write_step(self, s: Any, ref: Any, cmd: Any, phase_state: Any, changed: bool) -> None:
        b = self.buf
        k = b.k
        stamp = s.stamp_ns
        b.stamp[k] = stamp
        b.q[k], b.dq[k], b.tau[k] = s.q, s.dq, s.tau_spring
        b.theta[k], b.dtheta[k], b.U[k] = s.theta, s.dtheta, s.U
        b.gap[k], b.dgap[k], b.lam[k] = s.gap, s.dgap, s.lambda_
        b.wrench[k, :2] = s.wrench
        b.U_cmd[k] = cmd.U
        b.V[k] = cmd.V
        b.p_d[k, :2] = ref.p_d
        b.p_nc[k, :2] = ref.p_nc
        b.k = k + 1
        self.samples += 1
        if changed or self.samples == 1:
            self.flush()
            self.writer.write(contract.TASK_PHASE,
                              cdr.encode_string(json.dumps(phase_state.as_json_dict())), stamp)
        if stamp >= self._next_diag_ns:
            self.flush()
            self._write_diagnostics(stamp)
            self._next_diag_ns = stamp + 1_000_000_000
        if b.k == BLOCK:
            self.flush()

    def _write_diagnostics(self, stamp: int) -> None:
        values = {
            "state": contract.RUNNING,
            "fault_reason": "",
            "rate_hz": f"{self.rate_hz:.1f}",
            "overruns": 0,
            "commands_received": self.samples,
            "commands_rejected": 0,
            "commands_saturated": self.saturated,
            "commands_missed": 0,
            "consecutive_missed": 0,
        }
        payload = cdr.encode_diagnostic_array(stamp, "", [diagnostic_status(values)])
        self.writer.write(contract.DIAGNOSTICS, payload, stamp, stamp)

    def flush(self) -> None:
        b = self.buf
        n = b.k
        if n == 0:
            return
        st = b.stamp[:n]
        J, C, W = self.joints, self.constraints, contract.WORLD_FRAME
        blocks = {
            contract.JOINT_STATES: cdr.encode_joint_state_block(st, "", J, b.q[:n], b.dq[:n],
                                                                b.tau[:n]),
            contract.MOTOR_STATES: cdr.encode_joint_state_block(st, "", J, b.theta[:n],
                                                                b.dtheta[:n], b.U[:n]),
            contract.CONSTRAINT_STATES: cdr.encode_joint_state_block(st, "", C, b.gap[:n],
                                                                     b.dgap[:n], b.lam[:n]),
            contract.CONTACT_WRENCH: cdr.encode_wrench_stamped_block(
                st, W, b.wrench[:n], np.zeros((n, 3))),
            contract.CLOCK: cdr.encode_clock_block(st),
            contract.MOTOR_COMMAND: cdr.encode_joint_state_block(st, "", J, None, None,
                                                                 b.U_cmd[:n]),
            contract.LYAPUNOV: cdr.encode_float64_block(b.V[:n]),
            contract.EE_REFERENCE: cdr.encode_point_stamped_block(st, W, b.p_d[:n]),
            contract.EE_NOMINAL: cdr.encode_point_stamped_block(st, W, b.p_nc[:n]),
        }
        stamped = {t: (v, st) for t, v in blocks.items() if t not in (contract.CLOCK,
                                                                      contract.LYAPUNOV)}
        stamped[contract.CLOCK] = blocks[contract.CLOCK]
        stamped[contract.LYAPUNOV] = blocks[contract.LYAPUNOV]
        self.writer.write_block(st, stamped)
        b.k = 0

    def close(self) -> None:
        """Write the buffered samples and finalize the bag; after a write failure, finalize
        what reached the disk (BagError if even that fails: see :class:`BagWriter`)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.writer.failure is None:
                self.flush()
        finally:
            self.writer.close()
