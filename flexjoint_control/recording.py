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
        self._rows: dict[str, Any] = {}
        self._k0 = 0  # first row not written yet
        self._k = 0  # rows recorded so far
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
    def bind(self, rows: dict[str, Any]) -> None:
        """The run's per-sample arrays (index k = sample k), which the loop fills and the bag
        encodes by blocks: ``stamp`` [ns], ``q``, ``dq``, ``tau``, ``theta``, ``dtheta``, ``U``,
        ``gap``, ``dgap``, ``lambda_``, ``wrench`` (n, 2), ``U_cmd``, ``V``, ``p_d``, ``p_nc``."""
        self._rows = rows

    def write_step(self, k: int, stamp: int, phase_state: Any, changed: bool) -> None:
        """Row k of the bound arrays is complete; ``phase_state`` when the phase changed."""
        self._k = k + 1
        self.samples += 1
        if changed or self.samples == 1:
            self.flush()
            self.writer.write(contract.TASK_PHASE,
                              cdr.encode_string(json.dumps(phase_state.as_json_dict())), stamp)
        if stamp >= self._next_diag_ns:
            self.flush()
            self._write_diagnostics(stamp)
            self._next_diag_ns = stamp + 1_000_000_000
        if self._k - self._k0 >= BLOCK:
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
        a, b = self._k0, self._k
        if b == a:
            return
        r = self._rows
        n = b - a
        st = r["stamp"][a:b]
        J, C, W = self.joints, self.constraints, contract.WORLD_FRAME

        def xyz(xy: Any) -> Any:  # planar (n, 2) -> (n, 3), z = 0
            out = np.zeros((n, 3))
            out[:, :2] = xy[a:b]
            return out

        blocks = {
            contract.JOINT_STATES: cdr.encode_joint_state_block(st, "", J, r["q"][a:b],
                                                                r["dq"][a:b], r["tau"][a:b]),
            contract.MOTOR_STATES: cdr.encode_joint_state_block(st, "", J, r["theta"][a:b],
                                                                r["dtheta"][a:b], r["U"][a:b]),
            contract.CONSTRAINT_STATES: cdr.encode_joint_state_block(
                st, "", C, r["gap"][a:b], r["dgap"][a:b], r["lambda_"][a:b]),
            contract.CONTACT_WRENCH: cdr.encode_wrench_stamped_block(
                st, W, xyz(r["wrench"]), np.zeros((n, 3))),
            contract.CLOCK: cdr.encode_clock_block(st),
            contract.MOTOR_COMMAND: cdr.encode_joint_state_block(st, "", J, None, None,
                                                                 r["U_cmd"][a:b]),
            contract.LYAPUNOV: cdr.encode_float64_block(r["V"][a:b]),
            contract.EE_REFERENCE: cdr.encode_point_stamped_block(st, W, xyz(r["p_d"])),
            contract.EE_NOMINAL: cdr.encode_point_stamped_block(st, W, xyz(r["p_nc"])),
        }
        stamped = {t: (v, st) for t, v in blocks.items() if t not in (contract.CLOCK,
                                                                      contract.LYAPUNOV)}
        stamped[contract.CLOCK] = blocks[contract.CLOCK]
        stamped[contract.LYAPUNOV] = blocks[contract.LYAPUNOV]
        self.writer.write_block(st, stamped)
        self._k0 = b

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
