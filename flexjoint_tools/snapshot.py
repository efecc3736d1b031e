"""``flexjoint snapshot BAG``: one instant of a bring-up's ``arm_markers``, drawn as a PNG.

What Foxglove's 3D panel shows of the bag at that instant, seen from +z (the arm is planar):
each marker as recorded (links, joints, tip, the constraints' planes as lines, p_d, p_nc, the
contact force arrow), over the whole run's desired tip path (``ee_reference``). The instant is
``--at`` seconds of task time (after the origin of the first task), or by default the array
with the largest contact force. Exit status 2 with one line for a bag without markers.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_common.arm_markers import ARM_MARKERS, ARROW, CUBE, LINE_STRIP, SPHERE, SPHERE_LIST
from flexjoint_common.schema import ConfigError

__all__ = ["add_arguments", "render_snapshot", "run"]

_NS = 1_000_000_000
_MARGIN = 0.15  # fraction of the drawing's extent added on each side


def _stamp(m: Any) -> int:
    return int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec)


def _arrays(bag: Path) -> tuple[list[tuple[int, list[Any]]], np.ndarray, int | None]:
    """([(stamp of the links, markers)], the ee_reference points, the first task's origin)."""
    from flexjoint_bag import BagError, BagReader

    try:
        reader = BagReader(bag)
        if "/" + ARM_MARKERS not in reader.topics:
            raise ConfigError("BAG", f"{bag} has no {ARM_MARKERS} (record a bring-up)")
        arrays = []
        for msg in reader.messages([ARM_MARKERS]):
            markers = list(msg.msg.markers)
            links = next((m for m in markers if m.ns == "links"), None)
            if links is not None:
                arrays.append((_stamp(links), markers))
        path = (reader.arrays("ee_reference")["point"] if "/ee_reference" in reader.topics
                else np.zeros((0, 3)))  # fmt: skip
        origin = None
        if "/task_phase" in reader.topics:
            for m in reader.messages(["task_phase"]):
                origin = json.loads(m.msg.data).get("origin_ns")
                break
    except BagError as exc:
        raise ConfigError("BAG", str(exc)) from None
    if not arrays:
        raise ConfigError("BAG", f"{bag}: no {ARM_MARKERS} message with links")
    return arrays, path, origin


def _force(markers: list[Any]) -> float:
    for m in markers:
        if m.type == ARROW and len(m.points) == 2:
            a, b = m.points
            return math.hypot(b.x - a.x, b.y - a.y)
    return 0.0


def render_snapshot(bag: Path, out: Path, at: float | None = None) -> tuple[Path, int]:
    """Draw the chosen instant into ``out`` (PNG); returns (out, the links' stamp [ns])."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arrays, path, origin = _arrays(bag)
    if at is None:
        stamp, markers = max(arrays, key=lambda a: _force(a[1]))
    else:
        if origin is None:
            raise ConfigError("--at", f"{bag} has no task_phase: no task origin")
        target = origin + round(at * _NS)
        stamp, markers = min(arrays, key=lambda a: abs(a[0] - target))
    fig, ax = plt.subplots(figsize=(6.0, 5.0), dpi=100)
    if len(path):
        ax.plot(path[:, 0], path[:, 1], ":", color="0.6", lw=1.0, label="desired path")
    xy = [(0.0, 0.0)]
    for m in markers:
        rgba = (m.color.r, m.color.g, m.color.b, max(m.color.a, 0.3))
        label = m.ns.replace("_", " ") if m.id == 0 else None
        if m.type == LINE_STRIP:
            pts = np.array([(p.x, p.y) for p in m.points])
            ax.plot(pts[:, 0], pts[:, 1], "-", color=rgba, lw=4, label=label, zorder=3)
            xy += pts.tolist()
        elif m.type == SPHERE_LIST:
            pts = np.array([(p.x, p.y) for p in m.points])
            ax.plot(pts[:, 0], pts[:, 1], "o", color=rgba, ms=7, zorder=4)
        elif m.type == SPHERE:
            ax.plot(m.pose.position.x, m.pose.position.y, "o", color=rgba, ms=8, label=label,
                    zorder=5)  # fmt: skip
            xy.append((m.pose.position.x, m.pose.position.y))
        elif m.type == CUBE:  # a plane seen edge-on: a segment along the box's y axis
            o = m.pose.orientation
            angle = 2.0 * math.atan2(o.z, o.w)
            t = np.array([-math.sin(angle), math.cos(angle)]) * m.scale.y / 2.0
            c = np.array([m.pose.position.x, m.pose.position.y])
            ax.plot(*np.stack([c - t, c + t]).T, "-", color=rgba[:3], lw=2,
                    label="constraints" if m.id == 0 else None, zorder=2)  # fmt: skip
        elif m.type == ARROW and len(m.points) == 2:
            a, b = m.points
            ax.annotate("", xy=(b.x, b.y), xytext=(a.x, a.y), zorder=6,
                        arrowprops={"arrowstyle": "-|>", "color": rgba, "lw": 2})  # fmt: skip
            ax.plot([], [], "-", color=rgba, lw=2, label="contact force")
            xy.append((b.x, b.y))
    pts = np.array(xy + ([tuple(p[:2]) for p in path] if len(path) else []))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = _MARGIN * float(max(hi - lo))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (world)")
    ax.set_ylabel("y [m]")
    t = "" if origin is None else f" at t = {(stamp - origin) / _NS:.3f} s"
    ax.set_title(f"{ARM_MARKERS}{t}")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out, stamp


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="a bring-up's bag directory (with arm_markers)")
    p.add_argument("--at", type=float, default=None, metavar="T",
                   help="task time [s] of the instant (default: the largest contact force)")
    p.add_argument("--out", type=Path, default=None, help="PNG file (default BAG/snapshot.png)")


def run(args: argparse.Namespace) -> int:
    out = args.out if args.out is not None else args.bag / "snapshot.png"
    path, _ = render_snapshot(args.bag, out, args.at)
    print(f"snapshot: {path}")
    return 0
