"""The middleware's settings from the process environment, chosen before rclpy starts it.

rmw_fastrtps reads ``RMW_FASTRTPS_PUBLICATION_MODE`` when it creates the publishers. Its default
here is asynchronous: ``publish`` queues the sample and a Fast DDS thread sends it, one more
thread wake-up per message. Synchronous mode sends from the publishing thread: in
``bench/dds_hop.py`` (this 2-core VM) one message each way ran at 10 400 lockstep steps/s with
50 µs of the driver's CPU per step, against 2 800 and 173 µs asynchronous, and in a realtime
bring-up the state → command latency p99 fell from 1.37 to 0.90 ms (``bench/realtime_loop.py``).
Synchronous mode cannot fragment samples larger than the transport's datagram (64 KiB); the
contract's messages are below 2 KiB. Every process that starts rclpy here calls
:func:`apply_defaults` first; a variable already set in the environment wins.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["NODE_DEFAULTS", "TOOL_DEFAULTS", "apply_defaults"]

#: What every flexjoint process sets unless the environment says otherwise.
NODE_DEFAULTS: dict[str, str] = {"RMW_FASTRTPS_PUBLICATION_MODE": "SYNCHRONOUS"}
#: The command-line tools (check-driver, replay) also keep discovery on this machine (README,
#: "Running across machines": ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET or ROS_STATIC_PEERS open it).
TOOL_DEFAULTS: dict[str, str] = {**NODE_DEFAULTS, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def apply_defaults(
    defaults: dict[str, str] = NODE_DEFAULTS, env: MutableMapping[str, str] | None = None
) -> dict[str, str]:
    """Set each of ``defaults`` in ``env`` (the process environment) unless already set;
    returns the values now in effect for those keys."""
    env = os.environ if env is None else env
    for key, value in defaults.items():
        env.setdefault(key, value)
    return {key: env[key] for key in defaults}
