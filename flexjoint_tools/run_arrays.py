"""A run's bag as :class:`~.metrics.RunArrays`, aligned on the joint_states samples.

Works on any bag holding the contract topics, recorded headless or live: topics are matched to
the samples by header stamp (the contract gives the four arm topics of one step the same stamp,
and motor_command the stamp of the sample it was computed from); lyapunov, which has no header,
is matched to motor_command by order (the controller publishes it right after the command).
Missing topics leave NaN columns; the constraint set and ν_p come from the configuration stored
in the bag (``custom_data``) or from ``--config``.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from flexjoint_bag import BagError, BagReader
from flexjoint_common import contract
from flexjoint_common.config import default_config_path
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_control.config import load_control_config
from flexjoint_tools.metrics import RunArrays, Transition

__all__ = ["read_run_arrays"]

Array = NDArray[np.float64]


def _align(stamps: NDArray[np.int64], src_stamps: NDArray[np.int64], values: Array) -> Array:
    """values[i] placed at the sample whose stamp equals src_stamps[i]; NaN elsewhere."""
    out = np.full((len(stamps), *values.shape[1:]), np.nan)
    idx = np.searchsorted(stamps, src_stamps)
    ok = (idx < len(stamps)) & (stamps[np.minimum(idx, len(stamps) - 1)] == src_stamps)
    out[idx[ok]] = values[ok]
    return out


def _config_path(reader: BagReader, config: Path | None) -> Path:
    if config is not None:
        return config
    custom = (reader.metadata or {}).get("custom_data") or {}
    text = custom.get("flexjoint.config")
    if text:
        fd, tmp = tempfile.mkstemp(prefix="flexjoint_bagcfg_", suffix=".yaml")
        with open(fd, "w") as f:
            f.write(text)
        return Path(tmp)
    return default_config_path()


def read_run_arrays(bag: Path, config: Path | None = None) -> tuple[RunArrays, Array]:
    """(RunArrays, ν_p) of the run recorded in ``bag``."""
    reader = BagReader(bag)
    reader.require_complete()
    topics = reader.topics
    if "/" + contract.JOINT_STATES not in topics and contract.JOINT_STATES not in topics:
        raise BagError(f"{bag}: no joint_states topic: not a flexjoint run "
                       f"(topics: {', '.join(topics) or 'none'})")
    for name, type_name in contract.TOPIC_TYPES.items():
        info = topics.get("/" + name.lstrip("/"))
        if info is not None and info.type != type_name:
            raise BagError(f"{bag}: topic /{name.lstrip('/')} has type {info.type or '(unknown)'}"
                           f"; the contract's is {type_name}")
    cfg = load_control_config(_config_path(reader, config))
    model = build_model(cfg.arm)
    hp = HalfPlaneSet.from_params(cfg.constraints)

    js = reader.arrays(contract.JOINT_STATES)
    order = np.argsort(js["stamp_ns"], kind="stable")
    # one sample per stamp: an arm republishes its sample while it waits for a command (the
    # simulator in lockstep), and each topic's copy would align to the first one only
    t_ns, first = np.unique(js["stamp_ns"][order], return_index=True)
    q = js["position"][order][first]
    n = len(t_ns)

    def arm_topic(name: str, field: str, width: int) -> Array:
        if "/" + name not in topics and name not in topics:
            return np.full((n, width), np.nan)
        a = reader.arrays(name)
        return _align(t_ns, a["stamp_ns"], a[field])

    theta = arm_topic(contract.MOTOR_STATES, "position", model.n)
    U = arm_topic(contract.MOTOR_STATES, "effort", model.n)
    gap = arm_topic(contract.CONSTRAINT_STATES, "position", hp.m)
    lam = arm_topic(contract.CONSTRAINT_STATES, "effort", hp.m)
    U_cmd = arm_topic(contract.MOTOR_COMMAND, "effort", model.n)
    p_d = arm_topic(contract.EE_REFERENCE, "point", 3)[:, :2]
    p_nc = arm_topic(contract.EE_NOMINAL, "point", 3)[:, :2]
    V = np.full(n, np.nan)
    if "/" + contract.LYAPUNOV in topics and "/" + contract.MOTOR_COMMAND in topics:
        ly = reader.arrays(contract.LYAPUNOV)["data"]
        mc = reader.arrays(contract.MOTOR_COMMAND)["stamp_ns"]
        k = min(len(ly), len(mc))
        V = _align(t_ns, mc[:k], ly[:k, None])[:, 0]
    tip = np.array([model.tip(qk) for qk in q]) if n else np.zeros((0, 2))
    transitions: list[Transition] = []
    if "/" + contract.TASK_PHASE in topics:
        for m in reader.messages([contract.TASK_PHASE]):
            try:
                d = json.loads(m.msg.data)
                transitions.append(Transition(float(d["stamp"]), str(d["phase"]),
                                              int(d["cycle"]), tuple(d["active"]),
                                              str(d.get("reason", ""))))  # fmt: skip
            except (ValueError, KeyError, TypeError, AttributeError):
                continue  # a malformed task_phase message is skipped, not fatal
        # the first message states the initial phase; keep only changes
        dedup: list[Transition] = []
        for tr in sorted(transitions, key=lambda x: x.t):
            if dedup and (dedup[-1].phase, dedup[-1].active) == (tr.phase, tr.active) \
                    and not tr.reason:  # an abort keeps the phase: it is news all the same
                continue
            dedup.append(tr)
        transitions = [tr for tr in dedup if not (tr.phase == "free" and tr.t <= t_ns[0] * 1e-9)]
    ra = RunArrays(t_ns * 1e-9, q, theta, U, U_cmd, V, gap, lam, tip, p_d, p_nc, hp.names,
                   transitions, hp.normals, hp.offsets, cfg.task.circle.period)
    return ra, np.asarray(cfg.control.nu_p, dtype=float)
