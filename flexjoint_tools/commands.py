"""The ``flexjoint`` subcommands: argument parsing and the call into the core, nothing else."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

from flexjoint_common.config import default_config_path
from flexjoint_common.schema import ConfigError
from flexjoint_tools.bag_options import add_bag_arguments, writer_options

__all__ = ["COMMANDS"]


def _config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="ROS 2 parameter file (default: the shipped config/paper.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one parameter, e.g. --set arm.stiffness=[200,200] "
                   "(repeatable; VALUE is YAML)")


def _resolve_config(args: argparse.Namespace) -> Path:
    path = args.config if args.config is not None else default_config_path()
    if not args.set:
        return path
    from flexjoint_common.overrides import apply_overrides

    return apply_overrides(path, args.set)


def _default_bag(prefix: str) -> Path:
    stamp = time.strftime("%Y%m%d_%H%M%S")
    return Path("runs") / f"{prefix}_{stamp}"


# -- run -----------------------------------------------------------------------------------------
def _run_args(p: argparse.ArgumentParser) -> None:
    _config_arg(p)
    p.add_argument("--duration", type=float, default=60.0, help="simulated time [s] (60)")
    p.add_argument("--bag", type=Path, default=None,
                   help="bag directory to write (default runs/run_<time>)")
    p.add_argument("--no-bag", action="store_true", help="do not record a bag")
    add_bag_arguments(p)
    p.add_argument("--controller", choices=("flexible", "rigid"), default=None,
                   help="control law (default: control.law of the configuration)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--plant-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the plant only (arm, constraints, integrator, "
                   "simulator, sensor), e.g. --plant-set arm.link_masses=[1.1,1.1] or "
                   "--plant-set sensor.delay_samples=1; the controller keeps its model "
                   "(repeatable; VALUE is YAML)")


class _NoBagError(Exception):
    """Never raised: what ``_run`` catches instead of BagError without a bag (the bag modules,
    30-40 ms of imports, stay unloaded)."""


def _run(args: argparse.Namespace) -> int:
    from flexjoint_control.headless.runner import load_run_config, simulate

    BagError: type[Exception] = _NoBagError
    if not args.no_bag:
        from flexjoint_bag import BagError
        from flexjoint_control.headless.recording import BagSink
    if args.duration <= 0:
        raise ConfigError("--duration", f"must be > 0, got {args.duration:g}")
    cfg = load_run_config(_resolve_config(args))
    if args.plant_set:
        from flexjoint_control.headless.plant_overrides import plant_overrides

        cfg = plant_overrides(cfg, args.plant_set)
    sink = None
    if not args.no_bag:
        bag = args.bag if args.bag is not None else _default_bag("run")
        try:
            sink = BagSink.open(bag, cfg, **writer_options(args))
        except BagError as exc:  # existing or unwritable destination: a message, no traceback
            raise ConfigError("--bag", str(exc)) from None
    try:
        res = simulate(cfg, args.duration, law=args.controller, progress=not args.quiet,
                       sink=sink)
        if sink is not None:
            sink.close()
    except BagError as exc:  # only the sink raises it: the bag could not be written
        if sink is None:
            raise
        return _recording_failed(sink, exc)
    finally:
        if sink is not None:
            try:
                sink.close()  # done already, unless the run raised (e.g. Ctrl-C)
            except BagError as exc:  # another exception is on its way: say this one too
                print(f"flexjoint run: {exc}", file=sys.stderr)
    _print_summary(res, sink)
    return 0 if res.status == "ok" else 1


def _recording_failed(sink, exc: Exception, command: str = "run") -> int:
    """Writing the bag failed mid-run (disk full, file size limit, I/O error): the run stops,
    the bag keeps what reached the disk (finalized if its summary fits); exit status 1."""
    from flexjoint_bag import BagError

    try:
        sink.close()  # finalizes what reached the disk (nothing to do if already closed)
    except BagError as final:
        exc = final
    writer = sink.writer
    kept = (f"bag {sink.path} finalized with what reached the disk" if writer.finalized
            else str(exc))
    print(f"flexjoint {command}: recording failed: {writer.failure or exc}", file=sys.stderr)
    n = sum(writer.on_disk.values())
    print(f"flexjoint {command}: the run is stopped; {kept}: {n} messages, up to t = "
          f"{writer.end_time_ns / 1e9:.3f} s", file=sys.stderr)
    return 1


def _print_summary(res, sink) -> None:
    import numpy as np

    steps = res.counters.get("steps", 0)
    print(f"status: {res.status} {res.message}".rstrip())
    sim_t = float(res.t[-1]) if len(res.t) else 0.0
    rtf = sim_t / res.wall_time if res.wall_time > 0 else float("inf")
    print(f"simulated {sim_t:.3f} s in {steps} steps, wall {res.wall_time:.2f} s "
          f"({rtf:.1f}x real time)")
    print(f"rounds: {res.counters.get('rounds', 0)}, transition cycles: {len(res.cycles)}, "
          f"detachments: {len(res.detaches)}")
    for c in res.cycles:
        t0 = "-" if c.t_0 is None else f"{c.t_0:.3f}"
        tf = "-" if c.t_f is None else f"{c.t_f:.3f}"
        print(f"  cycle {c.k:2d} {'+'.join(c.added):6s} tau_0 {c.tau_0:7.3f}  t_0 {t0:>8s}  "
              f"t_f {tf:>8s}  V(tau_0) {c.V_tau_0:.3e}" + ("  (t_f forced: timeout)"
                                                          if c.timed_out else ""))
    pen = np.maximum(0.0, -res.gap.min(axis=0)) if len(res.gap) else []
    print("max penetration [m]: " + ", ".join(f"{x:.2e}" for x in pen))
    print(f"saturated commands: {res.counters.get('saturated_commands', 0)}")
    if sink is not None:
        print(f"bag: {sink.path}")


# -- simulate (open-loop replay of torques) ------------------------------------------------------
def _simulate_args(p: argparse.ArgumentParser) -> None:
    _config_arg(p)
    p.add_argument("--torques", type=Path, required=True,
                   help="bag whose motor_command stream drives the plant")
    p.add_argument("--bag", type=Path, default=None, help="bag to write (default runs/sim_<t>)")


def _simulate(args: argparse.Namespace) -> int:
    from flexjoint_control.headless.torque_replay import replay_torques

    bag = args.bag if args.bag is not None else _default_bag("sim")
    from flexjoint_bag import BagError

    try:
        report = replay_torques(_resolve_config(args), args.torques, bag)
    except BagError as exc:  # unreadable/mismatched input bag or a bad destination
        raise ConfigError("--bag" if "exists" in str(exc) or str(bag) in str(exc)
                          else "--torques", str(exc)) from None
    print(json.dumps(report, indent=2))
    return 0


# -- report --------------------------------------------------------------------------------------
def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="a run's bag directory")
    p.add_argument("--out", type=Path, default=None, help="output directory (default BAG/report)")
    _config_arg(p)
    p.add_argument("--animate", action="store_true",
                   help="also write OUT/animation.mp4 (GIF without ffmpeg) of the arm, the "
                   "constraints, the desired path and the contact forces")
    p.add_argument("--speed", type=float, default=1.0, metavar="S",
                   help="animation: run time per video time (1: real time)")
    p.add_argument("--fps", type=float, default=30.0, metavar="F",
                   help="animation: frames per second (30)")


def _report(args: argparse.Namespace) -> int:
    from flexjoint_tools.report import write_report
    from flexjoint_tools.run_arrays import read_run_arrays

    if args.animate:
        from flexjoint_tools.animate import check_options

        check_options(args.speed, args.fps)
    ra, nu_p = read_run_arrays(args.bag, args.config)
    out = args.out if args.out is not None else args.bag / "report"
    summary, figs = write_report(ra, out, nu_p)
    print(f"summary: {summary}")
    for f in figs:
        print(f"figure:  {f}")
    if args.animate:
        from flexjoint_tools.animate import animate_bag

        print(animate_bag(args.bag, out / "animation.mp4", args.config, speed=args.speed,
                          fps=args.fps, ra=ra))  # fmt: skip
    return 0


# -- bag-repair ----------------------------------------------------------------------------------
def _repair_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="bag directory whose writer died")


def _repair(args: argparse.Namespace) -> int:
    from flexjoint_bag import BagError, repair

    try:
        rep = repair(args.bag)
    except BagError as exc:
        print(f"flexjoint bag-repair: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. no space for the repaired copy: the original is untouched
        print(f"flexjoint bag-repair: {args.bag}: {exc.strerror or exc}"
              + (f" ({exc.filename})" if exc.filename else ""), file=sys.stderr)
        return 1
    print(rep)
    return 0


# -- demo ----------------------------------------------------------------------------------------
def _demo_args(p: argparse.ArgumentParser) -> None:
    _config_arg(p)
    p.add_argument("--duration", type=float, default=60.0, help="simulated time [s] (60)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="bring-up mode (lockstep: deterministic, as fast as DDS allows)")
    p.add_argument("--headless", action="store_true",
                   help="the headless runner instead of the ROS nodes (no middleware)")


def _demo(args: argparse.Namespace) -> int:
    """The paper scenario on the ROS nodes (or headless), then its report."""
    from flexjoint_tools.report import write_report
    from flexjoint_tools.run_arrays import read_run_arrays

    path = _resolve_config(args)
    bag = _default_bag("demo")
    if args.headless:
        from flexjoint_bag import BagError
        from flexjoint_control.headless.recording import BagSink
        from flexjoint_control.headless.runner import load_run_config, simulate

        cfg = load_run_config(path)
        try:
            sink = BagSink.open(bag, cfg)
        except BagError as exc:
            raise ConfigError("--bag", str(exc)) from None
        try:
            res = simulate(cfg, args.duration, progress=True, sink=sink)
            sink.close()
        except BagError as exc:  # the bag could not be written (disk full): as `run`
            return _recording_failed(sink, exc, "demo")
        finally:
            try:
                sink.close()  # done already, unless the run raised (e.g. Ctrl-C)
            except BagError as exc:
                print(f"flexjoint demo: {exc}", file=sys.stderr)
        _print_summary(res, sink)
        status = 0 if res.status == "ok" else 1
    else:
        from flexjoint_tools.bringup import bringup, print_summary

        print(f"flexjoint demo: bring-up of simulator, controller and supervisor over DDS "
              f"({args.mode}, {args.duration:g} s of task time)")
        result = bringup(path, duration=args.duration, bag=bag, mode=args.mode,
                         out=sys.stdout)
        print_summary(result)
        status = result.status
        if status != 0:
            return status
    ra, nu_p = read_run_arrays(bag, path)
    summary, figs = write_report(ra, bag / "report", nu_p)
    print(f"bag:     {bag}")
    print(f"summary: {summary}")
    for f in figs:
        print(f"figure:  {f}")
    return status


Command = tuple[str, Callable[[argparse.ArgumentParser], None],
                Callable[[argparse.Namespace], int]]

COMMANDS: dict[str, Command] = {
    "run": ("headless run: plant + controller + phase logic, recorded as a bag", _run_args, _run),
    "simulate": ("the plant alone, driven by a bag's motor_command stream", _simulate_args,
                 _simulate),
    "report": ("the paper's figures and summary.json from a bag", _report_args, _report),
    "bag-repair": ("rewrite the summary and metadata.yaml of a bag whose writer died",
                   _repair_args, _repair),
    "demo": ("the paper scenario on the ROS nodes (or --headless), then its report", _demo_args,
             _demo),
    "replay": ("replay a bag's contract topics: recorded bytes, recorded timing (ROS 2)",
               lambda p: importlib.import_module("flexjoint_tools.nodes.replay")
               .add_arguments(p),
               lambda a: importlib.import_module("flexjoint_tools.nodes.replay").run(a)),
    "bringup": ("the nodes of launch/paper.launch.xml over DDS: supervisor (recorder), simulator, "
                "controller, markers (ROS 2)",
                lambda p: importlib.import_module("flexjoint_tools.bringup").add_arguments(p),
                lambda a: importlib.import_module("flexjoint_tools.bringup").run(a)),
    "view": ("serve a bag to the Foxglove app over its WebSocket protocol (foxglove-sdk)",
             lambda p: importlib.import_module("flexjoint_tools.view").add_arguments(p),
             lambda a: importlib.import_module("flexjoint_tools.view").run(a)),
    "snapshot": ("one instant of a bring-up's arm_markers drawn as a PNG",
                 lambda p: importlib.import_module("flexjoint_tools.snapshot").add_arguments(p),
                 lambda a: importlib.import_module("flexjoint_tools.snapshot").run(a)),
    "sweep": ("parameter sweep of headless runs on Dask: a table of metrics, ranking, plots",
              lambda p: importlib.import_module("flexjoint_tools.sweep").add_arguments(p),
              lambda a: importlib.import_module("flexjoint_tools.sweep").run(a)),
    "check-driver": ("conformance check of a live, idle arm against CONTRACT.md (ROS 2)",
                     lambda p: importlib.import_module("flexjoint_tools.check_driver")
                     .add_arguments(p),
                     lambda a: importlib.import_module("flexjoint_tools.check_driver").run(a)),
}
