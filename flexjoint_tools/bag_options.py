"""The recording options of ``flexjoint run``, ``demo --headless`` and ``bringup``, as rosbag2's
``ros2 bag record`` has them: chunk compression (``--storage-preset-profile zstd_fast`` there) and
splitting by size (``--max-bag-size``, bytes) or by duration (``--max-bag-duration``, seconds)."""

from __future__ import annotations

import argparse
import math
from typing import Any

from flexjoint_common.schema import ConfigError

__all__ = ["add_bag_arguments", "supervisor_params", "writer_options"]

COMPRESSION_CHOICES = ("none", "zstd")


def add_bag_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bag-compression", choices=COMPRESSION_CHOICES, default="none",
                   help="compression of the bag's MCAP chunks (none; zstd: about 1/4 of the size)")
    p.add_argument("--max-bag-size", type=int, default=0, metavar="BYTES",
                   help="split the bag into NAME_0.mcap, NAME_1.mcap, ... of about this size "
                   "(0: one file)")
    p.add_argument("--max-bag-duration", type=float, default=0.0, metavar="S",
                   help="split the bag into files spanning this much log time [s] (0: one file)")


def writer_options(args: argparse.Namespace) -> dict[str, Any]:
    """BagWriter's keyword arguments for the options of :func:`add_bag_arguments`."""
    if args.max_bag_size < 0:
        raise ConfigError("--max-bag-size", f"must be >= 0 [bytes], got {args.max_bag_size}")
    if not (math.isfinite(args.max_bag_duration) and args.max_bag_duration >= 0):
        raise ConfigError("--max-bag-duration", f"must be >= 0 [s], got {args.max_bag_duration}")
    return {
        "compression": "" if args.bag_compression == "none" else args.bag_compression,
        "max_bag_size": args.max_bag_size,
        "max_bag_duration_ns": round(args.max_bag_duration * 1e9),
    }


def supervisor_params(args: argparse.Namespace) -> list[str]:
    """The same options as the supervisor node's parameters (``-p NAME:=VALUE``)."""
    writer_options(args)  # validated here, before any process starts
    return [f"bag_compression:={args.bag_compression}", f"max_bag_size:={args.max_bag_size}",
            f"max_bag_duration:={float(args.max_bag_duration)!r}"]  # fmt: skip
