"""The DDS floor under the node graph: rclpy + Fast DDS round trips between processes, no physics.

A driver process publishes K raw sensor_msgs/JointState messages (the arm's state topics) per
step; an echo process (the controller's part: raw subscriptions, EventsExecutor driven by
``spin_once``) answers the K-th with one message (the command); R recorder processes subscribe
to the K topics and the answer, as the supervisor does. Prints, per configuration, lockstep
steps/s (the next step as soon as the answer is in: the bound on bench/realtime_loop.py's
lockstep factor, which adds the plant, the controller and the phase logic) and, paced at
1 kHz, the round-trip latency p50/p99 (publish of the first message to receipt of the answer:
the bound on the arm's state -> command latency), with each process's CPU per step.

    .venv/bin/python bench/dds_hop.py [--steps 5000] [--configs 1:0,4:0,4:1] [--priority 50]

The numbers depend on the machine and its load (2 cores here: the processes share them).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np
from _domains import claim_domain  # bench/ is on sys.path when run as a script

NAMES = ("joint1", "joint2")


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def _node(name: str) -> tuple[Any, Any, Any]:
    import rclpy
    from rclpy.experimental import EventsExecutor

    from flexjoint_common.ros.env import apply_defaults
    from flexjoint_common.ros.io import contract_qos

    apply_defaults()  # as the nodes: synchronous publication unless the environment says
    rclpy.init()
    node = rclpy.create_node(name)
    executor = EventsExecutor()
    executor.add_node(node)
    return node, executor, contract_qos()


def echo(k: int, recorder: bool) -> None:
    """Answer the K-th topic's message with one message (or, as a recorder, only count)."""
    from sensor_msgs.msg import JointState

    node, executor, qos = _node("hop_recorder" if recorder else "hop_echo")
    pub = None if recorder else node.create_publisher(JointState, "hop_answer", qos)
    done = [0]
    cpu0 = [0.0]

    def on_state(i: int) -> Any:
        def callback(data: bytes) -> None:
            if len(data) <= 60:  # the end marker (no values)
                done[0] += 1
                return
            if not cpu0[0]:
                cpu0[0] = _cpu()
            if pub is not None and i == k - 1:
                pub.publish(data)

        return callback

    for i in range(k):
        node.create_subscription(JointState, f"hop_state{i}", on_state(i), qos, raw=True)
    if recorder:
        node.create_subscription(JointState, "hop_answer", lambda data: None, qos, raw=True)
    while done[0] < k:
        executor.spin_once(timeout_sec=0.1)
    print(f"cpu {_cpu() - cpu0[0]:.6f}", flush=True)


def drive(k: int, recorders: int, steps: int) -> dict[str, float]:
    """Lockstep steps/s, then paced 1 kHz round-trip latencies; CPU per step of each process."""
    from sensor_msgs.msg import JointState

    from flexjoint_common.ros.io import command_to_cdr

    args = [sys.executable, __file__, "--role"]
    procs = [subprocess.Popen([*args, "echo", "--k", str(k)], stdout=subprocess.PIPE, text=True)]
    procs += [
        subprocess.Popen([*args, "recorder", "--k", str(k)], stdout=subprocess.PIPE, text=True)
        for _ in range(recorders)
    ]
    node, executor, qos = _node("hop_driver")
    pubs = [node.create_publisher(JointState, f"hop_state{i}", qos) for i in range(k)]
    answers = [0]
    node.create_subscription(
        JointState, "hop_answer", lambda data: answers.__setitem__(0, answers[0] + 1), qos,
        raw=True,
    )  # fmt: skip
    deadline = time.monotonic() + 30.0
    while (
        min(p.get_subscription_count() for p in pubs) < 1 + recorders
        or node.count_publishers("hop_answer") < 1
    ) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:  # discovery traffic settles
        executor.spin_once(timeout_sec=0.05)
    perf = time.perf_counter_ns
    out: dict[str, float] = {}
    latencies = np.zeros(steps)
    t_next = 0
    cpu0, w0 = _cpu(), perf()
    for step in range(2 * steps):
        if step == steps:  # lockstep done: pace at 1 kHz
            out["lockstep_steps_per_s"] = steps / ((perf() - w0) / 1e9)
            out["driver_cpu_us"] = (_cpu() - cpu0) / steps * 1e6
            t_next = perf() + 1_000_000
        paced = step >= steps
        if paced:
            while (left := t_next - perf()) > 0:
                executor.spin_once(timeout_sec=left / 1e9)
            t_next += 1_000_000
        t0 = perf()
        data = command_to_cdr((1.0, 2.0), time.time_ns(), NAMES)
        target = answers[0] + 1
        for p in pubs:
            p.publish(data)
        while answers[0] < target:
            executor.spin_once(timeout_sec=0.1)
        if paced:
            latencies[step - steps] = (perf() - t0) / 1e3
    out["latency_p50_us"] = float(np.percentile(latencies, 50))
    out["latency_p99_us"] = float(np.percentile(latencies, 99))
    end = command_to_cdr((), 0, NAMES)
    for p in pubs:
        p.publish(end)
    for i, proc in enumerate(procs):
        text, _ = proc.communicate(timeout=30)
        cpu = float(text.split()[-1]) if text.strip() else float("nan")
        out["echo_cpu_us" if i == 0 else f"recorder{i}_cpu_us"] = cpu / (2 * steps) * 1e6
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5000, help="steps per mode (5000)")
    ap.add_argument(
        "--configs",
        default="1:0,4:0,4:1",
        help="K:R pairs: K state messages per step, R recorder processes",
    )
    ap.add_argument(
        "--priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of every process (as bring-up's realtime default, 50; 0: none)",
    )
    ap.add_argument("--role", default="", help=argparse.SUPPRESS)
    ap.add_argument("--k", type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role:
        echo(args.k, args.role == "recorder")
        return 0
    if args.priority > 0:  # inherited by the processes started below
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
    domain, _lock = claim_domain()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from flexjoint_common.ros.env import apply_defaults

    mode = apply_defaults()["RMW_FASTRTPS_PUBLICATION_MODE"]
    print(f"ROS_DOMAIN_ID {domain}, RMW_FASTRTPS_PUBLICATION_MODE {mode}, load average "
          f"{os.getloadavg()}")
    for spec in args.configs.split(","):
        k, r = (int(x) for x in spec.split(":"))
        res = _run_config(k, r, args.steps)
        print(f"K={k} messages/step, R={r} recorders: "
              + ", ".join(f"{n} {v:.0f}" for n, v in res.items()), flush=True)  # fmt: skip
    print(f"load average after: {os.getloadavg()}")
    return 0


def _run_config(k: int, recorders: int, steps: int) -> dict[str, float]:
    """One configuration in a fresh driver process (rclpy is initialised once per process)."""
    here = os.path.dirname(os.path.abspath(__file__))
    code = (
        f"import json, sys; sys.path.insert(0, {here!r}); import dds_hop; "
        f"print(json.dumps(dds_hop.drive({k}, {recorders}, {steps})))"
    )
    text = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, timeout=600).stdout  # fmt: skip
    return json.loads(text.strip().splitlines()[-1])


if __name__ == "__main__":
    raise SystemExit(main())
