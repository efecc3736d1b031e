"""Simulator node figures: realtime loop period, overruns and CPU; lockstep steps per second.

Starts ``flexjoint_sim.nodes.simulator`` as a subprocess (as ``ros2 run`` would) and drives it
from this process with an echo controller (a zero-torque command per sample, stamped with the
sample). Prints, per configuration, the node's own diagnostics (tick period p50/p99 over the
last window, overruns, missed deadlines) and its CPU use from /proc (Linux).

    .venv/bin/python bench/simulator_node.py [--seconds 6] [--loops thread,spin] [--priority 50]

The numbers depend on the machine and its load (the echo controller shares the CPUs).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from _domains import claim_domain  # bench/ is on sys.path when run as a script
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.experimental import EventsExecutor
from sensor_msgs.msg import JointState

from flexjoint_common.ros.env import apply_defaults
from flexjoint_common.ros.io import (
    CommandMessage,
    contract_qos,
    stamp_ns_of,
    status_from_diagnostics,
)

ROOT = Path(__file__).resolve().parents[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(params: list[str], seconds: float, echo: bool = True) -> dict[str, str]:
    cmd = [sys.executable, "-m", "flexjoint_sim.nodes.simulator", "--ros-args"]
    cmd += ["--params-file", str(ROOT / "config" / "paper.yaml")]
    cmd += ["-p", "simulator.max_missed_commands:=1000000000"]
    for p in params:
        cmd += ["-p", p]
    log = tempfile.TemporaryFile(mode="w+")
    sim = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    apply_defaults()  # the echo controller publishes as the nodes do (flexjoint_common.ros.env)
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_echo", context=ctx)
    qos = contract_qos()
    pub = node.create_publisher(JointState, "motor_command", qos)
    cmd_msg = CommandMessage(["joint1", "joint2"])
    samples = [0]
    diag: list[dict[str, str]] = []

    def on_sample(m: JointState) -> None:
        samples[0] += 1
        if echo:
            pub.publish(cmd_msg.fill([0.0, 0.0], stamp_ns_of(m)))

    node.create_subscription(JointState, "joint_states", on_sample, qos)
    node.create_subscription(
        DiagnosticArray, "diagnostics", lambda m: diag.append(status_from_diagnostics(m)), qos
    )
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    try:
        end = time.monotonic() + 30.0
        while samples[0] < 100 and time.monotonic() < end and sim.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        if samples[0] < 100:
            log.seek(0)
            raise RuntimeError(f"no samples from the simulator ({params}):\n{log.read()}")
        c0, w0, n0 = cpu_seconds(sim.pid), time.monotonic(), samples[0]
        end = w0 + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        c1, w1, n1 = cpu_seconds(sim.pid), time.monotonic(), samples[0]
        out = dict(diag[-1]) if diag else {}
        out["cpu_percent"] = f"{100 * (c1 - c0) / (w1 - w0):.1f}"
        out["samples_per_s"] = f"{(n1 - n0) / (w1 - w0):.0f}"
        return out
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
        sim.wait(timeout=20)
        log.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--loops", default="thread,spin")
    ap.add_argument("--priority", type=int, default=0, help="realtime_priority (SCHED_FIFO)")
    args = ap.parse_args()
    domain, _lock = claim_domain()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    keys = ("period_p50_us", "period_p99_us", "late_max_us", "overruns", "commands_missed")
    for loop in args.loops.split(","):
        for echo in (False, True):
            params = [f"realtime_loop:={loop}", f"realtime_priority:={args.priority}"]
            r = run(params, args.seconds, echo=echo)
            label = f"realtime {loop:6s} {'echo' if echo else 'idle'}"
            print(
                f"{label}: cpu {r['cpu_percent']}%, rate {r.get('rate_hz')} Hz, "
                + ", ".join(f"{k} {r.get(k)}" for k in keys)
            )
    r = run(["simulator.mode:=lockstep"], args.seconds)
    print(
        f"lockstep echo: {r['samples_per_s']} steps/s, cpu {r['cpu_percent']}%, "
        f"missed {r.get('commands_missed')}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
