"""Stop times of every node and tool, per state: seconds from SIGTERM (or SIGINT) to exit.

Real processes on localhost DDS (a domain no test run holds), realtime arm, no recording
deadline: each row starts what the state needs, waits for it, signals one process and times
its exit (and prints its exit status). States: waiting for the arm / for the origin, running,
controller gone (the arm faulted on missed commands), arm gone, a replay playing, a
check-driver run. Every one should be well under 2 s; a loaded machine makes them noisy.

    .venv/bin/python bench/stop_times.py [--signal TERM|INT]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

from _domains import claim_domain  # bench/ is on sys.path when run as a script

from flexjoint_tools.process_group import Child, ChildSpec, ProcessGroup

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper.yaml"
MODULES = {
    "supervisor": "flexjoint_control.nodes.supervisor",
    "simulator": "flexjoint_sim.nodes.simulator",
    "controller": "flexjoint_control.nodes.controller",
}
WAIT = 90.0  # s: liveness of each state


def node(name: str, *params: str) -> ChildSpec:
    argv = [sys.executable, "-m", MODULES[name], "--ros-args", "--params-file", str(CONFIG),
            "-p", "simulator.mode:=realtime"]  # fmt: skip
    for p in params:
        argv += ["-p", p]
    return ChildSpec(name, argv)


def wait_log(child: Child, text: str) -> None:
    deadline = time.monotonic() + WAIT
    while text not in child.log_path.read_text(errors="replace"):
        if child.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"{child.name}: no {text!r} in its log:\n{child.tail()}")
        time.sleep(0.05)


def running(g: ProcessGroup, bag: Path) -> tuple[Child, Child, Child]:
    """Supervisor (recording to ``bag``), simulator, controller; 2 s after the task's origin."""
    sup = g.start(node("supervisor", f"bag:={bag}"))
    wait_log(sup, "ready: recording")
    sim = g.start(node("simulator"))
    ctl = g.start(node("controller"))
    wait_log(sup, "origin t0")
    time.sleep(2.0)
    return sup, sim, ctl


def timed_stop(child: Child, sig: int, state: str) -> None:
    t0 = time.monotonic()
    child.proc.send_signal(sig)
    try:
        rc = child.proc.wait(timeout=10.0)
        dt = f"{time.monotonic() - t0:6.2f} s"
    except Exception:
        child.proc.kill()
        rc = child.proc.wait()
        dt = "  > 10 s (killed)"
    child.returncode = rc
    print(f"{child.name:12s} {state:44s} {dt}  exit {rc}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--signal", choices=("TERM", "INT"), default="TERM")
    sig = getattr(signal, "SIG" + ap.parse_args().signal)
    domain, _lock = claim_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    tmp = Path(tempfile.mkdtemp(prefix="flexjoint_stop_"))
    print(f"signal SIG{ap.parse_args().signal}, domain {domain}, logs in {tmp}")

    def group(name: str) -> ProcessGroup:
        (tmp / name).mkdir()
        return ProcessGroup(env, tmp / name)

    # 1. nobody else: supervisor waiting for the arm, controller for the origin, arm for commands
    g = group("alone")
    try:
        sup = g.start(node("supervisor", f"bag:={tmp / 'alone.bag'}"))
        ctl = g.start(node("controller"))
        wait_log(sup, "ready: recording")
        wait_log(ctl, "waiting for the task origin")
        time.sleep(1.0)
        timed_stop(ctl, sig, "waiting for the origin (no arm)")
        timed_stop(sup, sig, "waiting for the arm")
        sim = g.start(node("simulator"))
        wait_log(sim, "waiting for")
        time.sleep(1.0)
        timed_stop(sim, sig, "waiting for commands (no controller)")
    finally:
        g.close()

    # 2. running, then the controller gone (the arm faults on missed commands), then arm gone
    g = group("fault")
    try:
        sup, sim, ctl = running(g, tmp / "fault.bag")
        timed_stop(ctl, sig, "running")
        time.sleep(1.0)  # max_missed_commands periods without a command: the arm faults
        timed_stop(sim, sig, "arm faulted (controller gone)")
        time.sleep(0.5)
        timed_stop(sup, sig, "arm gone, after a fault")
    finally:
        g.close()
    summary = json.loads((tmp / "fault.bag" / "supervisor.json").read_text())
    arm = summary["last_diagnostics"].get("arm", {})
    print(f"  (the arm's last state there: {arm.get('state')}, {arm.get('fault_reason', '')}; "
          f"arm_faults {summary['counters'].get('arm_faults')})")

    # 3. running: the recorder first, then the arm; the controller sees the arm gone
    g = group("running")
    bag = tmp / "running.bag"
    try:
        sup, sim, ctl = running(g, bag)
        timed_stop(sup, sig, "running (recording)")
        timed_stop(sim, sig, "running")
        time.sleep(0.5)
        timed_stop(ctl, sig, "arm gone")
    finally:
        g.close()

    # 4. the tools: a replay playing the bag, a check-driver run against an arm
    g = group("tools")
    try:
        rep = g.start(ChildSpec("replay", [sys.executable, "-m", "flexjoint_tools.cli",
                                           "replay", str(bag), "--loop"]))  # fmt: skip
        time.sleep(3.0)
        timed_stop(rep, sig, "playing (flexjoint replay)")
        sim = g.start(node("simulator"))
        wait_log(sim, "waiting for")
        chk = g.start(ChildSpec("check-driver", [sys.executable, "-m", "flexjoint_tools.cli",
                                                 "check-driver", "--duration", "20"]))  # fmt: skip
        time.sleep(6.0)
        timed_stop(chk, sig, "checking a running arm (flexjoint check-driver)")
    finally:
        g.close()


if __name__ == "__main__":
    main()
