"""Long realtime run with recording: resident memory of each node over time, faults, bag.

Starts `flexjoint bringup --mode realtime --duration D` and samples the resident set size
(VmRSS) of the simulator, controller and supervisor every few seconds; prints the RSS at the
start (after 10 % of the run), at the end and its maximum per node, the slope over the second
half of the run (a leak shows as a steady positive slope), the bring-up's summary lines (arm
state, missed commands) and whether the bag is complete.

    .venv/bin/python bench/long_run.py [--duration 600] [--period 5]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NODES = {
    "simulator": "flexjoint_sim.nodes.simulator",
    "controller": "flexjoint_control.nodes.controller",
    "supervisor": "flexjoint_control.nodes.supervisor",
}


def _pids() -> dict[str, int]:
    out = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        for name, module in NODES.items():
            if module in cmd and "bench/long_run.py" not in cmd:
                out[name] = int(proc.name)
    return out


def _rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--period", type=float, default=5.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "long"
        proc = subprocess.Popen(
            [sys.executable, "-m", "flexjoint_tools.cli", "bringup", "--mode", "realtime",
             "--duration", str(args.duration), "--bag", str(bag)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        samples: dict[str, list[tuple[float, float]]] = {n: [] for n in NODES}
        t0 = time.monotonic()
        while proc.poll() is None:
            now = time.monotonic() - t0
            for name, pid in _pids().items():
                rss = _rss_mib(pid)
                if rss is not None:
                    samples[name].append((now, rss))
            time.sleep(args.period)
        output = proc.stdout.read() if proc.stdout else ""
        from flexjoint_bag import BagReader

        complete = BagReader(bag).complete if bag.exists() else False
    print(f"realtime bring-up, {args.duration:g} s with recording; exit {proc.returncode}; "
          f"bag complete: {complete}")
    for name, s in samples.items():
        if len(s) < 4:
            print(f"  {name:10s} too few samples")
            continue
        ts = [t for t, _ in s]
        rs = [r for _, r in s]
        k0 = max(1, len(s) // 10)
        half = len(s) // 2
        dt = ts[-1] - ts[half]
        slope = (rs[-1] - rs[half]) / dt * 60.0 if dt > 0 else 0.0
        print(f"  {name:10s} RSS start {rs[k0]:7.1f} MiB  end {rs[-1]:7.1f} MiB  "
              f"max {max(rs):7.1f} MiB  slope (2nd half) {slope:+.3f} MiB/min")
    for line in output.splitlines():
        if line.startswith(("arm (last", "controller:", "status:", "wall ")):
            print("  " + line)


if __name__ == "__main__":
    main()
