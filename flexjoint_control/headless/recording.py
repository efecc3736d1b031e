"""Record a headless run as the ROS graph would: every contract topic, stamps = sim time.

Per sample k (time t_k): joint_states, motor_states, constraint_states, contact_wrench and clock
(the arm's), motor_command computed from sample k and lyapunov (the controller's), ee_reference
and ee_nominal (the supervisor's); task_phase at each change and diagnostics at 1 Hz. Samples are
buffered and written in blocks so that recording stays cheap: a block's nine messages per sample
are laid out as MCAP records in one numpy array (:meth:`BagWriter.block_layout`, the payloads'
:func:`cdr.message_layout`, reused from block to block) filled column by column from the run's
arrays and handed to :meth:`BagWriter.write_rows`: the same bytes as encoding each message and
writing it. The event messages go with the block, written between the rows where they happened
(``write_rows(events=...)``), which keeps log times in order. A block is written every
``BLOCK`` samples (one simulated second) and at close, so a killed run loses at most about a
second (the block being filled, plus the bag's open chunk, ~0.55 s).

A loop that runs many samples at once (the compiled loop) reports them with one
:meth:`BagSink.write_steps` call instead of a ``write_step`` per sample.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_bag import BagWriter
from flexjoint_common import contract
from flexjoint_common.msgdefs import cdr

__all__ = ["TOPIC_TYPES", "BagSink", "diagnostic_status"]

TOPIC_TYPES = contract.TOPIC_TYPES  # recorded topics: every contract topic
JS = TOPIC_TYPES[contract.JOINT_STATES]
BLOCK = 1000  # samples per block: 1 s at 1 kHz

# The topics of a block, in the order of their messages in a row (the headed ones, then clock and
# lyapunov), each with its fields besides the stamp: (message field, bound array, planar: the
# array holds (x, y), z (and the torque) stay 0).
_BLOCK_FIELDS: tuple[tuple[str, tuple[tuple[str, str, bool], ...]], ...] = (
    (contract.JOINT_STATES, (("position", "q", False), ("velocity", "dq", False),
                             ("effort", "tau", False))),
    (contract.MOTOR_STATES, (("position", "theta", False), ("velocity", "dtheta", False),
                             ("effort", "U", False))),
    (contract.CONSTRAINT_STATES, (("position", "gap", False), ("velocity", "dgap", False),
                                  ("effort", "lambda_", False))),
    (contract.CONTACT_WRENCH, (("values", "wrench", True),)),
    (contract.MOTOR_COMMAND, (("effort", "U_cmd", False),)),
    (contract.EE_REFERENCE, (("values", "p_d", True),)),
    (contract.EE_NOMINAL, (("values", "p_nc", True),)),
    (contract.CLOCK, ()),
    (contract.LYAPUNOV, (("data", "V", False),)),
)  # fmt: skip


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
                 rate_hz: float) -> None:  # fmt: skip
        self.writer = writer
        self.path = writer.path
        self.joints, self.constraints = joints, constraints
        self.rate_hz = rate_hz
        writer.create_topics(TOPIC_TYPES)
        self._rows: dict[str, Any] = {}
        self._k0 = 0  # first row not written yet
        self._k = 0  # rows recorded so far
        self._flush_at = BLOCK - 1  # the row after which a block is full: _k0 + BLOCK - 1
        self._events: list[tuple[int, str, bytes, int, int]] = []  # (before row k, ...) to write
        self.samples = 0
        self.saturated = 0
        self._next_diag_ns = 0
        self._closed = False
        self._layout: Any = None  # the block layout, once the arrays are bound
        self._block_rows: Any = None  # rows of the layout, reused from block to block
        self._stamp_views: list[Any] = []  # ... views of their stamps and fields
        self._field_views: list[tuple[Any, str]] = []

    @classmethod
    def open(cls, path: str | Path, cfg: Any, **options: Any) -> BagSink:
        """A new bag at ``path`` for the run configuration ``cfg`` (stored in custom_data);
        ``options``: BagWriter's (compression, splitting)."""
        custom = {"flexjoint.contract_version": str(contract.CONTRACT_VERSION)}
        if getattr(cfg, "path", None) is not None:
            custom["flexjoint.config"] = Path(cfg.path).read_text()
        if getattr(cfg, "plant_set", ()):  # the plant differs from the controller's model
            custom["flexjoint.plant_set"] = json.dumps(dict(cfg.plant_set))
        writer = BagWriter(path, custom_data=custom, **options)
        arm = cfg.sim.arm
        return cls(writer, arm.joints, cfg.sim.constraints.names, 1.0 / cfg.sim.integrator.h)

    # -- per sample ----------------------------------------------------------------------------
    def bind(self, rows: dict[str, Any]) -> None:
        """The run's per-sample arrays (index k = sample k), which the loop fills and the bag
        encodes by blocks: ``stamp`` [ns], ``q``, ``dq``, ``tau``, ``theta``, ``dtheta``, ``U``,
        ``gap``, ``dgap``, ``lambda_``, ``wrench`` (n, 2), ``U_cmd``, ``V``, ``p_d``, ``p_nc``.
        A row reported complete is read when its block is written, so it must not change."""
        self.flush()
        self._rows = rows
        self._layout = self._block_rows = None

    def write_step(self, k: int, stamp: int, phase_state: Any, changed: bool) -> None:
        """Row k of the bound arrays is complete (``stamp`` its ``stamp``); ``phase_state``
        when the phase changed (``changed``) and for the first sample."""
        self._k = k + 1
        self.samples += 1
        if changed or stamp >= self._next_diag_ns or k >= self._flush_at or self.samples == 1:
            if changed or self.samples == 1:
                payload = cdr.encode_string(json.dumps(phase_state.as_json_dict()))
                self._events.append((self._k, contract.TASK_PHASE, payload, stamp, stamp))
            if stamp >= self._next_diag_ns:
                self._diagnostics(stamp)
            if self._k - self._k0 >= BLOCK:
                self.flush()

    def write_steps(self, k0: int, k1: int) -> None:
        """Rows ``k0 .. k1 - 1`` of the bound arrays are complete and none changed the phase:
        the same as ``write_step(k, int(rows["stamp"][k]), None, False)`` for each k (the same
        bag, byte for byte), in one call. Not for the first sample (it needs its phase state:
        :meth:`write_step`). ``saturated`` is read as by those calls."""
        if k1 <= k0:
            return
        if self.samples == 0:
            raise ValueError("write_steps: the first sample goes through write_step (with the "
                             "phase state)")  # fmt: skip
        stamps = self._rows["stamp"]
        k = k0
        while k < k1:
            # the first step e >= k after which something is due: diagnostics (its stamp reaches
            # the next diagnostics time), a full block (e + 1 - k0 rows not written yet)
            e_block = max(k, self._k0 + BLOCK - 1)
            window = stamps[k : min(k1, e_block + 1)] >= self._next_diag_ns
            i = int(window.argmax()) if window.shape[0] else 0
            diag = bool(window.shape[0] and window[i])
            e = k + i if diag else e_block
            if e >= k1:
                self.samples += k1 - k
                self._k = k1
                return
            self.samples += e + 1 - k
            self._k = e + 1
            if diag:
                self._diagnostics(int(stamps[e]))
            if self._k - self._k0 >= BLOCK:
                self.flush()
            k = e + 1

    def _diagnostics(self, stamp: int) -> None:
        """The arm's diagnostics after the rows up to now (1 Hz)."""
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
        self._events.append((self._k, contract.DIAGNOSTICS, payload, stamp, stamp))
        self._next_diag_ns = stamp + 1_000_000_000

    def _block_layout(self) -> Any:
        """The rows of a block: the nine per-sample messages' MCAP records (sizes from the
        bound arrays)."""
        r, J, C = self._rows, self.joints, self.constraints
        nj, m, W = r["q"].shape[1], r["gap"].shape[1], contract.WORLD_FRAME
        layouts = {
            contract.JOINT_STATES: cdr.message_layout(
                JS, "", J, nj, r["dq"].shape[1], r["tau"].shape[1]),
            contract.MOTOR_STATES: cdr.message_layout(
                JS, "", J, r["theta"].shape[1], r["dtheta"].shape[1], r["U"].shape[1]),
            contract.CONSTRAINT_STATES: cdr.message_layout(
                JS, "", C, m, r["dgap"].shape[1], r["lambda_"].shape[1]),
            contract.CONTACT_WRENCH: cdr.message_layout(TOPIC_TYPES[contract.CONTACT_WRENCH], W),
            contract.MOTOR_COMMAND: cdr.message_layout(JS, "", J, 0, 0, r["U_cmd"].shape[1]),
            contract.EE_REFERENCE: cdr.message_layout(TOPIC_TYPES[contract.EE_REFERENCE], W),
            contract.EE_NOMINAL: cdr.message_layout(TOPIC_TYPES[contract.EE_NOMINAL], W),
            contract.CLOCK: cdr.message_layout(TOPIC_TYPES[contract.CLOCK]),
            contract.LYAPUNOV: cdr.message_layout(TOPIC_TYPES[contract.LYAPUNOV]),
        }  # fmt: skip
        return self.writer.block_layout([(topic, layouts[topic]) for topic, _ in _BLOCK_FIELDS])

    def _new_block_rows(self, capacity: int) -> None:
        """Rows for blocks of up to ``capacity`` samples, with the constants (filled once: a
        block sets every other byte), and views of the fields a block sets."""
        rows = self._block_rows = self._layout.new(capacity)
        flat, size = rows.view(np.uint8), self._layout.size
        self._stamp_views, self._field_views = [], []
        for topic, fields in _BLOCK_FIELDS:
            payload, at = self._layout.dtype.fields[topic][:2]
            if "sec" in payload.names:
                self._stamp_views.append(np.ndarray((capacity,), "<u8", buffer=flat,
                                                    offset=at + payload.fields["sec"][1],
                                                    strides=(size,)))  # fmt: skip
            for field, column, planar in fields:
                if field not in payload.names:  # an empty array (no joints / constraints)
                    continue
                view = rows[topic][field]
                self._field_views.append((view[:, :2] if planar else view, column))

    def flush(self) -> None:
        """Write the rows completed since the last flush, with the event messages (task_phase,
        diagnostics) after the rows they followed (publish time = log time = stamp)."""
        a, b = self._k0, self._k
        events = self._events
        if b == a and not events:
            return
        self._k0, self._events = b, []
        self._flush_at = b + BLOCK - 1
        if b == a:
            rows = st = None
        else:
            if self._layout is None:
                self._layout = self._block_layout()
            r, n = self._rows, b - a
            st = r["stamp"][a:b]
            sec, nanosec = cdr.split_stamps(st)
            # header.stamp (int32 sec, uint32 nanosec) as the one little-endian uint64 it is
            stamp = (nanosec.astype(np.uint64) << np.uint64(32)) | (
                sec.astype(np.uint64) & np.uint64(0xFFFFFFFF))  # fmt: skip
            if self._block_rows is None or self._block_rows.shape[0] < n:
                self._new_block_rows(max(n, BLOCK))
            for view in self._stamp_views:
                view[:n] = stamp
            for view, column in self._field_views:
                view[:n] = r[column][a:b]
            rows = self._block_rows[:n]
        if rows is None:
            for _, topic, payload, log, pub in events:
                self.writer.write(topic, payload, log, pub)
        else:
            self.writer.write_rows(self._layout, rows, st,
                                   events=[(k - a, *rest) for k, *rest in events])  # fmt: skip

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
