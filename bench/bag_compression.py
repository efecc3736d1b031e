"""Recording like rosbag2: bag size and recorder CPU with and without zstd chunk compression,
and the MCAP indexes kept in memory for the summary with and without splitting.

Runs the headless paper run (``simulate``, the compiled loop) for ``--duration`` seconds with
its recorder (``BagSink``: pre-laid-out rows, ``write_rows``) writing uncompressed, zstd at a
few levels, and split by duration, plus once without a bag; prints the bag's size, the
process CPU time of the run (best of ``--repeats``; the recorder's share is the difference to
the run without a bag), and the bytes of the writer's summary state at the end (chunk indexes,
per-channel counts: what grows while one file is written).

Usage: ``.venv/bin/python bench/bag_compression.py [--duration 60] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from flexjoint_bag import BagReader, BagWriter
from flexjoint_common.config import default_config_path
from flexjoint_control.headless.recording import BagSink
from flexjoint_control.headless.runner import load_run_config, simulate


def deep_size(obj: Any, seen: set[int] | None = None) -> int:
    """Bytes of ``obj`` and what it refers to (dicts, lists, tuples, slots dataclasses)."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    size = sys.getsizeof(obj)
    if isinstance(obj, dict):
        size += sum(deep_size(k, seen) + deep_size(v, seen) for k, v in obj.items())
    elif isinstance(obj, (list, tuple, set)):
        size += sum(deep_size(x, seen) for x in obj)
    elif hasattr(obj, "__slots__"):
        size += sum(deep_size(getattr(obj, s), seen) for s in obj.__slots__ if hasattr(obj, s))
    return size


def run(cfg: Any, duration: float, bag: Path | None, options: dict[str, Any]) -> dict[str, Any]:
    sink = BagSink.open(bag, cfg, **options) if bag is not None else None
    t0 = time.process_time()
    simulate(cfg, duration, sink=sink)
    index = 0
    if sink is not None:
        f = sink.writer._file
        index = deep_size(f.chunks) + deep_size(f.counts)
        sink.close()
    cpu = time.process_time() - t0
    out: dict[str, Any] = {"cpu": cpu, "index": index}
    if bag is not None:
        reader = BagReader(bag)
        out["size"] = sum(p.stat().st_size for p in reader.files)
        out["files"] = len(reader.files)
    return out


def live_path(path: Path, seconds: float, options: dict[str, Any]) -> float:
    """CPU [s] of the live recorder's path: nine contract topics at 1 kHz, one ``write`` of
    recorded CDR bytes per message (what the supervisor's raw subscriptions hand it)."""
    from flexjoint_common import contract
    from flexjoint_common.msgdefs import cdr

    topics = ("joint_states", "motor_states", "constraint_states", "contact_wrench", "/clock",
              "motor_command", "lyapunov", "ee_reference", "ee_nominal")  # fmt: skip
    t0 = time.process_time()
    with BagWriter(path, **options) as w:
        for topic in topics:
            w.create_topic(topic, contract.TOPIC_TYPES[topic])
        for k in range(round(seconds * 1000)):
            t = 10**9 + k * 10**6
            x = [0.3 * math.sin(k * 1e-3), 0.2 * math.cos(k * 1e-3)]
            js = cdr.encode_joint_state(t, "", ("joint1", "joint2"), x, x, x)
            for topic in topics:
                w.write(topic, js, t, t)
    return time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cfg = load_run_config(default_config_path())
    variants: dict[str, dict[str, Any] | None] = {
        "no bag": None,
        "uncompressed": {},
        "zstd level 1 (default)": {"compression": "zstd"},
        "zstd level 3": {"compression": "zstd", "compression_level": 3},
        "zstd level -3": {"compression": "zstd", "compression_level": -3},
        "uncompressed, split 10 s": {"max_bag_duration_ns": 10 * 10**9},
        "zstd, split 10 s": {"compression": "zstd", "max_bag_duration_ns": 10 * 10**9},
    }
    root = Path(tempfile.mkdtemp(prefix="flexjoint-bench-compression-"))
    run(cfg, 1.0, None, {})  # warm-up: numba cache, imports
    try:
        results = {}
        for name, options in variants.items():
            best: dict[str, Any] | None = None
            for k in range(args.repeats):
                bag = None if options is None else root / f"b{len(results)}_{k}"
                r = run(cfg, args.duration, bag, options or {})
                if bag is not None:
                    shutil.rmtree(bag)
                if best is None or r["cpu"] < best["cpu"]:
                    best = r
            results[name] = best
        base = results["no bag"]["cpu"]
        print(f"headless paper run, {args.duration:g} s (process CPU, best of {args.repeats})")
        print(f"  {'':26s} {'size':>9s} {'files':>5s} {'CPU':>7s} {'recorder':>9s} "
              f"{'summary index':>13s}")
        for name, r in results.items():
            if "size" not in r:
                print(f"  {name:26s} {'-':>9s} {'-':>5s} {r['cpu']:6.2f}s")
                continue
            rec = r["cpu"] - base
            print(f"  {name:26s} {r['size'] / 1e6:7.1f}MB {r['files']:5d} {r['cpu']:6.2f}s "
                  f"{rec:+8.2f}s {r['index'] / 1024:10.0f} KiB")
        print("  recorder = CPU - CPU without a bag; summary index = the writer's chunk "
              "indexes and counts of the file open at the end")
        print("live recorder's path (write() per message, 9 topics at 1 kHz, JointState bytes):")
        for i, (name, options) in enumerate(
                (("uncompressed", {}), ("zstd level 1", {"compression": "zstd"}))):
            cpu = min(live_path(root / f"live{i}_{k}", args.duration, options)
                      for k in range(args.repeats))  # fmt: skip
            print(f"  {name:26s} {cpu:6.2f}s CPU for {args.duration:g} s of recording")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
