"""``flexjoint bringup``: the ROS graph as separate processes, a stand-in for ``ros2 launch``.

The nodes and their command lines come from the launch file ``ros2 launch`` runs
(``launch/paper.launch.xml``, or ``launch/control.launch.xml`` with ``--arm external``, or
``--launch FILE``; :mod:`flexjoint_tools.launch_xml`), with its arguments ``params_file``,
``mode``, ``bag``, ``duration`` and ``namespace`` set from the options. Starts the supervisor
(recorder and phase logic) and waits until it is ready (its ``ready_file``), then the markers,
the simulator (unless ``--arm external``: a driver or simulator already runs) and the
controller, each ``python -m <module> --ros-args -r __node:=NAME ...`` with the node's
parameters as the launch file gives them; discovery is restricted to this machine by default
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``). It waits for the supervisor to end the run
(``duration`` of task time after the origin; lockstep runs as fast as the nodes go, realtime
takes wall time), then stops the others (all together: within the 2 s a node has to stop; the
simulated arm brakes when its commands stop), and prints where the bag is and a summary:
messages per topic, the task's phases, the arm's last diagnostics (state, overruns, missed
commands) and the controller's counters.

Supervision (:mod:`flexjoint_tools.process_group`): bring-up ends the run itself on SIGINT,
SIGTERM or SIGHUP, when a node exits, when the task has not started ``--start-timeout`` s after
the controller's start (no arm sample, or no ready controller), or at the wall-clock watchdog
``--timeout``. Stopping sends SIGINT, SIGTERM after 2 s, SIGKILL after 1 s more; a bag the
recorder could not finalize (killed) is repaired (:func:`flexjoint_bag.repair`). The
exit status says how the run went (:data:`EXIT_CODES`, also in ``--help``): 0 only when the task
ran its duration with no arm fault, every node stopped on SIGINT and the bag is finalized.

The node logs go to ``BAG.log/<node>.log``. This module imports neither ROS nor flexjoint_sim:
it only starts processes and reads the supervisor's summary (``BAG/supervisor.json``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from flexjoint_common.config import default_config_path
from flexjoint_common.schema import ConfigError

from .launch_xml import LaunchError, NodeSpec, load_launch, package_share
from .process_group import Child, ChildSpec, ProcessGroup, StopSignals

__all__ = ["EXIT_CODES", "BringupResult", "add_arguments", "bringup", "run"]

MODULES = {  # the executables bring-up starts (a launch file's ``exec``) -> their module
    "supervisor": "flexjoint_control.nodes.supervisor",
    "simulator": "flexjoint_sim.nodes.simulator",
    "controller": "flexjoint_control.nodes.controller",
    "markers": "flexjoint_tools.nodes.markers",
}
LAUNCH_FILES = {"sim": "paper.launch.xml", "external": "control.launch.xml"}  # by --arm
READY_TIMEOUT = 60.0  # s for the supervisor to be ready (Python + rclpy start-up, loaded CI)
START_TIMEOUT = 60.0  # s default for the task to start (an arm sample and a ready controller)
QOS_MISMATCH = "never matches"  # what a node logs of an endpoint (flexjoint_common.ros.qos_match)
EXIT_OK = 0
EXIT_FAILED = 1  # anything else: a node needed SIGTERM/SIGKILL, the bag was not finalized, ...
EXIT_CONFIG = 2
EXIT_ARM_FAULT = 3
EXIT_NODE_DIED = 4
EXIT_START_TIMEOUT = 5
EXIT_WATCHDOG = 6
EXIT_SIGNAL_BASE = 128  # + the signal number: 130 SIGINT, 143 SIGTERM, 129 SIGHUP
#: ``flexjoint bringup``'s exit status, in the order they are decided (the first that applies).
EXIT_CODES = {
    EXIT_CONFIG: "invalid configuration (the node's message is printed)",
    EXIT_SIGNAL_BASE: "+ N: stopped by signal N (SIGINT 130, SIGTERM 143, SIGHUP 129)",
    EXIT_NODE_DIED: "a node exited (or was killed) during the run",
    EXIT_START_TIMEOUT: "the task did not start within --start-timeout (no arm sample, or no "
                        "ready controller)",
    EXIT_ARM_FAULT: "the arm latched a fault during the run",
    EXIT_WATCHDOG: "the wall-clock watchdog (--timeout) ended the run",
    EXIT_FAILED: "another failure: a node needed SIGTERM or SIGKILL to stop, the bag was not "
                 "finalized by the recorder (it was repaired), the recording failed",
    EXIT_OK: "the task ran its duration, no fault, every node stopped cleanly, bag finalized",
}
#: Default SCHED_FIFO priority of the arm and the controller in realtime (as ros2_control's
#: ``thread_priority``).
REALTIME_PRIORITY = 50
#: The recorder (supervisor) runs this much lower, still SCHED_FIFO: it never delays the arm or
#: the controller, and other work on the machine cannot starve its middleware threads (at normal
#: scheduling, a loaded 2-core machine made it lose hundreds of messages per minute: its shared
#: memory port overflowed while its receive thread waited for a CPU; bench/realtime_loop.py).
RECORDER_PRIORITY_OFFSET = 10
#: The markers node, in realtime: SCHED_FIFO at the lowest priority, below every node of the
#: loop, above the machine's other work (at normal scheduling, beside the three SCHED_FIFO nodes
#: on a loaded 2-core machine, it had not finished importing after 20 s).
MARKERS_PRIORITY = 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    from flexjoint_tools.bag_options import add_bag_arguments

    p.add_argument("--config", type=Path, default=None,
                   help="ROS 2 parameter file for every node (default: config/paper.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one parameter of the file (repeatable; VALUE is YAML)")
    p.add_argument("--duration", type=float, default=60.0,
                   help="task time to record after the origin [s] (60; 0: until Ctrl-C)")
    p.add_argument("--bag", type=Path, default=None,
                   help="bag directory to write (default runs/bringup_<time>)")
    p.add_argument("--mode", choices=("realtime", "lockstep"), default=None,
                   help="simulator.mode (default: the configuration's)")
    p.add_argument("--controller", choices=("flexible", "rigid"), default=None,
                   help="control.law (default: the configuration's)")
    p.add_argument("--arm", choices=("sim", "external"), default="sim",
                   help="start the simulator (sim) or use an arm already publishing (external)")
    p.add_argument("--launch", type=Path, default=None, metavar="FILE",
                   help="launch file of the nodes (default launch/paper.launch.xml, "
                   "launch/control.launch.xml with --arm external)")
    p.add_argument("--namespace", default="",
                   help="namespace of the nodes and the arm's topics (default: none)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the nodes (default: the environment's)")
    p.add_argument("--discovery-range", choices=("localhost", "subnet", "system_default"),
                   default="localhost",
                   help="ROS_AUTOMATIC_DISCOVERY_RANGE of the nodes (default localhost, whatever "
                   "the environment says; ROS_STATIC_PEERS passes through)")
    p.add_argument("--timeout", type=float, default=None,
                   help="wall-clock watchdog [s] (default 60 + 3 x duration)")
    p.add_argument("--start-timeout", type=float, default=START_TIMEOUT,
                   help="the task must start (an arm sample and a ready controller) within this "
                   f"many seconds of the controller's start ({START_TIMEOUT:g})")
    p.add_argument("--auto-reset", type=int, default=0, metavar="N",
                   help="after an arm fault, reset it (reset_fault) and start a new task from "
                   "where the arm is, at most N times (default 0)")
    p.add_argument("--priority", type=int, default=None,
                   help="realtime: SCHED_FIFO priority of the simulator and controller "
                   f"processes (default {REALTIME_PRIORITY} if allowed; 0: normal scheduling); "
                   f"the supervisor gets {RECORDER_PRIORITY_OFFSET} less (at least 1), the markers "
                   f"{MARKERS_PRIORITY}")
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = "exit status:\n" + "\n".join(
        f"  {code:3d}  {text}" for code, text in EXIT_CODES.items())
    add_bag_arguments(p)


@dataclass
class BringupResult:
    """What a bring-up did: exit status, bag, the supervisor's summary, the nodes' status."""

    status: int
    bag: Path
    summary: dict[str, Any] = field(default_factory=dict)
    nodes: dict[str, int | None] = field(default_factory=dict)
    controller_final: dict[str, Any] = field(default_factory=dict)
    message: str = ""
    wall_time: float = 0.0
    cpu_seconds: dict[str, float] = field(default_factory=dict)  # utime + stime, whole life
    cpu_run_seconds: dict[str, float] = field(default_factory=dict)  # from the origin to the end
    run_wall_time: float = 0.0  # s of wall time from the origin to the end (about)
    repaired: str = ""  # what bag repair did, when the recorder could not finalize the bag
    stop_seconds: float = 0.0  # s from the end of the run (or the signal) to every child gone


def _is_fifo(pid: int) -> bool:
    try:
        return os.sched_getscheduler(pid) == os.SCHED_FIFO
    except (OSError, AttributeError):
        return False


def _cpu_seconds(pid: int) -> float | None:
    """utime + stime of a live process (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def node_specs(
    launch: Path | None, arm: str, args: dict[str, str]
) -> dict[str, NodeSpec]:
    """The launch file's nodes bring-up starts, by executable (ConfigError naming the file and
    line for syntax it does not support, an executable it does not know, a node it lacks)."""
    if launch is None:
        try:
            launch = package_share("flexjoint") / "launch" / LAUNCH_FILES[arm]
        except LookupError as exc:
            raise ConfigError("--launch", str(exc)) from None
    try:
        specs = load_launch(launch, args)
    except LaunchError as exc:
        raise ConfigError("--launch", str(exc)) from None
    out: dict[str, NodeSpec] = {}
    for spec in specs:
        if spec.package != "flexjoint" or spec.executable not in MODULES:
            raise ConfigError("--launch", f"{spec.source}: bring-up starts flexjoint's "
                              f"{', '.join(MODULES)}, not {spec.package} {spec.executable}")
        if spec.executable in out:
            raise ConfigError("--launch", f"{spec.source}: a second {spec.executable} node")
        out[spec.executable] = spec
    if "supervisor" not in out or "controller" not in out:
        raise ConfigError("--launch", f"{launch}: bring-up needs a supervisor and a controller")
    if arm == "external" and "simulator" in out:
        raise ConfigError("--launch", f"{out['simulator'].source}: a simulator node, but the "
                          "arm is external")  # fmt: skip
    return out


class _Launcher(ProcessGroup):
    """The node processes: ``python -m <module> ARGS --ros-args ...`` from their launch specs."""

    def __init__(self, specs: dict[str, NodeSpec], env: dict[str, str], log_dir: Path):
        super().__init__(env, log_dir)
        self.specs = specs
        self.cpu: dict[str, float] = {}
        self.cpu_at_origin: dict[str, float] | None = None
        self.origin_wall = 0.0
        self.end_wall = 0.0

    def start_node(self, name: str, extra: list[str], priority: int = 0) -> Child:
        spec = self.specs[name]
        cmd = [sys.executable, "-m", MODULES[name], *spec.args, *spec.ros_args()]
        for p in extra:
            cmd += ["-p", p]
        if spec.env:  # the launch file's <env>: env(1) sets them and execs the node
            cmd = ["env", *(f"{k}={v}" for k, v in spec.env), *cmd]
        return self.start(ChildSpec(name, cmd, priority))

    def sample_cpu(self) -> None:
        for name, node in self.children.items():
            if node.poll() is None:
                cpu = _cpu_seconds(node.proc.pid)
                if cpu is not None:
                    self.cpu[name] = cpu


def _mode_of(config: Path, mode: str | None) -> str:
    """``simulator.mode`` the arm will run in (``mode`` wins over the file's)."""
    if mode is not None:
        return mode
    with contextlib.suppress(ConfigError, AttributeError, TypeError):
        from flexjoint_common.schema import read_param_file

        return str((read_param_file(config).get("simulator") or {}).get("mode", "realtime"))
    return "realtime"


def _sched(node: Child, priority: int) -> str:
    if priority <= 0:
        return ""
    time.sleep(0.01)  # the child sets its policy before exec
    if _is_fifo(node.proc.pid):
        return f", SCHED_FIFO {priority}"
    return ", normal scheduling: SCHED_FIFO refused by the OS"


def _controller_final(node: Child | None) -> dict[str, Any]:
    if node is None:
        return {}
    try:
        text = node.log_path.read_text(errors="replace")
    except OSError:
        return {}
    for line in reversed(text.splitlines()):
        if line.startswith("controller: final "):
            with contextlib.suppress(ValueError):
                return json.loads(line[len("controller: final ") :])
    return {}


def _config_error(node: Child) -> str:
    """The node's 'invalid configuration' line, if it exited with status 2."""
    for line in node.tail(40).splitlines():
        if "invalid configuration" in line or "invalid ROS arguments" in line:
            return line.strip()
    return node.tail(5)


def bringup(
    config: Path | None = None,
    *,
    duration: float = 60.0,
    bag: Path | None = None,
    mode: str | None = None,
    law: str | None = None,
    arm: str = "sim",
    domain_id: int | None = None,
    discovery_range: str = "localhost",
    timeout: float | None = None,
    priority: int | None = None,
    start_timeout: float = START_TIMEOUT,
    auto_reset: int = 0,
    extra_params: dict[str, list[str]] | None = None,
    launch: Path | None = None,
    namespace: str = "",
    out: TextIO | None = None,
) -> BringupResult:
    """Run the graph; the result holds the exit status (:data:`EXIT_CODES`).

    ``priority``: SCHED_FIFO priority of the simulator and controller processes (None: 50 in
    realtime when the configuration or ``mode`` says realtime, if the OS allows it; 0 never);
    the supervisor's is ``RECORDER_PRIORITY_OFFSET`` lower (at least 1), 0 when ``priority`` is.
    ``auto_reset``: the supervisor resets an arm fault itself, at most this many times (its
    ``auto_reset`` parameter).
    ``extra_params`` maps a node name to further ``-p`` parameters. ``launch``: the launch
    file (default by ``arm``, :data:`LAUNCH_FILES`), whose arguments get ``config``, the mode,
    ``bag``, ``duration`` and ``namespace``.
    """
    t_start = time.monotonic()

    def say(text: str) -> None:
        if out is not None:
            print(text, file=out, flush=True)

    if duration < 0:
        raise ConfigError("--duration", f"must be >= 0, got {duration:g}")
    if not start_timeout > 0:
        raise ConfigError("--start-timeout", f"must be > 0, got {start_timeout:g}")
    if domain_id is not None and not 0 <= domain_id <= 232:
        raise ConfigError("--domain-id", f"must be in 0..232, got {domain_id}")
    config = Path(config) if config is not None else default_config_path()
    if not config.is_file():
        raise ConfigError("--config", f"no such file: {config}")
    bag = Path(bag) if bag is not None else Path("runs") / time.strftime("bringup_%Y%m%d_%H%M%S")
    bag = bag.absolute()
    if bag.exists():
        raise ConfigError("--bag", f"{bag} already exists")
    log_dir = bag.with_name(bag.name + ".log")
    if log_dir.exists() and not log_dir.is_dir():
        raise ConfigError("--bag", f"the nodes' log directory {log_dir} exists and is not a "
                          "directory (choose another bag name)")  # fmt: skip
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--bag", f"cannot create the nodes' log directory {log_dir}: "
                          f"{exc.strerror}") from None  # fmt: skip
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery_range.upper()
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; conflicts with the range
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    launch_args = {"params_file": str(config.absolute()), "mode": _mode_of(config, mode),
                   "bag": str(bag), "duration": repr(float(duration)), "namespace": namespace}
    specs = node_specs(launch, arm, launch_args)
    extra = {k: list(v) for k, v in (extra_params or {}).items()}
    law_param = [f"control.law:={law}"] if law is not None else []
    if timeout is None:
        timeout = 60.0 + 3.0 * duration if duration > 0 else float("inf")
    if priority is None:
        priority = REALTIME_PRIORITY if _mode_of(config, mode) == "realtime" else 0
    if not 0 <= priority <= 99:
        raise ConfigError("--priority", f"must be in 0..99, got {priority}")
    if auto_reset < 0:
        raise ConfigError("--auto-reset", f"must be >= 0, got {auto_reset}")

    launcher = _Launcher(specs, env, log_dir)
    fd, ready = tempfile.mkstemp(prefix="flexjoint_ready_", suffix=".json")
    os.close(fd)
    os.unlink(ready)
    result = BringupResult(EXIT_FAILED, bag)
    outcome: tuple[int, str] | None = None  # (status, why) when bring-up ended the run itself
    stop = StopSignals()

    def interrupted() -> tuple[int, str]:
        return EXIT_SIGNAL_BASE + int(stop.signum or signal.SIGINT), f"stopped by {stop.name}"

    with stop:
        try:
            sup_priority = max(priority - RECORDER_PRIORITY_OFFSET, 1) if priority > 0 else 0
            sup = launcher.start_node("supervisor", [
                f"ready_file:={ready}", *law_param, f"auto_reset:={int(auto_reset)}",
                "end_on_fault:=true", *extra.get("supervisor", [])],
                sup_priority)  # fmt: skip
            deadline = time.monotonic() + READY_TIMEOUT
            while not os.path.exists(ready) and outcome is None:
                if stop:
                    outcome = interrupted()
                elif sup.poll() is not None:
                    outcome = (EXIT_CONFIG if sup.returncode == EXIT_CONFIG else EXIT_FAILED,
                               f"supervisor exited ({sup.returncode}): {_config_error(sup)}")
                elif time.monotonic() > deadline:
                    outcome = (EXIT_FAILED, f"supervisor not ready after {READY_TIMEOUT:g} s")
                else:
                    time.sleep(0.02)
            if outcome is None:
                say(f"supervisor ready (pid {sup.proc.pid}{_sched(sup, sup_priority)}): "
                    f"recording to {bag}")  # fmt: skip
                if "markers" in specs:  # first: it waits for no one; its start-up takes a while
                    launcher.start_node("markers", extra.get("markers", []),
                                        MARKERS_PRIORITY if priority else 0)  # fmt: skip
                if arm == "sim":
                    sim = launcher.start_node("simulator", extra.get("simulator", []), priority)
                    say(f"simulator started (pid {sim.proc.pid}{_sched(sim, priority)})")
                ctl = launcher.start_node("controller",
                                          [*law_param, *extra.get("controller", [])], priority)
                say(f"controller started (pid {ctl.proc.pid}{_sched(ctl, priority)}); logs in "
                    f"{log_dir}")  # fmt: skip
                outcome = _watch(launcher, sup, stop, timeout, start_timeout, interrupted)
        except KeyboardInterrupt:  # signals not ours (bring-up outside the main thread)
            outcome = (EXIT_SIGNAL_BASE + signal.SIGINT, "interrupted")
        finally:
            t_stop = time.monotonic()
            launcher.end_wall = t_stop
            launcher.sample_cpu()
            launcher.close()  # every node still running, together (the supervisor finalizes)
            result.stop_seconds = time.monotonic() - t_stop
            with contextlib.suppress(FileNotFoundError):
                os.unlink(ready)
    result.nodes = {n: node.returncode for n, node in launcher.children.items()}
    result.controller_final = _controller_final(launcher.children.get("controller"))
    with contextlib.suppress(OSError, ValueError):
        result.summary = json.loads((bag / "supervisor.json").read_text())
    result.repaired = _repair_if_open(bag)
    result.status, result.message = outcome or _supervisor_outcome(launcher, result.summary)
    for node in launcher.children.values():
        if node.returncode == EXIT_CONFIG and result.status != EXIT_CONFIG:
            result.status, result.message = EXIT_CONFIG, f"{node.name}: {_config_error(node)}"
    faults = _arm_faults(result.summary)
    if result.status in (EXIT_OK, EXIT_WATCHDOG) and faults:
        result.status = EXIT_ARM_FAULT
        result.message = f"the arm latched a fault during the run ({faults}x)" + (
            f"; {result.message}" if result.message else "")
    if result.status == EXIT_OK:
        for name, node in launcher.children.items():
            if node.returncode not in (0, None) or node.stopped_by:
                result.status = EXIT_FAILED
                result.message = (f"{name} did not stop cleanly (exit {node.returncode}"
                                  + (f", needed {node.stopped_by}" if node.stopped_by else "")
                                  + ")")  # fmt: skip
                break
    if result.status == EXIT_OK and not result.summary.get("complete"):
        result.status = EXIT_FAILED
        result.message = "the supervisor's summary is missing or incomplete"
    if result.repaired:
        result.message += ("; " if result.message else "") + f"bag repaired: {result.repaired}"
    result.cpu_seconds = dict(launcher.cpu)
    if launcher.cpu_at_origin is not None:
        result.cpu_run_seconds = {
            n: v - launcher.cpu_at_origin.get(n, 0.0) for n, v in launcher.cpu.items()
        }
        result.run_wall_time = max(launcher.end_wall - launcher.origin_wall, 0.0)
    result.wall_time = time.monotonic() - t_start
    if result.status not in (EXIT_OK, EXIT_CONFIG) and result.status < EXIT_SIGNAL_BASE:
        for node in launcher.children.values():
            say(f"--- {node.name} ({node.log_path}):\n{node.tail()}")
    return result


def _watch(launcher: _Launcher, sup: Child, stop: StopSignals, timeout: float,
           start_timeout: float, interrupted: Any) -> tuple[int, str] | None:
    """Watch the running graph until the supervisor exits (None: it ended the run) or bring-up
    must end it: a signal, a node that exited, the start timeout, the watchdog."""
    now = time.monotonic()
    wall_deadline = now + timeout
    start_deadline = now + start_timeout
    while True:
        if stop:
            return interrupted()
        if sup.poll() is not None:
            return None
        dead = launcher.exited(skip=("supervisor",))
        if dead is not None:
            return EXIT_NODE_DIED, f"{dead.name} exited ({dead.returncode}) during the run"
        now = time.monotonic()
        if now > wall_deadline:
            return EXIT_WATCHDOG, f"watchdog: the run took longer than {timeout:g} s of wall time"
        launcher.sample_cpu()
        if launcher.cpu_at_origin is None:
            log = sup.tail(200)
            if "origin t0" in log:
                launcher.cpu_at_origin = dict(launcher.cpu)
                launcher.origin_wall = now
            elif now > start_deadline:
                what = ("no controller became ready" if "first arm sample" in log
                        else "the arm never published")  # fmt: skip
                if QOS_MISMATCH in log:
                    what += ("; the QoS of its topics never matches the recorder's: see "
                             f"{launcher.log_dir / 'supervisor.log'}")  # fmt: skip
                return EXIT_START_TIMEOUT, (f"start timeout: the task did not start within "
                                            f"{start_timeout:g} s ({what})")  # fmt: skip
        time.sleep(0.05)


def _supervisor_outcome(launcher: _Launcher, summary: dict[str, Any]) -> tuple[int, str]:
    """(status, why) of a run the supervisor ended: 0 once it reached the duration."""
    rc = launcher.children["supervisor"].returncode
    if rc == 0:
        return EXIT_OK, ""
    if rc == EXIT_FAILED and summary.get("recording_error"):
        return EXIT_FAILED, f"recording failed: {summary['recording_error']}"
    return EXIT_NODE_DIED, f"supervisor exited ({rc}) during the run"


def _arm_faults(summary: dict[str, Any]) -> int:
    """How many times the arm latched a fault (the supervisor's count, or its last state)."""
    n = int((summary.get("counters") or {}).get("arm_faults", 0) or 0)
    last = (summary.get("last_diagnostics") or {}).get("arm") or {}
    return max(n, int(last.get("state") == "fault"))


def _repair_if_open(bag: Path) -> str:
    """Repair the bag if the recorder did not finalize it (killed): what was done, or ''."""
    from flexjoint_bag import BagError, repair
    from flexjoint_bag.mcap import MAGIC

    files = sorted(bag.glob("*.mcap"))
    if not files:
        return ""
    try:
        with open(files[0], "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(fh.tell() - len(MAGIC), 0))
            if fh.read() == MAGIC:
                return ""
        return str(repair(bag))
    except (BagError, OSError) as exc:
        return f"repair failed: {exc}"


def print_summary(res: BringupResult, out: TextIO = sys.stdout) -> None:
    s = res.summary

    def pr(*a: Any) -> None:
        print(*a, file=out)

    pr(f"bag: {res.bag}" + ("" if s.get("complete") else " (incomplete)"))
    if res.message:
        pr(f"status: {res.message}")
    rec = s.get("recorded", {})
    if rec:
        pr("messages: " + ", ".join(f"{t} {n}" for t, n in rec.items()))
    transitions = s.get("transitions", [])
    if transitions:
        last = transitions[-1]
        pr(f"phases: {len(transitions)} changes, last {last.get('phase')} at t = "
           f"{last.get('task_time', 0.0):.3f} s (task time after the origin)")  # fmt: skip
    for c in s.get("cycles", []):
        t0 = "-" if c.get("t_0") is None else f"{c['t_0']:.3f}"
        tf = "-" if c.get("t_f") is None else f"{c['t_f']:.3f}"
        pr(f"  cycle {c['k']:2d} {'+'.join(c['added']):6s} tau_0 {c['tau_0']:7.3f}  t_0 "
           f"{t0:>8s}  t_f {tf:>8s}  V(tau_0) {c['V_tau_0']:.3e}")  # fmt: skip
    arm = s.get("last_diagnostics", {}).get("arm")
    if arm:
        keys = ("state", "fault_reason", "overruns", "commands_missed", "commands_rejected",
                "commands_saturated", "steps", "rate_hz", "command_latency_p99_us")  # fmt: skip
        pr("arm (last diagnostics): " + ", ".join(f"{k} {arm[k]}" for k in keys
                                                 if arm.get(k, "") != ""))  # fmt: skip
    c = res.controller_final
    if c:
        keys = ("commands_published", "phase_agreements", "phase_disagreements",
                "incomplete_samples_dropped", "non_finite", "stale_events", "resets")
        pr("controller: " + ", ".join(f"{k} {c.get(k)}" for k in keys))
    if res.cpu_seconds:
        pr(f"wall {res.wall_time:.1f} s, cpu " + ", ".join(
            f"{n} {v:.1f} s" for n, v in res.cpu_seconds.items()))  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """The ``flexjoint bringup`` subcommand."""
    from flexjoint_tools.bag_options import supervisor_params

    config = args.config
    if args.set:
        from flexjoint_common.overrides import apply_overrides

        config = apply_overrides(config if config is not None else default_config_path(),
                                 args.set)  # fmt: skip
    if config is not None:  # validate up front: a clear message before any process starts
        from flexjoint_control.config import load_control_config
        from flexjoint_control.task.plan import TaskPlan

        TaskPlan.from_config(load_control_config(config))
    res = bringup(
        config, duration=args.duration, bag=args.bag, mode=args.mode, law=args.controller,
        arm=args.arm, domain_id=args.domain_id, discovery_range=args.discovery_range,
        timeout=args.timeout, priority=args.priority, start_timeout=args.start_timeout,
        launch=args.launch, namespace=args.namespace, auto_reset=args.auto_reset, out=sys.stdout,
        extra_params={"supervisor": supervisor_params(args)},
    )  # fmt: skip
    print_summary(res)
    if res.status == EXIT_CONFIG:
        print(f"flexjoint bringup: configuration error: {res.message}", file=sys.stderr)
    return res.status
