"""What the markers node adds to a bring-up: its rate and the bytes it puts in the bag.

Runs a realtime bring-up (``--duration``, default 20 s; or reads ``--bag`` of one already made)
and prints the arm_markers rate (arrays per second of the task, median and p95 gap between
their stamps), the markers node's CPU, and the bag's bytes per topic (payloads; the MCAP
records and indexes add a little), with arm_markers + robot_description as a share of the
whole. Timing figures are the loaded machine's: read them as ranges.

    .venv/bin/python bench/markers.py [--duration 20] [--bag DIR]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from flexjoint_bag import BagReader
from flexjoint_tools.bringup import bringup

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--bag", type=Path, default=None, help="analyse this bag instead of running")
    args = p.parse_args()
    bag = args.bag
    if bag is None:
        bag = Path(tempfile.mkdtemp(prefix="bench_markers_")) / "bag"
        res = bringup(None, duration=args.duration, bag=bag, mode="realtime",
                      extra_params={"simulator": ["simulator.max_missed_commands:=1000000000"]})
        print(f"bring-up status {res.status} {res.message}; cpu [s]: "
              + ", ".join(f"{k} {v:.1f}" for k, v in res.cpu_seconds.items()))
    reader = BagReader(bag)
    sizes: dict[str, int] = {}
    stamps = []
    for m in reader.messages(raw=True):
        sizes[m.topic] = sizes.get(m.topic, 0) + len(m.msg)
        if m.topic == "/arm_markers":
            stamps.append(m.log_time_ns)
    js = reader.arrays("joint_states")["stamp_ns"]
    span = (js.max() - js.min()) / 1e9
    gaps = np.diff(np.array(stamps)) / 1e6
    print(f"arm_markers: {len(stamps)} over {span:.1f} s of samples = "
          f"{len(stamps) / span:.1f} Hz; log-time gap median {np.median(gaps):.1f} ms, "
          f"p95 {np.percentile(gaps, 95):.1f} ms, max {gaps.max():.1f} ms")
    total = sum(sizes.values())
    view = sizes.get("/arm_markers", 0) + sizes.get("/robot_description", 0)
    on_disk = sum(f.stat().st_size for f in bag.glob("*.mcap"))
    for topic, n in sorted(sizes.items(), key=lambda kv: -kv[1]):
        print(f"  {topic:22s} {n / 2**20:8.2f} MiB")
    print(f"payloads {total / 2**20:.2f} MiB, of which the view's {view / 2**20:.2f} MiB "
          f"({100 * view / total:.1f} %, {view / span / 1024:.0f} KiB/s); "
          f"MCAP files {on_disk / 2**20:.2f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
