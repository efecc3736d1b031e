"""Open-loop replay: the plant alone, driven by a bag's ``motor_command`` stream.

Lockstep semantics, as in the headless run: the command stamped with sample k acts over step
k → k+1 (zero-order hold: a step without a command of its own reuses the last one), after the
arm's saturation. Replaying a headless run's torques reproduces its states to round-off (the
plant is deterministic and sees bit-identical inputs). The result is written as a bag with the
arm's topics (joint_states, motor_states, constraint_states, contact_wrench, clock) and the
replayed motor_command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_bag import BagError, BagReader, BagWriter
from flexjoint_common import contract
from flexjoint_common.msgdefs import cdr
from flexjoint_sim.config import load_sim_config
from flexjoint_sim.plant import Plant

__all__ = ["replay_torques"]



def _commands(torques_bag: Path, joints: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(stamps_ns, U) of the bag's motor_command, reordered to the configuration's joints."""
    reader = BagReader(torques_bag)
    reader.require_complete()
    info = reader.topics.get("/" + contract.MOTOR_COMMAND)
    if info is None:
        raise BagError(f"{torques_bag}: no {contract.MOTOR_COMMAND} topic to replay "
                       f"(topics: {', '.join(reader.topics) or 'none'})")
    if info.type != "sensor_msgs/msg/JointState":
        raise BagError(f"{torques_bag}: {contract.MOTOR_COMMAND} has type {info.type}, "
                       "expected sensor_msgs/msg/JointState")
    first = next(iter(reader.messages([contract.MOTOR_COMMAND])), None)
    if first is None:
        raise BagError(f"{torques_bag}: {contract.MOTOR_COMMAND} holds no message")
    names = tuple(first.msg.name)
    if sorted(names) != sorted(joints):
        raise BagError(f"{torques_bag}: motor_command joints {list(names)} do not match the "
                       f"configuration's {list(joints)}")
    cols = reader.arrays(contract.MOTOR_COMMAND)
    order = [names.index(j) for j in joints]
    U = cols["effort"][:, order]
    if not np.all(np.isfinite(U)):
        raise BagError(f"{torques_bag}: motor_command holds non-finite torques")
    return cols["stamp_ns"], U


def replay_torques(config: Path, torques_bag: Path, out_bag: Path) -> dict[str, Any]:
    """Drive the plant with the recorded commands; write the states to ``out_bag``."""
    cfg = load_sim_config(config)
    plant = Plant.from_config(cfg)
    stamps, U_all = _commands(Path(torques_bag), cfg.arm.joints)
    h_ns = round(cfg.integrator.h * 1e9)
    state = plant.initial_state(cfg.arm.initial)
    limit = np.asarray(cfg.arm.torque_limit, dtype=float)
    names_j, names_c = cfg.arm.joints, cfg.constraints.names
    n_steps = round((stamps[-1] - 0) / h_ns) if len(stamps) else 0
    by_step = {round(s / h_ns): i for i, s in enumerate(stamps)}
    U = np.zeros(plant.n)
    result = None
    saturated = 0
    with BagWriter(out_bag) as w:
        for topic in contract.ARM_TOPICS:
            type_name = contract.TOPIC_TYPES[topic]
            w.create_topic(topic, type_name)
        for k in range(n_steps + 1):
            s = plant.sample(state, result)
            stamp = k * h_ns
            w.write(contract.JOINT_STATES,
                    cdr.encode_joint_state(stamp, "", names_j, s.q, s.dq, s.tau_spring), stamp)
            w.write(contract.MOTOR_STATES,
                    cdr.encode_joint_state(stamp, "", names_j, s.theta, s.dtheta, s.U), stamp)
            w.write(contract.CONSTRAINT_STATES,
                    cdr.encode_joint_state(stamp, "", names_c, s.gap, s.dgap, s.lambda_), stamp)
            w.write(contract.CONTACT_WRENCH, cdr.encode_wrench_stamped(
                stamp, contract.WORLD_FRAME, (s.wrench[0], s.wrench[1], 0.0), (0.0, 0.0, 0.0)),
                stamp)
            w.write(contract.CLOCK, cdr.encode_clock(stamp), stamp)
            i = by_step.get(k)
            if i is not None:
                U = U_all[i]
                w.write(contract.MOTOR_COMMAND,
                        cdr.encode_joint_state(stamp, "", names_j, (), (), U), stamp)
            if k == n_steps:
                break
            U_sat = np.clip(U, -limit, limit)
            saturated += int(not np.array_equal(U_sat, U))
            result = plant.step(state, U_sat)
            state = result.state
    return {"bag": str(out_bag), "steps": n_steps, "commands": len(stamps),
            "saturated": saturated, "final_q": state.q.tolist(),
            "final_theta": state.theta.tolist()}
